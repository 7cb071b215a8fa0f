"""``lanekeep train``: train an RL steering policy (stable-baselines3) into a run directory."""

from __future__ import annotations

import argparse
import random
import shlex
import sys
from pathlib import Path

HELP = "train a PPO/SAC/TD3 steering policy on LaneKeep-v0 into a run directory"
DESCRIPTION = (
    "Train a steering policy with stable-baselines3 on lanekeep/LaneKeep-v0. Presets are "
    "YAML files shipped in agents/presets (per algorithm, keyed by scenario with a default). "
    "The run directory receives the resolved config, versions, seed, final and best models, "
    "VecNormalize statistics, checkpoints, TensorBoard logs, the training curve and a summary. "
    "Ctrl-C writes a checkpoint; --resume continues from the newest one."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algo", default="ppo", help="ppo, sac or td3 (default ppo)")
    p.add_argument("--scenario", default="train", help="env scenario: train, nominal, extreme")
    p.add_argument("--preset", default="small", help="hyperparameter preset (default small)")
    p.add_argument("--steps", type=int, default=None, help="total env steps (default: preset's)")
    p.add_argument(
        "--seed", type=int, default=0, help="seed of every random draw; -1 draws one and prints it"
    )
    p.add_argument("--n-envs", dest="n_envs", type=int, default=None, help="parallel envs")
    p.add_argument("--out", type=Path, required=True, help="run directory (must not exist)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--params", nargs="*", default=[], metavar="KEY:VALUE",
        help="override hyperparameters, e.g. learning_rate:1e-3 'policy_kwargs:{net_arch: [64]}'",
    )  # fmt: skip
    p.add_argument(
        "--env-kwargs", dest="env_kwargs", nargs="*", default=[], metavar="KEY:VALUE",
        help="override env kwargs, e.g. v:40 history:4",
    )  # fmt: skip
    p.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation")
    p.add_argument("--eval-freq", type=int, default=None, help="env steps between evaluations")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import dataclasses

    import yaml

    from agents.config import TrainConfig, parse_overrides, resolve_config
    from agents.train import train

    if args.resume:
        cfg_path = args.out / "config.yml"
        if not cfg_path.exists():
            raise ValueError(f"--resume: {args.out} holds no run (no config.yml)")
        cfg = TrainConfig.from_dict(yaml.safe_load(cfg_path.read_text()))
        if args.steps is not None:
            if args.steps <= 0:
                raise ValueError(f"--steps must be > 0, got {args.steps}")
            cfg = dataclasses.replace(cfg, steps=args.steps)
    else:
        seed = args.seed
        if seed == -1:
            seed = random.SystemRandom().randrange(2**31)
            print(f"seed: {seed}", file=sys.stderr)
        cfg = resolve_config(
            algo=args.algo, scenario=args.scenario, preset=args.preset, steps=args.steps,
            seed=seed, n_envs=args.n_envs, params=parse_overrides(args.params, "--params"),
            env_kwargs=parse_overrides(args.env_kwargs, "--env-kwargs"),
            eval_episodes=args.eval_episodes, eval_freq=args.eval_freq,
        )  # fmt: skip
    arg_dict = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    arg_dict.pop("_module", None)
    try:
        res = train(
            cfg, args.out, resume=args.resume, progress=not args.no_progress, args=arg_dict,
            command=shlex.join(["lanekeep", *sys.argv[1:]]),
        )  # fmt: skip
    except KeyboardInterrupt:
        return 130
    ev = res.summary["final_eval"]
    print(
        f"trained {cfg.algo} for {res.summary['steps']} steps in "
        f"{res.summary['wall_time_s']:.0f} s; eval over {ev['episodes']} episodes: mean reward "
        f"{ev['mean_reward']:.2f}, max peak |dy_S| {ev['max_peak_dy_S_m']:.3f} m, "
        f"failures {ev['failures']}; run: {res.run_dir}"
    )
    return 0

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
    p.add_argument(
        "--vec-env", dest="vec_env", default=None, choices=["batched", "dummy"],
        help="training env backend: the compiled batch, or a DummyVecEnv of single envs "
        "(default: the preset's, else batched)",
    )  # fmt: skip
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
    p.add_argument(
        "--eval-scenario", dest="eval_scenario", default=None,
        help="scenario of the periodic evaluation (default: the preset's, else --scenario)",
    )  # fmt: skip
    p.add_argument(
        "--eval-env-kwargs", dest="eval_env_kwargs", nargs="*", default=[], metavar="KEY:VALUE",
        help="env kwargs of the evaluation, applied over the training env kwargs",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def command_line(args: argparse.Namespace) -> str:
    """The ``lanekeep train`` command line equivalent to the parsed ``args`` (all flags)."""
    parts = ["lanekeep", "train"]
    for action_dest, flag in [
        ("algo", "--algo"), ("scenario", "--scenario"), ("preset", "--preset"),
        ("steps", "--steps"), ("seed", "--seed"), ("n_envs", "--n-envs"),
        ("vec_env", "--vec-env"), ("out", "--out"),
        ("eval_episodes", "--eval-episodes"), ("eval_freq", "--eval-freq"),
        ("eval_scenario", "--eval-scenario"),
    ]:  # fmt: skip
        value = getattr(args, action_dest)
        if value is not None:
            parts += [flag, str(value)]
    for action_dest, flag in [
        ("params", "--params"), ("env_kwargs", "--env-kwargs"),
        ("eval_env_kwargs", "--eval-env-kwargs"),
    ]:  # fmt: skip
        if getattr(args, action_dest):
            parts += [flag, *getattr(args, action_dest)]
    if args.resume:
        parts.append("--resume")
    if args.no_progress:
        parts.append("--no-progress")
    return shlex.join(parts)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from agents.config import parse_overrides, resolve_config
    from agents.run_dir import load_run_config
    from agents.train import train

    if args.resume:
        if not (args.out / "config.yml").exists():
            raise ValueError(f"--resume: {args.out} holds no run (no config.yml)")
        cfg = load_run_config(args.out)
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
            seed=seed, n_envs=args.n_envs, vec_env=args.vec_env,
            params=parse_overrides(args.params, "--params"),
            env_kwargs=parse_overrides(args.env_kwargs, "--env-kwargs"),
            eval_episodes=args.eval_episodes, eval_freq=args.eval_freq,
            eval_scenario=args.eval_scenario,
            eval_env_kwargs=parse_overrides(args.eval_env_kwargs, "--eval-env-kwargs"),
        )  # fmt: skip
    arg_dict = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    arg_dict.pop("_module", None)
    try:
        res = train(
            cfg, args.out, resume=args.resume, progress=not args.no_progress, args=arg_dict,
            command=command_line(args),
        )  # fmt: skip
    except KeyboardInterrupt as exc:  # 128 + the signal: 130 for SIGINT, 143 for SIGTERM
        return 128 + int(getattr(exc, "signum", 2))
    ev = res.summary["final_eval"]
    print(
        f"trained {cfg.algo} for {res.summary['steps']} steps in "
        f"{res.summary['wall_time_s']:.0f} s; final model on {res.summary['eval_scenario']}, "
        f"{ev['episodes']} episodes: mean reward {ev['mean_reward']:.2f}, max peak |dy_S| "
        f"{ev['max_peak_dy_S_m']:.3f} m, failures {ev['failures']}; run: {res.run_dir}"
    )
    return 0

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
    p.add_argument("--algo", default=None, help="ppo, sac or td3 (default ppo)")
    p.add_argument(
        "--scenario", default=None, help="env scenario: train (default), nominal, extreme"
    )
    p.add_argument("--preset", default=None, help="hyperparameter preset (default small)")
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="total env steps (default: preset's); SB3 collects whole rollouts (PPO: n_steps "
        "x n_envs), so training may go on to the end of the last one (a note says so)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of every random draw (default 0); -1 draws one and prints it",
    )
    p.add_argument("--n-envs", dest="n_envs", type=int, default=None, help="parallel envs")
    p.add_argument(
        "--vec-env",
        dest="vec_env",
        default=None,
        choices=["batched", "dummy"],
        help="training env backend: the compiled batch, or a DummyVecEnv of single envs "
        "(default: the preset's, else batched)",
    )
    p.add_argument("--out", type=Path, required=True, help="run directory (must not exist)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--params",
        nargs="*",
        default=[],
        metavar="KEY:VALUE",
        help="override hyperparameters, e.g. learning_rate:1e-3 'policy_kwargs:{net_arch: [64]}'",
    )
    p.add_argument(
        "--env-kwargs",
        dest="env_kwargs",
        nargs="*",
        default=[],
        metavar="KEY:VALUE",
        help="override env kwargs (scenario fields), e.g. v_range:[40,40] history:4",
    )
    p.add_argument(
        "--eval-episodes", type=int, default=None, help="episodes per evaluation (default 5)"
    )
    p.add_argument("--eval-freq", type=int, default=None, help="env steps between evaluations")
    p.add_argument(
        "--eval-scenario",
        dest="eval_scenario",
        default=None,
        help="scenario of the periodic evaluation (default: the preset's, else --scenario)",
    )
    p.add_argument(
        "--eval-env-kwargs",
        dest="eval_env_kwargs",
        nargs="*",
        default=[],
        metavar="KEY:VALUE",
        help="env kwargs of the evaluation, applied over the training env kwargs",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def command_line(args: argparse.Namespace) -> str:
    """The ``lanekeep train`` command line equivalent to the parsed ``args`` (all flags)."""
    parts = ["lanekeep", "train"]
    for action_dest, flag in [
        ("algo", "--algo"),
        ("scenario", "--scenario"),
        ("preset", "--preset"),
        ("steps", "--steps"),
        ("seed", "--seed"),
        ("n_envs", "--n-envs"),
        ("vec_env", "--vec-env"),
        ("out", "--out"),
        ("eval_episodes", "--eval-episodes"),
        ("eval_freq", "--eval-freq"),
        ("eval_scenario", "--eval-scenario"),
    ]:
        value = getattr(args, action_dest)
        if value is not None:
            parts += [flag, str(value)]
    for action_dest, flag in [
        ("params", "--params"),
        ("env_kwargs", "--env-kwargs"),
        ("eval_env_kwargs", "--eval-env-kwargs"),
    ]:
        if getattr(args, action_dest):
            parts += [flag, *getattr(args, action_dest)]
    if args.resume:
        parts.append("--resume")
    if args.no_progress:
        parts.append("--no-progress")
    return shlex.join(parts)


#: flag -> (argparse dest, TrainConfig field) of the settings a run fixes once
_FIXED = {
    "--algo": ("algo", "algo"),
    "--scenario": ("scenario", "scenario"),
    "--preset": ("preset", "preset"),
    "--seed": ("seed", "seed"),
    "--n-envs": ("n_envs", "n_envs"),
    "--vec-env": ("vec_env", "vec_env"),
    "--eval-episodes": ("eval_episodes", "eval_episodes"),
    "--eval-freq": ("eval_freq", "eval_freq"),
    "--eval-scenario": ("eval_scenario", "eval_scenario"),
}
_MERGED = {
    "--params": ("params", "hyperparams"),
    "--env-kwargs": ("env_kwargs", "env"),
    "--eval-env-kwargs": ("eval_env_kwargs", "eval_env"),
}


def _check_resume_flags(args: argparse.Namespace, cfg) -> None:
    """Refuse a ``--resume`` flag that contradicts the run (a flag equal to the run's value
    is accepted; only ``--steps`` may change)."""
    from agents.config import parse_overrides

    for flag, (dest, key) in _FIXED.items():
        given = getattr(args, dest)
        if given is not None and given != getattr(cfg, key):
            raise ValueError(
                f"--resume: {flag} {given} conflicts with the run in {args.out} "
                f"({flag} {getattr(cfg, key)}); only --steps may change on resume"
            )
    for flag, (dest, key) in _MERGED.items():
        items = getattr(args, dest)
        if not items:
            continue
        saved = getattr(cfg, key)
        merged = {**saved, **parse_overrides(items, flag)}
        if merged != saved:
            changed = sorted(k for k in merged if saved.get(k, object()) != merged[k])
            raise ValueError(
                f"--resume: {flag} {' '.join(items)} conflicts with the run in {args.out} "
                f"({', '.join(f'{k}: {saved.get(k)!r}' for k in changed)}); only --steps may "
                "change on resume"
            )


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from agents.config import parse_overrides, resolve_config
    from agents.run_dir import load_run_config
    from agents.train import train

    if args.resume:
        if not (args.out / "config.yml").exists():
            raise ValueError(f"--resume: {args.out} holds no run (no config.yml)")
        cfg = load_run_config(args.out)
        _check_resume_flags(args, cfg)
        if args.steps is not None:
            if args.steps <= 0:
                raise ValueError(f"--steps must be > 0, got {args.steps}")
            cfg = dataclasses.replace(cfg, steps=args.steps)
    else:
        seed = 0 if args.seed is None else args.seed
        if seed == -1:
            seed = random.SystemRandom().randrange(2**31)
            print(f"seed: {seed}", file=sys.stderr)
        cfg = resolve_config(
            algo=args.algo or "ppo",
            scenario=args.scenario or "train",
            preset=args.preset or "small",
            steps=args.steps,
            seed=seed,
            n_envs=args.n_envs,
            vec_env=args.vec_env,
            params=parse_overrides(args.params, "--params"),
            env_kwargs=parse_overrides(args.env_kwargs, "--env-kwargs"),
            eval_episodes=5 if args.eval_episodes is None else args.eval_episodes,
            eval_freq=args.eval_freq,
            eval_scenario=args.eval_scenario,
            eval_env_kwargs=parse_overrides(args.eval_env_kwargs, "--eval-env-kwargs"),
        )
    arg_dict = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    arg_dict.pop("_module", None)
    try:
        res = train(
            cfg,
            args.out,
            resume=args.resume,
            progress=not args.no_progress,
            args=arg_dict,
            command=command_line(args),
        )
    except KeyboardInterrupt as exc:  # 128 + the signal: 130 for SIGINT, 143 for SIGTERM
        return 128 + int(getattr(exc, "signum", 2))
    if not res.trained:
        return 0  # train() said why on stderr
    ev = res.summary["final_eval"]
    print(
        f"trained {cfg.algo} for {res.summary['steps']} steps in "
        f"{res.summary['wall_time_s']:.0f} s; final model on {res.summary['eval_scenario']}, "
        f"{ev['episodes']} episodes: mean reward {ev['mean_reward']:.2f}, max peak |dy_S| "
        f"{ev['max_peak_dy_S_m']:.3f} m, failures {ev['failures']}; run: {res.run_dir}"
    )
    return 0

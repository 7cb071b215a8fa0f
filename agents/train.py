"""``lanekeep train``: train an SB3 steering policy on LaneKeep-v0 and write a run directory.

Run directory layout (everything needed to rebuild the deployed policy)::

    config.yml          resolved TrainConfig (algo, scenario, preset, steps, seed, ...)
    args.yml            the command-line arguments; command.txt the command line
    versions.json       python and package versions, git commit
    model.zip           final model            vecnormalize.pkl  its observation statistics
    best/model.zip      best model by fixed-seed evaluation, best/vecnormalize.pkl
    checkpoints/        periodic model, replay buffer (off-policy) and VecNormalize
    episodes.csv        every training episode: steps, reward, peak |dy_S|
    eval.csv            every evaluation: steps, mean reward, peak |dy_S|, failures
    training_curve.png  the two curves above
    tb/                 TensorBoard logs
    summary.json        totals, wall time, final and best evaluation

The deployed policy is: VecNormalize (obs_rms, clip_obs) -> deterministic actor -> action in
[-1, 1] (SB3 clips/unscales to the Box) -> the env scales it to delta.
"""

from __future__ import annotations

import json
import platform
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .config import TrainConfig, algo_class

__all__ = ["ENV_ID", "TrainResult", "latest_checkpoint", "make_env", "train"]

ENV_ID = "lanekeep/LaneKeep-v0"
_OFF_POLICY = {"sac", "td3"}
_CKPT = re.compile(r"model_(\d+)_steps\.zip$")


def make_env(scenario: str, env_kwargs: dict[str, Any]):
    """One LaneKeep-v0 env (a ValueError names a bad env kwarg)."""
    import gymnasium as gym

    import lanekeep_env  # noqa: F401  (registers the env)

    return gym.make(ENV_ID, scenario=scenario, **env_kwargs)


def _vec_env(cfg: TrainConfig):
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(lambda: make_env(cfg.scenario, cfg.env), n_envs=cfg.n_envs, seed=cfg.seed)


def _versions() -> dict[str, Any]:
    pkgs = ["lanekeep", "numpy", "scipy", "control", "gymnasium", "stable_baselines3", "torch"]
    out: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform()}
    for p in pkgs:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    try:
        root = Path(__file__).resolve().parents[1]
        out["git_commit"] = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
            check=True, timeout=10,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        out["git_commit"] = None
    return out


def latest_checkpoint(run_dir: Path) -> tuple[int, Path] | None:
    """(steps, path) of the newest ``checkpoints/model_<steps>_steps.zip``, or None."""
    found = []
    for p in (Path(run_dir) / "checkpoints").glob("model_*_steps.zip"):
        m = _CKPT.search(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return max(found) if found else None


def _save_checkpoint(model, run_dir: Path) -> Path:
    """Model, VecNormalize and (off-policy) replay buffer at the current step count."""
    ck = run_dir / "checkpoints"
    ck.mkdir(exist_ok=True)
    n = int(model.num_timesteps)
    tmp = ck / f".model_{n}_steps.zip"
    model.save(tmp)
    vn = model.get_vec_normalize_env()
    if vn is not None:
        vn.save(str(ck / f"vecnormalize_{n}_steps.pkl"))
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        model.save_replay_buffer(ck / f"replay_buffer_{n}_steps.pkl")
    final = ck / f"model_{n}_steps.zip"
    tmp.replace(final)  # the model file appears last: its presence marks a complete checkpoint
    return final


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` returns: the run directory and its summary."""

    run_dir: Path
    summary: dict[str, Any]


def _plot_curve(run_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_p) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ep = np.genfromtxt(run_dir / "episodes.csv", delimiter=",", names=True, ndmin=1)
    ev = np.genfromtxt(run_dir / "eval.csv", delimiter=",", names=True, ndmin=1)
    if ep.size:
        ax_r.plot(
            ep["steps"], ep["episode_reward"], ".", ms=2, alpha=0.4, label="training episodes"
        )
        ax_p.plot(ep["steps"], ep["peak_dy_S_m"], ".", ms=2, alpha=0.4, label="training episodes")
    if ev.size:
        ax_r.plot(ev["steps"], ev["mean_reward"], "o-", label="evaluation (fixed seeds), mean")
        ax_p.plot(ev["steps"], ev["max_peak_dy_S_m"], "o-", label="evaluation, max over episodes")
    ax_p.axhline(0.15, color="k", ls="--", lw=1, label="nominal requirement 0.15 m")
    ax_r.set_ylabel("episode reward [-]")
    ax_p.set_ylabel("peak |Δy_S| [m]")
    ax_p.set_xlabel("environment steps")
    ax_p.set_yscale("log")
    for ax in (ax_r, ax_p):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Training curve: {run_dir.name}")
    fig.tight_layout()
    fig.savefig(run_dir / "training_curve.png", dpi=100)
    plt.close(fig)


def _write_yaml(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(yaml.safe_dump(data, sort_keys=False))
    tmp.replace(path)


def train(
    cfg: TrainConfig,
    out: Path,
    *,
    resume: bool = False,
    progress: bool = True,
    args: dict[str, Any] | None = None,
    command: str | None = None,
) -> TrainResult:
    """Train (or resume) a run in ``out``; see the module docstring for what it writes.

    Raises
    ------
    ValueError
        ``out`` exists and ``resume`` is False; ``resume`` without a run in ``out``; a bad
        config (checked before anything is written).
    """
    import torch
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    from .callbacks import (
        CheckpointCallback,
        EpisodeLogCallback,
        FixedSeedEvalCallback,
        ProgressCallback,
    )

    out = Path(out)
    cls = algo_class(cfg.algo)
    if resume:
        if not (out / "config.yml").exists():
            raise ValueError(f"--resume: {out} holds no run (no config.yml)")
        saved = TrainConfig.from_dict(yaml.safe_load((out / "config.yml").read_text()))
        if saved.to_dict() | {"steps": cfg.steps} != cfg.to_dict():
            raise ValueError(
                f"--resume: the config differs from the one saved in {out / 'config.yml'} "
                "(only --steps may change on resume)"
            )
    elif out.exists():
        raise ValueError(f"--out {out} exists; pass --resume to continue it or choose a new path")

    torch.set_num_threads(1)
    set_random_seed(cfg.seed)
    make_env(cfg.scenario, cfg.env).close()  # validates the env kwargs before writing anything

    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
        venv_raw = _vec_env(cfg)
        ck = latest_checkpoint(out) if resume else None
        if ck is not None:
            steps_done, path = ck
            vn_path = out / "checkpoints" / f"vecnormalize_{steps_done}_steps.pkl"
            try:
                venv = VecNormalize.load(str(vn_path), venv_raw)
                model = cls.load(path, env=venv, device="cpu")
                if cfg.algo in _OFF_POLICY:
                    model.load_replay_buffer(
                        out / "checkpoints" / f"replay_buffer_{steps_done}_steps.pkl"
                    )
            except Exception as exc:  # a truncated or foreign file
                raise ValueError(f"corrupt checkpoint {path}: {type(exc).__name__}: {exc}") from exc
            model.num_timesteps = steps_done
        else:
            if not resume:
                _write_yaml(out / "config.yml", cfg.to_dict())
                _write_yaml(out / "args.yml", args or {})
                (out / "command.txt").write_text((command or " ".join(sys.argv)) + "\n")
                (out / "versions.json").write_text(json.dumps(_versions(), indent=2) + "\n")
            venv = VecNormalize(
                venv_raw, norm_obs=True, norm_reward=True, gamma=cfg.hyperparams.get("gamma", 0.99)
            )
            policy = "MlpPolicy"
            model = cls(
                policy, venv, seed=cfg.seed, device="cpu", verbose=0,
                tensorboard_log=str(out / "tb"), **cfg.hyperparams,
            )  # fmt: skip
    except BaseException:
        if created and not resume:
            shutil.rmtree(out, ignore_errors=True)
        raise

    model.set_logger(configure(str(out / "tb"), ["csv", "tensorboard"]))
    eval_seeds = [cfg.seed * 1000 + 100_000 + i for i in range(cfg.eval_episodes)]
    callbacks = [
        EpisodeLogCallback(out / "episodes.csv"),
        FixedSeedEvalCallback(
            lambda: make_env(cfg.scenario, cfg.env),
            eval_seeds,
            cfg.eval_freq,
            out / "best",
            out / "eval.csv",
        ),
        CheckpointCallback(cfg.eval_freq, lambda m: _save_checkpoint(m, out)),
    ]
    if progress:
        callbacks.append(ProgressCallback(cfg.steps))

    remaining = cfg.steps - int(model.num_timesteps)
    t0 = time.perf_counter()
    interrupted = False
    if remaining > 0:
        try:
            model.learn(
                total_timesteps=remaining, callback=CallbackList(callbacks),
                reset_num_timesteps=False, progress_bar=False,
            )  # fmt: skip
        except KeyboardInterrupt:
            interrupted = True
            path = _save_checkpoint(model, out)
            print(
                f"\ninterrupted: checkpoint {path} written; continue with --resume", file=sys.stderr
            )
    wall = time.perf_counter() - t0

    if interrupted:
        raise KeyboardInterrupt
    model.save(out / "model.zip")
    model.get_vec_normalize_env().save(str(out / "vecnormalize.pkl"))
    final_eval = callbacks[1].evaluate()
    if not (out / "best" / "model.zip").exists():
        (out / "best").mkdir(exist_ok=True)
        model.save(out / "best" / "model.zip")
        model.get_vec_normalize_env().save(str(out / "best" / "vecnormalize.pkl"))
    _plot_curve(out)
    prev = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    summary = {
        "algo": cfg.algo, "scenario": cfg.scenario, "preset": cfg.preset, "seed": cfg.seed,
        "steps": int(model.num_timesteps),
        "wall_time_s": float(prev.get("wall_time_s", 0.0)) + wall,
        "final_eval": final_eval,
        "best_eval_mean_reward": float(callbacks[1].best_reward),
        "eval_seeds": eval_seeds,
    }  # fmt: skip
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return TrainResult(out, summary)

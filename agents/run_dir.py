"""A training run directory: its layout, its config, its versions and its envs.

Layout (everything needed to rebuild the deployed policy; written by :func:`agents.train.train`,
read by :mod:`agents.policy`)::

    config.yml          resolved TrainConfig (algo, scenario, preset, steps, seed, ...)
    args.yml            the command-line arguments; command.txt the command line
    versions.json       versions, git commit, the CPU and its kernels (agents/provenance.py)
    model.zip           final model            vecnormalize.pkl  its observation statistics
    best/model.zip      best model by fixed-seed evaluation, best/vecnormalize.pkl
    checkpoints/        periodic model, replay buffer (off-policy) and VecNormalize
    episodes.csv        every training episode: steps, reward, peak |dy_S|
    eval.csv            every evaluation: steps, mean reward, peak |dy_S|, failures
    training_curve.png  the two curves above
    tb/                 TensorBoard logs
    summary.json        totals, wall time, final and best evaluation

The envs of a run: :func:`make_env` (one LaneKeep-v0, as the evaluation and the deployed
policy see it) and :func:`make_training_env` (the ``n_envs`` training envs as an SB3
``VecEnv``, backend ``TrainConfig.vec_env``). Both backends give, at the end of each
episode, SB3's ``Monitor`` record ``info["episode"] = {"r", "l", "t"}`` (raw return, length
[steps], wall time [s]) plus ``"peak_dy_S_m"``, the episode's peak |dy_S| [m] over its
steps.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml

from lanekeep_env import ENV_ID

from .config import VEC_ENVS, TrainConfig

__all__ = [
    "ENV_ID",
    "PeakDySWrapper",
    "checkpoint_file",
    "eval_env_factory",
    "eval_vec_env_factory",
    "latest_checkpoint",
    "load_run_config",
    "make_env",
    "make_training_env",
]

_CKPT = re.compile(r"model_(\d+)_steps\.zip$")


def make_env(scenario: str, env_kwargs: dict[str, Any]) -> gym.Env:
    """One LaneKeep-v0 env (a ValueError names a bad env kwarg)."""
    import lanekeep_env  # noqa: F401  (registers the env)

    return gym.make(ENV_ID, scenario=scenario, **env_kwargs)


def _eval_env_args(cfg: TrainConfig) -> tuple[str, dict[str, Any]]:
    """The evaluation's scenario, and its env kwargs over the training ones."""
    return cfg.eval_scenario or cfg.scenario, {**cfg.env, **cfg.eval_env}


def eval_env_factory(cfg: TrainConfig):
    """A function returning one env of the run's periodic evaluation."""
    scenario, kwargs = _eval_env_args(cfg)
    return lambda: make_env(scenario, kwargs)


def eval_vec_env_factory(cfg: TrainConfig):
    """A function of ``n`` returning ``n`` envs of the run's periodic evaluation side by
    side (:class:`lanekeep_env.vector_env.LaneKeepVectorEnv`; env ``i`` reset with seed
    ``s_i`` runs the episode of :func:`eval_env_factory`'s env reset with ``s_i``)."""
    from lanekeep_env.vector_env import LaneKeepVectorEnv

    scenario, kwargs = _eval_env_args(cfg)
    return lambda n: LaneKeepVectorEnv(n, scenario, **kwargs)


class PeakDySWrapper(gym.Wrapper):
    """Adds ``"peak_dy_S_m"`` (max |info["dy_S"]| over the episode's steps [m]) to the
    ``info["episode"]`` record of the SB3 ``Monitor`` it wraps."""

    def reset(self, **kwargs):
        self._peak = 0.0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._peak = max(self._peak, abs(float(info["dy_S"])))
        if "episode" in info:
            info["episode"]["peak_dy_S_m"] = self._peak
        return obs, reward, terminated, truncated, info


def make_training_env(cfg: TrainConfig):
    """The ``cfg.n_envs`` training envs as an SB3 ``VecEnv`` (without VecNormalize).

    ``cfg.vec_env``: ``"batched"`` the compiled batch of
    :class:`lanekeep_env.sb3_vec_env.SB3VecEnv`, ``"dummy"`` a ``DummyVecEnv`` of
    gymnasium-made envs (each with gymnasium's checker wrappers and SB3's ``Monitor``).
    Env ``i`` is seeded ``cfg.seed + i`` at the first reset in both; with the same actions
    they give the same observations, rewards and episode records, bit for bit.
    """
    if cfg.vec_env == "batched":
        from lanekeep_env.sb3_vec_env import SB3VecEnv

        return SB3VecEnv(cfg.n_envs, cfg.scenario, seed=cfg.seed, **cfg.env)
    if cfg.vec_env == "dummy":
        from stable_baselines3.common.env_util import make_vec_env

        return make_vec_env(
            lambda: make_env(cfg.scenario, cfg.env),
            n_envs=cfg.n_envs,
            seed=cfg.seed,
            wrapper_class=PeakDySWrapper,
        )
    raise ValueError(f"vec_env must be one of {', '.join(VEC_ENVS)}, got {cfg.vec_env!r}")


def load_run_config(run_dir: Path) -> TrainConfig:
    """The ``config.yml`` of a run directory (clear errors for missing or corrupt files)."""
    run_dir = Path(run_dir)
    path = run_dir / "config.yml"
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory {run_dir} does not exist")
    if not path.exists():
        raise FileNotFoundError(f"{run_dir} is not a run directory: no config.yml")
    from lanekeep_env.scenarios import get_scenario

    try:
        data = yaml.safe_load(path.read_text())
        if not isinstance(data, dict):
            got = "an empty file" if data is None else f"a {type(data).__name__}"
            raise ValueError(f"expected a mapping of config keys, got {got}")
        cfg = TrainConfig.from_dict(data)
        if not isinstance(cfg.env, dict) or not isinstance(cfg.eval_env, dict):
            raise ValueError("env and eval_env must be mappings of scenario fields")
        get_scenario(cfg.scenario, **cfg.env)  # the env kwargs, checked here: the file is named
        scenario, kwargs = _eval_env_args(cfg)
        get_scenario(scenario, **kwargs)
        return cfg
    except (yaml.YAMLError, TypeError, ValueError) as exc:
        raise ValueError(f"corrupt run config {path}: {exc}") from None


def checkpoint_file(run_dir: Path, kind: str, steps: int) -> Path:
    """``checkpoints/<kind>_<steps>_steps.<ext>`` of a run: ``kind`` is ``model`` (.zip),
    ``vecnormalize``, ``replay_buffer`` (.pkl) or ``state`` (.json, the wall time)."""
    ext = {"model": "zip", "vecnormalize": "pkl", "replay_buffer": "pkl", "state": "json"}
    if kind not in ext:
        raise ValueError(f"kind must be one of {', '.join(ext)}, got {kind!r}")
    return Path(run_dir) / "checkpoints" / f"{kind}_{int(steps)}_steps.{ext[kind]}"


def checkpoint_steps(run_dir: Path) -> list[int]:
    """The step counts of the complete checkpoints of a run (those with a model file), sorted."""
    steps = []
    for p in (Path(run_dir) / "checkpoints").glob("model_*_steps.zip"):
        m = _CKPT.search(p.name)
        if m:
            steps.append(int(m.group(1)))
    return sorted(steps)


def latest_checkpoint(run_dir: Path) -> tuple[int, Path] | None:
    """(steps, path) of the newest ``checkpoints/model_<steps>_steps.zip``, or None."""
    found = []
    for p in (Path(run_dir) / "checkpoints").glob("model_*_steps.zip"):
        m = _CKPT.search(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return max(found) if found else None

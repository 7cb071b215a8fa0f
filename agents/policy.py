"""A trained run directory as a :class:`~lanekeep_env.controller.Controller`.

The deployed path of a learned policy, reproduced from the run directory alone:

1. raw measurements ``y_k`` (by signal name) and the policy's own past commands build the
   observation ``o_k`` exactly as the env does (:class:`lanekeep_env.observation.ObservationBuilder`
   with the run's env config);
2. VecNormalize: ``o_n = clip((o_k - mean) / sqrt(var + eps), -clip_obs, clip_obs)``;
3. the deterministic actor: PPO's Gaussian mean, SAC's ``tanh(mean)``, TD3's actor;
4. SB3's action post-processing to the Box [-1, 1] (PPO clips; SAC/TD3 unscale, identity here);
5. the env: ``delta = delta_max * clip(a, -1, 1)`` [rad].

Its LTI form (:meth:`LearnedController.lti`) is the linearization of that path at the lane
centre (:mod:`agents.linearize`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import control as ct
import numpy as np

from lanekeep_env.controller import Controller, check_command
from lanekeep_env.observation import ObservationBuilder
from lanekeep_env.params import SensorGeometry

from .config import ALGOS, TrainConfig, algo_class
from .run_dir import load_run_config, make_env

__all__ = ["DeployedPolicy", "LearnedController", "load_deployed"]


@dataclass
class DeployedPolicy:
    """Everything of the deployed map obs -> action, loaded from a run directory.

    Attributes
    ----------
    model : stable_baselines3 BaseAlgorithm
        The trained model (on the CPU).
    obs_mean, obs_var : ndarray
        VecNormalize running statistics of the observation.
    clip_obs, epsilon : float
        VecNormalize clipping bound and epsilon.
    builder : ObservationBuilder
        The env's observation builder for this run's env config (n = 1).
    delta_max : float
        The env's steering command scale [rad].
    dt : float
        The env's control period [s].
    config : TrainConfig
    d_s, d_t : float
        The env's sensor positions ahead of / behind the CG [m].
    """

    model: object
    obs_mean: np.ndarray
    obs_var: np.ndarray
    clip_obs: float
    epsilon: float
    builder: ObservationBuilder
    delta_max: float
    dt: float
    config: TrainConfig
    d_s: float = 1.96
    d_t: float = 2.84

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """VecNormalize's observation transform (step 2)."""
        o = (np.asarray(obs, dtype=np.float64) - self.obs_mean) / np.sqrt(
            self.obs_var + self.epsilon
        )
        return np.clip(o, -self.clip_obs, self.clip_obs)

    def action(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action in [-1, 1] for a raw env observation (steps 2-4), via SB3."""
        # the env hands the policy float32 observations: round alike, then normalize
        o = self.normalize(np.asarray(obs, dtype=np.float32)).astype(np.float32)
        a, _ = self.model.predict(o, deterministic=True)
        return np.asarray(a, dtype=np.float64)

    def delta(self, obs: np.ndarray) -> float:
        """Commanded steering angle [rad] for a raw env observation (steps 2-5)."""
        a = float(np.squeeze(self.action(obs)))
        return self.delta_max * min(1.0, max(-1.0, a))


def _trained_by(model_path: Path, exclude: str) -> str | None:
    """The algorithm (other than ``exclude``) whose class loads ``model_path``, if any."""
    for algo in ALGOS:
        if algo == exclude:
            continue
        try:
            algo_class(algo).load(model_path, device="cpu")
        except Exception:
            continue
        return algo
    return None


def load_deployed(run_dir: Path, which: str = "best") -> DeployedPolicy:
    """Load the deployed policy of a run: ``which`` is ``"best"`` or ``"final"``."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    if which not in ("best", "final"):
        raise ValueError(f"which must be 'best' or 'final', got {which!r}")
    base = run_dir / "best" if which == "best" else run_dir
    model_path, vn_path = base / "model.zip", base / "vecnormalize.pkl"
    for p in (model_path, vn_path):
        if not p.exists():
            raise FileNotFoundError(f"missing {p} (is the run finished?)")
    env = make_env(cfg.scenario, cfg.env)
    u = env.unwrapped
    b = u.observation_builder
    builder = ObservationBuilder(b.signals, b.history, b.command_history, b.delta_max, b.dt)
    delta_max, dt = float(u.delta_max), float(u.dt)
    try:
        model = algo_class(cfg.algo).load(model_path, device="cpu")
    except Exception as exc:
        other = _trained_by(model_path, exclude=cfg.algo)
        if other is not None:  # the file is fine: config.yml names another algorithm
            raise ValueError(
                f"{run_dir / 'config.yml'} says algo {cfg.algo}, but {model_path} is a "
                f"{other} model: was config.yml edited?"
            ) from None
        raise ValueError(f"corrupt model file {model_path}: {type(exc).__name__}: {exc}") from None
    shape = getattr(model.observation_space, "shape", None)
    if shape != (builder.dim,):
        raise ValueError(
            f"{run_dir / 'config.yml'} and {model_path} disagree: the config's env gives "
            f"observations of size {builder.dim}, the model takes {shape} (observe, history or "
            "command_history changed: was config.yml edited?)"
        )
    bad = [
        name
        for name, t in model.policy.state_dict().items()
        if t.is_floating_point() and not bool(t.isfinite().all())
    ]
    if bad:
        raise ValueError(
            f"{model_path}: the policy's weights are not finite (NaN or inf in "
            f"{', '.join(bad[:4])}{', ...' if len(bad) > 4 else ''}): training diverged, or "
            "the file was changed"
        )
    try:
        vn = VecNormalize.load(str(vn_path), DummyVecEnv([lambda: env]))
    except Exception as exc:
        raise ValueError(
            f"corrupt normalization file {vn_path}: {type(exc).__name__}: {exc}"
        ) from None
    stats = (vn.obs_rms.mean, vn.obs_rms.var, vn.clip_obs, vn.epsilon)
    if not all(bool(np.isfinite(x).all()) for x in stats):
        raise ValueError(f"{vn_path}: the observation statistics are not finite (NaN or inf)")
    if vn.obs_rms.mean.shape != (builder.dim,):
        raise ValueError(
            f"{vn_path}: observation size {vn.obs_rms.mean.shape} does not match the env's "
            f"({builder.dim},)"
        )
    return DeployedPolicy(
        model=model,
        obs_mean=np.asarray(vn.obs_rms.mean, dtype=np.float64),
        obs_var=np.asarray(vn.obs_rms.var, dtype=np.float64),
        clip_obs=float(vn.clip_obs),
        epsilon=float(vn.epsilon),
        builder=builder,
        delta_max=delta_max,
        dt=dt,
        config=cfg,
        d_s=float(u.scenario.d_s),
        d_t=float(u.scenario.d_t),
    )


class LearnedController(Controller):
    """A trained RL steering policy (a run directory) as a controller.

    Its inputs are the run's observed signals; it keeps its own observation history (the
    env's exact construction) and its past commands. Its LTI form is the linearization at
    the lane centre (Delta y = 0, straight road, zero history) at speed v.
    """

    def __init__(self, run_dir: Path | str, which: str = "best") -> None:
        self.run_dir = Path(run_dir)
        self.policy = load_deployed(self.run_dir, which)
        self.name = str(run_dir)
        self.inputs = tuple(self.policy.builder.signals)
        #: The sensor positions the policy was trained with (analyses place S and T there).
        self.required_geometry = SensorGeometry(d_s=self.policy.d_s, d_t=self.policy.d_t)
        #: Its command clip (PPO's action clip; a tanh squash reaches it only in float
        #: rounding, deep in saturation).
        self.output_limit = float(self.policy.delta_max)
        self._started = False
        self._last = 0.0
        self._lti_cache: dict[float, ct.StateSpace] = {}

    def describe(self) -> str:
        c = self.policy.config
        return f"learned {c.algo.upper()} policy ({c.preset}, {c.steps} steps, seed {c.seed})"

    def reset(self, *, v: float, dt: float) -> None:
        if not math.isclose(dt, self.policy.dt, rel_tol=1e-9):
            raise ValueError(f"dt: policy {self.name} was trained at dt={self.policy.dt}, got {dt}")
        self._started = False
        self._last = 0.0

    def act(self, y: Mapping[str, float]) -> float:
        b = self.policy.builder
        obs = b.step(y, self._last) if self._started else b.reset(y)
        self._started = True
        self._last = check_command(self.policy.delta(obs))
        return self._last

    def batch(self, n: int, *, v: float, dt: float):
        """Vectorized :meth:`Controller.batch`: one batched observation builder and one
        actor call for all ``n`` rows per step (the deployed path of :meth:`act`)."""
        self.reset(v=v, dt=dt)  # checks dt
        p = self.policy
        b = p.builder
        builder = ObservationBuilder(b.signals, b.history, b.command_history, b.delta_max, b.dt, n)
        rows = np.arange(int(n))
        state = {"last": None}

        def act(y: Mapping[str, np.ndarray]) -> np.ndarray:
            Y = np.stack([np.asarray(y[s], dtype=float) for s in builder.signals], axis=1)
            if state["last"] is None:
                builder.reset_rows(rows, Y)
                obs = builder.buffer
            else:
                obs = builder.push(Y, state["last"])
            a = np.asarray(p.action(obs), dtype=np.float64).reshape(len(rows))
            delta = p.delta_max * np.clip(a, -1.0, 1.0)
            if not np.isfinite(delta).all():
                raise ValueError(f"{self.name}: non-finite steering command")
            state["last"] = delta
            return delta

        return act

    def linearization(self, v: float):
        """The :class:`agents.linearize.Linearization` at speed ``v`` (cached)."""
        from .linearize import linearize

        return linearize(self.policy, v)

    def lti(self, v: float) -> ct.StateSpace:
        v = float(v)
        if v not in self._lti_cache:
            self._lti_cache[v] = self.linearization(v).controller
        return self._lti_cache[v]

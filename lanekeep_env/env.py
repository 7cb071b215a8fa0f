"""``lanekeep/LaneKeep-v0``: automatic highway steering of the paper's linear car model.

Description
-----------
A car (single-track model, eq. 1, Table 1) with a third-order steering actuator (eq. 8)
follows a lane whose curvature ``rho_ref`` steps between circular arcs (eq. 10:
``|rho_ref| = 0.2 g / v^2``). The continuous plant is
:func:`lanekeep_env.plant.lateral_plant_ss`, the same model the analysis uses, sampled
exactly (zero-order hold, matrix exponential, :mod:`lanekeep_env.discretize`) at the
control period ``dt`` (default 0.02 s) with the steering command and the curvature held
over each step. Adhesion ``mu``, speed ``v``, actuator bandwidth and the road are drawn per
episode from a :class:`~lanekeep_env.scenarios.Scenario` (presets ``nominal``, ``extreme``,
``train``); ``mu`` may step abruptly and ``v`` may ramp (braking / accelerating, plant
re-discretized per step on a fine speed grid). Steering-angle and steering-rate limits act
on the command before the hold (with them inactive the env is exactly the linear model).

Sign conventions: ``dy`` is the lateral displacement of the car from the lane centre,
positive to the left; ``rho_ref > 0`` is a left curve; ``delta > 0`` steers left. A
stabilizing displacement feedback is ``delta = -C dy_S`` with ``C > 0``.

Action Space
------------
``Box(-1, 1, (1,), float32)``: the normalized steering command ``a``; the commanded
front-wheel angle is ``delta_cmd = delta_max * clip(a, -1, 1)`` [rad] (values outside
[-1, 1] are clipped: that is the angle limit). The applied command ``delta`` also obeys the
rate limit ``|delta_k - delta_{k-1}| <= delta_rate_max * dt``. A NaN or infinite action
raises ``ValueError``.

Observation Space
-----------------
``Box(-1000, 1000, (dim,), float32)``, defined by
:class:`lanekeep_env.observation.ObservationBuilder`
(``env.unwrapped.observation_builder``): for each observed signal (``Scenario.observe``,
default ``dy_S, r, v, rho_ref``) the current and ``history`` past noisy measurements,
then the ``command_history`` past commands, each as ``(raw - offset) / scale``: the offsets
and scales of the signal table :mod:`lanekeep_env.signals` (entries ``<name>[k-i]``), and
offset 0, scale ``delta_max`` for the past commands ``delta[k-i]`` [rad], i = 1..H_u:

{signal_table}

Order: all signals at lag 0, then all at lag 1, ..., lag ``history``, then the commands;
``observation_builder.names`` lists the entries, ``.linear_map()`` is the exact linear
map as a discrete StateSpace. Values are not clipped: the bound +-1000 cannot be reached
in a valid config (|rho_ref| <= 2 * 0.2 g / (1 m/s)^2 = 3.9 1/m -> 785, noise is bounded at
3.7 sigma; dy_S would have to reach 150 m, i.e. a heading error above 3.6 rad with the
point ``d_lane`` (at most 40 m from S) still within ``lane_margin`` <= 5 m).

Rewards
-------
``r = 1 / (1 + c)`` in (0, 1] with ``c`` a weighted sum of squares of ``dy_S / 0.15 m``,
excess lateral acceleration ``(ay_S - v^2 rho_ref) / 0.2 g``, jerk ``/ 2 m/s^3`` and
steering rate ``/ 0.5 rad/s`` (:mod:`lanekeep_env.reward`). Positive at every step, so
ending an episode early never pays.

Episode End
-----------
Termination (lane departure): ``|dy_CG + d_lane dpsi| > lane_margin`` after a step, the
true displacement of a fixed point of the car, ``d_lane`` ahead of the CG (default 1.96 m,
the front bumper of the Table 1 car; lane margin default 0.6 m), by the exact linear
kinematics that define ``dy_S`` (eq. 9) with ``d_s`` replaced by ``d_lane``. It does not
depend on the sensor position ``d_s``: an env built with a long virtual look-ahead (e.g.
``d_s = 16.9`` m, the paper's Case I) ends when the car leaves the lane, not when the
point 16.9 m ahead does. The reward is on ``dy_S``. Truncation: internal, after
``episode_steps`` steps (default 1000 = 20 s); the env is registered without a
TimeLimit wrapper.

Arguments
---------
``gymnasium.make("lanekeep/LaneKeep-v0", scenario="nominal", render_mode=None, **overrides)``:
``scenario`` a preset name (``nominal``, ``extreme``, ``train``), a
:class:`~lanekeep_env.scenarios.Scenario` or a dict; ``overrides`` any Scenario field
(e.g. ``v_range=(30, 30)``, ``dt=0.01``, ``observe=("dy_S",)``); ids
``lanekeep/LaneKeep-<preset>-v0`` select a preset. ``reset(options=...)`` may fix episode
values: any :class:`~lanekeep_env.scenarios.Episode` field (``v0``, ``mu0``,
``bandwidth_hz``, ``dy0``, ``rho_events``, ``mu_events``, ``accel``, ...).

Info
----
Each step and at reset, the true signals ``dy_S, dy_T, dy_CG, dpsi, r, beta, ay_S``
[m, rad, rad/s, m/s^2], ``delta`` (applied command), ``delta_cmd`` (before the rate
limit), ``delta_f`` (front-wheel angle) [rad], ``mu``, ``rho_ref`` [1/m], ``v`` [m/s],
``t`` [s] (the rows :data:`lanekeep_env.kernel.INFO`), and ``info["measured"]``: the noisy
measurements of all signals of the table :mod:`lanekeep_env.signals` by name (what a
classical controller reads).

Implementation: one step is one call of the compiled kernel of :mod:`lanekeep_env.kernel`
(numba) with N = 1, the kernel the vector env runs with N envs; episodes and noise come
from the PCG64 stream of ``np_random`` (see :attr:`LaneKeepEnv.np_random`).

Unwrapped attributes: ``dt`` [s], ``delta_max`` [rad], ``scenario``, ``observation_builder``,
``episode`` (the drawn :class:`~lanekeep_env.scenarios.Episode`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding

from .discretize import N_STATES
from .kernel import INFO, O_MEAS, O_REW, Batch
from .observation import ObservationBuilder
from .params import ACTUATOR_HZ_RANGE, MU_RANGE, V_RANGE
from .plant import PLANT_STATES
from .requirements import REQUIREMENTS
from .road import ROAD_TYPES
from .scenarios import MAX_EPISODE_STEPS, Episode, Scenario, _num, get_scenario
from .signals import rst_table

__all__ = [
    "OBS_BOUND",
    "OPTION_RANGES",
    "LaneKeepEnv",
    "apply_episode_options",
    "initial_state",
    "parse_action",
    "parse_actions",
]
__doc__ = __doc__.replace(
    "{signal_table}", rst_table(("name", "unit", "offset", "scale", "description"))
)

#: Bound of the observation box (normalized units).
OBS_BOUND = 1000.0
_DYCG = PLANT_STATES.index("dy_CG")


def info_function(
    names: tuple[str, ...], measured: tuple[str, ...], offset: int
) -> Callable[[Sequence[float]], dict[str, Any]]:
    """``f(vals) -> {names[i]: vals[i], ..., "measured": {measured[j]: vals[offset + j]}}``.

    The single env's info of one step from the list of its output rows. ``f`` is one dict
    display with constant keys, compiled once per env from the names (their ``repr``): at
    about 0.9 us it takes half the time of ``dict(zip(names, vals))`` with the measurements'
    dict, and the single env steps about 1.2 times as fast (``benchmarks/env_ab.py``). The
    vector env keeps ``dict(zip(...))`` over the rows of its output block: with ``f`` it
    was 0.4-1.2 % slower at N = 1024 (the rows' views cost the same either way).
    """
    for k in (*names, *measured):
        if not isinstance(k, str):
            raise TypeError(f"info names must be strings, got {k!r}")
    rows = ", ".join(f"{k!r}: v[{i}]" for i, k in enumerate(names))
    meas = ", ".join(f"{k!r}: v[{offset + j}]" for j, k in enumerate(measured))
    return eval(f"lambda v: {{{rows}, 'measured': {{{meas}}}}}", {})


def parse_action(action: Any) -> float:
    """The single env's action (shape (1,)) as a float, checked as :func:`parse_actions`
    does; the common case (a finite float array of shape (1,)) without building an array."""
    if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
        a = float(action[0])
        if math.isfinite(a):
            return a
    return float(parse_actions(action, (1,))[0])


def parse_actions(action: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as a float64 array of exactly ``shape``, or a ``ValueError`` naming the
    expected shape: real numbers only (no strings, complex or object arrays), no reshaping
    of a wrong shape, every entry finite."""
    if type(action) is np.ndarray and action.shape == shape and action.dtype.kind == "f":
        if np.isfinite(action).all():
            return action.astype(np.float64).reshape(-1)
    arr = None
    if not isinstance(action, (str, bytes)):
        try:
            arr = np.asarray(action)
        except (TypeError, ValueError):
            arr = None
    if arr is None or arr.dtype.kind not in "fiu":
        kind = "none" if arr is None else str(arr.dtype)
        raise ValueError(
            f"action must be a real float array of shape {shape}, got {kind}: {action!r}"
        )
    if arr.shape != tuple(shape):
        raise ValueError(f"action must have shape {tuple(shape)}, got shape {arr.shape}")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        bad = np.flatnonzero(~np.isfinite(arr.reshape(-1))).tolist()
        raise ValueError(f"action must be finite, got {action!r} (non-finite at {bad})")
    return arr.reshape(-1)


#: Ranges of the ``reset(options=...)`` episode fields: those the scenario fields they
#: override may take (:class:`~lanekeep_env.scenarios.Scenario`: ``v_bounds`` [1, 80] m/s,
#: ``accel_range`` [0, 15] m/s^2, ``bandwidth_hz_range`` [1, 50] Hz, ``dy0_max`` 0.5 m);
#: curvatures up to ``curve_scale`` 2 x 0.2 g / v^2 at 1 m/s [1/m].
OPTION_RANGES: dict[str, tuple[float, float]] = {
    "v0": V_RANGE,
    "accel": (-15.0, 15.0),
    "bandwidth_hz": ACTUATOR_HZ_RANGE,
    "dy0": (-0.5, 0.5),
    "rho": (-2.0 * REQUIREMENTS.a_ref_max, 2.0 * REQUIREMENTS.a_ref_max),
}


def _option_step(name: str, value: Any) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer, float)):
        raise ValueError(f"options: {name} must be an integer step, got {value!r}")
    if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
        raise ValueError(f"options: {name} must be an integer step, got {value!r}")
    if abs(value) > MAX_EPISODE_STEPS:  # longer than any episode (and than a C long)
        raise ValueError(
            f"options: {name} must be at most {MAX_EPISODE_STEPS} (the longest "
            f"episode), got {value!r}"
        )
    return int(value)


def apply_episode_options(ep: Episode, options: Mapping[str, Any] | None) -> Episode:
    """``ep`` with fields replaced from ``reset(options=...)``, each validated: finite and
    in :data:`OPTION_RANGES` (``mu0`` and ``mu_events`` in MU_RANGE, event steps >= 1,
    ``road`` a known road type); a ``ValueError`` names the option."""
    if not options:
        return ep
    known = {f.name for f in dataclasses.fields(Episode)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"options: unknown key(s) {unknown}; allowed: {sorted(known)}")
    o = dict(options)
    for key in ("v0", "accel", "bandwidth_hz", "dy0"):
        if key in o:
            o[key] = _num(f"options: {key}", o[key], *OPTION_RANGES[key])
    if "mu0" in o:
        o["mu0"] = _num("options: mu0 (road adhesion)", o["mu0"], *MU_RANGE)
    for key in ("accel_start", "accel_end"):
        if key in o:
            o[key] = _option_step(key, o[key])
            if o[key] < 0:
                raise ValueError(f"options: {key} must be >= 0, got {o[key]}")
    for key in ("rho_events", "mu_events"):
        if key in o:
            try:
                pairs = [(k, x) for k, x in o[key]]
            except (TypeError, ValueError):
                raise ValueError(
                    f"options: {key} must be (step, value) pairs, got {o[key]!r}"
                ) from None
            lo, hi = OPTION_RANGES["rho"]
            events = []
            for k, x in pairs:
                k = _option_step(f"{key} step", k)
                if k < 1:
                    raise ValueError(f"options: {key} steps must be >= 1, got {k}")
                if key == "mu_events":
                    x = _num(f"options: {key} value (mu)", x, *MU_RANGE)
                else:
                    x = _num(f"options: {key} value", x, lo, hi)
                events.append((k, x))
            o[key] = tuple(sorted(events))
    if "road" in o and o["road"] not in ROAD_TYPES:
        raise ValueError(f"options: road must be one of {ROAD_TYPES}, got {o['road']!r}")
    return dataclasses.replace(ep, **o)


def initial_state(ep: Episode) -> np.ndarray:
    """Plant state at reset: on a straight, offset ``dy0`` [m], everything else zero."""
    x = np.zeros(N_STATES)
    x[_DYCG] = ep.dy0
    return x


class LaneKeepEnv(gym.Env):
    """Lane keeping with the paper's linear car model (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array", "human"], "render_fps": 50}

    def __init__(
        self,
        scenario: str | Scenario | Mapping[str, Any] = "nominal",
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        self.scenario: Scenario = get_scenario(scenario, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        sc = self.scenario
        self.dt: float = sc.dt
        self.delta_max: float = sc.delta_max
        self.metadata = {**self.metadata, "render_fps": round(1.0 / sc.dt)}
        self.observation_builder = ObservationBuilder(
            sc.observe, sc.history, sc.command_history, sc.delta_max, sc.dt
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = gym.spaces.Box(
            -OBS_BOUND, OBS_BOUND, (self.observation_builder.dim,), np.float32
        )
        self.episode: Episode | None = None
        self._renderer = None
        self._ended: bool | None = False  # None: ended and warned
        self._last: dict[str, Any] | None = None
        self._batch = Batch(sc, 1)
        self._row0 = np.zeros(1, dtype=np.int64)
        _, self._out = self._batch.new_outputs()
        self._out_col = self._out[:, 0]  # a view: outputs, termination, truncation
        self._term_row = self._batch.out_rows
        self._measured = self._batch.measured
        #: the info of one output block (the list of its rows): INFO, then the measurements
        self._info = info_function(INFO, self._measured, O_MEAS)
        self._obs_shape = (1, self.observation_builder.dim)
        self._rng_live = False  # the kernel holds the stream of np_random (see np_random)

    # ------------------------------------------------------------------ generator
    def _generator(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    @property
    def np_random(self) -> np.random.Generator:
        """The env's generator (PCG64). Episodes and noise are drawn from its stream by the
        compiled kernel, which holds the stream during an episode: reading this attribute
        writes the kernel's position back into the generator, and the next ``reset`` starts
        from the generator's state then (including any draws made from it meanwhile; the
        unused rest of the episode's noise block is then not skipped)."""
        g = self._generator()
        if self._rng_live:
            self._batch.store_state(0, g)
            self._rng_live = False
        return g

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self._np_random, self._np_random_seed = value, -1
        self._rng_live = False

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None or not self._rng_live:
            self._batch.set_state(0, self._generator())
            self._rng_live = True
        fn = (lambda i, ep: apply_episode_options(ep, options)) if options else None
        obs, out = self._batch.reset(self._row0, fn)
        self.episode = self._batch.episode(0)
        self._last = info = self._info(out.ravel().tolist())
        self._ended = False
        if self.render_mode is not None and self._renderer is None:
            from .render import LaneKeepRenderer

            self._renderer = LaneKeepRenderer(self)  # records from the start of the episode
        if self._renderer is not None:
            self._renderer.reset()
            self._renderer.record(info)
        if self.render_mode == "human":
            self.render()
        return obs[0], info

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        if self._ended is True:  # once per episode, as Gymnasium's checker does
            gym.logger.warn(
                "step() called after the episode ended (terminated or truncated): "
                "the model keeps integrating, but call reset() to start a new "
                "episode"
            )
            self._ended = None
        obs = np.empty(self._obs_shape, dtype=np.float32)  # fresh; out is reused
        self._batch.step_one(parse_action(action), obs, self._out)
        vals = self._out_col.tolist()
        self._last = info = self._info(vals)
        if self._renderer is not None:
            self._renderer.record(info)
        if self.render_mode == "human":
            self.render()
        terminated, truncated = vals[self._term_row] != 0.0, vals[self._term_row + 1] != 0.0
        if self._ended is False:
            self._ended = terminated or truncated
        return obs[0], vals[O_REW], terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; use render_mode='rgb_array'")
            return None
        from .render import LaneKeepRenderer

        if self._renderer is None:
            self._renderer = LaneKeepRenderer(self)
            if self._last is not None:
                self._renderer.record(self._last)
        frame = self._renderer.frame()
        if self.render_mode == "human":
            self._renderer.show(frame)
            return None
        return frame

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

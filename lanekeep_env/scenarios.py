"""Scenario configs of the lane-keeping env and the per-episode sampler shared by all envs.

A :class:`Scenario` is a frozen, validated, JSON-serializable config (``to_dict`` /
``from_dict``). The compiled kernel (:func:`lanekeep_env.kernel.sample_into`) turns a
scenario and an env's random stream into one :class:`Episode` (speed, acceleration phase,
actuator bandwidth, adhesion and road events), the same for the single and the vector
env, so that the same seed gives the same episodes.

Presets (:data:`SCENARIOS`, :func:`get_scenario`):

``nominal``
    One curvature step of ``0.2 g / v^2`` (eq. 10) at a random time in 1-5 s with a
    random sign; constant v in 10-40 m/s and constant mu in 0.5-1 per episode; actuator
    bandwidth 5-10 Hz. The paper's nominal case: |dy_S| <= 0.15 m required.
``extreme``
    Left-maximum to right-maximum curvature (a step of ``2 rho_max``, no straight between)
    with a concurrent abrupt mu step, and strong braking or accelerating (2-6 m/s^2 for
    3 s, at a random time). The paper's extreme case: |dy_S| <= 0.3 m required.
``train``
    A randomized mixture for learning: straight, 1-3 curvature steps or a reversal
    (equally likely), 0-2 mu steps, a braking/accelerating phase in 30 % of the episodes,
    an initial offset of up to 0.1 m.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .controller import SIGNALS
from .params import ACTUATOR_HZ_RANGE, D_S_RANGE, MU_RANGE, V_RANGE
from .requirements import REQUIREMENTS
from .road import ROAD_TYPES
from .signals import signal as _signal

__all__ = [
    "SCENARIOS",
    "Episode",
    "Scenario",
    "get_scenario",
    "ramp_speed",
]


#: the longest episode a scenario may have [steps] (also bounds event steps of reset options)
MAX_EPISODE_STEPS = 10**7


def _num(name: str, value: Any, lo: float, hi: float, *, lo_open: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    bad_lo = x <= lo if lo_open else x < lo
    if math.isnan(x) or bad_lo or x > hi:
        lb = "(" if lo_open else "["
        raise ValueError(f"{name} must lie in {lb}{lo}, {hi}], got {value!r}")
    return x


def _int(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if not (isinstance(value, float) and value.is_integer()):
            raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    x = int(value)
    if not lo <= x <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return x


def _pair(name: str, value: Any, lo: float, hi: float, *, lo_open: bool = False, integer=False):
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high), got {value!r}") from None
    if integer:
        a, b = _int(f"{name}[0]", a, int(lo), int(hi)), _int(f"{name}[1]", b, int(lo), int(hi))
    else:
        a = _num(f"{name}[0]", a, lo, hi, lo_open=lo_open)
        b = _num(f"{name}[1]", b, lo, hi, lo_open=lo_open)
    if a > b:
        raise ValueError(f"{name} must have low <= high, got {value!r}")
    return (a, b)


@dataclass(frozen=True)
class Scenario:
    """Everything that defines an episode distribution of the env (all SI units).

    Ranges are ``(low, high)`` pairs drawn uniformly per episode; ``low == high`` fixes the
    value. Drawn values are quantized to the ``*_grid`` fields (the quantized value *is*
    the true value, so the discretization stays exact and its cache is reused; a grid of 0
    disables quantization). Every field is validated on construction: a ``ValueError``
    names the field and its allowed range.

    Attributes
    ----------
    name : str
        Label of the scenario.
    dt : float
        Control period [s], in (0, 0.1]. Command and curvature are held over each period.
    episode_steps : int
        Steps per episode before truncation, in [1, 10^7] (default 1000 = 20 s).
    v_range : (float, float)
        Speed v at the start of an episode [m/s], within [1, 80].
    v_grid : float
        Quantization of the drawn speed [m/s], in [0, 10].
    accel_prob : float
        Probability of a braking/accelerating phase in an episode, in [0, 1].
    accel_range : (float, float)
        Magnitude of that acceleration [m/s^2] within [0, 15]; the sign is random.
    accel_duration : float
        Duration of the phase [s], in (0, 1000]; its start is uniform in
        ``event_time_range``.
    v_bounds : (float, float)
        The speed stays within these bounds during the phase [m/s], within [1, 80].
    v_ramp_grid : float
        Speed grid during the phase [m/s], in (0, 1]: v is held per step at the grid value
        nearest to the ramp, and the plant is re-discretized on this grid.
    mu_range : (float, float)
        Adhesion mu (initial and after each step) within (0, 1].
    mu_grid : float
        Quantization of drawn mu, in [0, 0.5].
    mu_steps : (int, int)
        Number of abrupt mu steps per episode, within [0, 20], at uniform times in
        ``event_time_range``.
    mu_step_with_curve : bool
        If True, one more mu step happens at the time of the last curvature step.
    bandwidth_hz_range : (float, float)
        Actuator -3 dB bandwidth [Hz] (eq. 8) within [1, 50].
    bandwidth_grid_hz : float
        Quantization of the drawn bandwidth [Hz], in [0, 10].
    roads : tuple of str
        Road types drawn uniformly per episode, from
        :data:`lanekeep_env.road.ROAD_TYPES`.
    curve_steps : (int, int)
        Number of curvature steps of a ``"steps"`` road, within [0, 20].
    curve_scale : float
        Curvature step magnitude as a multiple of ``0.2 g / v0^2`` (eq. 10, v0 the initial
        speed), in (0, 2].
    event_time_range : (float, float)
        Window for the times of all events [s], within [0, episode duration].
    dy0_max : float
        Initial lateral offset drawn uniformly in [-dy0_max, dy0_max] [m], in [0, 0.5].
    d_s, d_t : float
        Front sensor S ahead of / tail sensor T behind the CG [m], within [-10, 30] / [0, 10].
    delta_max : float
        Front-wheel steering angle limit |delta| <= delta_max [rad], in (0, 0.6]; the
        action [-1, 1] is scaled by it. Default 0.15 rad: the steady-state angle on the
        tightest road (v = 10 m/s, rho = 0.0196 1/m, mu = 0.5) is l rho + K_us a_ref
        ~ 0.053 + 0.014 = 0.066 rad, so 0.15 rad leaves about 2x for transients.
    delta_rate_max : float
        Steering rate limit [rad/s], in (0, inf]; ``inf`` disables it. Default 0.6 rad/s
        (a highway EPS at ~8 rad/s at the steering wheel with a 14:1 ratio).
    observe : tuple of str
        Signals in the observation, a non-empty subset of
        :data:`lanekeep_env.controller.SIGNALS`, no repeats.
    history : int
        Past samples of each observed signal in the observation, in [0, 50].
    command_history : int
        Past steering commands in the observation, in [0, 50].
    noise_dy_S, noise_dy_T, noise_r, noise_v, noise_rho_ref : float
        White-noise standard deviations of the measured signals [m, m, rad/s, m/s, 1/m],
        each >= 0 and at most 1, 1, 1, 10, 0.1; defaults from the signal table
        (:mod:`lanekeep_env.signals`, whose ``noise`` a signal without such a field uses).
    lane_margin : float
        The episode terminates (lane departure) when ``|dy_CG + d_lane dpsi| > lane_margin``
        [m], in (0, 5]: the true displacement of the point ``d_lane`` ahead of the CG (the
        exact kinematics of ``dy_S``, eq. 9, with ``d_s`` replaced by ``d_lane``).
    d_lane : float
        Point ahead of the CG [m] where lane departure is judged, in [-10, 10]. Default
        1.96 m: the front bumper of the Table 1 car. Independent of the sensor position
        ``d_s``: a controller with a long virtual look-ahead (e.g. the paper's Case I,
        ``d_s = 16.9`` m) is judged by where its car is, not by where its sensor looks; the
        reward stays on ``dy_S`` (the requirement is stated at the sensor).
    dy_limit_m : float or None
        Pass limit of the scenario [m], in (0, 5]: an episode passes if its peak
        ``|dy_S|`` stays at or below it (and the car stays in the lane). The presets take it
        from :data:`lanekeep_env.requirements.REQUIREMENTS` (``nominal``, ``train``: the
        nominal 0.15 m; ``extreme``: 0.3 m). None (the default of a new scenario): not
        stated, and :attr:`pass_limit_m` raises; a new scenario must state its limit.
    reward_w_dy, reward_w_acc, reward_w_jerk, reward_w_rate : float
        Reward weights (see :mod:`lanekeep_env.reward`), each in [0, 100].
    """

    name: str = "custom"
    dt: float = 0.02
    episode_steps: int = 1000
    v_range: tuple[float, float] = (10.0, 40.0)
    v_grid: float = 1.0
    accel_prob: float = 0.0
    accel_range: tuple[float, float] = (2.0, 6.0)
    accel_duration: float = 3.0
    v_bounds: tuple[float, float] = (5.0, 50.0)
    v_ramp_grid: float = 0.05
    mu_range: tuple[float, float] = (0.5, 1.0)
    mu_grid: float = 0.05
    mu_steps: tuple[int, int] = (0, 0)
    mu_step_with_curve: bool = False
    bandwidth_hz_range: tuple[float, float] = (5.0, 10.0)
    bandwidth_grid_hz: float = 1.0
    roads: tuple[str, ...] = ("steps",)
    curve_steps: tuple[int, int] = (1, 1)
    curve_scale: float = 1.0
    event_time_range: tuple[float, float] = (1.0, 5.0)
    dy0_max: float = 0.0
    d_s: float = 1.96
    d_t: float = 2.84
    delta_max: float = 0.15
    delta_rate_max: float = 0.6
    observe: tuple[str, ...] = ("dy_S", "r", "v", "rho_ref")
    history: int = 4
    command_history: int = 4
    noise_dy_S: float = _signal("dy_S").noise
    noise_dy_T: float = _signal("dy_T").noise
    noise_r: float = _signal("r").noise
    noise_v: float = _signal("v").noise
    noise_rho_ref: float = _signal("rho_ref").noise
    lane_margin: float = 0.6
    d_lane: float = 1.96
    reward_w_dy: float = 1.0
    reward_w_acc: float = 0.1
    reward_w_jerk: float = 0.01
    reward_w_rate: float = 0.1
    dy_limit_m: float | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        s(self, "dt", _num("dt", self.dt, 0.0, 0.1, lo_open=True))
        s(self, "episode_steps", _int("episode_steps", self.episode_steps, 1, MAX_EPISODE_STEPS))
        s(self, "v_range", _pair("v_range", self.v_range, *V_RANGE))
        s(self, "v_grid", _num("v_grid", self.v_grid, 0.0, 10.0))
        s(self, "accel_prob", _num("accel_prob", self.accel_prob, 0.0, 1.0))
        s(self, "accel_range", _pair("accel_range", self.accel_range, 0.0, 15.0))
        s(self, "accel_duration", _num("accel_duration", self.accel_duration, 0, 1e3, lo_open=True))
        s(self, "v_bounds", _pair("v_bounds", self.v_bounds, *V_RANGE))
        s(self, "v_ramp_grid", _num("v_ramp_grid", self.v_ramp_grid, 0.0, 1.0, lo_open=True))
        s(self, "mu_range", _pair("mu_range", self.mu_range, *MU_RANGE))
        s(self, "mu_grid", _num("mu_grid", self.mu_grid, 0.0, 0.5))
        s(self, "mu_steps", _pair("mu_steps", self.mu_steps, 0, 20, integer=True))
        if not isinstance(self.mu_step_with_curve, (bool, np.bool_)):
            raise ValueError(f"mu_step_with_curve must be a bool, got {self.mu_step_with_curve!r}")
        s(self, "mu_step_with_curve", bool(self.mu_step_with_curve))
        s(
            self,
            "bandwidth_hz_range",
            _pair("bandwidth_hz_range", self.bandwidth_hz_range, *ACTUATOR_HZ_RANGE),
        )
        s(self, "bandwidth_grid_hz", _num("bandwidth_grid_hz", self.bandwidth_grid_hz, 0.0, 10.0))
        roads = (self.roads,) if isinstance(self.roads, str) else tuple(self.roads)
        if not roads or any(r not in ROAD_TYPES for r in roads):
            raise ValueError(f"roads must be a non-empty subset of {ROAD_TYPES}, got {roads!r}")
        s(self, "roads", roads)
        s(self, "curve_steps", _pair("curve_steps", self.curve_steps, 0, 20, integer=True))
        s(self, "curve_scale", _num("curve_scale", self.curve_scale, 0.0, 2.0, lo_open=True))
        duration = self.episode_steps * self.dt
        s(
            self,
            "event_time_range",
            _pair(
                f"event_time_range (within the episode: episode_steps {self.episode_steps} x dt "
                f"{self.dt:g} s = {duration:g} s)",
                self.event_time_range,
                0,
                duration,
            ),
        )
        s(self, "dy0_max", _num("dy0_max", self.dy0_max, 0.0, 0.5))
        s(self, "d_s", _num("d_s", self.d_s, *D_S_RANGE))
        s(self, "d_t", _num("d_t", self.d_t, 0.0, 10.0))  # a real sensor behind the CG
        s(self, "delta_max", _num("delta_max", self.delta_max, 0.0, 0.6, lo_open=True))
        s(
            self,
            "delta_rate_max",
            _num("delta_rate_max", self.delta_rate_max, 0, math.inf, lo_open=True),
        )
        obs = (self.observe,) if isinstance(self.observe, str) else tuple(self.observe)
        if not obs or any(o not in SIGNALS for o in obs) or len(set(obs)) != len(obs):
            raise ValueError(
                f"observe must be a non-empty subset of {tuple(SIGNALS)} without repeats, "
                f"got {obs!r}"
            )
        s(self, "observe", obs)
        s(self, "history", _int("history", self.history, 0, 50))
        s(self, "command_history", _int("command_history", self.command_history, 0, 50))
        for name, hi in NOISE_LIMITS.items():
            s(self, name, _num(name, getattr(self, name), 0.0, hi))
        s(self, "lane_margin", _num("lane_margin", self.lane_margin, 0.0, 5.0, lo_open=True))
        s(self, "d_lane", _num("d_lane", self.d_lane, -10.0, 10.0))
        for name in ("reward_w_dy", "reward_w_acc", "reward_w_jerk", "reward_w_rate"):
            s(self, name, _num(name, getattr(self, name), 0.0, 100.0))
        if self.dy_limit_m is not None:
            s(self, "dy_limit_m", _num("dy_limit_m", self.dy_limit_m, 0.0, 5.0, lo_open=True))

    # ------------------------------------------------------------------ serialization
    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists for pairs and tuples), JSON/YAML serializable."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name.startswith("_"):
                continue
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """Inverse of :meth:`to_dict`; unknown keys raise a ``ValueError`` naming them."""
        known = {f.name for f in fields(cls) if not f.name.startswith("_")}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown scenario field(s) {unknown}; known: {sorted(known)}")
        kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**kwargs)

    def replace(self, **overrides: Any) -> Scenario:
        """A copy with some fields changed (validated; unknown names rejected)."""
        return Scenario.from_dict({**self.to_dict(), **overrides})

    @property
    def pass_limit_m(self) -> float:
        """The pass limit :attr:`dy_limit_m` [m]; a ``ValueError`` if the scenario does not
        state one."""
        if self.dy_limit_m is None:
            raise ValueError(
                f"scenario {self.name!r} states no pass limit: set dy_limit_m [m] (e.g. "
                f"REQUIREMENTS.dy_nominal_m = {REQUIREMENTS.dy_nominal_m} m nominal, "
                f"dy_extreme_m = {REQUIREMENTS.dy_extreme_m} m extreme)"
            )
        return self.dy_limit_m

    # ------------------------------------------------------------------ derived sizes
    @property
    def max_curve_events(self) -> int:
        """Upper bound on the number of curvature steps in one episode."""
        return max(self.curve_steps[1], 2)

    @property
    def n_uniforms(self) -> int:
        """Number of uniforms the kernel's episode sampler draws per episode (fixed)."""
        return 10 + 2 * self.max_curve_events + 2 * self.mu_steps[1] + 1


#: Upper limits of the noise standard deviations.
NOISE_LIMITS = {
    "noise_dy_S": 1.0,
    "noise_dy_T": 1.0,
    "noise_r": 1.0,
    "noise_v": 10.0,
    "noise_rho_ref": 0.1,
}

#: Named presets.
SCENARIOS: dict[str, Scenario] = {
    "nominal": Scenario(name="nominal", dy_limit_m=REQUIREMENTS.dy_nominal_m),
    "extreme": Scenario(
        name="extreme",
        roads=("reversal",),
        event_time_range=(1.0, 10.0),
        mu_step_with_curve=True,
        accel_prob=1.0,
        accel_range=(2.0, 6.0),
        accel_duration=3.0,
        dy_limit_m=REQUIREMENTS.dy_extreme_m,
    ),
    "train": Scenario(
        name="train",
        roads=("straight", "steps", "reversal"),
        curve_steps=(1, 3),
        event_time_range=(0.5, 18.0),
        mu_steps=(0, 2),
        accel_prob=0.3,
        dy0_max=0.1,
        dy_limit_m=REQUIREMENTS.dy_nominal_m,
    ),
}


def get_scenario(scenario: str | Scenario | Mapping[str, Any] = "nominal", **overrides) -> Scenario:
    """A preset by name (or a Scenario, or a dict), with fields overridden by keyword.

    Raises
    ------
    ValueError
        Unknown preset name, unknown field or invalid value.
    """
    if isinstance(scenario, Scenario):
        base = scenario
    elif isinstance(scenario, str):
        if scenario not in SCENARIOS:
            raise ValueError(f"scenario must be one of {sorted(SCENARIOS)}, got {scenario!r}")
        base = SCENARIOS[scenario]
    elif isinstance(scenario, Mapping):
        base = Scenario.from_dict(scenario)
    else:
        raise ValueError(f"scenario must be a preset name, Scenario or dict, got {scenario!r}")
    return base.replace(**overrides) if overrides else base


@dataclass(frozen=True)
class Episode:
    """One drawn episode (all events as step indices: the new value holds from that step).

    Attributes
    ----------
    v0 : float
        Initial speed [m/s].
    accel : float
        Longitudinal acceleration of the braking/accelerating phase [m/s^2] (0: none).
    accel_start, accel_end : int
        Steps at which the phase starts / ends.
    bandwidth_hz : float
        Actuator bandwidth [Hz].
    mu0 : float
        Initial adhesion.
    dy0 : float
        Initial lateral offset of the CG (and of S, heading error 0) [m].
    rho_events : tuple of (int, float)
        ``(step, curvature [1/m])``, increasing steps.
    mu_events : tuple of (int, float)
        ``(step, mu)``, increasing steps.
    road : str
        The road type drawn.
    """

    v0: float
    accel: float
    accel_start: int
    accel_end: int
    bandwidth_hz: float
    mu0: float
    dy0: float
    rho_events: tuple[tuple[int, float], ...]
    mu_events: tuple[tuple[int, float], ...]
    road: str

    def speed(self, k: int, scenario: Scenario) -> float:
        """Speed held over step ``k`` [m/s]: on ``v_ramp_grid`` during/after the phase."""
        if self.accel == 0.0 or k < self.accel_start:
            return self.v0
        t = (min(k, self.accel_end) - self.accel_start) * scenario.dt
        return ramp_speed(self.v0, self.accel, t, scenario)


def ramp_speed(v0, accel, t, scenario: Scenario):
    """Speed on the ramp ``v0 + accel t``, bounded and snapped to ``v_ramp_grid`` [m/s].

    Works elementwise on arrays.
    """
    lo, hi = scenario.v_bounds
    g = scenario.v_ramp_grid
    v = np.clip(v0 + accel * t, max(lo, g), hi)
    return np.round(np.round(v / g) * g, 10)

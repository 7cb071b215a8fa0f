"""``lanekeep/LaneKeepHighway-v0``: LaneKeep-v0's task on highway-env's nonlinear vehicle.

Description
-----------
The same episodes, spaces, scenarios and info as ``lanekeep/LaneKeep-v0``
(:mod:`lanekeep_env.env`), with the plant replaced by an independent nonlinear simulator:
the Table 1 car as highway-env's ``BicycleVehicle`` (arctan slip angles, per-tyre linear
forces, :class:`~lanekeep_env.highway.vehicle.TableOneVehicle`), driving on a road of
highway-env ``StraightLane`` / ``CircularLane`` segments with the episode's curvature
steps (:class:`~lanekeep_env.highway.road.CurvatureRoad`). In front of the steering input
sits lanekeep's third-order actuator, eq. (8) (:func:`lanekeep_env.plant.actuator_ss`,
sampled exactly with the command held over a substep), after LaneKeep-v0's angle and rate
limits. The vehicle is integrated by explicit Euler at ``sim_hz`` (default
:data:`DEFAULT_SIM_HZ`, chosen by measuring the integration error,
:func:`lanekeep_env.highway.integration_error`), the controller runs at ``dt``.

Episodes. Each ``reset(seed, options)`` resets an internal ``LaneKeep-v0``
(:class:`lanekeep_env.env.LaneKeepEnv` with the same scenario, except ``lane_margin = 5``
m so that it rarely ends early) with the same seed and options, and takes its drawn
``episode`` (speed, acceleration phase, actuator bandwidth, adhesion and its steps,
curvature steps, initial offset): the same episode as LaneKeep-v0 for that seed. Every
step also steps the internal env with the same action and takes its measurement noise
(``info["measured"][name] - info[source]``), so the noise sequence is LaneKeep-v0's as
well, for as long as the internal linear car stays within 5 m of its lane; after it
leaves, the noise is drawn from ``self.np_random`` with the same standard deviations.
Curvature steps sit at the arc length the CG covers in the linear env before the step's
time (:mod:`lanekeep_env.highway.road`), mu steps and the speed (held per step) follow the
step index as in LaneKeep-v0.

Sensors (from the lane geometry): ``dy_S``, ``dy_T`` the lateral lane coordinates of the
points ``d_s`` ahead of and ``d_t`` behind the CG on the car's axis (on a straight road
``dy_CG + d sin(dpsi)``; on an arc the lane curving away over ``d`` adds about
``-rho d^2 / 2``, which the linear model does not have), ``dy_CG`` that of the CG,
``dpsi`` the heading minus the lane heading at the CG, ``r`` the yaw rate (gyro),
``beta = arctan(v_y / u)``, ``ay_S`` the body lateral acceleration at S
(``dv_y/dt + u r + d_s dr/dt``), ``rho_ref`` the curvature of the lane at the CG, ``v`` the
speed. Measurements add the noise above.

Action Space, Observation Space, Rewards
----------------------------------------
As LaneKeep-v0: ``Box(-1, 1, (1,), float32)`` scaled by ``delta_max``; the observation of
:class:`~lanekeep_env.observation.ObservationBuilder` for the scenario (float32); the
reward ``1 / (1 + c)`` of :mod:`lanekeep_env.reward` on these signals.

Episode End
-----------
Termination (lane departure): the lateral lane coordinate of the point ``d_lane`` ahead of
the CG exceeds ``lane_margin``. Truncation: after ``episode_steps`` steps.

Arguments
---------
``gymnasium.make("lanekeep/LaneKeepHighway-v0", scenario="nominal", sim_hz=..., **overrides)``
with LaneKeep-v0's ``scenario`` and Scenario-field ``overrides``; ``reset(options=...)``
takes LaneKeep-v0's Episode fields. A scenario outside the support of the geometric model
raises ``ValueError`` (:func:`check_supported`). ``render_mode`` must be None.

Info
----
LaneKeep-v0's keys (the same names, units and meaning; checked against the internal
env's at every reset) and ``info["measured"]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from .. import signals as _signals
from ..env import OBS_BOUND, LaneKeepEnv, parse_actions
from ..observation import ObservationBuilder
from ..reward import ACC_REF, DY_REF, JERK_REF, RATE_REF
from ..road import rho_max
from ..scenarios import Episode, Scenario, get_scenario
from .road import CurvatureRoad
from .vehicle import MAX_SPEED, SteeredVehicle, TableOneVehicle

__all__ = [
    "DEFAULT_SIM_HZ",
    "HIGHWAY_ENV_ID",
    "INFO_KEYS",
    "MIN_SPEED",
    "LaneKeepHighwayEnv",
    "check_supported",
]

#: The Gymnasium id.
HIGHWAY_ENV_ID = "lanekeep/LaneKeepHighway-v0"
#: Default simulation frequency [Hz] of the Euler integration (see the module docstring).
DEFAULT_SIM_HZ = 1000.0
#: Highest simulation frequency [Hz]: a hundred times the default, beyond the reference of a
#: convergence study of the Euler step (the tests use 16 kHz); a higher one only costs time
#: (every substep is a Python call of highway-env: 2000 per env step here).
MAX_SIM_HZ = 100_000.0
#: Lowest supported speed [m/s] (highway-env switches to a damping model below 1 m/s).
MIN_SPEED = 2.0
#: The true signals of the info this env computes (LaneKeep-v0's, in its order).
INFO_KEYS = (
    "dy_S",
    "dy_T",
    "dy_CG",
    "dpsi",
    "r",
    "beta",
    "ay_S",
    "delta_f",
    "delta",
    "delta_cmd",
    "mu",
    "rho_ref",
    "v",
    "t",
)
#: Lane margin of the internal linear env [m] (its largest allowed value).
_SHADOW_MARGIN = 5.0


def check_supported(sc: Scenario) -> Scenario:
    """Raise ``ValueError`` if the scenario is outside the support of the highway-env plant.

    Supported: speeds (``v_range`` and, with acceleration phases, ``v_bounds``) in
    [:data:`MIN_SPEED`, :data:`~lanekeep_env.highway.vehicle.MAX_SPEED`] m/s, and sensor
    and departure points no farther from the CG than half the smallest arc radius
    ``1 / rho_max(v_min)`` (beyond, the lane point "ahead" lies round the bend).
    """
    lows = [("v_range[0]", sc.v_range[0])]
    highs = [("v_range[1]", sc.v_range[1])]
    if sc.accel_prob > 0.0:
        lows.append(("v_bounds[0]", sc.v_bounds[0]))
        highs.append(("v_bounds[1]", sc.v_bounds[1]))
    for name, v in lows:
        if v < MIN_SPEED:
            raise ValueError(
                f"{name} = {v} m/s is outside LaneKeepHighway-v0's support: speeds must lie "
                f"in [{MIN_SPEED}, {MAX_SPEED}] m/s"
            )
    for name, v in highs:
        if v > MAX_SPEED:
            raise ValueError(f"{name} = {v} m/s: speeds must lie in [{MIN_SPEED}, {MAX_SPEED}]")
    radius = 1.0 / rho_max(sc.v_range[0], sc.curve_scale)
    for name in ("d_s", "d_t", "d_lane"):
        d = abs(float(getattr(sc, name)))
        if d > radius / 2.0:
            raise ValueError(
                f"{name} = {d} m is outside LaneKeepHighway-v0's support: it must be at most "
                f"half the smallest arc radius, {radius / 2.0:.2f} m (v = {sc.v_range[0]} m/s, "
                f"curve_scale {sc.curve_scale})"
            )
    return sc


def _reward(sc: Scenario, dy_s, ay_s, ay_prev, v, rho, delta, prev) -> float:
    """:mod:`lanekeep_env.reward`'s ``1 / (1 + c)``."""
    dt = sc.dt
    c = (
        sc.reward_w_dy * (dy_s / DY_REF) ** 2
        + sc.reward_w_acc * ((ay_s - v * v * rho) / ACC_REF) ** 2
        + sc.reward_w_jerk * ((ay_s - ay_prev) / dt / JERK_REF) ** 2
        + sc.reward_w_rate * ((delta - prev) / dt / RATE_REF) ** 2
    )
    return 1.0 / (1.0 + c)


class LaneKeepHighwayEnv(gym.Env):
    """Lane keeping on highway-env's nonlinear bicycle (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "render_fps": 50}

    def __init__(
        self,
        scenario: str | Scenario | Mapping[str, Any] = "nominal",
        render_mode: str | None = None,
        sim_hz: float = DEFAULT_SIM_HZ,
        **overrides: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode: LaneKeepHighway-v0 has none, got {render_mode!r}")
        self.render_mode = None
        self.scenario: Scenario = check_supported(get_scenario(scenario, **overrides))
        sc = self.scenario
        self.dt: float = sc.dt
        self.delta_max: float = sc.delta_max
        self.metadata = {**self.metadata, "render_fps": round(1.0 / sc.dt)}
        hz = float(sim_hz)
        ok = math.isfinite(hz) and 0.0 < hz <= MAX_SIM_HZ
        n_sub = round(hz * sc.dt) if ok else 0
        if not ok or n_sub < 1 or abs(n_sub - hz * sc.dt) > 1e-6:
            raise ValueError(
                f"sim_hz must be a multiple of 1/dt = {1 / sc.dt:g} Hz in "
                f"[{1 / sc.dt:g}, {MAX_SIM_HZ:g}] Hz, got {sim_hz!r}"
            )
        self.substeps = int(n_sub)
        self.sim_hz = n_sub / sc.dt
        self.observation_builder = ObservationBuilder(
            sc.observe, sc.history, sc.command_history, sc.delta_max, sc.dt
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = gym.spaces.Box(
            -OBS_BOUND, OBS_BOUND, (self.observation_builder.dim,), np.float32
        )
        self._linear = LaneKeepEnv(sc.replace(lane_margin=_SHADOW_MARGIN))
        self.episode: Episode | None = None
        self.road: CurvatureRoad | None = None
        self.vehicle: TableOneVehicle | None = None

    # ------------------------------------------------------------------ helpers
    def _build_road(self, ep: Episode) -> CurvatureRoad:
        sc = self.scenario
        v = np.array([ep.speed(j, sc) for j in range(sc.episode_steps)])
        s = np.concatenate([[0.0], np.cumsum(v * sc.dt)])  # s[k]: CG arc length at step k
        merged: dict[int, float] = {}
        for k, rho in ep.rho_events:  # same step: the last value holds (as in LaneKeep-v0)
            if k <= sc.episode_steps:
                merged[int(k)] = float(rho)
        events = [(float(s[k]), rho) for k, rho in sorted(merged.items())]
        return CurvatureRoad(events, float(s[-1]) * 1.1)

    def _measure(self, true: dict[str, float], lin: Mapping[str, Any] | None) -> dict[str, float]:
        out = {}
        for sig in _signals.table():
            if lin is not None:
                noise = lin["measured"][sig.name] - lin[sig.source]
            else:
                std = _signals.noise_std(self.scenario, (sig.name,))[0]
                noise = std * float(self.np_random.standard_normal())
            out[sig.name] = true[sig.source] + noise
        return out

    def _signals(self) -> dict[str, float]:
        veh, road, sc = self.vehicle, self.road, self.scenario
        p, psi = veh.position, veh.heading
        e = np.array([math.cos(psi), math.sin(psi)])
        cg = road.locate(p, self._hint)
        self._hint = cg.index
        pt_s = road.locate(p + sc.d_s * e, cg.index)
        pt_t = road.locate(p - sc.d_t * e, cg.index)
        pt_l = road.locate(p + sc.d_lane * e, cg.index)
        ay_s, r = self._plant.accelerations_at(sc.d_s)
        dpsi = (psi - cg.heading + math.pi) % (2.0 * math.pi) - math.pi
        self._bumper = pt_l.lateral
        return {
            "dy_S": pt_s.lateral,
            "dy_T": pt_t.lateral,
            "dy_CG": cg.lateral,
            "dpsi": dpsi,
            "r": r,
            "beta": veh.beta,
            "ay_S": ay_s,
            "delta_f": self._plant.delta_f,
            "delta": self._delta,
            "delta_cmd": self._cmd,
            "mu": veh.mu,
            "rho_ref": cg.curvature,
            "v": float(veh.speed),
            "t": self._k * sc.dt,
        }

    def _info(self, lin: Mapping[str, Any] | None) -> dict[str, Any]:
        info: dict[str, Any] = self._signals()
        info["measured"] = self._measure(info, lin)
        return info

    def _observation(self, measured: Mapping[str, float], cmd: float | None) -> np.ndarray:
        b = self.observation_builder
        y = [measured[s] for s in b.signals]
        vals = b.reset_list(y) if cmd is None else b.push_list(y, cmd)
        return np.array(vals, dtype=np.float32)

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        _, lin = self._linear.reset(seed=seed, options=options)
        missing = [k for k in lin if k != "measured" and k not in INFO_KEYS]
        if missing:
            raise RuntimeError(f"LaneKeep-v0 has info keys {missing} this env does not compute")
        self.episode = ep = self._linear.episode
        sc = self.scenario
        self.road = self._build_road(ep)
        self.vehicle = TableOneVehicle(
            None,
            self.road.position(0.0, ep.dy0),
            self.road.heading(0.0),
            ep.speed(0, sc),
            mu=ep.mu0,
        )
        self._plant = SteeredVehicle(self.vehicle, ep.bandwidth_hz, sc.dt, self.substeps)
        self._delta = self._cmd = self._ay = 0.0
        self._k, self._hint, self._imu = 0, 0, 0
        self._shadow_live = True
        self._mu_events = sorted(ep.mu_events)
        self._advance_events(0)
        info = self._info(lin)
        self._ay = info["ay_S"]
        return self._observation(info["measured"], None), info

    def _advance_events(self, k: int) -> None:
        """mu steps due at step ``k`` and the speed held over step ``k`` (LaneKeep-v0's)."""
        while self._imu < len(self._mu_events) and self._mu_events[self._imu][0] <= k:
            self.vehicle.set_mu(self._mu_events[self._imu][1])
            self._imu += 1
        self.vehicle.speed = self.episode.speed(k, self.scenario)

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        a = float(parse_actions(action, (1,))[0])
        sc = self.scenario
        cmd = sc.delta_max * min(1.0, max(-1.0, a))  # angle limit
        prev = self._delta
        rate = sc.delta_rate_max * sc.dt  # rate limit, as LaneKeep-v0
        d = cmd - prev
        delta = cmd if -rate <= d <= rate else prev + math.copysign(rate, d)
        self._plant.advance(delta)
        self._k += 1
        self._advance_events(self._k)
        lin = None
        if self._shadow_live:
            _, _, lin_term, _, lin = self._linear.step(np.array([a]))
            self._shadow_live = not lin_term
        self._delta, self._cmd = delta, cmd
        info = self._info(lin)
        reward = _reward(
            sc, info["dy_S"], info["ay_S"], self._ay, info["v"], info["rho_ref"], delta, prev
        )
        self._ay = info["ay_S"]
        obs = self._observation(info["measured"], cmd)
        terminated = abs(self._bumper) > sc.lane_margin
        truncated = self._k >= sc.episode_steps
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self):
        gym.logger.warn("LaneKeepHighway-v0 does not render")
        return None

    def close(self) -> None:
        self._linear.close()

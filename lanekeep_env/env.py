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
``Box(-1000, 1000, (dim,), float32)`` built by :class:`lanekeep_env.observation.ObservationBuilder`
(``env.unwrapped.observation_builder``): for each observed signal (``Scenario.observe``,
default ``dy_S, r, v, rho_ref``) the current and ``history`` past noisy measurements,
then the ``command_history`` past commands, each as ``(raw - offset) / scale``:

=====  ====================  ========  =======  ======  ===================================
Num    Observation           Unit      Offset   Scale   Note
=====  ====================  ========  =======  ======  ===================================
.      ``dy_S[k-i]``         m         0        0.15    displacement at S (d_S ahead of CG)
.      ``dy_T[k-i]``         m         0        0.15    displacement at T (d_T behind CG)
.      ``r[k-i]``            rad/s     0        0.2     yaw rate (gyro)
.      ``v[k-i]``            m/s       25       15      speed
.      ``rho_ref[k-i]``      1/m       0        0.005   curvature preview at the CG
.      ``delta[k-i]``        rad       0        delta_max  past commands, i = 1..H_u
=====  ====================  ========  =======  ======  ===================================

Order: all signals at lag 0, then all at lag 1, ..., lag ``history``, then the commands;
``observation_builder.names`` lists the entries, ``.linear_map()`` is the exact linear
map as a discrete StateSpace. Values are not clipped: the bound +-1000 cannot be reached
in a valid config (|rho_ref| <= 2 * 0.2 g / (1 m/s)^2 = 3.9 1/m -> 785, noise is bounded at
4.3 sigma, |dy_S| <= lane margin until termination).

Rewards
-------
``r = 1 / (1 + c)`` in (0, 1] with ``c`` a weighted sum of squares of ``dy_S / 0.15 m``,
excess lateral acceleration ``(ay_S - v^2 rho_ref) / 0.2 g``, jerk ``/ 2 m/s^3`` and
steering rate ``/ 0.5 rad/s`` (:mod:`lanekeep_env.reward`). Positive at every step, so
ending an episode early never pays.

Episode End
-----------
Termination: ``|dy_S| > lane_margin`` (true displacement, default 0.6 m). Truncation:
internal, after ``episode_steps`` steps (default 1000 = 20 s); the env is registered
without a TimeLimit wrapper.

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
``t`` [s], and ``info["measured"]``: the noisy measurements of all signals of
:data:`lanekeep_env.controller.SIGNALS` by name (what a classical controller reads).

Unwrapped attributes: ``dt`` [s], ``delta_max`` [rad], ``scenario``, ``observation_builder``,
``episode`` (the drawn :class:`~lanekeep_env.scenarios.Episode`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from .discretize import N_STATES, STEP_OUTPUTS, output_matrix, step_matrix
from .observation import ObservationBuilder
from .params import check_mu, check_positive, check_v
from .reward import step_reward
from .scenarios import Episode, EpisodeCursor, Scenario, get_scenario, sample_episode
from .sensors import MEASURED, NOISE_TABLE, block_rows, draw_noise_indices, noise_std

__all__ = ["OBS_BOUND", "LaneKeepEnv", "apply_episode_options", "initial_state"]

#: Bound of the observation box (normalized units).
OBS_BOUND = 1000.0
_TRUE = STEP_OUTPUTS  # dy_S dy_T dy_CG dpsi r beta ay_S delta_f
_DYCG = 3  # state index of dy_CG (PLANT_STATES)


def apply_episode_options(ep: Episode, options: Mapping[str, Any] | None) -> Episode:
    """``ep`` with fields replaced from ``reset(options=...)`` (validated)."""
    if not options:
        return ep
    known = {f.name for f in dataclasses.fields(Episode)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"options: unknown key(s) {unknown}; allowed: {sorted(known)}")
    o = dict(options)
    if "v0" in o:
        o["v0"] = check_v(o["v0"])
    if "mu0" in o:
        o["mu0"] = check_mu(o["mu0"])
    if "bandwidth_hz" in o:
        o["bandwidth_hz"] = check_positive("bandwidth_hz", o["bandwidth_hz"])
    for key in ("rho_events", "mu_events"):
        if key in o:
            o[key] = tuple(sorted((int(k), float(x)) for k, x in o[key]))
            if any(k < 1 for k, _ in o[key]):
                raise ValueError(f"options: {key} steps must be >= 1")
    for _, m in o.get("mu_events", ()):
        check_mu(m)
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
        self._obs_idx = [MEASURED.index(s) for s in sc.observe]
        self._std = noise_std(sc)
        self._rows = block_rows(sc)
        self._rate = sc.delta_rate_max * sc.dt
        self._w = (sc.reward_w_dy, sc.reward_w_acc, sc.reward_w_jerk, sc.reward_w_rate)
        self.episode: Episode | None = None
        self._renderer = None
        self._last: dict[str, Any] | None = None
        self._z = np.zeros(N_STATES + 2)

    # ------------------------------------------------------------------ helpers
    def _update_matrix(self) -> None:
        sc = self.scenario
        self._G = step_matrix(self._v, self._mu, self.episode.bandwidth_hz, sc.dt, sc.d_s, sc.d_t)

    def _apply_events(self) -> None:
        """Events of step ``self._k``: new curvature / mu / speed held from this step on."""
        cur = self._cursor
        changed = cur.advance(self._k)
        self._v, self._mu, self._rho = cur.v, cur.mu, cur.rho
        if changed:
            self._update_matrix()

    def _draw_noise(self) -> None:
        """A new block of noise indices from ``np_random`` (same draws as the vector env)."""
        self._noise_idx = draw_noise_indices(self.np_random, self._rows)
        self._j = 0
        self._chunk_end = 0

    def _measure(self, true: list[float]) -> list[float]:
        """Noisy measurements of :data:`MEASURED` (dy_S dy_T r v rho_ref) from the true outputs."""
        j = self._j
        if j == self._chunk_end:  # scale the next rows of indices to noise, 64 at a time
            if j == self._rows:
                self._draw_noise()
                j = 0
            self._chunk_end = min(j + 64, self._rows)
            rows = self._noise_idx[j : self._chunk_end]
            self._chunk = (NOISE_TABLE[rows] * self._std).tolist()
            self._chunk_start = j
        n = self._chunk[j - self._chunk_start]
        self._j = j + 1
        return [true[0] + n[0], true[1] + n[1], true[4] + n[2], self._v + n[3], self._rho + n[4]]

    def _info(self, true: list[float], meas: list[float]) -> dict[str, Any]:
        info = dict(zip(_TRUE, true, strict=True))
        info.update(
            delta=self._delta, delta_cmd=self._cmd, mu=self._mu, rho_ref=self._rho, v=self._v,
            t=self._k * self.dt, measured=dict(zip(MEASURED, meas, strict=True)),
        )  # fmt: skip
        return info

    def _obs(self, meas: list[float], reset: bool) -> np.ndarray:
        y = [meas[i] for i in self._obs_idx]
        b = self.observation_builder
        lst = b.reset_list(y) if reset else b.push_list(y, self._cmd)
        return np.array(lst, dtype=np.float32)

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        ep = sample_episode(self.scenario, self.np_random)
        self.episode = ep = apply_episode_options(ep, options)
        self._draw_noise()
        self._k = 0
        self._cursor = EpisodeCursor(ep, self.scenario)
        self._v, self._mu, self._rho = ep.v0, ep.mu0, 0.0
        self._delta = self._cmd = 0.0
        self._apply_events()
        self._update_matrix()
        self._z[:N_STATES] = initial_state(ep)
        self._z[N_STATES:] = 0.0
        sc = self.scenario
        C = output_matrix(self._v, self._mu, ep.bandwidth_hz, sc.d_s, sc.d_t)
        true = (C @ self._z[:N_STATES]).tolist()
        self._ay = 0.0
        meas = self._measure(true)
        self._last = self._info(true, meas)
        if self._renderer is not None:
            self._renderer.reset()
        if self.render_mode == "human":
            self.render()
        return self._obs(meas, True), self._last

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        try:
            a = float(action[0]) if np.ndim(action) else float(action)
        except (TypeError, IndexError):
            raise ValueError(
                f"action must be a float array of shape (1,), got {action!r}"
            ) from None
        if not math.isfinite(a):
            raise ValueError(f"action must be finite, got {action!r}")
        a = 1.0 if a > 1.0 else (-1.0 if a < -1.0 else a)
        sc = self.scenario
        cmd = a * self.delta_max
        prev = self._delta
        d = cmd - prev
        delta = cmd if -self._rate <= d <= self._rate else prev + math.copysign(self._rate, d)
        self._cmd, self._delta = cmd, delta
        z = self._z
        z[N_STATES] = delta
        z[N_STATES + 1] = self._rho
        nxt = self._G @ z
        z[:N_STATES] = nxt[:N_STATES]
        true = nxt[N_STATES:].tolist()
        self._k += 1
        self._apply_events()
        dy_S, ay_S = true[0], true[6]
        reward = step_reward(
            dy_S, ay_S - self._v * self._v * self._rho, (ay_S - self._ay) / self.dt,
            (delta - prev) / self.dt, *self._w,
        )  # fmt: skip
        self._ay = ay_S
        meas = self._measure(true)
        info = self._info(true, meas)
        self._last = info
        terminated = abs(dy_S) > sc.lane_margin
        truncated = self._k >= sc.episode_steps
        if self._renderer is not None:
            self._renderer.record(info)
        if self.render_mode == "human":
            self.render()
        return self._obs(meas, False), float(reward), terminated, truncated, info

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

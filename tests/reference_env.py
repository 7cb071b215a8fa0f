"""Independent Python references of the compiled env step (:mod:`lanekeep_env.kernel`).

The env runs one implementation, the numba kernel. These are the plain-Python forms the
tests hold it against: the episode sampler (one ``rng.random(n_uniforms)`` call), the
event walk, the curvature profiles, the reward and the noise blocks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from lanekeep_env.reward import ACC_REF, DY_REF, JERK_REF, RATE_REF
from lanekeep_env.road import ROAD_TYPES, rho_max
from lanekeep_env.scenarios import Episode, Scenario
from lanekeep_env.sensors import block_rows  # noqa: F401  (re-exported for the tests)


def curvature_events(
    road: str, rho: float, times: Sequence[float], signs: Sequence[float]
) -> list[tuple[float, float]]:
    """The curvature steps of one road as ``(time [s], new curvature [1/m])`` pairs.

    Parameters
    ----------
    road : str
        One of :data:`ROAD_TYPES`.
    rho : float
        Step magnitude [1/m] (usually :func:`rho_max`).
    times : sequence of float
        Increasing step times [s]; ``"steps"`` uses all of them, ``"reversal"`` the first
        two, ``"straight"`` none.
    signs : sequence of float
        +1 (left) or -1 (right) per arc; ``"reversal"`` uses the first.

    Returns
    -------
    list of (float, float)
    """
    if road == "straight":
        return []
    if road == "steps":
        events = []
        for i, t in enumerate(times):
            events.append((float(t), float(signs[i]) * rho if i % 2 == 0 else 0.0))
        return events
    if road == "reversal":
        if len(times) < 2:
            raise ValueError("times: a reversal needs two step times")
        s = float(signs[0])
        return [(float(times[0]), s * rho), (float(times[1]), -s * rho)]
    raise ValueError(f"road must be one of {ROAD_TYPES}, got {road!r}")


def _draw(lo: float, hi: float, grid: float, u: float) -> float:
    if hi == lo:
        return lo
    if grid <= 0.0:
        return lo + u * (hi - lo)
    n = math.floor((hi - lo) / grid + 1e-9)
    return round(lo + min(math.floor(u * (n + 1)), n) * grid, 10)


def sample_episode(scenario: Scenario, rng: np.random.Generator) -> Episode:
    """Draw one episode from ``scenario`` with exactly one call ``rng.random(n_uniforms)``.

    Parameters
    ----------
    scenario : Scenario
    rng : numpy Generator
        The env's ``np_random`` (all randomness of an episode comes from it).

    Returns
    -------
    Episode
    """
    sc = scenario
    u = rng.random(sc.n_uniforms).tolist()
    dt = sc.dt
    ev_lo, ev_hi = sc.event_time_range
    last = sc.episode_steps  # an event at this step never acts

    def step_of(t: float) -> int:
        return min(max(round(t / dt), 1), last)

    v0 = _draw(*sc.v_range, sc.v_grid, u[0])
    mu0 = _draw(*sc.mu_range, sc.mu_grid, u[1])
    bw = _draw(*sc.bandwidth_hz_range, sc.bandwidth_grid_hz, u[2])
    road = sc.roads[min(int(u[3] * len(sc.roads)), len(sc.roads) - 1)]
    n_lo, n_hi = sc.curve_steps
    n_curve = {"straight": 0, "reversal": 2}.get(
        road, n_lo + min(int(u[4] * (n_hi - n_lo + 1)), n_hi - n_lo)
    )
    dy0 = sc.dy0_max * (2.0 * u[5] - 1.0)
    accel, a_start, a_end = 0.0, last, last
    if u[6] < sc.accel_prob:
        a_lo, a_hi = sc.accel_range
        accel = (a_lo + u[7] * (a_hi - a_lo)) * (1.0 if u[8] < 0.5 else -1.0)
        a_start = step_of(ev_lo + u[9] * (ev_hi - ev_lo))
        a_end = a_start + max(round(sc.accel_duration / dt), 1)
    m = sc.max_curve_events
    base = 10
    times = sorted(ev_lo + x * (ev_hi - ev_lo) for x in u[base : base + n_curve])
    signs = [1.0 if x < 0.5 else -1.0 for x in u[base + m : base + m + max(n_curve, 1)]]
    rho = rho_max(v0, sc.curve_scale)
    rho_events = [(step_of(t), r) for t, r in curvature_events(road, rho, times, signs)]
    base += 2 * m
    k_mu = sc.mu_steps[1]
    mu_lo, mu_hi = sc.mu_steps
    n_mu = mu_lo + min(int(u[base] * (mu_hi - mu_lo + 1)), mu_hi - mu_lo)
    mu_times = [step_of(ev_lo + x * (ev_hi - ev_lo)) for x in u[base + 1 : base + 1 + n_mu]]
    mu_vals = [
        _draw(*sc.mu_range, sc.mu_grid, x) for x in u[base + 1 + k_mu : base + 1 + k_mu + n_mu]
    ]
    mu_events = sorted(zip(mu_times, mu_vals, strict=True))
    if sc.mu_step_with_curve and rho_events:
        mu_events = sorted(
            [*mu_events, (rho_events[-1][0], _draw(*sc.mu_range, sc.mu_grid, u[-1]))]
        )
    return Episode(
        v0=v0,
        accel=accel,
        accel_start=a_start,
        accel_end=a_end,
        bandwidth_hz=bw,
        mu0=mu0,
        dy0=dy0,
        rho_events=tuple(rho_events),
        mu_events=tuple(mu_events),
        road=road,
    )


class EpisodeCursor:
    """Walks through an episode's events step by step (shared by the single and vector env).

    After :meth:`advance` to step ``k`` the attributes hold the values over the hold
    interval ``[k dt, (k + 1) dt)``: ``v`` [m/s], ``mu``, ``rho`` [1/m].

    Parameters
    ----------
    episode : Episode
    scenario : Scenario
    """

    __slots__ = ("_imu", "_ir", "ep", "mu", "next_step", "rho", "sc", "v")

    def __init__(self, episode: Episode, scenario: Scenario) -> None:
        self.ep, self.sc = episode, scenario
        self.v, self.mu, self.rho = episode.v0, episode.mu0, 0.0
        self._ir = self._imu = 0
        self.next_step = 0
        self._schedule()

    def _schedule(self) -> None:
        ep, nxt = self.ep, 1 << 62
        if self._ir < len(ep.rho_events):
            nxt = ep.rho_events[self._ir][0]
        if self._imu < len(ep.mu_events):
            nxt = min(nxt, ep.mu_events[self._imu][0])
        self.next_step = nxt

    def advance(self, k: int) -> bool:
        """Apply the events of step ``k``; True if the plant matrices change (mu or v)."""
        ep = self.ep
        changed = False
        if k >= self.next_step:
            while self._ir < len(ep.rho_events) and ep.rho_events[self._ir][0] <= k:
                self.rho = ep.rho_events[self._ir][1]
                self._ir += 1
            while self._imu < len(ep.mu_events) and ep.mu_events[self._imu][0] <= k:
                self.mu = ep.mu_events[self._imu][1]
                self._imu += 1
                changed = True
            self._schedule()
        if ep.accel != 0.0 and ep.accel_start <= k <= ep.accel_end:
            v = float(ep.speed(k, self.sc))
            if v != self.v:
                self.v, changed = v, True
        return changed

    @property
    def busy(self) -> bool:
        """True while the speed ramps (then :meth:`advance` must run every step)."""
        return self.ep.accel != 0.0


def step_reward(dy_S, acc_err, jerk, rate, w_dy, w_acc, w_jerk, w_rate):
    """Reward ``1 / (1 + c)`` of one step (module docstring); floats or arrays.

    Parameters
    ----------
    dy_S : float or ndarray
        Displacement at S [m].
    acc_err : float or ndarray
        ``ay_S - v^2 rho_ref`` [m/s^2].
    jerk : float or ndarray
        Lateral jerk at S [m/s^3].
    rate : float or ndarray
        Applied steering rate [rad/s].
    w_dy, w_acc, w_jerk, w_rate : float
        Weights >= 0.
    """
    a = dy_S * (1.0 / DY_REF)
    b = acc_err * (1.0 / ACC_REF)
    c = jerk * (1.0 / JERK_REF)
    d = rate * (1.0 / RATE_REF)
    cost = w_dy * a * a + w_acc * b * b + w_jerk * c * c + w_rate * d * d
    return 1.0 / (1.0 + cost)


def draw_noise_indices(rng: np.random.Generator, rows: int, m: int) -> np.ndarray:
    """``rows`` x ``m`` uniform 16-bit noise table indices (``m`` measured signals) from one
    ``random_raw`` call, lowest quarter first (lanekeep_env.sensors)."""
    n = rows * m
    raw = rng.bit_generator.random_raw((n + 3) // 4)
    return raw.view(np.uint16)[:n].reshape(rows, m)

"""Paired evaluation of steering controllers in the env (``lanekeep evaluate``).

Every controller runs on the same seeded episodes of ``lanekeep/LaneKeep-v0``: episode
``i`` is ``env.reset(seed=seed + i)`` for every controller, so the road (curvature events),
speed, adhesion (and its steps), actuator bandwidth and the measurement noise sequence are
identical across controllers. A controller that declares a sensor geometry
(:func:`studies.resolve.controller_geometry`, e.g. Case I's d_S = 16.9 m) gets an env
with that geometry (``d_s`` / ``d_t`` overrides of the scenario); the geometry changes
where the displacement is measured, not what is drawn (:func:`lanekeep_env.scenarios.sample_episode`
and the noise draws do not depend on it), so pairing holds across geometries too.

Closed loop per step ``k``: the controller reads ``info["measured"]`` (noisy measurements
of all signals by name) and returns ``delta_c`` [rad]; the env receives the action
``delta_c / delta_max`` as a float64 array of shape (1,) (a float32 cast would quantize
the command by ~6e-8 relative, which is not the controller's doing) and clips it to
[-1, 1] (the steering angle limit) before its rate limit. At reset the controller gets
``reset(v=v0, dt=env.dt)`` with ``v0`` the episode's true initial speed (the operating
point of its LTI form; a speed ramp during the episode is seen only through the measured
``v`` that :meth:`~lanekeep_env.controller.Controller.act` reads).

Per-episode metrics
-------------------
All are over the samples ``k = 0 .. K`` of the episode (reset sample included; ``K`` the
last step, earlier than ``episode_steps`` if the car left the lane), from the env's true
signals (``info``), not the measurements:

``peak_dy_m`` [m]
    ``max_k |dy_S|``, the displacement at the sensor S of the controller's geometry.
``rms_dy_m`` [m]
    ``sqrt(mean_k dy_S^2)``.
``peak_dy_cg_m`` [m]
    ``max_k |dy_CG|``, the displacement of the CG: the same point for every controller
    (``dy_S`` is at each controller's own sensor, e.g. 16.9 m ahead for Case I, so
    ``peak_dy_m`` is the paper's requirement but not a common yardstick).
``rms_ay``, ``peak_ay`` [m/s^2]
    RMS and peak of ``|ay_S|``, the lateral acceleration at the sensor position S (the
    plant output ``ay_S`` of eq. 1; it includes the steady-state ``v^2 rho_ref`` of a curve).
``peak_jerk`` [m/s^3]
    ``max_k |ay_S[k] - ay_S[k-1]| / dt``: a one-sample difference, dominated by what the
    sensor noise does to the steering; not the comfort metric.
``jerk_0p5s`` [m/s^3]
    The ride-comfort jerk of ISO 11270: the lateral jerk averaged over a moving window of
    ``T_w = Requirements.comfort_jerk_window_s`` (0.5 s), i.e.
    ``max_k |ay_S[k] - ay_S[k-n]| / (n dt)`` with ``n = round(T_w / dt)`` (25 samples at
    0.02 s), over the windows that lie in the episode (if the episode is shorter than one
    window, over the whole episode). The curve's steady ``v^2 rho_ref`` is not subtracted:
    it is constant between curvature steps, and at a step the jerk felt is the car's
    response, not the road's discontinuity.
``rms_steer_rate`` [rad/s]
    RMS of ``(delta[k] - delta[k-1]) / dt`` with ``delta`` the applied command (after the
    env's limits; ``delta[0] = 0``).
``ay_5_10hz`` [m/s^2]
    RMS of ``ay_S`` in the band 5-10 Hz: ``sqrt(sum_{5 <= f_j <= 10 Hz} P(f_j) df)`` with
    ``P`` the one-sided Welch PSD (``scipy.signal.welch``, Hann window, segments of
    ``min(n, 256)`` samples, 50 % overlap, mean removed per segment) [(m/s^2)^2/Hz].
    Needs ``dt <= 0.05 s`` (Nyquist >= 10 Hz).
``comfort_ay_passed``, ``comfort_jerk_passed``
    ISO 11270's limits: ``peak_ay <= Requirements.comfort_ay_max`` (3 m/s^2; the whole
    lateral acceleration at S, the curve's steady ``v^2 rho_ref`` included, because all
    the steering is the system's) and ``jerk_0p5s <= Requirements.comfort_jerk_max``
    (5 m/s^3).
``failed``
    The episode terminated: the car left the lane, ``|dy_CG + d_lane dpsi| > lane_margin``.
``passed``
    ``peak_dy_m <= dy_limit_m`` and not failed; ``dy_limit_m`` is the scenario's own
    :attr:`~lanekeep_env.scenarios.Scenario.dy_limit_m` (from the Requirements: 0.15 m for
    ``nominal`` and ``train``, 0.3 m for ``extreme``; docs/model.md, section 2.2).
``saturated_steps``
    Steps whose controller command was beyond the angle limit, ``|delta_c| > delta_max``
    (the env applied ``+-delta_max``).
``rate_limited_steps``
    Steps where the env's rate limit changed the command (``delta != delta_cmd``).

An episode that ends at a lane departure is measured up to that sample only: its metrics
are censored (the bumper just past ``lane_margin``), so means and CVaRs of a controller
with failures understate how far it would have gone (evaluate with a larger
``lane_margin`` override to see the uncensored values).

Aggregates (per controller, over episodes)
------------------------------------------
``mean`` and ``cvar`` of every real-valued metric above, ``failure_rate``, ``pass_rate``,
``comfort_ay_pass_rate`` and ``comfort_jerk_pass_rate`` (fractions of episodes),
``saturation_fraction`` (saturated steps over all steps). ``CVaR_alpha`` of a metric
(larger is worse) is the mean of its worst ``alpha`` fraction of episodes: with the
values sorted in decreasing order and ``m = alpha N``, the first ``floor(m)`` values get
weight 1 and the next one weight ``m - floor(m)``, divided by ``m`` (the discrete
Rockafellar-Uryasev CVaR; alpha = 0.1, N = 20: the mean of the two worst).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import scipy.signal

from lanekeep_env.controller import SIGNALS, Controller
from lanekeep_env.params import SensorGeometry
from lanekeep_env.requirements import REQUIREMENTS, Requirements
from lanekeep_env.scenarios import Episode, Scenario, get_scenario
from lanekeep_env.serialize import jsonify as _jsonify

__all__ = [
    "BAND_HZ",
    "EPISODE_METRICS",
    "ControllerSummary",
    "EpisodeMetrics",
    "EvaluationResult",
    "Trajectory",
    "band_rms",
    "cvar",
    "episode_metrics",
    "evaluate",
    "make_env",
    "replay",
    "rollout",
    "summarize",
    "window_jerk",
]

#: Band of the high-frequency content of the lateral acceleration [Hz].
BAND_HZ: tuple[float, float] = (5.0, 10.0)
#: Real-valued per-episode metrics, with units (aggregated as mean and CVaR).
EPISODE_METRICS: dict[str, str] = {
    "peak_dy_m": "m",
    "rms_dy_m": "m",
    "peak_dy_cg_m": "m",
    "rms_ay": "m/s^2",
    "peak_ay": "m/s^2",
    "peak_jerk": "m/s^3",
    "jerk_0p5s": "m/s^3",
    "rms_steer_rate": "rad/s",
    "ay_5_10hz": "m/s^2",
}
_TRACE_SIGNALS = (
    "t",
    "dy_S",
    "dy_T",
    "dy_CG",
    "ay_S",
    "delta",
    "delta_cmd",
    "delta_f",
    "mu",
    "rho_ref",
    "v",
)
_WELCH_NPERSEG = 256


# --------------------------------------------------------------------------- metrics
def cvar(values: Sequence[float], alpha: float = 0.1) -> float:
    """Discrete CVaR_alpha: the mean of the worst (largest) ``alpha`` fraction of ``values``.

    See the module docstring for the weighting of a fractional boundary sample.
    """
    alpha = float(alpha)
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must lie in (0, 1], got {alpha!r}")
    x = np.sort(np.asarray(values, dtype=float))[::-1]
    if x.size == 0:
        raise ValueError("values must not be empty")
    m = alpha * x.size
    n_full = min(math.floor(m + 1e-12), x.size)
    w = np.zeros(x.size)
    w[:n_full] = 1.0
    if n_full < x.size:
        w[n_full] = max(m - n_full, 0.0)
    return float(np.dot(w, x) / m)


def band_rms(x: np.ndarray, dt: float, band_hz: tuple[float, float] = BAND_HZ) -> float:
    """RMS of ``x`` within ``band_hz`` [Hz] from its Welch PSD (module docstring) [unit of x].

    Raises
    ------
    ValueError
        If the band's upper edge is above the Nyquist frequency ``1 / (2 dt)``.
    """
    lo, hi = band_hz
    nyquist = 0.5 / dt
    if hi > nyquist * (1 + 1e-9):
        raise ValueError(
            f"dt: the band {lo}-{hi} Hz needs dt <= {0.5 / hi} s (Nyquist {nyquist:g} Hz at "
            f"dt = {dt} s)"
        )
    x = np.asarray(x, dtype=float)
    if x.size < 2:
        return 0.0
    f, p = scipy.signal.welch(
        x, fs=1.0 / dt, window="hann", nperseg=min(x.size, _WELCH_NPERSEG), detrend="constant"
    )
    sel = (f >= lo) & (f <= hi)
    df = f[1] - f[0]
    return float(np.sqrt(np.sum(p[sel]) * df))


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop episode: true signals at samples 0..K (``info`` of reset and steps).

    Attributes
    ----------
    signals : dict of str -> ndarray
        ``t`` [s], ``dy_S``, ``dy_T``, ``dy_CG`` [m], ``ay_S`` [m/s^2], ``delta`` (applied),
        ``delta_cmd`` (after the angle limit, before the rate limit), ``delta_f`` [rad],
        ``mu``, ``rho_ref`` [1/m], ``v`` [m/s].
    command : ndarray
        The controller's raw commands ``delta_c`` [rad] at samples 0..K-1.
    noise : ndarray (K + 1, 5)
        Measurement minus true value of ``dy_S, dy_T, r, v, rho_ref`` per sample (the
        env's noise, up to the rounding of ``(true + noise) - true``).
    episode : Episode
        The drawn episode.
    terminated : bool
        The car left the lane (``|dy_CG + d_lane dpsi| > lane_margin``, front bumper).
    dt, delta_max : float
        Control period [s] and angle limit [rad] of the env.
    geometry : SensorGeometry
        The env's sensor geometry.
    """

    signals: dict[str, np.ndarray]
    command: np.ndarray
    noise: np.ndarray
    episode: Episode
    terminated: bool
    dt: float
    delta_max: float
    geometry: SensorGeometry


@dataclass(frozen=True)
class EpisodeMetrics:
    """Metrics of one episode of one controller (definitions: module docstring)."""

    seed: int
    peak_dy_m: float
    rms_dy_m: float
    peak_dy_cg_m: float
    rms_ay: float
    peak_ay: float
    peak_jerk: float
    jerk_0p5s: float
    rms_steer_rate: float
    ay_5_10hz: float
    comfort_ay_passed: bool
    comfort_jerk_passed: bool
    failed: bool
    passed: bool
    steps: int
    saturated_steps: int
    rate_limited_steps: int


def window_jerk(ay: np.ndarray, dt: float, window_s: float) -> float:
    """Peak lateral jerk averaged over a moving window [m/s^3]: ``max_k |ay[k] - ay[k-n]| /
    (n dt)``, ``n = round(window_s / dt)`` (at least 1; shortened to the trace if it is
    shorter); 0 for a single sample."""
    ay = np.asarray(ay, dtype=float)
    if ay.size < 2:
        return 0.0
    n = min(max(round(window_s / dt), 1), ay.size - 1)
    return float(np.max(np.abs(ay[n:] - ay[:-n])) / (n * dt))


def episode_metrics(
    traj: Trajectory, seed: int, dy_limit_m: float, requirements: Requirements | None = None
) -> EpisodeMetrics:
    """The metrics of the module docstring for one trajectory (comfort limits from
    ``requirements``, default :data:`~lanekeep_env.requirements.REQUIREMENTS`)."""
    req = requirements or REQUIREMENTS
    s, dt = traj.signals, traj.dt
    dy, ay, delta = s["dy_S"], s["ay_S"], s["delta"]
    peak_dy = float(np.max(np.abs(dy)))
    peak_ay = float(np.max(np.abs(ay)))
    jerk = np.diff(ay) / dt
    jerk_w = window_jerk(ay, dt, req.comfort_jerk_window_s)
    rate = np.diff(delta) / dt
    return EpisodeMetrics(
        seed=int(seed),
        peak_dy_m=peak_dy,
        rms_dy_m=float(np.sqrt(np.mean(dy**2))),
        peak_dy_cg_m=float(np.max(np.abs(s["dy_CG"]))),
        rms_ay=float(np.sqrt(np.mean(ay**2))),
        peak_ay=peak_ay,
        peak_jerk=float(np.max(np.abs(jerk))) if jerk.size else 0.0,
        jerk_0p5s=jerk_w,
        rms_steer_rate=float(np.sqrt(np.mean(rate**2))) if rate.size else 0.0,
        ay_5_10hz=band_rms(ay, dt),
        comfort_ay_passed=bool(peak_ay <= req.comfort_ay_max),
        comfort_jerk_passed=bool(jerk_w <= req.comfort_jerk_max),
        failed=bool(traj.terminated),
        passed=bool(peak_dy <= dy_limit_m and not traj.terminated),
        steps=int(traj.command.size),
        saturated_steps=int(np.count_nonzero(np.abs(traj.command) > traj.delta_max)),
        rate_limited_steps=int(np.count_nonzero(s["delta"][1:] != s["delta_cmd"][1:])),
    )


# --------------------------------------------------------------------------- rollout
def make_env(scenario: Scenario, geometry: SensorGeometry):
    """``gymnasium.make("lanekeep/LaneKeep-v0")`` with ``scenario`` at ``geometry``."""
    import gymnasium as gym

    from lanekeep_env import ENV_ID

    return gym.make(ENV_ID, scenario=scenario, d_s=geometry.d_s, d_t=geometry.d_t)


def _noise(info: Mapping[str, Any]) -> list[float]:
    m = info["measured"]
    return [m[name] - info[name] for name in SIGNALS]


def rollout(controller: Controller, env, seed: int) -> Trajectory:
    """Run ``controller`` in ``env`` for one episode ``env.reset(seed=seed)``.

    The env is a (wrapped) ``LaneKeepEnv``; see the module docstring for the loop.
    """
    u = env.unwrapped
    dt, delta_max = float(u.dt), float(u.delta_max)
    _, info = env.reset(seed=int(seed))
    controller.reset(v=float(info["v"]), dt=dt)
    infos, cmds = [info], []
    terminated = truncated = False
    action = np.zeros(1)
    while not (terminated or truncated):
        delta_c = float(controller.act(info["measured"]))
        cmds.append(delta_c)
        action[0] = delta_c / delta_max
        _, _, terminated, truncated, info = env.step(action)
        infos.append(info)
    signals = {name: np.array([i[name] for i in infos], dtype=float) for name in _TRACE_SIGNALS}
    return Trajectory(
        signals=signals,
        command=np.array(cmds, dtype=float),
        noise=np.array([_noise(i) for i in infos], dtype=float),
        episode=u.episode,
        terminated=bool(terminated),
        dt=dt,
        delta_max=delta_max,
        geometry=SensorGeometry(d_s=u.scenario.d_s, d_t=u.scenario.d_t),
    )


# --------------------------------------------------------------------------- evaluation
@dataclass
class ControllerSummary:
    """Aggregates of one controller over the episodes (definitions: module docstring)."""

    name: str
    description: str
    geometry: SensorGeometry
    mean: dict[str, float]
    cvar: dict[str, float]
    failure_rate: float
    pass_rate: float
    comfort_ay_pass_rate: float
    comfort_jerk_pass_rate: float
    saturation_fraction: float
    rate_limited_fraction: float
    worst_episode: int


@dataclass
class EvaluationResult:
    """Per-episode and aggregate metrics of a paired evaluation.

    Attributes
    ----------
    scenario : Scenario
        The scenario (before the per-controller geometry override).
    seed : int
        Episode ``i`` used ``env.reset(seed=seed + i)``.
    episodes : int
    cvar_alpha : float
    dy_limit_m : float
        Pass threshold on peak |dy_S| [m].
    controllers : list of str
        Controller names, in the order given.
    per_episode : dict of name -> list of EpisodeMetrics
    summary : dict of name -> ControllerSummary
    draws : list of dict
        The drawn episodes (same for every controller): v0, mu0, bandwidth_hz, road,
        rho_events, mu_events, accel.
    """

    scenario: Scenario
    seed: int
    episodes: int
    cvar_alpha: float
    dy_limit_m: float
    controllers: list[str]
    per_episode: dict[str, list[EpisodeMetrics]]
    summary: dict[str, ControllerSummary]
    draws: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """A JSON-serializable dict (NaN/inf as null)."""
        return _jsonify(
            {
                "scenario": self.scenario.to_dict(),
                "seed": self.seed,
                "episodes": self.episodes,
                "cvar_alpha": self.cvar_alpha,
                "dy_limit_m": self.dy_limit_m,
                "metric_units": EPISODE_METRICS,
                "controllers": self.controllers,
                "summary": {n: asdict(s) for n, s in self.summary.items()},
                "per_episode": {n: [asdict(m) for m in ms] for n, ms in self.per_episode.items()},
                "draws": self.draws,
            }
        )


def _check_int(name: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    if value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


def _resolve(controllers: Sequence[Controller | str]) -> list[Controller]:
    from studies.resolve import resolve_controller

    out = [resolve_controller(c) if isinstance(c, str) else c for c in controllers]
    if not out:
        raise ValueError("controllers: give at least one controller")
    names = [c.name for c in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"controllers: names must be unique, repeated: {dup}")
    return out


def _draw_record(ep: Episode) -> dict[str, Any]:
    return {
        "v0": ep.v0,
        "mu0": ep.mu0,
        "bandwidth_hz": ep.bandwidth_hz,
        "road": ep.road,
        "dy0": ep.dy0,
        "accel": ep.accel,
        "rho_events": [list(e) for e in ep.rho_events],
        "mu_events": [list(e) for e in ep.mu_events],
    }


def summarize(
    name: str, description: str, geometry: SensorGeometry, ms: list[EpisodeMetrics], alpha: float
) -> ControllerSummary:
    """Aggregate one controller's episodes (module docstring)."""
    mean = {k: float(np.mean([getattr(m, k) for m in ms])) for k in EPISODE_METRICS}
    cv = {k: cvar([getattr(m, k) for m in ms], alpha) for k in EPISODE_METRICS}
    steps = sum(m.steps for m in ms)
    return ControllerSummary(
        name=name,
        description=description,
        geometry=geometry,
        mean=mean,
        cvar=cv,
        failure_rate=float(np.mean([m.failed for m in ms])),
        pass_rate=float(np.mean([m.passed for m in ms])),
        comfort_ay_pass_rate=float(np.mean([m.comfort_ay_passed for m in ms])),
        comfort_jerk_pass_rate=float(np.mean([m.comfort_jerk_passed for m in ms])),
        saturation_fraction=sum(m.saturated_steps for m in ms) / steps,
        rate_limited_fraction=sum(m.rate_limited_steps for m in ms) / steps,
        worst_episode=int(np.argmax([m.peak_dy_m for m in ms])),
    )


def evaluate(
    controllers: Sequence[Controller | str],
    scenario: str | Scenario | Mapping[str, Any] = "nominal",
    episodes: int = 20,
    seed: int = 0,
    *,
    cvar_alpha: float = 0.1,
    dy_limit_m: float | None = None,
    progress: bool = True,
    **overrides: Any,
) -> EvaluationResult:
    """Run every controller on the same seeded episodes and compute the metrics.

    Parameters
    ----------
    controllers : sequence of Controller or str
        Controllers, or specs for :func:`studies.resolve.resolve_controller` (registry
        names, run directories). Names must be unique.
    scenario : str, Scenario or dict
        A preset (``nominal``, ``extreme``, ``train``) or a scenario.
    episodes : int
        Number of episodes, >= 1.
    seed : int
        Episode ``i`` is ``reset(seed=seed + i)`` for every controller, >= 0.
    cvar_alpha : float
        Tail fraction of the CVaR, in (0, 1].
    dy_limit_m : float, optional
        Pass threshold on peak |dy_S| [m], > 0; default the scenario's
        :attr:`~lanekeep_env.scenarios.Scenario.pass_limit_m` (a ``ValueError`` if the
        scenario states none).
    progress : bool
        Show a tqdm bar (stderr) over episodes x controllers.
    **overrides
        Scenario fields (e.g. ``noise_dy_S=0``); ``d_s`` / ``d_t`` are set per controller
        from :func:`studies.resolve.controller_geometry` and may not be overridden here.

    Returns
    -------
    EvaluationResult

    Raises
    ------
    ValueError
        Unknown controller or scenario, ``episodes < 1``, ``seed < 0``, ``cvar_alpha`` out
        of (0, 1], ``dt > 0.05 s`` (5-10 Hz band above Nyquist), a bad override.
    """
    from tqdm.auto import tqdm

    from studies.resolve import controller_geometry

    episodes = _check_int("episodes", episodes, 1)
    seed = _check_int("seed", seed, 0)
    if not 0.0 < float(cvar_alpha) <= 1.0:
        raise ValueError(f"cvar_alpha must lie in (0, 1], got {cvar_alpha!r}")
    bad = sorted({"d_s", "d_t"} & set(overrides))
    if bad:
        raise ValueError(f"overrides: {bad} are set per controller from its declared geometry")
    sc = get_scenario(scenario, **overrides)
    if sc.dt > 0.5 / BAND_HZ[1]:
        raise ValueError(f"dt must be <= {0.5 / BAND_HZ[1]} s for the 5-10 Hz metric, got {sc.dt}")
    limit = sc.pass_limit_m if dy_limit_m is None else float(dy_limit_m)
    if not limit > 0.0 or not math.isfinite(limit):
        raise ValueError(f"dy_limit_m must be a positive number [m], got {dy_limit_m!r}")
    ctrls = _resolve(controllers)
    geoms = [controller_geometry(c) for c in ctrls]
    envs = [make_env(sc, g) for g in geoms]
    per: dict[str, list[EpisodeMetrics]] = {c.name: [] for c in ctrls}
    draws: list[dict[str, Any]] = []
    bar = tqdm(total=episodes * len(ctrls), desc="evaluate", unit="ep", disable=not progress)
    try:
        for i in range(episodes):
            first: Episode | None = None
            for c, env in zip(ctrls, envs, strict=True):
                traj = rollout(c, env, seed + i)
                if first is None:
                    first = traj.episode
                elif traj.episode != first:  # pairing broken: the env drew differently
                    raise RuntimeError(
                        f"episode {i}: {c.name} drew {traj.episode}, the first controller {first}"
                    )
                per[c.name].append(episode_metrics(traj, seed + i, limit))
                bar.update(1)
            draws.append(_draw_record(first))
    finally:
        bar.close()
        for env in envs:
            env.close()
    summary = {
        c.name: summarize(c.name, c.describe(), g, per[c.name], cvar_alpha)
        for c, g in zip(ctrls, geoms, strict=True)
    }
    return EvaluationResult(
        scenario=sc,
        seed=seed,
        episodes=episodes,
        cvar_alpha=float(cvar_alpha),
        dy_limit_m=limit,
        controllers=[c.name for c in ctrls],
        per_episode=per,
        summary=summary,
        draws=draws,
    )


def replay(
    controllers: Sequence[Controller], result: EvaluationResult, episode: int
) -> dict[str, Trajectory]:
    """Re-run episode ``episode`` (seed ``result.seed + episode``) for every controller.

    Rollouts are deterministic, so this reproduces the evaluated trajectories (used for the
    plots, so that the evaluation need not keep every trace).
    """
    from studies.resolve import controller_geometry

    if not 0 <= episode < result.episodes:
        raise ValueError(f"episode must lie in [0, {result.episodes - 1}], got {episode!r}")
    out: dict[str, Trajectory] = {}
    for c in controllers:
        env = make_env(result.scenario, controller_geometry(c))
        try:
            out[c.name] = rollout(c, env, result.seed + episode)
        finally:
            env.close()
    return out

"""Stability margins measured on the real closed loop in the env (``lanekeep margins``).

The audit (:mod:`studies.audit`) computes margins from a controller's LTI form. For a learned
policy that form is a linearization, so its margins are a prediction. This module measures
them on the loop as it runs: the controller's own policy (:meth:`Controller.batch`, the
deployed path of :meth:`Controller.act`) in ``lanekeep/LaneKeep-v0`` (the batched
:class:`~lanekeep_env.vector_env.LaneKeepVectorEnv`, one env per tested gain or delay), with

* sensor noise off, fixed speed ``v`` [m/s], adhesion ``mu`` and actuator bandwidth [Hz];
* the steering limits off unless asked for (``limits=True``): the rate limit is disabled
  (``delta_rate_max = inf``) and the angle limit widened to the largest the scenario allows,
  0.6 rad (a learned policy keeps its own output clip, which is part of the policy);
* the controller's sensor geometry (:func:`studies.resolve.controller_geometry`).

Definitions
-----------
Perturbation
    A gain ``k`` or a pure delay ``tau`` [s] inserted at the steering command, between the
    controller and the actuator: ``delta(t) = k * u(t - tau)`` with ``u`` the controller's
    output, held over each control period (zero before the first command).
Excitation
    A curvature pulse ``rho_ref = e * 0.2 g / v^2`` (eq. 10, ``e`` the *excitation*, a
    fraction of the nominal step) from ``pulse_start_s`` for ``pulse_s`` seconds, then 0.
    The car starts at rest on the lane centre. A nonlinear policy can have different margins
    at different ``e``; an LTI controller cannot.
Decay (the stability criterion)
    Over the horizon ``T`` the true ``dy_S`` is sampled at the control period. With ``W`` the
    window length, let ``A_first``, ``A_mid`` and ``A_last`` be the peak-to-peak ranges of
    ``dy_S`` over the first window after the pulse, the window ending at ``T/2`` and the last
    window ``[T - W, T]``. The loop *decays* iff the car stayed on the road (no
    termination, lane margin 5 m), every sample is finite, ``A_last < A_first`` and
    ``A_last < decay_ratio * A_mid``, or ``A_last <= 1e-5 max(A_first, max|dy_S|)``
    (:data:`FLOOR`: the response is down at the rounding level of a float32 policy, which
    is relative to the size of the signals it sees; with a trim the loop settles at an
    offset, and a 1 % pulse's response can be far smaller than that offset). Peak-to-peak,
    so that a
    steady offset (a learned policy's trim) does not count as a non-decaying response. By
    ``T/2`` the faster modes have died out and the slowest (the one that crosses at a
    margin) dominates both late windows, so the last
    condition asks its growth rate to be below ``ln(decay_ratio) / (T/2)``: with
    ``decay_ratio = 0.99`` that bias is under 1e-3 1/s for the horizons here. A limit
    cycle (an unstable linear loop bounded by a saturating policy) reached from a larger
    start shrinks towards its amplitude and can pass that ratio (measured: the speed-scheduled
    robust PPO at v = 40, mu = 0.9, 5 Hz, k = 3.83 > the linear margin 3.35, a 0.097 m
    oscillation on its 0.1 rad clip, last window 1 % below the middle one). So a loop whose
    controller output reaches its own limit (:attr:`Controller.output_limit`, a policy's
    clip) in the last window does not decay either: a decayed response is back in the
    range where the policy is its linear law, at a 1 % pulse far from the clip.
Horizon and window
    Long enough for the slowest mode the linear audit reports and for the slowest
    oscillation that can go unstable: ``T = max(settle_factor / sigma_min, n_periods * P)``
    clipped to ``[horizon_min_s, horizon_max_s]``, with ``sigma_min`` [1/s] the slowest
    decay rate of the audit's closed-loop poles and ``P = 2 pi / omega_min`` the period of
    the lowest crossover frequency of the audit's loop (gain or phase crossover); ``W =
    max(window_min_s, T / 10, 1.5 P)``, at most ``T / 4``.
Gain margins
    ``gain_margin_up``: the boundary of decay above ``k = 1``, i.e. the gain at which the
    connected set of decaying gains containing 1 ends; ``gain_margin_down`` the same below 1.
    Found by two batched rounds (``n_gains`` gains log-spaced up to ``k_max`` / down to
    ``k_min``, then ``n_gains`` inside the bracket): the bracket's geometric mean is
    reported, and its ratio (``resolution`` factor, < 1.01) is in the result. ``None``: the
    loop still decays at the end of the search range (no margin found within it). The
    range is 0.1-100 (-20 to +40 dB): below k = 0.1 the closed-loop poles of a loop without
    a lower margin approach the double integrator's and decay too slowly to be told from
    marginal ones within the horizon.
Delay margin
    ``delay_margin_s``: the largest delay at which the loop decays. Sub-step resolution by
    running the env at a finer period: first whole control periods ``m T`` up to
    ``delay_max_s``, then the env at ``T / substeps`` (the same ZOH plant, sampled finer;
    the controller still runs every ``T``) with the delays ``m T + j T / substeps`` inside
    the bracket. Reported: the midpoint of the last bracket; resolution ``T / substeps``
    (1 ms at the defaults). ``None``: still decays at ``delay_max_s``.

The linear audit's values are the sampled loop's (:func:`studies.audit.audit_point`, as the
env runs it): ``gain_margin_up = 10^(gain_margin_db / 20)``, ``gain_margin_down`` from
``gain_margin_lower_db`` (``None``: none), ``delay_margin_s`` (the continuous-time delay
equivalent ``PM / omega_c``; ``None``: infinite).

Verdict
    ``"linear audit confirmed"`` if at ``k = 1`` the measured and linear loops agree on
    stability and each margin agrees within ``agree_rel`` (10 %; for the delay margin, or
    the resolution if larger), where a margin beyond the search range counts as agreeing
    with a linear margin beyond it or infinite; otherwise ``"linear audit contradicted"``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from lanekeep_env.blas import one_blas_thread
from lanekeep_env.controller import Controller
from lanekeep_env.params import SensorGeometry, check_actuator_hz, check_mu, check_positive, check_v
from lanekeep_env.requirements import REQUIREMENTS
from lanekeep_env.scenarios import Scenario, get_scenario
from lanekeep_env.serialize import jsonify
from studies.audit import AuditPoint, audit_point

__all__ = [
    "CONFIRMED",
    "CONTRADICTED",
    "MarginPoint",
    "MarginSettings",
    "Margins",
    "decays",
    "linear_margins",
    "measure_margins",
    "measure_point",
    "simulate",
]

CONFIRMED = "linear audit confirmed"
CONTRADICTED = "linear audit contradicted"
#: A last window this far below the first (or below the largest |dy_S|) counts as decayed:
#: a float32 policy (SB3 casts observations to float32) keeps a settled loop moving at its
#: rounding level, about 5e-7 of the first window at 1 % excitation for a reference PPO
#: run (the earlier 64-64 actor); the speed-scheduled robust run settles at a 17 mm offset
#: (its trim) and moves there by 2-6e-9 m with no excitation at all (3e-7 of the offset),
#: more than 1e-5 of its 1 % pulse response.
FLOOR = 1e-5
#: Default excitations: 1 % and 100 % of the nominal curvature step 0.2 g / v^2.
EXCITATIONS: tuple[float, ...] = (0.01, 1.0)


@dataclass(frozen=True)
class MarginSettings:
    """Settings of the margin measurement (see the module docstring).

    Attributes
    ----------
    pulse_start_s, pulse_s : float
        Start and length of the curvature pulse [s].
    settle_factor : float
        Horizon ``T = settle_factor / sigma_min``, clipped to
        ``[horizon_min_s, horizon_max_s]`` [s].
    window_min_s : float
        Shortest window [s].
    decay_ratio : float
        The loop decays iff ``A_last < decay_ratio * A_mid`` (and ``A_last < A_first``),
        in (0, 1).
    n_periods : float
        The horizon holds at least this many periods of the slowest crossover.
    n_gains : int
        Gains per search round (two rounds), >= 8.
    k_max, k_min : float
        Search range of the gain margins (> 1, in (0, 1)).
    delay_max_s : float
        Largest delay searched [s] (raised to twice the linear delay margin if that is
        larger, at most 5 s).
    substeps : int
        Fine env steps per control period for the delay search (resolution T/substeps).
    limits : bool
        Keep the env's steering-angle and steering-rate limits (default off).
    agree_rel : float
        Relative agreement of measured and linear margins for the verdict.
    """

    pulse_start_s: float = 1.0
    pulse_s: float = 1.0
    settle_factor: float = 25.0
    horizon_min_s: float = 40.0
    horizon_max_s: float = 300.0
    window_min_s: float = 4.0
    decay_ratio: float = 0.99
    n_periods: float = 12.0
    n_gains: int = 25
    k_max: float = 100.0
    k_min: float = 0.1
    delay_max_s: float = 1.0
    substeps: int = 20
    limits: bool = False
    agree_rel: float = 0.10

    def __post_init__(self) -> None:
        for name in (
            "pulse_start_s",
            "pulse_s",
            "settle_factor",
            "horizon_min_s",
            "window_min_s",
            "delay_max_s",
            "agree_rel",
        ):
            check_positive(name, getattr(self, name))
        if not self.horizon_max_s >= self.horizon_min_s:
            raise ValueError(f"horizon_max_s must be >= horizon_min_s, got {self.horizon_max_s}")
        if not 0.0 < self.decay_ratio < 1.0:
            raise ValueError(f"decay_ratio must lie in (0, 1), got {self.decay_ratio}")
        if not self.k_max > 1.0 or not 0.0 < self.k_min < 1.0:
            raise ValueError(
                f"k_max must be > 1 and k_min in (0, 1), got {self.k_max}, {self.k_min}"
            )
        if int(self.n_gains) < 8 or int(self.substeps) < 1:
            raise ValueError(
                f"n_gains must be >= 8 and substeps >= 1, got {self.n_gains}, {self.substeps}"
            )


@dataclass(frozen=True)
class Margins:
    """Gain margins (factors, not dB; None: none / none found) and the delay margin [s]."""

    gain_margin_up: float | None
    gain_margin_down: float | None
    delay_margin_s: float | None


@dataclass(frozen=True)
class MarginPoint:
    """Measured and linear margins of one controller at one point and excitation.

    Attributes
    ----------
    controller : str
    v, mu, actuator_hz : float
        Operating point [m/s, -, Hz].
    excitation : float
        Pulse amplitude as a fraction of the nominal step 0.2 g / v^2.
    stable_measured, stable_linear : bool
        Decay at ``k = 1``, and stability of the linear closed loop.
    measured, linear : Margins
    ratio : dict
        ``measured / linear`` per margin (None where either is None).
    resolution : dict
        ``gain_margin_up`` / ``gain_margin_down``: the bracket ratio (factor);
        ``delay_margin_s``: the delay resolution [s].
    search : dict
        Search ranges and horizon (``k_max``, ``k_min``, ``delay_max_s``, ``horizon_s``,
        ``window_s``).
    verdict : str
        :data:`CONFIRMED` or :data:`CONTRADICTED`.
    runtime_s : float
    """

    controller: str
    v: float
    mu: float
    actuator_hz: float
    excitation: float
    stable_measured: bool
    stable_linear: bool
    measured: Margins
    linear: Margins
    ratio: dict[str, float | None]
    resolution: dict[str, float | None]
    search: dict[str, float]
    verdict: str
    runtime_s: float
    limits: bool = False
    agreement: dict[str, bool] = field(default_factory=dict)

    def to_json(self) -> dict:
        return jsonify(asdict(self))


# ---------------------------------------------------------------------------------------
# The closed loop in the env
# ---------------------------------------------------------------------------------------


def _scenario(
    geometry: SensorGeometry,
    v: float,
    mu: float,
    hz: float,
    dt: float,
    steps: int,
    limits: bool,
    base: Scenario | None,
) -> Scenario:
    sc = base or get_scenario("nominal")
    noise = {f"noise_{s}": 0.0 for s in ("dy_S", "dy_T", "r", "v", "rho_ref")}
    lim = {} if limits else {"delta_rate_max": math.inf, "delta_max": 0.6}
    return sc.replace(
        dt=dt,
        episode_steps=steps,
        v_range=(v, v),
        mu_range=(mu, mu),
        mu_steps=(0, 0),
        mu_step_with_curve=False,
        bandwidth_hz_range=(hz, hz),
        accel_prob=0.0,
        dy0_max=0.0,
        lane_margin=5.0,
        d_s=geometry.d_s,
        d_t=geometry.d_t,
        event_time_range=(0.0, 0.0),
        **noise,
        **lim,
    )


def simulate(
    controller: Controller,
    v: float,
    mu: float,
    actuator_hz: float,
    gains: Sequence[float],
    delays: Sequence[int],
    *,
    rho_amplitude: float,
    horizon_s: float,
    dt: float = 0.02,
    substeps: int = 1,
    pulse_start_s: float = 1.0,
    pulse_s: float = 1.0,
    geometry: SensorGeometry | None = None,
    limits: bool = False,
    base: Scenario | None = None,
    commands: bool = False,
) -> tuple[np.ndarray, ...]:
    """Run ``len(gains)`` perturbed closed loops side by side in the batched env.

    Parameters
    ----------
    controller : Controller
        Runs through :meth:`Controller.batch` at control period ``dt`` [s].
    gains : sequence of float
        Gain ``k_i`` at the steering command of loop ``i``.
    delays : sequence of int
        Delay of loop ``i`` in fine env steps of ``dt / substeps`` [s] each.
    rho_amplitude : float
        Curvature of the pulse [1/m].
    horizon_s : float
        Simulated time [s].
    substeps : int
        Env steps per control period (the env runs at ``dt / substeps``).
    commands : bool
        Also return the controller's own outputs.

    Returns
    -------
    dy_S : ndarray (n, ticks + 1)
        True ``dy_S`` [m] of each loop at the control instants ``0, dt, ..., horizon``.
    alive : ndarray of bool (n,)
        The car stayed on the road (no lane departure) for the whole horizon.
    u : ndarray (n, ticks + 1)
        With ``commands``: the controller's output [rad] at each control instant (before
        the gain and the delay; the last column is 0).
    """
    from lanekeep_env.vector_env import LaneKeepVectorEnv
    from studies.resolve import controller_geometry

    gains = np.asarray(gains, dtype=float)
    delays = np.asarray(delays, dtype=np.int64)
    n, M = len(gains), int(substeps)
    if delays.shape != (n,) or np.any(delays < 0):
        raise ValueError("delays must be one non-negative integer per gain")
    geom = geometry or controller_geometry(controller)
    ticks = round(horizon_s / dt)
    steps = ticks * M
    sc = _scenario(geom, v, mu, actuator_hz, dt / M, steps + 1, limits, base)
    env = LaneKeepVectorEnv(n, sc)
    k_on, k_off = round(pulse_start_s / dt) * M, round((pulse_start_s + pulse_s) / dt) * M
    _, info = env.reset(
        seed=0,
        options=dict(
            v0=v,
            mu0=mu,
            bandwidth_hz=actuator_hz,
            dy0=0.0,
            accel=0.0,
            rho_events=((k_on, float(rho_amplitude)), (k_off, 0.0)),
            mu_events=(),
        ),
    )
    act = controller.batch(n, v=v, dt=dt)
    hist = np.zeros((n, ticks + 1))  # controller outputs, times k
    u = np.zeros((n, ticks + 1)) if commands else None
    dy = np.empty((n, ticks + 1))
    alive = np.ones(n, dtype=bool)
    rows = np.arange(n)
    scale = 1.0 / sc.delta_max
    for i in range(steps):
        if i % M == 0:
            j = i // M
            dy[:, j] = info["dy_S"]
            out = act(info["measured"])
            hist[:, j] = gains * out
            if u is not None:
                u[:, j] = out
        src = (i - delays) // M
        a = np.where(src >= 0, hist[rows, np.maximum(src, 0)], 0.0) * scale
        if not np.isfinite(a).all():  # rare: nan_to_num alone costs more than the step
            np.nan_to_num(a, copy=False, nan=0.0, posinf=1.0, neginf=-1.0)
        _, _, term, _, info = env.step(a)
        alive &= ~term
    dy[:, ticks] = info["dy_S"]
    env.close()
    alive = alive & np.isfinite(dy).all(axis=1)
    return (dy, alive, u) if commands else (dy, alive)


def decays(
    dy: np.ndarray,
    alive: np.ndarray,
    dt: float,
    window_s: float,
    first_start_s: float,
    decay_ratio: float,
    *,
    u: np.ndarray | None = None,
    output_limit: float | None = None,
) -> np.ndarray:
    """The stability criterion of the module docstring, per row of ``dy`` (n, ticks + 1);
    with the controller's outputs ``u`` (same shape) and its ``output_limit`` [rad], a row
    whose ``|u|`` reaches the limit in the last window does not decay."""
    w = max(2, round(window_s / dt))
    if u is not None and output_limit is not None:
        # the last window of samples ending at the final state (u has no final command)
        late = np.abs(u[:, -w - 1 : -1]) >= output_limit * (1 - 1e-9)
        alive = alive & ~late.any(axis=1)
    k0 = round(first_start_s / dt)
    n = dy.shape[1]
    first = np.ptp(dy[:, k0 : k0 + w], axis=1)
    mid = np.ptp(dy[:, n // 2 - w : n // 2], axis=1)
    last = np.ptp(dy[:, -w:], axis=1)
    level = np.max(np.abs(dy[:, k0:]), axis=1)
    with np.errstate(invalid="ignore"):
        # down at the policy's numerical resolution (relative to the signal's size)
        floor = last <= FLOOR * np.maximum(first, level)
        return alive & (last < first) & (floor | (last < decay_ratio * mid))


# ---------------------------------------------------------------------------------------
# Searches
# ---------------------------------------------------------------------------------------


def _boundary(values: np.ndarray, ok: np.ndarray) -> int | None:
    """Index of the first value (in the given order, starting next to k = 1) whose loop
    does not decay; None if all decay."""
    bad = np.flatnonzero(~ok)
    return int(bad[0]) if len(bad) else None


def _bracket(lo: float, hi: float, fine: np.ndarray, ok: np.ndarray) -> tuple[float, float]:
    """Refine the bracket (lo decays, hi does not) by the first non-decaying ``fine`` value."""
    j = _boundary(fine, ok)
    if j is None:
        return float(fine[-1]), hi
    return (lo if j == 0 else float(fine[j - 1])), float(fine[j])


def _gain_rounds(
    run: Callable[[np.ndarray], np.ndarray], limit: float, n: int
) -> tuple[float | None, float | None]:
    """Two rounds of the gain search from k = 1 towards ``limit``: (margin, bracket ratio)."""
    ks = np.geomspace(1.0, limit, n)[1:]
    j = _boundary(ks, run(ks))
    if j is None:
        return None, None
    lo, hi = (1.0 if j == 0 else float(ks[j - 1])), float(ks[j])
    fine = np.geomspace(lo, hi, n + 2)[1:-1]
    lo, hi = _bracket(lo, hi, fine, run(fine))
    return math.sqrt(lo * hi), max(hi / lo, lo / hi)


def linear_margins(p: AuditPoint) -> Margins:
    """The audit point's margins in the form of :class:`Margins` (factors, seconds)."""
    up = 10 ** (p.gain_margin_db / 20) if math.isfinite(p.gain_margin_db) else None
    down = 10 ** (p.gain_margin_lower_db / 20) if math.isfinite(p.gain_margin_lower_db) else None
    dm = p.delay_margin_s if p.stable and math.isfinite(p.delay_margin_s) else None
    if not p.stable:
        dm = 0.0
    return Margins(up, down, dm)


def _horizon(p: AuditPoint, st: MarginSettings) -> tuple[float, float]:
    poles = np.asarray(p.poles, dtype=complex)
    if p.dt:
        poles = poles[np.abs(poles) > 1e-300]
        rates = -np.log(poles).real / p.dt
    else:
        rates = -poles.real
    rates = rates[rates > 1e-9]
    sigma = float(np.min(rates)) if len(rates) else 1.0
    freqs = [
        2 * math.pi * f
        for f in (p.crossover_hz, p.phase_crossover_hz, p.phase_crossover_lower_hz)
        if f is not None and math.isfinite(f) and f > 0
    ]
    period = 2 * math.pi / min(freqs) if freqs else 1.0
    T = max(st.settle_factor / sigma, st.n_periods * period)
    T = min(max(T, st.horizon_min_s), st.horizon_max_s)
    W = max(st.window_min_s, T / 10, 1.5 * period)
    return T, min(W, T / 4)


def _agree(m: float | None, lin: float | None, rel: float, res: float, beyond: bool) -> bool:
    if m is None and lin is None:
        return True
    if m is None:
        return beyond  # none found in the range, and the linear one lies beyond it
    if lin is None:
        return False
    return abs(m - lin) <= max(rel * abs(lin), res)


def check_excitation(excitation: float, v: float) -> float:
    """``excitation`` (a fraction of the nominal step ``0.2 g / v^2``) if it is > 0 and its
    pulse lies in the env's curvature range (``OPTION_RANGES["rho"]``, +-2 x 0.2 g / (1 m/s)^2:
    an excitation of at most ``2 v^2``, 3200 at 40 m/s); else a ``ValueError`` naming it."""
    from lanekeep_env.env import OPTION_RANGES

    e = check_positive("excitation (fraction of the nominal step)", excitation)
    hi, step = OPTION_RANGES["rho"][1], REQUIREMENTS.rho_ref_max(v)
    if e * step > hi:
        e_max = hi / step
        while e_max * step > hi:  # the largest excitation whose pulse the env accepts
            e_max = math.nextafter(e_max, 0.0)
        shown = f"{e_max:.6g}" if float(f"{e_max:.6g}") <= e_max else repr(e_max)
        raise ValueError(
            f"excitation (fraction of the nominal step) must lie in (0, {shown}] at "
            f"v = {v:g} m/s (a curvature pulse of at most {hi:.4g} 1/m), got {excitation!r}"
        )
    return e


@one_blas_thread
def measure_point(
    controller: Controller,
    v: float,
    mu: float,
    actuator_hz: float,
    excitation: float,
    *,
    settings: MarginSettings | None = None,
    audit: AuditPoint | None = None,
    geometry: SensorGeometry | None = None,
    base: Scenario | None = None,
) -> MarginPoint:
    """Measure the margins of ``controller`` at one point and excitation (module docstring).

    Parameters
    ----------
    controller : Controller
    v, mu, actuator_hz : float
        Speed > 0 [m/s], adhesion in (0, 1], actuator bandwidth > 0 [Hz].
    excitation : float
        Pulse amplitude as a fraction of the nominal step, > 0.
    settings : MarginSettings, optional
    audit : AuditPoint, optional
        The linear audit at this point (computed if not given).
    geometry : SensorGeometry, optional
        Default: the controller's (:func:`studies.resolve.controller_geometry`).
    base : Scenario, optional
        Scenario whose other fields the test env keeps (default ``nominal``).
    """
    from studies.resolve import controller_geometry

    t0 = time.perf_counter()
    v, mu = check_v(v), check_mu(mu)
    actuator_hz = check_actuator_hz(actuator_hz)
    excitation = check_excitation(excitation, v)
    st = settings or MarginSettings()
    geom = geometry or controller_geometry(controller)
    lin_pt = audit or audit_point(controller, v, mu, actuator_hz, geometry=geom)
    lin = linear_margins(lin_pt)
    dt = float(lin_pt.dt) if lin_pt.dt else 0.02
    T, W = _horizon(lin_pt, st)
    rho = excitation * REQUIREMENTS.rho_ref_max(v)
    first_start = st.pulse_start_s + st.pulse_s
    common = dict(
        rho_amplitude=rho,
        horizon_s=T,
        dt=dt,
        pulse_start_s=st.pulse_start_s,
        pulse_s=st.pulse_s,
        geometry=geom,
        limits=st.limits,
        base=base,
    )

    limit = getattr(controller, "output_limit", None)

    def run(gains, delays, substeps=1):
        dy, alive, u = simulate(
            controller,
            v,
            mu,
            actuator_hz,
            gains,
            delays,
            substeps=substeps,
            commands=True,
            **common,
        )
        return decays(dy, alive, dt, W, first_start, st.decay_ratio, u=u, output_limit=limit)

    n = int(st.n_gains)
    d_max = min(max(st.delay_max_s, 2 * (lin.delay_margin_s or 0.0)), 5.0)
    m_max = max(1, math.ceil(d_max / dt))
    # round 1: k = 1, the gains up and down, and whole-period delays, in one batch
    up1 = np.geomspace(1.0, st.k_max, n)[1:]
    down1 = np.geomspace(1.0, st.k_min, n)[1:]
    dl1 = np.arange(1, m_max + 1)
    gains = np.concatenate([[1.0], up1, down1, np.ones(len(dl1))])
    delays = np.concatenate([np.zeros(1 + 2 * len(up1), dtype=np.int64), dl1])
    ok = run(gains, delays)
    stable = bool(ok[0])
    cached = {"up": ok[1 : 1 + len(up1)], "down": ok[1 + len(up1) : 1 + 2 * len(up1)]}
    delay_ok = ok[1 + 2 * len(up1) :]

    def make_runner(key):
        calls = {"n": 0}

        def r(ks):
            calls["n"] += 1
            if calls["n"] == 1:
                return cached[key]
            return run(ks, np.zeros(len(ks), dtype=np.int64))

        return r

    if stable:
        gm_up, res_up = _gain_rounds(make_runner("up"), st.k_max, n)
        gm_dn, res_dn = _gain_rounds(make_runner("down"), st.k_min, n)
        j = _boundary(dl1, delay_ok)
        h = dt / st.substeps
        if j is None:
            dm, res_d = None, None
        else:
            m_lo = 0 if j == 0 else int(dl1[j - 1])  # whole periods that decay
            M = int(st.substeps)
            fine = m_lo * M + np.arange(1, M)
            okf = run(np.ones(len(fine)), fine, substeps=M)
            lo, hi = _bracket(m_lo * M, (m_lo + 1) * M, fine, okf)
            dm, res_d = 0.5 * (lo + hi) * h, h
    else:
        gm_up = gm_dn = res_up = res_dn = res_d = None
        dm = 0.0
    measured = Margins(gm_up, gm_dn, dm)

    def ratio(a, b):
        return None if a is None or b is None or b == 0 else a / b

    rel = st.agree_rel
    agreement = {
        "stable": stable == lin_pt.stable,
        "gain_margin_up": _agree(
            gm_up,
            lin.gain_margin_up,
            rel,
            0.0,
            lin.gain_margin_up is None or lin.gain_margin_up > st.k_max,
        ),
        "gain_margin_down": _agree(
            gm_dn,
            lin.gain_margin_down,
            rel,
            0.0,
            lin.gain_margin_down is None or lin.gain_margin_down < st.k_min,
        ),
        "delay_margin_s": _agree(
            dm,
            lin.delay_margin_s,
            rel,
            res_d or 0.0,
            lin.delay_margin_s is None or lin.delay_margin_s > d_max,
        ),
    }
    return MarginPoint(
        controller=controller.name,
        v=v,
        mu=mu,
        actuator_hz=actuator_hz,
        excitation=excitation,
        stable_measured=stable,
        stable_linear=bool(lin_pt.stable),
        measured=measured,
        linear=lin,
        ratio={
            "gain_margin_up": ratio(gm_up, lin.gain_margin_up),
            "gain_margin_down": ratio(gm_dn, lin.gain_margin_down),
            "delay_margin_s": ratio(dm, lin.delay_margin_s),
        },
        resolution={"gain_margin_up": res_up, "gain_margin_down": res_dn, "delay_margin_s": res_d},
        search={
            "k_max": st.k_max,
            "k_min": st.k_min,
            "delay_max_s": m_max * dt,
            "horizon_s": T,
            "window_s": W,
        },
        verdict=CONFIRMED if all(agreement.values()) else CONTRADICTED,
        runtime_s=time.perf_counter() - t0,
        limits=st.limits,
        agreement=agreement,
    )


def measure_margins(
    controllers: Sequence[Controller],
    v: Sequence[float],
    mu: Sequence[float],
    actuator_hz: Sequence[float],
    excitations: Sequence[float] = EXCITATIONS,
    *,
    settings: MarginSettings | None = None,
    base: Scenario | None = None,
    progress: bool = True,
) -> list[MarginPoint]:
    """:func:`measure_point` over controllers x v x mu x actuator x excitation (the linear
    audit computed once per point), with a progress bar."""
    from tqdm.auto import tqdm

    from studies.audit import check_grid
    from studies.resolve import controller_geometry

    vs, mus, hzs = check_grid(v, mu, actuator_hz)
    if not excitations:
        raise ValueError("excitation: the list is empty")
    exc = [check_excitation(e, min(vs)) for e in excitations]  # tightest at the lowest v
    jobs = [(c, a, b, h) for c in controllers for a in vs for b in mus for h in hzs]
    out: list[MarginPoint] = []
    bar = tqdm(total=len(jobs) * len(exc), desc="margins", unit="point", disable=not progress)
    for c, a, b, h in jobs:
        geom = controller_geometry(c)
        lin = audit_point(c, a, b, h, geometry=geom)
        for e in exc:
            bar.set_postfix_str(f"{c.name} v={a:g} mu={b:g} {h:g} Hz e={e:g}")
            out.append(
                measure_point(c, a, b, h, e, settings=settings, audit=lin, geometry=geom, base=base)
            )
            bar.update()
    bar.close()
    return out

"""The loop audit applied to every steering controller, classical or learned.

At each operating point (speed v, adhesion mu, actuator bandwidth) the controller's LTI
form ``delta = K(s) y`` (:meth:`lanekeep_env.controller.Controller.lti`) is closed around
the plant of :func:`lanekeep_env.plant.lateral_plant_ss` and checked against the
requirements of the paper (docs/model.md, sections 2.2-2.3).

The loop, its poles and margins are computed by the project's loop-analysis core,
:mod:`lanekeep_env.loop_analysis` (which the classical designs' gain scheduling and the
linearization of learned policies use too), and every threshold is read from one
:class:`lanekeep_env.requirements.Requirements` (default ``REQUIREMENTS``; the
``thresholds`` argument, whose old class name ``AuditThresholds`` is an alias of it). The
``phase_margin`` and ``gain_margin`` verdicts are :meth:`LoopMargins.meets`, the same test
by which :mod:`classical.schedule` admits a gain.

Definitions (all frequencies in rad/s unless the name ends ``_hz``)
-------------------------------------------------------------------
Loop, sampling, stability, margins
    As defined in :mod:`lanekeep_env.loop_analysis` (the loop ``L`` broken at the steering
    command, ``rho_ref`` feedforward; a continuous design sampled at
    ``AuditSettings.control_dt`` by its own method, :func:`controller_form`, against the car
    sampled with a zero-order hold, ``control_dt = 0`` the continuous idealization;
    ``ct.stability_margins`` and ``ct.disk_margins``). In the report: ``gain_margin_db`` is
    the upper gain margin (> 0 dB; JSON null: none, infinite), ``gain_margin_lower_db`` the
    lower one (< 0 dB; null: none); ``phase_margin_deg`` null: no gain crossover; for an
    unstable closed loop the margins are still the crossings of L, but ``delay_margin_s``
    and ``disk_margin_alpha`` are 0.
Damping
    ``min_damping``: the least damping ``-Re(s)/|s|`` of the closed-loop poles whose natural
    frequency is at most ``Requirements.damping_band_fraction`` times the actuator
    bandwidth (the actuator's own poles, damping 0.5 for the Butterworth of eq. 8, stay
    near omega_a in closed loop and are not the car's damping); discrete poles are mapped
    by ``s = ln(z)/dt``. ``min_damping_all`` is over all poles. Compared with ``car_D_p``,
    the damping of the open-loop car's pole pair, eq. (22) (the manually steered car).
H
    ``H = dy_S/rho_ref`` of the closed loop (controller's feedforward included, exact
    kinematics of :func:`lanekeep_env.transfer.H_tf`); ``H_inf`` its peak gain over
    omega >= 0 (grid, refined) against bound (17), ``H_bound = 0.15 / (0.2 g / v^2)``.
    ``H_paper_inf`` (only for controllers that read ``dy_S`` alone): the peak of the
    paper's form (19), ``v^2/(s^2 + C A V_S) = H v / (v + d_S s)``.
Bandwidth
    From ``ddot y_ref = v^2 rho_ref`` to ``ddot y_S`` (plant output ``ay_S``) in closed loop:
    the first frequency where the gain falls 3 dB (a factor 10^(-3/20), as in
    ``ct.bandwidth``) below its DC value (which is 1).
    ``None``: unstable, or no -3 dB point below ``omega_max``.
HF gain
    ``hf_gain``: the largest ``|ddot y_S / ddot y_ref|`` at or above ``bandwidth_max_hz``
    (5 Hz; discrete: up to the Nyquist frequency), at ``hf_gain_hz``
    (:func:`lanekeep_env.loop_checks.band_peak`). The ``hf_gain`` verdict asks it to stay
    at or below ``hf_gain_max_db`` (-3 dB): the gain may not come back above -3 dB in the
    5-10 Hz body resonance after a first -3 dB point below 5 Hz.
Noise gain
    ``noise_gain_hf`` [rad/m]: ``max sum_i |K_i(j omega)|`` over the displacement inputs
    (``dy_S``, ``dy_T``) for ``noise_band_lo_hz <= f <= noise_band_hi_hz`` (discrete: up to
    the Nyquist frequency); ``noise_gain_crossover`` the same sum at the gain crossover.
    The roll-off verdict asks ``noise_gain_hf <= noise_rolloff_max_ratio *
    noise_gain_crossover`` (the controller must roll off itself, docs/model.md section 2.3).
    The crossover is the loop's first (lowest) gain crossover, ``first_crossover_hz``.
    ``rolloff``: the same ratio for each signal the controller reads, on its own (a gyro
    or curvature-preview gain that grows towards the Nyquist frequency fails
    ``rolloff_inputs`` however the displacement inputs roll off).
Margins over every crossover
    ``phase_margin_deg`` is the worst over all gain crossovers
    (``crossover_phase_margins_deg`` lists them all), so a second crossover at a high
    frequency with a bad phase is not hidden by a benign first one; ``crossover_hz`` is
    where the worst one is.
Damping of every pole
    ``damping_all`` asks ``min_damping_all >= damping_floor``: a controller mode outside the
    band (e.g. a pole near z = -1, ringing at the Nyquist frequency) is held to a floor.
Steering
    ``step_delta_peak_rad`` and ``step_rate_peak_rad_s``: peak steering angle and rate for
    the nominal curvature step (:func:`lanekeep_env.loop_checks.step_steering`), against the
    angle and rate limits of the env's scenario (``AuditSettings.scenario``;
    ``delta_max``, ``delta_rate_max``), the angle limit lowered to the controller's own
    ``output_limit`` if it has a smaller one (a policy's steering clip). ``noise_delta_rms_rad`` and
    ``noise_rate_rms_rad_s``: the stationary RMS steering angle and rate that the scenario's
    white sensor noise causes through the sampled closed loop
    (:func:`lanekeep_env.loop_checks.noise_steering`, a discrete Lyapunov equation; NaN for
    the continuous idealization, which then fails ``steering_noise``); the verdict asks
    ``3 sigma <= noise_rate_3sigma_fraction * delta_rate_max``.
Verdict sets
    :data:`VERDICT_SETS`: ``project`` and ``paper``; a point passes a set if it passes each
    of the set's verdicts.
Step
    ``peak_dy_step_m``: ``max_t |dy_S(t)|`` for the nominal curvature step
    ``rho_ref = 0.2 g / v^2`` (``ct.forced_response`` of the closed loop, long enough to
    settle: ``step_settle_factor`` over the slowest pole's decay rate, within
    ``[step_t_min_s, step_t_max_s]``).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace

import control as ct
import numpy as np

from lanekeep_env.analysis import pole_pair
from lanekeep_env.blas import one_blas_thread
from lanekeep_env.controller import Controller
from lanekeep_env.loop_analysis import (
    DISPLACEMENT_INPUTS,
    FEEDBACK_INPUTS,
    AnalysisSettings,
    ClosedLoop,
    LoopMargins,
    bandwidth,
    build_closed_loop,
    closed_loop_at,
    controller_form,
    freqresp,
    gm_pole_distance,
    is_stable,
    loop_margins,
    peak_gain,
    poles_damping,
)
from lanekeep_env.loop_checks import (
    SteeringLimits,
    band_peak,
    noise_steering,
    rolloff_ratios,
    step_horizon,
    step_steering,
)
from lanekeep_env.params import (
    SensorGeometry,
    VehicleParams,
    check_actuator_hz,
    check_mu,
    check_v,
)
from lanekeep_env.requirements import REQUIREMENTS, Requirements
from lanekeep_env.serialize import jsonify as _jsonify
from lanekeep_env.signals import SignalNames

__all__ = [
    "DEFAULT_ACTUATOR_HZ",
    "DEFAULT_MU",
    "DEFAULT_V",
    "DISPLACEMENT_INPUTS",
    "FEEDBACK_INPUTS",
    "FEEDFORWARD_INPUTS",
    "VERDICTS",
    "VERDICT_SETS",
    "AuditGrid",
    "AuditPoint",
    "AuditSettings",
    "AuditThresholds",
    "ClosedLoop",
    "G",
    "H_bound",
    "LoopMargins",
    "LoopResponse",
    "Requirements",
    "audit_grid",
    "audit_point",
    "build_closed_loop",
    "check_grid",
    "closed_loop_at",
    "controller_form",
    "loop_margins",
    "loop_response",
    "representative_points",
]

#: Gravity [m/s^2] used in the nominal curvature step and bound (17).
G = REQUIREMENTS.g
#: Default grid: v [m/s], mu [-], actuator bandwidth [Hz].
DEFAULT_V: tuple[float, ...] = (10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0)
DEFAULT_MU: tuple[float, ...] = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
DEFAULT_ACTUATOR_HZ: tuple[float, ...] = (5.0, 10.0)
#: Controller inputs that are feedforward from the road (not in the loop); the core also
#: admits a linearized policy's ``trim`` (:data:`lanekeep_env.loop_analysis.EXOGENOUS_INPUTS`).
FEEDFORWARD_INPUTS = SignalNames("feedforward")  # of the table lanekeep_env.signals
#: The two verdict sets. ``project``: the margins that the gain scheduling and the
#: margin-aware training are built around (PM 35 deg, GM 6 dB, disk alpha 0.5, damping
#: 0.3). ``paper``: the paper's requirements (sections 2.2-2.3: PM 50 deg, damping of the
#: manually steered car, bandwidth < 5 Hz, noise roll-off). Both hold a loop to bound (17),
#: the nominal step's 0.15 m and the checks that a law passing the margins can still fail
#: (every pole damped, the closed loop below -3 dB above 5 Hz, every input rolled off, the
#: nominal step's steering and the noise-driven steering rate within the env's limits).
VERDICT_SETS: dict[str, tuple[str, ...]] = {
    "project": (
        "stable",
        "H_bound",
        "peak_dy",
        "phase_margin",
        "gain_margin",
        "disk_margin",
        "damping_all",
        "hf_gain",
        "rolloff_inputs",
        "steering_peak",
        "steering_noise",
    ),
    "paper": (
        "stable",
        "H_bound",
        "peak_dy",
        "phase_margin_paper",
        "gain_margin",
        "damping",
        "damping_all",
        "bandwidth",
        "hf_gain",
        "noise_rolloff",
        "rolloff_inputs",
        "steering_peak",
        "steering_noise",
    ),
}
#: Verdict names, in report order (every verdict of either set).
VERDICTS = (
    "stable",
    "H_bound",
    "peak_dy",
    "bandwidth",
    "hf_gain",
    "damping",
    "damping_all",
    "noise_rolloff",
    "rolloff_inputs",
    "phase_margin",
    "phase_margin_paper",
    "gain_margin",
    "disk_margin",
    "steering_peak",
    "steering_noise",
)


#: The requirements the verdicts check (one object for the project, see
#: :class:`lanekeep_env.requirements.Requirements`); ``AuditThresholds`` is its old name.
AuditThresholds = Requirements


@dataclass(frozen=True)
class AuditSettings(AnalysisSettings):
    """Numerical settings of the audit: the loop analysis's
    (:class:`lanekeep_env.loop_analysis.AnalysisSettings`: frequency grid, ``epsw``,
    ``frd_check``, ``control_dt``) and the audit's own.

    Attributes
    ----------
    noise_band_lo_hz, noise_band_hi_hz : float
        Band of the high-frequency noise gain [Hz].
    step_dt_s : float
        Smallest time step of the coarse continuous step simulation [s]; peaks are refined
        at a tenth of it.
    step_max_samples : int
        Most samples of the coarse continuous step simulation.
    step_settle_factor : float
        Simulated time = this / (slowest closed-loop decay rate) [s], clipped to
        ``[step_t_min_s, step_t_max_s]``.
    scenario : str
        The env scenario whose steering limits and sensor noise the steering checks use
        (:meth:`lanekeep_env.loop_checks.SteeringLimits.from_scenario`).
    """

    noise_band_lo_hz: float = 5.0
    noise_band_hi_hz: float = 50.0
    step_dt_s: float = 0.01
    step_settle_factor: float = 10.0
    step_t_min_s: float = 10.0
    step_t_max_s: float = 120.0
    step_max_samples: int = 2000
    scenario: str = "nominal"

    def limits(self) -> SteeringLimits:
        """The env's steering limits and noise levels of :attr:`scenario`."""
        return _limits(self.scenario)


@functools.lru_cache(maxsize=8)
def _limits(scenario: str) -> SteeringLimits:
    return SteeringLimits.from_scenario(scenario)


def H_bound(v: float, thresholds: Requirements | None = None) -> float:
    """Bound (17) on |H(j omega)|: ``0.15 / (0.2 g / v^2)`` [m per 1/m]
    (:meth:`Requirements.bound17`)."""
    return (thresholds or REQUIREMENTS).bound17(v)


# ---------------------------------------------------------------------------------------
# One operating point
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AuditPoint:
    """Audit of one operating point (see the module docstring for every definition).

    Infinite or undefined values are ``math.inf`` / ``math.nan`` here and ``null`` in
    :meth:`to_json`.
    """

    v: float
    mu: float
    actuator_hz: float
    dt: float
    stable: bool
    gain_margin_db: float
    gain_margin_lower_db: float
    phase_margin_deg: float
    delay_margin_s: float
    disk_margin_alpha: float
    disk_gain_margin_db: float
    disk_phase_margin_deg: float
    crossover_hz: float
    phase_crossover_hz: float
    phase_crossover_lower_hz: float
    min_damping: float
    min_damping_all: float
    car_D_p: float
    H_inf: float
    H_paper_inf: float
    H_bound: float
    bandwidth_hz: float
    noise_gain_hf: float
    noise_gain_crossover: float
    peak_dy_step_m: float
    first_crossover_hz: float
    crossover_phase_margins_deg: tuple[float, ...]
    hf_gain: float
    hf_gain_hz: float
    rolloff: dict[str, float]
    step_delta_peak_rad: float
    step_rate_peak_rad_s: float
    noise_delta_rms_rad: float
    noise_rate_rms_rad_s: float
    delta_max: float
    delta_rate_max: float
    verdicts: dict[str, bool]
    checks: dict[str, float]
    poles: tuple[complex, ...] = field(default=(), repr=False)

    def to_json(self) -> dict:
        """JSON-ready dict (no ``poles``); inf/NaN become ``None``."""
        d = asdict(self)
        d.pop("poles")
        return _jsonify(d)


def _step_peak(sys: ct.StateSpace, poles: np.ndarray, amplitude: float, s: AuditSettings) -> float:
    """max_t |dy_S(t)| for a step of ``amplitude`` in rho_ref (output 0 of ``sys``).

    Continuous loops: a coarse ``ct.forced_response`` over the settling horizon (at most
    ``s.step_max_samples`` samples, step >= ``s.step_dt_s``), then each of the two
    largest local maxima re-simulated finely (``s.step_dt_s / 10``) from the state one
    coarse sample before it. Discrete loops: every sample.
    """
    t_end = step_horizon(
        poles, float(sys.dt or 0.0), s.step_settle_factor, s.step_t_min_s, s.step_t_max_s
    )
    siso = sys[0, 0]
    if sys.dt:
        T = np.arange(0.0, t_end + sys.dt / 2, float(sys.dt))
        resp = ct.forced_response(siso, T, amplitude * np.ones_like(T))
        return float(np.max(np.abs(resp.outputs)))
    step = max(s.step_dt_s, t_end / s.step_max_samples)
    T = np.arange(0.0, t_end + step / 2, step)
    resp = ct.forced_response(siso, T, amplitude * np.ones_like(T), return_x=True)
    y = np.abs(np.asarray(resp.outputs))
    X = np.asarray(resp.states)
    peak = float(np.max(y))
    inner = np.nonzero((y[1:-1] >= y[:-2]) & (y[1:-1] >= y[2:]))[0] + 1
    for i in inner[np.argsort(y[inner])[::-1][:2]]:
        Tf = np.linspace(T[i - 1], T[i + 1], 2 * round(10 * step / s.step_dt_s) + 1)
        fine = ct.forced_response(siso, Tf, amplitude * np.ones_like(Tf), X0=X[:, i - 1])
        peak = max(peak, float(np.max(np.abs(np.asarray(fine.outputs)))))
    return peak


@one_blas_thread
def audit_point(
    controller: Controller,
    v: float,
    mu: float,
    actuator_hz: float,
    *,
    K: ct.StateSpace | None = None,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    thresholds: Requirements | None = None,
    settings: AuditSettings | None = None,
) -> AuditPoint:
    """Audit ``controller`` at speed ``v`` [m/s], adhesion ``mu``, actuator ``actuator_hz``.

    Parameters
    ----------
    controller : Controller
        Its :meth:`~Controller.lti` form at ``v`` is analysed (pass ``K`` to reuse one).
    v, mu, actuator_hz : float
        Operating point: speed > 0 [m/s], adhesion in (0, 1], actuator -3 dB bandwidth
        [Hz] > 0 (eq. 8).
    K : StateSpace, optional
        ``controller.lti(v)``, if already computed.
    vehicle, geometry : optional
        Car (Table 1) and sensor geometry (see :func:`studies.resolve.controller_geometry`;
        default SensorGeometry()).
    thresholds, settings : optional
        Requirement thresholds and numerical settings.

    Returns
    -------
    AuditPoint
    """
    v, mu = check_v(v), check_mu(mu)
    actuator_hz = check_actuator_hz(actuator_hz)
    th = thresholds or REQUIREMENTS
    st = settings or AuditSettings()
    geom = geometry or SensorGeometry()
    cl = closed_loop_at(
        controller, v, mu, actuator_hz, K=K, vehicle=vehicle, geometry=geom, settings=st
    )
    dt = cl.dt
    omega = st.omega(dt)

    poles = cl.poles()
    stable = is_stable(poles, dt)
    wn, zeta = poles_damping(poles, dt)
    band = wn <= th.damping_band_fraction * 2 * math.pi * actuator_hz
    min_damping = float(np.min(zeta[band])) if np.any(band) else math.nan
    min_damping_all = float(np.min(zeta)) if len(zeta) else math.nan
    _, car_D_p = pole_pair(v, mu, vehicle)

    m = loop_margins(cl.L, omega, st)
    bound = H_bound(v, th)
    # roll-off is measured against the loop's first gain crossover, its bandwidth
    wc = min(m.gain_crossovers) if m.gain_crossovers else math.nan
    w_band = omega[
        (omega >= 2 * math.pi * st.noise_band_lo_hz) & (omega <= 2 * math.pi * st.noise_band_hi_hz)
    ]
    rolloff = rolloff_ratios(cl, w_band, wc)
    limits = st.limits()
    own = getattr(controller, "output_limit", None)  # a policy's own steering clip
    if own is not None and own < limits.delta_max:
        limits = replace(limits, delta_max=float(own))
    if cl.K_disp is not None:
        w_noise = omega[
            (omega >= 2 * math.pi * st.noise_band_lo_hz)
            & (omega <= 2 * math.pi * st.noise_band_hi_hz)
        ]
        noise_hf = (
            float(np.max(np.abs(freqresp(cl.K_disp, w_noise)).sum(axis=(1, 2))))
            if len(w_noise)
            else math.nan
        )
        noise_wc = (
            float(np.abs(freqresp(cl.K_disp, np.array([wc]))).sum())
            if math.isfinite(wc)
            else math.nan
        )
    else:
        noise_hf = noise_wc = 0.0

    if stable:
        H_inf = peak_gain(cl.T, omega, out=0)
        H_paper_inf = math.nan
        if cl.feedback_inputs == ("dy_S",) and not cl.feedforward_inputs and not dt:
            # eq. (19): v^2/(s^2 + C A V_S) = H v/(v + d_S s), see transfer.H_tf
            paper = cl.T[0, 0] * ct.ss(ct.tf([v], [geom.d_s, v])) if geom.d_s > 0 else None
            if paper is not None:
                H_paper_inf = peak_gain(ct.ss(paper), omega, out=0)
        bw = bandwidth(cl.T, omega, out=1, scale=v**2)
        bandwidth_hz = bw / (2 * math.pi)
        peak = _step_peak(cl.T, poles, th.rho_ref_max(v), st)
        delay = m.delay_margin_s
        alpha = m.disk_alpha
        hf, w_hf = band_peak(cl.T, omega, 2 * math.pi * th.bandwidth_max_hz, out=1, scale=v**2)
        step_delta, step_rate = step_steering(
            cl,
            th.rho_ref_max(v),
            factor=st.step_settle_factor,
            t_min=st.step_t_min_s,
            t_max=st.step_t_max_s,
            dt_cont=st.step_dt_s / 2,
        )
        noise_delta, noise_rate = noise_steering(cl, limits.noise)
    else:
        H_inf = H_paper_inf = bandwidth_hz = peak = math.nan
        hf = w_hf = step_delta = step_rate = noise_delta = noise_rate = math.nan
        delay = alpha = 0.0

    gm_db = m.gain_margin_db
    pm = m.phase_margin_deg
    ratio_ok = (
        math.isfinite(noise_hf)
        and math.isfinite(noise_wc)
        and noise_hf <= th.noise_rolloff_max_ratio * noise_wc
    )
    meets = m.meets(th)  # enough margin: the one definition the gain scheduling uses too
    verdicts = {
        "stable": stable,
        "H_bound": stable and H_inf <= bound,
        "peak_dy": stable and peak <= th.dy_nominal_m,
        "bandwidth": stable and math.isfinite(bandwidth_hz) and bandwidth_hz < th.bandwidth_max_hz,
        "hf_gain": stable and hf <= th.hf_gain_max,
        "damping": stable and math.isfinite(min_damping) and min_damping >= car_D_p,
        "damping_all": stable and min_damping_all >= th.damping_floor,
        "noise_rolloff": stable and ratio_ok,
        "rolloff_inputs": stable
        and bool(rolloff)
        and all(x <= th.noise_rolloff_max_ratio for x in rolloff.values()),
        "phase_margin": stable and meets["phase_margin"],
        "phase_margin_paper": stable and pm >= th.phase_margin_paper_deg,
        "gain_margin": stable and meets["gain_margin"],
        "disk_margin": stable and alpha >= th.disk_alpha_min,
        "steering_peak": stable
        and step_delta <= limits.delta_max
        and step_rate <= limits.delta_rate_max,
        "steering_noise": stable and noise_rate <= th.noise_rate_rms_max(limits.delta_rate_max),
    }
    assert tuple(verdicts) == VERDICTS
    checks = {
        "gm_pole_distance": gm_pole_distance(cl, m),
        "frd_gain_margin_db": (
            20 * math.log10(m.frd_gain_margin)
            if math.isfinite(m.frd_gain_margin) and m.frd_gain_margin > 0
            else math.nan
        ),
        "frd_phase_margin_deg": m.frd_phase_margin_deg,
    }
    return AuditPoint(
        v=v,
        mu=mu,
        actuator_hz=actuator_hz,
        dt=dt,
        stable=stable,
        gain_margin_db=gm_db,
        gain_margin_lower_db=m.gain_margin_lower_db,
        phase_margin_deg=pm,
        delay_margin_s=delay,
        disk_margin_alpha=alpha,
        disk_gain_margin_db=m.disk_gain_margin_db if stable else 0.0,
        disk_phase_margin_deg=m.disk_phase_margin_deg if stable else 0.0,
        crossover_hz=m.gain_crossover / (2 * math.pi),
        phase_crossover_hz=m.phase_crossover / (2 * math.pi),
        phase_crossover_lower_hz=m.phase_crossover_lower / (2 * math.pi),
        min_damping=min_damping,
        min_damping_all=min_damping_all,
        car_D_p=car_D_p,
        H_inf=H_inf,
        H_paper_inf=H_paper_inf,
        H_bound=bound,
        bandwidth_hz=bandwidth_hz,
        noise_gain_hf=noise_hf,
        noise_gain_crossover=noise_wc,
        peak_dy_step_m=peak,
        first_crossover_hz=wc / (2 * math.pi),
        crossover_phase_margins_deg=m.phase_margins_deg,
        hf_gain=hf,
        hf_gain_hz=w_hf / (2 * math.pi),
        rolloff=rolloff,
        step_delta_peak_rad=step_delta,
        step_rate_peak_rad_s=step_rate,
        noise_delta_rms_rad=noise_delta,
        noise_rate_rms_rad_s=noise_rate,
        delta_max=limits.delta_max,
        delta_rate_max=limits.delta_rate_max,
        verdicts=verdicts,
        checks=checks,
        poles=tuple(complex(p) for p in poles),
    )


# ---------------------------------------------------------------------------------------
# The grid
# ---------------------------------------------------------------------------------------


def check_grid(
    v: Sequence[float], mu: Sequence[float], actuator_hz: Sequence[float]
) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """Validate the grid lists (non-empty; v > 0 [m/s], mu in (0, 1], actuator > 0 [Hz])."""
    for name, values in (("v", v), ("mu", mu), ("actuator_hz", actuator_hz)):
        if len(values) == 0:
            raise ValueError(f"{name}: the grid list is empty")
    return (
        tuple(check_v(x) for x in v),
        tuple(check_mu(x) for x in mu),
        tuple(check_actuator_hz(x) for x in actuator_hz),
    )


@dataclass(frozen=True)
class AuditGrid:
    """The audit over a grid of operating points.

    Attributes
    ----------
    controller : str
        Controller name.
    description : str
        Its one-line description.
    geometry : SensorGeometry
        Sensor geometry used.
    thresholds : Requirements
    points : tuple of AuditPoint
        In the order v (outer), mu, actuator (inner).
    runtime_s : float
        Wall time of the computation [s].
    """

    controller: str
    description: str
    geometry: SensorGeometry
    thresholds: Requirements
    points: tuple[AuditPoint, ...]
    runtime_s: float

    def summary(self) -> dict[str, dict[str, float]]:
        """Points passed, total and fraction: per verdict, per verdict set of
        :data:`VERDICT_SETS` (a point passes a set if it passes each of its verdicts) and
        ``all`` (every verdict)."""
        n = len(self.points)
        groups = {**{k: (k,) for k in VERDICTS}, **VERDICT_SETS, "all": VERDICTS}
        out: dict[str, dict[str, float]] = {}
        for key, names in groups.items():
            k = sum(all(p.verdicts[x] for x in names) for p in self.points)
            out[key] = {"passed": k, "total": n, "fraction": k / n if n else math.nan}
        return out

    def to_json(self) -> dict:
        """One JSON-ready object: controller, geometry, thresholds, points, summary."""
        return _jsonify(
            {
                "controller": self.controller,
                "description": self.description,
                "geometry": asdict(self.geometry),
                "thresholds": asdict(self.thresholds),
                "points": [p.to_json() for p in self.points],
                "summary": self.summary(),
                "runtime_s": self.runtime_s,
            }
        )


@one_blas_thread
def audit_grid(
    controller: Controller,
    v: Sequence[float] = DEFAULT_V,
    mu: Sequence[float] = DEFAULT_MU,
    actuator_hz: Sequence[float] = DEFAULT_ACTUATOR_HZ,
    *,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    thresholds: Requirements | None = None,
    settings: AuditSettings | None = None,
) -> AuditGrid:
    """:func:`audit_point` over the grid ``v x mu x actuator_hz``.

    ``controller.lti(v)`` is computed once per speed. The geometry defaults to
    :func:`studies.resolve.controller_geometry` of the controller.
    """
    from studies.resolve import controller_geometry

    vs, mus, hzs = check_grid(v, mu, actuator_hz)
    geom = geometry or controller_geometry(controller)
    th = thresholds or REQUIREMENTS
    t0 = time.perf_counter()
    points = []
    for vi in vs:
        K = ct.ss(controller.lti(vi))
        for mi in mus:
            for hi in hzs:
                points.append(
                    audit_point(
                        controller,
                        vi,
                        mi,
                        hi,
                        K=K,
                        vehicle=vehicle,
                        geometry=geom,
                        thresholds=th,
                        settings=settings,
                    )
                )
    return AuditGrid(
        controller=controller.name,
        description=controller.describe(),
        geometry=geom,
        thresholds=th,
        points=tuple(points),
        runtime_s=time.perf_counter() - t0,
    )


# ---------------------------------------------------------------------------------------
# Responses for figures
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoopResponse:
    """Frequency and step responses at one operating point, for the figures.

    Attributes
    ----------
    v, mu, actuator_hz : float
        Operating point.
    omega : ndarray
        Frequencies [rad/s].
    L : ndarray (complex)
        Loop ``L(j omega)`` broken at the steering command.
    H : ndarray (complex)
        ``dy_S/rho_ref`` of the closed loop.
    H_bound : float
        Bound (17).
    t, dy_S : ndarray
        Time [s] and displacement [m] for the nominal curvature step (empty if unstable).
    """

    v: float
    mu: float
    actuator_hz: float
    omega: np.ndarray
    L: np.ndarray
    H: np.ndarray
    H_bound: float
    t: np.ndarray
    dy_S: np.ndarray


def loop_response(
    controller: Controller,
    v: float,
    mu: float,
    actuator_hz: float,
    *,
    K: ct.StateSpace | None = None,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    thresholds: Requirements | None = None,
    settings: AuditSettings | None = None,
    t_end_s: float = 20.0,
) -> LoopResponse:
    """The loop, ``H`` and the nominal step response at one point (same loop as
    :func:`audit_point`)."""
    th = thresholds or REQUIREMENTS
    st = settings or AuditSettings()
    cl = closed_loop_at(
        controller, v, mu, actuator_hz, K=K, vehicle=vehicle, geometry=geometry, settings=st
    )
    dt = cl.dt
    omega = st.omega(dt)
    Ljw = freqresp(cl.L, omega)[:, 0, 0]
    Hjw = freqresp(cl.T, omega)[:, 0, 0]
    t = dy = np.zeros(0)
    if is_stable(np.linalg.eigvals(cl.A_cl), dt):
        step = dt if dt else st.step_dt_s
        t = np.arange(0.0, t_end_s + step / 2, step)
        amp = th.rho_ref_max(v)
        dy = np.asarray(ct.forced_response(cl.T[0, 0], t, amp * np.ones_like(t)).outputs)
    return LoopResponse(
        v=float(v),
        mu=float(mu),
        actuator_hz=float(actuator_hz),
        omega=omega,
        L=Ljw,
        H=Hjw,
        H_bound=H_bound(v, th),
        t=t,
        dy_S=dy,
    )


def representative_points(grid: AuditGrid, max_points: int = 5) -> list[AuditPoint]:
    """A few points for the figures: the (v, mu) corners at the slowest actuator, the
    fastest-actuator (v_max, mu_max) point and the point of least phase margin."""
    pts = list(grid.points)
    vs = sorted({p.v for p in pts})
    mus = sorted({p.mu for p in pts})
    hzs = sorted({p.actuator_hz for p in pts})
    wanted = [
        (vs[0], mus[-1], hzs[0]),
        (vs[-1], mus[-1], hzs[0]),
        (vs[-1], mus[0], hzs[0]),
        (vs[0], mus[0], hzs[0]),
        (vs[-1], mus[-1], hzs[-1]),
    ]
    worst = min(pts, key=lambda p: p.phase_margin_deg if p.stable else -math.inf)
    wanted.append((worst.v, worst.mu, worst.actuator_hz))
    out: list[AuditPoint] = []
    for key in wanted:
        for p in pts:
            if (p.v, p.mu, p.actuator_hz) == key and p not in out:
                out.append(p)
    return out[:max_points] if worst in out[:max_points] else [*out[: max_points - 1], worst]

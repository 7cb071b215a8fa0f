"""The loop audit applied to every steering controller, classical or learned.

At each operating point (speed v, adhesion mu, actuator bandwidth) the controller's LTI
form ``delta = K(s) y`` (:meth:`lanekeep_env.controller.Controller.lti`) is closed around
the plant of :func:`lanekeep_env.plant.lateral_plant_ss` and checked against the
requirements of the paper (MODEL.md, sections 2.2-2.3).

Definitions (all frequencies in rad/s unless the name ends ``_hz``)
-------------------------------------------------------------------
Loop
    Broken at the steering command (the actuator input): ``L = -K_y P_y``, with ``P_y``
    the plant from ``delta`` to the controller's measured plant outputs (``dy_S``,
    ``dy_T``, ``r``) and ``K_y`` the controller from those to ``delta``. A MIMO ``K_y``
    gives a SISO ``L``. ``rho_ref`` inputs of the controller are feedforward: they are not
    in ``L`` but enter the closed loop ``H``. Negative-feedback margin formulas apply to L.
Sampling (the loop as it runs)
    The env samples the car with a zero-order hold at its control period (0.02 s) and runs
    every controller in discrete time. A controller with a continuous LTI form (the
    classical designs) is therefore analysed in the form it runs in, sampled at
    ``AuditSettings.control_dt`` by its own method (Tustin), see :func:`controller_form`;
    ``control_dt = 0`` analyses the continuous idealization instead (the design on paper,
    ideal sampling). The measured margins of :mod:`studies.measured_margins` check this.
Discrete controllers
    (``K.dt > 0``) are analysed against the plant discretized at the same period with a
    zero-order hold (``ct.sample_system(..., "zoh")``); frequency responses are then
    evaluated at ``z = exp(j omega dt)`` for ``omega < pi/dt`` (intersample behaviour is not
    analysed; ``rho_ref`` is held over each period too).
Stability
    All closed-loop eigenvalues in the open left half plane (continuous) or strictly inside
    the unit circle (discrete).
Gain margin
    ``ct.stability_margins`` of L (continuous: polynomial method, crossings verified by
    evaluation; discrete: frd method on the frequency grid), with phase crossovers below
    ``AuditSettings.epsw`` (the double integrator's crossing at omega -> 0) and above the
    grid (``AuditSettings.omega_max``, or pi/dt) discarded. ``gain_margin_db``
    is the upper margin (the smallest factor > 1 at a phase crossover, > 0 dB; JSON null:
    none, infinite), ``gain_margin_lower_db`` the lower one (the largest factor < 1, < 0
    dB; null: none). A conditionally stable loop (integral action on the double
    integrator) has both. For an unstable closed loop these are still the crossings of L.
Phase margin, gain crossover
    Likewise from ``ct.stability_margins``: the phase margin of smallest magnitude and its
    gain crossover frequency. ``None``: no gain crossover, infinite margin.
Delay margin
    ``min_i (PM_i mod 2 pi) / omega_ci`` over all gain crossovers [s], 0 if the closed
    loop is unstable, ``None`` (infinite) if there is no gain crossover. For a discrete loop
    it is the continuous-time delay equivalent (not rounded to whole periods).
Disk margin
    ``alpha`` of ``ct.disk_margins`` (balanced, skew 0) on the frequency grid, refined
    around its minimum; 0 if the closed loop is unstable.
Damping
    ``min_damping``: the least damping ``-Re(s)/|s|`` of the closed-loop poles whose natural
    frequency is at most ``AuditThresholds.damping_band_fraction`` times the actuator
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
Noise gain
    ``noise_gain_hf`` [rad/m]: ``max sum_i |K_i(j omega)|`` over the displacement inputs
    (``dy_S``, ``dy_T``) for ``noise_band_lo_hz <= f <= noise_band_hi_hz`` (discrete: up to
    the Nyquist frequency); ``noise_gain_crossover`` the same sum at the gain crossover.
    The roll-off verdict asks ``noise_gain_hf <= noise_rolloff_max_ratio *
    noise_gain_crossover`` (the controller must roll off itself, MODEL.md section 2.3).
Step
    ``peak_dy_step_m``: ``max_t |dy_S(t)|`` for the nominal curvature step
    ``rho_ref = 0.2 g / v^2`` (``ct.forced_response`` of the closed loop, long enough to
    settle: ``step_settle_factor`` over the slowest pole's decay rate, within
    ``[step_t_min_s, step_t_max_s]``).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import control as ct
import numpy as np
from scipy.optimize import brentq, minimize_scalar

from lanekeep_env.analysis import pole_pair
from lanekeep_env.controller import Controller, sampled
from lanekeep_env.params import (
    ActuatorParams,
    SensorGeometry,
    VehicleParams,
    check_mu,
    check_positive,
    check_v,
)
from lanekeep_env.plant import PLANT_OUTPUTS, lateral_plant_ss
from lanekeep_env.serialize import jsonify as _jsonify

__all__ = [
    "DEFAULT_ACTUATOR_HZ",
    "DEFAULT_MU",
    "DEFAULT_V",
    "DISPLACEMENT_INPUTS",
    "FEEDBACK_INPUTS",
    "FEEDFORWARD_INPUTS",
    "VERDICTS",
    "AuditGrid",
    "AuditPoint",
    "AuditSettings",
    "AuditThresholds",
    "ClosedLoop",
    "G",
    "H_bound",
    "LoopMargins",
    "LoopResponse",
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
G = 9.81
#: Default grid: v [m/s], mu [-], actuator bandwidth [Hz].
DEFAULT_V: tuple[float, ...] = (10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0)
DEFAULT_MU: tuple[float, ...] = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
DEFAULT_ACTUATOR_HZ: tuple[float, ...] = (5.0, 10.0)
#: Controller inputs fed back from the plant (its outputs of the same name).
FEEDBACK_INPUTS = ("dy_S", "dy_T", "r")
#: Controller inputs taken as sensor displacements for the noise gain.
DISPLACEMENT_INPUTS = ("dy_S", "dy_T")
#: Controller inputs that are feedforward from the road (not in the loop).
FEEDFORWARD_INPUTS = ("rho_ref",)
#: Verdict names, in report order.
VERDICTS = (
    "stable",
    "H_bound",
    "peak_dy",
    "bandwidth",
    "damping",
    "noise_rolloff",
    "phase_margin",
    "gain_margin",
)


@dataclass(frozen=True)
class AuditThresholds:
    """The requirements (MODEL.md sections 2.2-2.3) as named thresholds.

    Attributes
    ----------
    a_ref_max_g : float
        Maximum reference lateral acceleration as a fraction of g (eq. 10): 0.2.
    dy_nominal_m : float
        Nominal displacement bound [m] for the curvature step 0.2 g / v^2 and bound (17).
    bandwidth_max_hz : float
        Closed-loop bandwidth ddot y_ref -> ddot y_S must be below this [Hz].
    phase_margin_min_deg : float
        Minimum phase margin [deg] (a usual design value; the paper asks 50-60 deg of lead
        at crossover for good damping).
    gain_margin_min_db : float
        Minimum upper gain margin [dB]; a lower gain margin, if any, must be at most minus
        this.
    noise_rolloff_max_ratio : float
        Maximum ratio of the controller's high-frequency displacement gain to its gain at
        the gain crossover (0.5 = 6 dB of roll-off).
    damping_band_fraction : float
        Closed-loop poles up to this fraction of the actuator bandwidth omega_a count for
        ``min_damping``.
    """

    a_ref_max_g: float = 0.2
    dy_nominal_m: float = 0.15
    bandwidth_max_hz: float = 5.0
    phase_margin_min_deg: float = 30.0
    gain_margin_min_db: float = 6.0
    noise_rolloff_max_ratio: float = 0.5
    damping_band_fraction: float = 0.5

    def __post_init__(self) -> None:
        for name in (
            "a_ref_max_g",
            "dy_nominal_m",
            "bandwidth_max_hz",
            "noise_rolloff_max_ratio",
            "damping_band_fraction",
        ):
            check_positive(name, getattr(self, name))


@dataclass(frozen=True)
class AuditSettings:
    """Numerical settings of the audit.

    Attributes
    ----------
    omega_min, omega_max : float
        Frequency grid [rad/s] (log-spaced; discrete loops stop below pi/dt).
    n_omega : int
        Grid points.
    epsw : float
        Phase and gain crossovers below this [rad/s] are static, not margins.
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
    frd_check : bool
        For continuous loops, also compute margins by python-control's frd method on the
        grid (a cross-check costing about 0.1 s a point, off by default; discrete loops use
        that method as the primary one). The eigenvalue check is always done.
    control_dt : float
        Control period [s] at which a controller with a *continuous* LTI form is analysed:
        its form as it runs in the env (:meth:`Controller.discrete`, the design's own
        discretization, Tustin for the classical designs) against the plant sampled with a
        zero-order hold, as the env samples it. Default 0.02 s, the env's period. 0: the
        continuous idealization (the design as drawn on paper, no sampling). A discrete
        form (a learned policy) is always analysed at its own period.
    """

    omega_min: float = 1e-3
    omega_max: float = 1e3
    n_omega: int = 600
    epsw: float = 1e-4
    noise_band_lo_hz: float = 5.0
    noise_band_hi_hz: float = 50.0
    step_dt_s: float = 0.01
    step_settle_factor: float = 10.0
    step_t_min_s: float = 10.0
    step_t_max_s: float = 120.0
    step_max_samples: int = 2000
    frd_check: bool = False
    control_dt: float = 0.02

    def __post_init__(self) -> None:
        if not (math.isfinite(self.control_dt) and 0.0 <= self.control_dt <= 0.1):
            raise ValueError(
                f"control_dt (control period [s]) must lie in [0, 0.1], got {self.control_dt!r}"
            )

    def omega(self, dt: float = 0.0) -> np.ndarray:
        """The frequency grid [rad/s]; for a discrete loop only omega < pi/dt."""
        w = np.logspace(math.log10(self.omega_min), math.log10(self.omega_max), self.n_omega)
        if dt > 0:
            w_nyq = math.pi / dt
            w = w[w < w_nyq * (1.0 - 1e-6)]
            w = np.append(w, w_nyq * (1.0 - 1e-6))
        return w


def H_bound(v: float, thresholds: AuditThresholds | None = None) -> float:
    """Bound (17) on |H(j omega)|: ``0.15 / (0.2 g / v^2)`` [m per 1/m]."""
    t = thresholds or AuditThresholds()
    return t.dy_nominal_m / (t.a_ref_max_g * G / float(v) ** 2)


# ---------------------------------------------------------------------------------------
# Loop and closed loop as matrices
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClosedLoop:
    """The loop at one operating point, as python-control state spaces.

    Attributes
    ----------
    L : StateSpace
        SISO loop broken at the steering command, ``L = -K_y P_y`` (input ``u``, output
        ``-delta``).
    T : StateSpace
        Closed loop from ``rho_ref`` to outputs ``dy_S``, ``ay_S``, ``delta``.
    K_disp : StateSpace or None
        Controller from its displacement inputs to ``delta`` (None if it reads none).
    dt : float
        0 for continuous, else the sampling period [s].
    feedback_inputs, feedforward_inputs : tuple of str
        How the controller's inputs were split.
    """

    L: ct.StateSpace
    T: ct.StateSpace
    K_disp: ct.StateSpace | None
    dt: float
    feedback_inputs: tuple[str, ...]
    feedforward_inputs: tuple[str, ...]

    @property
    def A_cl(self) -> np.ndarray:
        """Closed-loop state matrix (equals ``L.A - L.B L.C``)."""
        return self.T.A


def build_closed_loop(K: ct.StateSpace, P: ct.StateSpace) -> ClosedLoop:
    """Close ``delta = K y`` around the plant ``P`` (matrix algebra, no interconnect).

    Parameters
    ----------
    K : StateSpace
        Controller with named inputs from :data:`FEEDBACK_INPUTS` and
        :data:`FEEDFORWARD_INPUTS` and one output ``delta``; continuous or discrete.
    P : StateSpace
        Plant of :func:`lateral_plant_ss` (inputs ``delta``, ``rho_ref``), continuous or
        already discretized at ``K.dt``. Must be strictly proper from ``delta``.

    Notes
    -----
    With plant ``x_p' = A_p x_p + B_d delta + B_r rho``, ``y = C_y x_p`` and controller
    ``x_k' = A_k x_k + B_ky y + B_kr rho``, ``delta = C_k x_k + D_ky y + D_kr rho``:
    ``L`` has ``A_L = [[A_p, 0], [B_ky C_y, A_k]]``, ``B_L = [B_d; 0]``,
    ``C_L = -[D_ky C_y, C_k]`` and the closed loop ``A_cl = A_L - B_L C_L``.
    """
    inputs = list(K.input_labels)
    if K.noutputs != 1:
        raise ValueError(f"controller LTI form must have one output 'delta', got {K.noutputs}")
    unknown = [s for s in inputs if s not in FEEDBACK_INPUTS + FEEDFORWARD_INPUTS]
    if unknown:
        raise ValueError(
            f"controller inputs {unknown} are not plant outputs or feedforward signals; "
            f"allowed: {list(FEEDBACK_INPUTS + FEEDFORWARD_INPUTS)}"
        )
    fb = [i for i, s in enumerate(inputs) if s in FEEDBACK_INPUTS]
    ff = [i for i, s in enumerate(inputs) if s in FEEDFORWARD_INPUTS]
    if not fb:
        raise ValueError("controller reads no plant output (dy_S, dy_T or r): there is no loop")
    out = {name: i for i, name in enumerate(PLANT_OUTPUTS)}
    Ap, Bd, Br = P.A, P.B[:, [0]], P.B[:, [1]]
    if np.any(P.D[:, 0] != 0.0):
        raise ValueError("plant must be strictly proper from delta (use an actuator)")
    Cy = P.C[[out[inputs[i]] for i in fb]]
    Ak, Ck = K.A, K.C
    Bky, Dky = K.B[:, fb], K.D[:, fb]
    Bkr = K.B[:, ff] if ff else np.zeros((K.nstates, 1))
    Dkr = K.D[:, ff] if ff else np.zeros((1, 1))
    n_p, n_k = Ap.shape[0], Ak.shape[0]

    A_L = np.block([[Ap, np.zeros((n_p, n_k))], [Bky @ Cy, Ak]])
    B_L = np.vstack([Bd, np.zeros((n_k, 1))])
    C_L = -np.hstack([Dky @ Cy, Ck])
    dt = float(K.dt or 0.0)
    L = ct.ss(A_L, B_L, C_L, np.zeros((1, 1)), dt, inputs=["u"], outputs=["-delta"], name="L")

    A_cl = A_L - B_L @ C_L
    rho_col = Bkr.sum(axis=1, keepdims=True)  # every feedforward input is rho_ref
    B_cl = np.vstack([Br + Bd @ Dkr.sum(axis=1, keepdims=True), rho_col])
    C_cl = np.vstack(
        [
            np.hstack([P.C[[out["dy_S"]]], np.zeros((1, n_k))]),
            np.hstack([P.C[[out["ay_S"]]], np.zeros((1, n_k))]),
            -C_L,
        ]
    )
    D_cl = np.vstack([P.D[[out["dy_S"]], 1:], P.D[[out["ay_S"]], 1:], Dkr.sum(keepdims=True)])
    T = ct.ss(
        A_cl, B_cl, C_cl, D_cl, dt,
        inputs=["rho_ref"], outputs=["dy_S", "ay_S", "delta"], name="closed_loop",
    )  # fmt: skip
    disp = [i for i, s in enumerate(inputs) if s in DISPLACEMENT_INPUTS]
    K_disp = None
    if disp:
        K_disp = ct.ss(K.A, K.B[:, disp], K.C, K.D[:, disp], dt)
    return ClosedLoop(
        L=L,
        T=T,
        K_disp=K_disp,
        dt=dt,
        feedback_inputs=tuple(inputs[i] for i in fb),
        feedforward_inputs=tuple(inputs[i] for i in ff),
    )


def controller_form(
    controller: Controller,
    v: float,
    K: ct.StateSpace | None = None,
    settings: AuditSettings | None = None,
) -> ct.StateSpace:
    """The controller's LTI form as the audit analyses it: as it runs.

    ``K`` (default ``controller.lti(v)``) if discrete; a continuous form sampled at
    ``settings.control_dt`` by the controller's own method (:meth:`Controller.discrete`),
    or kept continuous if ``control_dt`` is 0 (the idealization).
    """
    st = settings or AuditSettings()
    K = ct.ss(controller.lti(v) if K is None else K)
    if K.dt is True:
        raise ValueError(f"controller {controller.name}: LTI form needs a numeric dt, got True")
    if not K.dt:  # None (a static gain) or 0: continuous
        if st.control_dt > 0:
            return sampled(K, st.control_dt, controller.method)
        labels = {"inputs": list(K.input_labels), "outputs": list(K.output_labels)}
        K = ct.ss(K.A, K.B, K.C, K.D, 0, **labels)
    return K


def closed_loop_at(
    controller: Controller,
    v: float,
    mu: float,
    actuator_hz: float,
    *,
    K: ct.StateSpace | None = None,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    settings: AuditSettings | None = None,
) -> ClosedLoop:
    """The loop the audit analyses at ``(v, mu, actuator_hz)``, sampled as it runs.

    The controller form of :func:`controller_form` closed (:func:`build_closed_loop`)
    around :func:`lateral_plant_ss` with ``geometry`` (default ``SensorGeometry()``),
    which is sampled with a zero-order hold at the controller's period if it is discrete.
    ``ClosedLoop.L`` is the SISO loop broken at the steering command.
    """
    K = controller_form(controller, v, K, settings)
    P = lateral_plant_ss(v, mu, vehicle, geometry or SensorGeometry(), ActuatorParams(actuator_hz))
    if K.dt:
        P = ct.sample_system(P, float(K.dt), method="zoh")
    return build_closed_loop(K, P)


def _freqresp(sys: ct.StateSpace, omega: np.ndarray) -> np.ndarray:
    """Frequency response ``C (sI - A)^-1 B + D`` at s = j omega (or z = e^{j omega dt}),
    vectorised over omega; shape (n_omega, n_outputs, n_inputs)."""
    omega = np.asarray(omega, dtype=float)
    s = np.exp(1j * omega * sys.dt) if sys.dt else 1j * omega
    if sys.nstates == 0:
        return np.broadcast_to(sys.D, (len(omega), *sys.D.shape)).astype(complex)
    n = sys.nstates
    M = s[:, None, None] * np.eye(n) - sys.A[None]
    X = np.linalg.solve(M, np.broadcast_to(sys.B, (len(omega), *sys.B.shape)))
    return sys.C[None] @ X + sys.D[None]


def _poles_damping(poles: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Natural frequencies [rad/s] and damping of poles (discrete: via s = ln(z)/dt)."""
    p = np.asarray(poles, dtype=complex)
    if dt:
        nz = np.abs(p) > 1e-300
        s = np.full(p.shape, -np.inf + 0j)
        s[nz] = np.log(p[nz]) / dt
    else:
        s = p
    wn = np.abs(s)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = np.where(wn > 0, -s.real / np.where(wn > 0, wn, 1.0), 1.0)
    zeta = np.where(np.isinf(s.real), 1.0, zeta)
    return wn, zeta


def _is_stable(poles: np.ndarray, dt: float) -> bool:
    if len(poles) == 0:
        return True
    return bool(np.max(np.abs(poles)) < 1.0) if dt else bool(np.max(poles.real) < 0.0)


# ---------------------------------------------------------------------------------------
# Margins
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins of a SISO loop (see the module docstring for definitions).

    Attributes
    ----------
    gain_margin : float
        Upper gain margin: the smallest gain factor > 1 at a phase crossover (inf if none).
    gain_margin_lower : float
        Lower gain margin: the largest factor < 1 at a phase crossover (0 if none); a
        conditionally stable loop (e.g. PI on the double integrator) has one.
    phase_margin_deg : float
        [deg] (inf if no gain crossover).
    phase_crossover : float
        Frequency of the upper gain margin [rad/s] (nan if none).
    phase_crossover_lower : float
        Frequency of the lower gain margin [rad/s] (nan if none).
    gain_crossover : float
        Frequency of the reported phase margin [rad/s] (nan if none).
    delay_margin_s : float
        [s] (inf if no gain crossover; only meaningful for a stable closed loop).
    disk_alpha, disk_gain_margin_db, disk_phase_margin_deg : float
        Balanced disk margin and its gain [dB] and phase [deg] ranges.
    gain_crossovers, phase_crossovers : tuple of float
        All crossovers kept [rad/s].
    frd_gain_margin, frd_phase_margin_deg : float
        The same margins by ``ct.stability_margins(ct.frd(L, omega))`` (nan if not run).
    """

    gain_margin: float
    gain_margin_lower: float
    phase_margin_deg: float
    phase_crossover: float
    phase_crossover_lower: float
    gain_crossover: float
    delay_margin_s: float
    disk_alpha: float
    disk_gain_margin_db: float
    disk_phase_margin_deg: float
    gain_crossovers: tuple[float, ...] = ()
    phase_crossovers: tuple[float, ...] = ()
    frd_gain_margin: float = math.nan
    frd_phase_margin_deg: float = math.nan

    @property
    def gain_margin_db(self) -> float:
        """Upper gain margin [dB] (> 0, inf if none)."""
        return 20.0 * math.log10(self.gain_margin)

    @property
    def gain_margin_lower_db(self) -> float:
        """Lower gain margin [dB] (< 0, -inf if none)."""
        return (
            20.0 * math.log10(self.gain_margin_lower) if self.gain_margin_lower > 0 else -math.inf
        )


def _pick_closest(values: np.ndarray, log: bool) -> int:
    key = np.abs(np.log(values)) if log else np.abs(values)
    return int(np.argmin(key))


def _disk_margin(L: ct.StateSpace, omega: np.ndarray) -> tuple[float, float, float]:
    """Balanced disk margin by ``ct.disk_margins``: on every third grid point, then on 61
    points between the neighbours of the coarse minimum."""
    coarse = omega[::3] if len(omega) > 60 else omega
    DM, DGM, DPM = ct.disk_margins(L, coarse, returnall=True)
    i = int(np.argmin(DM))
    best = (float(DM[i]), float(DGM[i]), float(DPM[i]))
    lo, hi = coarse[max(i - 1, 0)], coarse[min(i + 1, len(coarse) - 1)]
    if hi > lo:
        DMf, DGMf, DPMf = ct.disk_margins(L, np.geomspace(max(lo, 1e-12), hi, 61), returnall=True)
        j = int(np.argmin(DMf))
        if DMf[j] < best[0]:
            best = (float(DMf[j]), float(DGMf[j]), float(DPMf[j]))
    return best


def _crossings(
    L: ct.LTI, w: np.ndarray, method: str, s: AuditSettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All (gm, wpc) and (pm, wgc) of ``ct.stability_margins`` by ``method``, filtered.

    ``"poly"`` is python-control's polynomial method on ``L``; its crossings are verified
    by evaluating L there (|L| = 1, resp. L real and negative, to 1e-6), which removes
    spurious roots. ``"frd"`` is python-control's method on ``ct.frd(L, w)``. Crossings
    below ``s.epsw`` or above the top of the grid are dropped.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if method == "poly":
            gm, pm, _sm, wpc, wgc, _ = ct.stability_margins(
                L, returnall=True, epsw=s.epsw, method="poly"
            )
        else:
            gm, pm, _sm, wpc, wgc, _ = ct.stability_margins(
                ct.frd(L, w), returnall=True, epsw=s.epsw
            )
    gm, pm, wpc, wgc = (np.atleast_1d(np.asarray(x, dtype=float)) for x in (gm, pm, wpc, wgc))
    w_top = float(w[-1])
    keep_g = (wpc > s.epsw) & (wpc <= w_top) & np.isfinite(gm)
    keep_p = (wgc > s.epsw) & (wgc <= w_top) & np.isfinite(pm)
    if method == "poly":
        Lp = _freqresp(ct.ss(L), wpc)[:, 0, 0] if len(wpc) else np.zeros(0, complex)
        Lc = _freqresp(ct.ss(L), wgc)[:, 0, 0] if len(wgc) else np.zeros(0, complex)
        keep_g &= (np.abs(Lp.imag) <= 1e-6 * np.abs(Lp)) & (Lp.real < 0)
        keep_p &= np.abs(np.abs(Lc) - 1.0) <= 1e-6
    return gm[keep_g], wpc[keep_g], pm[keep_p], wgc[keep_p]


def loop_margins(
    L: ct.LTI,
    omega: np.ndarray | None = None,
    settings: AuditSettings | None = None,
    *,
    disk: bool = True,
) -> LoopMargins:
    """Gain, phase, delay and disk margins of the SISO loop ``L`` (negative feedback).

    Continuous loops use python-control's polynomial method (crossings verified by
    evaluation) and, if ``settings.frd_check``, the frd method on the grid as a cross-check
    (``frd_*`` fields). Discrete loops use the frd method on the grid (the polynomial
    method in z is numerically unreliable for the loops here: it reports spurious
    crossings at small dt); their ``frd_*`` fields are NaN, the cross-check being the
    closed-loop eigenvalues (see :func:`audit_point`).

    Parameters
    ----------
    L : LTI
        SISO loop transfer function, continuous or discrete.
    omega : ndarray, optional
        Frequency grid [rad/s] (default ``settings.omega(L.dt)``); discrete: below pi/dt.
    settings : AuditSettings, optional
        ``epsw``, ``frd_check`` and the grid are used.
    disk : bool
        Compute the disk margin (else NaN).

    Returns
    -------
    LoopMargins
    """
    s = settings or AuditSettings()
    dt = float(L.dt or 0.0)
    w = s.omega(dt) if omega is None else np.asarray(omega, dtype=float)
    gm, wpc, pm, wgc = _crossings(L, w, "frd" if dt else "poly", s)
    up, lo = gm > 1.0, gm < 1.0
    if np.any(up):
        i = int(np.argmin(np.where(up, gm, np.inf)))
        gain_margin, phase_crossover = float(gm[i]), float(wpc[i])
    else:
        gain_margin, phase_crossover = math.inf, math.nan
    if np.any(lo):
        i = int(np.argmax(np.where(lo, gm, -np.inf)))
        gain_margin_lower, phase_crossover_lower = float(gm[i]), float(wpc[i])
    else:
        gain_margin_lower, phase_crossover_lower = 0.0, math.nan
    if len(pm):
        i = _pick_closest(pm, log=False)
        phase_margin, gain_crossover = float(pm[i]), float(wgc[i])
        delay = float(np.min(np.remainder(np.radians(pm), 2 * math.pi) / wgc))
    else:
        phase_margin, gain_crossover, delay = math.inf, math.nan, math.inf
    if disk:
        alpha, dgm, dpm = _disk_margin(L, w)
    else:
        alpha = dgm = dpm = math.nan
    frd_gm = frd_pm = math.nan
    if s.frd_check and not dt:
        fgm, _, fpm, _ = _crossings(L, w, "frd", s)
        frd_gm = float(np.min(fgm[fgm > 1.0])) if np.any(fgm > 1.0) else math.inf
        frd_pm = float(fpm[_pick_closest(fpm, log=False)]) if len(fpm) else math.inf
    return LoopMargins(
        gain_margin=gain_margin,
        gain_margin_lower=gain_margin_lower,
        phase_margin_deg=phase_margin,
        phase_crossover=phase_crossover,
        phase_crossover_lower=phase_crossover_lower,
        gain_crossover=gain_crossover,
        delay_margin_s=delay,
        disk_alpha=alpha,
        disk_gain_margin_db=dgm,
        disk_phase_margin_deg=dpm,
        gain_crossovers=tuple(float(x) for x in wgc),
        phase_crossovers=tuple(float(x) for x in wpc),
        frd_gain_margin=frd_gm,
        frd_phase_margin_deg=frd_pm,
    )


def _gm_pole_distance(cl: ClosedLoop, m: LoopMargins) -> float:
    """For the loop scaled by each finite gain margin (upper, lower): the distance of the
    nearest closed-loop pole from j omega_pc (discrete poles mapped by s = ln(z)/dt),
    relative to max(1, omega_pc); the largest of these. Near 0 when margins and
    eigenvalues agree; NaN if there is no finite margin."""
    L = cl.L
    out = math.nan
    for gm, wpc in ((m.gain_margin, m.phase_crossover),
                    (m.gain_margin_lower, m.phase_crossover_lower)):  # fmt: skip
        if not (math.isfinite(gm) and gm > 0 and math.isfinite(wpc)):
            continue
        p = np.linalg.eigvals(L.A - gm * L.B @ L.C)
        if cl.dt:
            p = np.log(p[np.abs(p) > 1e-300].astype(complex)) / cl.dt
        d = float(np.min(np.abs(p - 1j * wpc)) / max(1.0, wpc))
        out = d if math.isnan(out) else max(out, d)
    return out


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
    verdicts: dict[str, bool]
    checks: dict[str, float]
    poles: tuple[complex, ...] = field(default=(), repr=False)

    def to_json(self) -> dict:
        """JSON-ready dict (no ``poles``); inf/NaN become ``None``."""
        d = asdict(self)
        d.pop("poles")
        return _jsonify(d)


def _peak_abs(sys: ct.StateSpace, omega: np.ndarray, out: int = 0) -> float:
    """Peak |G(j omega)| over omega >= 0 of output ``out`` (grid, DC, refined locally)."""
    mag = np.abs(_freqresp(sys, omega)[:, out, 0])
    dc = float(np.abs(_freqresp(sys, np.array([0.0]))[0, out, 0]))
    i = int(np.argmax(mag))
    best = float(mag[i])
    lo, hi = np.log10(omega[max(i - 1, 0)]), np.log10(omega[min(i + 1, len(omega) - 1)])
    if hi > lo:
        res = minimize_scalar(
            lambda x: -float(np.abs(_freqresp(sys, np.array([10.0**x]))[0, out, 0])),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-7},
        )
        best = max(best, -float(res.fun))
    return max(best, dc)


def _bandwidth(sys: ct.StateSpace, omega: np.ndarray, out: int, scale: float) -> float:
    """First frequency [rad/s] where |G|/scale drops 3 dB below its DC value (nan if none)."""
    dc = abs(_freqresp(sys, np.array([0.0]))[0, out, 0]) / scale
    mag = np.abs(_freqresp(sys, omega)[:, out, 0]) / scale
    level = dc * 10.0 ** (-3.0 / 20.0)  # -3 dB exactly, as ct.bandwidth
    below = np.nonzero(mag < level)[0]
    if len(below) == 0:
        return math.nan
    j = int(below[0])
    if j == 0:
        return float(omega[0])

    def f(x: float) -> float:
        return abs(_freqresp(sys, np.array([10.0**x]))[0, out, 0]) / scale - level

    return float(10.0 ** brentq(f, np.log10(omega[j - 1]), np.log10(omega[j]), xtol=1e-10))


def _step_peak(sys: ct.StateSpace, poles: np.ndarray, amplitude: float, s: AuditSettings) -> float:
    """max_t |dy_S(t)| for a step of ``amplitude`` in rho_ref (output 0 of ``sys``).

    Continuous loops: a coarse ``ct.forced_response`` over the settling horizon (at most
    ``s.step_max_samples`` samples, step >= ``s.step_dt_s``), then each of the two
    largest local maxima re-simulated finely (``s.step_dt_s / 10``) from the state one
    coarse sample before it. Discrete loops: every sample.
    """
    if sys.dt:
        pp = poles[np.abs(poles) > 1e-300].astype(complex)
        rates = -np.log(pp).real / sys.dt
    else:
        rates = -poles.real
    sigma = float(np.min(rates)) if len(rates) else 1.0
    t_end = min(max(s.step_settle_factor / max(sigma, 1e-12), s.step_t_min_s), s.step_t_max_s)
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


def audit_point(
    controller: Controller,
    v: float,
    mu: float,
    actuator_hz: float,
    *,
    K: ct.StateSpace | None = None,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    thresholds: AuditThresholds | None = None,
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
    actuator_hz = check_positive("actuator_hz", actuator_hz)
    th = thresholds or AuditThresholds()
    st = settings or AuditSettings()
    geom = geometry or SensorGeometry()
    cl = closed_loop_at(
        controller, v, mu, actuator_hz, K=K, vehicle=vehicle, geometry=geom, settings=st
    )
    dt = cl.dt
    omega = st.omega(dt)

    poles = np.linalg.eigvals(cl.A_cl)
    stable = _is_stable(poles, dt)
    wn, zeta = _poles_damping(poles, dt)
    band = wn <= th.damping_band_fraction * 2 * math.pi * actuator_hz
    min_damping = float(np.min(zeta[band])) if np.any(band) else math.nan
    min_damping_all = float(np.min(zeta)) if len(zeta) else math.nan
    _, car_D_p = pole_pair(v, mu, vehicle)

    m = loop_margins(cl.L, omega, st)
    bound = H_bound(v, th)
    wc = m.gain_crossover
    if cl.K_disp is not None:
        w_noise = omega[
            (omega >= 2 * math.pi * st.noise_band_lo_hz)
            & (omega <= 2 * math.pi * st.noise_band_hi_hz)
        ]
        noise_hf = (
            float(np.max(np.abs(_freqresp(cl.K_disp, w_noise)).sum(axis=(1, 2))))
            if len(w_noise)
            else math.nan
        )
        noise_wc = (
            float(np.abs(_freqresp(cl.K_disp, np.array([wc]))).sum())
            if math.isfinite(wc)
            else math.nan
        )
    else:
        noise_hf = noise_wc = 0.0

    if stable:
        H_inf = _peak_abs(cl.T, omega, out=0)
        H_paper_inf = math.nan
        if cl.feedback_inputs == ("dy_S",) and not cl.feedforward_inputs and not dt:
            # eq. (19): v^2/(s^2 + C A V_S) = H v/(v + d_S s), see transfer.H_tf
            paper = cl.T[0, 0] * ct.ss(ct.tf([v], [geom.d_s, v])) if geom.d_s > 0 else None
            if paper is not None:
                H_paper_inf = _peak_abs(ct.ss(paper), omega, out=0)
        bw = _bandwidth(cl.T, omega, out=1, scale=v**2)
        bandwidth_hz = bw / (2 * math.pi)
        peak = _step_peak(cl.T, poles, th.a_ref_max_g * G / v**2, st)
        delay = m.delay_margin_s
        alpha = m.disk_alpha
    else:
        H_inf = H_paper_inf = bandwidth_hz = peak = math.nan
        delay = alpha = 0.0

    gm_db = m.gain_margin_db
    pm = m.phase_margin_deg
    ratio_ok = (
        math.isfinite(noise_hf)
        and math.isfinite(noise_wc)
        and noise_hf <= th.noise_rolloff_max_ratio * noise_wc
    )
    verdicts = {
        "stable": stable,
        "H_bound": stable and H_inf <= bound,
        "peak_dy": stable and peak <= th.dy_nominal_m,
        "bandwidth": stable and math.isfinite(bandwidth_hz) and bandwidth_hz < th.bandwidth_max_hz,
        "damping": stable and math.isfinite(min_damping) and min_damping >= car_D_p,
        "noise_rolloff": stable and ratio_ok,
        "phase_margin": stable and pm >= th.phase_margin_min_deg,
        "gain_margin": stable
        and gm_db >= th.gain_margin_min_db
        and m.gain_margin_lower_db <= -th.gain_margin_min_db,
    }
    checks = {
        "gm_pole_distance": _gm_pole_distance(cl, m),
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
        crossover_hz=wc / (2 * math.pi),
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
        tuple(check_positive("actuator_hz (actuator bandwidth [Hz])", x) for x in actuator_hz),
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
    thresholds : AuditThresholds
    points : tuple of AuditPoint
        In the order v (outer), mu, actuator (inner).
    runtime_s : float
        Wall time of the computation [s].
    """

    controller: str
    description: str
    geometry: SensorGeometry
    thresholds: AuditThresholds
    points: tuple[AuditPoint, ...]
    runtime_s: float

    def summary(self) -> dict[str, dict[str, float]]:
        """Per verdict (and ``all``): points passed, total and fraction."""
        n = len(self.points)
        out: dict[str, dict[str, float]] = {}
        for key in (*VERDICTS, "all"):
            if key == "all":
                k = sum(all(p.verdicts.values()) for p in self.points)
            else:
                k = sum(bool(p.verdicts[key]) for p in self.points)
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


def audit_grid(
    controller: Controller,
    v: Sequence[float] = DEFAULT_V,
    mu: Sequence[float] = DEFAULT_MU,
    actuator_hz: Sequence[float] = DEFAULT_ACTUATOR_HZ,
    *,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    thresholds: AuditThresholds | None = None,
    settings: AuditSettings | None = None,
) -> AuditGrid:
    """:func:`audit_point` over the grid ``v x mu x actuator_hz``.

    ``controller.lti(v)`` is computed once per speed. The geometry defaults to
    :func:`studies.resolve.controller_geometry` of the controller.
    """
    from studies.resolve import controller_geometry

    vs, mus, hzs = check_grid(v, mu, actuator_hz)
    geom = geometry or controller_geometry(controller)
    th = thresholds or AuditThresholds()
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
    thresholds: AuditThresholds | None = None,
    settings: AuditSettings | None = None,
    t_end_s: float = 20.0,
) -> LoopResponse:
    """The loop, ``H`` and the nominal step response at one point (same loop as
    :func:`audit_point`)."""
    th = thresholds or AuditThresholds()
    st = settings or AuditSettings()
    cl = closed_loop_at(
        controller, v, mu, actuator_hz, K=K, vehicle=vehicle, geometry=geometry, settings=st
    )
    dt = cl.dt
    omega = st.omega(dt)
    Ljw = _freqresp(cl.L, omega)[:, 0, 0]
    Hjw = _freqresp(cl.T, omega)[:, 0, 0]
    t = dy = np.zeros(0)
    if _is_stable(np.linalg.eigvals(cl.A_cl), dt):
        step = dt if dt else st.step_dt_s
        t = np.arange(0.0, t_end_s + step / 2, step)
        amp = th.a_ref_max_g * G / v**2
        dy = np.asarray(ct.forced_response(cl.T[0, 0], t, amp * np.ones_like(t)).outputs)
    return LoopResponse(
        v=float(v), mu=float(mu), actuator_hz=float(actuator_hz), omega=omega, L=Ljw, H=Hjw,
        H_bound=H_bound(v, th), t=t, dy_S=dy,
    )  # fmt: skip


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

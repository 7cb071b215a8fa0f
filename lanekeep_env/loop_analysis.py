"""The loop-analysis core: a steering controller closed around the car, and its margins.

One implementation of what the classical designs' gain scheduling
(:mod:`classical.schedule`), their design summaries (:mod:`classical.loop`), the
linearization of learned policies (:mod:`agents.linearize`) and the loop audit
(:mod:`studies.audit`) all need: the loop broken at the steering command, the closed loop,
its poles, stability, damping, gain/phase/delay/disk margins (python-control's
``ct.stability_margins`` and ``ct.disk_margins``), peak gains, DC gains and bandwidth; and
one verdict of "enough margin" (:meth:`LoopMargins.meets`) against
:class:`lanekeep_env.requirements.Requirements`.

It lives in :mod:`lanekeep_env`, next to the plant (:mod:`lanekeep_env.plant`) and the
controller protocol (:mod:`lanekeep_env.controller`) it closes the loop of, because that
is the base package every other package imports: ``classical`` and ``agents`` can use it
without importing ``studies`` (which is for studies and reports) and without a cycle.

Definitions (all frequencies in rad/s unless the name ends ``_hz``)
-------------------------------------------------------------------
Loop
    Broken at the steering command (the actuator input): ``L = -K_y P_y``, with ``P_y``
    the plant from ``delta`` to the controller's measured plant outputs (``dy_S``,
    ``dy_T``, ``r``) and ``K_y`` the controller from those to ``delta``. A MIMO ``K_y``
    gives a SISO ``L``. The exogenous inputs of the controller (``rho_ref``, feedforward
    from the road, and ``trim``, the constant bias of a linearized policy) are not in
    ``L`` but enter the closed loop ``T``. Negative-feedback margin formulas apply to L.
Sampling (the loop as it runs)
    The env samples the car with a zero-order hold at its control period (0.02 s) and runs
    every controller in discrete time. A controller with a continuous LTI form (the
    classical designs) is therefore analysed in the form it runs in, sampled at
    ``AnalysisSettings.control_dt`` by its own method (Tustin), see :func:`sampled_loop`;
    ``control_dt = 0`` analyses the continuous idealization instead (the design on paper).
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
    ``AnalysisSettings.epsw`` (the double integrator's crossing at omega -> 0) and above
    the grid (``omega_max``, or pi/dt) discarded. The upper margin is the smallest factor
    > 1 at a phase crossover (inf: none), the lower one the largest factor < 1 (0: none).
    A conditionally stable loop (integral action on the double integrator) has both.
Phase margin, gain crossover
    Likewise from ``ct.stability_margins``: the worst (least) phase margin over all gain
    crossovers, each in [-180, 180) deg, and its gain crossover frequency; inf if there is
    no gain crossover. A loop whose gain comes back to 1 at a high frequency with the
    wrong phase has that crossover's margin, not the benign one's. The convention is
    conservative for a crossover with ``L`` near +1 (far from -1): its margin is -180 deg.
Delay margin
    ``min_i (PM_i mod 2 pi) / omega_ci`` over all gain crossovers [s]; for a discrete loop
    the continuous-time delay equivalent (not rounded to whole periods).
Disk margin
    ``alpha`` of ``ct.disk_margins`` (balanced, skew 0) on the frequency grid, refined
    around its minimum.
Enough margin
    :meth:`LoopMargins.meets`: phase margin >= ``Requirements.phase_margin_min_deg``,
    upper gain margin >= ``Requirements.gain_margin_min_db`` and a lower one, if any,
    <= minus that. The audit's verdicts and the gain scheduling both use it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.optimize import brentq, minimize_scalar

from .controller import Controller, sampled
from .params import ActuatorParams, SensorGeometry, VehicleParams
from .plant import PLANT_OUTPUTS, lateral_plant_ss
from .requirements import REQUIREMENTS, Requirements
from .signals import SignalNames, signal

__all__ = [
    "DISPLACEMENT_INPUTS",
    "EXOGENOUS_INPUTS",
    "FEEDBACK_INPUTS",
    "AnalysisSettings",
    "ClosedLoop",
    "LoopMargins",
    "as_run",
    "bandwidth",
    "build_closed_loop",
    "closed_loop_at",
    "controller_form",
    "dc_gain",
    "freqresp",
    "gm_pole_distance",
    "is_stable",
    "loop_margins",
    "peak_gain",
    "poles_damping",
    "sampled_loop",
]

#: Controller inputs fed back from the plant (the signals of role "feedback" of the table
#: :mod:`lanekeep_env.signals`, each measuring the plant output ``Signal.source``).
FEEDBACK_INPUTS = SignalNames("feedback")
#: Controller inputs taken as sensor displacements (for the noise gain): feedback in m.
DISPLACEMENT_INPUTS = SignalNames(displacement=True)
#: Controller inputs that are exogenous (not in the loop): the road's curvature
#: (feedforward) and a linearized policy's constant ``trim``. Inputs of ``T``, in this order.
EXOGENOUS_INPUTS = ("rho_ref", "trim")


@dataclass(frozen=True)
class AnalysisSettings:
    """Numerical settings of the loop analysis.

    Attributes
    ----------
    omega_min, omega_max : float
        Frequency grid [rad/s] (log-spaced; discrete loops stop below pi/dt).
    n_omega : int
        Grid points.
    epsw : float
        Phase and gain crossovers below this [rad/s] are static, not margins.
    frd_check : bool
        For continuous loops, also compute margins by python-control's frd method on the
        grid (a cross-check costing about 0.1 s a point, off by default; discrete loops use
        that method as the primary one).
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
        Closed loop from the exogenous inputs (``rho_ref`` [1/m], and ``trim`` if the
        controller has it) to outputs ``dy_S`` [m], ``ay_S`` [m/s^2], ``delta`` [rad].
        States: the plant's, then the controller's.
    Y : StateSpace
        The same closed loop to every plant output (:data:`lanekeep_env.plant.PLANT_OUTPUTS`)
        and ``delta``.
    K_disp : StateSpace or None
        Controller from its displacement inputs to ``delta`` (None if it reads none).
    K : StateSpace
        The controller form that was closed (inputs named by signal, output ``delta``).
    N : StateSpace
        The closed loop from additive measurement noise at each signal the controller
        reads (its feedback inputs and ``rho_ref``; one input per signal name, in the
        order of ``K``'s inputs) to ``dy_S``, ``ay_S``, ``delta``: the noise enters the
        controller only, not the plant or the road.
    dt : float
        0 for continuous, else the sampling period [s].
    feedback_inputs, feedforward_inputs : tuple of str
        How the controller's inputs were split (``feedforward_inputs``: the exogenous ones).
    """

    L: ct.StateSpace
    T: ct.StateSpace
    Y: ct.StateSpace
    K_disp: ct.StateSpace | None
    K: ct.StateSpace
    N: ct.StateSpace
    dt: float
    feedback_inputs: tuple[str, ...]
    feedforward_inputs: tuple[str, ...]

    @property
    def A_cl(self) -> np.ndarray:
        """Closed-loop state matrix (equals ``L.A - L.B L.C``)."""
        return self.T.A

    def poles(self) -> np.ndarray:
        """Closed-loop eigenvalues (s-plane, or z-plane if discrete), computed once."""
        p = self.__dict__.get("_poles")
        if p is None:
            p = np.linalg.eigvals(self.A_cl) if self.A_cl.size else np.zeros(0, complex)
            p.setflags(write=False)
            self.__dict__["_poles"] = p  # a cache on the frozen instance
        return p

    @property
    def stable(self) -> bool:
        """Whether the closed loop is asymptotically stable (:func:`is_stable`)."""
        return is_stable(self.poles(), self.dt)


def build_closed_loop(K: ct.StateSpace, P: ct.StateSpace) -> ClosedLoop:
    """Close ``delta = K y`` around the plant ``P`` (matrix algebra, no interconnect).

    Parameters
    ----------
    K : StateSpace
        Controller with named inputs from :data:`FEEDBACK_INPUTS` and
        :data:`EXOGENOUS_INPUTS` and one output ``delta``; continuous or discrete.
    P : StateSpace
        Plant of :func:`lateral_plant_ss` (inputs ``delta``, ``rho_ref``), continuous or
        already discretized at ``K.dt``. Must be strictly proper from ``delta`` to the
        outputs the controller reads.

    Notes
    -----
    With plant ``x_p' = A_p x_p + B_d delta + B_r rho``, ``y = C_y x_p`` and controller
    ``x_k' = A_k x_k + B_ky y + B_kr rho + B_kt trim``,
    ``delta = C_k x_k + D_ky y + D_kr rho + D_kt trim``:
    ``L`` has ``A_L = [[A_p, 0], [B_ky C_y, A_k]]``, ``B_L = [B_d; 0]``,
    ``C_L = -[D_ky C_y, C_k]`` and the closed loop ``A_cl = A_L - B_L C_L``.
    """
    inputs = list(K.input_labels)
    if K.noutputs != 1:
        raise ValueError(f"controller LTI form must have one output 'delta', got {K.noutputs}")
    unknown = [s for s in inputs if s not in FEEDBACK_INPUTS + EXOGENOUS_INPUTS]
    if unknown:
        raise ValueError(
            f"controller inputs {unknown} are not plant outputs or exogenous signals; "
            f"allowed: {list(FEEDBACK_INPUTS + EXOGENOUS_INPUTS)}"
        )
    fb = [i for i, s in enumerate(inputs) if s in FEEDBACK_INPUTS]
    if not fb:
        raise ValueError("controller reads no plant output (dy_S, dy_T or r): there is no loop")
    out = {name: i for i, name in enumerate(PLANT_OUTPUTS)}
    Ap, Bd, Br = P.A, P.B[:, [0]], P.B[:, [1]]
    rows = [out[signal(inputs[i]).source] for i in fb]
    if np.any(P.D[rows, 0] != 0.0):
        raise ValueError("plant must be strictly proper from delta to the fed-back outputs")
    Cy = P.C[rows]
    Ak, Ck = K.A, K.C
    Bky, Dky = K.B[:, fb], K.D[:, fb]
    n_p, n_k = Ap.shape[0], Ak.shape[0]

    A_L = np.block([[Ap, np.zeros((n_p, n_k))], [Bky @ Cy, Ak]])
    B_L = np.vstack([Bd, np.zeros((n_k, 1))])
    C_L = -np.hstack([Dky @ Cy, Ck])
    dt = float(K.dt or 0.0)
    L = ct.ss(A_L, B_L, C_L, np.zeros((1, 1)), dt, inputs=["u"], outputs=["-delta"], name="L")

    def controller_columns(name: str) -> tuple[np.ndarray, np.ndarray]:
        cols = [i for i, s in enumerate(inputs) if s == name]
        if not cols:
            return np.zeros((n_k, 1)), np.zeros((1, 1))
        return K.B[:, cols].sum(axis=1, keepdims=True), K.D[:, cols].sum(axis=1, keepdims=True)

    exo = ["rho_ref", *[s for s in EXOGENOUS_INPUTS[1:] if s in inputs]]
    B_cl, D_u = [], []
    for name in exo:
        Bk, Dk = controller_columns(name)
        Bp = Br if name == "rho_ref" else np.zeros_like(Br)  # the road enters the plant too
        B_cl.append(np.vstack([Bp + Bd @ Dk, Bk]))
        D_u.append(Dk)
    A_cl = A_L - B_L @ C_L
    # every plant output y = C_p x_p + D_pd delta + D_pr rho, with delta = -C_L x + D_u u
    C_delta, D_delta = -C_L, np.hstack(D_u)
    D_road = np.zeros((P.noutputs, len(exo)))
    D_road[:, 0] = P.D[:, 1]
    C_Y = np.vstack(
        [np.hstack([P.C, np.zeros((P.noutputs, n_k))]) + P.D[:, [0]] @ C_delta, C_delta]
    )
    D_Y = np.vstack([D_road + P.D[:, [0]] @ D_delta, D_delta])
    Y = ct.ss(
        A_cl,
        np.hstack(B_cl),
        C_Y,
        D_Y,
        dt,
        inputs=exo,
        outputs=[*PLANT_OUTPUTS, "delta"],
        name="closed_loop",
    )
    keep = [out["dy_S"], out["ay_S"], len(PLANT_OUTPUTS)]
    T = ct.ss(
        A_cl,
        Y.B,
        C_Y[keep],
        D_Y[keep],
        dt,
        inputs=exo,
        outputs=["dy_S", "ay_S", "delta"],
        name="closed_loop",
    )
    disp = [i for i, s in enumerate(inputs) if s in DISPLACEMENT_INPUTS]
    K_disp = None
    if disp:
        K_disp = ct.ss(K.A, K.B[:, disp], K.C, K.D[:, disp], dt)
    # measurement noise: added to what the controller reads, not to the plant or the road
    noisy = list(dict.fromkeys(s for s in inputs if s in FEEDBACK_INPUTS or s == "rho_ref"))
    B_n, D_n = [], []
    for name in noisy:
        Bk, Dk = controller_columns(name)
        B_n.append(np.vstack([Bd @ Dk, Bk]))
        D_n.append(Dk)
    D_N = np.vstack([P.D[:, [0]] @ np.hstack(D_n), np.hstack(D_n)])
    N = ct.ss(
        A_cl,
        np.hstack(B_n),
        C_Y[keep],
        D_N[keep],
        dt,
        inputs=noisy,
        outputs=["dy_S", "ay_S", "delta"],
        name="noise_loop",
    )
    return ClosedLoop(
        L=L,
        T=T,
        Y=Y,
        K_disp=K_disp,
        K=K,
        N=N,
        dt=dt,
        feedback_inputs=tuple(inputs[i] for i in fb),
        feedforward_inputs=tuple(s for s in inputs if s in EXOGENOUS_INPUTS),
    )


def as_run(K: ct.StateSpace, control_dt: float, method: str = "tustin") -> ct.StateSpace:
    """The LTI form ``K`` as the env runs it: a discrete ``K`` as it is; a continuous one
    (dt 0 or None) sampled at ``control_dt`` [s] by ``method`` (the controller's own,
    :func:`lanekeep_env.controller.sampled`), or kept continuous (dt 0) if ``control_dt``
    is 0."""
    K = ct.ss(K)
    if K.dt is True:
        raise ValueError(f"K ({K.name}): the LTI form needs a numeric dt, got True")
    if K.dt:
        return K
    if control_dt > 0:
        return sampled(K, control_dt, method)
    labels = {"inputs": list(K.input_labels), "outputs": list(K.output_labels)}
    return ct.ss(K.A, K.B, K.C, K.D, 0, **labels)


def sampled_loop(
    K: ct.StateSpace, P: ct.StateSpace, control_dt: float, method: str = "tustin"
) -> ClosedLoop:
    """:func:`build_closed_loop` of ``K`` and the continuous plant ``P`` as the env runs it.

    ``K`` is taken :func:`as_run` at ``control_dt`` [s] by ``method``; if the result is
    discrete, ``P`` is sampled with a zero-order hold at its period (as the env samples the
    car), else kept continuous.
    """
    K = as_run(K, control_dt, method)
    if K.dt:
        P = ct.sample_system(P, float(K.dt), method="zoh")
    return build_closed_loop(K, P)


def controller_form(
    controller: Controller,
    v: float,
    K: ct.StateSpace | None = None,
    settings: AnalysisSettings | None = None,
) -> ct.StateSpace:
    """The controller's LTI form as it is analysed: :func:`as_run` of ``K`` (default
    ``controller.lti(v)``) at ``settings.control_dt`` by the controller's own method
    (:meth:`Controller.discrete`)."""
    st = settings or AnalysisSettings()
    K = ct.ss(controller.lti(v) if K is None else K)
    if K.dt is True:
        raise ValueError(f"controller {controller.name}: LTI form needs a numeric dt, got True")
    return as_run(K, st.control_dt, controller.method)


def closed_loop_at(
    controller: Controller,
    v: float,
    mu: float,
    actuator_hz: float,
    *,
    K: ct.StateSpace | None = None,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    settings: AnalysisSettings | None = None,
) -> ClosedLoop:
    """The loop of ``controller`` at ``(v, mu, actuator_hz)``, sampled as it runs.

    The controller form of :func:`controller_form` closed (:func:`build_closed_loop`)
    around :func:`lateral_plant_ss` with ``geometry`` (default ``SensorGeometry()``),
    which is sampled with a zero-order hold at the controller's period if it is discrete.
    """
    K = controller_form(controller, v, K, settings)
    P = lateral_plant_ss(v, mu, vehicle, geometry or SensorGeometry(), ActuatorParams(actuator_hz))
    return sampled_loop(K, P, 0.0)


def freqresp(sys: ct.StateSpace, omega: np.ndarray) -> np.ndarray:
    """Frequency response ``C (sI - A)^-1 B + D`` at s = j omega (or z = e^{j omega dt}),
    vectorised over ``omega`` [rad/s]; shape (n_omega, n_outputs, n_inputs)."""
    omega = np.asarray(omega, dtype=float)
    s = np.exp(1j * omega * sys.dt) if sys.dt else 1j * omega
    if sys.nstates == 0:
        return np.broadcast_to(sys.D, (len(omega), *sys.D.shape)).astype(complex)
    n = sys.nstates
    M = s[:, None, None] * np.eye(n) - sys.A[None]
    X = np.linalg.solve(M, np.broadcast_to(sys.B, (len(omega), *sys.B.shape)))
    return sys.C[None] @ X + sys.D[None]


def dc_gain(sys: ct.StateSpace, output: int = 0, input: int = 0) -> float:
    """DC gain (s = 0, or z = 1 if discrete) from ``input`` to ``output`` (indices).

    Raises ``ValueError`` if the system has a pole at DC (an integrator: infinite gain).
    """
    n = sys.nstates
    if n == 0:
        return float(sys.D[output, input])
    M = (np.eye(n) - sys.A) if sys.dt else -sys.A
    try:
        x = np.linalg.solve(M, sys.B[:, input])
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"dc_gain: {sys.name!r} has a pole at DC (infinite DC gain)") from exc
    return float(np.real(sys.C[output] @ x + sys.D[output, input]))


def poles_damping(poles: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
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


def is_stable(poles: np.ndarray, dt: float) -> bool:
    """All ``poles`` in the open left half plane (``dt`` 0) or inside the unit circle."""
    poles = np.asarray(poles)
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
        Frequency of the reported (worst) phase margin [rad/s] (nan if none).
    delay_margin_s : float
        [s] (inf if no gain crossover; only meaningful for a stable closed loop).
    disk_alpha, disk_gain_margin_db, disk_phase_margin_deg : float
        Balanced disk margin and its gain [dB] and phase [deg] ranges (NaN if not
        computed).
    gain_crossovers, phase_crossovers : tuple of float
        All crossovers kept [rad/s].
    phase_margins_deg, gain_margins : tuple of float
        The phase margin [deg] at each gain crossover and the gain factor at each phase
        crossover, in the same order.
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
    phase_margins_deg: tuple[float, ...] = ()
    gain_margins: tuple[float, ...] = ()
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

    def meets(self, requirements: Requirements | None = None) -> dict[str, bool]:
        """Enough margin, the project's one definition (margins only; stability apart).

        ``phase_margin``: ``phase_margin_deg >= phase_margin_min_deg``;
        ``gain_margin``: upper margin >= ``gain_margin_min_db`` and lower margin (if any)
        <= ``-gain_margin_min_db`` (default :data:`~lanekeep_env.requirements.REQUIREMENTS`).
        """
        req = requirements or REQUIREMENTS
        return {
            "phase_margin": bool(self.phase_margin_deg >= req.phase_margin_min_deg),
            "gain_margin": bool(
                self.gain_margin_db >= req.gain_margin_min_db
                and self.gain_margin_lower_db <= -req.gain_margin_min_db
            ),
        }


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
    L: ct.LTI, w: np.ndarray, method: str, s: AnalysisSettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All (gm, wpc) and (pm, wgc) of ``ct.stability_margins`` by ``method``, filtered.

    ``"poly"`` is python-control's polynomial method on ``L``; its crossings are verified
    by evaluating L there (|L| = 1, resp. L real and negative, to 1e-6), which removes
    spurious roots. ``"frd"`` is python-control's method on ``ct.frd(L, w)`` (or on ``L``
    itself if it is already frequency response data on ``w``). Crossings below ``s.epsw``
    or above the top of the grid are dropped.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if method == "poly":
            gm, pm, _sm, wpc, wgc, _ = ct.stability_margins(
                L, returnall=True, epsw=s.epsw, method="poly"
            )
        else:
            F = L if isinstance(L, ct.FrequencyResponseData) else ct.frd(L, w)
            gm, pm, _sm, wpc, wgc, _ = ct.stability_margins(F, returnall=True, epsw=s.epsw)
    gm, pm, wpc, wgc = (np.atleast_1d(np.asarray(x, dtype=float)) for x in (gm, pm, wpc, wgc))
    w_top = float(w[-1])
    keep_g = (wpc > s.epsw) & (wpc <= w_top) & np.isfinite(gm)
    keep_p = (wgc > s.epsw) & (wgc <= w_top) & np.isfinite(pm)
    if method == "poly":
        Lp = freqresp(ct.ss(L), wpc)[:, 0, 0] if len(wpc) else np.zeros(0, complex)
        Lc = freqresp(ct.ss(L), wgc)[:, 0, 0] if len(wgc) else np.zeros(0, complex)
        keep_g &= (np.abs(Lp.imag) <= 1e-6 * np.abs(Lp)) & (Lp.real < 0)
        keep_p &= np.abs(np.abs(Lc) - 1.0) <= 1e-6
    return gm[keep_g], wpc[keep_g], pm[keep_p], wgc[keep_p]


def loop_margins(
    L: ct.LTI,
    omega: np.ndarray | None = None,
    settings: AnalysisSettings | None = None,
    *,
    disk: bool = True,
) -> LoopMargins:
    """Gain, phase, delay and disk margins of the SISO loop ``L`` (negative feedback).

    Continuous loops use python-control's polynomial method (crossings verified by
    evaluation) and, if ``settings.frd_check``, the frd method on the grid as a cross-check
    (``frd_*`` fields). Discrete loops use the frd method on the grid (the polynomial
    method in z is numerically unreliable for the loops here: it reports spurious
    crossings at small dt); their ``frd_*`` fields are NaN, the cross-check being the
    closed-loop eigenvalues (:func:`gm_pole_distance`).

    Parameters
    ----------
    L : LTI
        SISO loop, continuous or discrete; or its ``ct.frd`` on the grid (analysed by the
        frd method, as a discrete loop is; then ``disk`` must be False).
    omega : ndarray, optional
        Frequency grid [rad/s] (default ``settings.omega(L.dt)``); discrete: below pi/dt.
    settings : AnalysisSettings, optional
        ``epsw``, ``frd_check`` and the grid are used.
    disk : bool
        Compute the disk margin (else NaN).

    Returns
    -------
    LoopMargins
    """
    s = settings or AnalysisSettings()
    dt = float(L.dt or 0.0)
    is_frd = isinstance(L, ct.FrequencyResponseData)
    if is_frd and disk:
        raise ValueError("L: frequency response data has no disk margin here; pass disk=False")
    w = (
        (np.asarray(L.omega) if is_frd else s.omega(dt))
        if omega is None
        else np.asarray(omega, dtype=float)
    )
    gm, wpc, pm, wgc = _crossings(L, w, "frd" if dt or is_frd else "poly", s)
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
        i = int(np.argmin(pm))
        phase_margin, gain_crossover = float(pm[i]), float(wgc[i])
        delay = float(np.min(np.remainder(np.radians(pm), 2 * math.pi) / wgc))
    else:
        phase_margin, gain_crossover, delay = math.inf, math.nan, math.inf
    if disk:
        alpha, dgm, dpm = _disk_margin(L, w)
    else:
        alpha = dgm = dpm = math.nan
    frd_gm = frd_pm = math.nan
    if s.frd_check and not (dt or is_frd):
        fgm, _, fpm, _ = _crossings(L, w, "frd", s)
        frd_gm = float(np.min(fgm[fgm > 1.0])) if np.any(fgm > 1.0) else math.inf
        frd_pm = float(np.min(fpm)) if len(fpm) else math.inf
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
        phase_margins_deg=tuple(float(x) for x in pm),
        gain_margins=tuple(float(x) for x in gm),
        frd_gain_margin=frd_gm,
        frd_phase_margin_deg=frd_pm,
    )


def gm_pole_distance(cl: ClosedLoop, m: LoopMargins) -> float:
    """Cross-check of the gain margins against eigenvalues.

    For the loop scaled by each finite gain margin (upper, lower): the distance of the
    nearest closed-loop pole from j omega_pc (discrete poles mapped by s = ln(z)/dt),
    relative to max(1, omega_pc); the largest of these. Near 0 when margins and
    eigenvalues agree; NaN if there is no finite margin.
    """
    L = cl.L
    out = math.nan
    for gm, wpc in (
        (m.gain_margin, m.phase_crossover),
        (m.gain_margin_lower, m.phase_crossover_lower),
    ):
        if not (math.isfinite(gm) and gm > 0 and math.isfinite(wpc)):
            continue
        p = np.linalg.eigvals(L.A - gm * L.B @ L.C)
        if cl.dt:
            p = np.log(p[np.abs(p) > 1e-300].astype(complex)) / cl.dt
        d = float(np.min(np.abs(p - 1j * wpc)) / max(1.0, wpc))
        out = d if math.isnan(out) else max(out, d)
    return out


# ---------------------------------------------------------------------------------------
# Gains over frequency
# ---------------------------------------------------------------------------------------


def peak_gain(sys: ct.StateSpace, omega: np.ndarray, out: int = 0) -> float:
    """Peak |G(j omega)| over omega >= 0 of output ``out`` from input 0 (grid, DC, refined
    locally around the grid maximum)."""
    mag = np.abs(freqresp(sys, omega)[:, out, 0])
    dc = float(np.abs(freqresp(sys, np.array([0.0]))[0, out, 0]))
    i = int(np.argmax(mag))
    best = float(mag[i])
    lo, hi = np.log10(omega[max(i - 1, 0)]), np.log10(omega[min(i + 1, len(omega) - 1)])
    if hi > lo:
        res = minimize_scalar(
            lambda x: -float(np.abs(freqresp(sys, np.array([10.0**x]))[0, out, 0])),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-7},
        )
        best = max(best, -float(res.fun))
    return max(best, dc)


def bandwidth(sys: ct.StateSpace, omega: np.ndarray, out: int, scale: float = 1.0) -> float:
    """First frequency [rad/s] where |G|/scale (output ``out``, input 0) drops 3 dB below its
    DC value (a factor 10^(-3/20), as ``ct.bandwidth``); NaN if it does not below the top
    of ``omega``."""
    dc = abs(freqresp(sys, np.array([0.0]))[0, out, 0]) / scale
    mag = np.abs(freqresp(sys, omega)[:, out, 0]) / scale
    level = dc * 10.0 ** (-3.0 / 20.0)
    below = np.nonzero(mag < level)[0]
    if len(below) == 0:
        return math.nan
    j = int(below[0])
    if j == 0:
        return float(omega[0])

    def f(x: float) -> float:
        return abs(freqresp(sys, np.array([10.0**x]))[0, out, 0]) / scale - level

    return float(10.0 ** brentq(f, np.log10(omega[j - 1]), np.log10(omega[j]), xtol=1e-10))

"""Data behind the paper's figures 4-11 (sections 3.1-3.3), computed from :mod:`lanekeep_env`.

Every function here returns plain data (dataclasses of numpy arrays); plotting lives in
:mod:`studies.paper_figures`. The physics comes only from :mod:`lanekeep_env.plant`,
:mod:`lanekeep_env.transfer` and :mod:`lanekeep_env.analysis`; the time and frequency
responses are python-control's (``ct.step_response``, ``ct.frequency_response``).

Frequencies are in rad/s unless a name ends in ``_hz``; phases in degrees end in ``_deg``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import control as ct
import numpy as np
from scipy.optimize import brentq

from lanekeep_env.analysis import pole_pair, zero_pair
from lanekeep_env.params import ActuatorParams, VehicleParams, check_mu, check_v
from lanekeep_env.plant import single_track_ss
from lanekeep_env.requirements import REQUIREMENTS
from lanekeep_env.transfer import V_CG, V_S, A_tf, W

__all__ = [
    "BodeFamily",
    "DampingData",
    "PoleZeroLoci",
    "RequirementData",
    "StepFamily",
    "V_CG_bode_response",
    "V_S_bode_response",
    "W_bode_response",
    "ZeroDampingData",
    "bode_family",
    "damping_response",
    "default_omega",
    "equal_damping_d_s",
    "pole_zero_loci_response",
    "requirement_response",
    "step_family_response",
    "unwrapped_phase_deg",
    "vs_zero_damping_response",
]

#: Speeds of the paper's figures [m/s] (Fig. 7 labels 10, 17.5, 25, 32.5, 40 m/s).
PAPER_SPEEDS = (10.0, 17.5, 25.0, 32.5, 40.0)
#: Road adhesion values of the paper's figures.
PAPER_MUS = (0.5, 0.625, 0.75, 0.875, 1.0)


def default_omega(f_lo_hz: float = 0.01, f_hi_hz: float = 10.0, n: int = 400) -> np.ndarray:
    """Log-spaced angular frequencies [rad/s] from ``f_lo_hz`` to ``f_hi_hz`` [Hz]."""
    if not 0.0 < f_lo_hz < f_hi_hz:
        raise ValueError(f"need 0 < f_lo_hz < f_hi_hz, got {f_lo_hz!r}, {f_hi_hz!r}")
    return 2.0 * np.pi * np.logspace(math.log10(f_lo_hz), math.log10(f_hi_hz), int(n))


def unwrapped_phase_deg(resp: ct.FrequencyResponseData) -> np.ndarray:
    """Phase [deg] of a SISO frequency response, unwrapped from the lowest frequency."""
    return np.degrees(np.unwrap(np.angle(np.squeeze(resp.complex))))


# --------------------------------------------------------------------------- step responses


@dataclass(frozen=True)
class StepFamily:
    """Step responses of ddot y_CG and r to a front-wheel step (Fig. 4, no actuator).

    Attributes
    ----------
    parameter : str
        The varied parameter, ``"v"`` [m/s] or ``"mu"`` [-].
    values : tuple of float
        Its values, one row of ``ay_CG`` and ``r`` each.
    v, mu : tuple of float
        Speed [m/s] and adhesion of each row.
    delta_f : float
        Step height [rad].
    t : ndarray
        Time [s].
    ay_CG : ndarray (n_values, n_t)
        Lateral acceleration at the CG [m/s^2], eq. (6).
    r : ndarray (n_values, n_t)
        Yaw rate psi_dot [rad/s], eq. (4).
    """

    parameter: str
    values: tuple[float, ...]
    v: tuple[float, ...]
    mu: tuple[float, ...]
    delta_f: float
    t: np.ndarray
    ay_CG: np.ndarray
    r: np.ndarray


def step_family_response(
    points: Sequence[tuple[float, float]],
    parameter: str,
    delta_f: float = 0.01,
    t_end: float = 3.0,
    n_t: int = 601,
    vehicle: VehicleParams | None = None,
) -> StepFamily:
    """Step responses of (ddot y_CG, r) for a step of ``delta_f`` [rad] at each (v, mu).

    Uses ``ct.step_response`` of :func:`lanekeep_env.plant.single_track_ss` (eq. 1, no
    actuator, zero initial state), scaled by ``delta_f`` (the model is linear).
    """
    if parameter not in ("v", "mu"):
        raise ValueError(f"parameter must be 'v' or 'mu', got {parameter!r}")
    t = np.linspace(0.0, float(t_end), int(n_t))
    ay, r = [], []
    for v, mu in points:
        sys = single_track_ss(v, mu, vehicle)[["ay_CG", "r"], "delta_f"]
        resp = ct.step_response(sys, t)
        y = np.asarray(resp.outputs).reshape(2, -1) * float(delta_f)
        ay.append(y[0])
        r.append(y[1])
    vs = tuple(float(v) for v, _ in points)
    mus = tuple(float(m) for _, m in points)
    return StepFamily(
        parameter=parameter,
        values=vs if parameter == "v" else mus,
        v=vs,
        mu=mus,
        delta_f=float(delta_f),
        t=t,
        ay_CG=np.vstack(ay),
        r=np.vstack(r),
    )


# ----------------------------------------------------------------------------- Bode families


@dataclass(frozen=True)
class BodeFamily:
    """Bode data of one transfer function over one varied parameter.

    Attributes
    ----------
    name : str
        Transfer function name (``"V_CG"``, ``"W"``, ``"V_S"``).
    unit : str
        Unit of the magnitude.
    parameter : str
        Varied parameter: ``"v"`` [m/s], ``"mu"`` or ``"d_s"`` [m].
    values : tuple of float
        Its values (one row each).
    fixed : dict
        The parameters held fixed.
    omega : ndarray
        Angular frequency [rad/s].
    magnitude : ndarray (n_values, n_omega)
        |G(jw)| in ``unit``.
    phase_deg : ndarray (n_values, n_omega)
        Unwrapped phase [deg].
    """

    name: str
    unit: str
    parameter: str
    values: tuple[float, ...]
    fixed: dict
    omega: np.ndarray
    magnitude: np.ndarray
    phase_deg: np.ndarray

    @property
    def f_hz(self) -> np.ndarray:
        """Frequency [Hz]."""
        return self.omega / (2.0 * np.pi)

    @property
    def magnitude_db(self) -> np.ndarray:
        """20 log10 |G(jw)| [dB]."""
        return 20.0 * np.log10(self.magnitude)


def bode_family(
    name: str,
    unit: str,
    factory: Callable[[float], ct.LTI],
    parameter: str,
    values: Sequence[float],
    fixed: dict,
    omega: np.ndarray | None = None,
) -> BodeFamily:
    """Frequency responses (``ct.frequency_response``) of ``factory(value)`` for each value."""
    omega = default_omega() if omega is None else np.asarray(omega, dtype=float)
    mags, phases = [], []
    for value in values:
        resp = ct.frequency_response(factory(float(value)), omega)
        mags.append(np.abs(np.squeeze(resp.complex)))
        phases.append(unwrapped_phase_deg(resp))
    return BodeFamily(
        name=name,
        unit=unit,
        parameter=parameter,
        values=tuple(float(x) for x in values),
        fixed=dict(fixed),
        omega=omega,
        magnitude=np.vstack(mags),
        phase_deg=np.vstack(phases),
    )


def V_CG_bode_response(
    speeds: Sequence[float] = PAPER_SPEEDS,
    mus: Sequence[float] = PAPER_MUS,
    v_mu: float = 40.0,
    omega: np.ndarray | None = None,
) -> tuple[BodeFamily, BodeFamily]:
    """Fig. 5: V_CG(jw), eq. (6), over v at mu = 1 and over mu at v = ``v_mu``."""
    u = "m/s^2/rad"
    over_v = bode_family("V_CG", u, lambda v: V_CG(v, 1.0), "v", speeds, {"mu": 1.0}, omega)
    over_mu = bode_family("V_CG", u, lambda m: V_CG(v_mu, m), "mu", mus, {"v": v_mu}, omega)
    return over_v, over_mu


def W_bode_response(
    speeds: Sequence[float] = PAPER_SPEEDS,
    mus: Sequence[float] = PAPER_MUS,
    v_mu: float = 40.0,
    omega: np.ndarray | None = None,
) -> tuple[BodeFamily, BodeFamily]:
    """Fig. 6: yaw acceleration W(jw), eq. (5), over v at mu = 1 and over mu at v = ``v_mu``."""
    u = "1/s^2"  # [rad/s^2 per rad]
    over_v = bode_family("W", u, lambda v: W(v, 1.0), "v", speeds, {"mu": 1.0}, omega)
    over_mu = bode_family("W", u, lambda m: W(v_mu, m), "mu", mus, {"v": v_mu}, omega)
    return over_v, over_mu


def V_S_bode_response(
    speeds: Sequence[float] = PAPER_SPEEDS,
    d_s_values: Sequence[float] = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0),
    d_s: float = 2.0,
    v_ds: float = 40.0,
    mu: float = 1.0,
    omega: np.ndarray | None = None,
) -> tuple[BodeFamily, BodeFamily]:
    """Fig. 7: V_S(jw), eq. (7), over v at d_S = ``d_s``, and over d_S at v = ``v_ds``."""
    u = "m/s^2/rad"
    over_v = bode_family(
        "V_S", u, lambda v: V_S(v, mu, d_s), "v", speeds, {"mu": mu, "d_s": d_s}, omega
    )
    over_d = bode_family(
        "V_S", u, lambda d: V_S(v_ds, mu, d), "d_s", d_s_values, {"mu": mu, "v": v_ds}, omega
    )
    return over_v, over_d


# ------------------------------------------------------------------ Fig. 8: requirements on C


@dataclass(frozen=True)
class RequirementData:
    """Requirements on the controller C(jw) from bound (17) and stability (Fig. 8).

    With P(jw) = A(jw) V_S(jw) = |P| e^{j theta} and C = |C| e^{j phi}, the paper's
    closed loop (19) H = v^2 / (s^2 + C P) meets bound (17), |H(jw)| <= b, iff
    ``| |C||P| e^{j alpha} - w^2 | >= R`` with alpha = phi + theta and R = v^2 / b.
    The performance curve for the controller phase phi is
    |C| >= (w^2 cos alpha + sqrt(R^2 - w^4 sin^2 alpha)) / |P| (see :func:`_min_gain`); it
    is NaN where (17) sets no lower bound on |C|.

    Attributes
    ----------
    v, mu, d_s, actuator_hz : float
        Operating point [m/s, -, m] and actuator bandwidth [Hz].
    bound : float
        b = 0.15 / (0.2 g / v^2) of bound (17) [m^2] (metre per 1/m).
    R : float
        v^2 / b = 0.2 g / 0.15 [1/s^2] for the paper's H of eq. (19).
    omega : ndarray
        Angular frequency [rad/s].
    controller_phases_deg : tuple of float
        The fixed controller phases phi of ``perf_curves`` [deg].
    perf_curves : ndarray (n_phases, n_omega)
        Minimum |C| [rad/m] for each fixed phi; NaN where no lower bound exists.
    perf_curve_pm : ndarray (n_omega,)
        Minimum |C| when phi equals the stability phase plus ``phase_margin_deg`` at every
        frequency (alpha = phase margin).
    perf_curve_pm_exact : ndarray (n_omega,)
        The same with the exact kinematics' numerator v^2 + d_S v s of
        :func:`lanekeep_env.transfer.H_tf` instead of the paper's v^2.
    stability_line : ndarray (n_omega,)
        w^2 / |P(jw)| [rad/m]: the |C| at which |G(jw) / (jw)^2| = 1 (the "inverse plant").
    stability_line_ideal : ndarray (n_omega,)
        The same without the actuator (A = 1).
    phase_pm0_deg : ndarray (n_omega,)
        -angle P(jw) [deg]: the controller phase giving zero phase margin if crossover
        happens at w (the "marked value").
    phase_margin_deg : float
        The phase margin asked for in the paper (50 deg).
    f_c_min_hz : float
        Lowest admissible crossover [Hz]: where ``perf_curve_pm`` meets ``stability_line``.
    f_c_min_exact_hz : float
        The same for ``perf_curve_pm_exact``.
    f_p_hz, f_z_hz : float
        Natural frequencies of the poles (eq. 22) and of the zeros of V_S [Hz].
    """

    v: float
    mu: float
    d_s: float
    actuator_hz: float
    bound: float
    R: float
    omega: np.ndarray
    controller_phases_deg: tuple[float, ...]
    perf_curves: np.ndarray
    perf_curve_pm: np.ndarray
    perf_curve_pm_exact: np.ndarray
    stability_line: np.ndarray
    stability_line_ideal: np.ndarray
    phase_pm0_deg: np.ndarray
    phase_margin_deg: float
    f_c_min_hz: float
    f_c_min_exact_hz: float
    f_p_hz: float
    f_z_hz: float
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def f_hz(self) -> np.ndarray:
        """Frequency [Hz]."""
        return self.omega / (2.0 * np.pi)


def _min_gain(w2: np.ndarray, R: np.ndarray, alpha: np.ndarray, P_abs: np.ndarray) -> np.ndarray:
    """Smallest |C| with ||C||P| e^{j alpha} - w^2| >= R; NaN where there is no lower bound.

    The boundary solves x^2 - 2 x w^2 cos(alpha) + w^4 - R^2 = 0 for x = |C||P|. The upper
    root x+ is the bound wherever it is real and positive. For w^2 < R the lower root is
    negative, so |C| >= x+/|P| is necessary and sufficient. For w^2 >= R gains below the
    lower root x- >= 0 would also satisfy (17), but x- starts at 0 when w^2 = R, so a gain
    that lay above the curve at lower frequencies cannot reach them without crossing the
    forbidden band: x+ stays the bound until the band closes (w^4 sin^2 alpha = R^2).
    """
    disc = R**2 - (w2 * np.sin(alpha)) ** 2
    with np.errstate(invalid="ignore"):
        x = w2 * np.cos(alpha) + np.sqrt(disc)
    return np.where((disc >= 0.0) & (x > 0.0), x / P_abs, np.nan)


def _crossing_hz(omega: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """First frequency [Hz] where ``a - b`` changes sign (log-linear interpolation)."""
    d = np.log(a) - np.log(b)
    ok = np.isfinite(d)
    idx = np.nonzero(ok[:-1] & ok[1:] & (np.sign(d[:-1]) != np.sign(d[1:])))[0]
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    lw = np.log(omega[i : i + 2])
    w = math.exp(lw[0] + (lw[1] - lw[0]) * d[i] / (d[i] - d[i + 1]))
    return w / (2.0 * math.pi)


def requirement_response(
    v: float = 40.0,
    mu: float = 1.0,
    d_s: float = 2.0,
    actuator: ActuatorParams | None = None,
    controller_phases_deg: Sequence[float] = (0.0, 30.0, 60.0, 90.0, 120.0),
    phase_margin_deg: float = 50.0,
    omega: np.ndarray | None = None,
) -> RequirementData:
    """Fig. 8: performance curves from bound (17) and the stability requirement on C(jw).

    Parameters
    ----------
    v, mu, d_s : float
        Speed [m/s], adhesion, look-ahead [m] (the paper's Fig. 8: 40, 1, 2).
    actuator : ActuatorParams, optional
        Actuator A(s) of eq. (8); default the paper's worst case, 5 Hz.
    controller_phases_deg : sequence of float
        Fixed controller phases angle C(jw) [deg] for the performance curves.
    phase_margin_deg : float
        Phase margin at crossover the paper asks for ("at least 50 deg" above the marked
        value).
    omega : ndarray, optional
        Angular frequencies [rad/s]; default 0.01-10 Hz.
    """
    v, mu = check_v(v), check_mu(mu)
    act = actuator or ActuatorParams(bandwidth_hz=5.0)
    omega = default_omega(n=800) if omega is None else np.asarray(omega, dtype=float)
    P = ct.series(A_tf(act), V_S(v, mu, d_s))
    Pj = np.squeeze(ct.frequency_response(P, omega).complex)
    Vj = np.squeeze(ct.frequency_response(V_S(v, mu, d_s), omega).complex)
    P_abs = np.abs(Pj)
    theta = np.unwrap(np.angle(Pj))
    w2 = omega**2
    b = REQUIREMENTS.bound17(v)
    R = v**2 / b
    R_paper = np.full_like(omega, R)
    R_exact = np.abs(v**2 + 1j * d_s * v * omega) / b  # numerator of transfer.H_tf
    curves = np.vstack(
        [_min_gain(w2, R_paper, np.radians(phi) + theta, P_abs) for phi in controller_phases_deg]
    )
    alpha_pm = np.full_like(omega, math.radians(phase_margin_deg))
    pm_curve = _min_gain(w2, R_paper, alpha_pm, P_abs)
    pm_exact = _min_gain(w2, R_exact, alpha_pm, P_abs)
    stab = w2 / P_abs
    stab_ideal = w2 / np.abs(Vj)
    omega_p, _ = pole_pair(v, mu)
    _, omega_z, _ = zero_pair(V_S(v, mu, d_s))
    return RequirementData(
        v=v,
        mu=mu,
        d_s=float(d_s),
        actuator_hz=act.bandwidth_hz,
        bound=b,
        R=R,
        omega=omega,
        controller_phases_deg=tuple(float(p) for p in controller_phases_deg),
        perf_curves=curves,
        perf_curve_pm=pm_curve,
        perf_curve_pm_exact=pm_exact,
        stability_line=stab,
        stability_line_ideal=stab_ideal,
        phase_pm0_deg=-np.degrees(theta),
        phase_margin_deg=float(phase_margin_deg),
        f_c_min_hz=_crossing_hz(omega, pm_curve, stab),
        f_c_min_exact_hz=_crossing_hz(omega, pm_exact, stab),
        f_p_hz=omega_p / (2.0 * math.pi),
        f_z_hz=omega_z / (2.0 * math.pi),
    )


# ------------------------------------------------------------- Figs. 9-11: poles and zeros


@dataclass(frozen=True)
class PoleZeroLoci:
    """Poles and zeros of V_CG(s) (eq. 6) along a parameter sweep (Fig. 9).

    ``poles`` and ``zeros`` have shape (n_values, 2) [rad/s], sorted by imaginary part.
    """

    parameter: str
    values: np.ndarray
    fixed: dict
    poles: np.ndarray
    zeros: np.ndarray


def _sorted_roots(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=complex)
    return z[np.lexsort((z.real, z.imag))]


def pole_zero_loci_response(
    parameter: str, values: Sequence[float], fixed_value: float
) -> PoleZeroLoci:
    """Poles (``ct.poles``) and zeros (``ct.zeros``) of V_CG over v (``fixed_value`` = mu)
    or over mu (``fixed_value`` = v)."""
    if parameter not in ("v", "mu"):
        raise ValueError(f"parameter must be 'v' or 'mu', got {parameter!r}")
    poles, zeros = [], []
    for x in values:
        tf = V_CG(x, fixed_value) if parameter == "v" else V_CG(fixed_value, x)
        poles.append(_sorted_roots(ct.poles(tf)))
        zeros.append(_sorted_roots(ct.zeros(tf)))
    fixed = {"mu": fixed_value} if parameter == "v" else {"v": fixed_value}
    return PoleZeroLoci(
        parameter, np.asarray(values, float), fixed, np.array(poles), np.array(zeros)
    )


@dataclass(frozen=True)
class DampingData:
    """Damping of the poles D_p (eq. 22) and of the zeros D_z of V_CG over v (Fig. 10).

    ``D_p`` and ``D_z`` have shape (n_mu, n_v).
    """

    v: np.ndarray
    mus: tuple[float, ...]
    D_p: np.ndarray
    D_z: np.ndarray


def damping_response(
    speeds: Sequence[float] | None = None, mus: Sequence[float] = PAPER_MUS
) -> DampingData:
    """D_p (:func:`~lanekeep_env.analysis.pole_pair`) and D_z of V_CG
    (:func:`~lanekeep_env.analysis.zero_pair`) over speed for each mu."""
    v = np.linspace(10.0, 40.0, 61) if speeds is None else np.asarray(speeds, float)
    Dp = np.array([[pole_pair(x, m)[1] for x in v] for m in mus])
    Dz = np.array([[zero_pair(V_CG(x, m))[2] for x in v] for m in mus])
    return DampingData(v=v, mus=tuple(float(m) for m in mus), D_p=Dp, D_z=Dz)


@dataclass(frozen=True)
class ZeroDampingData:
    """Zero damping of V_S over d_S at fixed v (Fig. 11); rows per mu.

    Attributes
    ----------
    v : float
        Speed [m/s].
    d_s : ndarray
        Look-ahead [m].
    mus : tuple of float
        Adhesion of each row.
    D_z : ndarray (n_mu, n_d)
        Damping of the zero pair of V_S(s), eq. (7).
    D_p : tuple of float
        Pole damping D_p per mu (independent of d_S).
    d_s_equal : tuple of float
        d_S [m] with D_z = D_p per mu (NaN if not inside the d_S range).
    """

    v: float
    d_s: np.ndarray
    mus: tuple[float, ...]
    D_z: np.ndarray
    D_p: tuple[float, ...]
    d_s_equal: tuple[float, ...]


def equal_damping_d_s(v: float, mu: float, d_lo: float = 0.0, d_hi: float = 100.0) -> float:
    """d_S [m] at which the zero damping of V_S equals the pole damping D_p (Fig. 11)."""
    _, Dp = pole_pair(v, mu)

    def f(d: float) -> float:
        return zero_pair(V_S(v, mu, d))[2] - Dp

    if f(d_lo) * f(d_hi) > 0:
        return math.nan
    return float(brentq(f, d_lo, d_hi, xtol=1e-10))


def vs_zero_damping_response(
    v: float = 40.0, mus: Sequence[float] = (1.0, 0.5), d_s: Sequence[float] | None = None
) -> ZeroDampingData:
    """Fig. 11: D_z of V_S over d_S at speed ``v`` with the d_S of equal pole/zero damping."""
    d = np.linspace(0.0, 30.0, 121) if d_s is None else np.asarray(d_s, float)
    Dz = np.array([[zero_pair(V_S(v, m, x))[2] for x in d] for m in mus])
    Dp = tuple(pole_pair(v, m)[1] for m in mus)
    eq = tuple(equal_damping_d_s(v, m, float(d[0]), float(d[-1])) for m in mus)
    return ZeroDampingData(
        v=float(v), d_s=d, mus=tuple(float(m) for m in mus), D_z=Dz, D_p=Dp, d_s_equal=eq
    )

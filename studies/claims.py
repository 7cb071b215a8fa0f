"""The paper's quantitative statements (sections 2-4) checked against the lanekeep model.

Each ``_claim_*`` function states one claim of the paper (quote or close paraphrase), the
paper's value, the value computed from :mod:`lanekeep_env` (via :mod:`studies.paper_data`
and python-control), the criterion and whether they agree. :func:`compute_claims` returns
them all; :func:`claims_markdown` renders them as a table.

Most of the paper's numbers are read off its figures (Figs. 4-12); those claims say so in
``source`` and use a tolerance. Where the extracted text is ambiguous or the model
disagrees, the ``note`` says so; the computed number is never adjusted.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import control as ct
import numpy as np
from scipy.optimize import brentq

from lanekeep_env.analysis import d_S0, gain_at_infinity, pole_pair, zero_pair
from lanekeep_env.params import ActuatorParams, SensorGeometry, VehicleParams
from lanekeep_env.requirements import REQUIREMENTS
from lanekeep_env.transfer import V_CG, V_S, A_tf, H_tf, W, r_tf
from studies import paper_data as pd

__all__ = ["NOT_CHECKED", "Claim", "claims_markdown", "claims_summary", "compute_claims"]

#: Paper statements in sections 2-4 that the linear model cannot check, with the reason.
NOT_CHECKED: tuple[tuple[str, str], ...] = (
    ("2.2", "car widths 1.8-2.4 m, lane width 3.6 m, 0.6 m margin", "geometry, no model"),
    ("2.2", "errors 0.15 m nominal, 0.3 m extreme; (a_ref)max = 0.2 g", "requirements"),
    ("2.2", "0.3-0.4 g steady acceleration comfortable; 5-10 Hz body resonance", "human factors"),
    (
        "2.2/2.3",
        "closed-loop bandwidth < 5 Hz; noise above 0.1-0.5 Hz not amplified",
        "requirements on a controller (drawn in Fig. 8)",
    ),
    (
        "2.3",
        "mu >= 0.5 wet, mu = 0.1 ice; actuator 'worst case 5 Hz' in experiments",
        "empirical data",
    ),
    ("3.2", "natural mode less marked in W than in V_CG", "qualitative"),
    (
        "3.2",
        "omega_e and omega_c: lag of V_CG compensated by lead of W for omega_e < w < omega_c",
        "qualitative, no numbers",
    ),
    (
        "3.2",
        "'as is obvious from Fig. 8, much lower gain suffices in the low frequency range'",
        "qualitative",
    ),
    ("4.1", "G(s) needs about 60 deg phase lead at crossover; PIDmTn with n > m", "design rule"),
    ("4.1", "Case II with C = 0.03 L(50)", "L(50) is not defined beyond '50 deg lead'"),
    (
        "4.1",
        "noise grows at least linearly (machine vision: quadratically) with d_S",
        "sensor property",
    ),
    (
        "4.3",
        "Fig. 14: K_T(v) puts the zeros of V_v (eq. 30) near the poles for 0.5 <= mu <= 1",
        "T_S, T_T, d_T and K_T are not given",
    ),
)


@dataclass(frozen=True)
class Claim:
    """One quantitative statement of the paper checked against the model.

    Attributes
    ----------
    id : str
        Short identifier.
    section : str
        Paper section (e.g. ``"3.3"``).
    figure : str
        Paper figure or equation the statement refers to (``""`` if none).
    statement : str
        The paper's statement (quote or close paraphrase).
    paper_value : Any
        The paper's number(s) or bound.
    computed_value : Any
        The model's number(s).
    unit : str
        Unit of the values.
    criterion : str
        How agreement is decided.
    agree : bool
        Whether the computed value meets the criterion.
    source : str
        Where the paper's value comes from: ``"text"``, ``"read off figure"``,
        ``"equation"``.
    note : str
        Remarks: ambiguity, disagreement, context.
    """

    id: str
    section: str
    figure: str
    statement: str
    paper_value: Any
    computed_value: Any
    unit: str
    criterion: str
    agree: bool
    source: str
    note: str = ""

    def to_json(self) -> dict:
        """JSON-ready dict (numpy scalars and arrays become floats and lists)."""
        return {k: _jsonable(v) for k, v in asdict(self).items()}


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple | np.ndarray):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.bool_ | bool):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating | float):
        x = float(x)
        return None if not math.isfinite(x) else float(f"{x:.7g}")
    return x


def _r(x: float, n: int = 4) -> float:
    return float(round(float(x), n))


# ------------------------------------------------------------------------------- helpers

_V_GRID = np.linspace(10.0, 40.0, 31)
_MU_GRID = np.linspace(0.5, 1.0, 11)
_CAR = VehicleParams.table1()


def _dc(tf: ct.LTI) -> float:
    return float(np.real(ct.dcgain(tf)))


def _phase_deg(tf: ct.LTI, f_lo_hz: float, f_hi_hz: float, n: int = 600) -> np.ndarray:
    omega = pd.default_omega(f_lo_hz, f_hi_hz, n)
    return pd.unwrapped_phase_deg(ct.frequency_response(tf, omega))


def _lag_lead(tf: ct.LTI, f_lo_hz: float = 0.01, f_hi_hz: float = 10.0) -> tuple[float, float]:
    ph = _phase_deg(tf, f_lo_hz, f_hi_hz)
    return max(0.0, -float(ph.min())), max(0.0, float(ph.max()))


def _rel_ok(paper: float, computed: float, rtol: float) -> bool:
    return abs(computed - paper) <= rtol * abs(paper)


def _steps(points: Sequence[tuple[float, float]], t_end: float = 6.0) -> pd.StepFamily:
    return pd.step_family_response(points, "v", t_end=t_end, n_t=3001)


def _overshoot(y: np.ndarray, final: float) -> float:
    """Peak beyond the final value, relative to it [-] (0 if the response never passes it)."""
    return max(0.0, float((y.max() - final) / final))


def _v_cg_cross_speed(mu: float) -> float:
    def f(v: float) -> float:
        vcg = V_CG(v, mu)
        return _dc(vcg) - gain_at_infinity(vcg)

    return float(brentq(f, 1.0, 100.0, xtol=1e-10))


# --------------------------------------------------------------------- section 2.3, 3.2


def _claim_actuator() -> Claim:
    vals = {}
    for f_a in (5.0, 10.0):
        A = A_tf(ActuatorParams(bandwidth_hz=f_a))
        resp = ct.frequency_response(A, [2.0 * math.pi * f_a])
        vals[f"{f_a:g} Hz"] = {
            "gain_at_bandwidth_dB": _r(20 * math.log10(abs(complex(np.squeeze(resp.complex)))), 4),
            "order": len(ct.poles(A)),
        }
    ok = all(
        abs(v["gain_at_bandwidth_dB"] + 3.0103) < 0.01 and v["order"] >= 3 for v in vals.values()
    )
    return Claim(
        "actuator_bandwidth",
        "2.3",
        "eq. (8)",
        "Position-controlled, third or higher order steering actuator, bandwidth at most "
        "10 Hz, worst case 5 Hz.",
        {"bandwidth_hz": [5, 10], "order": ">= 3"},
        vals,
        "dB, -",
        "|A(j 2 pi f_a)| = -3.01 dB within 0.01 dB and order >= 3",
        ok,
        "text",
        "Checks lanekeep's A(s) (3rd-order Butterworth) against the paper's description.",
    )


def _claim_natural_mode() -> Claim:
    fp = [pole_pair(v, m)[0] / (2 * math.pi) for v in _V_GRID for m in _MU_GRID]
    fz = [zero_pair(V_CG(v, m))[1] / (2 * math.pi) for v in _V_GRID for m in _MU_GRID]
    lo, hi = min(min(fp), min(fz)), max(max(fp), max(fz))
    return Claim(
        "natural_mode_0p5_2Hz",
        "2.3, 3.2",
        "Fig. 5",
        "'car dynamics (about 1 Hz)'; V_CG has 'notch characteristics with a distinct natural "
        "mode around 0.5-2 Hz'.",
        [0.5, 2.0],
        {
            "f_p_range_hz": [_r(min(fp), 3), _r(max(fp), 3)],
            "f_z_V_CG_range_hz": [_r(min(fz), 3), _r(max(fz), 3)],
        },
        "Hz",
        "natural frequencies of poles (eq. 22) and zeros of V_CG for v = 10..40 m/s, "
        "mu = 0.5..1 inside [0.45, 2.2] Hz (the band +-10 %, 'around')",
        0.45 <= lo and hi <= 2.2,
        "text",
        f"The pole frequency is {min(fp):.3f} Hz at v = 40 m/s, mu = 0.5: just below 0.5 Hz.",
    )


# ---------------------------------------------------------------------- section 3.1, Fig. 4


def _claim_fig4_feedthrough() -> Claim:
    vals = {f"v={v:g}": _r(gain_at_infinity(V_CG(v, 1.0)), 4) for v in pd.PAPER_SPEEDS}
    return Claim(
        "fig4_direct_feedthrough",
        "3.1",
        "Fig. 4, eq. (6)",
        "ddot y_CG has a direct throughput, i.e. zero difference degree in (6).",
        "V_CG(inf) != 0",
        vals,
        "m/s^2/rad",
        "V_CG(inf) > 0 for every v",
        all(x > 0 for x in vals.values()),
        "text",
    )


def _claim_fig4_initial_value() -> Claim:
    pts = [(v, m) for v in pd.PAPER_SPEEDS for m in (0.5, 0.75, 1.0)]
    fam = pd.step_family_response(pts, "v", t_end=1.0, n_t=11)
    y0 = fam.ay_CG[:, 0]
    per_mu = y0 / np.array(fam.mu)
    spread = float(per_mu.max() - per_mu.min()) / float(per_mu.mean())
    ref = _CAR.c_f * 0.01 / _CAR.M
    return Claim(
        "fig4_initial_value",
        "3.1",
        "Fig. 4",
        "The initial value ddot y_CG(0) is speed independent, but varies linearly in mu.",
        "ddot y_CG(0+) = mu c_f delta_f / M (eq. 14)",
        {"ddot_y_CG_0_per_mu": _r(per_mu.mean(), 5), "relative_spread_over_v_mu": spread},
        "m/s^2",
        "ddot y_CG(0+)/mu equal for v = 10..40 m/s, mu = 0.5..1 within 1e-9 and equal to "
        f"c_f delta_f / M = {ref:.5f} m/s^2 within 1e-9",
        spread < 1e-9 and abs(per_mu.mean() - ref) < 1e-9 * ref,
        "text",
    )


def _claim_fig4_low_speed() -> Claim:
    fam = _steps([(10.0, 1.0)])
    ay = fam.ay_CG[0]
    final = _dc(V_CG(10.0, 1.0)) * 0.01
    under = float((final - ay.min()) / final)
    return Claim(
        "fig4_low_speed_no_overshoot",
        "3.1",
        "Fig. 4",
        "For low speed, the initial value ddot y_CG(0) exceeds steady state ddot y_CG(inf), "
        "featuring a transient without overshoot and oscillations.",
        {"initial_gt_final": True, "overshoot": 0.0},
        {
            "initial": _r(ay[0], 4),
            "final": _r(final, 4),
            "min": _r(ay.min(), 4),
            "undershoot_below_final": _r(under, 4),
        },
        "m/s^2 (undershoot: fraction of final)",
        "at v = 10 m/s, mu = 1: initial > final and the response never passes the final value "
        "by more than 2 %",
        bool(ay[0] > final and under < 0.02),
        "read off figure",
        "The model's response at 10 m/s falls from 0.509 to a minimum below its final value "
        f"({100 * under:.0f} % of it) before settling: the pole pair (D_p = "
        f"{pole_pair(10.0, 1.0)[1]:.3f}) and zero pair give a visible dip, not the monotone "
        "transient the text describes. Initial > final agrees.",
    )


def _claim_fig4_high_speed() -> Claim:
    fam = _steps([(v, 1.0) for v in pd.PAPER_SPEEDS])
    finals = [_dc(V_CG(v, 1.0)) * 0.01 for v in pd.PAPER_SPEEDS]
    ovs = [_overshoot(y, f) for y, f in zip(fam.ay_CG, finals, strict=True)]
    ratio = fam.ay_CG[-1, 0] / finals[-1]
    inc = bool(np.all(np.diff(ovs[1:]) > 0))
    return Claim(
        "fig4_high_speed_overshoot",
        "3.1",
        "Fig. 4",
        "At higher speeds, the initial value is considerably smaller than steady state, and "
        "the transient is subject to increasing overshoot and oscillatory behavior.",
        "initial << final; overshoot grows with v",
        {
            "overshoot_ay_CG_by_v": dict(
                zip([f"{v:g}" for v in pd.PAPER_SPEEDS], [_r(o, 4) for o in ovs], strict=True)
            ),
            "initial_over_final_v40": _r(ratio, 4),
        },
        "fraction of final value",
        "overshoot strictly increasing over v = 17.5..40 m/s (mu = 1) and initial/final < 0.5 "
        "at 40 m/s",
        bool(inc and ratio < 0.5),
        "read off figure",
    )


def _claim_fig4_yaw_rate_degree() -> Claim:
    fam = _steps([(v, 1.0) for v in pd.PAPER_SPEEDS], t_end=1.0)
    r0 = float(np.max(np.abs(fam.r[:, 0])))
    num = np.trim_zeros(np.atleast_1d(np.squeeze(r_tf(40.0, 1.0).num[0][0])), "f")
    den = np.trim_zeros(np.atleast_1d(np.squeeze(r_tf(40.0, 1.0).den[0][0])), "f")
    deg = len(den) - len(num)
    return Claim(
        "fig4_yaw_rate_relative_degree",
        "3.1",
        "Fig. 4, eq. (4)",
        "Yaw rate follows second order transfer function (4) with first order numerator, "
        "i.e. difference degree one.",
        1,
        {"relative_degree": deg, "max_abs_r_0plus": r0},
        "-, rad/s",
        "relative degree 1 and r(0+) = 0",
        deg == 1 and r0 < 1e-12,
        "text",
    )


def _claim_fig4_yaw_rate_steady_state() -> Claim:
    speeds = (10.0, 20.0, 30.0, 40.0)
    r_ss = [_dc(r_tf(v, 1.0)) * 0.01 for v in speeds]
    v_peak = float(np.sqrt(1.0 * _CAR.c_f * _CAR.c_r * _CAR.l**2 / (_CAR.M * _CAR.steer_balance)))
    grid = np.linspace(10.0, 40.0, 301)
    v_max = float(grid[np.argmax([_dc(r_tf(v, 1.0)) for v in grid])])
    rise = r_ss[1] / r_ss[0] - 1.0
    later = r_ss[3] / r_ss[1] - 1.0
    return Claim(
        "fig4_yaw_rate_steady_state_vs_v",
        "3.1",
        "Fig. 4",
        "Steady state r(inf) increases significantly from v = 10 m/s to v = 20 m/s, but only "
        "slightly from there on for higher speeds.",
        "large rise 10->20 m/s, small change 20->40 m/s",
        {
            "r_inf_rad_s": dict(
                zip([f"{v:g}" for v in speeds], [_r(x, 5) for x in r_ss], strict=True)
            ),
            "rise_10_to_20": _r(rise, 3),
            "change_20_to_40": _r(later, 3),
            "speed_of_max_r_inf": _r(v_max, 2),
        },
        "rad/s, fraction",
        "rise 10->20 m/s > 25 % and |change 20->40 m/s| < 10 %",
        bool(rise > 0.25 and abs(later) < 0.10),
        "read off figure",
        f"In the model r(inf) peaks at v = {v_max:.1f} m/s (the characteristic speed "
        f"sqrt(mu c_f c_r l^2/(M (c_r l_r - c_f l_f))) = {v_peak:.1f} m/s) and then decreases "
        "slightly; 'only slightly' holds.",
    )


def _claim_fig4_mu_linear(output: str) -> Claim:
    mus = np.linspace(0.5, 1.0, 11)
    tf = V_CG if output == "ay_CG" else r_tf
    ss = np.array([_dc(tf(40.0, m)) * 0.01 for m in mus])
    chord = ss[0] + (ss[-1] - ss[0]) * (mus - mus[0]) / (mus[-1] - mus[0])
    dev = float(np.max(np.abs(ss - chord)) / ss[-1])
    name = "ddot y_CG(inf)" if output == "ay_CG" else "r(inf)"
    unit = "m/s^2" if output == "ay_CG" else "rad/s"
    return Claim(
        f"fig4_{output}_linear_in_mu",
        "3.1",
        "Fig. 4",
        "Steady state r(inf) depends almost linearly on road adhesion mu; 'an almost linear "
        "dependency on mu of both lateral acceleration and yaw rate is visible ... for "
        "v = 40 m/s'."
        if output == "r"
        else "'An almost linear dependency on mu of both lateral acceleration and yaw rate is "
        "visible in the right two plots of Fig. 4 for v = 40 m/s.'",
        "almost linear in mu",
        {
            f"{name}_mu0.5": _r(ss[0], 5),
            f"{name}_mu1": _r(ss[-1], 5),
            "max_deviation_from_chord_rel": _r(dev, 4),
        },
        unit,
        "steady state over mu = 0.5..1 at v = 40 m/s within 5 % (of its mu = 1 value) of the "
        "straight line through its end points",
        dev < 0.05,
        "read off figure",
        f"Affine, not proportional: the mu = 0.5 value is {ss[0] / ss[-1]:.2f} of the mu = 1 "
        "value (0.5 if proportional). The initial value ddot y_CG(0+) is exactly proportional.",
    )


def _claim_fig4_yaw_overshoots_more() -> Claim:
    out = {}
    ok = True
    for mu in (1.0, 0.5):
        fam = _steps([(40.0, mu)])
        oa = _overshoot(fam.ay_CG[0], _dc(V_CG(40.0, mu)) * 0.01)
        orr = _overshoot(fam.r[0], _dc(r_tf(40.0, mu)) * 0.01)
        out[f"mu={mu:g}"] = {"overshoot_ay_CG": _r(oa, 4), "overshoot_r": _r(orr, 4)}
        ok = ok and orr > oa
    ok = ok and out["mu=0.5"]["overshoot_r"] > out["mu=1"]["overshoot_r"]
    return Claim(
        "fig4_yaw_rate_overshoots_more",
        "3.1",
        "Fig. 4",
        "For increasing speed and degrading road quality, yaw rate step responses tend to "
        "overshoot and oscillate, even more so than lateral acceleration.",
        "overshoot(r) > overshoot(ddot y_CG), growing as mu drops",
        out,
        "fraction of final",
        "at v = 40 m/s for mu = 1 and 0.5: overshoot of r > that of ddot y_CG, and larger at "
        "mu = 0.5",
        bool(ok),
        "read off figure",
    )


# ---------------------------------------------------------------------- section 3.2, Figs. 5-7


def _claim_cross_speed() -> Claim:
    v1, v05 = _v_cg_cross_speed(1.0), _v_cg_cross_speed(0.5)
    return Claim(
        "fig5_V_CG_0_equals_V_CG_inf_speed",
        "3.2",
        "Fig. 5, eqs. (13), (14)",
        "The overall gain increase from V_CG(0) to V_CG(inf) for v <= 14 m/s provides phase "
        "lead ...; the gain drop for v > 14 m/s leads to significant phase lag.",
        14.0,
        {"mu=1": _r(v1, 3), "mu=0.5": _r(v05, 3)},
        "m/s",
        "speed with V_CG(0) = V_CG(inf) at mu = 1 within 10 % of 14 m/s",
        _rel_ok(14.0, v1, 0.10),
        "read off figure",
        f"The model gives {v1:.2f} m/s at mu = 1 ({100 * (v1 / 14 - 1):+.0f} %), "
        f"{v05:.2f} m/s at mu = 0.5. Fig. 5 shows v = 10 and 17.5 m/s, which bracket it; "
        "14 m/s is presumably read from such a plot.",
    )


def _claim_fig5_lag() -> Claim:
    lags = {f"{v:g}": _r(_lag_lead(V_CG(v, 1.0), 0.1, 2.0)[0], 2) for v in pd.PAPER_SPEEDS}
    lead10 = _lag_lead(V_CG(10.0, 1.0), 0.1, 2.0)[1]
    vals = [lags[f"{v:g}"] for v in pd.PAPER_SPEEDS[1:]]
    return Claim(
        "fig5_phase_lag_above_14",
        "3.2",
        "Fig. 5",
        "The gain drop from V_CG(0) to V_CG(inf) for v > 14 m/s leads to significant phase "
        "lag in the range of 0.1-2 Hz.",
        "significant lag for v > 14 m/s, lead below",
        {"max_lag_0.1_2Hz_deg": lags, "max_lead_v10_deg": _r(lead10, 2)},
        "deg",
        "lag > 10 deg for v >= 17.5 m/s, increasing with v; at 10 m/s lead > lag (mu = 1)",
        bool(min(vals) > 10 and bool(np.all(np.diff(vals) > 0)) and lead10 > lags["10"]),
        "read off figure",
        f"At 10 m/s the phase dips {lags['10']:.1f} deg below zero before the "
        f"{lead10:.1f} deg lead of the natural mode.",
    )


def _claim_fig5_undershoot() -> Claim:
    omega = pd.default_omega(0.05, 10.0, 2000)
    mag = np.abs(np.squeeze(ct.frequency_response(V_CG(40.0, 1.0), omega).complex))
    i = int(np.argmin(mag))
    f_min = omega[i] / (2 * math.pi)
    depth = 20 * math.log10(mag[i] / gain_at_infinity(V_CG(40.0, 1.0)))
    return Claim(
        "fig5_gain_undershoot_1_2Hz",
        "3.2",
        "Fig. 5",
        "At higher speeds, the natural mode is accompanied by a gain 'undershoot' around 1-2 Hz.",
        [1.0, 2.0],
        {"f_of_min_gain_hz": _r(f_min, 3), "min_gain_re_V_CG_inf_dB": _r(depth, 2)},
        "Hz, dB",
        "at v = 40 m/s, mu = 1 the minimum of |V_CG| lies in [0.9, 2.2] Hz (band +-10 %) and "
        "below V_CG(inf)",
        bool(0.9 <= f_min <= 2.2 and depth < 0),
        "read off figure",
    )


def _claim_fig5_mu_lowers_gain() -> Claim:
    omega = pd.default_omega(0.01, 10.0, 400)
    mags = np.array(
        [np.abs(np.squeeze(ct.frequency_response(V_CG(40.0, m), omega).complex)) for m in _MU_GRID]
    )
    mono = bool(np.all(np.diff(mags, axis=0) > 0))
    fp = [pole_pair(40.0, m)[0] / (2 * math.pi) for m in _MU_GRID]
    fz = [zero_pair(V_CG(40.0, m))[1] / (2 * math.pi) for m in _MU_GRID]
    mono_f = bool(np.all(np.diff(fp) > 0) and np.all(np.diff(fz) > 0))
    return Claim(
        "fig5_mu_lowers_gain",
        "3.2",
        "Fig. 5",
        "Decreasing road adhesion mu decreases the gain |V_CG(jw)| at all frequencies; the "
        "frequency of the natural mode decreases with deteriorating road adhesion.",
        "monotone in mu",
        {
            "gain_increases_with_mu_everywhere_0.01_10Hz": mono,
            "f_p_hz_mu0.5_1": [_r(fp[0], 3), _r(fp[-1], 3)],
            "f_z_hz_mu0.5_1": [_r(fz[0], 3), _r(fz[-1], 3)],
        },
        "Hz",
        "at v = 40 m/s, |V_CG| strictly increasing in mu at every frequency and f_p, "
        "f_z increasing in mu",
        mono and mono_f,
        "text",
        "mu = 0.5 lies below mu = 1 at every frequency, but between neighbouring mu values "
        "(step 0.05) the order flips in 1.09-1.41 Hz, where the notch of V_CG moves down with "
        "mu. Strictly 'at all frequencies' fails there.",
    )


def _claim_mu_gain_drop(v: float, paper_pct: float) -> Claim:
    drop = 100.0 * (1.0 - _dc(V_CG(v, 0.5)) / _dc(V_CG(v, 1.0)))
    return Claim(
        f"fig5_mu_gain_drop_v{v:g}",
        "3.2",
        "Fig. 5, eq. (13)",
        "A step from mu = 1 to mu = 0.5 leads to an approximate 10 % gain drop of V_CG(0) at "
        "v = 10 m/s, but to an approximate gain drop of 40 % at v = 40 m/s.",
        paper_pct,
        _r(drop, 2),
        "%",
        "within +-5 percentage points ('approximate')",
        abs(drop - paper_pct) <= 5.0,
        "text",
    )


def _claim_W_low_freq_phase() -> Claim:
    ph = {f"{v:g}": _r(_phase_deg(W(v, 1.0), 0.001, 0.002, 3)[0], 3) for v in pd.PAPER_SPEEDS}
    return Claim(
        "fig6_W_differentiating",
        "3.2",
        "Fig. 6",
        "Yaw acceleration W(s) has differentiating low frequency characteristics with "
        "associated phase lead, up to a corner frequency omega_c.",
        90.0,
        {"phase_at_0.001Hz_deg": ph},
        "deg",
        "phase within 1 deg of +90 deg at 0.001 Hz",
        all(abs(x - 90.0) < 1.0 for x in ph.values()),
        "text",
    )


def _w_low_gain_ratio() -> tuple[float, float]:
    w0 = 2 * math.pi * 0.001
    g = [
        abs(complex(np.squeeze(ct.frequency_response(W(v, 1.0), [w0]).complex)))
        for v in (10.0, 40.0)
    ]
    ratio = g[1] / g[0]
    return ratio, math.log(ratio) / math.log(4.0)


def _claim_W_linear_in_v() -> Claim:
    ratio, expo = _w_low_gain_ratio()
    return Claim(
        "fig6_W_low_freq_gain_linear_in_v",
        "3.2",
        "Fig. 6",
        "The gain [of W] in the low frequency region depends linearly on speed v.",
        "|W(jw)| proportional to v at low w (ratio 4 from 10 to 40 m/s)",
        {"ratio_40_to_10": _r(ratio, 3), "exponent": _r(expo, 3)},
        "-",
        "ratio |W(jw0)|(40)/|W(jw0)|(10) at w0 = 2 pi 0.001 rad/s within 10 % of 4",
        _rel_ok(4.0, ratio, 0.10),
        "text",
        "Disagrees: at low frequency W(jw) = jw V_CG(0)/v, which grows like v^0.27 over "
        "10-40 m/s. The paper itself says a few lines later that low-frequency W 'depends "
        "less than linearly on speed' (claim sec32_W_less_than_linear_in_v), which agrees.",
    )


def _claim_W_less_than_linear() -> Claim:
    ratio, expo = _w_low_gain_ratio()
    return Claim(
        "sec32_W_less_than_linear_in_v",
        "3.2",
        "Fig. 6",
        "Low frequency W(jw) depends less than linearly on speed v.",
        "exponent < 1",
        {"ratio_40_to_10": _r(ratio, 3), "exponent": _r(expo, 3)},
        "-",
        "log(ratio)/log(4) < 1",
        expo < 1.0,
        "text",
    )


def _claim_W_hf_gain() -> Claim:
    g = {f"{v:g}": _r(gain_at_infinity(W(v, 1.0)), 4) for v in pd.PAPER_SPEEDS}
    ref = _CAR.c_f * _CAR.l_f / _CAR.I
    return Claim(
        "fig6_W_high_freq_gain_speed_independent",
        "3.2",
        "Fig. 6, eq. (16)",
        "The high frequency gain [of W] is speed independent.",
        "W(inf) = mu c_f l_f / I",
        g,
        "1/s^2",
        f"W(inf) equal for all v within 1e-9 and equal to c_f l_f / I = {ref:.4f}",
        all(abs(x - ref) < 1e-4 for x in g.values()),
        "text",
    )


def _claim_V_CG_quadratic() -> Claim:
    g10, g40 = _dc(V_CG(10.0, 1.0)), _dc(V_CG(40.0, 1.0))
    expo = math.log(g40 / g10) / math.log(4.0)
    return Claim(
        "sec32_V_CG_low_freq_almost_quadratic",
        "3.2",
        "Fig. 5",
        "Low frequency V_CG(jw) varies with almost quadratic v^2.",
        2.0,
        {"V_CG0_ratio_40_to_10": _r(g40 / g10, 3), "mean_exponent_10_40": _r(expo, 3)},
        "-",
        "mean exponent log(V_CG0(40)/V_CG0(10))/log 4 within 10 % of 2",
        _rel_ok(2.0, expo, 0.10),
        "text",
        "Disagrees: with understeer V_CG(0) grows like v^1.27 over 10-40 m/s (16 x for v^2, "
        f"{g40 / g10:.1f} x in the model). Section 3.4 of the paper says the same: v^kappa "
        "with kappa < 2, and < 1 at very high speed (claim sec34_kappa).",
    )


def _claim_eq15() -> Claim:
    dss = (0.0, 2.0, 5.0, 10.0, 16.9)
    g0 = _dc(V_CG(40.0, 1.0))
    dev = max(abs(_dc(V_S(40.0, 1.0, d)) - g0) / g0 for d in dss)
    return Claim(
        "eq15_V_S0_equals_V_CG0",
        "3.2",
        "eq. (15)",
        "The steady state gain of V_S is solely determined by lateral acceleration at CG: "
        "V_S(0) = V_CG(0).",
        "V_S(0) = V_CG(0)",
        {"max_rel_deviation_dS_0_to_16.9": dev, "V_CG0_v40": _r(g0, 3)},
        "m/s^2/rad",
        "relative deviation < 1e-9 (v = 40, mu = 1)",
        dev < 1e-9,
        "equation",
    )


def _claim_eq16() -> Claim:
    dss = np.array([0.0, 2.0, 5.0, 10.0])
    out, dev = {}, 0.0
    for v in (10.0, 40.0):
        g = np.array([gain_at_infinity(V_S(v, 1.0, d)) for d in dss])
        ref = gain_at_infinity(V_CG(v, 1.0)) + dss * gain_at_infinity(W(v, 1.0))
        dev = max(dev, float(np.max(np.abs(g - ref) / ref)))
        out[f"v={v:g}"] = [_r(x, 3) for x in g]
    same_v = bool(np.allclose(out["v=10"], out["v=40"]))
    return Claim(
        "eq16_V_S_inf",
        "3.2",
        "eq. (16)",
        "The high frequency gain of V_S is velocity independent, but varies linearly with d_S: "
        "V_S(inf) = V_CG(inf) + d_S W(inf).",
        "V_CG(inf) + d_S W(inf)",
        {"V_S_inf_dS_0_2_5_10": out, "max_rel_dev": dev},
        "m/s^2/rad",
        "relative deviation < 1e-9 and equal at 10 and 40 m/s",
        dev < 1e-9 and same_v,
        "equation",
    )


def _claim_fig7_lag_vs_v() -> Claim:
    lags = [_lag_lead(V_S(v, 1.0, 2.0), 0.1, 1.0)[0] for v in pd.PAPER_SPEEDS]
    inc = bool(np.all(np.diff(lags) > 0))
    return Claim(
        "fig7_lag_increases_with_v",
        "3.2",
        "Fig. 7 (left)",
        "Phase lag in the range 0.1-1 Hz increases for increasing speed when using a "
        "look-down reference system with fixed d_S = 2 m.",
        "increasing",
        dict(zip([f"{v:g}" for v in pd.PAPER_SPEEDS], [_r(x, 2) for x in lags], strict=True)),
        "deg (max lag over 0.1-1 Hz, mu = 1)",
        "strictly increasing in v",
        inc,
        "read off figure",
    )


def _claim_fig7_dS_reverses() -> Claim:
    dss = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)
    ll = [_lag_lead(V_S(40.0, 1.0, d), 0.01, 10.0) for d in dss]
    lags = [x[0] for x in ll]
    dec = bool(np.all(np.diff(lags) < 0))
    return Claim(
        "fig7_dS_reverses_lag",
        "3.2",
        "Fig. 7 (right)",
        "Increasing d_S decreases phase lag and eventually provides phase lead even at high "
        "speeds (v = 40 m/s, mu = 1, d_S = 0..10 m).",
        "lag decreasing in d_S; lead at d_S = 10 m",
        {
            "max_lag_deg": dict(
                zip([f"{d:g}" for d in dss], [_r(x, 2) for x in lags], strict=True)
            ),
            "max_lead_dS10_deg": _r(ll[-1][1], 2),
        },
        "deg",
        "max lag decreasing in d_S, and at d_S = 10 m lag < 1 deg with lead > 10 deg",
        bool(dec and lags[-1] < 1.0 and ll[-1][1] > 10.0),
        "read off figure",
    )


# ---------------------------------------------------------------------- section 3.2, Fig. 8


def _claim_fig8_mu_gain() -> Claim:
    d0 = 100 * (1 - _dc(V_S(40.0, 0.5, 2.0)) / _dc(V_S(40.0, 1.0, 2.0)))
    omega = pd.default_omega(0.1, 2.0, 300)
    m1 = np.abs(np.squeeze(ct.frequency_response(V_S(40.0, 1.0, 2.0), omega).complex))
    m5 = np.abs(np.squeeze(ct.frequency_response(V_S(40.0, 0.5, 2.0), omega).complex))
    drop = 100 * (1 - m5 / m1)
    return Claim(
        "fig8_mu_gain_variation_40pct",
        "3.2",
        "Fig. 8",
        "Variation of mu introduces a 40 % variation in vehicle gain |V_S(jw)| (v = 40 m/s, "
        "d_S = 2 m).",
        40.0,
        {
            "drop_at_0Hz_pct": _r(d0, 2),
            "drop_range_0.1_2Hz_pct": [_r(drop.min(), 1), _r(drop.max(), 1)],
        },
        "%",
        "drop of V_S(0) from mu = 1 to 0.5 within +-5 percentage points of 40 %",
        abs(d0 - 40.0) <= 5.0,
        "text",
        "Over 0.1-2 Hz the drop varies (range given), because the natural mode also moves.",
    )


def _claim_fig8_crossover(req: pd.RequirementData) -> Claim:
    return Claim(
        "fig8_min_crossover_in_natural_mode",
        "3.2",
        "Fig. 8",
        "The minimum gain requirement leads to a minimum requirement for the cross-over "
        "frequency, colliding with the frequency of the natural mode of the vehicle dynamics.",
        [0.5, 2.0],
        {
            "f_c_min_hz_PM50": _r(req.f_c_min_hz, 4),
            "f_c_min_exact_kinematics_hz": _r(req.f_c_min_exact_hz, 4),
            "f_p_hz": _r(req.f_p_hz, 3),
            "f_z_V_S_hz": _r(req.f_z_hz, 3),
            "controller_phase_needed_at_f_c_deg": _r(
                float(np.interp(req.f_c_min_hz, req.f_hz, req.phase_pm0_deg))
                + req.phase_margin_deg,
                1,
            ),
        },
        "Hz, deg",
        "lowest crossover with 50 deg phase margin meeting bound (17) (v = 40, mu = 1, "
        "d_S = 2 m, 5 Hz actuator) inside the natural-mode band [0.45, 2.2] Hz",
        bool(0.45 <= req.f_c_min_hz <= 2.2),
        "text",
        "With the paper's H (19) the lowest crossover is sqrt(R / (2 sin(PM/2))) with "
        "R = 0.2 g / 0.15, independent of the plant. C(s) then needs the listed phase lead "
        "at crossover, which shows how demanding Fig. 8 is.",
    )


# ---------------------------------------------------------------------- section 3.3, Figs. 9-11


def _circle_fit(z: np.ndarray) -> tuple[float, float, float]:
    x, y = z.real, z.imag
    A = np.column_stack([x, y, np.ones_like(x)])
    sol, *_ = np.linalg.lstsq(A, x**2 + y**2, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    rho = math.sqrt(sol[2] + cx**2 + cy**2)
    res = float(np.max(np.abs(np.hypot(x - cx, y - cy) - rho)) / rho)
    return complex(cx, cy), rho, res


def _sagitta(z: np.ndarray) -> float:
    """Largest distance of the locus from its chord, relative to the chord length."""
    a, b = z[0], z[-1]
    d = b - a
    dist = np.abs(((z - a) * np.conj(d)).imag) / abs(d)
    return float(dist.max() / abs(d))


def _claim_fig9_poles_circle() -> Claim:
    loci = pd.pole_zero_loci_response("v", _V_GRID, 1.0)
    p = loci.poles[:, 1]
    c, rho, res = _circle_fit(p)
    sag = _sagitta(p)
    return Claim(
        "fig9_poles_circular_arcs",
        "3.3",
        "Fig. 9 (left)",
        "Poles follow circular arcs for speed variation (v = 10..40 m/s, mu = 1).",
        "circular arc",
        {
            "fit_centre": [_r(c.real, 3), _r(c.imag, 3)],
            "fit_radius": _r(rho, 3),
            "max_rel_residual": _r(res, 5),
            "sagitta_over_chord": _r(sag, 4),
        },
        "rad/s",
        "best-fit circle residual < 1 % of its radius and the locus visibly curved "
        "(sagitta > 1 % of chord)",
        bool(res < 0.01 and sag > 0.01),
        "read off figure",
        "From eq. (3) the exact pole locus is the ellipse (1 - gamma) Re^2 + Im^2 = mu "
        "(c_r l_r - c_f l_f)/I (gamma close to 1). Over 10-40 m/s it is nearly straight: the "
        "best circle (radius ~100 rad/s) fits, but the arc bulges less than 1 % of its chord, "
        "so it is not the visible arc the text describes. Shape claims are weak checks.",
    )


def _claim_fig9_zeros_parabola() -> Claim:
    loci = pd.pole_zero_loci_response("v", _V_GRID, 1.0)
    z = loci.zeros[:, 1]
    coef = np.polyfit(z.imag, z.real, 2)
    res = float(np.max(np.abs(np.polyval(coef, z.imag) - z.real)) / np.ptp(z.real))
    mod = np.abs(z)
    circ = float(np.ptp(mod) / mod.mean())
    return Claim(
        "fig9_zeros_parabolas",
        "3.3",
        "Fig. 9 (left)",
        "Zeros follow parabolas for speed variation (v = 10..40 m/s, mu = 1).",
        "parabola",
        {
            "parabola_fit_max_residual_rel_to_extent": _r(res, 5),
            "|z|_relative_spread": circ,
            "|z|_rad_s": _r(mod.mean(), 4),
        },
        "-, rad/s",
        "parabola Re = a Im^2 + b Im + c fits within 2 % of the locus' real extent",
        res < 0.02,
        "read off figure",
        "Exactly, the zeros of V_CG lie on the circle |s| = sqrt(mu c_r l / I) about the "
        "origin (|z| constant over v). The arc spans Im = 6.3..8.5 rad/s of a circle of radius "
        "8.64 rad/s, so a parabola fits it only to about 3 % of its extent.",
    )


def _claim_fig9_approach_axis() -> Claim:
    loci = pd.pole_zero_loci_response("v", _V_GRID, 1.0)
    pr, zr = loci.poles[:, 1].real, loci.zeros[:, 1].real
    Dp = np.array([pole_pair(v, 1.0)[1] for v in _V_GRID])
    Dz = np.array([zero_pair(V_CG(v, 1.0))[2] for v in _V_GRID])
    ok = bool(np.all(np.diff(pr) > 0) and np.all(np.diff(zr) > 0) and np.all(Dz < Dp))
    return Claim(
        "fig9_approach_imaginary_axis",
        "3.3",
        "Fig. 9 (left)",
        "For increasing speed, both the poles and the zeros approach the imaginary axis, "
        "with the zeros having less damping than the associated pole-pair.",
        "Re increasing to 0; D_z < D_p",
        {
            "Re_pole_v10_v40": [_r(pr[0], 3), _r(pr[-1], 3)],
            "Re_zero_v10_v40": [_r(zr[0], 3), _r(zr[-1], 3)],
            "max_Dz_over_Dp": _r(float(np.max(Dz / Dp)), 3),
        },
        "rad/s, -",
        "real parts strictly increasing in v and D_z < D_p for v = 10..40 m/s (mu = 1)",
        ok,
        "text",
    )


def _path_len(z: np.ndarray) -> float:
    return float(np.sum(np.abs(np.diff(z))))


def _claim_fig9_change_below_25() -> Claim:
    v1, v2 = np.linspace(10, 25, 31), np.linspace(25, 40, 31)
    a = pd.pole_zero_loci_response("v", v1, 1.0)
    b = pd.pole_zero_loci_response("v", v2, 1.0)
    rp = _path_len(a.poles[:, 1]) / _path_len(b.poles[:, 1])
    rz = _path_len(a.zeros[:, 1]) / _path_len(b.zeros[:, 1])
    return Claim(
        "fig9_change_mostly_below_25",
        "3.3",
        "Fig. 9 (left)",
        "The pole and zero locations change significantly from v = 10 m/s to v = 25 m/s, but "
        "vary less for increasing the speed further.",
        "path(10->25) > path(25->40)",
        {"pole_path_ratio": _r(rp, 3), "zero_path_ratio": _r(rz, 3)},
        "-",
        "locus length over 10-25 m/s at least 1.5 x that over 25-40 m/s, for poles and zeros",
        rp >= 1.5 and rz >= 1.5,
        "read off figure",
    )


def _claim_fig9_mu() -> Claim:
    loci = pd.pole_zero_loci_response("mu", _MU_GRID, 40.0)
    Dp = np.array([pole_pair(40.0, m)[1] for m in _MU_GRID])
    Dz = np.array([zero_pair(V_CG(40.0, m))[2] for m in _MU_GRID])
    ok = bool(
        np.all(np.diff(loci.poles[:, 1].real) < 0)
        and np.all(np.diff(loci.zeros[:, 1].real) < 0)
        and np.all(np.diff(Dp) > 0)
        and np.all(np.diff(Dz) > 0)
    )
    return Claim(
        "fig9_mu_lowers_damping",
        "3.3",
        "Fig. 9 (right)",
        "For decreasing mu (v = 40 m/s), poles and zeros further approach the imaginary axis "
        "... even lower damping of both the pole-pair and the zero-pair.",
        "monotone",
        {
            "D_p_mu0.5_1": [_r(Dp[0], 3), _r(Dp[-1], 3)],
            "D_z_mu0.5_1": [_r(Dz[0], 3), _r(Dz[-1], 3)],
        },
        "-",
        "real parts of poles and zeros and both dampings strictly increasing in mu",
        ok,
        "text",
    )


def _claim_damping_bound(
    cid: str,
    kind: str,
    v: float,
    mus: Sequence[float],
    bound: float,
    statement: str,
    note: str = "",
) -> Claim:
    if kind == "D_z":
        vals = [zero_pair(V_CG(v, m))[2] for m in mus]
    else:
        vals = [pole_pair(v, m)[1] for m in mus]
    worst = max(vals)
    return Claim(
        cid,
        "3.3",
        "Fig. 10",
        statement,
        f"< {bound:g}",
        {"max_over_mu": _r(worst, 4), "mu_range": [min(mus), max(mus)]},
        "-",
        f"max of {kind} over the mu range < {bound:g} at v = {v:g} m/s",
        worst < bound,
        "read off figure",
        note,
    )


def _claim_fig10_zeros_below_poles() -> Claim:
    r = max(zero_pair(V_CG(v, m))[2] / pole_pair(v, m)[1] for v in _V_GRID for m in _MU_GRID)
    return Claim(
        "fig10_Dz_much_less_than_Dp",
        "3.3",
        "Fig. 10",
        "The numerator damping is significantly smaller than denominator damping.",
        "D_z << D_p",
        {"max_Dz_over_Dp": _r(r, 3)},
        "-",
        "D_z / D_p < 0.8 for all v = 10..40 m/s, mu = 0.5..1",
        r < 0.8,
        "text",
    )


def _claim_fig10_Dp_trends() -> Claim:
    Dp = np.array([[pole_pair(v, m)[1] for v in _V_GRID] for m in _MU_GRID])
    ok = bool(np.all(np.diff(Dp, axis=1) < 0) and np.all(np.diff(Dp, axis=0) > 0))
    return Claim(
        "fig10_Dp_drops_with_v_and_mu",
        "3.3",
        "Fig. 10",
        "Damping of the poles drops steadily with speed; deteriorating road adhesion mu "
        "further decreases D_p for any speed.",
        "monotone",
        {"D_p_v10_mu1": _r(Dp[-1, 0], 3), "D_p_v40_mu0.5": _r(Dp[0, -1], 3)},
        "-",
        "D_p strictly decreasing in v and strictly increasing in mu on the grid",
        ok,
        "text",
    )


def _claim_yaw_rate_zero() -> Claim:
    z = {f"v={v:g}": ct.zeros(r_tf(v, 1.0)) for v in (10.0, 40.0)}
    ok = all(len(x) == 1 and abs(x[0].imag) < 1e-12 and x[0].real < 0 for x in z.values())
    return Claim(
        "yaw_rate_one_real_zero",
        "3.3",
        "eq. (4)",
        "The yaw rate transfer function (4) shares D(s) with (6), but has only one (real) zero.",
        "one real zero",
        {k: [_r(x.real, 4) for x in v] for k, v in z.items()},
        "rad/s",
        "exactly one zero, real and negative",
        ok,
        "text",
    )


def _claim_fig11_increasing(zd: pd.ZeroDampingData) -> Claim:
    dz = zd.D_z[0]
    return Claim(
        "fig11_Dz_increases_with_dS",
        "3.3",
        "Fig. 11",
        "Damping associated with the zeros of V_S(s) increases with look-ahead distance d_S "
        "(v = 40 m/s, good road).",
        "increasing",
        {"D_z_dS_0_10_30": [_r(dz[0], 3), _r(float(np.interp(10, zd.d_s, dz)), 3), _r(dz[-1], 3)]},
        "-",
        "strictly increasing over d_S = 0..30 m (mu = 1)",
        bool(np.all(np.diff(dz) > 0)),
        "text",
    )


def _claim_fig11_dramatic(zd: pd.ZeroDampingData) -> Claim:
    dz = zd.D_z[0]
    d = zd.d_s
    car_len = SensorGeometry().d_s + SensorGeometry().d_t
    d2 = 2 * car_len
    frac = float((np.interp(d2, d, dz) - dz[0]) / (dz[-1] - dz[0]))
    s1 = float((np.interp(d2, d, dz) - dz[0]) / d2)
    s2 = float((dz[-1] - np.interp(d2, d, dz)) / (d[-1] - d2))
    return Claim(
        "fig11_Dz_rise_mostly_below_2_car_lengths",
        "3.3",
        "Fig. 11",
        "The damping increase is dramatic for initial increases of d_S up to about twice the "
        "car length. For even larger d_S, the further damping increase is less significant.",
        "most of the rise below 2 car lengths",
        {
            "share_of_rise_0_30m_reached_at_2_car_lengths": _r(frac, 3),
            "mean_slope_below_per_m": _r(s1, 4),
            "mean_slope_above_per_m": _r(s2, 4),
        },
        "-, 1/m",
        f"> 50 % of the rise over 0-30 m reached at 2 x {car_len:.1f} m",
        frac > 0.5,
        "read off figure",
        f"Borderline: {100 * frac:.0f} % of the rise; the slope below 2 car lengths is "
        f"{s1 / s2:.1f} x the slope above. The model's D_z keeps growing like sqrt(d_S). Car "
        f"length {car_len:.1f} m = d_S + d_T of lanekeep's default geometry (the paper gives "
        "none); Fig. 11's d_S range is not in the text, 0-30 m is assumed.",
    )


def _claim_fig11_equal(zd: pd.ZeroDampingData) -> Claim:
    d1 = zd.d_s_equal[0]
    return Claim(
        "fig11_equal_damping_dS",
        "3.3",
        "Fig. 11",
        "Equal damping of poles and zeros is achieved in the above example of Fig. 11 "
        "(v = 40 m/s, mu = 1) for d_S ~ 15 m.",
        15.0,
        {"mu=1": _r(d1, 3), "mu=0.5": _r(zd.d_s_equal[1], 3)},
        "m",
        "within 10 % of 15 m (mu = 1)",
        _rel_ok(15.0, d1, 0.10),
        "read off figure",
        f"Model: {d1:.2f} m at mu = 1; on wet road (mu = 0.5) {zd.d_s_equal[1]:.2f} m.",
    )


# ---------------------------------------------------------------------- section 3.4


def _neutral_car() -> VehicleParams:
    return replace(_CAR, c_r=_CAR.c_f * _CAR.l_f / _CAR.l_r)


def _claim_eq20() -> Claim:
    car = _neutral_car()
    dev = max(abs(_dc(V_CG(v, m, car)) / (v**2 / car.l) - 1) for v in _V_GRID for m in (0.5, 1))
    return Claim(
        "eq20_neutral_steer_gain",
        "3.4",
        "eq. (20)",
        "For neutral steer (c_f l_f = c_r l_r), V_CG(0) = v^2 / l for any location d_S.",
        "v^2 / l",
        {"max_rel_deviation": dev},
        "-",
        "relative deviation < 1e-9 over v = 10..40, mu in {0.5, 1} (c_r = c_f l_f / l_r)",
        dev < 1e-9,
        "equation",
    )


def _claim_eq21() -> Claim:
    car = _neutral_car()
    v, mu = 40.0, 1.0
    poles = np.sort(ct.poles(V_CG(v, mu, car)).real)
    imag = float(np.max(np.abs(ct.poles(V_CG(v, mu, car)).imag)))
    ref = np.sort(
        [
            -mu * (car.c_f + car.c_r) / (car.M * v),
            -mu * (car.c_f * car.l_f**2 + car.c_r * car.l_r**2) / (car.I * v),
        ]
    )
    r_min = ct.minreal(r_tf(v, mu, car), verbose=False)
    r_poles = ct.poles(r_min)
    yaw = -mu * (car.c_f * car.l_f**2 + car.c_r * car.l_r**2) / (car.I * v)
    ok = bool(
        imag < 1e-9
        and np.allclose(poles, ref, rtol=1e-9)
        and len(r_poles) == 1
        and abs(r_poles[0].real - yaw) < 1e-6 * abs(yaw)
        and len(ct.zeros(r_min)) == 0
    )
    return Claim(
        "eq21_neutral_steer_modes",
        "3.4",
        "eq. (21)",
        "For neutral steer the poles are real, -mu (c_f + c_r)/(M v) and "
        "-mu (c_f l_f^2 + c_r l_r^2)/(I v); the lateral mode appears as a zero of the yaw rate "
        "transfer function (4), which reduces to first order.",
        [_r(x, 4) for x in ref],
        {
            "poles": [_r(x, 4) for x in poles],
            "poles_of_minimal_r": [_r(x.real, 4) for x in r_poles],
        },
        "rad/s",
        "poles real and equal to (21) within 1e-9; the minimal realisation of r(s) is first "
        "order with the yaw mode as its pole (the lateral-mode zero cancels)",
        ok,
        "equation",
        "Neutral-steer car: Table 1 with c_r = c_f l_f / l_r; v = 40, mu = 1.",
    )


def _claim_kappa() -> Claim:
    def kappa(v: float, mu: float) -> float:
        h = 1e-4 * v
        return (math.log(_dc(V_CG(v + h, mu))) - math.log(_dc(V_CG(v - h, mu)))) / (
            math.log(v + h) - math.log(v - h)
        )

    ks = {f"{v:g}": _r(kappa(v, 1.0), 3) for v in (10.0, 20.0, 30.0, 40.0)}
    v1 = {
        f"mu={m:g}": _r(brentq(lambda v, m=m: kappa(v, m) - 1.0, 5.0, 100.0), 2) for m in (1.0, 0.5)
    }
    ok = 1 < ks["10"] < 2 and 1 < ks["20"] < 2 and 0 < ks["40"] < 1
    return Claim(
        "sec34_kappa",
        "3.4",
        "eq. (13)",
        "Understeer gives a v^kappa dependency of V_CG(0) with 1 < kappa < 2 at moderate speed "
        "and even 0 < kappa < 1 at very high speeds.",
        "1 < kappa < 2 moderate, 0 < kappa < 1 very high",
        {"kappa_at_v": ks, "speed_where_kappa_is_1": v1},
        "-, m/s",
        "local exponent d ln V_CG(0)/d ln v in (1, 2) at 10 and 20 m/s and in (0, 1) at 40 m/s "
        "(mu = 1)",
        bool(ok),
        "text",
        f"'Very high' speed starts where kappa = 1: {v1['mu=1']} m/s at mu = 1, "
        f"{v1['mu=0.5']} m/s at mu = 0.5, i.e. inside the highway range.",
    )


def _claim_zeros_cf() -> Claim:
    dev = 0.0
    for d in (0.0, 1.96, 10.0):
        z0 = np.sort_complex(ct.zeros(V_S(40.0, 1.0, d)))
        for k in (0.5, 1.5):
            z1 = np.sort_complex(ct.zeros(V_S(40.0, 1.0, d, replace(_CAR, c_f=k * _CAR.c_f))))
            dev = max(dev, float(np.max(np.abs(z1 - z0) / np.abs(z0))))
    return Claim(
        "sec34_zeros_independent_of_cf",
        "3.4",
        "eq. (7)",
        "The zeros [of the lateral acceleration transfer functions] do not depend on front "
        "tire characteristics like stiffness c_f (modes of the car hinged at the front axle).",
        "independent of c_f",
        {"max_rel_change_cf_x0.5_x1.5": dev},
        "-",
        "zeros of V_S (d_S = 0, 1.96, 10 m; v = 40, mu = 1) change < 1e-8 relative when c_f "
        "is halved or increased by 50 %",
        dev < 1e-8,
        "text",
    )


def _claim_zeros_less_damped_small_dS() -> Claim:
    d = SensorGeometry().d_s
    out = {}
    ok = True
    for m in (0.5, 1.0):
        r = np.array([zero_pair(V_S(v, m, d))[2] / pole_pair(v, m)[1] for v in _V_GRID])
        bad = _V_GRID[r >= 1]
        out[f"mu={m:g}"] = {
            "Dz_over_Dp_v10_v40": [_r(r[0], 3), _r(r[-1], 3)],
            "speeds_with_Dz_ge_Dp": [float(x) for x in bad],
        }
        ok = ok and bad.size == 0
    return Claim(
        "sec34_small_dS_zeros_less_damped",
        "3.4",
        "eq. (7)",
        "Hence for small d_S, the zeros in (7) have less damping than the vehicle poles; most "
        "noticeable for higher speed.",
        "D_z < D_p",
        out,
        "-",
        f"D_z(V_S) < D_p at d_S = {d:g} m (front bumper) for all v = 10..40 m/s, mu in {{0.5, 1}}",
        bool(ok),
        "text",
        "At d_S = 0 (V_CG) it holds everywhere (claim fig10_Dz_much_less_than_Dp). At the "
        "front bumper it fails at the lowest speeds on dry road, where the zeros are better "
        "damped than the poles; at highway speed it holds ('most noticeable for higher "
        "speed').",
    )


# ---------------------------------------------------------------------- section 4


def _claim_sec4_Dz_VS() -> Claim:
    vals = {
        f"d_S={d:g}": {f"mu={m:g}": _r(zero_pair(V_S(40.0, m, d))[2], 4) for m in (0.5, 1)}
        for d in (0.0, 1.96, 2.0)
    }
    worst = vals["d_S=1.96"]["mu=1"]
    return Claim(
        "sec4_Dz_below_0p2_at_40",
        "4",
        "Fig. 10",
        "Recall that the zero-pair [of V_S(s) in (7), look-down, small d_S] has extremely poor "
        "damping for higher speed, e.g. less than 0.2 damping for v >= 40 m/s on any road "
        "surface.",
        "< 0.2",
        vals,
        "-",
        "D_z of V_S at the car's front bumper (d_S = 1.96 m), v = 40, < 0.2 for mu = 0.5 and 1",
        worst < 0.2,
        "read off figure",
        "The '< 0.2' is Fig. 10's value for V_CG (d_S = 0), which the model confirms "
        "(fig10_Dz_v40). At the bumper d_S = 1.96 m the zeros of V_S have D_z = "
        f"{worst:.3f} on dry road, so the bound holds for V_CG, not for V_S at the bumper. The "
        "extracted text shows an unreadable relation sign before 40 m/s.",
    )


def _claim_v10_lead() -> Claim:
    out = {
        f"mu={m:g}": dict(
            zip(
                ("max_lag", "max_lead"),
                [_r(x, 2) for x in _lag_lead(V_S(10.0, m, 2.0))],
                strict=True,
            )
        )
        for m in (0.5, 0.75, 1.0)
    }
    ok = all(x["max_lag"] < 1.0 and x["max_lead"] >= 20.0 for x in out.values())
    return Claim(
        "sec41_v10_small_dS_lead",
        "4.1",
        "Fig. 7",
        "At low speed, e.g. for v = 10 m/s, small look-ahead d_S already provides substantial "
        "phase lead for the full range of considered road adhesion 0.5 <= mu <= 1.",
        "substantial lead",
        out,
        "deg (0.01-10 Hz, d_S = 2 m)",
        "no lag (< 1 deg) and lead >= 20 deg for mu = 0.5, 0.75, 1",
        bool(ok),
        "text",
    )


def _claim_lag70() -> Claim:
    out = {
        f"d_S={d:g}": {f"mu={m:g}": _r(_lag_lead(V_S(40.0, m, d))[0], 2) for m in (0.5, 1)}
        for d in (1.96, 2.0)
    }
    c = out["d_S=2"]["mu=0.5"]
    return Claim(
        "sec41_lag_70deg_poor_road_40",
        "4.1",
        "Fig. 7",
        "For higher speeds, small d_S as present in look-down reference systems results in "
        "phase lag, e.g. up to 70 deg on poor road surface at v = 40 m/s.",
        70.0,
        out,
        "deg (max lag, 0.01-10 Hz)",
        "max lag at v = 40, mu = 0.5, d_S = 2 m within 10 % of 70 deg",
        _rel_ok(70.0, c, 0.10),
        "text",
        f"{c:.1f} deg at mu = 0.5; on dry road {out['d_S=2']['mu=1']:.1f} deg.",
    )


def _claim_dS0_phase_balance() -> Claim:
    out = {}
    ok = True
    for m in (1.0, 0.5):
        d0 = d_S0(40.0, m)
        omega = pd.default_omega(1e-4, 1e4, 8000)
        ph = np.radians(pd.unwrapped_phase_deg(ct.frequency_response(V_S(40.0, m, d0), omega)))
        lw = np.log(omega)
        integ = float(np.sum(0.5 * (ph[1:] + ph[:-1]) * np.diff(lw)))
        absint = float(np.sum(0.5 * (np.abs(ph[1:]) + np.abs(ph[:-1])) * np.diff(lw)))
        gains = (_dc(V_S(40.0, m, d0)), gain_at_infinity(V_S(40.0, m, d0)))
        out[f"mu={m:g}"] = {
            "d_S0_m": _r(d0, 3),
            "V_S0": _r(gains[0], 3),
            "V_Sinf": _r(gains[1], 3),
            "phase_integral_rel": _r(integ / absint, 5),
        }
        ok = ok and abs(integ) < 0.005 * absint and abs(gains[0] - gains[1]) < 1e-9 * gains[0]
    return Claim(
        "eq23_dS0_phase_balance",
        "4.1",
        "eq. (23)",
        "For d_S0 of (23), V_S(0) = V_S(inf) and hence the overall phase balance is equal to zero.",
        0.0,
        out,
        "-",
        "V_S(0) = V_S(inf) and the integral of the phase over ln w (1e-4..1e4 Hz) < 0.5 % of "
        "the integral of |phase| (Bode's gain-phase relation, V_S minimum phase)",
        bool(ok),
        "equation",
        "d_S0 is found from the state-space model (analysis.d_S0); the paper's printed (23) is "
        "garbled in the extracted text (tests compare with closed_form.d_S0).",
    )


def _claim_lead_above_dS0() -> Claim:
    out = {}
    for m in (1.0, 0.5):
        d0 = d_S0(40.0, m)
        out[f"mu={m:g}"] = {
            f"d_S0+{k:g}": _r(_lag_lead(V_S(40.0, m, d0 + k), 0.5, 2.0)[1], 2) for k in (1.0, 5.0)
        }
    ok = all(x > 0 for d in out.values() for x in d.values())
    return Claim(
        "sec41_lead_above_dS0",
        "4.1",
        "eq. (23)",
        "Phase lead is present in V_S(s) for sufficiently large d_S > d_S0 in the frequency "
        "range of the natural mode.",
        "lead > 0",
        out,
        "deg (max lead, 0.5-2 Hz, v = 40)",
        "max lead > 0 over 0.5-2 Hz for d_S = d_S0 + 1 m and + 5 m",
        bool(ok),
        "text",
    )


def _claim_case1_lead() -> Claim:
    leads = {f"mu={m:g}": _r(_lag_lead(V_S(40.0, m, 16.9))[1], 2) for m in (1.0, 0.5)}
    mn = min(leads.values())
    d50 = brentq(lambda d: _lag_lead(V_S(40.0, 1.0, d))[1] - 50.0, 8.0, 30.0, xtol=1e-4)
    return Claim(
        "sec41_case1_min_lead_50",
        "4.1",
        "Fig. 12 (left)",
        "Case I example: v = 40 m/s, d_S = 16.9 m (resulting in a minimum phase lead of "
        "50 deg), mu1 = 1 and mu2 = 0.5.",
        50.0,
        {"max_lead_of_V_S_deg": leads, "min_over_mu_deg": mn, "d_S_for_50deg_at_mu1_m": _r(d50, 3)},
        "deg, m",
        "min over mu in {1, 0.5} of the peak phase lead of V_S(jw) within 5 % of 50 deg",
        _rel_ok(50.0, mn, 0.05),
        "text",
        "'Minimum phase lead' read as the smaller (over mu) of the peak leads of V_S; the dry "
        "road sets it. No actuator.",
    )


def _claim_case1_stabilises() -> Claim:
    out = {}
    ok = True
    C = ct.tf([0.03], [1])
    s2 = ct.tf([1], [1, 0, 0])
    for m in (1.0, 0.5):
        row = {}
        for label, act in (
            ("ideal", None),
            ("10Hz", ActuatorParams(10.0)),
            ("5Hz", ActuatorParams(5.0)),
        ):
            L = (
                C * V_S(40.0, m, 16.9) * s2
                if act is None
                else C * A_tf(act) * V_S(40.0, m, 16.9) * s2
            )
            _, pm, _, _, wc, _ = ct.stability_margins(L)
            H = H_tf(
                C,
                40.0,
                m,
                geometry=SensorGeometry(d_s=16.9),
                actuator=act,
                ideal_actuator=act is None,
            )
            stable = bool(np.all(np.real(ct.poles(H)) < 0))
            row[label] = {
                "stable": stable,
                "phase_margin_deg": _r(pm, 2),
                "crossover_hz": _r(wc / (2 * math.pi), 3),
            }
            ok = ok and stable
        out[f"mu={m:g}"] = row
    return Claim(
        "sec41_case1_P_control_stabilises",
        "4.1",
        "Fig. 12 (left)",
        "Variation of road adhesion influences the low frequency gain of V_S and the range of "
        "phase lead such that simultaneous stabilization of 1/s^2 is possible, ... with "
        "P-control C(s) = 0.03 (v = 40 m/s, d_S = 16.9 m, mu = 1 and 0.5).",
        "stable for both mu",
        out,
        "deg, Hz",
        "closed loop delta = -0.03 dy_S (transfer.H_tf) stable for mu = 1 and 0.5, with ideal, "
        "10 Hz and 5 Hz actuators",
        bool(ok),
        "text",
    )


def _claim_case1_performance() -> Claim:
    out = {}
    b = REQUIREMENTS.bound17(40.0)
    omega = pd.default_omega(0.01, 10.0, 2000)
    C = ct.tf([0.03], [1])
    s2 = ct.tf([1], [1, 0, 0])
    worst = 0.0
    for m in (1.0, 0.5):
        H19 = 40.0**2 * ct.feedback(s2, C * V_S(40.0, m, 16.9))
        Hx = H_tf(C, 40.0, m, geometry=SensorGeometry(d_s=16.9), ideal_actuator=True)
        p = float(np.max(np.abs(np.squeeze(ct.frequency_response(H19, omega).complex))))
        x = float(np.max(np.abs(np.squeeze(ct.frequency_response(Hx, omega).complex))))
        step = ct.step_response(Hx, np.linspace(0.0, 30.0, 3001))
        peak = float(np.max(np.abs(step.outputs))) * REQUIREMENTS.rho_ref_max(40.0)
        out[f"mu={m:g}"] = {
            "max|H| eq19 / bound": _r(p / b, 3),
            "max|H| exact kinematics / bound": _r(x / b, 3),
            "peak_dy_S_curvature_step_m": _r(peak, 3),
        }
        worst = max(worst, p / b)
    return Claim(
        "sec41_case1_almost_meets_bound",
        "4.1",
        "Fig. 12 (left)",
        "For case I ... it turns out that the performance requirements are almost satisfied "
        "for most passenger cars.",
        "max|H| ~ bound (17)",
        out,
        "-",
        "max |H(jw)| of eq. (19) at most 1.25 x bound (17) for mu = 1 and 0.5 (C = 0.03, "
        "d_S = 16.9 m, v = 40 m/s, no actuator)",
        worst <= 1.25,
        "text",
        "Disagrees for the P-controller of the example: without integral action the static "
        "error alone is v^2/(C V_S(0)) times the curvature step, 2.3 x the bound on dry road; "
        "the peak displacement for a 0.2 g/v^2 curvature step (exact kinematics) is listed "
        "against the 0.15 m requirement. The paper's Case I asks for a PI-type C, which "
        "removes the static error; the text does not say which C 'almost' meets the "
        "requirements. The exact kinematics' H (zero at -v/d_S) is given as well.",
    )


def _claim_case2_dS0() -> Claim:
    d = {f"mu={m:g}": _r(d_S0(40.0, m), 3) for m in (1.0, 0.5, 0.75)}
    ok = _rel_ok(5.8, d["mu=0.5"], 0.05) or _rel_ok(5.8, d["mu=1"], 0.05)
    return Claim(
        "sec41_case2_dS_near_dS0",
        "4.1",
        "Fig. 12 (right), eq. (23)",
        "Case II: d_S is chosen similar to (23) such that V_S contributes no or little overall "
        "phase lag/lead ...; example d_S = 5.8 m (v = 40 m/s).",
        5.8,
        d,
        "m",
        "5.8 m within 5 % of d_S0(v = 40) for mu = 0.5 or mu = 1",
        bool(ok),
        "text",
        f"d_S0 depends on mu: {d['mu=0.5']} m at mu = 0.5 (matches 5.8 m) but {d['mu=1']} m "
        "at mu = 1. The paper's 5.8 m is the wet-road value.",
    )


def _claim_case2_little_phase() -> Claim:
    out = {
        f"mu={m:g}": dict(
            zip(
                ("max_lag", "max_lead"),
                [_r(x, 2) for x in _lag_lead(V_S(40.0, m, 5.8), 0.1, 2.0)],
                strict=True,
            )
        )
        for m in (0.5, 1.0)
    }
    worst = max(max(x.values()) for x in out.values())
    return Claim(
        "sec41_case2_VS_little_phase",
        "4.1",
        "Fig. 12 (right)",
        "With d_S similar to (23), V_S contributes no or little overall phase lag/lead and is "
        "approximately a P-type transfer function for 0.5 <= mu <= 1.",
        "little phase",
        out,
        "deg (0.1-2 Hz, v = 40, d_S = 5.8 m)",
        "|phase| < 20 deg over 0.1-2 Hz for mu = 0.5 and 1",
        worst < 20.0,
        "text",
        "The zero pair of V_S is still poorly damped at d_S = 5.8 m, so the phase swings "
        "around the natural mode even though the net balance is near zero; the paper notes "
        "the same ('corruption by the vehicle dynamics').",
    )


# ------------------------------------------------------------------------------ assembly


def _claim_builders(req: pd.RequirementData, zd: pd.ZeroDampingData) -> list[Callable[[], Claim]]:
    mus = tuple(_MU_GRID)
    return [
        _claim_actuator,
        _claim_natural_mode,
        _claim_fig4_feedthrough,
        _claim_fig4_initial_value,
        _claim_fig4_low_speed,
        _claim_fig4_high_speed,
        _claim_fig4_yaw_rate_degree,
        _claim_fig4_yaw_rate_steady_state,
        lambda: _claim_fig4_mu_linear("r"),
        lambda: _claim_fig4_mu_linear("ay_CG"),
        _claim_fig4_yaw_overshoots_more,
        _claim_cross_speed,
        _claim_fig5_lag,
        _claim_fig5_undershoot,
        _claim_fig5_mu_lowers_gain,
        lambda: _claim_mu_gain_drop(10.0, 10.0),
        lambda: _claim_mu_gain_drop(40.0, 40.0),
        _claim_W_low_freq_phase,
        _claim_W_linear_in_v,
        _claim_W_less_than_linear,
        _claim_W_hf_gain,
        _claim_V_CG_quadratic,
        _claim_eq15,
        _claim_eq16,
        _claim_fig7_lag_vs_v,
        _claim_fig7_dS_reverses,
        _claim_fig8_mu_gain,
        lambda: _claim_fig8_crossover(req),
        _claim_fig9_poles_circle,
        _claim_fig9_zeros_parabola,
        _claim_fig9_approach_axis,
        _claim_fig9_change_below_25,
        _claim_fig9_mu,
        lambda: _claim_damping_bound(
            "fig10_Dz_v20",
            "D_z",
            20.0,
            mus,
            0.35,
            "Damping D_z of the zeros decreases sharply with increasing speed to values as "
            "low as D_z < 0.35 for v = 20 m/s ... on any road surface mu.",
        ),
        lambda: _claim_damping_bound(
            "fig10_Dz_v40",
            "D_z",
            40.0,
            mus,
            0.2,
            "... and further to D_z < 0.2 for v = 40 m/s on any road surface mu.",
        ),
        lambda: _claim_damping_bound(
            "fig10_Dp_v40_mu1",
            "D_p",
            40.0,
            (1.0,),
            0.6,
            "Damping of the poles drops steadily with speed to D_p < 0.6 at v = 40 m/s.",
            "Read as dry road (mu = 1); lower mu gives lower D_p (fig10_Dp_v40_mu0.5).",
        ),
        lambda: _claim_damping_bound(
            "fig10_Dp_v40_mu0.5",
            "D_p",
            40.0,
            (0.5,),
            0.45,
            "Deteriorating road adhesion further decreases D_p, e.g. to D_p < 0.45 at "
            "v = 40 m/s on wet road mu = 0.5.",
            "The model's 0.4453 is only just below 0.45.",
        ),
        _claim_fig10_zeros_below_poles,
        _claim_fig10_Dp_trends,
        _claim_yaw_rate_zero,
        lambda: _claim_fig11_increasing(zd),
        lambda: _claim_fig11_dramatic(zd),
        lambda: _claim_fig11_equal(zd),
        _claim_eq20,
        _claim_eq21,
        _claim_kappa,
        _claim_zeros_cf,
        _claim_zeros_less_damped_small_dS,
        _claim_sec4_Dz_VS,
        _claim_v10_lead,
        _claim_lag70,
        _claim_dS0_phase_balance,
        _claim_lead_above_dS0,
        _claim_case1_lead,
        _claim_case1_stabilises,
        _claim_case1_performance,
        _claim_case2_dS0,
        _claim_case2_little_phase,
    ]


def compute_claims(
    requirement: pd.RequirementData | None = None, zero_damping: pd.ZeroDampingData | None = None
) -> list[Claim]:
    """All checked claims of sections 2-4, in paper order.

    Parameters
    ----------
    requirement, zero_damping : optional
        Fig. 8 and Fig. 11 data, if already computed (default: computed here).
    """
    req = requirement or pd.requirement_response()
    zd = zero_damping or pd.vs_zero_damping_response()
    claims = [build() for build in _claim_builders(req, zd)]
    ids = [c.id for c in claims]
    if len(set(ids)) != len(ids):
        raise RuntimeError(f"duplicate claim ids: {sorted({i for i in ids if ids.count(i) > 1})}")
    return claims


def claims_summary(claims: Sequence[Claim]) -> dict:
    """Counts of agreeing and disagreeing claims and the ids that disagree."""
    return {
        "n_claims": len(claims),
        "n_agree": int(sum(bool(c.agree) for c in claims)),
        "n_disagree": int(sum(not c.agree for c in claims)),
        "disagree": [c.id for c in claims if not c.agree],
    }


def _md_value(x: Any) -> str:
    import json

    s = json.dumps(_jsonable(x), ensure_ascii=False)
    return s.replace("|", "\\|")


def claims_markdown(
    claims: Sequence[Claim], figure_captions: Sequence[tuple[str, str]] = ()
) -> str:
    """Markdown report: summary, one table row per claim, notes, unchecked statements."""
    summ = claims_summary(claims)
    lines = [
        "# The paper's quantitative statements (sections 2-4) against the lanekeep model",
        "",
        "Model: single-track model of eq. (1) with Table 1 (lanekeep_env); responses from "
        "python-control. Most of the paper's numbers are read off its figures (source "
        "'read off figure'), so they are compared with a tolerance; bounds ('< 0.2') are "
        "compared strictly. Computed values are never adjusted: disagreements stay and are "
        "explained in the notes.",
        "",
        f"**{summ['n_agree']} of {summ['n_claims']} claims agree**; disagree: "
        + (", ".join(f"`{i}`" for i in summ["disagree"]) or "none")
        + ".",
        "",
        "| id | section | figure/eq. | paper says | paper value | computed | criterion | agree |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in claims:
        lines.append(
            f"| `{c.id}` | {c.section} | {c.figure} | {c.statement.replace('|', '/')} "
            f"({c.source}) | {_md_value(c.paper_value)} | {_md_value(c.computed_value)} "
            f"[{c.unit}] | {c.criterion} | {'yes' if c.agree else '**no**'} |"
        )
    lines += ["", "## Notes", ""]
    lines += [f"- `{c.id}`: {c.note}" for c in claims if c.note]
    lines += ["", "## Statements not checked", "", "| section | statement | why |", "|---|---|---|"]
    lines += [f"| {s} | {t} | {w} |" for s, t, w in NOT_CHECKED]
    if figure_captions:
        lines += ["", "## Figures", ""]
        lines += [f"- `{name}`: {cap}" for name, cap in figure_captions]
    return "\n".join(lines) + "\n"

"""Operating-point analysis of the car (section 3 of the paper): poles, zeros, damping,
gains at 0 and infinity, d_S0 and the phase of V_S.

Damping of a quadratic ``a s^2 + b s + c`` (a pole or zero pair) is D = b / (2 sqrt(a c)) and
its natural frequency omega = sqrt(c / a); this holds for complex and for real pairs
(D > 1 for a real pair) and is NaN when c/a < 0 (one root in the right half plane).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import control as ct
import numpy as np

from .params import SensorGeometry, VehicleParams, check_mu, check_v
from .serialize import jsonify
from .transfer import V_CG, V_S, D_poly

__all__ = [
    "PlantAnalysis",
    "analyse_plant",
    "d_S0",
    "gain_at_infinity",
    "phase_extremes_deg",
    "pole_pair",
    "quadratic_damping",
    "zero_pair",
]


def quadratic_damping(coeffs: np.ndarray) -> tuple[float, float]:
    """Natural frequency [rad/s] and damping of the quadratic ``a s^2 + b s + c``."""
    a, b, c = (float(x) for x in np.asarray(coeffs, dtype=float)[-3:])
    if a == 0.0 or c / a <= 0.0:
        return math.nan, math.nan
    return math.sqrt(c / a), b / (2.0 * math.sqrt(a * c))


def pole_pair(v: float, mu: float, vehicle: VehicleParams | None = None) -> tuple[float, float]:
    """(omega_p [rad/s], D_p) of D(s) = I M v^2 (s^2 + 2 D_p omega_p s + omega_p^2), eq. (22)."""
    return quadratic_damping(D_poly(v, mu, vehicle))


def _num2(tf: ct.TransferFunction) -> np.ndarray:
    num = np.atleast_1d(np.squeeze(tf.num[0][0]))
    return np.concatenate([np.zeros(max(0, 3 - len(num))), num])


def zero_pair(tf: ct.TransferFunction) -> tuple[np.ndarray, float, float]:
    """Zeros, natural frequency [rad/s] and damping D_z of a second-order numerator."""
    num = _num2(tf)
    omega, damping = quadratic_damping(num)
    return np.roots(np.trim_zeros(num, "f")), omega, damping


def gain_at_infinity(tf: ct.TransferFunction) -> float:
    """lim_{s -> inf} of a biproper transfer function (ratio of leading coefficients)."""
    num = np.trim_zeros(np.atleast_1d(np.squeeze(tf.num[0][0])), "f")
    den = np.trim_zeros(np.atleast_1d(np.squeeze(tf.den[0][0])), "f")
    if len(num) < len(den):
        return 0.0
    if len(num) > len(den):
        return math.inf
    return float(num[0] / den[0])


def d_S0(v: float, mu: float, vehicle: VehicleParams | None = None) -> float:
    """The look-ahead d_S [m] at which V_S(0) = V_S(inf), eq. (23).

    Found from the state-space model: V_S(0) does not depend on d_S (eq. 15) and V_S(inf)
    is affine in d_S (eq. 16), so two evaluations of V_S(inf) give the exact root.
    """
    p = vehicle or VehicleParams()
    g0 = float(np.real(ct.dcgain(V_S(v, mu, 0.0, p))))
    inf0 = gain_at_infinity(V_S(v, mu, 0.0, p))
    inf1 = gain_at_infinity(V_S(v, mu, 1.0, p))
    return (g0 - inf0) / (inf1 - inf0)


def phase_extremes_deg(
    tf: ct.TransferFunction, f_lo_hz: float = 0.1, f_hi_hz: float = 2.0, n: int = 400
) -> tuple[float, float]:
    """(max lag, max lead) [deg] of the unwrapped phase of ``tf`` over [f_lo, f_hi] Hz.

    The lag is reported as a positive number (0 if the phase never goes negative).
    """
    omega = 2.0 * np.pi * np.logspace(np.log10(f_lo_hz), np.log10(f_hi_hz), n)
    resp = ct.frequency_response(tf, omega)
    phase = np.degrees(np.unwrap(np.angle(np.squeeze(resp.complex))))
    return max(0.0, -float(phase.min())), max(0.0, float(phase.max()))


@dataclass(frozen=True)
class PlantAnalysis:
    """Operating-point analysis of the car (all frequencies in rad/s)."""

    v: float
    mu: float
    d_s: float
    poles: list[complex]
    omega_p: float
    D_p: float
    zeros_V_CG: list[complex]
    omega_z_V_CG: float
    D_z_V_CG: float
    zeros_V_S: list[complex]
    omega_z_V_S: float
    D_z_V_S: float
    V_CG_0: float
    V_CG_inf: float
    V_S_0: float
    V_S_inf: float
    d_S0: float
    max_phase_lag_V_S_deg: float
    max_phase_lead_V_S_deg: float

    def to_json(self) -> dict:
        """JSON-ready dict; complex numbers become ``[re, im]``, NaN becomes ``None``."""
        return jsonify(asdict(self))


def analyse_plant(
    v: float, mu: float, d_s: float = 1.96, vehicle: VehicleParams | None = None
) -> PlantAnalysis:
    """Poles, zeros, damping, gains, d_S0 and V_S phase extremes (0.1-2 Hz) at (v, mu, d_S)."""
    v, mu = check_v(v), check_mu(mu)
    d_s = SensorGeometry(d_s=d_s).d_s
    p = vehicle or VehicleParams()
    vcg, vs = V_CG(v, mu, p), V_S(v, mu, d_s, p)
    omega_p, D_p = pole_pair(v, mu, p)
    z_cg, wz_cg, dz_cg = zero_pair(vcg)
    z_s, wz_s, dz_s = zero_pair(vs)
    lag, lead = phase_extremes_deg(vs)
    poles = np.roots(D_poly(v, mu, p))
    return PlantAnalysis(
        v=v,
        mu=mu,
        d_s=d_s,
        poles=[complex(x) for x in sorted(poles, key=lambda z: (z.real, z.imag))],
        omega_p=omega_p,
        D_p=D_p,
        zeros_V_CG=[complex(x) for x in z_cg],
        omega_z_V_CG=wz_cg,
        D_z_V_CG=dz_cg,
        zeros_V_S=[complex(x) for x in z_s],
        omega_z_V_S=wz_s,
        D_z_V_S=dz_s,
        V_CG_0=float(np.real(ct.dcgain(vcg))),
        V_CG_inf=gain_at_infinity(vcg),
        V_S_0=float(np.real(ct.dcgain(vs))),
        V_S_inf=gain_at_infinity(vs),
        d_S0=d_S0(v, mu, p),
        max_phase_lag_V_S_deg=lag,
        max_phase_lead_V_S_deg=lead,
    )

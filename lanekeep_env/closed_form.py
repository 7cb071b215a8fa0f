"""Closed forms of the paper's transfer-function coefficients, eqs. (2)-(7), (13)-(16),
(20)-(21), (23).

These are written out independently of :mod:`lanekeep_env.plant` so that tests can check
the state-space model against them; lanekeep's analyses use the state-space model.
Polynomials are numpy coefficient arrays, highest power first, all over D(s) of eq. (3).
"""

from __future__ import annotations

import numpy as np

from .params import VehicleParams

__all__ = [
    "V_CG_0",
    "V_S_0",
    "D_poly",
    "V_CG_inf",
    "V_CG_num",
    "V_S_inf",
    "V_S_num",
    "W_num",
    "beta_num",
    "d_S0",
    "neutral_steer_poles",
    "r_num",
]


def D_poly(v: float, mu: float, p: VehicleParams) -> np.ndarray:
    """Denominator D(s), eq. (3)."""
    return np.array(
        [
            p.I * p.M * v**2,
            mu * v * (p.I * (p.c_f + p.c_r) + p.M * (p.c_f * p.l_f**2 + p.c_r * p.l_r**2)),
            mu * p.M * v**2 * (p.c_r * p.l_r - p.c_f * p.l_f) + mu**2 * p.c_f * p.c_r * p.l**2,
        ]
    )


def beta_num(v: float, mu: float, p: VehicleParams) -> np.ndarray:
    """Numerator of beta/delta_f, eq. (2)."""
    return np.array(
        [mu * p.c_f * p.I * v, mu * p.c_f * (mu * p.c_r * p.l_r * p.l - p.l_f * p.M * v**2)]
    )


def r_num(v: float, mu: float, p: VehicleParams) -> np.ndarray:
    """Numerator of r/delta_f, eq. (4)."""
    return np.array([mu * p.c_f * p.l_f * p.M * v**2, mu**2 * p.c_f * p.c_r * p.l * v])


def W_num(v: float, mu: float, p: VehicleParams) -> np.ndarray:
    """Numerator of W(s) = psi_ddot/delta_f = s r/delta_f, eq. (5)."""
    return np.append(r_num(v, mu, p), 0.0)


def V_CG_num(v: float, mu: float, p: VehicleParams) -> np.ndarray:
    """Numerator of V_CG(s) = ddot y_CG/delta_f, eq. (6)."""
    k = mu**2 * p.c_f * p.c_r * p.l
    return np.array([mu * p.c_f * v**2 * p.I, k * p.l_r * v, k * v**2])


def V_S_num(v: float, mu: float, d_s: float, p: VehicleParams) -> np.ndarray:
    """Numerator of V_S(s) = ddot y_S/delta_f, eq. (7)."""
    k = mu**2 * p.c_f * p.c_r * p.l
    return np.array(
        [mu * p.c_f * v**2 * (p.M * p.l_f * d_s + p.I), k * v * (d_s + p.l_r), k * v**2]
    )


def V_S_0(v: float, mu: float, p: VehicleParams) -> float:
    """V_S(0) = V_CG(0), eqs. (13), (15)."""
    return (
        mu
        * p.c_f
        * p.c_r
        * p.l
        * v**2
        / (p.M * v**2 * (p.c_r * p.l_r - p.c_f * p.l_f) + mu * p.c_f * p.c_r * p.l**2)
    )


V_CG_0 = V_S_0


def V_CG_inf(mu: float, p: VehicleParams) -> float:
    """V_CG(infinity) = mu c_f / M, eq. (14)."""
    return mu * p.c_f / p.M


def V_S_inf(mu: float, d_s: float, p: VehicleParams) -> float:
    """V_S(infinity) = mu c_f (1/M + d_S l_f / I), eq. (16)."""
    return mu * p.c_f * (1.0 / p.M + d_s * p.l_f / p.I)


def d_S0(v: float, mu: float, p: VehicleParams) -> float:
    """Look-ahead at which V_S(0) = V_S(infinity), eq. (23)."""
    num = p.M * v**2 * (p.c_f + p.c_r) * p.l_f - mu * p.c_f * p.c_r * p.l**2
    den = p.l_f * (p.M * v**2 * (p.c_r * p.l_r - p.c_f * p.l_f) + mu * p.c_f * p.c_r * p.l**2)
    return (p.I / p.M) * num / den


def neutral_steer_poles(v: float, mu: float, p: VehicleParams) -> np.ndarray:
    """Poles of D(s) for a neutral-steer car (c_f l_f = c_r l_r), eq. (21)."""
    return np.array(
        [-mu * (p.c_f + p.c_r) / (p.M * v), -mu * (p.c_f * p.l_f**2 + p.c_r * p.l_r**2) / (p.I * v)]
    )

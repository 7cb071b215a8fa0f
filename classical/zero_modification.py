"""Modification of the system zeros (section 4.3, eq. 30).

The virtual lateral acceleration of eq. (30),

.. math:: V_v(s) = \\frac{V_S(s)}{T_S s + 1} - K_T \\frac{V_T(s)}{T_T s + 1},
          \\qquad T_S > T_T,

is realised on displacement scale by the virtual measurement
Delta y_v = Delta y_S/(T_S s + 1) - K_T Delta y_T/(T_T s + 1) (the kinematics 1/s^2 are
common to both sensors). K_T(v) is scheduled over speed so that the zero pair of V_v lies
close to the pole pair of D(s) (eq. 3) for all mu in [0.5, 1]: criterion (stated here,
the paper gives none) -- minimise over K_T in (0, 1) the largest, over mu in {0.5, 0.75, 1},
relative distance |z - p| / |p| between the complex zero pair of V_v nearest the pole
pair and the pole pair. Then V_v is close to a first-order lag with DC gain
(1 - K_T) V_S(0), so its controller needs only the L(50) lead (section 4.3).
"""

from __future__ import annotations

from collections.abc import Sequence

import control as ct
import numpy as np
from scipy.optimize import minimize_scalar

from lanekeep_env.params import SensorGeometry, VehicleParams, check_positive
from lanekeep_env.transfer import V_S, V_T, D_poly

__all__ = ["V_v", "optimal_K_T", "zero_pole_mismatch", "zeromod_lti"]


def _check_time_constants(T_S: float, T_T: float) -> tuple[float, float]:
    T_S = check_positive("T_S", T_S)
    T_T = check_positive("T_T", T_T)
    if T_S <= T_T:
        raise ValueError(f"T_S must be > T_T (eq. 30), got T_S={T_S!r} <= T_T={T_T!r}")
    return T_S, T_T


def _check_K_T(K_T: float) -> float:
    K_T = float(K_T)
    if not np.isfinite(K_T) or not 0.0 <= K_T < 1.0:
        raise ValueError(f"K_T must lie in [0, 1) (DC gain (1 - K_T) V_S(0) > 0), got {K_T!r}")
    return K_T


def V_v(
    v: float,
    mu: float,
    K_T: float,
    T_S: float,
    T_T: float,
    geometry: SensorGeometry | None = None,
    vehicle: VehicleParams | None = None,
) -> ct.TransferFunction:
    """The virtual lateral acceleration transfer function of eq. (30), per delta_f."""
    g = geometry or SensorGeometry()
    T_S, T_T = _check_time_constants(T_S, T_T)
    K_T = _check_K_T(K_T)
    vs = V_S(v, mu, g.d_s, vehicle)
    vt = V_T(v, mu, g.d_t, vehicle)
    # V_S and V_T share the denominator D(s) (eq. 3): combine over one common denominator
    # D(s) (T_S s + 1)(T_T s + 1) so that no spurious pole-zero pair appears.
    den = np.asarray(vs.den[0][0], dtype=float)
    if not np.allclose(den, np.asarray(vt.den[0][0], dtype=float), rtol=1e-12, atol=0.0):
        raise RuntimeError("V_v: V_S and V_T denominators differ")  # pragma: no cover
    num = np.polysub(
        np.polymul(vs.num[0][0], [T_T, 1.0]), K_T * np.polymul(vt.num[0][0], [T_S, 1.0])
    )
    return ct.tf(num, np.polymul(den, np.polymul([T_S, 1.0], [T_T, 1.0])))


def zero_pole_mismatch(
    v: float,
    K_T: float,
    T_S: float,
    T_T: float,
    mus: Sequence[float] = (0.5, 0.75, 1.0),
    geometry: SensorGeometry | None = None,
    vehicle: VehicleParams | None = None,
) -> float:
    """Largest relative distance |z - p|/|p| of V_v's zeros to D(s)'s poles over ``mus``."""
    worst = 0.0
    for mu in mus:
        sys = V_v(v, mu, K_T, T_S, T_T, geometry, vehicle)
        zeros = np.asarray(ct.zeros(sys))
        poles = np.roots(D_poly(v, mu, vehicle))
        for p in poles:
            worst = max(worst, float(np.min(np.abs(zeros - p)) / abs(p)))
    return worst


def optimal_K_T(
    v: float,
    T_S: float,
    T_T: float,
    mus: Sequence[float] = (0.5, 0.75, 1.0),
    geometry: SensorGeometry | None = None,
    vehicle: VehicleParams | None = None,
) -> tuple[float, float]:
    """K_T(v) of the module's criterion and the mismatch it achieves (bounded Brent)."""
    res = minimize_scalar(
        lambda k: zero_pole_mismatch(v, k, T_S, T_T, mus, geometry, vehicle),
        bounds=(0.0, 0.95),
        method="bounded",
        options={"xatol": 1e-5},
    )
    return float(res.x), float(res.fun)


def zeromod_lti(C0: ct.LTI, K_T: float, T_S: float, T_T: float) -> ct.StateSpace:
    """delta = -C0(s) (dy_S/(T_S s + 1) - K_T dy_T/(T_T s + 1)); inputs dy_S, dy_T."""
    T_S, T_T = _check_time_constants(T_S, T_T)
    K_T = _check_K_T(K_T)
    row = ct.combine_tf([[ct.tf(1, [T_S, 1]), ct.tf(-K_T, [T_T, 1])]])
    sys = -ct.ss(C0) * ct.ss(row)
    sys = ct.minreal(sys, verbose=False)
    return ct.ss(sys.A, sys.B, sys.C, sys.D, inputs=["dy_S", "dy_T"], outputs=["delta"])

"""Transfer functions of the car, derived from the state-space model of :mod:`.plant`.

Names follow the paper: V_CG (eq. 6), W (eq. 5), V_S (eq. 7), V_T (the tail-sensor analogue),
D(s) (eq. 3), A(s) (eq. 8) and the closed loop H(s) (eqs. 12, 19). Inputs are the front
wheel angle delta_f [rad] unless stated; accelerations are in [m/s^2].
"""

from __future__ import annotations

import control as ct
import numpy as np

from .params import ActuatorParams, SensorGeometry, VehicleParams
from .plant import actuator_ss, lateral_plant_ss, single_track_ss

__all__ = [
    "V_CG",
    "V_S",
    "V_T",
    "A_tf",
    "D_poly",
    "H_tf",
    "W",
    "beta_tf",
    "r_tf",
]


def _tf(v, mu, output, vehicle, geometry) -> ct.TransferFunction:
    sys = single_track_ss(v, mu, vehicle, geometry)
    tf = ct.ss2tf(sys[output, "delta_f"])
    tf.name = output
    return tf


def V_CG(v: float, mu: float, vehicle: VehicleParams | None = None) -> ct.TransferFunction:
    """Lateral acceleration at the CG per front wheel angle, ddot y_CG/delta_f, eq. (6)."""
    return _tf(v, mu, "ay_CG", vehicle, None)


def V_S(
    v: float, mu: float, d_s: float = 1.96, vehicle: VehicleParams | None = None
) -> ct.TransferFunction:
    """Lateral acceleration at S (d_S [m] ahead of the CG) per delta_f, eq. (7)."""
    return _tf(v, mu, "ay_S", vehicle, SensorGeometry(d_s=d_s))


def V_T(
    v: float, mu: float, d_t: float = 2.84, vehicle: VehicleParams | None = None
) -> ct.TransferFunction:
    """Lateral acceleration at the tail sensor T (d_T [m] behind the CG) per delta_f."""
    return _tf(v, mu, "ay_T", vehicle, SensorGeometry(d_t=d_t))


def W(v: float, mu: float, vehicle: VehicleParams | None = None) -> ct.TransferFunction:
    """Yaw acceleration per delta_f, W(s) = s r(s)/delta_f(s), eq. (5)."""
    return _tf(v, mu, "psi_ddot", vehicle, None)


def beta_tf(v: float, mu: float, vehicle: VehicleParams | None = None) -> ct.TransferFunction:
    """Side-slip angle per delta_f, eq. (2)."""
    return _tf(v, mu, "beta", vehicle, None)


def r_tf(v: float, mu: float, vehicle: VehicleParams | None = None) -> ct.TransferFunction:
    """Yaw rate per delta_f, eq. (4)."""
    return _tf(v, mu, "r", vehicle, None)


def D_poly(v: float, mu: float, vehicle: VehicleParams | None = None) -> np.ndarray:
    """Characteristic polynomial D(s) of eq. (3), scaled as in the paper (leading I M v^2).

    Computed from the eigenvalues of the state matrix of eq. (1).
    """
    p = vehicle or VehicleParams()
    A = single_track_ss(v, mu, p).A
    return p.I * p.M * float(v) ** 2 * np.real(np.poly(A))


def A_tf(actuator: ActuatorParams | None = None) -> ct.TransferFunction:
    """Actuator A(s), eq. (8), from delta (command) to delta_f."""
    return ct.ss2tf(actuator_ss(actuator))


def H_tf(
    C: ct.LTI,
    v: float,
    mu: float,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    actuator: ActuatorParams | None = None,
    *,
    ideal_actuator: bool = False,
) -> ct.StateSpace:
    """Closed loop from road curvature to displacement at S, eqs. (12), (19).

    The controller closes ``delta = -C(s) Delta y_S`` (C > 0 stabilises). With the exact
    error kinematics of :func:`.plant.lateral_plant_ss` (rho_ref is the curvature at the
    CG's position, Delta y_S = Delta y_CG + d_S Delta psi) this is

    .. math::
        H(s) = \\frac{\\Delta y_S}{\\rho_{ref}}
             = -\\frac{v^2 + d_S v s}{s^2 + C(s) A(s) V_S(s)}.

    The paper's eq. (19) writes v^2 in the numerator: it models the reference acceleration
    at S as v^2 rho_ref (Fig. 3) and so drops the zero at s = -v/d_S, which lies above the
    loop's crossover for look-down sensing. The minus sign: a left bend (rho_ref > 0) leaves
    the car right of the lane; the paper writes |H|. Returned as a state space with input
    ``rho_ref`` and output ``dy_S``.
    """
    P = lateral_plant_ss(v, mu, vehicle, geometry, actuator, ideal_actuator=ideal_actuator)
    neg = -ct.ss(C)  # delta = -C(s) dy_S
    K = ct.ss(neg.A, neg.B, neg.C, neg.D, inputs=["dy_S"], outputs=["delta"], name="C")
    cl = ct.interconnect(
        [P, K],
        inplist=["rho_ref"],
        outlist=["dy_S"],
        inputs=["rho_ref"],
        outputs=["dy_S"],
        name="H",
        check_unused=False,
    )
    return cl

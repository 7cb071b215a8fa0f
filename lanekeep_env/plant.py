"""The continuous linear plant: single-track model (eq. 1), actuator (eq. 8) and lateral
kinematics in error coordinates (eq. 9), as python-control ``StateSpace`` objects with
named signals.

This is the one source of the physics in lanekeep: the transfer functions, the
Gymnasium environment, the classical designs and the audits all derive from
:func:`single_track_ss` and :func:`lateral_plant_ss`.

Sign conventions
----------------
- beta (side-slip), r (yaw rate) and the steering angles are positive to the left
  (counter-clockwise seen from above); a positive delta_f produces a positive r.
- rho_ref > 0 is a left-hand bend. Delta psi = psi - psi_ref and Delta y are positive when
  the car is left of / rotated left of the lane centre line, so on a left bend an
  unsteered car drifts to negative Delta y. A stabilising displacement feedback is
  ``delta = -C(s) Delta y_S`` with C > 0.
"""

from __future__ import annotations

import control as ct
import numpy as np

from .params import (
    ActuatorParams,
    SensorGeometry,
    VehicleParams,
    check_mu,
    check_v,
)

__all__ = [
    "ACTUATOR_STATES",
    "PLANT_INPUTS",
    "PLANT_OUTPUTS",
    "PLANT_STATES",
    "SINGLE_TRACK_OUTPUTS",
    "actuator_matrices",
    "actuator_ss",
    "lateral_plant_matrices",
    "lateral_plant_ss",
    "single_track_matrices",
    "single_track_ss",
]

#: Outputs of :func:`single_track_ss` (input ``delta_f``).
SINGLE_TRACK_OUTPUTS = ("beta", "r", "psi_ddot", "ay_CG", "ay_S", "ay_T")
#: States of the actuator: front wheel angle and its first two derivatives.
ACTUATOR_STATES = ("delta_f", "delta_f_dot", "delta_f_ddot")
#: States of :func:`lateral_plant_ss` (with an actuator).
PLANT_STATES = ("beta", "r", "dpsi", "dy_CG", *ACTUATOR_STATES)
#: Inputs of :func:`lateral_plant_ss`: commanded steering angle [rad], road curvature [1/m].
PLANT_INPUTS = ("delta", "rho_ref")
#: Outputs of :func:`lateral_plant_ss`.
PLANT_OUTPUTS = (
    "dy_S",  # lateral displacement at the front sensor S [m]
    "dy_T",  # lateral displacement at the tail sensor T [m]
    "dy_CG",  # lateral displacement at the CG [m]
    "dpsi",  # heading error psi - psi_ref [rad]
    "r",  # yaw rate [rad/s]
    "beta",  # side-slip angle at the CG [rad]
    "ay_S",  # lateral acceleration at S, ddot y_S (absolute, not relative to the road) [m/s^2]
    "ay_CG",  # lateral acceleration at the CG [m/s^2]
    "ay_T",  # lateral acceleration at T [m/s^2]
    "delta_f",  # front wheel steering angle, actuator output [rad]
)


def single_track_matrices(
    v: float, mu: float, vehicle: VehicleParams | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """State and input matrices of the single-track model, eq. (1).

    .. math::
        \\frac{d}{dt}\\begin{bmatrix}\\beta\\\\ r\\end{bmatrix} =
        \\begin{bmatrix}
          -\\frac{\\mu(c_f+c_r)}{M v} & -1 + \\frac{\\mu(c_r l_r - c_f l_f)}{M v^2} \\\\
          \\frac{\\mu(c_r l_r - c_f l_f)}{I} & -\\frac{\\mu(c_f l_f^2 + c_r l_r^2)}{I v}
        \\end{bmatrix}
        \\begin{bmatrix}\\beta\\\\ r\\end{bmatrix}
        + \\begin{bmatrix}\\frac{\\mu c_f}{M v}\\\\ \\frac{\\mu c_f l_f}{I}\\end{bmatrix}\\delta_f

    Parameters
    ----------
    v : float
        Speed [m/s], > 0.
    mu : float
        Road adhesion in [0.05, 1] (params.MU_RANGE).
    vehicle : VehicleParams, optional
        Car parameters; Table 1 by default.

    Returns
    -------
    A : ndarray (2, 2)
    B : ndarray (2, 1)
    """
    p = vehicle or VehicleParams()
    v, mu = check_v(v), check_mu(mu)
    M, I, lf, lr, cf, cr = p.M, p.I, p.l_f, p.l_r, p.c_f, p.c_r
    A = np.array(
        [
            [-mu * (cf + cr) / (M * v), -1.0 + mu * (cr * lr - cf * lf) / (M * v**2)],  # eq. (1)
            [mu * (cr * lr - cf * lf) / I, -mu * (cf * lf**2 + cr * lr**2) / (I * v)],
        ]
    )
    B = np.array([[mu * cf / (M * v)], [mu * cf * lf / I]])
    return A, B


def _acceleration_rows(
    A: np.ndarray, B: np.ndarray, v: float, d: float
) -> tuple[np.ndarray, np.ndarray]:
    """Output row (C, D) of the lateral acceleration at a point ``d`` ahead of the CG.

    ddot y_CG = v (beta_dot + r) (eq. 6) and ddot y_d = ddot y_CG + d psi_ddot (eq. 7),
    with psi_ddot = r_dot.
    """
    C = v * (A[0] + np.array([0.0, 1.0])) + d * A[1]
    D = v * B[0] + d * B[1]
    return C, D


def _single_track_outputs(
    A: np.ndarray, B: np.ndarray, v: float, g: SensorGeometry
) -> tuple[np.ndarray, np.ndarray]:
    """Output matrices (C, D) of :data:`SINGLE_TRACK_OUTPUTS` over ``beta, r``."""
    C = np.zeros((6, 2))
    D = np.zeros((6, 1))
    C[0, 0] = C[1, 1] = 1.0  # beta, r
    C[2], D[2, 0] = A[1], B[1, 0]  # psi_ddot = r_dot
    for i, d in ((3, 0.0), (4, g.d_s), (5, -g.d_t)):  # ay_CG (eq. 6), ay_S (eq. 7), ay_T
        C[i], D[i] = _acceleration_rows(A, B, v, d)
    return C, D


def single_track_ss(
    v: float,
    mu: float,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
) -> ct.StateSpace:
    """The single-track model of eq. (1) with its acceleration outputs, input ``delta_f``.

    States ``beta`` [rad], ``r`` [rad/s]. Outputs (see :data:`SINGLE_TRACK_OUTPUTS`):
    ``beta``, ``r``, ``psi_ddot`` = r_dot [rad/s^2], ``ay_CG`` = ddot y_CG, ``ay_S`` =
    ddot y_CG + d_S psi_ddot, ``ay_T`` = ddot y_CG - d_T psi_ddot [m/s^2]. The transfer
    functions from ``delta_f`` to these outputs are eqs. (2), (4), (5), (6), (7) and V_T.
    """
    A, B = single_track_matrices(v, mu, vehicle)
    C, D = _single_track_outputs(A, B, float(v), geometry or SensorGeometry())
    return ct.ss(
        A,
        B,
        C,
        D,
        states=["beta", "r"],
        inputs=["delta_f"],
        outputs=list(SINGLE_TRACK_OUTPUTS),
        name="single_track",
    )


def actuator_matrices(actuator: ActuatorParams | None = None) -> tuple[np.ndarray, ...]:
    """``(A, B, C)`` of the steering actuator of eq. (8) (:func:`actuator_ss`)."""
    a = actuator or ActuatorParams()
    w = a.omega_a
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-(w**3), -2.0 * w**2, -2.0 * w]])
    B = np.array([[0.0], [0.0], [w**3]])
    C = np.array([[1.0, 0.0, 0.0]])
    return A, B, C


def actuator_ss(actuator: ActuatorParams | None = None) -> ct.StateSpace:
    """Steering actuator A(s), eq. (8): third-order Butterworth, unit DC gain.

    .. math:: A(s) = \\frac{\\omega_a^3}{s^3 + 2\\omega_a s^2 + 2\\omega_a^2 s + \\omega_a^3}

    The -3 dB point is exactly ``actuator.bandwidth_hz``. States are the front wheel angle
    and its derivatives (``delta_f``, ``delta_f_dot``, ``delta_f_ddot``); input ``delta``
    (commanded angle [rad]), output ``delta_f`` [rad].
    """
    A, B, C = actuator_matrices(actuator)
    return ct.ss(
        A,
        B,
        C,
        [[0.0]],
        states=list(ACTUATOR_STATES),
        inputs=["delta"],
        outputs=["delta_f"],
        name="actuator",
    )


def lateral_plant_matrices(
    v: float,
    mu: float,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    actuator: ActuatorParams | None = None,
    *,
    ideal_actuator: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C, D)`` of :func:`lateral_plant_ss` as plain arrays (same arguments, same
    states, inputs and outputs): the env's discretization builds from these, without the
    cost of a named ``StateSpace`` (about 0.4 ms, 15 times the matrix exponential)."""
    g = geometry or SensorGeometry()
    Ac, Bc = single_track_matrices(v, mu, vehicle)
    v = float(v)
    Cc, Dc = _single_track_outputs(Ac, Bc, v, g)

    # Vehicle + kinematics, input delta_f and rho_ref: states beta, r, dpsi, dy_CG.
    Av = np.zeros((4, 4))
    Av[:2, :2] = Ac
    Av[2, 1] = 1.0  # dpsi_dot = r - v rho_ref
    Av[3, 0] = v  # dy_CG_dot = v (beta + dpsi)
    Av[3, 2] = v
    Bv_delta = np.zeros((4, 1))
    Bv_delta[:2] = Bc
    Bv_rho = np.array([[0.0], [0.0], [-v], [0.0]])

    out = {name: i for i, name in enumerate(SINGLE_TRACK_OUTPUTS)}
    Cv = np.zeros((len(PLANT_OUTPUTS), 4))
    Dv = np.zeros((len(PLANT_OUTPUTS), 1))  # feedthrough from delta_f
    idx = {name: i for i, name in enumerate(PLANT_OUTPUTS)}
    Cv[idx["dy_S"], [2, 3]] = [g.d_s, 1.0]
    Cv[idx["dy_T"], [2, 3]] = [-g.d_t, 1.0]
    Cv[idx["dy_CG"], 3] = 1.0
    Cv[idx["dpsi"], 2] = 1.0
    Cv[idx["r"], 1] = 1.0
    Cv[idx["beta"], 0] = 1.0
    for name in ("ay_S", "ay_CG", "ay_T"):
        Cv[idx[name], :2] = Cc[out[name]]
        Dv[idx[name]] = Dc[out[name]]
    Dv[idx["delta_f"]] = 1.0

    if ideal_actuator:
        return Av, np.hstack([Bv_delta, Bv_rho]), Cv, np.hstack([Dv, np.zeros_like(Dv)])
    Aa, Ba, Ca = actuator_matrices(actuator)
    A = np.zeros((7, 7))
    A[:4, :4], A[:4, 4:], A[4:, 4:] = Av, Bv_delta @ Ca, Aa
    B = np.zeros((7, 2))
    B[:4, 1:], B[4:, :1] = Bv_rho, Ba
    C = np.zeros((len(PLANT_OUTPUTS), 7))
    C[:, :4], C[:, 4:] = Cv, Dv @ Ca
    D = np.zeros((len(PLANT_OUTPUTS), 2))
    return A, B, C, D


def lateral_plant_ss(
    v: float,
    mu: float,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    actuator: ActuatorParams | None = None,
    *,
    ideal_actuator: bool = False,
) -> ct.StateSpace:
    """The whole continuous plant: actuator, single-track model and lane kinematics.

    Kinematics in error coordinates (section 2, eq. 9), exact for the linear model:

    .. math::
        \\Delta\\dot y_{CG} = v(\\beta + \\Delta\\psi), \\qquad
        \\Delta\\dot\\psi = r - v\\rho_{ref}, \\qquad
        \\Delta y_S = \\Delta y_{CG} + d_S \\Delta\\psi, \\qquad
        \\Delta y_T = \\Delta y_{CG} - d_T \\Delta\\psi,

    so that :math:`\\Delta\\ddot y_S = \\ddot y_S - v^2 \\rho_{ref} - d_S v \\dot\\rho_{ref}` at
    constant v: the curvature is the road's beside the CG, not at S (eq. 9 holds while
    the curvature is constant; :func:`lanekeep_env.transfer.H_tf`, ``v^2 + d_S v s``).

    Parameters
    ----------
    v, mu : float
        Speed [m/s] > 0 and adhesion in (0, 1].
    vehicle, geometry, actuator : optional
        Parameters; defaults are Table 1, d_S = 1.96 m, d_T = 2.84 m, a 10 Hz actuator.
    ideal_actuator : bool
        If True, leave the actuator out (delta_f = delta); the states are then only
        ``beta, r, dpsi, dy_CG`` and ``delta_f`` is a feedthrough output.

    Returns
    -------
    StateSpace
        States :data:`PLANT_STATES` (or the first four), inputs :data:`PLANT_INPUTS`
        (``delta`` [rad], ``rho_ref`` [1/m]), outputs :data:`PLANT_OUTPUTS`.
    """
    A, B, C, D = lateral_plant_matrices(
        v, mu, vehicle, geometry, actuator, ideal_actuator=ideal_actuator
    )
    states = list(PLANT_STATES[:4]) if ideal_actuator else list(PLANT_STATES)
    return ct.ss(
        A,
        B,
        C,
        D,
        states=states,
        inputs=list(PLANT_INPUTS),
        outputs=list(PLANT_OUTPUTS),
        name="lateral_plant",
    )

"""Virtual look-ahead (section 4.2, eqs. 24-29): a look-down car (sensor S at the front
bumper) measures the heading error and controls the displacement a virtual distance d_v
ahead of the CG,

.. math:: \\Delta y_v = \\Delta y_{CG} + d_v \\Delta\\psi  \\qquad (27),

so that Delta ddot y_v = Delta ddot y_CG + d_v Delta ddot psi (24) has the phase lead of a
long look-ahead (Case I) without a look-ahead sensor. The heading error comes from

- Method I (eq. 25): the yaw-rate gyro, speed and curvature preview,
  Delta psi_dot = r - v rho_ref. Integrating it would leave an unobservable, undamped
  integration constant in closed loop, so it is passed through 1/(s + omega_h): the
  estimate is Delta psi high-passed at omega_h, i.e. a frequency-dependent virtual
  look-ahead d_v(s) = (d_v - d_S) s/(s + omega_h) on top of the sensor's d_S (eq. 27 allows
  d_v(s)); at cross-over (omega >> omega_h) it acts as the full d_v.
- Method II (eq. 26): a tail sensor T, Delta psi = (Delta y_S - Delta y_T)/(d_S + d_T),
  Delta y_CG = (d_T Delta y_S + d_S Delta y_T)/(d_S + d_T); the controller (28) is split
  into C_S, C_T by eq. (29).
- Method III: both, in a Kalman filter for the kinematic model Delta psi_dot = u + w
  (u = r - v rho_ref, gyro noise w) with measurement z = Delta psi of Method II plus noise.
  Its steady-state gain K_f (ct.lqe) gives the complementary filter
  Delta psi_hat = (u + K_f z)/(s + K_f): the tail-sensor heading below K_f [rad/s], the
  gyro above. It needs no vehicle parameters, so it is exact for every mu.

The displacement controller is delta = -k(v) C_0(s) Delta y_v with C_0 a PIDmTn with m = 0,
n = 1: C_0 = (1 + 1/(T_I s)) / (T_f s + 1), and k(v) scheduled by
:mod:`classical.schedule`.
"""

from __future__ import annotations

import control as ct
import numpy as np

from lanekeep_env.params import SensorGeometry, check_positive

__all__ = [
    "heading_kalman_gain",
    "method1_lti",
    "method2_lti",
    "method3_lti",
    "tail_sensor_split",
]


def _check_geometry(geometry: SensorGeometry) -> SensorGeometry:
    if geometry.d_s + geometry.d_t <= 0.0:
        raise ValueError(f"geometry: d_s + d_t must be > 0 m, got {geometry.d_s} + {geometry.d_t}")
    return geometry


def tail_sensor_split(
    C_CG: ct.LTI, C_psi: ct.LTI, d_s: float, d_t: float
) -> tuple[ct.TransferFunction, ct.TransferFunction]:
    """C_S, C_T of eq. (29) from C_CG, C_psi of eq. (28).

    .. math:: C_S = \\frac{d_T C_{CG} + C_\\psi}{d_S + d_T}, \\qquad
              C_T = \\frac{d_S C_{CG} - C_\\psi}{d_S + d_T}

    so that C_S Delta y_S + C_T Delta y_T = C_CG Delta y_CG + C_psi Delta psi with
    Delta y_S = Delta y_CG + d_S Delta psi, Delta y_T = Delta y_CG - d_T Delta psi.
    """
    _check_geometry(SensorGeometry(d_s=d_s, d_t=d_t))
    s = float(d_s) + float(d_t)
    C_CG, C_psi = ct.tf(C_CG), ct.tf(C_psi)
    return (float(d_t) * C_CG + C_psi) / s, (float(d_s) * C_CG - C_psi) / s


def _named(sys: ct.LTI, inputs: list[str]) -> ct.StateSpace:
    s = ct.ss(sys)
    s = ct.minreal(s, verbose=False) if s.nstates else s
    return ct.ss(s.A, s.B, s.C, s.D, inputs=inputs, outputs=["delta"])


def method2_lti(C0: ct.LTI, d_v: float, geometry: SensorGeometry) -> ct.StateSpace:
    """Method II: delta = -C0 (Delta y_CG + d_v Delta psi) = C_S dy_S + C_T dy_T, eq. (29).

    Inputs ``dy_S``, ``dy_T``; ``C0`` [rad/m] is positive (delta = -C0 Delta y_v).
    """
    g = _check_geometry(geometry)
    C_S, C_T = tail_sensor_split(-ct.tf(C0), -float(d_v) * ct.tf(C0), g.d_s, g.d_t)
    return _named(ct.combine_tf([[C_S, C_T]]), ["dy_S", "dy_T"])


def method1_lti(
    C0: ct.LTI, d_v: float, v: float, omega_h: float, geometry: SensorGeometry
) -> ct.StateSpace:
    """Method I: delta = -C0 (dy_S + (d_v - d_S) (r - v rho_ref)/(s + omega_h)), eq. (25).

    Inputs ``dy_S``, ``r``, ``rho_ref``; ``omega_h`` [rad/s] is the heading high-pass corner.
    """
    v = check_positive("v", v)
    omega_h = check_positive("omega_h", omega_h)
    dd = float(d_v) - geometry.d_s
    F = ct.tf([dd], [1.0, omega_h])
    row = ct.combine_tf([[ct.tf([1.0], [1.0], 0), F, -v * F]])
    return _named(-ct.ss(C0) * ct.ss(row), ["dy_S", "r", "rho_ref"])


def heading_kalman_gain(gyro_psd: float, heading_psd: float) -> float:
    """Steady-state Kalman gain K_f [rad/s] of Delta psi_dot = u + w, z = Delta psi + n.

    Parameters
    ----------
    gyro_psd : float
        Intensity of the yaw-rate (gyro) noise w [(rad/s)^2 / (rad/s)] = [rad^2/s].
    heading_psd : float
        Intensity of the tail-sensor heading noise n [rad^2 s].

    Uses ``ct.lqe``; the scalar closed form is K_f = sqrt(gyro_psd / heading_psd).
    """
    q = check_positive("gyro_psd", gyro_psd)
    r = check_positive("heading_psd", heading_psd)
    K, _, _ = ct.lqe(np.zeros((1, 1)), np.eye(1), np.eye(1), [[q]], [[r]])
    return float(np.squeeze(K))


def method3_lti(
    C0: ct.LTI,
    d_v: float,
    v: float,
    k_f: float,
    geometry: SensorGeometry,
    y_v_ref: float = 0.0,
) -> ct.StateSpace:
    """Method III: Delta y_v = Delta y_CG + d_v Delta psi_hat with the Kalman estimate
    Delta psi_hat = (r - v rho_ref + K_f (dy_S - dy_T)/(d_S + d_T)) / (s + K_f);
    delta = -C0 (Delta y_v - y_v_ref rho_ref).

    Inputs ``dy_S``, ``dy_T``, ``r``, ``rho_ref``. ``y_v_ref`` [m per 1/m] is the reference
    virtual displacement per unit curvature (the steady cornering's, see
    :func:`classical.designs.curvature_feedforward`; 0: regulate Delta y_v to 0).
    """
    g = _check_geometry(geometry)
    v = check_positive("v", v)
    k_f = check_positive("k_f", k_f)
    ds, dt, d_v = g.d_s, g.d_t, float(d_v)
    base = ds + dt
    # estimator: x_dot = -K_f x + [K_f/base, -K_f/base, 1, -v] y ; dpsi_hat = x
    est = ct.ss([[-k_f]], [[k_f / base, -k_f / base, 1.0, -v]], [[1.0]], np.zeros((1, 4)))
    cg = ct.ss(
        np.zeros((0, 0)),
        np.zeros((0, 4)),
        np.zeros((1, 0)),
        [[dt / base, ds / base, 0.0, -float(y_v_ref)]],
    )
    yv = cg + d_v * est
    return _named(-ct.ss(C0) * yv, ["dy_S", "dy_T", "r", "rho_ref"])


def add_feedforward(K: ct.StateSpace, F: ct.LTI) -> ct.StateSpace:
    """``K`` with the transfer ``F`` (rho_ref -> delta [rad m]) added on its ``rho_ref``
    input: delta = K y + F rho_ref (parallel connection; the loop is unchanged)."""
    inputs = list(K.input_labels)
    if "rho_ref" not in inputs:
        raise ValueError(f"K: needs a 'rho_ref' input for a curvature feedforward, has {inputs}")
    j = inputs.index("rho_ref")
    Fs = ct.ss(F)
    B = np.zeros((Fs.nstates, len(inputs)))
    B[:, [j]] = Fs.B
    D = np.zeros((1, len(inputs)))
    D[:, [j]] = Fs.D
    Kt = ct.ss(K) + ct.ss(Fs.A, B, Fs.C, D)
    return ct.ss(Kt.A, Kt.B, Kt.C, Kt.D, inputs=inputs, outputs=["delta"])

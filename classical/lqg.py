"""LQG steering with integral action: LQR on the plant model plus a Kalman filter on the
chosen sensors, re-designed at each speed (speed scheduling by re-solving the Riccati
equations at the measured v).

Design model: :func:`lanekeep_env.plant.lateral_plant_ss` at (v, mu_design, actuator_hz
design) -- seven states beta, r, dpsi, dy_CG, delta_f, delta_f_dot, delta_f_ddot -- with
an integrator xi_dot = dy_S appended for zero steady-state displacement (section 2.3).

- LQR (``ct.lqr``) on the eight states with cost
  int (q_y dy_S^2 + q_i xi^2 + q_psi (v dpsi)^2 + delta^2 / r_u) dt.
- Kalman filter (``ct.lqe``) on the seven plant states, measurements ``dy_S``, ``dy_T``,
  ``r`` with white noise of standard intensities sigma_y^2, sigma_y^2, sigma_r^2; process
  noise enters through delta (intensity sigma_d^2) and through rho_ref (sigma_rho^2,
  unmeasured part of the curvature). The measured curvature preview ``rho_ref`` drives the
  filter as a known input.

The controller is u = -K_x x_hat - K_i xi with
x_hat_dot = A x_hat + B u + B_rho rho_ref + L (y - C x_hat).
Inputs ``dy_S``, ``dy_T``, ``r``, ``rho_ref``; output ``delta``. Robustness to mu and to
the actuator is not guaranteed by LQG: it is checked on the grid (tests and the design
summary).
"""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np

from lanekeep_env.params import ActuatorParams, SensorGeometry, check_mu, check_positive
from lanekeep_env.plant import lateral_plant_ss

__all__ = ["LQGWeights", "lqg_lti"]

_MEAS = ("dy_S", "dy_T", "r")


@dataclass(frozen=True)
class LQGWeights:
    """Weights and noise intensities of the LQG design (all > 0).

    Attributes
    ----------
    q_y : float
        Weight on dy_S^2 [1/m^2].
    q_i : float
        Weight on the integral xi^2 of dy_S [1/(m^2 s^2)].
    q_psi : float
        Weight on (v dpsi)^2 [s^2/m^2].
    r_u : float
        Inverse weight on delta^2 [rad^2].
    sigma_y : float
        Displacement sensor noise intensity sqrt [m sqrt(s)].
    sigma_r : float
        Yaw-rate gyro noise intensity sqrt [rad/s sqrt(s)].
    sigma_d : float
        Process noise at the steering command [rad sqrt(s)].
    sigma_rho : float
        Unmeasured curvature process noise [1/m sqrt(s)].
    mu_design : float
        Adhesion of the design model (mid of 0.5..1).
    actuator_hz : float
        Actuator bandwidth of the design model [Hz] (worst case 5).
    """

    q_y: float = 1.0
    q_i: float = 0.1
    q_psi: float = 0.5
    r_u: float = 0.05
    sigma_y: float = 0.01
    sigma_r: float = 0.002
    sigma_d: float = 0.01
    sigma_rho: float = 1e-3
    mu_design: float = 0.75
    actuator_hz: float = 5.0

    def __post_init__(self) -> None:
        for name in ("q_y", "q_i", "q_psi", "r_u", "sigma_y", "sigma_r", "sigma_d", "sigma_rho",
                     "actuator_hz"):  # fmt: skip
            check_positive(name, getattr(self, name))
        check_mu(self.mu_design)


def lqg_lti(
    v: float, weights: LQGWeights | None = None, geometry: SensorGeometry | None = None
) -> ct.StateSpace:
    """The LQG controller at speed ``v`` [m/s] (see the module docstring)."""
    w = weights or LQGWeights()
    v = check_positive("v", v)
    P = lateral_plant_ss(v, w.mu_design, geometry=geometry,
                         actuator=ActuatorParams(w.actuator_hz))  # fmt: skip
    A = P.A
    Bd = P.B[:, [0]]
    Br = P.B[:, [1]]
    out = list(P.output_labels)
    Cy = P.C[[out.index(s) for s in _MEAS]]
    c_s = P.C[[out.index("dy_S")]]
    c_psi = P.C[[out.index("dpsi")]]
    n = A.shape[0]
    # augmented plant for LQR: [x; xi], xi_dot = dy_S
    Aa = np.block([[A, np.zeros((n, 1))], [c_s, np.zeros((1, 1))]])
    Ba = np.vstack([Bd, [[0.0]]])
    Q = np.zeros((n + 1, n + 1))
    Q[:n, :n] = w.q_y * c_s.T @ c_s + w.q_psi * v**2 * c_psi.T @ c_psi
    Q[n, n] = w.q_i
    K, _, _ = ct.lqr(Aa, Ba, Q, [[1.0 / w.r_u]])
    Kx, Ki = K[:, :n], K[:, n:]
    G = np.hstack([Bd, Br])
    Qn = np.diag([w.sigma_d**2, w.sigma_rho**2])
    Rn = np.diag([w.sigma_y**2, w.sigma_y**2, w.sigma_r**2])
    L, _, _ = ct.lqe(A, G, Cy, Qn, Rn)
    # controller states [x_hat; xi], inputs [dy_S, dy_T, r, rho_ref]
    Ac = np.block([[A - Bd @ Kx - L @ Cy, -Bd @ Ki], [np.zeros((1, n)), np.zeros((1, 1))]])
    Bc = np.block([[L, Br], [np.array([[1.0, 0.0, 0.0, 0.0]])]])
    Cc = -np.hstack([Kx, Ki])
    Dc = np.zeros((1, 4))
    return ct.ss(Ac, Bc, Cc, Dc, inputs=[*_MEAS, "rho_ref"], outputs=["delta"])

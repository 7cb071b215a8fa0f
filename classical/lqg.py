"""LQG steering with integral action and curvature feedforward: LQR on the plant model
plus a Kalman filter on the chosen sensors, re-designed at each speed (speed scheduling by
re-solving the Riccati equations at the measured v), and a reference input from the
curvature preview.

Design model: :func:`lanekeep_env.plant.lateral_plant_ss` at (v, mu_design, actuator_hz
design) -- seven states beta, r, dpsi, dy_CG, delta_f, delta_f_dot, delta_f_ddot -- with
an integrator xi_dot = dy_S appended for zero steady-state displacement (section 2.3).

- LQR (``ct.lqr``) on the eight states with cost
  int (q_y dy_S^2 + q_i xi^2 + q_psi (v dpsi)^2 + delta^2 / r_u) dt.
- Kalman filter (``ct.lqe``) on the seven plant states, measurements ``dy_S``, ``dy_T``,
  ``r`` with white noise of standard intensities sigma_y^2, sigma_y^2, sigma_r^2; process
  noise enters through delta (intensity sigma_d^2) and through rho_ref (sigma_rho^2,
  unmeasured part of the curvature). The measured curvature preview ``rho_ref`` and the
  total command ``delta`` drive the filter as known inputs.
- Curvature feedforward (reference input, "N_x / N_u" servo structure): the steady
  cornering of the design model on a curve of constant curvature rho with dy_S = 0,

  .. math:: 0 = A x_{ss} + B_\\delta \\delta_{ss} + B_\\rho \\rho, \\qquad C_S x_{ss} = 0,

  gives x_ss = N_x rho and delta_ss = N_u rho (:func:`steady_state_feedforward`;
  N_u = l + M v^2 (c_r l_r - c_f l_f) / (mu c_f c_r l), the steady-state steering per
  unit curvature, eqs. (3), (4) at s = 0). The control law regulates the deviation from
  that steady state:

  .. math:: \\delta = N_u \\rho - K_x (\\hat x - N_x \\rho) - K_i \\xi .

  On the design model the curvature step then leaves only the transient, and the
  integrator removes the residual steady-state error of a mismatched mu.

Inputs ``dy_S``, ``dy_T``, ``r``, ``rho_ref``; output ``delta``. LQG guarantees no margins
against mu and the actuator; the weights are therefore scheduled on v by a stated
criterion (see :data:`LQG_SCHEDULE`) and checked on the audit grid.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import control as ct
import numpy as np

from lanekeep_env.params import ActuatorParams, SensorGeometry, check_mu, check_positive
from lanekeep_env.plant import lateral_plant_ss
from lanekeep_env.signals import signal

__all__ = [
    "LQG_SCHEDULE",
    "LQGWeights",
    "lqg_lti",
    "scheduled_weights",
    "steady_state_feedforward",
]

#: The Kalman filter's measurements (a design choice, with the intensities sigma_y, sigma_y,
#: sigma_r): signals of the table :mod:`lanekeep_env.signals`, each the plant output
#: ``Signal.source``.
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
        Adhesion of the design model.
    actuator_hz : float
        Actuator bandwidth of the design model [Hz].
    feedforward : bool
        Use the curvature feedforward N_u, N_x (else delta = -K_x x_hat - K_i xi).
    ff_tau : float
        Time constant [s] of the critically damped low pass 1/(ff_tau s + 1)^2 through which
        the feedforward sees the curvature (rho_f), so that the closed loop from ddot y_ref
        to ddot y_S keeps its bandwidth below 5 Hz (section 2.3); 0: unfiltered.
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
    feedforward: bool = True
    ff_tau: float = 0.0

    def __post_init__(self) -> None:
        if not self.ff_tau >= 0.0:
            raise ValueError(f"ff_tau must be >= 0 s, got {self.ff_tau!r}")
        for name in (
            "q_y",
            "q_i",
            "q_psi",
            "r_u",
            "sigma_y",
            "sigma_r",
            "sigma_d",
            "sigma_rho",
            "actuator_hz",
        ):
            check_positive(name, getattr(self, name))
        check_mu(self.mu_design)


#: Weight schedule over speed [m/s] -> (r_u, q_i, q_psi, q_y, actuator_hz, mu_design); the other
#: weights are the :class:`LQGWeights` defaults. Criterion: at each speed, the candidate
#: minimising the worst-case ratio ||H||_inf / bound (17) over mu in {0.5, 0.75, 1} and actuators
#: {5, 10} Hz subject to closed-loop stability, PM >= 35 deg and |GM| >= 6.5 dB at all those
#: points, on the continuous loop (the requirement's PM,
#: ``lanekeep_env.requirements.REQUIREMENTS``, and its GM + 0.5 dB; a stored search, not re-run).
#: Sampled as it runs the PM is lower: worst 32.3 deg, and the audit's ``phase_margin`` verdict
#: fails at 4 of its 84 default points (mu 0.5, 5 Hz, v >= 25). Candidates: r_u in {0.003, 0.01,
#: 0.03, 0.1}, q_i in {0.1, 1}, q_psi in {0.1, 0.5}, actuator_hz in {5, 7}, mu_design in {0.5,
#: 0.6, 0.75} with q_y = 1; then at v >= 30 m/s (where the bound was not met) a finer set r_u in
#: {0.006, 0.01, 0.015}, q_i in {1, 3, 10}, q_y in {1, 3}, actuator_hz in {7, 8.5}, mu_design in
#: {0.55, 0.6}, q_psi = 0.1. Worst ratios found: 0.55, 0.52, 0.70, 0.79, 0.82, 0.97, 1.07 at v =
#: 10 ... 40 (bound not met at 40 m/s by 7 %).
LQG_SCHEDULE: dict[float, tuple[float, float, float, float, float, float]] = {
    10.0: (0.1, 0.1, 0.5, 1.0, 7.0, 0.6),
    15.0: (0.1, 0.1, 0.1, 1.0, 7.0, 0.6),
    20.0: (0.03, 1.0, 0.1, 1.0, 7.0, 0.6),
    25.0: (0.03, 1.0, 0.1, 1.0, 7.0, 0.6),
    30.0: (0.01, 3.0, 0.1, 3.0, 7.0, 0.6),
    35.0: (0.01, 1.0, 0.1, 3.0, 7.0, 0.6),
    40.0: (0.006, 3.0, 0.1, 3.0, 7.0, 0.6),
}


def scheduled_weights(v: float, base: LQGWeights | None = None) -> LQGWeights:
    """The weights of :data:`LQG_SCHEDULE` at speed ``v`` [m/s].

    Between table speeds, r_u, q_i, q_psi, q_y are interpolated linearly in log,
    actuator_hz and mu_design linearly; beyond the ends the end values are held.
    """
    v = check_positive("v", v)
    base = base or LQGWeights()
    if not LQG_SCHEDULE:
        return base
    vs = np.array(sorted(LQG_SCHEDULE))
    tab = np.array([LQG_SCHEDULE[x] for x in vs])
    r_u, q_i, q_psi, q_y = (float(np.exp(np.interp(v, vs, np.log(tab[:, j])))) for j in range(4))
    fa, mu = (float(np.interp(v, vs, tab[:, j])) for j in (4, 5))
    return replace(base, r_u=r_u, q_i=q_i, q_psi=q_psi, q_y=q_y, actuator_hz=fa, mu_design=mu)


def steady_state_feedforward(
    v: float,
    mu: float,
    actuator_hz: float = 5.0,
    geometry: SensorGeometry | None = None,
) -> tuple[np.ndarray, float]:
    """N_x [state per 1/m] and N_u [rad m] of the steady cornering with dy_S = 0.

    Solves ``[[A, B_delta], [C_S, 0]] [N_x; N_u] = [-B_rho; 0]`` for the plant of
    :func:`lateral_plant_ss` (see the module docstring). N_u is the steady-state steering
    angle per unit curvature (the actuator has unit DC gain).
    """
    v = check_positive("v", v)
    P = lateral_plant_ss(v, check_mu(mu), geometry=geometry, actuator=ActuatorParams(actuator_hz))
    n = P.nstates
    c_s = P.C[[list(P.output_labels).index("dy_S")]]
    M = np.block([[P.A, P.B[:, [0]]], [c_s, np.zeros((1, 1))]])
    sol = np.linalg.solve(M, np.vstack([-P.B[:, [1]], [[0.0]]]))
    return sol[:n], float(sol[n, 0])


def lqg_lti(
    v: float, weights: LQGWeights | None = None, geometry: SensorGeometry | None = None
) -> ct.StateSpace:
    """The LQG controller at speed ``v`` [m/s] (see the module docstring).

    Controller states [x_hat; xi], inputs ``dy_S``, ``dy_T``, ``r``, ``rho_ref``:
    x_hat_dot = A x_hat + B_delta delta + B_rho rho + L (y - C x_hat), xi_dot = dy_S,
    delta = g rho - K_x x_hat - K_i xi with g = N_u + K_x N_x (0 without feedforward).
    """
    w = weights or LQGWeights()
    v = check_positive("v", v)
    P = lateral_plant_ss(v, w.mu_design, geometry=geometry, actuator=ActuatorParams(w.actuator_hz))
    A = P.A
    Bd = P.B[:, [0]]
    Br = P.B[:, [1]]
    out = list(P.output_labels)
    Cy = P.C[[out.index(signal(s).source) for s in _MEAS]]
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
    if w.feedforward:
        Nx, Nu = steady_state_feedforward(v, w.mu_design, w.actuator_hz, geometry)
        g = Nu + Kx @ Nx  # (1, 1)
    else:
        g = np.zeros((1, 1))
    # controller states [x_hat; xi], inputs [dy_S, dy_T, r, rho_ref]
    Ac = np.block([[A - Bd @ Kx - L @ Cy, -Bd @ Ki], [np.zeros((1, n)), np.zeros((1, 1))]])
    Bc = np.block([[L, Br + Bd @ g], [np.array([[1.0, 0.0, 0.0, 0.0]])]])
    Cc = -np.hstack([Kx, Ki])
    Dc = np.hstack([np.zeros((1, 3)), g])
    if w.feedforward and w.ff_tau > 0.0:
        # rho_f = F rho, F = 1/(tau s + 1)^2; delta gets g rho_f, the filter x_hat B_delta g rho_f
        Fs = ct.ss(ct.tf([1.0], [w.ff_tau**2, 2.0 * w.ff_tau, 1.0]))
        nf = Fs.nstates
        Bc_raw = np.block([[L, Br], [np.array([[1.0, 0.0, 0.0, 0.0]])]])
        Ac = np.block(
            [[Ac, np.vstack([Bd @ g @ Fs.C, np.zeros((1, nf))])], [np.zeros((nf, n + 1)), Fs.A]]
        )
        Bc = np.vstack([Bc_raw, np.hstack([np.zeros((nf, 3)), Fs.B])])
        Cc = np.hstack([Cc, g @ Fs.C])
        Dc = np.zeros((1, 4))
    return ct.ss(Ac, Bc, Cc, Dc, inputs=[*_MEAS, "rho_ref"], outputs=["delta"])

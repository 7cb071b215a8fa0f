r"""An H-infinity steering controller: weighted synthesis on the paper's requirements.

The generalized plant (:func:`generalized_plant`) is the car at speed ``v`` and the design
adhesion and actuator (:class:`HinfWeights`), with

- exogenous inputs ``w = [rho_ref, n_dy, n_r]``: the road's curvature [1/m] and unit white
  noise on the two measurements, scaled by ``kn`` times the env's noise (0.01 m on dy_S,
  0.002 rad/s on r);
- performance outputs ``z = [kb dy_S / bound17, W_u delta, W_a ay_S / v^2]``:
  - bound (17) on the curvature-to-displacement path;
  - ``W_u = kh ((s + 0.01 w_u) / (s + w_u))^2`` on the command, small at low frequency
    (the steady steering of a curve is free) and ``kh`` above ``w_u``, so that noise does
    not reach the actuator (roll-off);
  - ``W_a = (ka / 0.708) (s / w_a)^2 / (s / w_a + 1)^2`` on ``ddot y_S / ddot y_ref``,
    with ``w_a = 2 pi 5 Hz``: the closed loop above 5 Hz;
- measurements ``y = [dy_S + noise, r + noise]`` and the control ``u = delta``.

The kinematic double integrator (poles at s = 0) violates the synthesis' rank
conditions, so the design model moves its two poles to ``-eps`` (1e-3 1/s). The law is
audited on the true plant. The optimal ``gamma_opt`` comes from ``control.hinfsyn``
(slycot ``sb10ad``). A controller at ``gamma_opt`` has poles at 1e10 rad/s, which a 50 Hz
implementation cannot run. So the law is slycot's suboptimal central controller
(``sb10fd``) at ``gamma = gamma_factor * gamma_opt``. The design is made per speed
(:func:`hinf_design`); ``delta = K [dy_S, r]``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import control as ct
import numpy as np

from lanekeep_env.params import ActuatorParams, SensorGeometry
from lanekeep_env.plant import lateral_plant_ss
from lanekeep_env.requirements import REQUIREMENTS
from lanekeep_env.signals import signal

__all__ = ["HinfDesign", "HinfWeights", "generalized_plant", "hinf_design"]


@dataclass(frozen=True)
class HinfWeights:
    """The weights and design point (module docstring).

    Attributes
    ----------
    kb : float
        Weight of bound (17) on ``dy_S / rho_ref``.
    kh, w_u : float
        High-frequency weight on the command and its corner [rad/s].
    ka : float
        Weight of the closed loop's ``ddot y_S / ddot y_ref`` above 5 Hz.
    kn : float
        Noise scale, times the env's measurement noise.
    mu, actuator_hz : float
        Design adhesion and actuator bandwidth [Hz].
    eps : float
        Shift of the kinematic integrators in the design model [1/s].
    gamma_factor : float
        The suboptimal level over the optimal one, > 1.
    """

    kb: float = 10.0
    kh: float = 30.0
    w_u: float = 19.0
    ka: float = 1.0
    kn: float = 10.0
    mu: float = 0.75
    actuator_hz: float = 5.0
    eps: float = 1e-3
    gamma_factor: float = 1.5

    def __post_init__(self) -> None:
        for k, x in asdict(self).items():
            if not (math.isfinite(x) and x > 0):
                raise ValueError(f"{k} must be a finite number > 0, got {x!r}")
        if self.gamma_factor <= 1.0:
            raise ValueError(f"gamma_factor must be > 1, got {self.gamma_factor!r}")


def generalized_plant(v: float, w: HinfWeights = HinfWeights(),
                      geometry: SensorGeometry | None = None) -> ct.StateSpace:  # fmt: skip
    """The generalized plant: inputs ``[rho, w_dy, w_r, u]``, outputs ``[z_H, z_u, z_a,
    y_dy, y_r]`` (module docstring)."""
    P = lateral_plant_ss(v, w.mu, geometry=geometry or SensorGeometry(),
                         actuator=ActuatorParams(w.actuator_hz))  # fmt: skip
    A = P.A.copy()
    states = list(P.state_labels)
    for name in ("dpsi", "dy_CG"):
        i = states.index(name)
        A[i, i] -= w.eps
    out = list(P.output_labels)
    rows = [out.index(n) for n in ("dy_S", "r", "ay_S")]
    car = ct.ss(A, P.B, P.C[rows], P.D[rows], inputs=["u", "rho"], outputs=["dyS", "r", "ay"])
    s = ct.tf("s")
    wa = 2 * math.pi * REQUIREMENTS.bandwidth_max_hz
    Wu = ct.ss(w.kh * ((s + 0.01 * w.w_u) / (s + w.w_u)) ** 2, inputs="u", outputs="zu")
    Wa = ct.ss(w.ka / REQUIREMENTS.hf_gain_max * (s / wa) ** 2 / (s / wa + 1) ** 2 / v**2,
               inputs="ay", outputs="za")  # fmt: skip
    parts = [
        car, Wu, Wa,
        ct.summing_junction(inputs=["dyS", "n1"], output="y1"),
        ct.summing_junction(inputs=["r", "n2"], output="y2"),
        ct.ss([], [], [], [[w.kn * signal("dy_S").noise]], inputs="w1", outputs="n1"),
        ct.ss([], [], [], [[w.kn * signal("r").noise]], inputs="w2", outputs="n2"),
        ct.ss([], [], [], [[w.kb / REQUIREMENTS.bound17(v)]], inputs="dyS", outputs="zH"),
    ]  # fmt: skip
    return ct.ss(ct.interconnect(parts, inputs=["rho", "w1", "w2", "u"],
                                 outputs=["zH", "zu", "za", "y1", "y2"]))  # fmt: skip


@dataclass(frozen=True)
class HinfDesign:
    """``K`` (inputs ``dy_S``, ``r``; output ``delta``), the optimal and the used gamma, and
    the generalized plant it was synthesized for."""

    K: ct.StateSpace
    gamma_opt: float
    gamma: float
    plant: ct.StateSpace


@functools.lru_cache(maxsize=64)
def hinf_design(v: float, w: HinfWeights = HinfWeights()) -> HinfDesign:
    """The controller at speed ``v`` [m/s] (module docstring)."""
    from slycot import sb10fd

    Pg = generalized_plant(float(v), w)
    _, _, gamma_opt, _ = ct.hinfsyn(Pg, 2, 1)
    gamma = w.gamma_factor * float(gamma_opt)
    Ak, Bk, Ck, Dk, _ = sb10fd(Pg.nstates, Pg.ninputs, Pg.noutputs, 1, 2, gamma,
                               Pg.A, Pg.B, Pg.C, Pg.D)  # fmt: skip
    K = ct.ss(Ak, Bk, Ck, Dk, inputs=["dy_S", "r"], outputs=["delta"], name="hinf")
    if not np.all(np.isfinite(K.A)):
        raise ValueError(f"H-infinity synthesis at v = {v}: non-finite controller")
    return HinfDesign(K, float(gamma_opt), gamma, Pg)

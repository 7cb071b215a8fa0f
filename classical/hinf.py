r"""An H-infinity steering controller: weighted synthesis on the paper's requirements.

The generalized plant (:func:`generalized_plant`) is the car at speed ``v`` and the design
adhesion and actuator (:class:`HinfWeights`), with

- exogenous inputs ``w = [rho_ref, n_1, ...]``: the road's curvature [1/m] and unit white
  noise on each measurement, scaled by ``kn`` times the env's noise (0.01 m on dy_S and
  dy_T, 0.002 rad/s on r, 1e-5 1/m on the curvature preview);
- performance outputs ``z = [kb dy_S / bound17, W_u delta, W_a ay_S / v^2]``:
  - bound (17) on the curvature-to-displacement path;
  - ``W_u = kh ((s + 0.01 w_u) / (s + w_u))^2`` on the command, small at low frequency
    (the steady steering of a curve is free) and ``kh`` above ``w_u``, so that noise does
    not reach the actuator (roll-off);
  - ``W_a = (ka / 0.708) (s / w_a)^2 / (s / w_a + 1)^2`` on ``ddot y_S / ddot y_ref``,
    with ``w_a = 2 pi 5 Hz``: the closed loop above 5 Hz;
- measurements ``y``: the signals of ``HinfWeights.measure`` plus their noise (by default
  ``dy_S`` and ``r``; ``dy_T`` and ``rho_ref``, the curvature preview, give the law the
  robust presets' information: with ``rho_ref`` measured it is a two-degree-of-freedom
  design with feedforward), and the control ``u = delta``.

The kinematic double integrator (poles at s = 0) violates the synthesis' rank
conditions, so the design model moves its two poles to ``-eps`` (1e-3 1/s). The law is
audited on the true plant. The optimal ``gamma_opt`` comes from ``control.hinfsyn``
(slycot ``sb10ad``). A controller at ``gamma_opt`` has poles at 1e10 rad/s, which a 50 Hz
implementation cannot run. So the law is slycot's suboptimal central controller
(``sb10fd``) at ``gamma = gamma_factor * gamma_opt``. The design is made per speed
(:func:`hinf_design`); ``delta = K y``.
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

__all__ = [
    "MEASURABLE",
    "HinfDesign",
    "HinfWeights",
    "generalized_plant",
    "hinf_controller",
    "hinf_design",
]

#: The signals an H-infinity law can measure.
MEASURABLE = ("dy_S", "dy_T", "r", "rho_ref")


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
    measure : tuple of str
        The measured signals, from ``dy_S``, ``dy_T``, ``r`` and ``rho_ref``.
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
    measure: tuple[str, ...] = ("dy_S", "r")

    def __post_init__(self) -> None:
        for k, x in asdict(self).items():
            if k != "measure" and not (math.isfinite(x) and x > 0):
                raise ValueError(f"{k} must be a finite number > 0, got {x!r}")
        bad = [m for m in self.measure if m not in MEASURABLE]
        if bad or not self.measure or len(set(self.measure)) != len(self.measure):
            raise ValueError(
                f"measure: distinct signals of {MEASURABLE} required, got {self.measure!r}"
            )
        if self.gamma_factor <= 1.0:
            raise ValueError(f"gamma_factor must be > 1, got {self.gamma_factor!r}")


def generalized_plant(
    v: float, w: HinfWeights = HinfWeights(), geometry: SensorGeometry | None = None
) -> ct.StateSpace:
    """The generalized plant: inputs ``[rho, w_1 .. w_m, u]``, outputs ``[z_H, z_u, z_a,
    y_1 .. y_m]`` for the ``m`` measured signals (module docstring)."""
    P = lateral_plant_ss(
        v, w.mu, geometry=geometry or SensorGeometry(), actuator=ActuatorParams(w.actuator_hz)
    )
    A = P.A.copy()
    states = list(P.state_labels)
    for name in ("dpsi", "dy_CG"):
        i = states.index(name)
        A[i, i] -= w.eps
    out = list(P.output_labels)
    car_out = ["dy_S", "ay_S", *(m for m in w.measure if m not in ("dy_S", "rho_ref"))]
    rows = [out.index(n) for n in car_out]
    car = ct.ss(
        A, P.B, P.C[rows], P.D[rows], inputs=["u", "rho"], outputs=[f"car_{n}" for n in car_out]
    )
    s = ct.tf("s")
    wa = 2 * math.pi * REQUIREMENTS.bandwidth_max_hz
    Wu = ct.ss(w.kh * ((s + 0.01 * w.w_u) / (s + w.w_u)) ** 2, inputs="u", outputs="zu")
    Wa = ct.ss(
        w.ka / REQUIREMENTS.hf_gain_max * (s / wa) ** 2 / (s / wa + 1) ** 2 / v**2,
        inputs="car_ay_S",
        outputs="za",
    )
    parts = [
        car,
        Wu,
        Wa,
        ct.ss([], [], [], [[w.kb / REQUIREMENTS.bound17(v)]], inputs="car_dy_S", outputs="zH"),
    ]
    for j, m in enumerate(w.measure, start=1):
        src = "rho" if m == "rho_ref" else f"car_{m}"
        parts += [
            ct.summing_junction(inputs=[src, f"n{j}"], output=f"y{j}"),
            ct.ss([], [], [], [[w.kn * signal(m).noise]], inputs=f"w{j}", outputs=f"n{j}"),
        ]
    m = len(w.measure)
    return ct.ss(
        ct.interconnect(
            parts,
            inputs=["rho", *(f"w{j}" for j in range(1, m + 1)), "u"],
            outputs=["zH", "zu", "za", *(f"y{j}" for j in range(1, m + 1))],
        )
    )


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
    m = len(w.measure)
    _, _, gamma_opt, _ = ct.hinfsyn(Pg, m, 1)
    gamma = w.gamma_factor * float(gamma_opt)
    Ak, Bk, Ck, Dk, _ = sb10fd(
        Pg.nstates, Pg.ninputs, Pg.noutputs, 1, m, gamma, Pg.A, Pg.B, Pg.C, Pg.D
    )
    K = ct.ss(Ak, Bk, Ck, Dk, inputs=list(w.measure), outputs=["delta"], name="hinf")
    if not np.all(np.isfinite(K.A)):
        raise ValueError(f"H-infinity synthesis at v = {v}: non-finite controller")
    return HinfDesign(K, float(gamma_opt), gamma, Pg)


def hinf_controller(w: HinfWeights = HinfWeights(), name: str = "hinf", **kwargs):
    """The law of weights ``w`` as a controller scheduled on ``v`` (one synthesis per
    speed, :func:`hinf_design`), reading the signals ``w.measure`` at the look-down sensor
    geometry; ``kwargs`` (description, sources) go to the
    :class:`~lanekeep_env.controller.LTIController`."""
    from lanekeep_env.controller import LTIController

    return LTIController(
        name,
        (*w.measure, "v"),
        lambda v: hinf_design(v, w).K,
        required_geometry=SensorGeometry(),
        parameters=asdict(w),
        **kwargs,
    )

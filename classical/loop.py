"""Loop analysis for the classical designs: the loop broken at the steering command,
closed-loop eigenvalues, margins, bound (17) and bandwidth, and the design summary that
sets required against achieved.

Conventions (see :mod:`lanekeep_env.controller`): the controller is ``delta = K(s) y``; the
loop broken at the steering command is L = -K_y P_y with P_y the plant from ``delta`` to the
controller's measured inputs (``rho_ref`` is an exogenous feedforward input, not part of
the loop). H(s) is the closed loop from rho_ref [1/m] to the displacement [m]; bound (17) is
|H(j omega)| <= 0.15 / (0.2 g / v^2). The bandwidth here is the -3 dB frequency of the
complementary sensitivity T = L / (1 + L) at the actuator input. For a controller that reads
dy_S alone this is the paper's transfer from ddot y_ref to ddot y_S (Fig. 3, without the
kinematic zero at -v/d_S); for multi-sensor or feedforward designs it is not, and the
audit's ``bandwidth_hz`` (:mod:`studies.audit`, the true ddot y_ref -> ddot y_S) differs.

This module is for the designers' own checks while tuning; the project-wide verdicts are
the audit's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import control as ct
import numpy as np

from lanekeep_env.controller import Controller
from lanekeep_env.params import ActuatorParams, SensorGeometry, VehicleParams
from lanekeep_env.plant import lateral_plant_ss

__all__ = [
    "G_ACC",
    "DesignSummary",
    "LoopReport",
    "Requirements",
    "bound17",
    "closed_loop",
    "design_summary",
    "loop_gain",
    "loop_report",
    "margins",
]

G_ACC = 9.81  #: gravity [m/s^2] (section 2.2)


def bound17(v: float, dy_max: float = 0.15, a_ref_max_g: float = 0.2) -> float:
    """Bound (17) on |H(j omega)| [m per 1/m]: dy_max / (a_ref_max / v^2), eq. (10), (17)."""
    return dy_max / (a_ref_max_g * G_ACC / float(v) ** 2)


def _plant(
    v: float,
    mu: float,
    bandwidth_hz: float | None,
    geometry: SensorGeometry | None,
    vehicle: VehicleParams | None,
) -> ct.StateSpace:
    if bandwidth_hz is None:
        return lateral_plant_ss(v, mu, vehicle, geometry, ideal_actuator=True)
    return lateral_plant_ss(v, mu, vehicle, geometry, ActuatorParams(bandwidth_hz))


def _measured(K: ct.StateSpace) -> list[str]:
    return [s for s in K.input_labels if s != "rho_ref"]


def loop_gain(K: ct.StateSpace, P: ct.StateSpace) -> ct.StateSpace:
    """L(s) = -K_y(s) P_y(s), the loop broken at ``delta`` (SISO state space).

    ``K`` has inputs named after plant outputs (and possibly ``rho_ref``, left out here)
    and output ``delta``; ``P`` is :func:`lateral_plant_ss`.
    """
    meas = _measured(K)
    Ky = ct.ss(K[["delta"], meas])
    Py = ct.ss(P[meas, ["delta"]])
    return -(Ky * Py)


def closed_loop(K: ct.StateSpace, P: ct.StateSpace, outputs: Sequence[str] = ("dy_S",)):
    """The closed loop of plant ``P`` and controller ``K``: input rho_ref, given outputs."""
    Kn = ct.ss(K.A, K.B, K.C, K.D, K.dt, inputs=K.input_labels, outputs=["delta"], name="K")
    return ct.interconnect(
        [P, Kn],
        inplist=["rho_ref"],
        outlist=list(outputs),
        inputs=["rho_ref"],
        outputs=list(outputs),
        check_unused=False,
    )


def margins(L: ct.LTI) -> tuple[float, float, float, float]:
    """Upper gain margin [-], lower gain margin [-], phase margin [deg], cross-over [rad/s].

    The loop has a double integrator, so its phase starts at -180 deg: python-control
    reports that zero-frequency crossing as a gain margin; it is discarded here. Of the
    remaining -180 deg crossings, the upper margin is the smallest one > 1 (inf if none),
    the lower the largest one < 1 (0 if none). The phase margin is the smallest over all
    gain cross-overs (NaN if none).
    """
    gm, pm, _, wpc, wgc, _ = ct.stability_margins(L, returnall=True)
    gm, pm, wpc, wgc = (np.atleast_1d(np.asarray(x, dtype=float)) for x in (gm, pm, wpc, wgc))
    keep = wpc > 1e-6
    gm = gm[keep]
    up = gm[gm > 1.0]
    lo = gm[gm < 1.0]
    gm_up = float(up.min()) if up.size else math.inf
    gm_lo = float(lo.max()) if lo.size else 0.0
    if pm.size == 0:
        return gm_up, gm_lo, math.nan, math.nan
    i = int(np.argmin(pm))
    return gm_up, gm_lo, float(pm[i]), float(wgc[i])


@dataclass(frozen=True)
class Requirements:
    """What a design is required to achieve at every operating point of its grid.

    Attributes
    ----------
    pm_min_deg : float
        Phase margin [deg] (section 2.3: about 50-60 deg lead at cross-over; 45 here).
    gm_min : float
        Upper gain margin [-] (factor 2 = 6 dB).
    bandwidth_max_hz : float
        Bandwidth of T = L/(1 + L) [Hz] (section 2.3: below 5 Hz; see the module docstring).
    bound17 : bool
        Whether ||H||_inf <= bound (17) is required.
    """

    pm_min_deg: float = 45.0
    gm_min: float = 2.0
    bandwidth_max_hz: float = 5.0
    bound17: bool = True


@dataclass(frozen=True)
class LoopReport:
    """Achieved loop properties at one operating point (frequencies [rad/s] unless _hz)."""

    v: float
    mu: float
    actuator_hz: float | None
    stable: bool
    max_real_pole: float
    gm: float
    gm_lower: float
    pm_deg: float
    omega_c: float
    h_inf: float
    h_bound: float
    bandwidth_hz: float

    def meets(self, req: Requirements) -> dict[str, bool]:
        """Requirement name -> met, for this operating point."""
        return {
            "stable": self.stable,
            "pm": self.stable and self.pm_deg >= req.pm_min_deg,
            "gm": self.stable and self.gm >= req.gm_min,
            "bandwidth": self.stable and self.bandwidth_hz <= req.bandwidth_max_hz,
            "bound17": (not req.bound17) or (self.stable and self.h_inf <= self.h_bound),
        }


def loop_report(
    controller: Controller,
    v: float,
    mu: float,
    actuator_hz: float | None = 5.0,
    vehicle: VehicleParams | None = None,
) -> LoopReport:
    """Close ``controller.lti(v)`` around the plant at (v, mu, actuator) and measure it.

    The plant uses the controller's ``required_geometry`` (or the default sensor geometry)
    and ``actuator_hz`` = None means an ideal actuator. H is measured at ``dy_S``.
    """
    geometry = controller.required_geometry or SensorGeometry()
    P = _plant(v, mu, actuator_hz, geometry, vehicle)
    K = controller.lti(v)
    cl = closed_loop(K, P)
    poles = cl.poles()
    max_re = float(np.max(poles.real))
    stable = max_re < 0.0
    L = loop_gain(K, P)
    gm, gm_lo, pm, wc = margins(L)
    if stable:
        h_inf = float(ct.linfnorm(cl)[0])
        T = ct.feedback(L, 1)
        bw = float(ct.bandwidth(T)) / (2 * math.pi)
    else:
        h_inf, bw = math.inf, math.nan
    return LoopReport(
        v=float(v),
        mu=float(mu),
        actuator_hz=actuator_hz,
        stable=stable,
        max_real_pole=max_re,
        gm=gm,
        gm_lower=gm_lo,
        pm_deg=pm,
        omega_c=wc,
        h_inf=h_inf,
        h_bound=bound17(v),
        bandwidth_hz=bw,
    )


@dataclass(frozen=True)
class DesignSummary:
    """A design's sensors and parameters, required against achieved over a grid."""

    name: str
    sensors: tuple[str, ...]
    geometry: SensorGeometry | None
    parameters: dict
    sources: dict
    required: Requirements
    reports: list[LoopReport] = field(default_factory=list)

    def met(self) -> dict[str, bool]:
        """Requirement -> met at every operating point of the grid."""
        keys = ("stable", "pm", "gm", "bandwidth", "bound17")
        return {k: all(r.meets(self.required)[k] for r in self.reports) for k in keys}

    def to_json(self) -> dict:
        """JSON-ready dict (inf -> "inf", NaN -> None)."""

        def conv(x):
            if isinstance(x, dict):
                return {k: conv(y) for k, y in x.items()}
            if isinstance(x, (list, tuple)):
                return [conv(y) for y in x]
            if isinstance(x, float) and math.isnan(x):
                return None
            if isinstance(x, float) and math.isinf(x):
                return "inf" if x > 0 else "-inf"
            return x

        d = asdict(self)
        d["met"] = self.met()
        return conv(d)


def design_summary(
    controller: Controller,
    vs: Sequence[float] = (10.0, 25.0, 40.0),
    mus: Sequence[float] = (0.5, 1.0),
    actuators_hz: Sequence[float | None] = (5.0,),
    required: Requirements | None = None,
) -> DesignSummary:
    """Evaluate ``controller`` on the grid vs x mus x actuators_hz (see :func:`loop_report`)."""
    reports = [loop_report(controller, v, mu, fa) for fa in actuators_hz for v in vs for mu in mus]
    return DesignSummary(
        name=controller.name,
        sensors=controller.inputs,
        geometry=controller.required_geometry,
        parameters=dict(getattr(controller, "parameters", {}) or {}),
        sources=dict(getattr(controller, "sources", {}) or {}),
        required=required or Requirements(),
        reports=reports,
    )

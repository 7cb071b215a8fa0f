"""Design summaries of the classical designs: required against achieved over a grid.

The loop, its poles, margins, peak gain and bandwidth are those of the loop-analysis core
(:mod:`lanekeep_env.loop_analysis`), with the audit's definitions; the requirements are
:data:`lanekeep_env.requirements.REQUIREMENTS`, and "enough margin" is
:meth:`~lanekeep_env.loop_analysis.LoopMargins.meets`, as in the audit and in the gain
scheduling. By default a summary analyses the continuous loop (the design on paper;
``AnalysisSettings(control_dt=0)``), optionally with an ideal actuator; the audit
(:mod:`studies.audit`) analyses the loop sampled as it runs and gives the project-wide
verdicts.

Conventions (see :mod:`lanekeep_env.controller`): the controller is ``delta = K(s) y``; the
loop broken at the steering command is L = -K_y P_y with P_y the plant from ``delta`` to the
controller's measured inputs (``rho_ref`` is an exogenous feedforward input, not part of
the loop). H(s) is the closed loop from rho_ref [1/m] to the displacement dy_S [m]; bound
(17) is |H(j omega)| <= 0.15 / (0.2 g / v^2). The bandwidth is the audit's: from
``ddot y_ref = v^2 rho_ref`` to ``ddot y_S`` in closed loop, -3 dB.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import control as ct
import numpy as np

from lanekeep_env.controller import Controller
from lanekeep_env.loop_analysis import (
    AnalysisSettings,
    LoopMargins,
    bandwidth,
    build_closed_loop,
    loop_margins,
    peak_gain,
    sampled_loop,
)
from lanekeep_env.params import ActuatorParams, SensorGeometry, VehicleParams
from lanekeep_env.plant import lateral_plant_ss
from lanekeep_env.requirements import REQUIREMENTS, Requirements
from lanekeep_env.serialize import jsonify

__all__ = [
    "CONTINUOUS",
    "DesignSummary",
    "LoopReport",
    "closed_loop",
    "design_summary",
    "loop_gain",
    "loop_report",
    "margins",
]

#: The continuous idealization (no sampling): the default of the design summaries.
CONTINUOUS = AnalysisSettings(control_dt=0.0)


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


def loop_gain(K: ct.StateSpace, P: ct.StateSpace) -> ct.StateSpace:
    """L = -K_y P_y, the loop broken at ``delta`` (the core's
    :func:`~lanekeep_env.loop_analysis.build_closed_loop`)."""
    return build_closed_loop(ct.ss(K), P).L


def closed_loop(
    K: ct.StateSpace, P: ct.StateSpace, outputs: Sequence[str] = ("dy_S",)
) -> ct.StateSpace:
    """The closed loop of plant ``P`` and controller ``K``: input ``rho_ref``, the named
    plant outputs (or ``delta``), from the core's
    :attr:`~lanekeep_env.loop_analysis.ClosedLoop.Y`."""
    Y = build_closed_loop(ct.ss(K), P).Y
    labels = list(Y.output_labels)
    unknown = [o for o in outputs if o not in labels]
    if unknown:
        raise ValueError(f"outputs: {unknown} are not closed-loop outputs; allowed: {labels}")
    rows = [labels.index(o) for o in outputs]
    return ct.ss(
        Y.A,
        Y.B[:, :1],
        Y.C[rows],
        Y.D[rows, :1],
        Y.dt,
        inputs=["rho_ref"],
        outputs=list(outputs),
        name="closed_loop",
    )


def margins(L: ct.LTI) -> tuple[float, float, float, float]:
    """Upper gain margin [-], lower gain margin [-], phase margin [deg], cross-over [rad/s]
    of the continuous loop ``L`` (:func:`~lanekeep_env.loop_analysis.loop_margins`: no
    gain margin at omega -> 0, the double integrator's; upper inf and lower 0 if none;
    phase margin inf and cross-over NaN if no gain cross-over)."""
    m = loop_margins(L, settings=CONTINUOUS, disk=False)
    return m.gain_margin, m.gain_margin_lower, m.phase_margin_deg, m.gain_crossover


@dataclass(frozen=True)
class LoopReport:
    """Achieved loop properties at one operating point (frequencies [rad/s] unless _hz).

    ``gm``, ``gm_lower`` [-], ``pm_deg`` [deg], ``omega_c`` are those of
    :attr:`loop_margins`; ``max_real_pole`` is the largest real part of the closed-loop
    poles in the s-plane [1/s] (discrete poles mapped by s = ln(z)/dt).
    """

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
    loop_margins: LoopMargins = field(repr=False, compare=False)

    def meets(self, req: Requirements | None = None) -> dict[str, bool]:
        """Requirement name -> met, for this operating point (default ``REQUIREMENTS``;
        ``pm``, ``gm``: :meth:`LoopMargins.meets`)."""
        req = req or REQUIREMENTS
        margin = self.loop_margins.meets(req)
        return {
            "stable": self.stable,
            "pm": self.stable and margin["phase_margin"],
            "gm": self.stable and margin["gain_margin"],
            "bandwidth": self.stable and self.bandwidth_hz < req.bandwidth_max_hz,
            "bound17": self.stable and self.h_inf <= req.bound17(self.v),
        }


def loop_report(
    controller: Controller,
    v: float,
    mu: float,
    actuator_hz: float | None = 5.0,
    vehicle: VehicleParams | None = None,
    settings: AnalysisSettings = CONTINUOUS,
) -> LoopReport:
    """Close ``controller.lti(v)`` around the plant at (v, mu, actuator) and measure it.

    The plant uses the controller's ``required_geometry`` (or the default sensor geometry)
    and ``actuator_hz`` = None means an ideal actuator. The loop is the core's
    (:func:`~lanekeep_env.loop_analysis.sampled_loop`) at ``settings.control_dt``
    (default 0: continuous). H is measured at ``dy_S``.
    """
    geometry = controller.required_geometry or SensorGeometry()
    P = _plant(v, mu, actuator_hz, geometry, vehicle)
    cl = sampled_loop(controller.lti(v), P, settings.control_dt, controller.method)
    poles = cl.poles()
    s_poles = np.log(poles.astype(complex)) / cl.dt if cl.dt else poles
    stable = cl.stable
    m = loop_margins(cl.L, settings=settings, disk=False)
    omega = settings.omega(cl.dt)
    if stable:
        h_inf = peak_gain(cl.T, omega, out=0)
        bw = bandwidth(cl.T, omega, out=1, scale=float(v) ** 2) / (2 * math.pi)
    else:
        h_inf, bw = math.inf, math.nan
    return LoopReport(
        v=float(v),
        mu=float(mu),
        actuator_hz=actuator_hz,
        stable=stable,
        max_real_pole=float(np.max(s_poles.real)),
        gm=m.gain_margin,
        gm_lower=m.gain_margin_lower,
        pm_deg=m.phase_margin_deg,
        omega_c=m.gain_crossover,
        h_inf=h_inf,
        h_bound=REQUIREMENTS.bound17(v),
        bandwidth_hz=bw,
        loop_margins=m,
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
        """JSON-ready dict (inf/NaN -> None)."""
        d = asdict(self)
        for r in d["reports"]:
            r.pop("loop_margins")
        d["met"] = self.met()
        return jsonify(d)


def design_summary(
    controller: Controller,
    vs: Sequence[float] = (10.0, 25.0, 40.0),
    mus: Sequence[float] = (0.5, 1.0),
    actuators_hz: Sequence[float | None] = (5.0,),
    required: Requirements | None = None,
    settings: AnalysisSettings = CONTINUOUS,
) -> DesignSummary:
    """Evaluate ``controller`` on the grid vs x mus x actuators_hz (see :func:`loop_report`)."""
    reports = [
        loop_report(controller, v, mu, fa, settings=settings)
        for fa in actuators_hz
        for v in vs
        for mu in mus
    ]
    return DesignSummary(
        name=controller.name,
        sensors=controller.inputs,
        geometry=controller.required_geometry,
        parameters=dict(getattr(controller, "parameters", {}) or {}),
        sources=dict(getattr(controller, "sources", {}) or {}),
        required=required or REQUIREMENTS,
        reports=reports,
    )

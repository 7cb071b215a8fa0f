"""The classical designs of section 4 (plus LQG): the table :data:`DESIGNS` of controllers.

| name           | sensors                       | geometry       | design                         |
|----------------|-------------------------------|----------------|--------------------------------|
| case1          | dy_S                          | d_S = 16.9 m   | P, C = 0.03 (paper, 4.1)       |
| case1_lookdown | dy_S                          | d_S = 1.96 m   | the same P at the front bumper |
| case2          | dy_S                          | d_S = 5.8 m    | PIDmTn around 0.03 L(50)       |
| vla1           | dy_S, r, rho_ref (+ v)        | d_S = 1.96 m   | Method I, d_v = 25 m, k(v)     |
| vla2           | dy_S, dy_T (+ v)              | 1.96 / 2.84 m  | Method II (eq. 29), k(v)       |
| vla3           | dy_S, dy_T, r, rho_ref (+ v)  | 1.96 / 2.84 m  | Method III (Kalman), k(v)      |
| zeromod        | dy_S, dy_T (+ v)              | 1.96 / 2.84 m  | eq. (30), K_T(v), L(50), k(v)  |
| lqg            | dy_S, dy_T, r, rho_ref (+ v)  | 1.96 / 2.84 m  | LQR + Kalman, re-solved at v   |

Gains left open by the paper, k(v), are scheduled by :mod:`classical.schedule`: the largest
gain with closed-loop stability and enough margin by the project's one definition
(:meth:`lanekeep_env.loop_analysis.LoopMargins.meets` against
:data:`lanekeep_env.requirements.REQUIREMENTS`: phase margin >= 35 deg, gain margins
+-6 dB) in the loop as it runs (sampled at the env's 0.02 s, Tustin, as the audit analyses
it) at mu in {0.5, 1} and actuator bandwidth in {5, 10} Hz, tuned at v = 10, 15, ..., 40
m/s. A design that cannot reach the requirement is scheduled below it by a stated offset,
:data:`SCHEDULE_PM_OFFSET_DEG`, and fails the audit's ``phase_margin`` verdict there:
zeromod, 10 deg below (25 deg; measured: no admissible gain at 35 deg for v >= 15 m/s).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from functools import cache, lru_cache
from types import MappingProxyType
from typing import NamedTuple

import control as ct

from lanekeep_env.controller import LTIController
from lanekeep_env.params import ActuatorParams, SensorGeometry
from lanekeep_env.plant import PLANT_STATES, lateral_plant_ss
from lanekeep_env.requirements import REQUIREMENTS, Requirements

from . import dual_roles as dr
from .compensators import lead, pidmtn
from .lqg import (
    LQG_SCHEDULE,
    LQGWeights,
    lqg_lti,
    scheduled_weights,
    steady_state_feedforward,
)
from .schedule import GainSchedule
from .virtual_lookahead import (
    add_feedforward,
    heading_kalman_gain,
    method1_lti,
    method2_lti,
    method3_lti,
)
from .zero_modification import optimal_K_T, zeromod_lti

__all__ = ["DESIGNS", "DESIGN_NAMES", "SCHEDULE_PM_OFFSET_DEG", "Design", "schedule_requirements"]

#: Phase margin [deg] at which each scheduled design is tuned, relative to the requirement
#: ``REQUIREMENTS.phase_margin_min_deg``: 0 = the requirement itself. zeromod cannot reach
#: it (measured, sampled loop: no admissible gain at 35 deg at any v = 15, 20, ..., 40 m/s),
#: so it is tuned 10 deg below and the audit reports its phase-margin failures (30 of 84
#: default points pass).
SCHEDULE_PM_OFFSET_DEG: Mapping[str, float] = MappingProxyType(
    {"vla1": 0.0, "vla2": 0.0, "vla3": 0.0, "zeromod": -10.0}
)


def schedule_requirements(name: str) -> Requirements:
    """The requirements the gain of scheduled design ``name`` is tuned for:
    :data:`~lanekeep_env.requirements.REQUIREMENTS` with the phase margin moved by
    :data:`SCHEDULE_PM_OFFSET_DEG`."""
    if name not in SCHEDULE_PM_OFFSET_DEG:
        raise ValueError(
            f"name: {name!r} is not a scheduled design; known: {sorted(SCHEDULE_PM_OFFSET_DEG)}"
        )
    pm = REQUIREMENTS.phase_margin_min_deg + SCHEDULE_PM_OFFSET_DEG[name]
    return replace(REQUIREMENTS, phase_margin_min_deg=pm)


LOOKDOWN = SensorGeometry()  # d_S = 1.96 m front bumper, d_T = 2.84 m tail
D_V = 25.0  # virtual look-ahead [m] of vla1-3: chosen so that Method II meets the criterion
T_I = 10.0  # integral time of C_0 [s]: 1/T_I a decade+ below cross-over (~1.5-4 rad/s)
T_F = 0.02  # roll-off of C_0 [s]: pole at 50 rad/s, above the 5 Hz actuator (31 rad/s)
OMEGA_H = 0.2  # Method I heading high-pass corner [rad/s], a decade below cross-over
GYRO_PSD = 0.002**2  # gyro noise intensity [rad^2/s] (assumption)
HEADING_PSD = (2**0.5 * 0.01 / (LOOKDOWN.d_s + LOOKDOWN.d_t)) ** 2  # 1 cm sensors [rad^2 s]
ZM_T_S, ZM_T_T = 0.05, 0.02  # eq. (30) filter time constants [s], T_S > T_T
#: Adhesion of the curvature feedforward's car model (vla1, vla3): 0.6, the LQG schedule's
#: design mu (a steady-state steering between the dry and the wet car's, nearer the wet).
MU_FF = 0.6
_FF = ("vla1", "vla3")  # designs with a curvature feedforward (they read rho_ref)
_STATE = {s: PLANT_STATES.index(s) for s in ("dpsi", "dy_CG")}


def _C0() -> ct.TransferFunction:
    """C_0 = (1 + 1/(T_I s)) / (T_F s + 1): PIDmTn with m = 0, n = 1, unit K_P."""
    return pidmtn(1.0, T_I, (), (1.0 / T_F,))


def _factory(unit_lti, geometry):
    def f(v: float, mu: float, fa: float):
        return unit_lti(v), lateral_plant_ss(v, mu, geometry=geometry, actuator=ActuatorParams(fa))

    return f


def _scaled(unit: ct.StateSpace, k: float) -> ct.StateSpace:
    return ct.ss(
        unit.A, unit.B, k * unit.C, k * unit.D, inputs=unit.input_labels, outputs=["delta"]
    )


def _vla1_unit(v: float) -> ct.StateSpace:
    return method1_lti(_C0(), D_V, v, OMEGA_H, LOOKDOWN)


def _vla2_unit(v: float) -> ct.StateSpace:
    return method2_lti(_C0(), D_V, LOOKDOWN)


def _vla3_unit(v: float) -> ct.StateSpace:
    k_f = heading_kalman_gain(GYRO_PSD, HEADING_PSD)
    return method3_lti(_C0(), D_V, v, k_f, LOOKDOWN, y_v_reference(v))


def _zm_lead():
    return lead(50.0, 1.0, 6.0, 3)


@lru_cache(maxsize=256)
def zeromod_K_T(v: float) -> float:
    """K_T(v) of eq. (30) by the criterion of :func:`optimal_K_T` (pure, cached)."""
    return optimal_K_T(v, ZM_T_S, ZM_T_T, geometry=LOOKDOWN)[0]


def _zm_unit(v: float) -> ct.StateSpace:
    K_T = zeromod_K_T(float(v))
    L = _zm_lead()
    C = pidmtn(L.gain / (1.0 - K_T), T_I, L.zeros, (*L.poles, 30.0))
    return zeromod_lti(C, K_T, ZM_T_S, ZM_T_T)


_UNITS = {"vla1": _vla1_unit, "vla2": _vla2_unit, "vla3": _vla3_unit, "zeromod": _zm_unit}


@cache
def schedule(name: str) -> GainSchedule:
    """The tuned gain schedule k(v) of a scheduled design (pure function, cached)."""
    return GainSchedule.tune(
        _factory(_UNITS[name], LOOKDOWN), requirements=schedule_requirements(name)
    )


def _schedule_source(name: str) -> str:
    r = schedule_requirements(name)
    return (
        f"largest gain, sampled loop stable with PM >= {r.phase_margin_min_deg:g} deg "
        f"(requirement {SCHEDULE_PM_OFFSET_DEG[name]:+g} deg), GM +-{r.gain_margin_min_db:g} dB "
        "at mu 0.5, 1 and 5, 10 Hz"
    )


def curvature_feedforward(v: float) -> ct.TransferFunction:
    """rho_ref -> delta [rad m] feedforward of vla1 / vla3 at speed ``v`` [m/s].

    delta_ff = N_u rho_ref, N_u the steady-state steering per unit curvature of the car at
    mu = MU_FF (:func:`classical.lqg.steady_state_feedforward`). vla3 regulates the virtual
    displacement Delta y_v = Delta y_CG + d_v Delta psi, which in steady cornering with
    dy_S = 0 is y_v,ss = (N_x[dy_CG] + d_v N_x[dpsi]) rho (the heading error is -beta_ss):
    it is given as the reference, delta = -k C_0 (Delta y_v - y_v,ss) (:func:`y_v_reference`,
    ``method3_lti(y_v_ref=...)``). vla1's heading is high-passed, so its y_v,ss = dy_S = 0.
    """
    return ct.tf([steady_state_feedforward(v, MU_FF, 5.0, LOOKDOWN)[1]], [1.0])


def y_v_reference(v: float) -> float:
    """y_v,ss per unit curvature [m per 1/m] of vla3 (see :func:`curvature_feedforward`)."""
    Nx, _ = steady_state_feedforward(v, MU_FF, 5.0, LOOKDOWN)
    return float(Nx[_STATE["dy_CG"], 0] + D_V * Nx[_STATE["dpsi"], 0])


def _scheduled(name: str, inputs, params: dict, sources: dict):
    unit = _UNITS[name]

    def lti(v: float) -> ct.StateSpace:
        k = schedule(name)(v)
        K = _scaled(unit(v), k)
        return add_feedforward(K, curvature_feedforward(v)) if name in _FF else K

    if name in _FF:
        params = {**params, "mu_ff": MU_FF}
        sources = {**sources, "feedforward": "curvature_feedforward: steady cornering at mu_ff"}
    return LTIController(
        name,
        (*inputs, "v"),
        lti,
        description=_description(name),
        required_geometry=LOOKDOWN,
        parameters={**params, "k(v) speeds [m/s]": "10..40 step 5"},
        sources={
            **sources,
            "k(v)": _schedule_source(name),
        },
    )


def _case1() -> LTIController:
    return LTIController(
        "case1",
        ("dy_S",),
        lambda v: -ct.ss(dr.case1_tf()),
        description=_description("case1"),
        required_geometry=SensorGeometry(d_s=dr.CASE1_D_S),
        parameters={"d_S [m]": dr.CASE1_D_S, "C [rad/m]": dr.CASE1_GAIN},
        sources={"d_S": "paper 4.1, Fig. 12 left", "C": "paper 4.1 (v = 40; used at all v)"},
    )


def _case1_lookdown() -> LTIController:
    return LTIController(
        "case1_lookdown",
        ("dy_S",),
        lambda v: -ct.ss(dr.case1_tf()),
        description=_description("case1_lookdown"),
        required_geometry=LOOKDOWN,
        parameters={"d_S [m]": LOOKDOWN.d_s, "C [rad/m]": dr.CASE1_GAIN},
        sources={"d_S": "front bumper, params.SensorGeometry", "C": "paper 4.1"},
    )


def _case2() -> LTIController:
    p = dr.Case2Params()
    L = dr.case2_lead(p)
    return LTIController(
        "case2",
        ("dy_S",),
        lambda v: -ct.ss(dr.case2_tf(p)),
        description=_description("case2"),
        required_geometry=SensorGeometry(d_s=dr.CASE2_D_S),
        parameters={
            "d_S [m]": dr.CASE2_D_S,
            "gain [rad/m]": p.gain,
            "phi [deg]": p.phi_deg,
            "band [rad/s]": (p.omega_lo, p.omega_hi),
            "sections m": p.sections,
            "alpha": L.alpha,
            "T_I [s]": p.ti,
            "roll-off pole [rad/s]": p.roll_off,
        },
        sources={
            "d_S, gain, phi": "paper 4.1, Fig. 12 right",
            "band": "covers measured cross-overs 0.6-2.4 rad/s over v, mu",
            "T_I, roll-off": "Case2Params docstring criteria",
        },
    )


def _vla1() -> LTIController:
    return _scheduled(
        "vla1",
        ("dy_S", "r", "rho_ref"),
        {"d_v [m]": D_V, "omega_h [rad/s]": OMEGA_H, "T_I [s]": T_I, "T_f [s]": T_F},
        {"d_v": "chosen (see designs.py)", "omega_h": "a decade below cross-over"},
    )


def _vla2() -> LTIController:
    return _scheduled(
        "vla2",
        ("dy_S", "dy_T"),
        {"d_v [m]": D_V, "T_I [s]": T_I, "T_f [s]": T_F},
        {"d_v": "chosen (see designs.py)", "C_S, C_T": "eq. (29)"},
    )


def _vla3() -> LTIController:
    k_f = heading_kalman_gain(GYRO_PSD, HEADING_PSD)
    return _scheduled(
        "vla3",
        ("dy_S", "dy_T", "r", "rho_ref"),
        {"d_v [m]": D_V, "K_f [rad/s]": k_f, "T_I [s]": T_I, "T_f [s]": T_F},
        {"K_f": "ct.lqe, gyro 0.002 rad/s/sqrt(Hz), sensors 1 cm (assumptions)"},
    )


def _zeromod() -> LTIController:
    return _scheduled(
        "zeromod",
        ("dy_S", "dy_T"),
        {"T_S [s]": ZM_T_S, "T_T [s]": ZM_T_T, "lead": "L(50) on 1-6 rad/s, 3 sections"},
        {"K_T(v)": "zero_modification.optimal_K_T criterion", "T_S, T_T": "chosen"},
    )


def _lqg() -> LTIController:
    base = LQGWeights()
    return LTIController(
        "lqg",
        ("dy_S", "dy_T", "r", "rho_ref", "v"),
        lambda v: lqg_lti(v, scheduled_weights(v, base), LOOKDOWN),
        description=_description("lqg"),
        required_geometry=LOOKDOWN,
        parameters={
            **base.__dict__,
            "schedule (r_u, q_i, q_psi, q_y, actuator_hz, mu_design)": dict(LQG_SCHEDULE),
        },
        sources={
            "model": "lateral_plant_ss at the scheduled mu_design, actuator_hz",
            "weights": "lqg.LQG_SCHEDULE criterion (min worst ||H||/bound, PM >= 35, GM 6.5 dB)",
            "feedforward": "lqg.steady_state_feedforward (N_x, N_u)",
        },
    )


def _hinf() -> LTIController:
    from .hinf import hinf_controller

    return hinf_controller(
        description=_description("hinf"),
        sources={
            "synthesis": "classical.hinf: gamma_opt by control.hinfsyn, the central "
            "controller at gamma_factor x gamma_opt by slycot sb10fd",
            "weights": "classical.hinf.HinfWeights defaults (bound 17, command roll-off, "
            "closed loop above 5 Hz, 10 x the env's noise)",
        },
    )


#: Laws shipped as LTI files (``classical/laws/<name>.json``, written by ``lanekeep design``):
#: registered name -> file name.
LAW_FILES: Mapping[str, str] = MappingProxyType({"direct_paper": "linear_actor_paper.json"})


def _law(name: str) -> LTIController:
    """A shipped law (:data:`LAW_FILES`) under its registered name."""
    from pathlib import Path

    from .lti_file import load_lti_controller

    c = load_lti_controller(Path(__file__).with_name("laws") / LAW_FILES[name])
    c.name, c.description = name, _description(name)
    return c


class Design(NamedTuple):
    """One row of :data:`DESIGNS`."""

    factory: Callable[[], LTIController]
    """Builds the controller (cheap: gains are tuned lazily, on the first ``lti(v)``)."""
    description: str
    """One line for listings (``lanekeep controllers``); the controller's ``describe()``."""


#: The designs' table, name -> (factory, description), read by :mod:`classical.registry`.
#: Read-only and built at import, so reloading this module rebuilds it; a new design is
#: one row here.
DESIGNS: Mapping[str, Design] = MappingProxyType(
    {
        "case1": Design(
            _case1, "Case I (4.1): P control C = 0.03 rad/m with true look-ahead d_S = 16.9 m"
        ),
        "case1_lookdown": Design(
            _case1_lookdown,
            "Case I's P control C = 0.03 rad/m at look-down d_S = 1.96 m (fails at speed)",
        ),
        "case2": Design(
            _case2, "Case II (4.1): PIDmTn 0.03 L(50) PI roll-off at d_S = 5.8 m (~d_S0)"
        ),
        "vla1": Design(
            _vla1, "virtual look-ahead Method I (eq. 25): gyro + curvature preview, d_v = 25 m"
        ),
        "vla2": Design(
            _vla2, "virtual look-ahead Method II (eq. 26, 29): front + tail sensors, d_v = 25 m"
        ),
        "vla3": Design(
            _vla3, "virtual look-ahead Method III: Kalman fusion of gyro and tail-sensor heading"
        ),
        "zeromod": Design(
            _zeromod, "zero modification (eq. 30): K_T(v) moves V_v's zeros to D(s)'s poles, L(50)"
        ),
        "lqg": Design(
            _lqg, "LQG servo: LQR + integral of dy_S + Kalman filter, curvature feedforward"
        ),
        "hinf": Design(
            _hinf, "H-infinity: weighted synthesis on bound 17, command roll-off, gain above 5 Hz"
        ),
        "direct_paper": Design(
            lambda: _law("direct_paper"),
            "direct design (CMA-ES) of the robust presets' 24-gain linear actor for the "
            "paper's verdict set at v = 40 m/s",
        ),
    }
)
DESIGN_NAMES = tuple(DESIGNS)


def _description(name: str) -> str:
    """The table's description of design ``name`` (the one source of that line)."""
    return DESIGNS[name].description

"""One set of requirements and one loop-analysis core: the Requirements object, the core
against independent references (python-control's interconnect and DC gain, the frd path),
the classical gain scheduling and the audit sharing one definition of enough margin, and
the scenario's pass limit."""

from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np
import pytest

from classical.designs import _UNITS, LOOKDOWN, _factory, _scaled, schedule_requirements
from classical.schedule import ScaledLoop, tune_gain
from lanekeep_env.controller import LTIController
from lanekeep_env.loop_analysis import (
    AnalysisSettings,
    LoopMargins,
    build_closed_loop,
    closed_loop_at,
    dc_gain,
    freqresp,
    loop_margins,
)
from lanekeep_env.params import ActuatorParams, SensorGeometry
from lanekeep_env.plant import PLANT_OUTPUTS, lateral_plant_ss
from lanekeep_env.requirements import REQUIREMENTS, Requirements
from lanekeep_env.scenarios import SCENARIOS, Scenario, get_scenario
from studies.audit import AuditThresholds, audit_point

# ---------------------------------------------------------------------------------------
# The Requirements object
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("v", [10.0, 25.0, 40.0])
def test_requirements_values_and_bound17_closed_form(v: float) -> None:
    """The paper's numbers (section 2.2) and bound (17) = 0.15 / (0.2 g / v^2)."""
    r = REQUIREMENTS
    assert (r.g, r.a_ref_max_g, r.dy_nominal_m, r.dy_extreme_m) == (9.81, 0.2, 0.15, 0.3)
    assert r.rho_ref_max(v) == pytest.approx(0.2 * 9.81 / v**2, rel=1e-15)
    assert r.bound17(v) == pytest.approx(0.15 * v**2 / (0.2 * 9.81), rel=1e-15)
    assert r.gain_margin_min == pytest.approx(10 ** (6.0 / 20.0))
    assert AuditThresholds is Requirements


@pytest.mark.parametrize(
    "field, value",
    [
        ("phase_margin_min_deg", 95.0),
        ("phase_margin_min_deg", 0.0),
        ("g", -1.0),
        ("gain_margin_min_db", math.nan),
        ("dy_extreme_m", 0.1),
    ],
)
def test_requirements_reject_bad_values_naming_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        Requirements(**{field: value})


# ---------------------------------------------------------------------------------------
# The core against independent references
# ---------------------------------------------------------------------------------------


def _controller(dt: float, trim: bool) -> ct.StateSpace:
    """A dynamic MIMO controller reading dy_S, r and rho_ref (and trim), output delta."""
    rng = np.random.default_rng(3)
    n = 3
    A = -np.diag([1.0, 2.0, 5.0]) + 0.1 * rng.normal(size=(n, n))
    inputs = ["dy_S", "r", "rho_ref"] + (["trim"] if trim else [])
    B = rng.normal(size=(n, len(inputs)))
    C = rng.normal(size=(1, n)) * 0.01
    D = rng.normal(size=(1, len(inputs))) * 0.01
    K = ct.ss(A, B, C, D, inputs=inputs, outputs=["delta"], name="K")
    if dt:
        K = ct.sample_system(K, dt, method="tustin", name="K")
    return K


@pytest.mark.parametrize(
    "dt, trim, ideal", [(0.0, False, True), (0.0, True, False), (0.02, True, False)]
)
def test_closed_loop_matches_interconnect(dt: float, trim: bool, ideal: bool) -> None:
    """Y (every plant output and delta) and T of the matrix closing equal python-control's
    interconnect by signal name, with an ideal actuator's feedthrough delta -> ay_S."""
    K = _controller(dt, trim)
    if ideal:
        P = lateral_plant_ss(25.0, 0.7, None, SensorGeometry(), ideal_actuator=True)
    else:
        P = lateral_plant_ss(25.0, 0.7, None, SensorGeometry(), ActuatorParams(7.0))
    if dt:
        P = ct.sample_system(P, dt, method="zoh")
    cl = build_closed_loop(K, P)
    exo = ["rho_ref"] + (["trim"] if trim else [])
    ref = ct.interconnect(
        [ct.ss(P, name="P"), ct.ss(K, name="K")],
        inplist=exo,
        inputs=exo,
        outlist=[*(f"P.{o}" for o in PLANT_OUTPUTS), "K.delta"],
        outputs=[*PLANT_OUTPUTS, "delta"],
        check_unused=False,
    )
    w = np.geomspace(0.01, 100.0 if not dt else 150.0, 60)
    # one evaluator (a direct solve) for both realizations, so only the matrices differ
    got = freqresp(cl.Y, w)
    want = freqresp(ct.ss(ref), w)
    assert got == pytest.approx(want, rel=1e-9, abs=1e-12)
    assert list(cl.T.input_labels) == exo
    rows = [PLANT_OUTPUTS.index("dy_S"), PLANT_OUTPUTS.index("ay_S"), len(PLANT_OUTPUTS)]
    assert freqresp(cl.T, w) == pytest.approx(want[:, rows], rel=1e-9, abs=1e-12)
    assert cl.stable == bool(np.all(np.abs(ref.poles()) < 1) if dt else ref.poles().real.max() < 0)


@pytest.mark.parametrize("dt", [0.0, 0.05])
def test_dc_gain_matches_ct_dcgain(dt: float) -> None:
    G = ct.ss(ct.tf([2.0, 3.0], [1.0, 4.0, 3.0]))
    if dt:
        G = ct.sample_system(G, dt, method="zoh")
    assert dc_gain(G) == pytest.approx(float(np.real(ct.dcgain(G))), rel=1e-12)
    assert dc_gain(G) == pytest.approx(1.0, rel=1e-12)  # 3 / 3, closed form
    with pytest.raises(ValueError, match="pole at DC"):
        dc_gain(ct.ss(ct.tf([1.0], [1.0, 0.0])))


def test_margins_of_scaled_frequency_data_equal_those_of_the_scaled_loop() -> None:
    """The scheduling's shortcut (k times the unit loop's frd) is the audit's analysis of
    the loop with gain k."""
    K1, P = _factory(_UNITS["vla2"], LOOKDOWN)(25.0, 0.5, 5.0)
    sl = ScaledLoop(K1, P)
    for k in (0.01, 0.025, 0.04):
        Lk = ct.ss(sl.loop.L.A, sl.loop.L.B, k * sl.loop.L.C, 0, sl.loop.dt)
        direct = loop_margins(Lk, sl.omega, disk=False)
        m = sl.margins(k)
        assert m.phase_margin_deg == pytest.approx(direct.phase_margin_deg, rel=1e-9)
        assert m.gain_margin == pytest.approx(direct.gain_margin, rel=1e-9)


def test_meets_is_the_one_margin_test() -> None:
    def margins(pm: float, gm_db: float, gm_lo_db: float) -> LoopMargins:
        nan = math.nan
        lo = 10 ** (gm_lo_db / 20) if math.isfinite(gm_lo_db) else 0.0
        return LoopMargins(10 ** (gm_db / 20), lo, pm, nan, nan, nan, nan, nan, nan, nan)

    r = REQUIREMENTS
    pm, gm = r.phase_margin_min_deg, r.gain_margin_min_db + 1e-9  # dB -> factor -> dB
    assert margins(pm, gm, -math.inf).meets(r) == {"phase_margin": True, "gain_margin": True}
    assert not margins(pm - 0.01, gm, -math.inf).meets(r)["phase_margin"]
    assert not margins(pm, gm - 0.01, -math.inf).meets(r)["gain_margin"]
    assert not margins(pm, gm, -gm + 0.01).meets(r)["gain_margin"]  # lower margin too small
    assert margins(pm, gm, -gm).meets(r)["gain_margin"]
    stricter = dataclasses.replace(r, gain_margin_min_db=8.0)
    assert not margins(pm, gm, -math.inf).meets(stricter)["gain_margin"]


# ---------------------------------------------------------------------------------------
# One definition of enough margin: the gain scheduling and the audit
# ---------------------------------------------------------------------------------------

V = 25.0
MUS = (0.5, 1.0)
HZ = (5.0, 10.0)


def _scaled_controller(name: str, k: float) -> LTIController:
    unit = _UNITS[name]
    return LTIController(
        f"{name}_scaled",
        ("dy_S", "dy_T"),
        lambda v: _scaled(unit(v), k),
        required_geometry=LOOKDOWN,
    )


@pytest.fixture(scope="module")
def gains() -> dict[float, float]:
    """vla2's gain at v = 25 m/s tuned for the Requirements and for a stricter copy."""
    factory = _factory(_UNITS["vla2"], LOOKDOWN)
    strict = dataclasses.replace(REQUIREMENTS, phase_margin_min_deg=40.0)
    return {
        REQUIREMENTS.phase_margin_min_deg: tune_gain(factory, V, MUS, HZ, REQUIREMENTS),
        40.0: tune_gain(factory, V, MUS, HZ, strict),
    }


def test_scheduled_gain_passes_the_audits_margin_verdicts(gains) -> None:
    """At every tuning point the scheduled gain has, in the audit, PM >= the requirement
    and the phase/gain margin verdicts; 0.2 % more gain fails one of them somewhere."""
    k = gains[REQUIREMENTS.phase_margin_min_deg]
    ok, over = [], []
    for mu in MUS:
        for hz in HZ:
            p = audit_point(_scaled_controller("vla2", k), V, mu, hz, geometry=LOOKDOWN)
            assert p.phase_margin_deg >= REQUIREMENTS.phase_margin_min_deg
            ok.append(p.verdicts["phase_margin"] and p.verdicts["gain_margin"])
            q = audit_point(_scaled_controller("vla2", 1.002 * k), V, mu, hz, geometry=LOOKDOWN)
            over.append(q.verdicts["phase_margin"] and q.verdicts["gain_margin"])
    assert all(ok)
    assert not all(over)


def test_changing_the_requirements_changes_gains_and_verdicts_alike(gains) -> None:
    """A stricter phase margin lowers the scheduled gain, and the audit, given the same
    object, fails the old gain's loop and passes the new one's."""
    strict = dataclasses.replace(REQUIREMENTS, phase_margin_min_deg=40.0)
    k_req, k_strict = gains[REQUIREMENTS.phase_margin_min_deg], gains[40.0]
    assert k_strict < k_req
    old = [
        audit_point(
            _scaled_controller("vla2", k_req), V, mu, hz, geometry=LOOKDOWN, thresholds=strict
        )
        for mu in MUS
        for hz in HZ
    ]
    new = [
        audit_point(
            _scaled_controller("vla2", k_strict), V, mu, hz, geometry=LOOKDOWN, thresholds=strict
        )
        for mu in MUS
        for hz in HZ
    ]
    assert not all(p.verdicts["phase_margin"] for p in old)
    assert all(p.verdicts["phase_margin"] and p.verdicts["gain_margin"] for p in new)
    # the verdict is the core's test on the same object, nothing else
    for p, mu_hz in zip(old, [(mu, hz) for mu in MUS for hz in HZ], strict=True):
        cl = closed_loop_at(_scaled_controller("vla2", k_req), V, *mu_hz, geometry=LOOKDOWN)
        meets = loop_margins(cl.L, settings=AnalysisSettings(), disk=False).meets(strict)
        assert p.verdicts["phase_margin"] == (cl.stable and meets["phase_margin"])
        assert p.verdicts["gain_margin"] == (cl.stable and meets["gain_margin"])


def test_schedule_offset_is_relative_to_the_requirements() -> None:
    assert schedule_requirements("vla2") == REQUIREMENTS
    zm = schedule_requirements("zeromod")
    assert zm.phase_margin_min_deg == REQUIREMENTS.phase_margin_min_deg - 10.0
    assert dataclasses.replace(zm, phase_margin_min_deg=REQUIREMENTS.phase_margin_min_deg) == (
        REQUIREMENTS
    )
    with pytest.raises(ValueError, match="not a scheduled design"):
        schedule_requirements("case1")


@pytest.mark.xdist_group("gain_schedules")  # the worker that has zeromod's schedule tuned
def test_a_design_scheduled_below_the_requirement_fails_the_audit_there() -> None:
    """zeromod is tuned 10 deg below the phase-margin requirement: at its binding tuning
    point the audit finds the scheduling margin met and the requirement's verdict failed."""
    from classical.registry import get_controller

    p = audit_point(get_controller("zeromod"), 30.0, 0.5, 5.0, geometry=LOOKDOWN)
    assert p.stable and p.verdicts["gain_margin"]
    assert schedule_requirements("zeromod").phase_margin_min_deg <= p.phase_margin_deg
    assert p.phase_margin_deg < REQUIREMENTS.phase_margin_min_deg
    assert not p.verdicts["phase_margin"]


# ---------------------------------------------------------------------------------------
# The scenario's pass limit
# ---------------------------------------------------------------------------------------


def test_scenario_pass_limits_come_from_the_requirements() -> None:
    assert SCENARIOS["nominal"].pass_limit_m == REQUIREMENTS.dy_nominal_m == 0.15
    assert SCENARIOS["train"].pass_limit_m == REQUIREMENTS.dy_nominal_m
    assert SCENARIOS["extreme"].pass_limit_m == REQUIREMENTS.dy_extreme_m == 0.3
    assert get_scenario("extreme", v_range=(20.0, 20.0)).pass_limit_m == 0.3  # kept
    assert Scenario.from_dict(SCENARIOS["extreme"].to_dict()).pass_limit_m == 0.3
    assert Scenario(name="mine", dy_limit_m=0.2).pass_limit_m == 0.2


def test_new_scenario_without_a_limit_is_an_error_not_015() -> None:
    with pytest.raises(ValueError, match="dy_limit_m"):
        _ = Scenario(name="mine").pass_limit_m
    with pytest.raises(ValueError, match="dy_limit_m"):
        Scenario(name="mine", dy_limit_m=0.0)
    from studies.evaluate import evaluate

    with pytest.raises(ValueError, match="dy_limit_m"):
        evaluate(["case1"], Scenario(name="mine"), episodes=1, progress=False)


# ---------------------------------------------------------------------------------------
# The env, the reward, the audit report and the training read the requirements
# ---------------------------------------------------------------------------------------


def test_env_curvature_steps_and_reward_scales_are_the_requirements() -> None:
    """The env's curvature steps are ``(rho_ref)_max = 0.2 g / v^2`` of the Requirements
    (drawn by the kernel), and the reward's scales are its 0.15 m and 0.2 g."""
    from lanekeep_env.env import LaneKeepEnv
    from lanekeep_env.reward import ACC_REF, DY_REF
    from lanekeep_env.road import A_REF_MAX

    assert A_REF_MAX == ACC_REF == REQUIREMENTS.a_ref_max
    assert DY_REF == REQUIREMENTS.dy_nominal_m
    v = 30.0
    env = LaneKeepEnv(get_scenario("nominal", v_range=(v, v), noise_rho_ref=0.0))
    env.reset(seed=4)
    rho, done = set(), False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(1, np.float32))
        rho.add(abs(info["rho_ref"]))
        done = term or trunc
    env.close()
    steps = sorted(r for r in rho if r > 0)
    assert steps, "no curvature step in the episode"
    np.testing.assert_allclose(steps, REQUIREMENTS.rho_ref_max(v), rtol=1e-12)


def test_report_verdict_text_follows_the_requirements() -> None:
    """The audit report's verdict texts take every number from the Requirements."""
    from studies.audit_report import VERDICT_TEXT

    th = dataclasses.asdict(Requirements(dy_nominal_m=0.1, a_ref_max_g=0.3, dy_extreme_m=0.3))
    text = {k: t.format(**th) for k, t in VERDICT_TEXT.items()}
    assert "0.1 / (0.3 g / v^2)" in text["H_bound"]
    assert "0.1 m" in text["peak_dy"] and "0.3 g" in text["peak_dy"]
    assert not any("0.15" in t or "0.2 g" in t for t in text.values())


def test_training_damping_must_is_the_requirements() -> None:
    """The margin-aware training's damping must is ``REQUIREMENTS.damping_min`` (below the
    audit's verdict, the car's D_p, everywhere on the training grid)."""
    from agents.loop_loss import default_requirements, default_targets
    from lanekeep_env.analysis import pole_pair

    assert default_requirements()["zeta_min"] == REQUIREMENTS.damping_min == 0.3
    assert default_targets()["zeta_min"] > REQUIREMENTS.damping_min
    d_p = [pole_pair(v, mu)[1] for v in (30.0, 40.0) for mu in (0.5, 1.0)]
    assert min(d_p) > REQUIREMENTS.damping_min  # the docstring's "may still fail"
    with pytest.raises(ValueError, match="damping_min"):
        Requirements(damping_min=0.0)

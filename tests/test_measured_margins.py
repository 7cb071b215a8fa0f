"""Margins measured on the real closed loop (studies/measured_margins.py) against the audit
and against the loop's own eigenvalues."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest
from known_policies import reference_policy, save_run

from agents.policy import LearnedController
from classical.registry import get_controller
from lanekeep_env.controller import Controller
from studies.audit import audit_point, closed_loop_at
from studies.cli import main
from studies.measured_margins import (
    CONFIRMED,
    MarginSettings,
    decays,
    measure_point,
    simulate,
)
from studies.resolve import controller_geometry

#: on one xdist worker with the other tests that build the gain-scheduled designs (vla1-3,
#: zeromod): their schedules are tuned once per process (classical.designs.schedule), ~5 s each
pytestmark = pytest.mark.xdist_group("gain_schedules")

POINT = (40.0, 0.5, 5.0)
LTI_DESIGNS = ("case1", "case2", "vla1", "vla2", "vla3", "zeromod", "lqg", "direct_paper")
#: one design of each kind in the default suite (a continuous design sampled by Tustin, a
#: gain-scheduled one with curvature feedforward, a discrete law from an LTI file); the
#: others with ``slow``
DEFAULT_DESIGNS = ("case2", "lqg", "direct_paper")


@functools.cache
def _measure(name: str):
    """An LTI design of the registry and its margins measured at v = 40, mu = 0.5, 5 Hz,
    1 % excitation (once per test process: the designs spread over the xdist workers)."""
    c = get_controller(name)
    return c, measure_point(c, *POINT, 0.01)


@pytest.fixture(scope="module")
def measured():
    """``measured[name]`` -> (controller, MarginPoint), measured on first use."""

    class _Lazy:
        def __getitem__(self, name: str):
            return _measure(name)

    return _Lazy()


@pytest.mark.parametrize(
    "name",
    [n if n in DEFAULT_DESIGNS else pytest.param(n, marks=pytest.mark.slow) for n in LTI_DESIGNS],
)
def test_measured_margins_equal_the_audit_for_lti_designs(measured, name):
    """Gain margins within 2 %, the delay margin within the measurement's resolution."""
    _, p = measured[name]
    assert p.stable_measured and p.stable_linear
    for key in ("gain_margin_up", "gain_margin_down"):
        m, lin = getattr(p.measured, key), getattr(p.linear, key)
        st = MarginSettings()
        if lin is None or not (st.k_min < lin < st.k_max):  # beyond the search range
            assert m is None, (key, m, lin)
            continue
        assert m == pytest.approx(lin, rel=0.02), (key, m, lin)
        assert p.resolution[key] < 1.01
    dm, dl = p.measured.delay_margin_s, p.linear.delay_margin_s
    assert abs(dm - dl) <= p.resolution["delay_margin_s"], (dm, dl)
    assert p.verdict == CONFIRMED


def test_measured_gain_margin_is_where_the_eigenvalues_cross(measured):
    """Independently of the audit's margin formulas: the loop scaled by 0.99x / 1.01x the
    measured margin has its largest closed-loop pole inside / outside the unit circle."""
    c, p = measured["lqg"]
    L = closed_loop_at(c, *POINT, geometry=controller_geometry(c)).L
    rho = {}
    for key in ("gain_margin_up", "gain_margin_down"):
        k = getattr(p.measured, key)
        inside, outside = (0.99 * k, 1.01 * k) if key == "gain_margin_up" else (1.01 * k, 0.99 * k)
        rho[key] = [max(abs(np.linalg.eigvals(L.A - g * L.B @ L.C))) for g in (inside, outside)]
        assert rho[key][0] < 1.0 < rho[key][1], (key, rho[key])


def test_lti_margins_do_not_depend_on_the_excitation(measured):
    c, small = measured["lqg"]
    big = measure_point(c, *POINT, 1.0)
    for key in ("gain_margin_up", "gain_margin_down", "delay_margin_s"):
        assert getattr(big.measured, key) == pytest.approx(getattr(small.measured, key), rel=1e-9)


def test_batch_rows_equal_act_sequences():
    """Controller.batch (vectorized) against reset()/act() of the same controller, row by row,
    for an LTI design, for the generic deep-copy fallback and for a learned policy."""
    rng = np.random.default_rng(0)
    pol = reference_policy(
        {"dy_S[k]": -0.5, "dy_S[k-1]": 0.25, "delta[k-1]": 0.125, "rho_ref[k]": 0.1},
        saturation=0.3,
        env={"observe": ["dy_S", "v", "rho_ref"], "history": 1, "command_history": 1},
    )
    learned = LearnedController.__new__(LearnedController)
    learned.policy, learned.name, learned.inputs = pol, "ref", tuple(pol.builder.signals)
    learned._started, learned._last, learned._lti_cache = False, 0.0, {}
    lqg = get_controller("lqg")

    class Fallback(Controller):  # only Controller.batch's default
        def __init__(self, inner):
            self.inner, self.inputs, self.name = inner, inner.inputs, "fallback"

        def lti(self, v):
            return self.inner.lti(v)

        def reset(self, *, v, dt):
            self.inner.reset(v=v, dt=dt)

        def act(self, y):
            return self.inner.act(y)

    for c in (lqg, learned, Fallback(get_controller("vla3"))):
        n, steps = 3, 40
        ys = {s: rng.normal(scale=0.05, size=(steps, n)) for s in ("dy_S", "dy_T", "r", "rho_ref")}
        ys["v"] = np.full((steps, n), 40.0)
        act = c.batch(n, v=40.0, dt=0.02)
        batched = np.array([act({s: x[k] for s, x in ys.items()}) for k in range(steps)])
        for i in range(n):
            c.reset(v=40.0, dt=0.02)
            single = [c.act({s: float(x[k, i]) for s, x in ys.items()}) for k in range(steps)]
            np.testing.assert_allclose(batched[:, i], single, rtol=1e-6, atol=1e-12)


def test_delay_in_fine_steps_shifts_the_command():
    """A delay of d fine steps with substeps M: the env at dt/M holds each command M steps,
    so a delay of M fine steps equals a delay of one control period: same dy_S as
    running the controller one period late (checked against delay = one period at M = 1)."""
    c = get_controller("lqg")
    kw = dict(rho_amplitude=1e-4, horizon_s=4.0)
    coarse, _ = simulate(c, 40, 0.5, 5, [1.0, 1.0], [0, 1], substeps=1, **kw)
    fine, _ = simulate(c, 40, 0.5, 5, [1.0, 1.0], [0, 4], substeps=4, **kw)
    np.testing.assert_allclose(fine, coarse, rtol=1e-6, atol=1e-12)
    assert np.max(np.abs(coarse[0] - coarse[1])) > 1e-6  # the delay changed the response


def test_decay_criterion():
    t = np.arange(0, 60, 0.02)
    dy = np.stack(
        [
            np.exp(-0.05 * t) * np.sin(3 * t),  # decays
            np.exp(+0.01 * t) * np.sin(3 * t),  # grows slowly
            np.sin(3 * t),  # limit cycle
            1e-3 + np.exp(-0.2 * t) * np.sin(3 * t),  # decays to an offset
            np.exp(-0.5 * t) * np.sin(3 * t) + 1e-9 * np.sin(40 * t),  # down to a rounding floor
        ]
    )
    ok = decays(dy, np.ones(5, dtype=bool), 0.02, 6.0, 2.0, 0.99)
    assert ok.tolist() == [True, False, False, True, True]
    assert not decays(dy, np.zeros(5, dtype=bool), 0.02, 6.0, 2.0, 0.99).any()


def test_a_limit_cycle_on_the_policy_clip_shrinking_from_above_does_not_decay():
    """An unstable loop bounded by the policy's output clip, reached from a larger start:
    its amplitude shrinks towards the cycle's (0.1 m), fast enough for the window ratio.
    Only the controller output reaching its limit in the last window tells it from a
    decaying loop; a decaying loop whose clip acted early (not late) still decays."""
    t = np.arange(0, 40, 0.02)
    cycle = (0.1 + 0.02 * np.exp(-0.1 * t)) * np.sin(3 * t)
    decay = np.exp(-0.05 * t) * np.sin(3 * t)
    dy = np.stack([cycle, decay])
    limit = 0.1
    u = np.stack(
        [
            np.clip(10 * cycle, -limit, limit),  # on the clip to the end
            np.clip(0.5 * decay, -limit, limit),
        ]
    )  # on the clip only early
    u[:, -1] = 0.0  # simulate() has no command at the final instant
    alive = np.ones(2, dtype=bool)
    assert decays(dy, alive, 0.02, 4.0, 2.0, 0.99).tolist() == [True, True]  # the ratio alone
    got = decays(dy, alive, 0.02, 4.0, 2.0, 0.99, u=u, output_limit=limit)
    assert got.tolist() == [False, True]
    assert decays(dy, alive, 0.02, 4.0, 2.0, 0.99, u=u, output_limit=None).tolist() == [True, True]


def test_decay_floor_is_relative_to_the_offset_a_trim_settles_at():
    """A small pulse response riding on a large settled offset (a policy's trim) decays to
    the float32 rounding of that offset, not of the pulse: it counts as decayed; a growing
    one on the same offset does not."""
    t = np.arange(0, 60, 0.02)
    off = 0.017 * (1 - np.exp(-2 * t))  # settles at 17 mm
    noise = 3e-9 * np.sin(37 * t)  # float32 rounding of the offset: ~1e-7 of it
    dy = np.stack(
        [
            off + 1e-4 * np.exp(-0.5 * t) * np.sin(3 * t) + noise,
            off + 1e-4 * np.exp(+0.01 * t) * np.sin(3 * t) + noise,
        ]
    )
    ok = decays(dy, np.ones(2, dtype=bool), 0.02, 6.0, 2.0, 0.99)
    assert ok.tolist() == [True, False]


def test_tanh_policy_measured_at_two_excitations(tmp_path):
    """A tanh-saturated linear law, as a real run directory: at 1 % excitation its measured
    margins equal its linearization's; the result has every JSON key of the issue."""
    pol = reference_policy(
        {"dy_S[k]": -0.5078125, "dy_S[k-1]": 0.5, "rho_ref[k]": 0.09375},
        saturation=0.05,
        env={"observe": ["dy_S", "v", "rho_ref"], "history": 1, "command_history": 1},
    )
    run = save_run(pol, tmp_path / "run")
    c = LearnedController(run)
    lin = audit_point(c, *POINT, geometry=controller_geometry(c))
    assert lin.stable
    p = measure_point(c, *POINT, 0.01, audit=lin)
    assert p.measured.gain_margin_up == pytest.approx(p.linear.gain_margin_up, rel=0.02)
    d = p.to_json()
    assert {
        "controller",
        "v",
        "mu",
        "actuator_hz",
        "excitation",
        "measured",
        "linear",
        "verdict",
    } <= set(d)
    assert set(d["measured"]) == {"gain_margin_up", "gain_margin_down", "delay_margin_s"}


def test_bad_input():
    c = get_controller("lqg")
    with pytest.raises(ValueError, match="excitation"):
        measure_point(c, 40, 0.5, 5, 0.0)
    with pytest.raises(ValueError, match="mu"):
        measure_point(c, 40, 1.5, 5, 0.01)
    with pytest.raises(ValueError, match="decay_ratio"):
        MarginSettings(decay_ratio=1.0)


def test_cli_json_and_report(tmp_path, capsys):
    out = tmp_path / "m"  # lqg: the design whose measurement is quickest (2 s, case2's 7 s)
    rc = main(
        [
            "margins",
            "lqg",
            "--v",
            "40",
            "--mu",
            "1",
            "--actuator-hz",
            "10",
            "--excitation",
            "0.01",
            "--json",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    (p,) = d["points"]
    assert p["controller"] == "lqg" and p["excitation"] == 0.01
    assert p["verdict"] == CONFIRMED
    lin = p["linear"]["gain_margin_up"]
    assert p["measured"]["gain_margin_up"] == pytest.approx(lin, rel=0.02)
    assert math.isfinite(p["linear"]["delay_margin_s"])
    assert {f.name for f in out.iterdir()} == {"margins.md", "margins.json", "margins.png"}


def test_cli_bad_input_writes_nothing(tmp_path, capsys):
    out = tmp_path / "m"
    rc = main(["margins", "case2", "--mu", "1.5", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "mu" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    rc = main(["margins", "nope", "--no-progress"])
    assert rc == 2
    # an excitation beyond the env's curvature range (2 v^2 = 3200 at 40 m/s): named, with
    # its range at that speed, before any point is measured
    capsys.readouterr()
    rc = main(
        [
            "margins",
            "case2",
            "--v",
            "40",
            "--excitation",
            "0.01,3201",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "excitation" in err and "(0, 3200] at v = 40 m/s" in err, err
    assert not out.exists()

"""Linearization of learned policies (agents/linearize.py) against independent references."""

from __future__ import annotations

import json
import math
import os

import control as ct
import numpy as np
import pytest
from known_policies import float32_resolution, reference_policy, save_run

from agents.config import resolve_config
from agents.linearize import Linearization, closed_loop, discrete_plant, linearize
from agents.policy import DeployedPolicy, load_deployed
from agents.train import train
from agents.validity import policy_step_response
from lanekeep_env.controller import LTIController
from lanekeep_env.params import SensorGeometry

V = 40.0
DT = 0.02
#: PD on dy_S with history 1 plus curvature feedforward, in observation units (delta_max
#: = 0.15 rad and the dy_S scale 0.15 m cancel): delta = -(kp + kd/dt) dy_S[k] + kd/dt
#: dy_S[k-1] + kff rho_ref[k]. Weights exactly representable in float32.
W_PD = {"dy_S[k]": -0.5078125, "dy_S[k-1]": 0.5, "rho_ref[k]": 0.09375}
ENV_PD = {"observe": ["dy_S", "v", "rho_ref"], "history": 1, "command_history": 1}


def _gain(policy: DeployedPolicy, name: str) -> float:
    """d delta / d raw entry from the float32 weight stored in the network."""
    b = policy.builder
    i = b.names.index(name)
    w = float(policy.model.policy.action_net.weight.detach().double().numpy()[0, i])
    return policy.delta_max * w / b.scales[i]


def _known_pd(policy: DeployedPolicy) -> LTIController:
    """The same PD + feedforward as a classical discrete LTIController."""
    g0, g1, gff = (_gain(policy, n) for n in ("dy_S[k]", "dy_S[k-1]", "rho_ref[k]"))
    K = ct.ss([[0.0]], [[1.0, 0.0]], [[g1]], [[g0, gff]], DT)  # state: dy_S[k-1]

    return LTIController("pd_reference", ("dy_S", "rho_ref"), lambda v: K)


@pytest.fixture(scope="module")
def pd_policy() -> DeployedPolicy:
    return reference_policy(W_PD, env=ENV_PD)


@pytest.fixture(scope="module", params=["ppo", "ppo_gsde", "sac", "td3"])
def trained(request, tmp_path_factory) -> DeployedPolicy:
    """A tiny trained run of each algorithm (a nonlinear network, loaded from disk); PPO
    also with gSDE exploration (``use_sde``, as the ``reference`` preset)."""
    algo, _, explore = request.param.partition("_")
    steps = {"ppo": 1024, "sac": 600, "td3": 600}[algo]
    params = {"use_sde": True, "sde_sample_freq": 8} if explore == "gsde" else None
    cfg = resolve_config(
        algo=algo,
        scenario="nominal",
        preset="small",
        steps=steps,
        eval_episodes=1,
        env_kwargs={"episode_steps": 200, "event_time_range": [0.5, 3.0]},
        params=params,
    )
    out = tmp_path_factory.mktemp(algo) / "run"
    train(cfg, out, progress=False)
    return load_deployed(out, "final")


# ---------------------------------------------------------------------------------------
# Jacobian
# ---------------------------------------------------------------------------------------


def test_jacobian_equals_finite_differences(trained):
    lin = linearize(trained, V)
    c = lin.jacobian_check
    assert c.actor_copy_error < 1e-5
    assert c.best_rel_error < 1e-3, c
    # truncation error falls with h: the largest step is not the best one, up to the float32
    # rounding left at the second step (sqrt(n) noise / h relative to ||J||, the noise
    # measured as the spread of the action along a 1e-4 line with its linear part removed)
    J, keep = lin.jacobian, np.array([not nm.startswith("v[") for nm in trained.builder.names])
    line = np.where(keep, 1.0, 0.0)
    spread = [
        float(np.squeeze(trained.action(lin.obs_point + k * 1e-4 * line)))
        - k * 1e-4 * float(J @ line)
        for k in range(-3, 4)
    ]
    floor = math.sqrt(keep.sum()) * np.ptp(spread) / (c.steps[1] * np.linalg.norm(J[keep]))
    assert c.rel_error[1] < c.rel_error[0] + floor, (c, floor)
    # an independent float64 FD of the delta path in raw units agrees with the gains
    b = trained.builder
    o = lin.obs_point
    tol = 2e-3 * trained.delta_max * np.linalg.norm(lin.jacobian)
    for i in (b.names.index("dy_S[k]"), b.names.index("rho_ref[k]")):
        e = np.zeros_like(o)
        e[i] = 1e-3
        fd = (trained.delta(o + e) - trained.delta(o - e)) / 2e-3  # rad per obs unit
        assert fd == pytest.approx(lin.gains[b.names[i]] * b.scales[i], abs=tol)
    assert lin.trim == pytest.approx(trained.delta(o), abs=1e-6)


def test_lti_matches_interconnect_of_observation_map(trained):
    """Internal loop closed by matrix algebra == ct.interconnect of map and static gain."""
    lin = linearize(trained, V)
    b = trained.builder
    M = b.linear_map()
    gain = ct.ss(
        [],
        [],
        [],
        trained.delta_max * lin.jacobian.reshape(1, -1),
        DT,
        inputs=list(b.names),
        outputs=["delta"],
        name="gain",
    )
    M = ct.ss(M, name="obs")
    sig = [s for s in b.signals if s != "v"]
    ref = ct.interconnect(
        [M, gain],
        inplist=[f"obs.{s}" for s in sig],
        inputs=sig,
        outlist=["gain.delta"],
        outputs=["delta"],
        connections=[["obs.delta", "gain.delta"]] + [[f"gain.{n}", f"obs.{n}"] for n in b.names],
    )
    w = np.array([0.01, 1.0, 10.0, 100.0])
    np.testing.assert_allclose(
        lin.controller.frequency_response(w).complex,
        ref.frequency_response(w).complex,
        rtol=1e-9,
        atol=1e-12,
    )
    assert list(lin.controller.input_labels) == sig


def test_lti_from_json_reproduces_policy_small_inputs(tmp_path):
    """1 % of the nominal curvature step, closed loop in the env: the JSON-rebuilt LTI form
    reproduces a nonlinear (tanh-saturated PD) policy within 1 %."""
    p = reference_policy(W_PD, env=ENV_PD, saturation=0.2)
    path = tmp_path / "lin.json"
    path.write_text(linearize(p, V).dumps())
    d = json.loads(path.read_text())
    K = ct.ss(
        np.array(d["A"]),
        np.array(d["B"]),
        np.array(d["C"]),
        np.array(d["D"]),
        d["dt"],
        inputs=d["inputs"],
        outputs=d["outputs"],
    )
    cl = closed_loop(K, discrete_plant(V, 1.0, 10.0, d["dt"], SensorGeometry()))
    n, k0 = 300, 10
    for frac, tol in ((0.01, 0.01), (1.0, None)):
        amp = frac * 0.2 * 9.81 / V**2
        U = np.zeros((1, n))
        U[0, k0:] = amp
        y = ct.forced_response(cl, T=np.arange(n) * d["dt"], U=U).outputs
        pol = policy_step_response(p, amp, V, duration=n * d["dt"])
        dev = max(
            np.max(np.abs(pol["dy_S"] - y[0])) / np.max(np.abs(y[0])),
            np.max(np.abs(pol["delta"] - y[1])) / np.max(np.abs(y[1])),
        )
        if tol is not None:
            assert dev <= tol, dev
        else:
            assert dev > 0.05  # at the nominal step the tanh is felt: the test can fail


def test_trained_policy_equilibrium_matches_linear_offset_for_small_trim(trained):
    """The nonlinear equilibrium and the linear offset estimate agree to first order."""
    lin = linearize(trained, V)
    o = lin.offset
    a = trained.action(lin.obs_point)
    assert lin.trim_action == pytest.approx(float(np.squeeze(a)), abs=1e-6)
    if math.isfinite(o.offset_policy):
        b = trained.builder
        unit = np.array(
            [1 / b.scales[i] if nm[:4] in ("dy_S", "dy_T") else 0.0 for i, nm in enumerate(b.names)]
        )
        assert float(np.squeeze(trained.action(lin.obs_point + o.offset_policy * unit))) == (
            pytest.approx(0.0, abs=1e-6)
        )


# ---------------------------------------------------------------------------------------
# An exactly linear policy: a known classical controller
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("use_sde", [False, True])
def test_exactly_linear_policy_is_the_pd_controller(use_sde, tmp_path):
    """The known law, saved and loaded from a run directory (as deployed), with and without
    gSDE (the ``reference`` preset's linear actor explores with gSDE)."""
    built = reference_policy(W_PD, env=ENV_PD, use_sde=use_sde)
    pd_policy = load_deployed(save_run(built, tmp_path / "run"))
    assert pd_policy.model.use_sde == use_sde
    lin = linearize(pd_policy, V)
    known = _known_pd(pd_policy).discrete(V, DT)
    assert list(lin.controller.input_labels) == ["dy_S", "rho_ref"]  # v dropped
    assert lin.trim == 0.0 and not lin.action_clip_active and lin.obs_clip_active == ()
    w = np.logspace(-2, math.log10(math.pi / DT * 0.99), 50)
    np.testing.assert_allclose(
        lin.controller.frequency_response(w).complex,
        known.frequency_response(w).complex,
        rtol=1e-12,
        atol=1e-14,
    )
    assert lin.jacobian_check.best_rel_error < 1e-6


def test_audit_margins_of_linear_policy_equal_the_classical_controller(pd_policy):
    from studies import audit

    lin = linearize(pd_policy, V)
    ctrl = _known_pd(pd_policy)
    a = audit.audit_point(ctrl, V, 1.0, 10.0, K=lin.controller)
    b = audit.audit_point(ctrl, V, 1.0, 10.0)
    assert a.stable and b.stable
    for f in (
        "gain_margin_db",
        "phase_margin_deg",
        "delay_margin_s",
        "disk_margin_alpha",
        "crossover_hz",
        "H_inf",
        "bandwidth_hz",
        "peak_dy_step_m",
        "min_damping",
    ):
        x, y = getattr(a, f), getattr(b, f)
        if math.isfinite(y):
            assert x == pytest.approx(y, rel=1e-6, abs=1e-9), f
        else:
            assert not math.isfinite(x), f
    assert a.verdicts == b.verdicts


# ---------------------------------------------------------------------------------------
# Trim, saturation, clipping
# ---------------------------------------------------------------------------------------


def test_biased_policy_trim_and_offset():
    bias, wv = 0.0625, -0.03125  # the v weight adds wv * (V - 25)/15 = wv at 40 m/s
    p = reference_policy({**W_PD, "v[k]": wv}, bias=bias, env=ENV_PD)
    lin = linearize(p, V)
    trim = p.delta_max * (bias + wv * (V - 25.0) / 15.0)
    assert lin.trim == pytest.approx(trim, rel=1e-6)
    assert lin.scheduling_gain == pytest.approx(p.delta_max * wv / 15.0, rel=1e-6)
    o = lin.offset
    assert o.stable and not o.integral_action
    # PD: K(1) = g0 + g1 = -kp -> dy_S = trim / kp
    kp = -(_gain(p, "dy_S[k]") + _gain(p, "dy_S[k-1]"))
    assert o.offset_dy_S == pytest.approx(trim / kp, rel=1e-9)
    assert o.offset_formula == pytest.approx(trim / kp, rel=1e-9)
    # the float32 policy's own offset (brentq on it): resolved to (m + 1) u C
    assert o.offset_policy == pytest.approx(trim / kp, rel=float32_resolution(p, W_PD))
    # the real policy in the env settles at that offset
    r = policy_step_response(p, 0.0, V, duration=25.0)
    assert r["dy_S"][-1] == pytest.approx(trim / kp, rel=1e-4)


def test_saturated_action_and_clipped_observation_reported(pd_policy):
    p = reference_policy(W_PD, bias=1.5, env=ENV_PD)
    lin = linearize(p, V)
    assert lin.action_clip_active and lin.trim == pytest.approx(p.delta_max)
    assert np.all(lin.jacobian == 0.0)
    assert lin.jacobian_check.max_abs_error[1] == 0.0
    # v normalized far beyond clip_obs: its entries are clipped, derivative 0
    q = reference_policy({**W_PD, "v[k]": 0.025}, env=ENV_PD)
    q.obs_mean = q.obs_mean.copy()
    q.obs_mean[q.builder.names.index("v[k]")] = -20.0
    lin = linearize(q, V)
    assert "v[k]" in lin.obs_clip_active
    assert lin.jacobian[q.builder.names.index("v[k]")] == 0.0
    assert lin.trim == pytest.approx(q.delta_max * 0.025 * 10.0, rel=1e-6)  # clip at 10


def test_offset_closed_loop_unstable_gives_nan():
    p = reference_policy({"dy_S[k]": -0.5}, bias=0.01, env=ENV_PD)  # P alone: unstable
    lin = linearize(p, V)
    assert not lin.offset.stable and math.isnan(lin.offset.offset_dy_S)
    assert lin.offset.offset_formula == pytest.approx(lin.trim / 0.5, rel=1e-6)
    P = discrete_plant(V, 1.0, 10.0, DT, SensorGeometry())
    assert np.max(np.abs(np.linalg.eigvals(closed_loop(lin.controller, P).A))) > 1.0


# ---------------------------------------------------------------------------------------
# JSON and CLI
# ---------------------------------------------------------------------------------------


def test_json_roundtrip_strict(pd_policy):
    lin = linearize(pd_policy, V)
    s = lin.dumps()
    back = Linearization.from_json(json.loads(s))
    for m in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(back.controller, m), getattr(lin.controller, m))
    assert back.controller.dt == DT and back.trim == lin.trim
    assert back.offset == lin.offset and back.jacobian_check == lin.jacobian_check
    with pytest.raises(ValueError, match="format"):
        Linearization.from_json({"A": []})
    bad = json.loads(s)
    del bad["operating_point"]
    with pytest.raises(ValueError, match="operating_point"):
        Linearization.from_json(bad)


def test_cli_linearize_writes_json(pd_policy, tmp_path, capsys):
    from studies.cli import main

    run = save_run(pd_policy, tmp_path / "run")
    out = tmp_path / "lin.json"
    umask = os.umask(0o027)  # a umask that tells 0600 (mkstemp's) from open()'s 0640
    try:
        assert main(["linearize", str(run), "--v", "40", "--out", str(out)]) == 0
    finally:
        os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o640
    text = capsys.readouterr().out
    assert "trim" in text and "Jacobian vs FD" in text
    d = json.loads(out.read_text())
    ref = linearize(load_deployed(run), V)
    np.testing.assert_allclose(np.array(d["D"]), ref.controller.D)
    assert d["inputs"] == ["dy_S", "rho_ref"] and d["outputs"] == ["delta"] and d["dt"] == DT
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lin.json", "run"]
    assert main(["linearize", str(run), "--v", "0"]) == 2
    assert "v (speed)" in capsys.readouterr().err
    assert main(["linearize", str(tmp_path / "nope")]) == 2
    assert main(["linearize", str(run), "--out", str(tmp_path / "no" / "x.json")]) == 2
    assert not (tmp_path / "no").exists()
    # an existing file is refused (unchanged) unless --force; a directory always
    out.write_text("keep")
    assert main(["linearize", str(run), "--v", "40", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err and out.read_text() == "keep"
    assert main(["linearize", str(run), "--v", "40", "--out", str(out), "--force"]) == 0
    assert json.loads(out.read_text())["dt"] == DT
    assert main(["linearize", str(run), "--v", "40", "--out", str(tmp_path), "--force"]) == 2
    # an empty item in a list flag is refused, not dropped
    with pytest.raises(SystemExit) as exc:  # argparse's usage error: exit code 2
        main(["audit", "lqg", "--v", "10,,40"])
    assert exc.value.code == 2 and "empty item" in capsys.readouterr().err


def test_offset_formula_passes_the_trim_through_the_command_history():
    """a = w.o + b with a weight c on delta[k-1]: at a straight-road steady state delta = 0,
    so the command history is 0 and w_dy dy / 0.15 + b = 0 whatever c: dy = -0.15 b / w_dy.
    The formula must pass the trim through the history's internal loop (factor 1/(1 - c))."""
    bias = 0.015625
    p = reference_policy({**W_PD, "delta[k-1]": 0.25}, bias=bias, env=ENV_PD)
    lin = linearize(p, V)
    dy = -0.15 * bias / (W_PD["dy_S[k]"] + W_PD["dy_S[k-1]"])
    o = lin.offset
    assert o.stable and not o.integral_action
    assert o.offset_dy_S == pytest.approx(dy, rel=1e-9)
    assert o.offset_formula == pytest.approx(dy, rel=1e-9)
    assert o.offset_policy == pytest.approx(dy, rel=float32_resolution(p, W_PD))  # as above


def test_cli_linearize_at_equilibrium(tmp_path, capsys):
    """--at equilibrium in the JSON and the text; the Jacobian difference of a biased tanh
    law is (b/s)^2 (tests/test_validity_split.py derives it); --validity names the case."""
    from studies.cli import main

    s, b = 0.2, 0.015625
    run = save_run(reference_policy(W_PD, env=ENV_PD, saturation=s, bias=b), tmp_path / "run")
    assert main(["linearize", str(run), "--at", "equilibrium", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["at"] == "equilibrium" and d["operating_point"]["at"] == "equilibrium"
    diff = d["jacobian"]["difference_equilibrium_zero"]["rel_norm"]
    assert diff == pytest.approx((b / s) ** 2, rel=1e-4)
    assert abs(d["trim"]["trim_rad"]) < 1e-7 and d["operating_point"]["dy_CG_m"] > 0.1
    assert main(["linearize", str(run), "--validity"]) == 0
    text = capsys.readouterr().out
    assert "zero history at the lane centre" in text and "J_eq vs J_zero" in text
    assert "open loop" in text and "max|S|" in text and "(case " in text
    with pytest.raises(SystemExit):  # argparse: invalid choice, exit code 2
        main(["linearize", str(run), "--at", "centre"])
    assert "invalid choice" in capsys.readouterr().err

"""Direct design (agents.direct_design): its scores against the audit and finite
differences, the exported law against python-control alone, the LTI file, the CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import control as ct
import numpy as np
import pytest
import torch

from agents.direct_design import (
    RATIO_NAMES,
    STRUCTURES,
    DesignModel,
    _stable_start,
    controller_lti,
    scores,
    verdict_ratios,
)
from classical.lti_file import load_lti_controller, lti_json, write_lti_controller
from lanekeep_env.params import ActuatorParams
from lanekeep_env.plant import lateral_plant_ss
from studies.audit import VERDICT_SETS, audit_point
from studies.cli import main
from studies.frontier import audit_ratios, place

V, MUS, HZS = 40.0, (0.5, 1.0), (5.0, 10.0)
ST = STRUCTURES["linear_actor"]


@pytest.fixture(scope="module")
def model() -> DesignModel:
    return DesignModel(ST, (V,), MUS, HZS)


@pytest.fixture(scope="module")
def law(model) -> np.ndarray:
    """A stable law of the structure: a random start, stabilized (seed 3)."""
    return _stable_start(model, np.random.default_rng(3))


#: Agreement of the design's grid evaluation with the audit's refined one, per ratio:
#: exact ones (eigenvalues, the same recursion, a spectrally accurate integral) to 1e-6;
#: peaks and crossings read off a grid of 100 points per decade to 2 % (a peak of damping
#: zeta sampled 1.2 % off its frequency is low by about (0.012 / zeta)^2 / 2: 0.7 % at 0.1;
#: a crossing interpolated log-linearly is off by the curvature of log|L| over one step).
TOL = {
    "damping": 1e-6,
    "damping_all": 1e-6,
    "steering_peak": 1e-6,
    "steering_noise": 1e-6,
    "peak_dy": 1e-6,
}


def _tol(name: str, rho: float, model: DesignModel) -> float:
    """TOL, and for the noise integral the midpoint rule's error on N points over half the
    period of an integrand analytic out to the closed loop's spectral radius rho:
    at most about rho^(2N) relative (an integrator pole makes rho close to 1)."""
    extra = rho ** (2 * len(model.theta)) if name == "steering_noise" else 0.0
    return TOL.get(name, 0.02) + extra


def test_ratios_equal_the_audit_of_the_exported_law(model, law):
    r, rho = verdict_ratios(model, torch.as_tensor(law))
    assert float(rho.max()) < 1
    c = load_lti_controller(_write(law, "law"))
    for i, (v, mu, hz) in enumerate(model.points):
        p = audit_point(c, v, mu, hz, geometry=ST.geometry)
        ref = audit_ratios(p)
        for j, name in enumerate(RATIO_NAMES):
            got, tol = float(r[i, j]), _tol(name, float(rho[i]), model)
            assert got == pytest.approx(ref[name], rel=tol), (name, v, mu, hz)
            assert (got >= 1) == p.verdicts[name] or abs(got - 1) < tol, name


def test_score_jacobian_against_central_differences(model, law):
    """Autograd's directional derivative of every score against a central difference
    along a random direction. Tolerance: the scores' rounding noise / h plus the
    step-halving error estimate |fd(h) - fd(h/2)|, at h = 1e-5 of |K|."""
    cols = [RATIO_NAMES.index(n) for n in VERDICT_SETS["paper"] if n != "stable"]
    rng = np.random.default_rng(0)
    u = rng.normal(size=law.shape)
    u /= np.linalg.norm(u)
    K = torch.tensor(law, requires_grad=True)
    s = scores(model, K, cols)
    (g,) = torch.autograd.grad(
        s, K, grad_outputs=torch.eye(len(s), dtype=torch.float64), is_grads_batched=True
    )
    jd = g.numpy() @ u

    def sv(x: np.ndarray) -> np.ndarray:
        return scores(model, torch.as_tensor(x), cols).detach().numpy()

    h = 1e-5 * np.linalg.norm(law)
    fd = (sv(law + h * u) - sv(law - h * u)) / (2 * h)
    fd2 = (sv(law + h / 2 * u) - sv(law - h / 2 * u)) / h
    base = sv(law)
    noise = np.abs(sv(law + 1e-12 * u) - base) + 64 * np.finfo(float).eps * np.abs(base)
    tol = noise / h + np.abs(fd - fd2) + 1e-9
    bad = np.abs(jd - fd) > tol
    assert not bad.any(), list(zip(np.flatnonzero(bad), jd[bad], fd[bad], tol[bad], strict=True))


def _write(K: np.ndarray, name: str, st=ST) -> str:
    import tempfile

    d = tempfile.mkdtemp()
    path = f"{d}/{name}.json"
    write_lti_controller(path, lti_json(name, controller_lti(st, K), geometry=st.geometry))
    return path


def test_integral_structure_is_a_pid_law_and_its_ratios_equal_the_audit():
    """linear_actor_integral: the exported controller has a pole at z = 1, its integral
    entry sums dy_S * dt (exact recursion: to 1e-12), and its ratios agree with the audit
    of the exported law as the plain structure's do (TOL)."""
    st = STRUCTURES["linear_actor_integral"]
    b = st.builder()
    assert b.names[-1] == "int_dy_S[k]" and b.dim == STRUCTURES["linear_actor_long"].n_params + 1
    K = np.zeros(b.dim)
    K[-1] = 1.0
    C = controller_lti(st, K)
    assert np.min(np.abs(np.linalg.eigvals(C.A) - 1.0)) < 1e-12
    u = np.zeros((len(b.signals), 30))
    u[0] = 0.2  # a constant 0.2 m on dy_S
    y = np.ravel(ct.forced_response(C, U=u).outputs)
    assert y == pytest.approx(0.2 * st.dt * np.arange(1, 31) / b.scales[-1], rel=1e-12)
    m = DesignModel(st, (V,), (0.5,), HZS)
    law = _stable_start(m, np.random.default_rng(1))
    r, rho = verdict_ratios(m, torch.as_tensor(law))
    assert float(rho.max()) < 1
    c = load_lti_controller(_write(law, "pid", st))
    for i, (v, mu, hz) in enumerate(m.points):
        ref = audit_ratios(audit_point(c, v, mu, hz, geometry=st.geometry))
        for j, name in enumerate(RATIO_NAMES):
            tol = _tol(name, float(rho[i]), m)
            assert float(r[i, j]) == pytest.approx(ref[name], rel=tol), name


def test_screening_continues_only_the_best_starts():
    """multistart with screen: every start runs `screen` steps, the `keep` best by their
    least score go on to `iterations`, the rest keep their screened result."""
    from agents.direct_design import multistart

    def fun(K):  # max min(-(K0 - 1)^2, -(K1 - 2)^2): optimum (1, 2), value 0
        return torch.stack([-((K[0] - 1) ** 2), -((K[1] - 2) ** 2)])

    inits = [np.array([x, x]) for x in (-3.0, 0.5, 5.0, 1.5)]
    screened = multistart(fun, inits, iterations=2)
    res = multistart(fun, inits, iterations=200, screen=2, keep=2)
    order = np.argsort([-r["value"] for r in screened])
    for i, r in enumerate(res):
        if i in order[:2]:
            assert r["continued"] and r["iterations"] > 2 and r["value"] > -1e-6
        else:
            assert not r["continued"] and r["iterations"] == screened[i]["iterations"]
            assert r["value"] == screened[i]["value"]


def test_exported_law_rebuilt_with_python_control_alone(law):
    """The LTI file's law closed around the ZOH-sampled plant with python-control's own
    interconnection; PM, GM, disk alpha, damping, ||H|| and the bandwidth against the audit
    (python-control's margins on a 20 000-point grid: 1e-3 relative; eigenvalues: 1e-9)."""
    path = _write(law, "rebuilt")
    data = json.loads(open(path).read())
    K = ct.ss(
        np.array(data["A"]),
        np.array(data["B"]),
        np.array(data["C"]),
        np.array(data["D"]),
        data["dt"],
    )
    v, mu, hz = V, 1.0, 5.0
    P = ct.sample_system(
        lateral_plant_ss(v, mu, geometry=ST.geometry, actuator=ActuatorParams(hz)), 0.02, "zoh"
    )
    P = ct.ss(P.A, P.B, P.C, P.D, 0.02, inputs=["delta", "rho_ref"], outputs=list(P.output_labels))
    fb = [i for i, s in enumerate(data["inputs"]) if s != "rho_ref"]
    Ky = ct.ss(K.A, K.B[:, fb], K.C, K.D[:, fb], 0.02)
    rows = [list(P.output_labels).index(data["inputs"][i]) for i in fb]
    Py = ct.ss(P.A, P.B[:, [0]], P.C[rows], P.D[rows][:, [0]], 0.02)  # delta -> fed-back
    L = -Ky * Py  # broken at the steering command
    w = np.geomspace(1e-3, np.pi / 0.02 * (1 - 1e-6), 20_000)
    gm, pm, _, _, _, _ = ct.stability_margins(ct.frd(L, w), returnall=True)
    p = audit_point(load_lti_controller(path), v, mu, hz, geometry=ST.geometry)
    assert min(np.atleast_1d(pm)) == pytest.approx(p.phase_margin_deg, rel=1e-3)
    up = [x for x in np.atleast_1d(gm) if x > 1]
    assert 20 * np.log10(min(up)) == pytest.approx(p.gain_margin_db, rel=1e-3)
    alpha = np.min(ct.disk_margins(L, w)[0])
    assert alpha == pytest.approx(p.disk_margin_alpha, rel=1e-3)
    poles = ct.poles(ct.feedback(Py, Ky, sign=1))  # delta = K_y y closes the loop
    s = np.log(poles[np.abs(poles) > 1e-300].astype(complex)) / 0.02
    assert np.min(-s.real / np.abs(s)) == pytest.approx(p.min_damping_all, rel=1e-9)
    # closed loop from rho_ref: the road into the plant and the preview into K, by name
    Kn = ct.ss(K.A, K.B, K.C, K.D, 0.02, inputs=data["inputs"], outputs=["delta"])
    cl = ct.interconnect([P, Kn], inputs=["rho_ref"], outputs=["dy_S", "ay_S"])
    F = ct.frequency_response(cl, w).complex
    assert np.max(np.abs(F[0, 0])) == pytest.approx(p.H_inf, rel=1e-3)
    ay = np.abs(F[1, 0]) / v**2
    bw = w[np.argmax(ay < 10 ** (-3 / 20))] / (2 * np.pi)
    assert bw == pytest.approx(p.bandwidth_hz, rel=2e-3)  # the first grid point below


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d.pop("A"), r"missing key\(s\) \['A'\]"),
        (lambda d: d.update(inputs=["dy_S", "gps"]), "unknown input signal"),
        (lambda d: d.update(B=[[1.0]]), "B must be a"),
        (lambda d: d.update(dt=-1), "dt must be 0"),
        (lambda d: d.update(format="other"), "expected 'lanekeep-lti'"),
        (lambda d: d["D"][0].__setitem__(0, float("nan")), "non-finite"),
    ],
)
def test_bad_lti_files_are_refused_naming_the_problem(tmp_path, law, edit, match):
    data = lti_json("x", controller_lti(ST, law), geometry=ST.geometry)
    edit(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=match):
        load_lti_controller(path)
    (tmp_path / "corrupt.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_lti_controller(tmp_path / "corrupt.json")


def test_design_command_writes_a_law_that_audit_and_evaluate_accept(tmp_path, capsys):
    out = tmp_path / "law.json"
    assert main(["design", str(out), "--starts", "1", "--iterations", "3", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "worst ratio" in text and "audit of the written law" in text
    data = json.loads(out.read_text())
    prov = data["provenance"]
    assert prov["design"]["structure"]["name"] == "linear_actor"
    assert prov["design"]["seed"] == 0 and prov["design"]["n_starts"] == 1
    assert "torch" in prov["versions"]
    assert main(["audit", str(out), "--v", "40", "--mu", "0.5", "--actuator-hz", "5"]) == 0
    assert "set paper" in capsys.readouterr().out
    assert (
        main(
            [
                "evaluate",
                str(out),
                "--episodes",
                "1",
                "--no-progress",
                "--env-kwargs",
                "v_range:[40,40]",
                "episode_steps:100",
                "event_time_range:[0.5,1]",
            ]
        )
        == 0
    )
    # a design from the written law (no random start) starts where that one ended
    again = tmp_path / "again.json"
    assert (
        main(
            [
                "design",
                str(again),
                "--starts",
                "0",
                "--init",
                str(out),
                "--iterations",
                "2",
                "--no-progress",
            ]
        )
        == 0
    )
    (start,) = json.loads(again.read_text())["provenance"]["design"]["starts"]
    assert start["initial_worst_ratio"] == pytest.approx(prov["design"]["worst_ratio"], rel=1e-12)
    assert (
        main(
            [
                "design",
                str(tmp_path / "z.json"),
                "--structure",
                "linear_actor_long",
                "--init",
                str(out),
            ]
        )
        == 2
    )
    assert "--init: laws of the structure(s) ['linear_actor']" in capsys.readouterr().err
    # refused: an existing file, a bad name, a bad count; nothing written
    assert main(["design", str(out), "--starts", "1"]) == 2
    assert main(["design", str(tmp_path / "x.txt")]) == 2
    assert main(["design", str(tmp_path / "y.json"), "--starts", "0"]) == 2
    assert not (tmp_path / "y.json").exists()
    err = capsys.readouterr().err
    assert "exists" in err and "must end in .json" in err and "starts must be" in err


def test_design_command_runs_as_a_subprocess_help():
    r = subprocess.run(
        [sys.executable, "-m", "studies.cli", "design", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and "--structure" in r.stdout


@pytest.mark.parametrize("level", [0.3, 0.6, 0.8, 0.95])
def test_epsilon_constraint_solver_recovers_a_closed_form_front(level):
    """max b subject to a >= level and a^2 + b^2 <= 1: the front b* = sqrt(1 - level^2).
    From (0.5, 0.1), infeasible for the two tight levels (phase one first). Tolerance: the
    solver stops when its trust region is below 1e-5 of max(|K|, 0.005) and accepts a
    constraint violated by its feas_tol 1e-6; 1e-4 covers both."""
    from agents.direct_design import minimax_slp

    def fun(K):
        return torch.log(K[1:2])

    def cons(K):
        return torch.stack([torch.log(K[0] / level), -torch.log(K[0] ** 2 + K[1] ** 2)])

    K, best, _ = minimax_slp(fun, np.array([0.5, 0.1]), iterations=300, constraints=cons)
    assert math.isfinite(best)
    tol = 1e-6  # minimax_slp's feas_tol, on these log constraints
    assert K[0] >= level * math.exp(-tol) and K[0] ** 2 + K[1] ** 2 <= math.exp(tol)
    assert K[1] == pytest.approx(math.sqrt(1 - level**2), abs=1e-4)


def test_frontier_command_writes_the_front_and_places_controllers(tmp_path, capsys):
    out = tmp_path / "front"
    assert (
        main(
            [
                "frontier",
                str(out),
                "--levels",
                "0.3,0.4",
                "--starts",
                "1",
                "--iterations",
                "4",
                "--place",
                "case2",
                "--no-progress",
            ]
        )
        == 0
    )
    data = json.loads((out / "frontier.json").read_text())
    (front,) = data["fronts"]
    assert front["structure"] == "linear_actor" and front["x"] == "H_bound"
    for p in front["points"]:  # each level met, the y reported is the worst of the rest
        assert p["x"] >= p["level"] * (1 - 1e-9)
        rest = [
            v for k, v in p["per_verdict"].items() if k in VERDICT_SETS["paper"] and k != "H_bound"
        ]
        assert p["y"] == pytest.approx(min(rest))
    assert set(data["placed"]) == {"case2"}
    assert (out / "frontier.png").stat().st_size > 10_000 and (out / "report.md").is_file()
    assert "data:image/png;base64" in (out / "report.html").read_text()
    # the comparison report's section: its controllers placed as `place` places them
    rep = tmp_path / "report"
    assert (
        main(
            [
                "report",
                "lqg",
                "--out",
                str(rep),
                "--frontier",
                str(out),
                "--episodes",
                "1",
                "--eval-v",
                "40",
                "--v",
                "40",
                "--mu",
                "0.5",
                "--actuator-hz",
                "5",
                "--focus",
                "40,0.5,5",
                "--no-margins",
                "--quiet",
            ]
        )
        == 0
    )
    got = json.loads((rep / "report.json").read_text())["frontier"]
    assert got["fronts"] == data["fronts"]
    assert got["placed"]["lqg"] == place(["lqg"], "paper", "H_bound", "rest")["lqg"]  # JSON: exact
    md = (rep / "report.md").read_text()
    assert "## Design frontier" in md and "| lqg |" in md and "frontier.png" in md
    assert (
        main(["report", "lqg", "--out", str(tmp_path / "r2"), "--frontier", str(tmp_path)]) == 2
    )  # not a frontier directory: refused, nothing written
    assert not (tmp_path / "r2").exists()
    assert "not an output directory of `lanekeep frontier`" in capsys.readouterr().err
    assert main(["frontier", str(out)]) == 2  # exists: refused
    assert main(["frontier", str(tmp_path / "f2"), "--x", "nope"]) == 2
    assert not (tmp_path / "f2").exists()
    assert "x must be a verdict" in capsys.readouterr().err


def test_cma_method_is_reproducible_and_the_refinement_only_improves(model):
    """method='cma': the CMA-ES result of each start is refined by SLP, which takes only
    steps that raise the least score, so the final least score is at least CMA's; the same
    seed gives the same law (pycma seeded from the design's generator)."""
    from agents.direct_design import design

    kw = dict(starts=1, iterations=3, seed=4, model=model, method="cma", popsize=6, fevals=60)
    a, b = design(ST, "paper", **kw), design(ST, "paper", **kw)
    np.testing.assert_array_equal(a.K, b.K)
    (log,) = a.starts
    assert log["cma_evaluations"] >= 60 and log["cma_seed"] >= 0
    assert log["final_score"] >= log["cma_score"]
    # a restart runs again from the best law and keeps it only if it improves on it
    c = design(ST, "paper", restarts=1, **kw)
    assert c.starts[0]["cma_evaluations"] >= 2 * 60
    assert c.starts[0]["cma_score"] >= log["cma_score"]
    with pytest.raises(ValueError, match="method must be"):
        design(ST, "paper", starts=1, model=model, method="ga")


@pytest.mark.slow
def test_cma_on_two_worker_processes_gives_the_same_law(model):
    """The pool scores each generation in the laws' order: the same search on one process
    or on two (spawned workers: about 8 s of start-up, hence slow)."""
    from agents.direct_design import design

    kw = dict(starts=1, iterations=3, seed=4, model=model, method="cma", popsize=6, fevals=60)
    np.testing.assert_array_equal(
        design(ST, "paper", **kw).K, design(ST, "paper", workers=2, **kw).K
    )


def test_shipped_direct_law_passes_both_verdict_sets_at_every_design_point():
    """direct_paper, the shipped law of the robust presets' structure: every verdict of the
    paper's and the project's sets at v = 40 m/s x mu 0.5-1 x actuator 5 and 10 Hz, in
    the audit (sampled as the env runs), and its ratios from the design's own evaluation
    agree (at least 1 at every point)."""
    from classical.registry import get_controller
    from studies.audit import audit_grid

    c = get_controller("direct_paper")
    g = audit_grid(c, [40.0], [0.5, 0.6, 0.7, 0.8, 0.9, 1.0], [5.0, 10.0])
    summary = g.summary()
    assert summary["paper"]["passed"] == summary["project"]["passed"] == 12
    K = json.loads(open(c.parameters["file"]).read())["provenance"]["design"]["K"]
    r, rho = verdict_ratios(DesignModel(ST), torch.as_tensor(K))
    cols = [RATIO_NAMES.index(n) for n in VERDICT_SETS["paper"] if n != "stable"]
    assert float(rho.max()) < 1 and float(r[:, cols].min()) >= 1.0


def test_shipped_direct_law_keeps_20_of_20_nominal_episodes_at_40_m_s():
    """The paper set's claim in the env: 20 nominal episodes at v = 40 m/s (seeds 0-19),
    every one within 0.15 m and without a lane departure."""
    from classical.registry import get_controller
    from studies.evaluate import evaluate

    c = get_controller("direct_paper")
    res = evaluate([c], "nominal", 20, 0, progress=False, v_range=(40.0, 40.0))
    assert res.summary[c.name].pass_rate == 1.0

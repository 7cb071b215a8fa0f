"""``lanekeep report``: learned (run directory) and classical controllers side by side."""

from __future__ import annotations

import json
from pathlib import Path

import control as ct
import numpy as np
import pytest
from known_policies import reference_policy, save_run

from agents.policy import LearnedController
from classical.registry import get_controller
from lanekeep_env.controller import LTIController
from studies.audit import audit_grid
from studies.cli import main
from studies.compare import compare, summary_lines, summary_table, write_comparison

GRID = {"v": (10.0, 40.0), "mu": (0.5, 1.0), "actuator_hz": (5.0,)}
K_P = 0.03  # delta = -K_P dy_S [rad/m]


@pytest.fixture(scope="module")
def linear_run(tmp_path_factory) -> Path:
    """A run directory whose policy is exactly delta = -K_P dy_S (obs = dy_S / 0.15)."""
    env = {"observe": ["dy_S"], "history": 0, "command_history": 0}
    pol = reference_policy({"dy_S[k]": -K_P}, env=env)  # a = w o, delta = 0.15 w dy / 0.15
    return save_run(pol, tmp_path_factory.mktemp("runs") / "linear")


def test_linear_policy_audits_like_the_same_discrete_P_controller(linear_run: Path) -> None:
    learned = LearnedController(linear_run)
    dt = learned.policy.dt
    K = learned.lti(40.0)
    assert K.dt == pytest.approx(dt)
    np.testing.assert_allclose(ct.dcgain(K), -K_P, rtol=1e-6)
    same = LTIController("p_discrete", ("dy_S",), lambda v: ct.ss([], [], [], [[-K_P]], dt))
    a = audit_grid(learned, **GRID)
    b = audit_grid(same, **GRID)
    assert any(q.stable for q in b.points) and not all(q.stable for q in b.points)
    for p, q in zip(a.points, b.points, strict=True):
        assert p.stable == q.stable
        assert p.H_inf == pytest.approx(q.H_inf, rel=1e-5, nan_ok=True)
        if q.stable:
            assert p.phase_margin_deg == pytest.approx(q.phase_margin_deg, rel=1e-5, abs=1e-6)


def test_report_end_to_end(linear_run: Path, tmp_path: Path) -> None:
    cmp = compare(
        [str(linear_run), "lqg"],
        episodes=2,
        seed=3,
        focus=(40.0, 1.0, 5.0),
        eval_overrides={"v_range": (40.0, 40.0)},
        progress=False,
        **GRID,
    )
    # the summary fractions are the audits' own
    table = summary_table(cmp)
    for name, grid in cmp.audits.items():
        s = grid.summary()
        assert table[name]["audit"]["stable"] == s["stable"]["fraction"]
        assert table[name]["eval_pass_rate"] == cmp.evaluation.summary[name].pass_rate
    # the learned section: an exactly linear, unbiased policy has no trim
    sec = cmp.learned[str(linear_run)]
    assert sec["trim"]["trim_rad"] == pytest.approx(0.0, abs=1e-9)
    assert "verdict" in sec and sec["validity"]["threshold"] == pytest.approx(0.1)
    assert len(summary_lines(cmp)) == 2
    out = write_comparison(cmp, tmp_path / "report")
    names = {p.name for p in out.iterdir()}
    assert {
        "report.md",
        "report.json",
        "heat_phase_margin.png",
        "heat_damping.png",
        "bode_overlay.png",
        "poles_overlay.png",
        "worst_episode.png",
    } <= names
    data = json.loads((out / "report.json").read_text())
    assert set(data["audits"]) == {str(linear_run), "lqg"}
    assert data["evaluation"]["episodes"] == 2
    md = (out / "report.md").read_text()
    assert "![" in md and "lqg" in md and "At v = 40 m/s" in md and "- Trim:" in md
    # linear audit vs measured: both controllers, both excitations, table and figure
    assert "## Linear audit vs measured" in md and "margins_vs_linear.png" in names
    pts = data["margins"]["points"]
    assert {(p["controller"], p["excitation"]) for p in pts} == {
        (c, e) for c in (str(linear_run), "lqg") for e in (0.01, 1.0)
    }
    assert all(p["verdict"] == "linear audit confirmed" for p in pts)  # both are linear
    # nothing is overwritten
    with pytest.raises(ValueError, match="--out"):
        write_comparison(cmp, out)


def test_report_cli_bad_input_exits_2(tmp_path: Path, capsys) -> None:
    assert main(["report", "nosuchcontroller", "--out", str(tmp_path / "r")]) == 2
    assert "nosuchcontroller" in capsys.readouterr().err
    assert main(["report", "case1", "--mu", "1.5", "--out", str(tmp_path / "r")]) == 2
    assert "mu" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_registered_design_in_report_grid_matches_audit() -> None:
    c = get_controller("case2")
    cmp_grid = audit_grid(c, **GRID)
    assert len(cmp_grid.points) == 4


def test_audit_of_a_run_directory_adds_trim_and_validity(linear_run: Path, capsys) -> None:
    rc = main(["audit", str(linear_run), "--v", "10", "--mu", "1", "--actuator-hz", "5", "--json"])
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert {"points", "summary", "trim", "validity"} <= set(data)
    assert data["trim"]["trim_rad"] == pytest.approx(0.0, abs=1e-9)
    assert data["validity"]["v"] == 10.0
    # an exactly linear policy: the linearization is the policy for small steps; it parts
    # only where VecNormalize's clip (|dy_S| > 10 x 0.15 m) saturates the observation
    small = data["validity"]["comparisons"][0]
    assert small["fraction"] == pytest.approx(0.01)
    assert small["deviation"] < 1e-4
    assert data["validity"]["parting_fraction"] > 0.1


def test_report_crosscheck_section(tmp_path: Path, monkeypatch) -> None:
    """``--crosscheck`` adds the highway-env section, its figures and its JSON, with the
    same episodes' numbers as :func:`studies.crosscheck.crosscheck` gives alone (the
    linearity sweep shortened to one speed and two amplitudes to keep the test short)."""
    import studies.crosscheck as cc

    full = cc.linearity_sweep
    monkeypatch.setattr(
        cc,
        "linearity_sweep",
        lambda c, progress=False: full(
            c, speeds=(40.0,), curve_scales=(1.0, 2.0), steer_deg=(1.0,)
        ),
    )
    kw = {"v_range": (40.0, 40.0), "episode_steps": 200, "event_time_range": (0.5, 3.0)}
    cmp = compare(
        ["lqg"],
        episodes=1,
        seed=3,
        v=(40.0,),
        mu=(1.0,),
        actuator_hz=(5.0,),
        focus=(40.0, 1.0, 5.0),
        eval_overrides=kw,
        progress=False,
        margins=False,
        crosscheck=True,
    )
    alone = cc.crosscheck(["lqg"], "nominal", 1, 3, progress=False, **kw)
    out = write_comparison(cmp, tmp_path / "report")
    md = (out / "report.md").read_text()
    assert "Cross-check on highway-env's nonlinear vehicle" in md
    data = json.loads((out / "report.json").read_text())
    assert data["crosscheck"]["summary"] == alone.to_json()["summary"]
    assert any(p.suffix == ".png" and "cross" in p.name for p in out.iterdir())


def test_report_crosscheck_refuses_an_unsupported_scenario_before_any_audit(monkeypatch):
    import studies.compare as sc

    def no_audit(*a, **k):
        raise AssertionError("audit ran before the scenario was checked")

    monkeypatch.setattr(sc, "audit_grid", no_audit)
    with pytest.raises(ValueError, match="outside LaneKeepHighway-v0's support"):
        compare(
            ["lqg"],
            episodes=1,
            eval_overrides={"v_range": (1.0, 1.0)},
            progress=False,
            margins=False,
            crosscheck=True,
        )


def test_heat_maps_share_one_colour_scale_across_controllers() -> None:
    """An 8° phase margin and a 45° one must not look alike: every panel of a heat map uses
    the range of the finite values over all controllers."""
    import matplotlib.pyplot as plt

    from studies.compare_plots import grid_heatmap_plot

    grids = {
        name: audit_grid(get_controller(name), [20.0, 40.0], [0.5, 1.0], [5.0])
        for name in ("lqg", "case2")
    }
    fig, axes = grid_heatmap_plot(grids, "phase_margin_deg")
    images = [ax.images[0] for ax in axes.flat if ax.images]
    assert len(images) == 2
    values = [
        min(p.phase_margin_deg for p in g.points if p.v == v and p.mu == mu)
        for g in grids.values()
        for v in (20.0, 40.0)
        for mu in (0.5, 1.0)
    ]
    finite = [x for x in values if np.isfinite(x)]
    for im in images:
        assert im.get_clim() == pytest.approx((min(finite), max(finite)))
    plt.close(fig)

"""``lanekeep evaluate`` end to end: table, report directory (atomic), JSON, bad arguments,
run directories, and the registered classical designs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from studies.cli import main
from studies.evaluate import evaluate

FAST = ["case1", "lqg"]  # registered designs without gain-schedule tuning at start-up


def test_cli_end_to_end_table_report_and_json(tmp_path: Path):
    out = tmp_path / "ev"
    cmd = [
        sys.executable,
        "-m",
        "studies.cli",
        "evaluate",
        *FAST,
        "--episodes",
        "3",
        "--seed",
        "4",
        "--out",
        str(out),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=Path.cwd())
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "3 episodes, seeds 4..6" in lines[0] and "0.15 m" in lines[0]
    assert lines[1].split()[:2] == ["controller", "d_S"]
    rows = {ln.split()[0]: ln.split() for ln in lines[2:4]}
    assert set(rows) == set(FAST) and rows["case1"][1] == "16.9"
    assert "evaluate" in proc.stderr  # the progress bar
    assert sorted(p.name for p in out.iterdir())[:2] == ["evaluation.json", "report.md"]
    assert list(out.glob("worst_episode_*.png"))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ev.")]  # no temp left
    data = json.loads((out / "evaluation.json").read_text())
    ref = evaluate(FAST, "nominal", 3, 4, progress=False).to_json()
    assert data == json.loads(json.dumps(ref))  # same numbers in-process: reproducible
    md = (out / "report.md").read_text()
    assert "| case1 | 16.9 |" in md and "worst_episode_" in md
    peak = ref["summary"]["lqg"]["mean"]["peak_dy_m"]
    assert f"{peak:.3f}" in rows["lqg"]


def test_cli_json_output(capsys):
    assert main(["evaluate", "lqg", "--episodes", "2", "--json", "--no-progress"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["episodes"] == 2 and data["controllers"] == ["lqg"]
    assert len(data["per_episode"]["lqg"]) == 2 and data["dy_limit_m"] == 0.15


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["no_such_design"], "unknown controller 'no_such_design'"),
        (["lqg", "--episodes", "0"], "--episodes must be >= 1, got 0"),
        (["lqg", "--seed", "-3"], "--seed must be >= 0"),
        (["lqg", "--scenario", "bumpy"], "scenario must be one of"),
        (["lqg", "--cvar-alpha", "2"], "cvar_alpha must lie in (0, 1]"),
    ],
)
def test_cli_bad_arguments_exit_2(argv, message, capsys, tmp_path):
    out = tmp_path / "never"
    assert main(["evaluate", *argv, "--no-progress", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lanekeep evaluate: error: ") and message in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_cli_refuses_non_empty_out_and_directory_without_config(tmp_path, capsys):
    out = tmp_path / "full"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert main(["evaluate", "lqg", "--episodes", "1", "--out", str(out)]) == 2
    assert "not an empty directory" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    assert main(["evaluate", str(out), "--episodes", "1"]) == 2
    assert "without config.yml" in capsys.readouterr().err


def test_corrupt_run_directory_is_resolved_as_learned_policy(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yml").write_text("algo: [unclosed\n")
    assert main(["evaluate", str(run), "--episodes", "1"]) == 2
    assert "corrupt run config" in capsys.readouterr().err


def test_report_failure_leaves_nothing(tmp_path, monkeypatch):
    import studies.evaluate_plots as ep
    from studies.evaluate_report import write_report
    from studies.resolve import resolve_controller

    ctrls = [resolve_controller("lqg")]
    result = evaluate(
        ctrls, "nominal", 1, 0, progress=False, episode_steps=250, event_time_range=(0.5, 4.0)
    )

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(ep, "episode_plot", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        write_report(result, ctrls, tmp_path / "rep")
    assert not list(tmp_path.iterdir())
    with pytest.raises(ValueError, match="do not match"):
        write_report(result, [resolve_controller("case1")], tmp_path / "rep")


@pytest.mark.xdist_group("gain_schedules")  # see tests/test_classical.py
def test_registered_classical_designs_run():
    from classical.designs import DESIGN_NAMES

    r = evaluate(
        list(DESIGN_NAMES),
        "nominal",
        1,
        0,
        progress=False,
        episode_steps=300,
        event_time_range=(0.5, 4.0),
        lane_margin=5.0,
    )
    assert r.controllers == list(DESIGN_NAMES)
    for name in DESIGN_NAMES:
        m = r.per_episode[name][0]
        assert m.steps > 0 and m.peak_dy_m > 0 and m.rms_ay > 0
    assert r.summary["case1"].geometry.d_s == 16.9


@pytest.mark.slow
def test_learned_run_directory_evaluates(tmp_path: Path):
    run = tmp_path / "run"
    train = [
        "train",
        "--algo",
        "ppo",
        "--scenario",
        "nominal",
        "--preset",
        "small",
        "--steps",
        "1024",
        "--seed",
        "1",
        "--n-envs",
        "1",
        "--eval-freq",
        "512",
        "--eval-episodes",
        "1",
        "--no-progress",
        "--env-kwargs",
        "episode_steps:200",
        "event_time_range:[0.5, 3.0]",
        "--out",
        str(run),
    ]
    assert main(train) == 0
    r = evaluate(
        [str(run), "lqg"],
        "nominal",
        2,
        0,
        progress=False,
        episode_steps=200,
        event_time_range=(0.5, 3.0),
    )
    assert r.controllers == [str(run), "lqg"]
    assert r.per_episode[str(run)][0].steps > 0


def test_cli_env_kwargs_fix_the_speed(capsys):
    """--env-kwargs as for `lanekeep train`: v_range:[40,40] evaluates at one speed."""
    argv = [
        "evaluate",
        "lqg",
        "--episodes",
        "2",
        "--json",
        "--no-progress",
        "--env-kwargs",
        "v_range:[40,40]",
    ]
    assert main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["scenario"]["v_range"] == [40.0, 40.0]
    assert [r["v0"] for r in d["draws"]] == [40.0, 40.0]
    assert main(["evaluate", "lqg", "--episodes", "1", "--env-kwargs", "nope:1"]) == 2
    assert "nope" in capsys.readouterr().err


def test_a_missing_run_directory_is_named_as_a_path(tmp_path, capsys):
    missing = tmp_path / "no_such_run"
    assert main(["evaluate", str(missing), "--episodes", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"CONTROLLER '{missing}': no such run directory" in err and "known:" not in err
    assert main(["evaluate", "no_such_design", "--episodes", "1", "--no-progress"]) == 2
    assert "unknown controller 'no_such_design'; known: case1" in capsys.readouterr().err

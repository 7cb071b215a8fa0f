"""``lanekeep audit`` command line: arguments, exit codes, JSON, report directory."""

from __future__ import annotations

import json

import control as ct
import pytest

import studies.resolve
from lanekeep_env.controller import LTIController
from lanekeep_env.params import SensorGeometry
from studies.cli import main
from studies.resolve import controller_geometry, resolve_controller


def _case1() -> LTIController:
    c = LTIController("p_case1", ("dy_S",), lambda v: ct.tf(-0.03, 1), description="P, Case I")
    c.required_geometry = SensorGeometry(d_s=16.9)
    return c


@pytest.fixture
def fake_registry(monkeypatch):
    def resolve(spec):
        if spec == "p_case1":
            return _case1()
        raise ValueError(f"unknown controller {spec!r}; known: p_case1")

    monkeypatch.setattr(studies.resolve, "resolve_controller", resolve)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--v", "-1"], "v (speed)"),
        (["--mu", "1.5"], "mu (road adhesion)"),
        (["--actuator-hz", "0"], "actuator_hz"),
        (["--v", ""], "v: the grid list is empty"),
    ],
)
def test_bad_grid_exit_2(fake_registry, capsys, args, needle):
    assert main(["audit", "p_case1", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lanekeep audit: error:") and needle in err
    assert len(err.strip().splitlines()) == 1


def test_unknown_controller_exit_2(capsys):
    assert main(["audit", "no_such_controller", "--v", "40", "--mu", "1"]) == 2
    err = capsys.readouterr().err
    assert "unknown controller 'no_such_controller'" in err


def test_non_numeric_list_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["audit", "p_case1", "--v", "a,b"])
    assert exc.value.code == 2
    assert "comma-separated numbers" in capsys.readouterr().err


def test_json_output_and_geometry(fake_registry, capsys):
    assert (
        main(["audit", "p_case1", "--v", "20,40", "--mu", "1", "--actuator-hz", "10", "--json"])
        == 0
    )
    d = json.loads(capsys.readouterr().out)
    assert d["controller"] == "p_case1"
    assert d["geometry"]["d_s"] == 16.9
    assert [p["v"] for p in d["points"]] == [20.0, 40.0]
    assert d["summary"]["stable"]["total"] == 2
    # --d-s overrides the controller's geometry
    assert (
        main(
            [
                "audit",
                "p_case1",
                "--v",
                "40",
                "--mu",
                "1",
                "--actuator-hz",
                "10",
                "--d-s",
                "1.96",
                "--json",
            ]
        )
        == 0
    )
    d2 = json.loads(capsys.readouterr().out)
    assert d2["geometry"]["d_s"] == 1.96
    assert d2["points"][0]["gain_margin_db"] != d["points"][1]["gain_margin_db"]


def test_report_directory(fake_registry, tmp_path, capsys):
    out = tmp_path / "rep"
    assert (
        main(
            [
                "audit",
                "p_case1",
                "--v",
                "10,40",
                "--mu",
                "0.5,1",
                "--actuator-hz",
                "5",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    names = {p.name for p in out.iterdir()}
    assert {
        "report.md",
        "audit.json",
        "bode.png",
        "nyquist.png",
        "poles.png",
        "h_bound.png",
        "step.png",
    } <= names
    text = (out / "report.md").read_text()
    assert "# Loop audit: `p_case1`" in text and "| v | mu |" in text
    assert json.loads((out / "audit.json").read_text())["summary"]["all"]["total"] == 4
    assert "stable" in capsys.readouterr().out
    # refuses to overwrite, leaves no temporary directory behind
    assert main(["audit", "p_case1", "--v", "40", "--mu", "1", "--out", str(out)]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_resolve_and_geometry_attributes():
    with pytest.raises(ValueError, match="unknown controller"):
        resolve_controller("no_such_controller")
    c = _case1()
    assert controller_geometry(c).d_s == 16.9
    assert controller_geometry(c, d_s=5.0).d_s == 5.0
    plain = LTIController("x", ("dy_S",), lambda v: ct.tf(-0.03, 1))
    assert controller_geometry(plain) == SensorGeometry()
    plain.d_s = 7.0
    assert controller_geometry(plain).d_s == 7.0

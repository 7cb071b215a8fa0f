"""``lanekeep plant`` end to end, through the console entry point."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from lanekeep_env.analysis import analyse_plant


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "studies.cli", *args], capture_output=True, text=True, check=False
    )


def test_plant_json_matches_library() -> None:
    out = _run("plant", "--v", "40", "--mu", "0.5", "--d-s", "2.0", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    ref = analyse_plant(40.0, 0.5, 2.0)
    assert data["D_p"] == pytest.approx(ref.D_p)
    assert data["d_S0"] == pytest.approx(ref.d_S0)
    assert data["max_phase_lag_V_S_deg"] == pytest.approx(ref.max_phase_lag_V_S_deg)
    assert len(data["zeros_V_S"]) == 2 and len(data["zeros_V_S"][0]) == 2


def test_plant_text_output() -> None:
    out = _run("plant", "--v", "20")
    assert out.returncode == 0
    assert "D_p" in out.stdout and "d_S0" in out.stdout


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (["--v", "-3"], "v (speed)"),
        (["--mu", "1.5"], "mu"),
        (["--mu", "nan"], "mu"),
        (["--v", "abc"], "--v"),
    ],
)
def test_plant_bad_arguments_exit_2_with_one_line(args: list[str], word: str) -> None:
    out = _run("plant", *args)
    assert out.returncode == 2
    assert word in out.stderr
    assert out.stdout == ""


def test_help_lists_every_option() -> None:
    out = _run("plant", "--help")
    assert out.returncode == 0
    for opt in ("--v", "--mu", "--d-s", "--json"):
        assert opt in out.stdout

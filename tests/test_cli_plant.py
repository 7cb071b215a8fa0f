"""``lanekeep plant`` end to end: once through the console entry point (a new interpreter, as
a user runs it), the other cases through :func:`studies.cli.main` in this process (the same
code after the interpreter start, without paying 2 s of imports each)."""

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


def _main(capsys, *args: str) -> tuple[int, str, str]:
    """``main(args)`` -> (exit code, stdout, stderr); argparse's SystemExit as its code."""
    from studies.cli import main

    capsys.readouterr()
    try:
        code = main(list(args))
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_plant_json_matches_library() -> None:
    out = _run("plant", "--v", "40", "--mu", "0.5", "--d-s", "2.0", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    ref = analyse_plant(40.0, 0.5, 2.0)
    assert data["D_p"] == pytest.approx(ref.D_p)
    assert data["d_S0"] == pytest.approx(ref.d_S0)
    assert data["max_phase_lag_V_S_deg"] == pytest.approx(ref.max_phase_lag_V_S_deg)
    assert len(data["zeros_V_S"]) == 2 and len(data["zeros_V_S"][0]) == 2


def test_plant_text_output(capsys) -> None:
    code, out, _ = _main(capsys, "plant", "--v", "20")
    assert code == 0
    assert "D_p" in out and "d_S0" in out


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (["--v", "-3"], "v (speed)"),
        (["--mu", "1.5"], "mu"),
        (["--mu", "nan"], "mu"),
        (["--v", "abc"], "--v"),
    ],
)
def test_plant_bad_arguments_exit_2_with_one_line(capsys, args: list[str], word: str) -> None:
    code, out, err = _main(capsys, "plant", *args)
    assert code == 2
    assert word in err
    assert out == ""


def test_help_lists_every_option(capsys) -> None:
    code, out, _ = _main(capsys, "plant", "--help")
    assert code == 0
    for opt in ("--v", "--mu", "--d-s", "--json"):
        assert opt in out

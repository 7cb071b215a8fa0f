"""Resume never damages a run: a finished run is left alone, a conflicting flag is refused
(naming it and the run's value), a run killed after its last checkpoint is finished, and a
second writer of a run directory (two processes) is refused while the first is intact."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from run_helpers import PPO_ARGS, snapshot

from agents.run_lock import lock_path
from studies.cli import main

ARGS = PPO_ARGS
_snapshot = snapshot


@pytest.fixture
def run(ppo_run: Path, tmp_path: Path) -> Path:
    """A copy of the session's finished tiny run (conftest.ppo_run)."""
    copy = tmp_path / "run"
    shutil.copytree(ppo_run, copy)
    return copy


@pytest.mark.parametrize("steps", [None, "2048", "1000"])
def test_resume_of_a_finished_run_does_nothing(run: Path, steps, capsys) -> None:
    before = _snapshot(run)
    extra = [] if steps is None else ["--steps", steps]
    assert main(["train", "--resume", "--out", str(run), "--no-progress", *extra]) == 0
    out = capsys.readouterr()
    assert "is already complete at 2048 steps" in out.err and "nothing to do" in out.err
    assert "trained" not in out.out
    assert _snapshot(run) == before


CONFLICTS = [
    (["--algo", "sac"], "--algo sac", "--algo ppo"),
    (["--preset", "reference"], "--preset reference", "--preset small"),
    (["--scenario", "train"], "--scenario train", "--scenario nominal"),
    (["--seed", "4"], "--seed 4", "--seed 3"),
    (["--n-envs", "4"], "--n-envs 4", "--n-envs 2"),
    (["--vec-env", "dummy"], "--vec-env dummy", "--vec-env batched"),
    (["--eval-episodes", "3"], "--eval-episodes 3", "--eval-episodes 2"),
    (["--params", "learning_rate:0.1"], "--params learning_rate:0.1", "learning_rate: 0.0003"),
    (["--env-kwargs", "episode_steps:300"], "--env-kwargs episode_steps:300", "episode_steps: 200"),
]


@pytest.mark.parametrize(("flags", "given", "saved"), CONFLICTS, ids=[c[1] for c in CONFLICTS])
def test_resume_refuses_a_conflicting_flag(run: Path, flags, given, saved, capsys) -> None:
    before = _snapshot(run)
    args = ["train", "--resume", "--out", str(run), "--steps", "4096", "--no-progress", *flags]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and given in err and saved in err, err
    assert _snapshot(run) == before


def test_resume_accepts_flags_equal_to_the_run(run: Path, capsys) -> None:
    args = [
        "train",
        "--resume",
        "--out",
        str(run),
        "--no-progress",
        "--algo",
        "ppo",
        "--seed",
        "3",
        "--env-kwargs",
        "episode_steps:200",
    ]
    assert main(args) == 0
    assert "nothing to do" in capsys.readouterr().err


def test_resume_finishes_a_run_killed_after_its_last_checkpoint(run: Path, capsys) -> None:
    (run / "summary.json").unlink()  # killed between the last checkpoint and the summary
    first = json.loads((run / "versions.json").read_text())
    assert main(["train", "--resume", "--out", str(run), "--no-progress"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] == 2048 and summary["final_eval"]["episodes"] == 2
    # the resume is recorded with its versions; the same process: nothing differs
    record = json.loads((run / "versions.json").read_text())
    assert [r["steps"] for r in record.pop("resumed")] == [2048] and record == first
    assert "warning: resuming" not in capsys.readouterr().err


def test_a_resume_on_other_hardware_is_recorded_and_warned(run: Path, capsys) -> None:
    (run / "summary.json").unlink()
    path = run / "versions.json"
    record = json.loads(path.read_text())
    record["hardware"]["cpu"] = {"model": "another CPU"}  # as if started on another machine
    record["torch"] = "0.0"
    path.write_text(json.dumps(record))
    assert main(["train", "--resume", "--out", str(run), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "warning: resuming" in err and "torch, hardware.cpu;" in err, err
    resumed = json.loads(path.read_text())["resumed"]
    assert len(resumed) == 1 and resumed[0]["hardware"]["cpu"] != {"model": "another CPU"}


def _start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "studies.cli", *args],
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _wait_for(cond, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not cond():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(0.05)


def test_a_second_writer_is_refused_and_the_run_stays_intact(tmp_path: Path) -> None:
    out = tmp_path / "run"
    long = [a if a != "2048" else "200000" for a in ARGS]
    first = _start([*long, "--out", str(out)])
    try:
        _wait_for(lambda: (out / "config.yml").is_file(), first)
        # a new run with another seed into the same directory, and a concurrent resume (both
        # started at once: each is refused while the first holds the lock)
        second = _start([*ARGS[:-4], "--seed", "9", "--out", str(out)])
        third = _start(["train", "--resume", "--out", str(out), "--no-progress"])
        _, err2 = second.communicate(timeout=120)
        _, err3 = third.communicate(timeout=120)
        assert first.poll() is None  # the first writer still runs
        assert second.returncode == 2
        assert f"another lanekeep process (pid {first.pid})" in err2
        assert len(err2.strip().splitlines()) == 1
        assert third.returncode == 2 and "another lanekeep process" in err3
    finally:
        first.send_signal(signal.SIGTERM)
        _out, err = first.communicate(timeout=120)
    assert first.returncode == 143, err
    cfg = yaml.safe_load((out / "config.yml").read_text())
    assert cfg["seed"] == 3 and cfg["steps"] == 200000  # the first writer's, untouched
    assert not (out / "summary.json").exists() and list((out / "checkpoints").glob("*.zip"))


def test_a_killed_writer_leaves_no_stuck_lock(tmp_path: Path) -> None:
    out = tmp_path / "run"
    long = [a if a != "2048" else "200000" for a in ARGS]
    first = _start([*long, "--out", str(out)])
    _wait_for(lambda: (out / "config.yml").is_file(), first)
    first.send_signal(signal.SIGKILL)
    first.communicate(timeout=60)
    assert lock_path(out).exists()  # the file may stay; the kernel dropped the lock
    # the resume takes the lock (it finds no checkpoint, or the last periodic one)
    assert main(["train", "--resume", "--out", str(out), "--steps", "1024", "--no-progress"]) == 0
    assert json.loads((out / "summary.json").read_text())["steps"] >= 1024
    assert os.path.getsize(lock_path(out)) == 0  # released: no holder recorded

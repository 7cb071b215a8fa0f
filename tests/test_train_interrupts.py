"""SIGINT, SIGTERM and SIGKILL mid-training, then ``--resume``: the run's files afterwards
have monotonic CSVs with one line ending, TensorBoard segments that do not overlap, and
no more checkpoints than the preset keeps."""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

from agents.run_dir import checkpoint_steps
from studies.cli import main

ARGS = [
    "train",
    "--algo",
    "ppo",
    "--scenario",
    "nominal",
    "--preset",
    "small",
    "--steps",
    "8192",
    "--seed",
    "5",
    "--n-envs",
    "2",
    "--eval-freq",
    "1024",
    "--eval-episodes",
    "1",
    "--no-progress",
    "--env-kwargs",
    "episode_steps:200",
    "event_time_range:[0.5, 3.0]",
]


def _tb_steps(run: Path) -> dict[int, list[int]]:
    """Segment start (``tb/from_N_steps``) -> the steps of its scalar events."""
    out: dict[int, list[int]] = {}
    for seg in sorted((run / "tb").glob("from_*_steps")):
        n = int(seg.name.split("_")[1])
        steps = []
        for f in sorted(seg.glob("events.out.tfevents.*")):
            steps += [e.step for e in EventFileLoader(str(f)).Load() if e.HasField("summary")]
        out[n] = steps
    return out


@pytest.mark.parametrize(
    "sig",
    [
        pytest.param(signal.SIGINT, id="SIGINT"),
        # the same handler as SIGINT (agents.train): with the slow tests
        pytest.param(signal.SIGTERM, id="SIGTERM", marks=pytest.mark.slow),
        pytest.param(signal.SIGKILL, id="SIGKILL"),
    ],
)
def test_signal_then_resume_leaves_consistent_files(tmp_path: Path, sig: int) -> None:
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "studies.cli", *ARGS, "--out", str(run)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.monotonic()
    while not any(s >= 2048 for s in checkpoint_steps(run)):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 120
        time.sleep(0.02)
    time.sleep(0.3)  # mid-way between checkpoints: the log rows after the last are lost
    proc.send_signal(sig)
    _out, err = proc.communicate(timeout=120)
    assert (
        proc.returncode
        == {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGKILL: -signal.SIGKILL}[sig]
    ), err
    assert not (run / "summary.json").exists()
    assert main(["train", "--resume", "--out", str(run), "--no-progress"]) == 0
    assert json.loads((run / "summary.json").read_text())["steps"] >= 8192

    for name in ("eval.csv", "episodes.csv"):
        raw = (run / name).read_bytes()
        assert b"\r" not in raw, name
        steps = [float(line.split(b",")[0]) for line in raw.splitlines()[1:]]
        assert steps == sorted(steps), name
    ev = [float(line.split(",")[0]) for line in (run / "eval.csv").read_text().splitlines()[1:]]
    assert len(ev) == len(set(ev))  # one evaluation per step count
    segments = _tb_steps(run)
    assert len(segments) >= 2
    starts = sorted(segments)
    for a, b in itertools.pairwise(starts):
        assert all(s <= b for s in segments[a]), f"segment from {a} overlaps the one from {b}"
        assert all(s > b for s in segments[b])
    assert len(checkpoint_steps(run)) <= 3  # keep_checkpoints: 3 (the preset's default)
    assert (run / "best" / "model.zip").is_file()

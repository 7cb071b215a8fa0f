"""Test-process settings and session fixtures shared by the test files.

One thread per library in every test process: pytest-xdist runs one worker per core, so
torch's OpenMP threads and OpenBLAS's threads of two workers would oversubscribe the cores
and spin (on 2 cores, one run each: 228 s with them, 188 s with one thread). Set here,
before numpy or torch load in the worker, and inherited by the processes the tests start;
a test that needs a threaded BLAS (tests/test_blas_threads.py) removes them for its child.

``ppo_run``: one tiny PPO run directory (``run_helpers.PPO_ARGS``: 2048 steps, 2 envs), trained
once per test process (each xdist worker) instead of once per file. Tests read it; a test
that writes into a run copies it first (``shutil.copytree``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest  # neither imports numpy
from run_helpers import PPO_ARGS

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


@pytest.fixture(scope="session")
def ppo_run(tmp_path_factory) -> Path:
    from studies.cli import main

    out = tmp_path_factory.mktemp("ppo") / "run"
    assert main([*PPO_ARGS, "--out", str(out)]) == 0
    return out

"""The env's and the audit's small linear algebra runs on one BLAS thread (lanekeep_env/blas.py)
whatever the caller's setting, and the caller's setting is restored after it.

Checked in a fresh interpreter with no ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` (the
test process may have them set), by reading ``threadpoolctl.threadpool_info()`` from inside
the calls: ``scipy.linalg.expm`` of the env's exact discretization (reached through
``gym.make(...).reset()``) and ``control.stability_margins`` of the audit.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

SCRIPT = r"""
import json
import control, scipy.linalg
from threadpoolctl import threadpool_info

def blas_threads():
    return sorted({d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"})

seen = {"expm": [], "stability_margins": []}
def spy(name, fn):
    def inner(*a, **k):
        seen[name].append(blas_threads())
        return fn(*a, **k)
    return inner

scipy.linalg.expm = spy("expm", scipy.linalg.expm)
control.stability_margins = spy("stability_margins", control.stability_margins)

import gymnasium as gym
import lanekeep_env  # noqa: F401
from classical.registry import get_controller
from studies.audit import audit_point

before = blas_threads()
env = gym.make("lanekeep/LaneKeep-v0")
env.reset(seed=0)
audit_point(get_controller("case1"), 40.0, 0.5, 5.0)
print(json.dumps({"before": before, "after": blas_threads(), **seen}))
"""


def test_small_linear_algebra_runs_on_one_blas_thread():
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    }
    res = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    r = json.loads(res.stdout.strip().splitlines()[-1])
    # the caller's BLAS runs threaded (this machine has >= 2 cores): the check can fail
    assert max(r["before"]) >= 2, r
    assert r["expm"] and r["stability_margins"], r  # the spies were reached
    assert all(t == [1] for t in r["expm"] + r["stability_margins"]), r
    assert r["after"] == r["before"], r  # the caller's setting restored

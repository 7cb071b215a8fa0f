"""A user's plain script against the same script with ``OPENBLAS_NUM_THREADS=1``.

Run from the repository root::

    .venv/bin/python benchmarks/blas_threads.py [--rounds 5] [--episodes 20] [--scenario train]

The script is what a user writes with no environment variable set:
``gym.make("lanekeep/LaneKeep-v0", scenario=...)``, then episodes of ``reset`` and ``step``
with random actions drawn beforehand, and one ``audit_point`` of the Case I design. Each
round runs it twice in fresh interpreters, once as is and once with
``OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1``, the order alternating between rounds. Each
child prints the median time of a ``reset`` (a new v, mu and actuator bandwidth each: the
exact discretization, a matrix exponential), its env steps per second over the episodes
(resets included) and the median time of three audit points (after one untimed). The last
line gives, per figure, the median over rounds of plain / limited (speed ratio: >= 1 means
the plain script is as fast; target >= 0.9), with the machine and the BLAS libraries.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys

CHILD = r"""
import json, sys, time
import numpy as np
import gymnasium as gym
import lanekeep_env  # noqa: F401
from classical.registry import get_controller
from studies.audit import audit_point
from threadpoolctl import threadpool_info

scenario, episodes = sys.argv[1], int(sys.argv[2])
env = gym.make("lanekeep/LaneKeep-v0", scenario=scenario)
env.reset(seed=0)  # the kernel's first load (numba cache) is not timed
actions = np.random.default_rng(0).uniform(-1, 1, (100_000, 1)).astype(np.float32)
resets, steps, k = [], 0, 0
t0 = time.perf_counter()
for ep in range(episodes):
    r0 = time.perf_counter()
    env.reset(seed=ep + 1, options={"v0": 20.0 + ep * 0.37, "mu0": 0.5 + ep * 0.013,
                                    "bandwidth_hz": 5.0 + ep * 0.11})
    resets.append(time.perf_counter() - r0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(actions[k % len(actions)])
        k += 1
        done = term or trunc
    steps = k
wall = time.perf_counter() - t0
c = get_controller("case1")
audit_point(c, 30.0, 1.0, 10.0)  # first call: lazy imports and caches, not timed
times = []
for mu in (0.5, 0.6, 0.7):
    a0 = time.perf_counter()
    audit_point(c, 40.0, mu, 5.0)
    times.append(time.perf_counter() - a0)
audit = float(np.median(times))
blas = sorted({(d["internal_api"], d.get("architecture"), d["num_threads"])
               for d in threadpool_info() if d["user_api"] == "blas"})
print(json.dumps({"reset_ms": 1e3 * float(np.median(resets)), "steps_per_s": steps / wall,
                  "audit_point_ms": 1e3 * audit, "blas_outside_calls": blas}))
"""

FIGURES = {"reset_ms": False, "steps_per_s": True, "audit_point_ms": False}  # higher is better?


def _run(limited: bool, scenario: str, episodes: int) -> dict:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    }
    if limited:
        env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    res = subprocess.run(
        [sys.executable, "-c", CHILD, scenario, str(episodes)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--scenario", default="train")
    args = ap.parse_args(argv)
    ratios: dict[str, list[float]] = {k: [] for k in FIGURES}
    for r in range(args.rounds):
        order = (False, True) if r % 2 == 0 else (True, False)
        out = {lim: _run(lim, args.scenario, args.episodes) for lim in order}
        plain, lim = out[False], out[True]
        line = []
        for key, higher in FIGURES.items():
            ratio = plain[key] / lim[key] if higher else lim[key] / plain[key]
            ratios[key].append(ratio)
            line.append(f"{key} {plain[key]:.4g} vs {lim[key]:.4g} (x{ratio:.3f})")
        print(f"round {r + 1}: plain vs OPENBLAS_NUM_THREADS=1: " + "; ".join(line), flush=True)
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} CPUs; "
        f"python {platform.python_version()}; BLAS outside lanekeep's calls, plain script: "
        f"{plain['blas_outside_calls']}"
    )
    print(
        "speed of the plain script / the limited one (median over rounds, target >= 0.9): "
        + ", ".join(f"{k} {statistics.median(v):.3f}" for k, v in ratios.items())
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

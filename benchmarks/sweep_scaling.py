"""Benchmark: cells per hour of ``lanekeep sweep`` against the number of workers, and the
overhead of the Ray backend against the local one, on this machine.

The same spec runs three times into fresh directories: the local backend with 1 worker,
with 2 workers, and the Ray backend (a new local instance) with 2 workers. Each run is
``lanekeep sweep`` as a subprocess, timed from start to exit (Ray's start-up included), so
the figures are what a user waits for. The cells must give equal results on all three
(checked: every cell's ``evaluation.json`` and ``audit.json`` without its runtime).

The spec: PPO ``small`` x SEEDS seeds x STEPS steps (default 4 x 40 000), a 5-episode
nominal evaluation and a 2-point audit per cell, no classical design (those take seconds).

Usage::

    python benchmarks/sweep_scaling.py [--seeds 4] [--steps 10000] [--out runs/sweep_bench]

Prints the table and writes ``DIR/benchmark.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import yaml


def _cells(out: Path) -> dict[str, tuple]:
    res = {}
    for d in sorted((out / "cells").iterdir()):
        au = json.loads((d / "audit" / "audit.json").read_text())
        au.pop("runtime_s")
        res[d.name] = ((d / "evaluation" / "evaluation.json").read_text(), au)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=40_000)
    ap.add_argument("--out", type=Path, default=Path("runs/sweep_bench"))
    args = ap.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    spec = {
        "algos": ["ppo"],
        "presets": ["small"],
        "seeds": list(range(args.seeds)),
        "steps": args.steps,
        "classical": [],
        "evaluation": {"scenario": "nominal", "episodes": 5, "seed": 0},
        "audit": {"v": [40], "mu": [0.5, 1.0], "actuator_hz": [5]},
    }
    spec_path = args.out / "spec.yml"
    spec_path.write_text(yaml.safe_dump(spec))
    rows = []
    for backend, workers in (("local", 1), ("local", 2), ("ray", 2)):
        out = args.out / f"{backend}_{workers}"
        cmd = [
            sys.executable,
            "-m",
            "studies.cli",
            "sweep",
            str(spec_path),
            "--out",
            str(out),
            "--backend",
            backend,
            "--workers",
            str(workers),
            "--no-progress",
        ]
        print(f"running: {' '.join(cmd[2:])}", flush=True)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t0
        rows.append(
            {
                "backend": backend,
                "workers": workers,
                "cells": args.seeds,
                "wall_s": round(wall, 1),
                "cells_per_hour": round(args.seeds / wall * 3600, 1),
            }
        )
    ref = _cells(args.out / "local_1")
    equal = all(_cells(args.out / f"{r['backend']}_{r['workers']}") == ref for r in rows)
    base1, base2 = rows[0]["wall_s"], rows[1]["wall_s"]
    result = {
        "spec": spec,
        "rows": rows,
        "cells_equal_on_all_runs": equal,
        "speedup_2_workers": round(base1 / base2, 2),
        "ray_overhead_s": round(rows[2]["wall_s"] - base2, 1),
        "ray_overhead_fraction": round(rows[2]["wall_s"] / base2 - 1, 3),
    }
    (args.out / "benchmark.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"\n{'backend':8} {'workers':>7} {'wall [s]':>9} {'cells/hour':>11}")
    for r in rows:
        print(f"{r['backend']:8} {r['workers']:7d} {r['wall_s']:9.1f} {r['cells_per_hour']:11.1f}")
    print(
        f"2 workers vs 1: {result['speedup_2_workers']}x; Ray vs local (2 workers): "
        f"{result['ray_overhead_s']:+.1f} s ({100 * result['ray_overhead_fraction']:+.1f} %); "
        f"cells equal on all runs: {equal}"
    )
    return 0 if equal else 1


if __name__ == "__main__":
    sys.exit(main())

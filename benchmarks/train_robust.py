"""Benchmark: train a ``robust*`` (margin-aware) preset and measure every target of it.

Runs ``lanekeep train --algo ALGO --preset PRESET --seed SEED --out DIR/ALGO`` as a
subprocess (its wall time measured), then, for the run's best model:

* **env**: 20 seeded ``nominal`` episodes over the preset's speeds (``robust``: v = 40 m/s;
  ``robust_speed``: v drawn in 20-40 m/s; seeds 0-19), once with constant mu and once with
  0-2 abrupt mu steps: lane departures, peak |dy_S| (max and mean), episodes within 0.15 m;
* **audit** (python-control, :func:`studies.audit.audit_grid` of the run's linearization) on
  the points v x mu 0.5, 0.6, ..., 1 x actuator 5, 10 Hz (``robust``: v = 40, 12 points;
  ``robust_speed``: v = 20, 25, ..., 40, 60 points): stable points, worst phase margin,
  worst upper and lower gain margins, worst disk alpha, least damping (and the points where
  it is at least the car's D_p), worst ||H|| / bound (17), points passing every verdict; the
  same for ``lqg`` for comparison;
* **linearization validity**: the closed-loop parting amplitude of :mod:`agents.validity`
  (fraction of the nominal step where policy and linear loop differ by 10 %), at the worst
  disk-margin point;
* **measured margins**: ``lanekeep margins`` at 1 % and 100 % excitation (``robust``: the
  12 points; ``robust_speed``: v = 20, 30, 40), the largest relative difference to the
  linear margins.

Usage::

    python benchmarks/train_robust.py [--algos ppo] [--preset robust] [--out runs/robust]
        [--seed 0] [--skip-train] [--no-margins]

Prints the targets table and writes ``DIR/benchmark.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

MU = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
HZ = (5.0, 10.0)
#: Per preset: the audit speeds [m/s], the speeds of the measured margins and the env's
#: speed range (the speeds the preset trains on).
PRESETS = {
    "robust": {"v": (40.0,), "margins_v": (40.0,), "v_range": [40.0, 40.0]},
    "robust_speed": {
        "v": (20.0, 25.0, 30.0, 35.0, 40.0),
        "margins_v": (20.0, 30.0, 40.0),
        "v_range": [20.0, 40.0],
    },
}


def variants(preset: str) -> dict[str, dict]:
    """The env variants: constant mu and 0-2 mu steps, over the preset's speed range."""
    vr = PRESETS[preset]["v_range"]
    return {
        "constant mu": {"v_range": vr, "mu_steps": [0, 0]},
        "0-2 mu steps": {"v_range": vr, "mu_steps": [0, 2]},
    }


def train_run(algo: str, preset: str, out: Path, seed: int) -> float:
    cmd = [
        sys.executable,
        "-m",
        "studies.cli",
        "train",
        "--algo",
        algo,
        "--preset",
        preset,
        "--seed",
        str(seed),
        "--out",
        str(out),
        "--no-progress",
    ]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=Path(__file__).resolve().parents[1])
    return time.perf_counter() - t0


def env_targets(run: Path, preset: str, episodes: int) -> dict:
    from agents.callbacks import evaluate_policy
    from agents.policy import load_deployed
    from agents.run_dir import make_env

    pol = load_deployed(run, "best")
    out = {}
    for name, kw in variants(preset).items():
        env_kwargs = {**pol.config.env, **kw}
        out[name] = evaluate_policy(
            pol.action, lambda k=env_kwargs: make_env("nominal", k), list(range(episodes))
        )
    return out


def audit_targets(controller, speeds) -> dict:
    from studies.audit import audit_grid

    g = audit_grid(controller, list(speeds), MU, HZ)
    pts = g.points
    st = [p for p in pts if p.stable]
    return {
        "points": len(pts),
        "stable": len(st),
        "worst_phase_margin_deg": min(p.phase_margin_deg for p in pts),
        "worst_gain_margin_up_db": min(p.gain_margin_db for p in pts),
        "worst_gain_margin_down_db": max(p.gain_margin_lower_db for p in pts),
        "worst_disk_alpha": min(p.disk_margin_alpha for p in pts),
        "least_damping": min(p.min_damping for p in pts),
        "damping_at_least_car": sum(p.verdicts["damping"] for p in pts),
        "worst_H_ratio": max(p.H_inf / p.H_bound for p in pts),
        "all_verdicts": sum(all(p.verdicts.values()) for p in pts),
        "per_point": [p.to_json() for p in pts],
    }


def validity_target(controller, audit: dict) -> dict:
    from agents.validity import validity_study

    worst = min(audit["per_point"], key=lambda p: p["disk_margin_alpha"] or 0.0)
    lin = controller.linearization(worst["v"])
    st = validity_study(controller.policy, lin, mu=worst["mu"], bandwidth_hz=worst["actuator_hz"])
    return {
        "point": [worst["v"], worst["mu"], worst["actuator_hz"]],
        "parting_fraction": st.parting_fraction,
        "verdict": st.verdict(),
    }


def margins_target(controller, speeds) -> dict:
    from studies.measured_margins import measure_margins

    pts = measure_margins([controller], list(speeds), MU, HZ, (0.01, 1.0), progress=True)
    worst = 0.0
    for p in pts:
        for r in p.ratio.values():
            if r is not None:
                worst = max(worst, abs(r - 1.0))
    return {
        "worst_relative_difference": worst,
        "confirmed": sum(p.verdict.endswith("confirmed") for p in pts),
        "points": [p.to_json() for p in pts],
    }


def main(argv: list[str] | None = None) -> int:
    import torch

    torch.set_num_threads(1)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", nargs="+", default=["ppo"])
    p.add_argument("--preset", choices=sorted(PRESETS), default="robust")
    p.add_argument("--out", type=Path, default=Path("runs/robust"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--skip-train", action="store_true")
    p.add_argument("--no-margins", dest="margins", action="store_false")
    args = p.parse_args(argv)
    from agents.policy import LearnedController
    from classical.registry import get_controller

    speeds = PRESETS[args.preset]["v"]
    results = {"lqg": {"audit": audit_targets(get_controller("lqg"), speeds)}}
    for algo in args.algos:
        run = args.out / algo
        wall = None if args.skip_train else train_run(algo, args.preset, run, args.seed)
        summary = json.loads((run / "summary.json").read_text())
        c = LearnedController(run)
        r = {
            "run": str(run),
            "steps": summary["steps"],
            "wall_time_cli_s": wall,
            "wall_time_training_s": summary["wall_time_s"],
            "env": env_targets(run, args.preset, args.episodes),
            "audit": audit_targets(c, speeds),
        }
        r["validity"] = validity_target(c, r["audit"])
        if args.margins:
            r["margins"] = margins_target(c, PRESETS[args.preset]["margins_v"])
        results[algo] = r
    for name, r in results.items():
        a = r["audit"]
        print(f"## {name}")
        if "env" in r:
            wall = r["wall_time_cli_s"] or r["wall_time_training_s"]
            print(f"steps {r['steps']}, wall time {wall:.0f} s")
            for var, ev in r["env"].items():
                print(
                    f"env {var}: departures {ev['failures']}, max peak "
                    f"{ev['max_peak_dy_S_m']:.3f} m, mean peak {ev['mean_peak_dy_S_m']:.3f} m"
                )
        print(
            f"audit: stable {a['stable']}/{a['points']}, PM >= {a['worst_phase_margin_deg']:.1f} "
            f"deg, GM up >= {a['worst_gain_margin_up_db']:.2f} dB, GM down <= "
            f"{a['worst_gain_margin_down_db']:.2f} dB, disk alpha >= {a['worst_disk_alpha']:.3f},"
            f" damping >= {a['least_damping']:.3f} (>= car D_p at {a['damping_at_least_car']}),"
            f" ||H||/bound <= {a['worst_H_ratio']:.3f}, every verdict at {a['all_verdicts']}"
        )
        if "validity" in r:
            print(
                f"validity: closed loop parts at {r['validity']['parting_fraction']} x the "
                f"nominal step; {r['validity']['verdict']}"
            )
        if "margins" in r:
            m = r["margins"]
            print(
                f"measured margins: worst relative difference "
                f"{m['worst_relative_difference']:.3f}, confirmed "
                f"{m['confirmed']}/{len(m['points'])}"
            )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "benchmark.json").write_text(
        json.dumps(
            results,
            indent=1,
            default=lambda x: None if isinstance(x, float) and not math.isfinite(x) else str(x),
        )
        + "\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: train the ``reference`` presets and check the nominal requirement at v = 40 m/s.

For each algorithm (default PPO and SAC) this runs, as a subprocess whose wall time is
measured::

    lanekeep train --algo ALGO --scenario train --preset reference --seed 0 --out DIR/ALGO

then evaluates the run's best model (the deployed path rebuilt from the run directory,
:func:`agents.policy.load_deployed`) on the ``nominal`` scenario at v = 40 m/s (look-down
d_S = 1.96 m, mu in 0.5-1, actuator 5-10 Hz) over a fixed set of seeded episodes, once with
constant mu per episode and once with 0-2 abrupt mu steps (within 0.5-1) per episode. The
requirement: peak |dy_S| <= 0.15 m in every episode, no lane departure.

Usage::

    python benchmarks/train_reference.py [--algos ppo sac] [--out runs/reference]
        [--episodes 20] [--skip-train]

Prints a table and writes ``DIR/benchmark.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REQUIREMENT_M = 0.15
V = 40.0
#: Evaluation variants of the nominal scenario: name -> env kwargs over the run's env.
VARIANTS = {
    "nominal, v=40, constant mu": {"v_range": [V, V], "mu_steps": [0, 0]},
    "nominal, v=40, 0-2 mu steps": {"v_range": [V, V], "mu_steps": [0, 2]},
}


def train_run(algo: str, out: Path, seed: int) -> float:
    """Run ``lanekeep train`` for the reference preset; its wall time [s]."""
    cmd = [
        sys.executable, "-m", "studies.cli", "train", "--algo", algo, "--scenario", "train",
        "--preset", "reference", "--seed", str(seed), "--out", str(out), "--no-progress",
    ]  # fmt: skip
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=Path(__file__).resolve().parents[1])
    return time.perf_counter() - t0


def evaluate_run(run: Path, episodes: int) -> dict[str, dict]:
    """Peak |dy_S| and failures of the run's best model on each variant (seeds 0..N-1)."""
    from agents.callbacks import evaluate_policy
    from agents.policy import load_deployed
    from agents.train import make_env

    pol = load_deployed(run, "best")
    seeds = list(range(episodes))
    out = {}
    for name, kwargs in VARIANTS.items():
        env_kwargs = {**pol.config.env, **kwargs}
        out[name] = evaluate_policy(pol.action, lambda k=env_kwargs: make_env("nominal", k), seeds)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", nargs="+", default=["ppo", "sac"])
    p.add_argument("--out", type=Path, default=Path("runs/reference"))
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skip-train", action="store_true", help="evaluate existing runs only")
    args = p.parse_args(argv)
    if args.episodes < 20:
        raise SystemExit("--episodes must be >= 20")
    results = {}
    for algo in args.algos:
        run = args.out / algo
        wall = None
        if not args.skip_train:
            wall = train_run(algo, run, args.seed)
        summary = json.loads((run / "summary.json").read_text())
        results[algo] = {
            "run": str(run),
            "steps": summary["steps"],
            "wall_time_cli_s": wall,
            "wall_time_training_s": summary["wall_time_s"],
            "eval": evaluate_run(run, args.episodes),
        }
    header = (
        f"| algo | steps | wall time [s] | evaluation ({args.episodes} episodes) "
        "| max peak abs(dy_S) [m] | mean peak [m] | lane departures | meets 0.15 m |"
    )
    print(header)
    print("|" + "---|" * 8)
    for algo, r in results.items():
        wall = (
            r["wall_time_cli_s"] if r["wall_time_cli_s"] is not None else r["wall_time_training_s"]
        )
        for name, ev in r["eval"].items():
            ok = ev["max_peak_dy_S_m"] <= REQUIREMENT_M and ev["failures"] == 0
            print(
                f"| {algo.upper()} | {r['steps']} | {wall:.0f} | {name} | "
                f"{ev['max_peak_dy_S_m']:.3f} | {ev['mean_peak_dy_S_m']:.3f} | "
                f"{ev['failures']} | {'yes' if ok else 'no'} |"
            )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "benchmark.json").write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: train the ``reference`` presets, time them, and check the nominal requirement.

Three parts, each printed as a table (and written to ``DIR/benchmark.json``):

Training throughput (``--throughput-steps N``, PPO)
    The reference PPO preset trained for N steps without evaluations, twice in this run:
    as it was before training ran on the batched env (``DummyVecEnv`` of 4 single envs,
    ``n_steps`` 512, minibatches of 512, the 64-64 actor, :data:`BEFORE`) and as the preset
    is now. Steps per second of ``model.learn`` (``summary.json``'s ``wall_time_s``); their
    ratio is the speed-up.
Time to the requirement
    For each algorithm (default PPO and SAC), as a subprocess whose wall time is measured::

        lanekeep train --algo ALGO --scenario train --preset reference --seed 0 --out DIR/ALGO

    then the first periodic evaluation (``eval.csv``: 5 fixed-seed nominal episodes with mu
    steps) with no lane departure and max peak |dy_S| <= 0.15 m, and the training time at
    which it was done (the SB3 log ``tb/*/progress.csv``: ``time/time_elapsed`` at the
    first log row at or after that step; the time of ``model.learn``, an upper bound).
Requirement on more episodes
    The run's best model (the deployed path rebuilt from the run directory,
    :func:`agents.policy.load_deployed`) on the ``nominal`` scenario at v = 40 m/s (look-down
    d_S = 1.96 m, mu in 0.5-1, actuator 5-10 Hz) over a fixed set of seeded episodes, once
    with constant mu per episode and once with 0-2 abrupt mu steps (within 0.5-1) per
    episode. The requirement: peak |dy_S| <= 0.15 m in every episode, no lane departure.

The load average of the machine is printed before and after: other processes on the cores
slow every figure alike, so compare ratios measured in the same run.

Usage::

    python benchmarks/train_reference.py [--algos ppo sac] [--out runs/reference]
        [--episodes 20] [--skip-train] [--throughput-steps 204800]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from lanekeep_env.scenarios import get_scenario

#: The requirement [m]: the pass limit of the nominal scenario (0.15 m, section 2.2).
REQUIREMENT_M = get_scenario("nominal").pass_limit_m
V = 40.0
#: Evaluation variants of the nominal scenario: name -> env kwargs over the run's env.
VARIANTS = {
    "nominal, v=40, constant mu": {"v_range": [V, V], "mu_steps": [0, 0]},
    "nominal, v=40, 0-2 mu steps": {"v_range": [V, V], "mu_steps": [0, 2]},
}
#: The reference PPO preset as it was before training ran on the batched env (command-line
#: flags over today's preset): a DummyVecEnv of 4 envs x 512 steps, minibatches of 512,
#: learning rate 3e-4 (the minibatch size sets the gradient steps per sample), the 64-64
#: tanh actor with white exploration noise (no gSDE).
BEFORE = [
    "--vec-env",
    "dummy",
    "--n-envs",
    "4",
    "--params",
    "n_steps:512",
    "batch_size:512",
    "learning_rate:3e-4",
    "use_sde:false",
    "policy_kwargs:{net_arch: [64, 64], log_std_init: -2.0}",
]
ROOT = Path(__file__).resolve().parents[1]


def _train(algo: str, out: Path, seed: int, extra: list[str] | None = None) -> float:
    """Run ``lanekeep train`` for the reference preset; its wall time [s]."""
    cmd = [
        sys.executable,
        "-m",
        "studies.cli",
        "train",
        "--algo",
        algo,
        "--scenario",
        "train",
        "--preset",
        "reference",
        "--seed",
        str(seed),
        "--out",
        str(out),
        "--no-progress",
        *(extra or []),
    ]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT)
    return time.perf_counter() - t0


def throughput(out: Path, steps: int, seed: int) -> dict[str, dict]:
    """Steps/s of ``model.learn`` for the PPO reference preset before and now."""
    res = {}
    for name, extra in (("before (dummy, 4 envs)", BEFORE), ("now (preset)", [])):
        run = out / ("throughput_" + name.split()[0])
        shutil.rmtree(run, ignore_errors=True)
        flags = ["--steps", str(steps), "--eval-freq", str(steps + 1), "--eval-episodes", "1"]
        _train("ppo", run, seed, [*flags, *extra])
        s = json.loads((run / "summary.json").read_text())
        res[name] = {
            "steps": s["steps"],
            "n_envs": s["n_envs"],
            "vec_env": s["vec_env"],
            "learn_time_s": s["wall_time_s"],
            "steps_per_s": s["steps"] / s["wall_time_s"],
        }
    return res


def time_to_requirement(run: Path) -> dict | None:
    """Steps and training time [s] of the first evaluation meeting the requirement."""
    with (run / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    first = next(
        (
            r
            for r in rows
            if float(r["failures"]) == 0 and float(r["max_peak_dy_S_m"]) <= REQUIREMENT_M
        ),
        None,
    )
    if first is None:
        return None
    step = int(first["steps"])
    logs = sorted((run / "tb").glob("from_*_steps/progress.csv"))
    if len(logs) != 1:  # a resumed run: the clock restarts in each part
        return {"steps": step, "training_time_s": None}
    with logs[0].open() as fh:
        log = [r for r in csv.DictReader(fh) if r.get("time/total_timesteps")]
    after = [r for r in log if int(float(r["time/total_timesteps"])) >= step]
    t = float(after[0]["time/time_elapsed"]) if after else None
    return {"steps": step, "training_time_s": t}


def evaluate_run(run: Path, episodes: int) -> dict[str, dict]:
    """Peak |dy_S| and failures of the run's best model on each variant (seeds 0..N-1)."""
    from agents.callbacks import evaluate_policy_batched
    from agents.policy import load_deployed
    from lanekeep_env.vector_env import LaneKeepVectorEnv

    pol = load_deployed(run, "best")
    seeds = list(range(episodes))
    out = {}
    for name, kwargs in VARIANTS.items():
        env_kwargs = {**pol.config.env, **kwargs}
        out[name] = evaluate_policy_batched(
            pol.action, lambda n, k=env_kwargs: LaneKeepVectorEnv(n, "nominal", **k), seeds
        )
    return out


def _load() -> str:
    return "load average {:.2f} {:.2f} {:.2f} on {} CPUs".format(*os.getloadavg(), os.cpu_count())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", nargs="*", default=["ppo", "sac"], help="none: throughput only")
    p.add_argument("--out", type=Path, default=Path("runs/reference"))
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skip-train", action="store_true", help="evaluate existing runs only")
    p.add_argument(
        "--throughput-steps",
        type=int,
        default=0,
        help="also time N steps of PPO training before/now (0: skip)",
    )
    args = p.parse_args(argv)
    if args.episodes < 20:
        raise SystemExit("--episodes must be >= 20")
    if args.throughput_steps < 0:
        raise SystemExit("--throughput-steps must be >= 0")
    args.out.mkdir(parents=True, exist_ok=True)
    print(_load(), flush=True)
    results: dict = {}
    if args.throughput_steps:
        tp = results["throughput"] = throughput(args.out, args.throughput_steps, args.seed)
        print("\n| PPO reference training | envs | steps | learn time [s] | steps/s |")
        print("|---|---|---|---|---|")
        for name, r in tp.items():
            print(
                f"| {name} | {r['vec_env']} x {r['n_envs']} | {r['steps']} | "
                f"{r['learn_time_s']:.1f} | {r['steps_per_s']:,.0f} |"
            )
        ratio = tp["now (preset)"]["steps_per_s"] / tp["before (dummy, 4 envs)"]["steps_per_s"]
        results["throughput_ratio"] = ratio
        print(
            f"\nspeed-up now / before: {ratio:.2f}x (target >= 3x: "
            f"{'met' if ratio >= 3 else 'NOT met'}); {_load()}",
            flush=True,
        )
    runs = {}
    for algo in args.algos:
        run = args.out / algo
        wall = None
        if not args.skip_train:
            wall = _train(algo, run, args.seed)
        summary = json.loads((run / "summary.json").read_text())
        runs[algo] = {
            "run": str(run),
            "steps": summary["steps"],
            "n_envs": summary["n_envs"],
            "wall_time_cli_s": wall,
            "wall_time_training_s": summary["wall_time_s"],
            "time_to_requirement": time_to_requirement(run),
            "eval": evaluate_run(run, args.episodes),
        }
    results["runs"] = runs
    if runs:
        print(
            "\n| algo | steps | n_envs | wall time [s] | first evaluation meeting 0.15 m: "
            "steps | its training time [s] |"
        )
        print("|" + "---|" * 6)
        for algo, r in runs.items():
            wall = r["wall_time_cli_s"] or r["wall_time_training_s"]
            ttr = r["time_to_requirement"] or {}
            t = ttr.get("training_time_s")
            t = "-" if t is None else f"{t:.0f}"
            print(
                f"| {algo.upper()} | {r['steps']} | {r['n_envs']} | {wall:.0f} | "
                f"{ttr.get('steps', 'never')} | {t} |"
            )
        print(
            f"\n| algo | evaluation ({args.episodes} episodes) | max peak abs(dy_S) [m] | "
            f"mean peak [m] | lane departures | meets {REQUIREMENT_M:g} m |"
        )
        print("|" + "---|" * 6)
        for algo, r in runs.items():
            for name, ev in r["eval"].items():
                ok = ev["max_peak_dy_S_m"] <= REQUIREMENT_M and ev["failures"] == 0
                print(
                    f"| {algo.upper()} | {name} | {ev['max_peak_dy_S_m']:.3f} | "
                    f"{ev['mean_peak_dy_S_m']:.3f} | {ev['failures']} | "
                    f"{'yes' if ok else 'no'} |"
                )
    print(f"\n{_load()}")
    (args.out / "benchmark.json").write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Soak: at least 10^7 random vector-env steps in each scenario, counting non-finite values
and exceptions (0 of each expected).

For each scenario (``nominal``, ``extreme``, ``train``) a ``LaneKeepVectorEnv`` of N envs
(autoreset) steps with uniformly random actions in a range wider than the action space
(±2 × delta_max, so that saturation and the rate limit are exercised), drawn from a seeded
generator. Every step's observations, rewards and the ``info`` arrays are checked for
non-finite values; an exception ends the scenario and is counted. Prints one line per
scenario (steps, episodes, non-finite counts, exceptions, steps/s) and writes JSON.

Usage::

    python benchmarks/soak.py [--steps 10000000] [--n-envs 1024] [--seed 0]
        [--out runs/soak.json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from lanekeep_env.vector_env import LaneKeepVectorEnv

SCENARIOS = ("nominal", "extreme", "train")


def soak(scenario: str, steps: int, n_envs: int, seed: int) -> dict:
    env = LaneKeepVectorEnv(n_envs, scenario=scenario)
    rng = np.random.default_rng(seed)
    hi = 2.0 * float(env.single_action_space.high[0])
    result = {
        "scenario": scenario,
        "n_envs": n_envs,
        "steps": 0,
        "episodes": 0,
        "nonfinite_obs": 0,
        "nonfinite_reward": 0,
        "nonfinite_info": 0,
        "exceptions": 0,
        "first_exception": None,
    }
    t0 = time.perf_counter()
    try:
        obs, _ = env.reset(seed=seed)
        result["nonfinite_obs"] += int(np.count_nonzero(~np.isfinite(obs)))
        while result["steps"] < steps:
            actions = rng.uniform(-hi, hi, size=(n_envs, 1))
            obs, reward, term, trunc, info = env.step(actions)
            result["steps"] += n_envs
            result["episodes"] += int(np.count_nonzero(term | trunc))
            result["nonfinite_obs"] += int(np.count_nonzero(~np.isfinite(obs)))
            result["nonfinite_reward"] += int(np.count_nonzero(~np.isfinite(reward)))
            for value in info.values():
                arr = np.asarray(value)
                if arr.dtype.kind == "f":
                    result["nonfinite_info"] += int(np.count_nonzero(~np.isfinite(arr)))
    except Exception:
        result["exceptions"] += 1
        result["first_exception"] = traceback.format_exc().splitlines()[-1]
    finally:
        env.close()
    wall = time.perf_counter() - t0
    result["wall_s"] = round(wall, 1)
    result["steps_per_s"] = round(result["steps"] / wall)
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000_000, help="steps per scenario")
    ap.add_argument("--n-envs", type=int, default=1024)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/soak.json"))
    args = ap.parse_args()
    rows = []
    for k, sc in enumerate(SCENARIOS):
        r = soak(sc, args.steps, args.n_envs, args.seed + k)
        rows.append(r)
        print(
            f"{sc:8} {r['steps']:>11,} steps {r['episodes']:>8,} episodes  non-finite: obs "
            f"{r['nonfinite_obs']} reward {r['nonfinite_reward']} info {r['nonfinite_info']}"
            f"  exceptions {r['exceptions']}  {r['steps_per_s']:,} steps/s"
            + (f"  ({r['first_exception']})" if r["first_exception"] else ""),
            flush=True,
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps({"args": vars(args) | {"out": str(args.out)}, "scenarios": rows}, indent=2)
        + "\n"
    )
    bad = sum(
        r["nonfinite_obs"] + r["nonfinite_reward"] + r["nonfinite_info"] + r["exceptions"]
        for r in rows
    )
    print(f"total non-finite values and exceptions: {bad}")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())

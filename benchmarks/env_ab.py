"""A/B of this checkout's env against another checkout's, in one process.

On a shared machine whose speed changes within minutes, runs of two versions one after the
other compare the machine as much as the code. This benchmark imports the other checkout's
``lanekeep_env`` under another name and steps both in alternating blocks (the same seeds and
the same pre-drawn random actions; the vector env with autoresets, one thread; the single
env as ``gymnasium.make`` wraps it, and CartPole-v1 in the same rounds). It prints the
median steps/s of each and the median of the per-block ratios with their quartiles.

Usage (from the repository root)::

    .venv/bin/python benchmarks/env_ab.py /path/to/other/checkout [--batch-sizes 1024 4096]
        [--seconds 20] [--block 100]

for example with ``git worktree add /tmp/before <commit>``. Both versions' kernels are
compiled into a temporary numba cache (the other checkout's module name differs, and its own
cache stays untouched).
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_CACHE_DIR", tempfile.mkdtemp(prefix="lanekeep_ab_numba_"))

import argparse
import importlib
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker

OTHER = "lanekeep_other"


def _import_other(checkout: Path):
    pkg = checkout / "lanekeep_env"
    if not (pkg / "kernel.py").is_file():
        raise SystemExit(f"checkout: no lanekeep_env/kernel.py under {checkout}")
    link_dir = Path(tempfile.mkdtemp(prefix="lanekeep_ab_"))
    (link_dir / OTHER).symlink_to(pkg.resolve(), target_is_directory=True)
    sys.path.insert(0, str(link_dir))
    return (importlib.import_module(f"{OTHER}.vector_env"), importlib.import_module(f"{OTHER}.env"))


def _alternate(steppers: dict[str, Callable[[int], None]], seconds: float) -> dict[str, np.ndarray]:
    """Seconds per step of each stepper, block by block, the steppers in turn."""
    times: dict[str, list[float]] = {k: [] for k in steppers}
    t_end, k = time.perf_counter() + seconds, 0
    while time.perf_counter() < t_end:
        for name, run in steppers.items():
            t0 = time.perf_counter()
            m = run(k)
            times[name].append((time.perf_counter() - t0) / m)
        k += 1
    return {k: np.asarray(v) for k, v in times.items()}


def _stepper(env, actions: np.ndarray, steps: int, single: bool = False) -> Callable[[int], int]:
    """A block of ``steps`` steps of ``env`` (block ``k`` takes the actions from ``k steps``
    on, cyclically); a single env is reset when its episode ends."""

    def run(k: int) -> int:
        for j in range(steps):
            out = env.step(actions[(k * steps + j) % len(actions)])
            if single and (out[2] or out[3]):
                env.reset()
        return steps

    return run


def _ratio(a: np.ndarray, b: np.ndarray) -> str:
    r = a / b
    q1, q2, q3 = np.percentile(r, [25, 50, 75])
    return f"{q2:.3f} [{q1:.3f}, {q3:.3f}]"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkout", type=Path, help="root of the other checkout (version B)")
    p.add_argument("--batch-sizes", type=int, nargs="*", default=[1024, 4096])
    p.add_argument("--seconds", type=float, default=20.0, help="time per comparison [s]")
    p.add_argument("--block", type=int, default=100, help="vector env steps per block")
    args = p.parse_args(argv)
    vec_b, env_b = _import_other(args.checkout)
    import lanekeep_env.env as env_a
    import lanekeep_env.vector_env as vec_a

    print(f"A: {Path(vec_a.__file__).parent}\nB: {Path(vec_b.__file__).parent}")
    for n in args.batch_sizes:
        acts = np.random.default_rng(1).uniform(-1, 1, (16, n, 1)).astype(np.float32)
        venvs = {}
        for name, mod in (("A", vec_a), ("B", vec_b)):
            v = mod.LaneKeepVectorEnv(n, threads=1)
            v.reset(seed=0)
            for k in range(300):  # warm-up: the table of exact discretizations fills
                v.step(acts[k % 16])
            venvs[name] = v
        ra, rb = venvs["A"].step(acts[0]), venvs["B"].step(acts[0])
        same = all(np.array_equal(x, y) for x, y in zip(ra[:4], rb[:4], strict=True))
        t = _alternate({k: _stepper(v, acts, args.block) for k, v in venvs.items()}, args.seconds)
        print(
            f"vector env N={n}: A {n / np.median(t['A']):,.0f} B {n / np.median(t['B']):,.0f} "
            f"env steps/s; A/B {_ratio(t['B'], t['A'])}; same outputs: {same}",
            flush=True,
        )
        for v in venvs.values():
            v.close()

    acts1 = np.random.default_rng(0).uniform(-1, 1, (4096, 1)).astype(np.float32)
    envs = {
        "A": OrderEnforcing(PassiveEnvChecker(env_a.LaneKeepEnv())),
        "B": OrderEnforcing(PassiveEnvChecker(env_b.LaneKeepEnv())),
        "CartPole": gym.make("CartPole-v1"),
    }
    acts_cp = np.random.default_rng(0).integers(0, 2, 4096)
    for e in envs.values():
        e.reset(seed=0)

    t = _alternate(
        {
            k: _stepper(e, acts_cp if k == "CartPole" else acts1, 2000, single=True)
            for k, e in envs.items()
        },
        args.seconds,
    )
    print(
        f"single env: A {1 / np.median(t['A']):,.0f} B {1 / np.median(t['B']):,.0f} CartPole "
        f"{1 / np.median(t['CartPole']):,.0f} steps/s; A/B {_ratio(t['B'], t['A'])}; "
        f"A/CartPole {_ratio(t['CartPole'], t['A'])}; "
        f"B/CartPole {_ratio(t['CartPole'], t['B'])}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

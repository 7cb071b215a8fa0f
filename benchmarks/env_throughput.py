"""Steps per second of LaneKeep-v0 (single and batched) against CartPole-v1 and highway-env.

Run from the repository root::

    .venv/bin/python benchmarks/env_throughput.py [--seconds 3] [--repeats 3]
        [--batch-sizes 1 16 256 1024 4096 16384] [--threads 2] [--training-envs 4 64]

The last lines time the training envs of ``lanekeep train`` (``--training-envs``, the
reference PPO preset's env) with VecNormalize on top, through SB3's ``VecEnv`` interface:
``dummy`` (a ``DummyVecEnv`` of gymnasium-made single envs, how training ran before) and
``batched`` (the compiled batch through :class:`lanekeep_env.sb3_vec_env.SB3VecEnv`).

Everything runs in one process on the same machine, one after the other. Random actions
are drawn beforehand from a seeded generator (uniform in the action space) for every env,
so that the timing measures the env and not ``action_space.sample()`` (about 20 us for a
Box). Episodes are reset when they end (single envs) or autoreset (vector env). Each
measurement starts after a warm-up of the same length (the table of exact discretizations
fills during the warm-up; a new (v, mu, bandwidth) costs about 0.3 ms). Each figure is the
median of ``--repeats`` measurements; the ratios are formed from these medians of the same
run. Each figure is given twice: steps per wall-clock second and steps per CPU-second of
this process (``time.process_time``, all its threads); the latter does not count the time
other processes hold the cores (they still share its caches and memory bandwidth). ``cpu``
is the process CPU time over the wall time (up to the number of threads; less when other
processes share the cores). The first line is the time of the first reset and step (the
numba kernel: compiled on the first run on a machine, then loaded from its cache).

OpenBLAS is limited to one thread (set before numpy is imported): on a shared 2-core
machine its threading of tiny matrix products costs milliseconds per call.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time
import warnings

import gymnasium as gym
import numpy as np

import lanekeep_env  # noqa: F401  (registers lanekeep/LaneKeep-v0)


def _single_rate(
    env: gym.Env, actions: np.ndarray, seconds: float, repeats: int = 1
) -> tuple[float, float]:
    """Median steps/s and steps per CPU-second of a single env over ``repeats`` runs of
    about ``seconds`` each (after a warm-up of the same length)."""
    env.reset(seed=0)
    n_act = len(actions)
    rates, cpu_rates = [], []
    for phase in range(repeats + 1):  # warm-up, then the measurements
        steps, t0, c0 = 0, time.perf_counter(), time.process_time()
        while True:
            for _ in range(1000):
                _, _, term, trunc, _ = env.step(actions[steps % n_act])
                steps += 1
                if term or trunc:
                    env.reset()
            dt = time.perf_counter() - t0
            if dt >= seconds:
                break
        if phase:
            rates.append(steps / dt)
            cpu_rates.append(steps / (time.process_time() - c0))
    return float(np.median(rates)), float(np.median(cpu_rates))


def _vector_rate(
    num_envs: int, seconds: float, scenario: str, repeats: int, threads: int | None
) -> tuple[float, float]:
    """Median steps/s (env steps), steps per CPU-second and CPU share of the vector env."""
    venv = gym.make_vec(
        "lanekeep/LaneKeep-v0",
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        scenario=scenario,
        threads=threads,
    )
    venv.reset(seed=0)
    rates = _batched_rate(venv, num_envs, seconds, repeats)
    venv.close()
    return rates


def _batched_rate(venv, num_envs: int, seconds: float, repeats: int):
    """Median env steps/s, steps per CPU-second and CPU share of ``venv.step`` (``num_envs``
    envs, reset before) over ``repeats`` runs of about ``seconds`` (after a warm-up)."""
    actions = np.random.default_rng(1).uniform(-1, 1, (16, num_envs, 1)).astype(np.float32)
    rates, cpu_rates, cpus = [], [], []
    for phase in range(repeats + 1):  # warm-up, then the measurements
        steps, t0, c0 = 0, time.perf_counter(), time.process_time()
        while True:
            for _ in range(5):
                venv.step(actions[steps % 16])
                steps += 1
            dt = time.perf_counter() - t0
            if dt >= seconds:
                break
        if phase:
            cpu = time.process_time() - c0
            rates.append(steps * num_envs / dt)
            cpu_rates.append(steps * num_envs / cpu)
            cpus.append(cpu / dt)
    return float(np.median(rates)), float(np.median(cpu_rates)), float(np.median(cpus))


def _training_rate(backend: str, num_envs: int, seconds: float, repeats: int):
    """Median env steps/s, steps per CPU-second and CPU share of the training envs of ``lanekeep
    train`` (:func:`agents.run_dir.make_training_env`, reference PPO preset) with
    VecNormalize on top, stepped through the SB3 ``VecEnv`` interface."""
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.config import resolve_config
    from agents.run_dir import make_training_env

    cfg = resolve_config(
        algo="ppo", scenario="train", preset="reference", n_envs=num_envs, vec_env=backend
    )
    venv = VecNormalize(make_training_env(cfg))
    venv.reset()
    rates = _batched_rate(venv, num_envs, seconds, repeats)
    venv.close()
    return rates


def _report(label: str, rate: float, cpu_rate: float, cpu: float | None = None) -> None:
    extra = "" if cpu is None else f"  cpu {cpu:.2f}"
    print(f"{label:<34s}{rate:>13,.0f} steps/s {cpu_rate:>13,.0f} steps/CPU-s{extra}", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3.0, help="time per measurement [s]")
    p.add_argument("--scenario", default="nominal", help="LaneKeep scenario preset")
    p.add_argument("--repeats", type=int, default=3, help="measurements per figure (median)")
    p.add_argument("--threads", type=int, default=None, help="vector env threads (default: CPUs)")
    sizes = [1, 16, 256, 1024, 4096, 16384]
    p.add_argument("--batch-sizes", type=int, nargs="+", default=sizes, help="vector batch sizes")
    p.add_argument("--skip-highway", action="store_true", help="do not time highway-env")
    p.add_argument(
        "--training-envs",
        type=int,
        nargs="*",
        default=[4, 64],
        help="numbers of training envs timed as lanekeep train builds them (dummy, batched)",
    )
    args = p.parse_args(argv)
    rng = np.random.default_rng(0)
    results: dict[str, tuple[float, float]] = {}  # label -> (steps/s, steps/CPU-s)

    t0 = time.perf_counter()
    env = gym.make("lanekeep/LaneKeep-v0", scenario=args.scenario)
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    print(f"first reset + step (kernel compile or cache load): {time.perf_counter() - t0:.2f} s")
    print(f"{'':34s}{'wall':>13s}         {'CPU-normalised':>13s}")
    acts = rng.uniform(-1, 1, (4096, 1)).astype(np.float32)
    label = "LaneKeep-v0 (gymnasium.make)"
    results[label] = _single_rate(env, acts, args.seconds, args.repeats)
    _report(label, *results[label])

    label = "CartPole-v1 (gymnasium.make)"
    results[label] = _single_rate(
        cart := gym.make("CartPole-v1"), rng.integers(0, 2, 4096), args.seconds, args.repeats
    )
    cart.close()
    _report(label, *results[label])

    if not args.skip_highway:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import highway_env  # noqa: F401

            hw = gym.make("lane-keeping-v0")
            hw.action_space.seed(0)
            hw_acts = np.array([hw.action_space.sample() for _ in range(256)])
            label = "highway-env lane-keeping-v0"
            results[label] = _single_rate(hw, hw_acts, args.seconds)
        _report(label, *results[label])

    best_n, best, best_cpu = 0, 0.0, 0.0
    for n in args.batch_sizes:
        r, rc, cpu = _vector_rate(n, args.seconds, args.scenario, args.repeats, args.threads)
        results[f"LaneKeepVectorEnv N={n}"] = (r, rc)
        _report(f"LaneKeepVectorEnv N={n}", r, rc, cpu)
        if r > best:
            best_n, best, best_cpu = n, r, rc

    for n in args.training_envs:  # the VecEnv of lanekeep train, VecNormalize on top
        for backend in ("dummy", "batched"):
            label = f"train VecEnv {backend} N={n}"
            r, rc, cpu = _training_rate(backend, n, args.seconds, args.repeats)
            results[label] = (r, rc)
            _report(label, r, rc, cpu)

    single, cp = results["LaneKeep-v0 (gymnasium.make)"], results["CartPole-v1 (gymnasium.make)"]
    print("\nratios (wall / CPU-normalised)")
    print(
        f"  LaneKeep-v0 / CartPole-v1                     {single[0] / cp[0]:8.2f} "
        f"{single[1] / cp[1]:8.2f}"
    )
    print(
        f"  LaneKeepVectorEnv (best, N={best_n}) / CartPole-v1 {best / cp[0]:8.1f} "
        f"{best_cpu / cp[1]:8.1f}"
    )
    print(
        f"  LaneKeepVectorEnv (best) / LaneKeep-v0        {best / single[0]:8.1f} "
        f"{best_cpu / single[1]:8.1f}"
    )
    if "highway-env lane-keeping-v0" in results:
        hw_rate = results["highway-env lane-keeping-v0"]
        print(
            f"  LaneKeep-v0 / highway-env lane-keeping-v0     {single[0] / hw_rate[0]:8.1f} "
            f"{single[1] / hw_rate[1]:8.1f}"
        )
    # targets: single >= 1.2 x CartPole; batched >= 12 M steps per CPU-second (one thread)
    met_single = "met" if single[0] >= 1.2 * cp[0] else "NOT met"
    best_one = max((results[f"LaneKeepVectorEnv N={n}"][1] for n in args.batch_sizes), default=0.0)
    met_vec = "met" if best_one >= 12e6 else "NOT met"
    print(
        f"\ntargets: single >= 1.2 x CartPole (wall): {met_single}; "
        f"batched >= 12 M steps/CPU-s: {met_vec} ({best_one / 1e6:.1f} M)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

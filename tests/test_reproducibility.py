"""What a run's numbers depend on besides the seed: the hardware record of ``versions.json``
(:func:`agents.run_dir.hardware`), and the env kernel's independence of the CPU that numba
compiles it for."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from llvmlite import binding

from agents.run_dir import hardware, versions

ROOT = Path(__file__).resolve().parents[1]

#: A digest of seeded trajectories: the single env (N = 1, the kernel's env-by-env paths,
#: with resets) and a batch of 64 (its vectorized passes, with autoresets). Actions are a
#: fixed function of the step, so the digest depends only on the env's arithmetic.
TRAJECTORY = """
import hashlib
import numpy as np
import gymnasium as gym
import lanekeep_env

h = hashlib.sha256()
env = gym.make("lanekeep/LaneKeep-v0")
obs, _ = env.reset(seed=3)
for k in range(1500):
    obs, r, term, trunc, info = env.step(np.array([0.3 * np.sin(k / 7.0)], dtype=np.float32))
    h.update(obs.tobytes())
    h.update(np.float64(r).tobytes())
    if term or trunc:
        obs, _ = env.reset()
venv = gym.make_vec("lanekeep/LaneKeep-v0", num_envs=64, vectorization_mode="vector_entry_point")
obs, _ = venv.reset(seed=11)
a = np.linspace(-1.0, 1.0, 64)
for k in range(400):
    obs, r, term, trunc, info = venv.step((0.4 * np.sin(k / 5.0 + 3.0 * a))[:, None])
    for x in (obs, r, term, trunc, info["dy_S"]):
        h.update(np.ascontiguousarray(x).tobytes())
print(h.hexdigest())
"""


def _digest(extra_env: dict[str, str]) -> str:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", **extra_env}
    res = subprocess.run(
        [sys.executable, "-c", TRAJECTORY], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout.strip()


def test_versions_record_the_cpu_and_its_kernels():
    hw = hardware()
    assert isinstance(hw["cpu"], str) and hw["cpu"]
    # the pinned numpy and scipy wheels bundle OpenBLAS, which picks a kernel for the CPU
    arch = [b["architecture"] for b in hw["blas"] if b["internal_api"] == "openblas"]
    assert arch and all(isinstance(a, str) and a for a in arch)
    assert hw["torch_cpu_capability"] in {"DEFAULT", "VSX", "ZVECTOR", "AVX2", "AVX512", "SVE256"}
    expected = os.environ.get("NUMBA_CPU_NAME") or binding.get_host_cpu_name()
    assert hw["numba_cpu"] == expected
    record = versions()
    assert record["hardware"] == hw
    json.dumps(record)  # versions.json holds it as it is


def test_kernel_results_do_not_depend_on_the_cpu_numba_compiles_for(tmp_path):
    """The kernel is compiled without FMA contraction or reassociation (numba's default), so
    code for a CPU without any SIMD beyond SSE2 (``generic``, compiled into its own cache)
    gives the same trajectories, bit for bit, as the code for this CPU."""
    native = _digest({})
    generic = _digest({"NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": str(tmp_path)})
    assert generic == native

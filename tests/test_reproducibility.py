"""What a run's numbers depend on besides the seed: the hardware record of ``versions.json``
(:func:`agents.provenance.hardware`), and the env kernel's independence of the CPU that numba
compiles it for."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from llvmlite import binding

from agents.provenance import hardware, record_resume, versions

ROOT = Path(__file__).resolve().parents[1]

#: A digest of seeded trajectories: the single env (N = 1, the kernel's env-by-env paths,
#: with resets) and a batch of 64 (its vectorized passes, with autoresets). Actions are a
#: fixed function of the step, so the digest depends only on the env's arithmetic.
TRAJECTORY = """
import hashlib
import numpy as np
import gymnasium as gym
import numba
import lanekeep_env

print(numba.config.CPU_NAME or "", numba.config.CPU_FEATURES or "")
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


def _digest(extra_env: dict[str, str]) -> tuple[str, str]:
    """(the CPU name and features numba compiled for, the digest) of :data:`TRAJECTORY` in a
    fresh process; numba's settings of this environment are not inherited."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(OPENBLAS_NUM_THREADS="1", **extra_env)
    res = subprocess.run(
        [sys.executable, "-c", TRAJECTORY],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    target, digest = res.stdout.splitlines()
    assert len(digest) == 64 and int(digest, 16) >= 0, digest
    return target.strip(), digest


def test_versions_record_the_cpu_and_its_kernels():
    hw = hardware()
    assert not any("error" in v for v in hw.values() if isinstance(v, dict)), hw
    assert hw["cpu"]["machine"] and (hw["cpu"]["model"] is None or hw["cpu"]["model"])
    assert isinstance(hw["torch_cpu_capability"], str) and hw["torch_cpu_capability"]
    assert hw["numba"]["cpu"] == (os.environ.get("NUMBA_CPU_NAME") or binding.get_host_cpu_name())
    if sys.platform == "linux":  # the pinned numpy and scipy wheels bundle OpenBLAS
        libs = {b["library"]: b for b in hw["blas"] if b["internal_api"] == "openblas"}
        assert {"numpy.libs", "scipy.libs"} <= set(libs), hw["blas"]
        assert all(isinstance(b["architecture"], str) and b["architecture"] for b in libs.values())
    record = versions()
    assert record["numba"] and record["llvmlite"] and record["threadpoolctl"]
    json.dumps(record)  # versions.json holds it as it is


def test_record_resume_appends_and_names_what_differs(tmp_path):
    path = tmp_path / "versions.json"
    first = versions()
    path.write_text(json.dumps(first))
    assert record_resume(path, 1000) == []
    first["hardware"]["cpu"] = {"model": "another CPU"}
    first["numpy"] = "0.0"
    path.write_text(json.dumps(first))
    assert record_resume(path, 2000) == ["numpy", "hardware.cpu"]
    assert record_resume(path, 3000) == ["numpy", "hardware.cpu"]  # against the first record
    record = json.loads(path.read_text())
    assert [r["steps"] for r in record["resumed"]] == [2000, 3000]
    assert record["hardware"]["cpu"] == {"model": "another CPU"}  # the first record stays
    assert [p.name for p in tmp_path.iterdir()] == ["versions.json"]


@pytest.mark.slow  # compiles the whole kernel for another CPU (20 s); CI runs it
def test_kernel_results_do_not_depend_on_the_cpu_numba_compiles_for(tmp_path):
    """The kernel is compiled without FMA contraction or reassociation (numba's default), so
    code for a CPU without any SIMD beyond SSE2 (``generic``, compiled into its own cache)
    gives the same trajectories, bit for bit, as the code for this CPU."""
    native_target, native = _digest({})
    assert native_target == ""  # numba's default: the host CPU and all its features
    target, generic = _digest({"NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": str(tmp_path)})
    assert target == "generic"
    assert generic == native

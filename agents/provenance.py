"""What a run's numbers depend on besides its config and seed: the versions, the git commit
and the hardware (a run's ``versions.json``).

The same seed gives the same run, bit for bit, with the same versions on the same kind of
CPU. On another CPU the libraries may choose other kernels, whose results differ in the last
bits, and a training run then takes another path. One such kernel is OpenBLAS's, in the
matrix products of the exact discretization: ``OPENBLAS_CORETYPE`` changes the env's
trajectories. torch's ATen kernels are another (its ``DEFAULT`` level gives other results
than AVX2 and AVX-512). :func:`hardware` records what can be read of these; torch's MKL,
linked into torch, picks its own kernel and is not recorded.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["PACKAGES", "hardware", "record_resume", "versions"]

#: The packages whose versions a run records.
PACKAGES = (
    "lanekeep",
    "numpy",
    "scipy",
    "numba",
    "llvmlite",
    "control",
    "gymnasium",
    "stable_baselines3",
    "torch",
    "threadpoolctl",
)


#: ``/proc/cpuinfo`` keys (x86, then ARM) -> entries of :func:`_cpu`.
_CPUINFO_KEYS = {
    "model name": "model",
    "cpu family": "family",
    "model": "model_number",
    "stepping": "stepping",
    "CPU implementer": "family",
    "CPU part": "model_number",
    "CPU variant": "stepping",
}


def _probe(fn: Callable[[], Any]) -> Any:
    """``fn()``, or ``{"error": ...}`` if it fails: a probe never stops a run."""
    try:
        return fn()
    except Exception as exc:  # a record of what could not be read
        return {"error": f"{type(exc).__name__}: {exc}"}


def _cpu() -> dict[str, Any]:
    """The CPU: ``model`` (Linux ``/proc/cpuinfo``, macOS ``sysctl``, else
    :func:`platform.processor`), ``machine`` (the architecture, e.g. x86_64) and, where
    ``/proc/cpuinfo`` gives them, ``family``, ``model_number`` and ``stepping`` (a model
    name such as "AMD EPYC" names no generation)."""
    out: dict[str, Any] = {"model": None, "machine": platform.machine()}
    info = Path("/proc/cpuinfo")
    if info.exists():
        for line in info.read_text().splitlines():
            if not line.strip():
                break  # the first processor's block
            key, _, value = (s.strip() for s in line.partition(":"))
            if key in _CPUINFO_KEYS:
                out[_CPUINFO_KEYS[key]] = value
    elif sys.platform == "darwin":
        res = subprocess.run(
            ["sysctl", "-n", "machdep.cpu.brand_string"], capture_output=True, text=True, timeout=10
        )
        out["model"] = res.stdout.strip() or None
    if not out["model"]:
        out["model"] = platform.processor() or None
    return out


def _blas() -> list[dict[str, Any]]:
    """Each BLAS library loaded in the process (threadpoolctl): which it is (``internal_api``,
    e.g. openblas), the directory it was loaded from (e.g. ``numpy.libs``), its version, the
    kernel ``architecture`` it chose for this CPU and its threads."""
    import numpy  # noqa: F401  (loads numpy's BLAS)
    import scipy.linalg  # noqa: F401  (loads scipy's BLAS, which the discretization uses)
    from threadpoolctl import threadpool_info

    return [
        {
            "internal_api": d.get("internal_api"),
            "library": str(Path(d["filepath"]).parent.name) if d.get("filepath") else None,
            "version": d.get("version"),
            "architecture": d.get("architecture"),
            "num_threads": d.get("num_threads"),
        }
        for d in threadpool_info()
        if d.get("user_api") == "blas"
    ]


def _torch_capability() -> str:
    import torch

    return torch.backends.cpu.get_cpu_capability()


def _numba_target() -> dict[str, Any]:
    import numba
    from llvmlite import binding

    name = numba.config.CPU_NAME or binding.get_host_cpu_name()
    features = numba.config.CPU_FEATURES
    if features is None:
        features = "" if name == "generic" else "host"
    return {"cpu": name, "features": features}


def hardware() -> dict[str, Any]:
    """The CPU and the kernels the libraries chose for it (the module docstring says why).

    Returns
    -------
    dict
        ``cpu``: :func:`_cpu`. ``blas``: :func:`_blas`. ``torch_cpu_capability``: the SIMD
        level of torch's ATen kernels. ``numba``: the CPU and features that the kernel of
        :mod:`lanekeep_env.kernel` is compiled for (``"host"``: all of this CPU's). The kernel
        does not contract to FMA or reassociate, so its results do not depend on these
        (``tests/test_reproducibility.py``). A probe that fails gives ``{"error": ...}``.
    """
    return {
        "cpu": _probe(_cpu),
        "blas": _probe(_blas),
        "torch_cpu_capability": _probe(_torch_capability),
        "numba": _probe(_numba_target),
    }


def _git() -> dict[str, Any]:
    root = Path(__file__).resolve().parents[1]
    git = ["git", "-C", str(root)]
    try:
        commit = subprocess.run(
            [*git, "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        status = subprocess.run(
            [*git, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {"git_commit": None, "git_dirty": None}
    return {"git_commit": commit, "git_dirty": bool(status.strip())}


def versions() -> dict[str, Any]:
    """Python, platform, the versions of :data:`PACKAGES` (None: not installed), the git
    commit and whether the work tree differs from it, and :func:`hardware`
    (``versions.json``)."""
    out: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform()}
    for p in PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    out.update(_git())
    out["hardware"] = hardware()
    return out


def record_resume(path: Path, steps: int) -> list[str]:
    """Append this process's :func:`versions` to ``path`` (a run's ``versions.json``) as a
    resume at ``steps``, under ``"resumed"``; returns the top-level entries (and hardware
    entries, as ``hardware.<key>``) that differ from the run's first record. The file is
    replaced in one rename."""
    path = Path(path)
    record = json.loads(path.read_text()) if path.exists() else {}
    now = versions()
    first = {k: v for k, v in record.items() if k != "resumed"}
    changed: list[str] = []
    if first:  # (a run written before versions.json existed: nothing to compare)
        changed = [k for k in now if k not in ("hardware", "git_dirty") and first.get(k) != now[k]]
        hw0, hw = first.get("hardware") or {}, now["hardware"]
        changed += [f"hardware.{k}" for k in hw if hw0.get(k) != hw[k]]
    record.setdefault("resumed", []).append({"steps": int(steps), **now})
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    os.replace(tmp, path)
    return changed

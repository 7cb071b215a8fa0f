"""A controller stored as its LTI form in a JSON file (``*.lti.json``).

The file is what :func:`write_lti_controller` writes and :func:`load_lti_controller` reads
(``lanekeep audit``, ``evaluate``, ``margins`` and ``report`` accept its path wherever they
accept a controller name):

- ``format``: ``"lanekeep-lti"``, ``version``: 1;
- ``name``, ``description``;
- ``inputs``: the signals read (names of the table :mod:`lanekeep_env.signals`), the
  output is ``delta`` [rad];
- ``dt``: 0 for a continuous form (discretized by Tustin where it runs), else the period
  [s] it runs at;
- ``A``, ``B``, ``C``, ``D``: the state space, lists of rows (``D`` of shape 1 x inputs);
- ``geometry``: ``{"d_s": ..., "d_t": ...}`` [m], the sensor positions it was designed
  for;
- ``provenance``: free JSON (how it was made: structure, objective, starts, seed,
  versions).

The same form is used at every speed (a fixed-gain law).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import control as ct
import numpy as np

from lanekeep_env.controller import SIGNALS, LTIController
from lanekeep_env.params import SensorGeometry

__all__ = ["FORMAT", "is_lti_file", "load_lti_controller", "lti_json", "write_lti_controller"]

FORMAT = "lanekeep-lti"
_KEYS = ("format", "version", "name", "inputs", "dt", "A", "B", "C", "D")


def is_lti_file(spec: str) -> bool:
    """``spec`` names an existing file ending in ``.json``."""
    return spec.endswith(".json") and os.path.isfile(spec)


def lti_json(
    name: str,
    K: ct.StateSpace,
    *,
    description: str = "",
    geometry: SensorGeometry | None = None,
    provenance: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The file's content for the LTI form ``K`` (inputs named by signal, one output)."""
    K = ct.ss(K)
    g = geometry or SensorGeometry()
    return {
        "format": FORMAT,
        "version": 1,
        "name": name,
        "description": description,
        "inputs": list(K.input_labels),
        "output": "delta",
        "dt": float(K.dt or 0.0),
        "A": K.A.tolist(),
        "B": K.B.tolist(),
        "C": K.C.tolist(),
        "D": K.D.tolist(),
        "geometry": {"d_s": g.d_s, "d_t": g.d_t},
        "provenance": provenance or {},
    }


def write_lti_controller(path: str | Path, data: dict[str, Any]) -> Path:
    """Write :func:`lti_json`'s ``data`` to ``path`` (via a temporary file, renamed: no
    partial file). Refuses to overwrite."""
    path = Path(path)
    if path.exists():
        raise ValueError(f"{path}: exists; choose a new file name")
    _parse(data, str(path))  # what is written can be read
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    os.replace(tmp, path)
    return path


def _matrix(data: dict, key: str, shape: tuple[int, int], where: str) -> np.ndarray:
    try:
        m = (
            np.array(data[key], dtype=float).reshape(shape)
            if shape[0] * shape[1]
            else np.zeros(shape)
        )
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{where}: {key} must be a {shape[0]} x {shape[1]} matrix of numbers ({exc})"
        ) from None
    if not np.isfinite(m).all():
        raise ValueError(f"{where}: {key} has non-finite entries")
    return m


def _parse(data: Any, where: str) -> tuple[ct.StateSpace, SensorGeometry]:
    if not isinstance(data, dict):
        raise ValueError(f"{where}: not a JSON object")
    missing = [k for k in _KEYS if k not in data]
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing} of a {FORMAT} file")
    if data["format"] != FORMAT or data["version"] != 1:
        raise ValueError(
            f"{where}: format {data['format']!r} version {data['version']!r}; "
            f"expected {FORMAT!r} version 1"
        )
    inputs = data["inputs"]
    if not (isinstance(inputs, list) and inputs and all(isinstance(s, str) for s in inputs)):
        raise ValueError(f"{where}: inputs must be a non-empty list of signal names")
    bad = [s for s in inputs if s not in SIGNALS]
    if bad:
        raise ValueError(f"{where}: unknown input signal(s) {bad}; allowed: {sorted(SIGNALS)}")
    dt = data["dt"]
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not (0 <= dt <= 0.1):
        raise ValueError(
            f"{where}: dt must be 0 (continuous) or a period in (0, 0.1] s, got {dt!r}"
        )
    if not isinstance(data["A"], list):
        raise ValueError(f"{where}: A must be a square matrix (a list of rows)")
    n = len(data["A"])
    m = len(inputs)
    A = _matrix(data, "A", (n, n), where)
    B = _matrix(data, "B", (n, m), where)
    C = _matrix(data, "C", (1, n), where)
    D = _matrix(data, "D", (1, m), where)
    g = data.get("geometry") or {}
    geom = SensorGeometry(d_s=float(g.get("d_s", 1.96)), d_t=float(g.get("d_t", 2.84)))
    K = ct.ss(A, B, C, D, float(dt), inputs=list(inputs), outputs=["delta"], name=str(data["name"]))
    if not all(math.isfinite(x) for x in (geom.d_s, geom.d_t)):
        raise ValueError(f"{where}: geometry must be finite")
    return K, geom


def load_lti_controller(path: str | Path) -> LTIController:
    """The controller of an LTI file (a clear ``ValueError`` naming the file and the
    problem for a corrupt or incomplete one; ``FileNotFoundError`` if absent)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    K, geom = _parse(data, str(path))
    inputs = tuple(K.input_labels)
    return LTIController(
        str(path),
        inputs,
        lambda v: K,
        description=str(data.get("description", "")),
        required_geometry=geom,
        parameters={"file": str(path)},
        sources={"provenance": json.dumps(data.get("provenance", {}))[:500]},
    )

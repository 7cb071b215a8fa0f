"""JSON conversion shared by every result object of lanekeep.

:func:`jsonify` turns nested dicts, lists, tuples and numpy arrays/scalars into plain JSON
values: NaN and infinities become ``None`` (JSON ``null``), complex numbers ``[re, im]``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["jsonify"]


def jsonify(x: Any) -> Any:
    """A JSON-ready copy of ``x`` (non-finite floats -> None, complex -> [re, im])."""
    if isinstance(x, dict):
        return {str(k): jsonify(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonify(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonify(x.tolist())
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, complex | np.complexfloating):
        return [jsonify(float(x.real)), jsonify(float(x.imag))]
    if isinstance(x, float | np.floating):
        x = float(x)
        return x if math.isfinite(x) else None
    return x

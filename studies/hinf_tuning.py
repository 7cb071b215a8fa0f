"""Tuning the H-infinity weights against the audit: the synthesis is the inner design, the
weights are what an engineer iterates on.

:func:`tune_weights` searches the logarithms of the weights of
:class:`classical.hinf.HinfWeights` (``kb``, ``kh``, ``w_u``, ``ka``, ``kn`` and
``gamma_factor - 1``) by CMA-ES (pycma). Each candidate is synthesized at the grid's speed
(:func:`classical.hinf.hinf_design`) and audited at every point of the grid (sampled as the
env runs); the score is the worst ratio of a verdict set over the points
(:func:`studies.frontier.audit_ratios`, 0 if a point is unstable or the synthesis fails).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from typing import Any

import numpy as np

__all__ = ["TUNED", "tune_weights", "weights_score"]

#: The weights tuned: name -> (lower, upper) bound of the search (the ranges an engineer
#: would consider: the bound's weight 0.1-100, the command weight 0.1-1000 above a corner of
#: 1-300 rad/s, the weight above 5 Hz 0.01-100, noise 0.1-100 x the env's, gamma 1.05-5 x
#: the optimum).
TUNED: dict[str, tuple[float, float]] = {
    "kb": (0.1, 100.0),
    "kh": (0.1, 1000.0),
    "w_u": (1.0, 300.0),
    "ka": (0.01, 100.0),
    "kn": (0.1, 100.0),
    "gamma_factor": (1.05, 5.0),
}


def weights_score(w, set_name: str, grid) -> tuple[float, dict[str, float]]:
    """The worst ratio of the set ``set_name`` over ``grid`` ``(v, mu, actuator_hz)`` of the
    law of weights ``w``, and every verdict's worst ratio; ``(0, {})`` if the synthesis
    fails."""
    from classical.hinf import hinf_controller
    from studies.audit import VERDICT_SETS, audit_grid
    from studies.frontier import audit_ratios

    try:
        g = audit_grid(hinf_controller(w), *grid)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        return 0.0, {}
    rs = [audit_ratios(p) for p in g.points]
    per = {k: min(r[k] for r in rs) for k in rs[0]}
    names = [n for n in VERDICT_SETS[set_name] if n != "stable"]
    worst = min(per[n] for n in names) if all(p.stable for p in g.points) else 0.0
    return float(worst), per


def tune_weights(
    base=None,
    set_name: str = "paper",
    *,
    grid=None,
    fevals: int = 120,
    popsize: int = 8,
    seed: int = 0,
    progress: Callable[[int, float], None] | None = None,
) -> dict[str, Any]:
    """CMA-ES over the log weights :data:`TUNED` from ``base`` (default
    :class:`~classical.hinf.HinfWeights` measuring dy_S, dy_T, r and rho_ref), at most
    ``fevals`` syntheses; ``progress(evaluations, best)`` per generation. Returns the best
    weights (a dict), their score and per-verdict ratios, and the history."""
    import cma

    from classical.hinf import HinfWeights

    base = base or HinfWeights(measure=("dy_S", "dy_T", "r", "rho_ref"))
    grid = grid or ((40.0,), (0.5, 0.6, 0.7, 0.8, 0.9, 1.0), (5.0, 10.0))
    names = list(TUNED)
    lo = np.log([TUNED[n][0] - (1.0 if n == "gamma_factor" else 0.0) for n in names])
    hi = np.log([TUNED[n][1] - (1.0 if n == "gamma_factor" else 0.0) for n in names])

    def weights(x: Sequence[float]):
        vals = {
            n: float(np.exp(np.clip(v, a, b))) for n, v, a, b in zip(names, x, lo, hi, strict=True)
        }
        vals["gamma_factor"] += 1.0
        return replace(base, **vals)

    x0 = np.log([getattr(base, n) - (1.0 if n == "gamma_factor" else 0.0) for n in names])
    es = cma.CMAEvolutionStrategy(
        np.clip(x0, lo, hi),
        1.0,
        {
            "bounds": [list(lo), list(hi)],
            "popsize": popsize,
            "seed": seed + 1,
            "maxfevals": fevals,
            "verbose": -9,
        },
    )
    t0 = time.perf_counter()
    history: list[dict[str, Any]] = []
    best: tuple[float, Any, dict[str, float]] = (-math.inf, base, {})
    while not es.stop() and len(history) < fevals:
        X = es.ask()
        fs = []
        for x in X:
            w = weights(x)
            score, per = weights_score(w, set_name, grid)
            history.append({**{n: getattr(w, n) for n in names}, "worst_ratio": score})
            if score > best[0]:
                best = (score, w, per)
            fs.append(-math.log(max(score, 1e-6)))
        es.tell(X, fs)
        if progress is not None:
            progress(len(history), best[0])
    return {
        "weights": asdict(best[1]),
        "worst_ratio": best[0],
        "per_verdict": best[2],
        "set": set_name,
        "grid": [list(g) for g in grid],
        "fevals": len(history),
        "seed": seed,
        "history": history,
        "runtime_s": time.perf_counter() - t0,
    }

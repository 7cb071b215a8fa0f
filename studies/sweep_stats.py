"""Statistics of a sweep across seeds, with rliable (Agarwal et al., NeurIPS 2021).

Scores
------
Each configuration (``algo/preset/scenario``) has one run per seed. Its scores for a metric
form a matrix *runs x tasks*:

- **env metrics**, one value per evaluation episode: the tasks are the evaluation's
  episodes, which are the same seeded episodes for every controller (paired);
- **audit metrics**, one value per run (one task): the worst over the audit grid.

A classical design is deterministic, so it has one "run"; its env scores still vary over
the episodes, and its intervals are bootstrapped over the episodes (rliable's task
bootstrap). Its audit metrics have no spread: they are exact reference values.

The metrics (orientation: which way is better):

================  ==========================================================  ========
key               definition                                                  better
================  ==========================================================  ========
peak_dy_m         peak |Δy_S| of the episode [m]                              lower
pass              1 if the episode passed (peak ≤ the scenario's limit and    higher
                  no lane departure), else 0
departure         1 if the car left the lane, else 0                          lower
rms_ay            RMS lateral acceleration at the sensor, ay_S [m/s²]         lower
worst_pm_deg      least phase margin over the audit grid [deg]                higher
worst_disk_alpha  least disk margin α (skew 0) over the grid [-]              higher
least_damping     least closed-loop damping over the grid [-]                 higher
H_ratio           largest ‖H‖∞ / bound (17) over the grid [-]                 lower
all_pass          fraction of grid points meeting every requirement [-]       higher
================  ==========================================================  ========

An unstable grid point counts as 0 phase margin and 0 disk margin and as an infinite
‖H‖∞ (its least damping is its own, ≤ 0).

Aggregates: the interquartile mean (IQM) of all runs x tasks scores, with a 95 %
stratified-bootstrap confidence interval (percentile method); performance profiles (the
fraction of scores better than a threshold τ, with bootstrap bands); the probability of
improvement P(X better than Y) of each learned configuration X over each classical design
Y (rliable's Mann-Whitney form, averaged over tasks; ties count ½), with its interval.
Every bootstrap draws from a ``RandomState(seed)``, so a report is reproducible.
"""

from __future__ import annotations

import json
import math
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["METRICS", "Metric", "SweepScores", "collect_scores", "iqm", "summarize"]


@dataclass(frozen=True)
class Metric:
    key: str
    label: str
    kind: str  # "env" (per episode) or "audit" (per run)
    higher_is_better: bool


METRICS: tuple[Metric, ...] = (
    Metric("peak_dy_m", "peak |Δy_S| [m]", "env", False),
    Metric("pass", "pass rate [-]", "env", True),
    Metric("departure", "departure rate [-]", "env", False),
    Metric("rms_ay", "RMS ay_S [m/s²]", "env", False),
    Metric("worst_pm_deg", "worst phase margin [°]", "audit", True),
    Metric("worst_disk_alpha", "worst disk α [-]", "audit", True),
    Metric("least_damping", "least damping [-]", "audit", True),
    Metric("H_ratio", "‖H‖∞ / bound (17) [-]", "audit", False),
    Metric("all_pass", "grid points passing all [-]", "audit", True),
)


def env_scores(evaluation: dict[str, Any]) -> dict[str, np.ndarray]:
    """Per-episode env metrics of the (single) controller of an ``evaluation.json``."""
    name = evaluation["controllers"][0]
    eps = evaluation["per_episode"][name]
    return {
        "peak_dy_m": np.array([e["peak_dy_m"] for e in eps], dtype=float),
        "pass": np.array([float(e["passed"]) for e in eps]),
        "departure": np.array([float(e["failed"]) for e in eps]),
        "rms_ay": np.array([e["rms_ay"] for e in eps], dtype=float),
    }


def _num(x: Any, none: float) -> float:
    return none if x is None else float(x)


def audit_scores(audit: dict[str, Any]) -> dict[str, float]:
    """The audit metrics of an ``audit.json`` (definitions: module docstring)."""
    pm, alpha, damp, h = [], [], [], []
    for p in audit["points"]:
        damp.append(_num(p["min_damping"], math.nan))
        if not p["stable"]:
            pm.append(0.0)
            alpha.append(0.0)
            h.append(math.inf)
            continue
        pm.append(_num(p["phase_margin_deg"], math.inf))  # null: no gain crossover
        alpha.append(_num(p["disk_margin_alpha"], math.inf))
        h.append(_num(p["H_inf"], math.inf) / float(p["H_bound"]))
    return {
        "worst_pm_deg": min(pm),
        "worst_disk_alpha": min(alpha),
        "least_damping": float(np.nanmin(damp)),
        "H_ratio": max(h),
        "all_pass": float(audit["summary"]["all"]["fraction"]),
    }


@dataclass
class SweepScores:
    """Score matrices (runs x tasks) per configuration and metric.

    ``learned[config][metric]`` and ``classical[name][metric]``; ``cells[config]`` lists the
    cell ids of a configuration's runs, in seed order.
    """

    learned: dict[str, dict[str, np.ndarray]]
    classical: dict[str, dict[str, np.ndarray]]
    cells: dict[str, list[str]]


def _cell_scores(d: Path) -> dict[str, np.ndarray]:
    ev = json.loads((d / "evaluation" / "evaluation.json").read_text())
    au = json.loads((d / "audit" / "audit.json").read_text())
    out = {k: v[None, :] for k, v in env_scores(ev).items()}
    out.update({k: np.array([[v]]) for k, v in audit_scores(au).items()})
    return out


def collect_scores(sweep_dir: str | Path, spec) -> SweepScores:
    """Read every cell's ``evaluation.json`` and ``audit.json`` into score matrices."""
    sweep_dir = Path(sweep_dir)
    learned: dict[str, list[dict[str, np.ndarray]]] = {}
    classical: dict[str, dict[str, np.ndarray]] = {}
    cells: dict[str, list[str]] = {}
    for cell in spec.cells():
        s = _cell_scores(sweep_dir / "cells" / cell.id)
        if cell.kind == "classical":
            classical[cell.name] = s
        else:
            learned.setdefault(cell.name, []).append(s)
            cells.setdefault(cell.name, []).append(cell.id)
    stacked = {
        name: {m.key: np.concatenate([r[m.key] for r in runs], axis=0) for m in METRICS}
        for name, runs in learned.items()
    }
    return SweepScores(stacked, classical, cells)


def iqm(x: np.ndarray) -> float:
    """Interquartile mean of all entries (rliable's ``aggregate_iqm``)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(x, dtype=float)))


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@contextmanager
def _quiet(seed: int = 0):
    """The context of every rliable call.

    - rliable 1.2 draws its stratified resamples from numpy's *global* generator
      (``StratifiedBootstrap.update_indices`` calls ``np.random.choice``) whatever
      ``random_state`` says, so the global generator is seeded here and its previous state
      restored afterwards: the intervals are reproducible and no caller's draws change.
    - rliable passes arch a RandomState (arch's FutureWarning), and percentiles of scores
      with infinities (an unstable point's ‖H‖∞) compute inf - inf: both harmless.
    """
    state = np.random.get_state()  # noqa: NPY002 (rliable's global generator, see above)
    np.random.seed(seed)  # noqa: NPY002
    try:
        with warnings.catch_warnings(), np.errstate(invalid="ignore"):
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", RuntimeWarning)
            yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def _interval(scores: np.ndarray, *, task_bootstrap: bool, reps: int, seed: int):
    from rliable import library as rly
    from rliable import metrics

    if scores.size == 1 or (scores.shape[0] == 1 and not task_bootstrap):
        v = float(scores.ravel()[0]) if scores.size == 1 else iqm(scores)
        return v, (v, v)
    with _quiet(seed):
        point, ci = rly.get_interval_estimates(
            {"x": scores},
            lambda s: np.array([metrics.aggregate_iqm(s)]),
            reps=reps,
            task_bootstrap=task_bootstrap,
            random_state=np.random.RandomState(seed),
        )
    return float(point["x"][0]), (float(ci["x"][0, 0]), float(ci["x"][1, 0]))


def _poi(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's ``metrics.probability_of_improvement`` of ``x`` (runs x tasks) over ``y``
    (runs x tasks): per task the Mann-Whitney ``U / (n_x n_y)``, i.e. the fraction of pairs
    with ``x > y`` plus half the ties, averaged over the tasks (NaN in a task: NaN). The
    same number, from one array comparison instead of a scipy call per task (about 1 ms
    each, mostly argument handling; a bootstrap makes thousands)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    a, b = x[:, None, :], y[None, :, :]
    per_task = ((a > b) + 0.5 * (a == b)).mean(axis=(0, 1))
    per_task[np.isnan(x).any(axis=0) | np.isnan(y).any(axis=0)] = np.nan
    return float(np.mean(per_task))


def probability_of_improvement(x: np.ndarray, y: np.ndarray, higher_is_better: bool) -> float:
    """P(X better than Y), rliable's form: per task Mann-Whitney, averaged over tasks."""
    sign = 1.0 if higher_is_better else -1.0
    return _poi(sign * x, sign * y)


def _poi_interval(x, y, higher: bool, reps: int, seed: int):
    from rliable import library as rly

    sign = 1.0 if higher else -1.0
    with _quiet(seed):
        point, ci = rly.get_interval_estimates(
            {"p": [sign * x, sign * y]},
            lambda a, b: np.array([_poi(a, b)]),
            reps=reps,
            random_state=np.random.RandomState(seed),
        )
    return float(point["p"][0]), (float(ci["p"][0, 0]), float(ci["p"][1, 0]))


def performance_profile(scores: np.ndarray, taus: np.ndarray, higher: bool) -> np.ndarray:
    """Fraction of the runs x tasks scores better than each τ (> τ, or < τ if lower is
    better), as rliable's ``create_performance_profile`` computes it."""
    from rliable import library as rly

    sign = 1.0 if higher else -1.0
    with _quiet():
        prof, _ = rly.create_performance_profile(
            {"x": sign * scores}, sign * np.asarray(taus), reps=1
        )
    return np.asarray(prof["x"], dtype=float)


def summarize(scores: SweepScores, *, reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """IQM and 95 % CIs of every metric and configuration, and the probabilities of
    improvement of every learned configuration over every classical design (JSON-ready)."""
    out: dict[str, Any] = {
        "metrics": {
            m.key: {"label": m.label, "kind": m.kind, "higher_is_better": m.higher_is_better}
            for m in METRICS
        },
        "learned": {},
        "classical": {},
        "improvement": {},
        "bootstrap": {"reps": reps, "seed": seed, "confidence": 0.95, "method": "percentile"},
    }
    for name, s in scores.learned.items():
        out["learned"][name] = {"runs": scores.cells[name]}
        for m in METRICS:
            point, (lo, hi) = _interval(s[m.key], task_bootstrap=False, reps=reps, seed=seed)
            out["learned"][name][m.key] = {
                "iqm": _finite_or_none(point),
                "ci": [_finite_or_none(lo), _finite_or_none(hi)],
                "n_runs": int(s[m.key].shape[0]),
                "n_tasks": int(s[m.key].shape[1]),
            }
    for name, s in scores.classical.items():
        out["classical"][name] = {}
        for m in METRICS:
            point, (lo, hi) = _interval(s[m.key], task_bootstrap=True, reps=reps, seed=seed)
            out["classical"][name][m.key] = {
                "iqm": _finite_or_none(point),
                "ci": [_finite_or_none(lo), _finite_or_none(hi)],
                "n_tasks": int(s[m.key].shape[1]),
                "exact": m.kind == "audit",
            }
    for name, s in scores.learned.items():
        for ref, c in scores.classical.items():
            row = {}
            for m in METRICS:
                p, (lo, hi) = _poi_interval(s[m.key], c[m.key], m.higher_is_better, reps, seed)
                row[m.key] = {"p": p, "ci": [lo, hi]}
            out["improvement"][f"{name} vs {ref}"] = {"learned": name, "classical": ref, **row}
    return out

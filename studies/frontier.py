"""The design frontier: what a controller structure can reach against the verdicts, traced
by the epsilon-constraint method, with every controller placed on it (``lanekeep frontier``).

For a structure (:data:`agents.direct_design.STRUCTURES`), a verdict set and one verdict
``x`` of it, each level ``l`` of a grid fixes ``worst_x >= l`` (the worst ratio of ``x``
over the grid points, :data:`agents.direct_design.RATIO_NAMES`) and maximizes the worst
ratio of ``y``: one other verdict, or ``"rest"``, every other verdict of the set
(:func:`agents.direct_design.minimax_slp` with the constraint). The levels run from loose
to tight; the first level starts from ``starts`` random stabilized laws and keeps the best,
and each later level starts from the one before (continuation) and from the given
laws (``init``). A level that cannot be
met ends the front. A controller is placed at ``(worst_x, worst_y)`` from its audit
(:func:`audit_ratios`); a point above or right of the front would be a better law of that
structure than the optimizer found.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lanekeep_env.requirements import REQUIREMENTS, Requirements

__all__ = [
    "Front",
    "FrontPoint",
    "audit_ratios",
    "front_figure",
    "front_markdown",
    "load_frontier",
    "place",
    "trace_front",
    "write_frontier",
]


def audit_ratios(p, req: Requirements = REQUIREMENTS) -> dict[str, float]:
    """The verdict ratios of :data:`agents.direct_design.RATIO_NAMES` (>= 1 passes) from an
    audit point's own numbers (:class:`studies.audit.AuditPoint`); 0 where undefined
    (unstable, no crossover)."""

    def q(a: float, b: float) -> float:
        with np.errstate(divide="ignore", invalid="ignore"):
            x = a / b
        return float(x) if math.isfinite(x) else (math.inf if x > 0 else 0.0)

    if not p.stable:
        return dict.fromkeys(_names(), 0.0)
    gm = [q(p.gain_margin_db, req.gain_margin_min_db)]
    if math.isfinite(p.gain_margin_lower_db):
        gm.append(q(-p.gain_margin_lower_db, req.gain_margin_min_db))
    return {
        "H_bound": q(p.H_bound, p.H_inf),
        "peak_dy": q(req.dy_nominal_m, p.peak_dy_step_m),
        "bandwidth": q(req.bandwidth_max_hz, p.bandwidth_hz),
        "hf_gain": q(req.hf_gain_max, p.hf_gain),
        "damping": q(p.min_damping, p.car_D_p),
        "damping_all": q(p.min_damping_all, req.damping_floor),
        "noise_rolloff": q(0.5 * p.noise_gain_crossover, p.noise_gain_hf),
        "rolloff_inputs": min((q(0.5, x) for x in p.rolloff.values()), default=0.0),
        "phase_margin": q(p.phase_margin_deg, req.phase_margin_min_deg),
        "phase_margin_paper": q(p.phase_margin_deg, req.phase_margin_paper_deg),
        "gain_margin": min(gm),
        "disk_margin": q(p.disk_margin_alpha, req.disk_alpha_min),
        "steering_peak": min(
            q(p.delta_max, p.step_delta_peak_rad), q(p.delta_rate_max, p.step_rate_peak_rad_s)
        ),
        "steering_noise": q(req.noise_rate_rms_max(p.delta_rate_max), p.noise_rate_rms_rad_s),
    }


def _names() -> tuple[str, ...]:
    from agents.direct_design import RATIO_NAMES

    return RATIO_NAMES


def _y_names(set_name: str, x: str, y: str) -> list[str]:
    from studies.audit import VERDICT_SETS

    if set_name not in VERDICT_SETS:
        raise ValueError(f"set must be one of {list(VERDICT_SETS)}, got {set_name!r}")
    keys = [k for k in VERDICT_SETS[set_name] if k != "stable"]
    if x not in keys:
        raise ValueError(f"x must be a verdict of the set {set_name!r}: {keys}; got {x!r}")
    if y == "rest":
        return [k for k in keys if k != x]
    if y not in keys or y == x:
        raise ValueError(f"y must be 'rest' or another verdict of the set: {keys}; got {y!r}")
    return [y]


@dataclass
class FrontPoint:
    """One level of a front: the level of ``x``, the achieved worst ratios of ``x`` and of
    ``y``, every verdict's worst ratio, and the law's gains."""

    level: float
    x: float
    y: float
    per_verdict: dict[str, float]
    K: list[float]


@dataclass
class Front:
    """A front of one structure (module docstring)."""

    structure: str
    set_name: str
    x: str
    y: str
    points: list[FrontPoint] = field(default_factory=list)
    unreachable: list[float] = field(default_factory=list)
    starts: int = 0
    seed: int = 0
    runtime_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            **{k: v for k, v in asdict(self).items() if k != "points"},
            "points": [asdict(p) for p in self.points],
        }


def trace_front(
    structure: str,
    set_name: str,
    x: str,
    y: str = "rest",
    *,
    levels: Sequence[float] = (0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2),
    starts: int = 2,
    seed: int = 0,
    iterations: int = 80,
    model=None,
    init: Sequence[np.ndarray] = (),
    every_level: bool = False,
    screen: int | None = None,
    keep: int = 4,
    progress: Callable[[str], None] | None = None,
) -> Front:
    """Trace the front of ``structure`` (module docstring). ``levels``: ratios of ``x``,
    each > 0 (sorted ascending here); ``init``: laws (gains) that the first level also
    starts from, e.g. a direct design's; ``every_level``: ``starts`` new random starts at
    every level, not only the first; ``screen``, ``keep``: as in
    :func:`agents.direct_design.multistart`."""
    import torch

    from agents.direct_design import (
        RATIO_NAMES,
        STRUCTURES,
        DesignModel,
        _stable_start,
        multistart,
        scores,
        verdict_ratios,
    )

    names = _y_names(set_name, x, y)
    lv = sorted(float(v) for v in levels)
    if not lv or any(not (math.isfinite(v) and v > 0) for v in lv):
        raise ValueError(f"levels must be positive numbers, got {list(levels)!r}")
    counts = [("starts", starts), ("keep", keep)]
    counts += [("screen", screen)] if screen is not None else []
    for name, n in counts:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {n!r}")
    st = STRUCTURES[structure]
    model = model or DesignModel(st)
    cols = [RATIO_NAMES.index(n) for n in names]
    jx = RATIO_NAMES.index(x)

    def constraint(level: float):
        def c(K):
            r = verdict_ratios(model, K)[0][:, jx]
            r0 = 0.01
            s = torch.where(r > r0, torch.log(r.clamp(min=r0)), math.log(r0) + (r - r0) / r0)
            return s - math.log(level)

        return c

    def fun(K):
        return scores(model, K, cols)

    rng = np.random.default_rng(seed)
    front = Front(structure, set_name, x, y, starts=starts, seed=seed)
    t0 = time.perf_counter()
    K_prev = None
    for level in lv:
        inits = [np.asarray(k, dtype=float) for k in init]
        if K_prev is not None:  # continuation (and the given laws: a front is not always
            inits.insert(0, K_prev)  # connected)
        if K_prev is None or every_level:
            inits += [_stable_start(model, rng) for _ in range(starts)]
        best = None
        for r in multistart(
            fun,
            inits,
            iterations=iterations,
            constraints=constraint(level),
            screen=screen,
            keep=keep,
        ):
            if math.isfinite(r["value"]) and (best is None or r["value"] > best[1]):
                best = (r["K"], r["value"])
        if best is None:
            front.unreachable.append(level)
            if progress:
                progress(f"{structure}: {x} >= {level:g} not reached")
            break
        K_prev = best[0]
        r, _ = verdict_ratios(model, torch.as_tensor(best[0]))
        per = {n: float(r[:, j].min()) for j, n in enumerate(RATIO_NAMES)}
        front.points.append(
            FrontPoint(level, per[x], min(per[n] for n in names), per, best[0].tolist())
        )
        if progress:
            progress(
                f"{structure}: {x} >= {level:g}: worst {y} {front.points[-1].y:.3f} "
                f"({time.perf_counter() - t0:.0f} s)"
            )
    front.runtime_s = time.perf_counter() - t0
    return front


_GRID = ((40.0,), (0.5, 0.6, 0.7, 0.8, 0.9, 1.0), (5.0, 10.0))


def place(controllers: Sequence, set_name: str, x: str, y: str, grid=_GRID) -> dict[str, dict]:
    """Each controller's ``(worst_x, worst_y)`` and every verdict's worst ratio over
    ``grid`` from its audit; ``controllers``: specs (registered names, run directories,
    LTI files) or :class:`~classical.base.Controller` objects, keyed by spec or name."""
    from studies.audit import audit_grid
    from studies.resolve import resolve_controller

    names = _y_names(set_name, x, y)
    out = {}
    for spec in controllers:
        c = resolve_controller(spec) if isinstance(spec, str) else spec
        g = audit_grid(c, *grid)
        rs = [audit_ratios(p) for p in g.points]
        per = {n: min(r[n] for r in rs) for n in _names()}
        out[spec if isinstance(spec, str) else c.name] = {
            "x": per[x],
            "y": min(per[n] for n in names),
            "per_verdict": per,
        }
    return out


def load_frontier(path: str | Path) -> dict[str, Any]:
    """The ``frontier.json`` of a ``lanekeep frontier`` output directory ``path``."""
    f = Path(path) / "frontier.json"
    try:
        data = json.loads(f.read_text())
        fronts = data["fronts"]
        f0 = fronts[0]
        _ = (f0["set_name"], f0["x"], f0["y"], f0["points"], data["placed"])
    except (OSError, ValueError, KeyError, IndexError, TypeError) as exc:
        raise ValueError(
            f"frontier {path}: not an output directory of `lanekeep frontier` "
            f"({type(exc).__name__}: {exc})"
        ) from None
    return data


def front_figure(fronts: Sequence[dict[str, Any]], placed: dict[str, dict]):
    """The fronts (``Front.to_json`` dicts, one curve each) with the ``placed``
    controllers marked (triangles: run directories or files; squares: registered names);
    ratios above 3 are drawn at 3. Returns ``(fig, ax)``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f0 = fronts[0]
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    for f in fronts:
        xs, ys = [p["x"] for p in f["points"]], [p["y"] for p in f["points"]]
        ax.plot(xs, ys, "o-", label=f"{f['structure']} (front)")
    for name, d in placed.items():
        xv, yv = min(d["x"], 3.0), min(d["y"], 3.0)
        ax.plot(xv, yv, "k^" if "/" in name else "ks", ms=6)
        ax.annotate(
            Path(name).name, (xv, yv), textcoords="offset points", xytext=(4, 4), fontsize=8
        )
    ax.axhline(1.0, color="g", lw=0.8, ls="--")
    ax.axvline(1.0, color="g", lw=0.8, ls="--")
    ax.set_xlabel(f"worst {f0['x']} ratio over the grid (>= 1 passes)")
    ax.set_ylabel(f"worst {'other verdict' if f0['y'] == 'rest' else f0['y']} ratio (>= 1 passes)")
    ax.set_title(f"{f0['set_name']} set: {f0['x']} against {f0['y']}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig, ax


def front_markdown(fronts: Sequence[dict[str, Any]], placed: dict[str, dict]) -> list[str]:
    """The fronts' table (level, worst x, worst y, the three worst of y) and the placed
    controllers' table, as Markdown lines."""
    L = [
        "| structure | level | worst x | worst y | binding (the three worst of y) |",
        "|---|---|---|---|---|",
    ]
    for f in fronts:
        names = _y_names(f["set_name"], f["x"], f["y"])
        for p in f["points"]:
            rest = {k: v for k, v in p["per_verdict"].items() if k in names}
            worst = sorted(rest.items(), key=lambda kv: kv[1])[:3]
            L.append(
                f"| {f['structure']} | {p['level']:g} | {p['x']:.3f} | {p['y']:.3f} | "
                + ", ".join(f"{k} {v:.2f}" for k, v in worst)
                + " |"
            )
        for lvl in f["unreachable"]:
            L.append(f"| {f['structure']} | {lvl:g} | not reached | | |")
    L += ["", "| controller | worst x | worst y |", "|---|---|---|"]
    L += [f"| {n} | {d['x']:.3f} | {d['y']:.3f} |" for n, d in placed.items()]
    return L


def write_frontier(
    out_dir: str | Path,
    fronts: Sequence[Front],
    placed: dict[str, dict],
    provenance: dict[str, Any],
) -> Path:
    """``frontier.json``, ``frontier.png``, ``report.md`` and ``report.html`` (the same page,
    the figure embedded) in the new directory ``out_dir`` (all or nothing)."""
    import matplotlib.pyplot as plt

    from studies.html import write_html
    from studies.output import new_output_dir

    f0 = fronts[0]
    js = [f.to_json() for f in fronts]
    with new_output_dir(out_dir) as tmp:
        fig, _ax = front_figure(js, placed)
        fig.savefig(tmp / "frontier.png", dpi=110)
        plt.close(fig)
        data = {"fronts": js, "placed": placed, "provenance": provenance}
        (tmp / "frontier.json").write_text(
            json.dumps(data, indent=1, allow_nan=False, default=float) + "\n"
        )
        L = [
            f"# Design frontier: `{f0.x}` against `{f0.y}` ({f0.set_name} set)",
            "",
            f"Command: `{provenance.get('command', '')}`",
            "",
            "![frontier](frontier.png)",
            "",
            *front_markdown(js, placed),
        ]
        (tmp / "report.md").write_text("\n".join(L) + "\n")
        write_html(tmp / "report.md")
    return Path(out_dir)

"""The report of a sweep: ``DIR/report/`` with ``report.md``, ``report.html`` (figures
embedded, self-contained), ``report.json`` and the figures.

Figures: the IQM of every metric with its 95 % CI per learned configuration, the classical
designs as reference lines (with their CIs over the episodes); performance profiles; the
probabilities of improvement over each classical design. Tables: the same numbers, and
every cell with links to its own evaluation and audit reports. Definitions:
:mod:`studies.sweep_stats`.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from studies.sweep_stats import METRICS, SweepScores

__all__ = ["write_sweep_report"]


def _fmt(x: float | None, digits: int = 3) -> str:
    return "∞/undefined" if x is None else f"{x:.{digits}g}"


def _md(label: str) -> str:
    """A label for a Markdown table cell (its pipes escaped)."""
    return label.replace("|", "\\|")


def _ci(entry: dict[str, Any]) -> str:
    lo, hi = entry["ci"]
    return f"{_fmt(entry['iqm'])} [{_fmt(lo)}, {_fmt(hi)}]"


def intervals_plot(stats: dict[str, Any]):
    """IQM ± 95 % CI per metric (one panel each); classical designs as reference lines."""
    import matplotlib.pyplot as plt

    names = list(stats["learned"])
    fig, axes = plt.subplots(
        3, 3, figsize=(13, 2.2 + 0.45 * len(names) * 3), squeeze=False, layout="constrained"
    )
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, m in zip(axes.flat, METRICS, strict=False):
        for i, name in enumerate(names):
            e = stats["learned"][name][m.key]
            if e["iqm"] is None:
                ax.text(0.5, i, "not finite", va="center", transform=ax.get_yaxis_transform())
                continue
            lo, hi = (np.nan if x is None else x for x in e["ci"])
            ax.errorbar(
                [e["iqm"]],
                [i],
                xerr=[[e["iqm"] - lo], [hi - e["iqm"]]],
                fmt="o",
                color="k",
                capsize=4,
            )
        for j, (ref, c) in enumerate(stats["classical"].items()):
            e = c[m.key]
            if e["iqm"] is None:
                continue
            col = colors[j % len(colors)]
            ax.axvline(e["iqm"], color=col, ls="--", lw=1.2, label=ref)
            lo, hi = e["ci"]
            if lo is not None and hi is not None and hi > lo:
                ax.axvspan(lo, hi, color=col, alpha=0.12)
        ax.set_yticks(range(len(names)), names, fontsize=8)
        ax.set_ylim(-0.7, len(names) - 0.3)
        ax.set_title(
            f"{m.label} ({'higher' if m.higher_is_better else 'lower'} is better)", fontsize=9
        )
        ax.grid(axis="x", alpha=0.3)
    if stats["classical"]:
        axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(
        "IQM with 95 % stratified-bootstrap CIs over seeds (dashed: classical designs, "
        "band: their CI over the episodes)",
        fontsize=10,
    )
    return fig


def profiles_plot(scores: SweepScores):
    """Performance profiles: fraction of runs x tasks scores better than τ, per metric."""
    import matplotlib.pyplot as plt

    from studies.sweep_stats import performance_profile

    fig, axes = plt.subplots(3, 3, figsize=(13, 10), squeeze=False, layout="constrained")
    groups = [(n, s, "-") for n, s in scores.learned.items()]
    groups += [(n, s, "--") for n, s in scores.classical.items()]
    for ax, m in zip(axes.flat, METRICS, strict=False):
        allv = np.concatenate([s[m.key].ravel() for _n, s, _ls in groups])
        allv = allv[np.isfinite(allv)]
        if allv.size == 0:
            ax.set_title(f"{m.label}: no finite values", fontsize=9)
            continue
        lo, hi = float(allv.min()), float(allv.max())
        pad = 0.05 * (hi - lo) if hi > lo else max(abs(lo) * 0.05, 1e-3)
        taus = np.linspace(lo - pad, hi + pad, 101)
        for name, s, ls in groups:
            ax.plot(
                taus,
                performance_profile(s[m.key], taus, m.higher_is_better),
                ls=ls,
                label=name,
                drawstyle="steps-post",
            )
        ax.set_xlabel(f"τ: {m.label}", fontsize=8)
        ax.set_ylabel(f"fraction {'>' if m.higher_is_better else '<'} τ", fontsize=8)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(
        "Performance profiles (solid: learned configurations over seeds x episodes; "
        "dashed: classical designs)",
        fontsize=10,
    )
    return fig


def improvement_plot(stats: dict[str, Any]):
    """P(learned better than classical) with 95 % CIs, per pair and metric."""
    import matplotlib.pyplot as plt

    pairs = list(stats["improvement"])
    fig, axes = plt.subplots(
        3, 3, figsize=(13, 2.2 + 0.4 * len(pairs) * 3), squeeze=False, layout="constrained"
    )
    for ax, m in zip(axes.flat, METRICS, strict=False):
        for i, pair in enumerate(pairs):
            e = stats["improvement"][pair][m.key]
            lo, hi = e["ci"]
            ax.errorbar(
                [e["p"]], [i], xerr=[[e["p"] - lo], [hi - e["p"]]], fmt="s", color="C0", capsize=3
            )
        ax.axvline(0.5, color="0.5", lw=1)
        ax.set_xlim(-0.03, 1.03)
        ax.set_yticks(range(len(pairs)), pairs, fontsize=7)
        ax.set_title(m.label, fontsize=9)
    fig.suptitle(
        "Probability of improvement P(learned better than classical), 95 % CIs", fontsize=10
    )
    return fig


def _markdown(spec, stats: dict[str, Any], cells: list[dict[str, Any]], figures: dict[str, str]):
    lines = ["# lanekeep sweep report", ""]
    ev = spec.evaluation
    lines += [
        f"- **cells**: {len(cells)} ({len(spec.classical)} classical designs, "
        f"{len(cells) - len(spec.classical)} training runs: {', '.join(spec.algos)} × "
        f"{', '.join(spec.presets)} × {', '.join(spec.scenarios)} × seeds "
        f"{', '.join(map(str, spec.seeds))}; steps: {spec.steps or 'the presets'})",
        f"- **evaluation**: scenario {ev['scenario']}, {ev['episodes']} episodes, seeds "
        f"{ev['seed']}..{ev['seed'] + ev['episodes'] - 1} (the same episodes for every "
        f"controller){'; env ' + json.dumps(ev['env']) if ev['env'] else ''}",
        f"- **audit grid**: v = {list(spec.audit['v'])} m/s × µ = {list(spec.audit['mu'])} × "
        f"actuator {list(spec.audit['actuator_hz'])} Hz",
        f"- **statistics**: interquartile mean (IQM) with 95 % stratified-bootstrap CIs "
        f"(rliable, percentile, {stats['bootstrap']['reps']} resamples, seed "
        f"{stats['bootstrap']['seed']}); env metrics pool runs × episodes, audit metrics one "
        "value per run (worst over the grid). Classical designs: exact audit values, env CIs "
        "over the episodes. Definitions: `studies/sweep_stats.py`.",
        "",
        "## Aggregates (IQM [95 % CI])",
        "",
    ]
    configs = list(stats["learned"]) + list(stats["classical"])
    lines.append("| metric | " + " | ".join(configs) + " |")
    lines.append("|---" * (len(configs) + 1) + "|")
    for m in METRICS:
        row = [_ci(stats["learned"][n][m.key]) for n in stats["learned"]]
        for n in stats["classical"]:
            e = stats["classical"][n][m.key]
            row.append(
                _fmt(e["iqm"])
                + (" (exact)" if e["exact"] else f" [{_fmt(e['ci'][0])}, {_fmt(e['ci'][1])}]")
            )
        better = "↑" if m.higher_is_better else "↓"
        lines.append(f"| {_md(m.label)} {better} | " + " | ".join(row) + " |")
    lines.append("")
    if stats["improvement"]:
        lines += [
            "## Probability of improvement over the classical designs",
            "",
            "P(a run of the learned configuration is better than the classical design), "
            "95 % CI; 0.5 is a tie.",
            "",
        ]
        lines.append("| learned vs classical | " + " | ".join(_md(m.label) for m in METRICS) + " |")
        lines.append("|---" * (len(METRICS) + 1) + "|")
        for pair, e in stats["improvement"].items():
            lines.append(
                f"| {pair} | "
                + " | ".join(
                    f"{e[m.key]['p']:.2f} [{e[m.key]['ci'][0]:.2f}, {e[m.key]['ci'][1]:.2f}]"
                    for m in METRICS
                )
                + " |"
            )
        lines.append("")
    lines += ["## Figures", ""]
    for caption, name in figures.items():
        lines += [f"### {caption}", "", f"![{caption}]({name})", ""]
    lines += [
        "## Cells",
        "",
        "| cell | configuration | seed | train wall [s] | evaluation | audit | run |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        cid = c["cell"]["id"]
        base = f"../cells/{cid}"
        wall = c["wall_time_s"].get("train_s")
        seed = c["cell"]["seed"]
        run = f"[run]({base}/run/summary.json)" if c["cell"]["kind"] == "learned" else "-"
        lines.append(
            f"| {cid} | {c['cell']['name']} | {seed if seed >= 0 else '-'}"
            f" | {'-' if wall is None else f'{wall:.0f}'} | [report]({base}/evaluation/report.md)"
            f" | [report]({base}/audit/report.md) | {run} |"
        )
    lines.append("")
    return "\n".join(lines)


def write_sweep_report(sweep_dir: str | Path, spec, *, reps: int = 2000) -> Path:
    """Compute the statistics and write ``DIR/report/`` (replacing an earlier one whole)."""
    import matplotlib.pyplot as plt

    from lanekeep_env.serialize import jsonify
    from studies.html import write_html
    from studies.sweep_cell import cell_dir
    from studies.sweep_stats import collect_scores, summarize

    sweep_dir = Path(sweep_dir)
    scores = collect_scores(sweep_dir, spec)
    stats = summarize(scores, reps=reps, seed=spec.evaluation["seed"])
    cells = [json.loads((cell_dir(sweep_dir, c) / "cell.json").read_text()) for c in spec.cells()]
    for c in spec.cells():  # each cell's own reports as HTML too, for the links
        for part in ("evaluation", "audit"):
            md = cell_dir(sweep_dir, c) / part / "report.md"
            if not md.with_suffix(".html").is_file():
                write_html(md)
    out = sweep_dir / "report"
    tmp = Path(tempfile.mkdtemp(prefix=".report.", dir=sweep_dir))
    try:
        figs = {
            "IQM and 95 % confidence intervals": ("intervals.png", intervals_plot(stats)),
            "Performance profiles": ("profiles.png", profiles_plot(scores)),
        }
        if stats["improvement"]:
            figs["Probability of improvement over the classical designs"] = (
                "improvement.png",
                improvement_plot(stats),
            )
        captions = {}
        for caption, (name, fig) in figs.items():
            fig.savefig(tmp / name, dpi=90)
            plt.close(fig)
            captions[caption] = name
        (tmp / "report.md").write_text(_markdown(spec, stats, cells, captions))
        raw = {
            "learned": {
                n: {k: v.tolist() for k, v in s.items()} for n, s in scores.learned.items()
            },
            "classical": {
                n: {k: v.tolist() for k, v in s.items()} for n, s in scores.classical.items()
            },
        }
        data = {"spec": spec.to_dict(), "statistics": stats, "scores": raw, "cells": cells}
        (tmp / "report.json").write_text(json.dumps(jsonify(data), indent=1) + "\n")
        # tmp is a sibling of DIR/report, so the relative links resolve the same from it
        write_html(tmp / "report.md", title="lanekeep sweep report")
        tmp.chmod(0o755)
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=".report.old.", dir=sweep_dir))
            out.replace(old)  # onto the empty directory
        tmp.rename(out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out

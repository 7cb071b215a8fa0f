"""The comparison report (``lanekeep report``): learned and classical controllers side by side.

For every controller (a registry name or a training run directory):

- the loop audit over the grid v x mu x actuator (:func:`studies.audit.audit_grid`); a
  learned policy is audited through its linearization at the lane centre
  (:meth:`agents.policy.LearnedController.lti`), so one analysis applies to all;
- the paired evaluation in the env on the same seeded episodes
  (:func:`studies.evaluate.evaluate`);
- for learned policies, the trim, the Jacobian check and the validity study of the
  linearization at the focus point (:mod:`agents.linearize`, :mod:`agents.validity`):
  closed- and open-loop comparison, the loop's amplification and the case (the policy is
  nonlinear / the loop is fragile / the linearization is trustworthy) in one sentence.

:func:`write_comparison` writes ``report.md`` (with the figures), ``report.json`` and the PNG
figures: heat maps of phase margin, damping and ‖H‖/bound over v x mu, loop Bode and
closed-loop poles overlaid at the focus point, and the worst evaluation episode.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lanekeep_env.controller import Controller
from studies.audit import (
    DEFAULT_ACTUATOR_HZ,
    DEFAULT_MU,
    DEFAULT_V,
    VERDICT_SETS,
    VERDICTS,
    AuditGrid,
    audit_grid,
    check_grid,
    loop_response,
)
from studies.evaluate import EvaluationResult, evaluate
from studies.learned import is_learned, learned_markdown, learned_section
from studies.measured_margins import EXCITATIONS, MarginPoint, measure_margins
from studies.output import check_new_output_dir, new_output_dir

__all__ = ["Comparison", "compare", "summary_lines", "write_comparison"]


@dataclass
class Comparison:
    """Everything the comparison report shows.

    Attributes
    ----------
    controllers : list of Controller
    audits : dict name -> AuditGrid
    evaluation : EvaluationResult
    learned : dict name -> dict
        Trim, Jacobian check, validity study (JSON-ready), its case and verdict sentence.
    focus : (v, mu, actuator_hz)
        Operating point of the overlaid Bode and pole figures and of the validity study.
    """

    controllers: list[Controller]
    audits: dict[str, AuditGrid]
    evaluation: EvaluationResult
    learned: dict[str, dict[str, Any]] = field(default_factory=dict)
    focus: tuple[float, float, float] = (40.0, 0.5, 5.0)
    margins: list[MarginPoint] = field(default_factory=list)
    crosscheck: Any = None  # studies.crosscheck.CrosscheckResult (``--crosscheck``)
    #: ``--frontier``: the source directory, its fronts and these controllers placed on them
    frontier: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "controllers": [c.name for c in self.controllers],
            "focus": {"v": self.focus[0], "mu": self.focus[1], "actuator_hz": self.focus[2]},
            "summary": summary_table(self),
            "audits": {n: g.to_json() for n, g in self.audits.items()},
            "evaluation": self.evaluation.to_json(),
            "learned": self.learned,
            "margins": {"points": [p.to_json() for p in self.margins]},
            "crosscheck": None if self.crosscheck is None else self.crosscheck.to_json(),
            "frontier": self.frontier,
        }


def compare(
    specs: Sequence[str | Controller],
    *,
    scenario: str = "nominal",
    episodes: int = 20,
    seed: int = 0,
    v: Sequence[float] = DEFAULT_V,
    mu: Sequence[float] = DEFAULT_MU,
    actuator_hz: Sequence[float] = DEFAULT_ACTUATOR_HZ,
    focus: tuple[float, float, float] = (40.0, 0.5, 5.0),
    eval_overrides: dict[str, Any] | None = None,
    progress: bool = True,
    margins: bool = True,
    excitations: Sequence[float] = EXCITATIONS,
    crosscheck: bool = False,
    frontier: str | Path | None = None,
) -> Comparison:
    """Audit, evaluate and (for learned policies) linearize every controller in ``specs``;
    with ``margins``, also measure every controller's margins in the env at the focus point
    at each of ``excitations`` (:mod:`studies.measured_margins`); with ``crosscheck``, also
    run them on highway-env's nonlinear vehicle and the linearity sweep
    (:mod:`studies.crosscheck`); with ``frontier`` (an output directory of ``lanekeep
    frontier``), also place every controller on its fronts (:func:`studies.frontier.place`,
    over the fronts' own grid)."""
    from studies.resolve import resolve_controller

    check_grid(v, mu, actuator_hz)
    check_grid([focus[0]], [focus[1]], [focus[2]])
    if not specs:
        raise ValueError("CONTROLLER: give at least one controller or run directory")
    front = None
    if frontier is not None:  # a bad directory is refused before anything runs
        from studies.frontier import load_frontier

        front = load_frontier(frontier)
    ctrls = [resolve_controller(s) if isinstance(s, str) else s for s in specs]
    if crosscheck:  # refuse an unsupported scenario before anything runs
        from studies.crosscheck import check_crosscheck

        check_crosscheck(ctrls, scenario, **(eval_overrides or {}))

    def say(msg: str) -> None:
        if progress:
            print(f"[report] {msg}", file=sys.stderr, flush=True)

    audits = {}
    for c in ctrls:
        say(f"audit {c.name} over {len(v)} x {len(mu)} x {len(actuator_hz)} points")
        audits[c.name] = audit_grid(c, v, mu, actuator_hz)
    say(f"evaluate {len(ctrls)} controllers on {episodes} '{scenario}' episodes, seed {seed}")
    ev = evaluate(ctrls, scenario, episodes, seed, progress=progress, **(eval_overrides or {}))
    learned = {}
    for c in ctrls:
        if is_learned(c):
            say(f"linearization validity of {c.name} at v = {focus[0]:g} m/s")
            learned[c.name] = learned_section(c, *focus)
    measured: list[MarginPoint] = []
    if margins:
        say(f"measure margins in the env at the focus point, excitations {list(excitations)}")
        measured = measure_margins(
            ctrls, [focus[0]], [focus[1]], [focus[2]], excitations, progress=progress
        )
    cc = None
    if crosscheck:  # the same episodes on highway-env's nonlinear vehicle
        from studies.crosscheck import crosscheck as run_crosscheck
        from studies.crosscheck import linearity_sweep

        say(f"cross-check on highway-env: {episodes} '{scenario}' episodes, seed {seed}")
        cc = run_crosscheck(
            ctrls, scenario, episodes, seed, progress=progress, **(eval_overrides or {})
        )
        say(f"linearity sweep of the vehicle, driven by {ctrls[0].name}'s steering")
        cc.sweep = linearity_sweep(ctrls[0], progress=progress)
    placed = None
    if front is not None:
        from studies.frontier import place

        f0 = front["fronts"][0]
        say(f"place {len(ctrls)} controllers on the frontier {f0['x']} against {f0['y']}")
        placed = {
            "source": str(frontier),
            "fronts": front["fronts"],
            "placed": place(ctrls, f0["set_name"], f0["x"], f0["y"]),
        }
    return Comparison(
        ctrls, audits, ev, learned, tuple(float(x) for x in focus), measured, cc, placed
    )


def summary_table(cmp: Comparison) -> dict[str, dict[str, Any]]:
    """Per controller: fraction of grid points passing each audit verdict, and the
    evaluation's pass and failure rates and mean/CVaR peak |dy_S|."""
    out = {}
    for c in cmp.controllers:
        s = cmp.audits[c.name].summary()
        es = cmp.evaluation.summary[c.name]
        out[c.name] = {
            "audit": {k: s[k]["fraction"] for k in (*VERDICTS, *VERDICT_SETS, "all")},
            "eval_pass_rate": es.pass_rate,
            "eval_failure_rate": es.failure_rate,
            "eval_mean_peak_dy_m": es.mean["peak_dy_m"],
            "eval_cvar_peak_dy_m": es.cvar["peak_dy_m"],
        }
    return out


def summary_lines(cmp: Comparison) -> list[str]:
    """Generated sentences: which controller meets which requirement, in numbers."""
    table = summary_table(cmp)
    n = len(next(iter(cmp.audits.values())).points)
    lines = []
    for name, row in table.items():
        a = row["audit"]
        met = [k for k in VERDICTS if a[k] == 1.0]
        partly = [f"{k} {a[k]:.0%}" for k in VERDICTS if 0.0 < a[k] < 1.0]
        never = [k for k in VERDICTS if a[k] == 0.0]
        s = (
            f"**{name}**: the project's verdict set at {a['project']:.0%} and the paper's at "
            f"{a['paper']:.0%} of the {n} grid points"
        )
        if met:
            s += f"; everywhere: {', '.join(met)}"
        if partly:
            s += f"; in part: {', '.join(partly)}"
        if never:
            s += f"; nowhere: {', '.join(never)}"
        s += (
            f". In the env ({cmp.evaluation.episodes} '{cmp.evaluation.scenario.name}' episodes):"
            f" pass rate {row['eval_pass_rate']:.0%} against {cmp.evaluation.dy_limit_m:g} m,"
            f" lane departures {row['eval_failure_rate']:.0%}, mean peak |Δy_S| "
            f"{row['eval_mean_peak_dy_m']:.3f} m (CVaR {row['eval_cvar_peak_dy_m']:.3f} m)."
        )
        if name in cmp.learned:
            s += f" Linearization ({cmp.learned[name].get('case', '—')}): "
            s += cmp.learned[name]["verdict"]
        lines.append(s)
    return lines


def _fmt(x: Any, f: str = ".3g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return format(x, f)


def _markdown(cmp: Comparison, figures: dict[str, str]) -> str:
    v, mu, hz = cmp.focus
    L = ["# lanekeep comparison report", ""]
    L += [
        "Controllers: " + ", ".join(f"`{c.name}` ({c.describe()})" for c in cmp.controllers),
        "",
        "Every controller, classical or learned, is audited through its LTI form (a learned "
        "policy through its linearization at the lane centre, Δy = 0) over the same grid of "
        "operating points, and evaluated in the env on the same seeded episodes.",
        "",
        "## Summary",
        "",
    ]
    L += [f"- {s}" for s in summary_lines(cmp)]
    L += ["", "## Audit verdicts (fraction of grid points passing)", ""]
    L += [
        "Sets: `project` = "
        + ", ".join(VERDICT_SETS["project"])
        + "; `paper` = "
        + ", ".join(VERDICT_SETS["paper"])
        + ".",
        "",
    ]
    keys = (*VERDICTS, *VERDICT_SETS, "all")
    head = ["controller", *VERDICTS, *(f"set {k}" for k in VERDICT_SETS), "all"]
    L += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, row in summary_table(cmp).items():
        L.append("| " + " | ".join([name, *(f"{row['audit'][k]:.0%}" for k in keys)]) + " |")
    L += ["", f"## Margins at the focus point v = {v:g} m/s, µ = {mu:g}, actuator {hz:g} Hz", ""]
    cols = [
        ("stable", "stable", "s"),
        ("GM [dB]", "gain_margin_db", ".3g"),
        ("PM [deg]", "phase_margin_deg", ".3g"),
        ("delay margin [s]", "delay_margin_s", ".3g"),
        ("disk α", "disk_margin_alpha", ".3g"),
        ("crossover [Hz]", "crossover_hz", ".3g"),
        ("min damping", "min_damping", ".3f"),
        ("car D_p", "car_D_p", ".3f"),
        ("‖H‖∞/bound", None, ".3g"),
        ("bandwidth [Hz]", "bandwidth_hz", ".3g"),
        ("peak Δy step [m]", "peak_dy_step_m", ".3f"),
    ]
    L += ["| controller | " + " | ".join(c[0] for c in cols) + " |", "|---|" + "---|" * len(cols)]
    for name, g in cmp.audits.items():
        p = min(g.points, key=lambda q: abs(q.v - v) + abs(q.mu - mu) + abs(q.actuator_hz - hz))
        cells = []
        for _, key, f in cols:
            if key is None:
                cells.append(_fmt(p.H_inf / p.H_bound, f))
            elif key == "stable":
                cells.append("yes" if p.stable else "**no**")
            else:
                cells.append(_fmt(getattr(p, key), f))
        L.append(f"| {name} | " + " | ".join(cells) + " |")
    L += ["", "## Evaluation in the env (paired episodes)", ""]
    from studies.evaluate_report import summary_table as eval_table

    L += [eval_table(cmp.evaluation, "md")]
    if cmp.learned:
        L += ["## Learned policies: trim and validity of the linearization", ""]
        for name, d in cmp.learned.items():
            L += learned_markdown(name, d)
    if cmp.margins:
        from studies.margins_report import margins_markdown

        L += ["## Linear audit vs measured", "", *margins_markdown(cmp.margins)]
    if cmp.crosscheck is not None:
        from studies.crosscheck import crosscheck_markdown

        L += crosscheck_markdown(cmp.crosscheck)
    if cmp.frontier is not None:
        from studies.frontier import front_markdown

        f0 = cmp.frontier["fronts"][0]
        L += [
            "## Design frontier",
            "",
            f"The front of `{cmp.frontier['source']}` ({f0['set_name']} set: the worst "
            f"`{f0['x']}` ratio over its grid against the worst ratio of "
            f"{'every other verdict' if f0['y'] == 'rest' else '`' + f0['y'] + '`'}; "
            ">= 1 passes), with this report's controllers placed on it from their audits "
            "over the same grid. The front comes from a local optimizer, so it is a lower "
            "bound on what each structure can reach.",
            "",
            *front_markdown(cmp.frontier["fronts"], cmp.frontier["placed"]),
            "",
        ]
    L += ["## Figures", ""]
    for caption, fname in figures.items():
        L += [f"### {caption}", "", f"![{caption}]({fname})", ""]
    return "\n".join(L) + "\n"


def write_comparison(cmp: Comparison, out_dir: str | Path) -> Path:
    """Write ``report.md``, ``report.html`` (the same, figures embedded), ``report.json`` and
    the figures into the new directory ``out_dir``.

    Raises
    ------
    ValueError
        ``out_dir`` exists and is not an empty directory (nothing is overwritten).
    """
    import matplotlib.pyplot as plt

    from studies import compare_plots as cp
    from studies.evaluate import replay
    from studies.evaluate_plots import episode_plot
    from studies.html import write_html

    out = check_new_output_dir(out_dir)
    with new_output_dir(out) as tmp:
        v, mu, hz = cmp.focus
        resp = {
            c.name: loop_response(c, v, mu, hz, geometry=cmp.audits[c.name].geometry)
            for c in cmp.controllers
        }
        pts = {
            n: min(g.points, key=lambda q: abs(q.v - v) + abs(q.mu - mu) + abs(q.actuator_hz - hz))
            for n, g in cmp.audits.items()
        }
        ev = cmp.evaluation
        worst = max(
            range(ev.episodes),
            key=lambda i: max(ev.per_episode[n][i].peak_dy_m for n in ev.controllers),
        )
        traces = replay(cmp.controllers, ev, worst)
        heat = cp.grid_heatmap_plot
        figs = {
            "Phase margin over v × µ": (
                "heat_phase_margin.png",
                heat(cmp.audits, "phase_margin_deg"),
            ),
            "Least closed-loop damping over v × µ": (
                "heat_damping.png",
                heat(cmp.audits, "min_damping"),
            ),
            "‖H‖∞ relative to bound (17) over v × µ": (
                "heat_H_ratio.png",
                heat(cmp.audits, "H_ratio", worst="max"),
            ),
            "Loop Bode diagrams at the focus point": (
                "bode_overlay.png",
                cp.bode_overlay_plot(resp),
            ),
            "Closed-loop poles at the focus point": (
                "poles_overlay.png",
                cp.pole_overlay_plot(pts),
            ),
            f"Worst evaluation episode (seed {ev.seed + worst})": (
                "worst_episode.png",
                episode_plot(
                    traces, title=f"episode seed {ev.seed + worst}", dy_limit_m=ev.dy_limit_m
                ),
            ),
        }
        if cmp.margins:
            from studies.margins_report import margins_plot

            figs["Measured against linear margins (linear audit vs measured)"] = (
                "margins_vs_linear.png",
                margins_plot(cmp.margins),
            )
        if cmp.crosscheck is not None:
            from studies.crosscheck import crosscheck_figures

            figs.update(crosscheck_figures(cmp.crosscheck))
        if cmp.frontier is not None:
            from studies.frontier import front_figure

            figs["Design frontier, with these controllers placed"] = (
                "frontier.png",
                front_figure(cmp.frontier["fronts"], cmp.frontier["placed"]),
            )
        captions = {}
        for caption, (name, (fig, _ax)) in figs.items():
            fig.savefig(tmp / name, dpi=100)
            plt.close(fig)
            captions[caption] = name
        (tmp / "report.md").write_text(_markdown(cmp, captions))
        write_html(tmp / "report.md")  # report.html: the same page, figures embedded
        (tmp / "report.json").write_text(json.dumps(cmp.to_json(), indent=1, default=str) + "\n")
    return out

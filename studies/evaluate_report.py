"""Tables and the report directory of a paired evaluation (``lanekeep evaluate``).

:func:`summary_table` renders the aggregate table (Markdown or plain text);
:func:`write_report` writes ``report.md``, ``evaluation.json`` and one PNG per distinct
worst episode into a new directory, atomically (a temporary sibling directory renamed at
the end), so that no partial report is left behind.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from lanekeep_env.controller import Controller
from studies.evaluate import EPISODE_METRICS, EvaluationResult, replay
from studies.output import check_new_output_dir, new_output_dir

__all__ = ["render_markdown", "summary_table", "write_report"]

#: Columns of the summary table: (header, getter of a ControllerSummary, format).
_COLUMNS = (
    ("d_S [m]", lambda s: s.geometry.d_s, "{:.3g}"),
    ("pass", lambda s: s.pass_rate, "{:.0%}"),
    ("fail", lambda s: s.failure_rate, "{:.0%}"),
    ("peak|dy_S| mean [m]", lambda s: s.mean["peak_dy_m"], "{:.3f}"),
    ("peak|dy_S| CVaR [m]", lambda s: s.cvar["peak_dy_m"], "{:.3f}"),
    ("RMS dy_S [m]", lambda s: s.mean["rms_dy_m"], "{:.3f}"),
    ("peak|dy_CG| [m]", lambda s: s.mean["peak_dy_cg_m"], "{:.3f}"),
    ("RMS ay [m/s2]", lambda s: s.mean["rms_ay"], "{:.3f}"),
    ("peak ay [m/s2]", lambda s: s.mean["peak_ay"], "{:.3f}"),
    ("peak jerk [m/s3]", lambda s: s.mean["peak_jerk"], "{:.3g}"),
    ("jerk 0.5s [m/s3]", lambda s: s.mean["jerk_0p5s"], "{:.3g}"),
    ("ISO ay<=3", lambda s: s.comfort_ay_pass_rate, "{:.0%}"),
    ("ISO jerk<=5", lambda s: s.comfort_jerk_pass_rate, "{:.0%}"),
    ("RMS rate [rad/s]", lambda s: s.mean["rms_steer_rate"], "{:.3g}"),
    ("ay 5-10Hz [m/s2]", lambda s: s.mean["ay_5_10hz"], "{:.3g}"),
    ("sat [%]", lambda s: 100 * s.saturation_fraction, "{:.2g}"),
    ("rate-lim [%]", lambda s: 100 * s.rate_limited_fraction, "{:.2g}"),
)


def _rows(result: EvaluationResult) -> tuple[list[str], list[list[str]]]:
    head = ["controller", *(c[0] for c in _COLUMNS)]
    rows = [
        [name, *(fmt.format(get(result.summary[name])) for _, get, fmt in _COLUMNS)]
        for name in result.controllers
    ]
    return head, rows


def summary_table(result: EvaluationResult, fmt: str = "text") -> str:
    """The aggregate table: ``fmt`` is ``"text"`` (aligned columns) or ``"md"`` (Markdown).

    Means over episodes unless the header says CVaR; definitions in :mod:`studies.evaluate`.
    """
    head, rows = _rows(result)
    if fmt == "md":
        head = [h.replace("|", "\\|") for h in head]  # a bare | would split the cell
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines) + "\n"
    if fmt != "text":
        raise ValueError(f"fmt must be 'text' or 'md', got {fmt!r}")
    widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]
    out = [
        "  ".join(
            x.rjust(w) if i else x.ljust(w) for i, (x, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in [head, *rows]
    ]
    return "\n".join(out) + "\n"


def _header(result: EvaluationResult) -> str:
    sc = result.scenario
    return (
        f"scenario {sc.name}, {result.episodes} episodes, seeds {result.seed}.."
        f"{result.seed + result.episodes - 1} (episode i: reset(seed = {result.seed} + i) for "
        f"every controller), dt = {sc.dt} s, {sc.episode_steps} steps, pass: peak |dy_S| <= "
        f"{result.dy_limit_m} m and no lane departure (front bumper, d_lane = {sc.d_lane} m, "
        f"beyond {sc.lane_margin} m), "
        f"CVaR alpha = {result.cvar_alpha}"
    )


def render_markdown(result: EvaluationResult, figures: dict[str, str]) -> str:
    """The Markdown report: header, summary table, definitions, draws, figures."""
    L = [f"# Paired evaluation: {', '.join(result.controllers)}", "", _header(result), ""]
    L += ["## Summary (means over episodes; CVaR: mean of the worst alpha fraction)", ""]
    L += [summary_table(result, "md")]
    L += ["Controllers:", ""]
    for name in result.controllers:
        s = result.summary[name]
        L.append(
            f"- `{name}`: {s.description} (d_S = {s.geometry.d_s:g} m, d_T = "
            f"{s.geometry.d_t:g} m; worst episode {s.worst_episode}; rate-limited steps "
            f"{100 * s.rate_limited_fraction:.2g} %)"
        )
    L += ["", "## CVaR of every metric", ""]
    L += ["| controller | " + " | ".join(f"{k} [{u}]" for k, u in EPISODE_METRICS.items()) + " |"]
    L += ["|" + "---|" * (len(EPISODE_METRICS) + 1)]
    for name in result.controllers:
        cv = result.summary[name].cvar
        L.append(f"| {name} | " + " | ".join(f"{cv[k]:.4g}" for k in EPISODE_METRICS) + " |")
    L += [
        "",
        "Definitions (studies/evaluate.py): dy_S at each controller's own sensor S (the "
        "paper's requirement), dy_CG at the CG (common to all); ay = ay_S, the lateral "
        "acceleration at S (true signal, curve's v^2 rho included); jerk = finite difference "
        "of ay_S; steering rate = finite difference of the applied delta; ay 5-10Hz = RMS of "
        "ay_S in 5-10 Hz from its Welch PSD; sat = steps with the controller's command beyond "
        "the angle limit. Episodes that left the lane are measured up to the departure only "
        "(censored: their peak |dy_S| is just above the lane margin).",
        "",
        "## Episodes (identical for every controller)",
        "",
        "| episode | seed | v0 [m/s] | mu0 | actuator [Hz] | road | curvature events "
        "(step, 1/m) | mu events | accel [m/s^2] | "
        + " | ".join(f"{n} peak dy_S [m]" for n in result.controllers)
        + " |",
        "|" + "---|" * (9 + len(result.controllers)),
    ]
    for i, d in enumerate(result.draws):
        rho = ", ".join(f"({k}, {r:.3g})" for k, r in d["rho_events"]) or "-"
        mu = ", ".join(f"({k}, {m:g})" for k, m in d["mu_events"]) or "-"
        peaks = " | ".join(f"{result.per_episode[n][i].peak_dy_m:.3f}" for n in result.controllers)
        L.append(
            f"| {i} | {result.seed + i} | {d['v0']:g} | {d['mu0']:g} | {d['bandwidth_hz']:g} "
            f"| {d['road']} | {rho} | {mu} | {d['accel']:.3g} | {peaks} |"
        )
    if figures:
        L += ["", "## Worst episodes", ""]
        for caption, name in figures.items():
            L += [f"### {caption}", "", f"![{caption}]({name})", ""]
    return "\n".join(L) + "\n"


def write_report(
    result: EvaluationResult, controllers: Sequence[Controller], out_dir: str | Path
) -> Path:
    """Write ``report.md``, ``evaluation.json`` and worst-episode PNGs into ``out_dir``.

    The worst episode of each controller (largest peak |dy_S|) is re-run for every
    controller (:func:`studies.evaluate.replay`) and plotted; controllers sharing a worst
    episode share its figure ``worst_episode_<i>.png``.

    Raises
    ------
    ValueError
        If ``out_dir`` exists and is not an empty directory (nothing is overwritten), or
        ``controllers`` does not match ``result.controllers``.
    """
    import matplotlib.pyplot as plt

    from studies.evaluate_plots import episode_plot

    if [c.name for c in controllers] != list(result.controllers):
        raise ValueError(
            f"controllers {[c.name for c in controllers]} do not match the result's "
            f"{result.controllers}"
        )
    out = check_new_output_dir(out_dir)
    with new_output_dir(out) as tmp:
        worst: dict[int, list[str]] = {}
        for name in result.controllers:
            worst.setdefault(result.summary[name].worst_episode, []).append(name)
        figures: dict[str, str] = {}
        for i, names in sorted(worst.items()):
            traces = replay(controllers, result, i)
            d = result.draws[i]
            title = (
                f"episode {i} (seed {result.seed + i}): v0 = {d['v0']:g} m/s, mu0 = "
                f"{d['mu0']:g}, actuator {d['bandwidth_hz']:g} Hz, road {d['road']}"
            )
            fig, _ = episode_plot(
                traces,
                title=title,
                dy_limit_m=result.dy_limit_m,
                delta_max=result.scenario.delta_max,
            )
            fname = f"worst_episode_{i}.png"
            fig.savefig(tmp / fname, dpi=100)
            plt.close(fig)
            figures[f"Episode {i}: worst for {', '.join(names)}"] = fname
        (tmp / "report.md").write_text(render_markdown(result, figures))
        (tmp / "evaluation.json").write_text(json.dumps(result.to_json(), indent=1) + "\n")
    return out

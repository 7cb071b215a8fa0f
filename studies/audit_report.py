"""Markdown report of a loop audit (:func:`studies.audit.audit_grid`), with figures.

:func:`write_report` writes ``report.md``, ``audit.json`` and the figures into a new
directory, atomically (a temporary sibling directory renamed at the end), so that no
partial report is left behind.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from lanekeep_env.controller import Controller
from lanekeep_env.params import VehicleParams
from studies.audit import (
    VERDICT_SETS,
    VERDICTS,
    AuditGrid,
    AuditPoint,
    AuditSettings,
    loop_response,
    representative_points,
)
from studies.output import check_new_output_dir, new_output_dir

__all__ = ["VERDICT_TEXT", "render_markdown", "summary_text", "write_report"]

#: What each verdict checks (thresholds from the Requirements, lanekeep_env.requirements;
#: the steering limits from the env's scenario, AuditSettings.scenario).
VERDICT_TEXT = {
    "stable": "closed loop stable (eigenvalues)",
    "H_bound": "||H||inf <= bound (17), {dy_nominal_m} / ({a_ref_max_g} g / v^2)",
    "peak_dy": "peak |dy_S| <= {dy_nominal_m} m for the step {a_ref_max_g} g / v^2",
    "bandwidth": "first -3 dB point of ddot y_ref -> ddot y_S below {bandwidth_max_hz} Hz",
    "hf_gain": "|ddot y_S / ddot y_ref| <= {hf_gain_max_db} dB at every f >= {bandwidth_max_hz} Hz",
    "damping": "least closed-loop damping (poles <= {damping_band_fraction} omega_a) >= car D_p",
    "damping_all": "every closed-loop pole damped >= {damping_floor}",
    "noise_rolloff": (
        "HF displacement gain of K <= {noise_rolloff_max_ratio} x its gain at crossover"
    ),
    "rolloff_inputs": (
        "HF gain of K from each signal it reads <= {noise_rolloff_max_ratio} x its gain at "
        "the first crossover"
    ),
    "phase_margin": "worst phase margin over all crossovers >= {phase_margin_min_deg} deg",
    "phase_margin_paper": (
        "worst phase margin over all crossovers >= {phase_margin_paper_deg} deg (the paper's)"
    ),
    "gain_margin": (
        "upper GM >= {gain_margin_min_db} dB, lower GM (if any) <= -{gain_margin_min_db} dB"
    ),
    "disk_margin": "balanced disk margin alpha >= {disk_alpha_min}",
    "steering_peak": (
        "nominal step: peak |delta| <= the env's angle limit, peak rate <= its rate limit"
    ),
    "steering_noise": (
        "RMS steering rate from the env's sensor noise <= {noise_rate_3sigma_fraction} x rate "
        "limit / 3"
    ),
}


def _sets(key: str) -> str:
    return ", ".join(name for name, keys in VERDICT_SETS.items() if key in keys) or "-"


def _f(x: float, fmt: str = ".3g") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return format(x, fmt)


def _cell(text: str) -> str:
    """Escape pipes for a Markdown table cell."""
    return text.replace("|", "\\|")


def _where(p: AuditPoint) -> str:
    return f"v = {p.v:g} m/s, mu = {p.mu:g}, actuator {p.actuator_hz:g} Hz"


def summary_text(grid: AuditGrid) -> str:
    """A few lines: fraction of points passing each verdict."""
    s = grid.summary()
    lines = [
        f"Audit of {grid.controller} (d_S = {grid.geometry.d_s:g} m, d_T = "
        f"{grid.geometry.d_t:g} m): {len(grid.points)} points in {grid.runtime_s:.2f} s"
    ]
    for key in (*VERDICTS, *VERDICT_SETS, "all"):
        e = s[key]
        label = f"set {key}" if key in VERDICT_SETS else key
        frac = f"({100 * e['fraction']:.0f}%)"
        lines.append(f"  {label:18s} {e['passed']:3d}/{e['total']:<3d} {frac}")
    return "\n".join(lines)


def _extremes(grid: AuditGrid) -> list[tuple[str, str, str]]:
    stable = [p for p in grid.points if p.stable]
    rows: list[tuple[str, str, str]] = []
    if not stable:
        return [("stable points", "none", "")]

    def add(name, key, value_fmt, reverse=False):
        vals = [p for p in stable if math.isfinite(key(p))]
        if not vals:
            rows.append((name, "none (infinite or no crossing) at every stable point", ""))
            return
        p = (max if reverse else min)(vals, key=key)
        rows.append((name, value_fmt(key(p)), _where(p)))

    add("least phase margin [deg]", lambda p: p.phase_margin_deg, lambda x: f"{x:.2f}")
    add("least upper gain margin [dB]", lambda p: p.gain_margin_db, lambda x: f"{x:.2f}")
    add(
        "largest lower gain margin [dB]",
        lambda p: p.gain_margin_lower_db,
        lambda x: f"{x:.2f}",
        True,
    )
    add("least delay margin [s]", lambda p: p.delay_margin_s, lambda x: f"{x:.4f}")
    add("least disk margin alpha", lambda p: p.disk_margin_alpha, lambda x: f"{x:.3f}")
    add("largest H_inf / H_bound", lambda p: p.H_inf / p.H_bound, lambda x: f"{x:.3f}", True)
    add("largest peak dy_S [m]", lambda p: p.peak_dy_step_m, lambda x: f"{x:.4f}", True)
    add("largest bandwidth [Hz]", lambda p: p.bandwidth_hz, lambda x: f"{x:.3f}", True)
    add("least min_damping - car D_p", lambda p: p.min_damping - p.car_D_p, lambda x: f"{x:.3f}")
    add("least damping of any pole", lambda p: p.min_damping_all, lambda x: f"{x:.3f}")
    add("largest closed-loop gain above 5 Hz", lambda p: p.hf_gain, lambda x: f"{x:.3g}", True)
    add(
        "largest roll-off ratio of any input",
        lambda p: max(p.rolloff.values(), default=math.nan),
        lambda x: f"{x:.3g}",
        True,
    )
    add(
        "largest step steering angle [rad]",
        lambda p: p.step_delta_peak_rad,
        lambda x: f"{x:.4f}",
        True,
    )
    add(
        "largest step steering rate [rad/s]",
        lambda p: p.step_rate_peak_rad_s,
        lambda x: f"{x:.3g}",
        True,
    )
    add(
        "largest noise-driven RMS steering rate [rad/s]",
        lambda p: p.noise_rate_rms_rad_s,
        lambda x: f"{x:.4f}",
        True,
    )
    return rows


def _checks(grid: AuditGrid) -> list[str]:
    d = [p.checks["gm_pole_distance"] for p in grid.points]
    d = [x for x in d if math.isfinite(x)]
    dgm = [
        abs(p.gain_margin_db - p.checks["frd_gain_margin_db"])
        for p in grid.points
        if math.isfinite(p.checks["frd_gain_margin_db"]) and math.isfinite(p.gain_margin_db)
    ]
    dpm = [
        abs(p.phase_margin_deg - p.checks["frd_phase_margin_deg"])
        for p in grid.points
        if math.isfinite(p.checks["frd_phase_margin_deg"]) and math.isfinite(p.phase_margin_deg)
    ]
    out = [
        "- Loop scaled by its gain margin: nearest closed-loop pole to j omega_pc, relative "
        f"distance at most {_f(max(d) if d else math.nan, '.2e')} over {len(d)} points "
        "(0 when margins and eigenvalues agree).",
    ]
    if dgm or dpm:
        out.append(
            "- Polynomial method vs python-control's frd method: |dGM| <= "
            f"{_f(max(dgm) if dgm else math.nan, '.2e')} dB, |dPM| <= "
            f"{_f(max(dpm) if dpm else math.nan, '.2e')} deg."
        )
    return out


def render_markdown(grid: AuditGrid, figures: dict[str, str], learned: dict | None = None) -> str:
    """The report text; ``figures`` maps a caption to a relative image path; ``learned`` is
    the trim and validity section of a learned policy (:func:`studies.learned.learned_section`)."""
    th = asdict(grid.thresholds)
    vs = sorted({p.v for p in grid.points})
    mus = sorted({p.mu for p in grid.points})
    hzs = sorted({p.actuator_hz for p in grid.points})
    dts = sorted({p.dt for p in grid.points})
    L = [
        f"# Loop audit: `{grid.controller}`",
        "",
        f"{grid.description}",
        "",
        f"- Sensor geometry: d_S = {grid.geometry.d_s:g} m, d_T = {grid.geometry.d_t:g} m",
        f"- Controller period: {', '.join('continuous' if not d else f'{d:g} s' for d in dts)}"
        + (" (plant discretized by ZOH at that period)" if any(dts) else ""),
        f"- Grid: v = {', '.join(f'{x:g}' for x in vs)} m/s; mu = "
        f"{', '.join(f'{x:g}' for x in mus)}; actuator = {', '.join(f'{x:g}' for x in hzs)} Hz "
        f"({len(grid.points)} points, {grid.runtime_s:.2f} s)",
        "- Loop broken at the steering command, L = -K_y P_y; definitions in "
        "`studies/audit.py` (module docstring).",
        "",
        "## Verdicts",
        "",
        "Two verdict sets: `project` (the margins the gain scheduling and the margin-aware "
        "training are built around) and `paper` (the paper's requirements, sections 2.2-2.3). "
        "A point passes a set if it passes every verdict of the set.",
        "",
        "| requirement | check | sets | passed | fraction |",
        "|---|---|---|---|---|",
    ]
    s = grid.summary()
    for key in VERDICTS:
        e = s[key]
        L.append(
            f"| {key} | {_cell(VERDICT_TEXT[key].format(**th))} | {_sets(key)} "
            f"| {e['passed']}/{e['total']} | {100 * e['fraction']:.0f}% |"
        )
    for key in VERDICT_SETS:
        e = s[key]
        L.append(
            f"| **set {key}** | every verdict of the set | {key} | {e['passed']}/{e['total']} "
            f"| {100 * e['fraction']:.0f}% |"
        )
    e = s["all"]
    L.append(
        f"| **all** | every verdict | both | {e['passed']}/{e['total']} "
        f"| {100 * e['fraction']:.0f}% |"
    )
    if learned is not None:
        from studies.learned import learned_markdown

        L += ["", *learned_markdown(grid.controller, learned, level="##")]
    L += [
        "",
        "## Extremes over the stable points",
        "",
        "| quantity | value | where |",
        "|---|---|---|",
    ]
    L += [f"| {a} | {b} | {c} |" for a, b, c in _extremes(grid)]
    L += ["", "## Consistency checks", "", *_checks(grid), "", "## Figures", ""]
    for caption, path in figures.items():
        L += [f"![{caption}]({path})", "", f"*{caption}*", ""]
    L += [
        "## All points",
        "",
        "GM upper gain margin [dB], GMl lower gain margin [dB], PM phase margin [deg], "
        "DM delay margin [s], alpha disk margin, "
        "f_c gain crossover [Hz], zeta least closed-loop damping (band), D_p car damping, "
        "H_inf/bound, bw bandwidth [Hz], noise HF gain of K [rad/m], peak |dy_S| [m], "
        "zeta_all least damping of any pole, HF closed-loop gain above 5 Hz, roll-off "
        "largest ratio of any input, delta/rate peak steering [rad, rad/s] for the nominal "
        "step, noise RMS steering rate from sensor noise [rad/s]; failed verdicts listed.",
        "",
        "| v | mu | act. Hz | GM | GMl | PM | DM | alpha | f_c | zeta | D_p | H/bound | bw | "
        "noise | peak | zeta_all | HF | roll-off | delta | rate | noise rate | failed |",
        "|" + "---|" * 22,
    ]
    for p in grid.points:
        failed = [k for k in VERDICTS if not p.verdicts[k]]
        L.append(
            f"| {p.v:g} | {p.mu:g} | {p.actuator_hz:g} | {_f(p.gain_margin_db, '.2f')} "
            f"| {_f(p.gain_margin_lower_db, '.2f')} "
            f"| {_f(p.phase_margin_deg, '.1f')} | {_f(p.delay_margin_s, '.3f')} "
            f"| {_f(p.disk_margin_alpha, '.3f')} | {_f(p.crossover_hz, '.3f')} "
            f"| {_f(p.min_damping, '.3f')} | {_f(p.car_D_p, '.3f')} "
            f"| {_f(p.H_inf / p.H_bound, '.3f')} | {_f(p.bandwidth_hz, '.3f')} "
            f"| {_f(p.noise_gain_hf, '.3g')} | {_f(p.peak_dy_step_m, '.4f')} "
            f"| {_f(p.min_damping_all, '.3f')} | {_f(p.hf_gain, '.3g')} "
            f"| {_f(max(p.rolloff.values(), default=math.nan), '.3g')} "
            f"| {_f(p.step_delta_peak_rad, '.4f')} | {_f(p.step_rate_peak_rad_s, '.3g')} "
            f"| {_f(p.noise_rate_rms_rad_s, '.4f')} "
            f"| {', '.join(failed) or 'none'} |"
        )
    return "\n".join(L) + "\n"


def write_report(
    grid: AuditGrid,
    controller: Controller,
    out_dir: str | Path,
    *,
    vehicle: VehicleParams | None = None,
    settings: AuditSettings | None = None,
    learned: dict | None = None,
    extra_files: dict[str, str] | None = None,
) -> Path:
    """Write ``report.md``, ``audit.json`` and PNG figures into the new directory ``out_dir``
    (with ``learned``: the trim and validity section of a learned policy, also in the JSON;
    ``extra_files``: file name -> text, written into the same directory, all or nothing).

    Raises
    ------
    ValueError
        If ``out_dir`` exists and is not empty (nothing is overwritten).
    """
    import matplotlib.pyplot as plt

    from studies import audit_plots as ap

    out = check_new_output_dir(out_dir)
    with new_output_dir(out) as tmp:
        reps = representative_points(grid)
        resp = [
            loop_response(
                controller,
                p.v,
                p.mu,
                p.actuator_hz,
                vehicle=vehicle,
                geometry=grid.geometry,
                thresholds=grid.thresholds,
                settings=settings,
            )
            for p in reps
        ]
        figs = {
            "Loop Bode diagram with gain and phase crossovers": (
                "bode.png",
                ap.bode_plot(resp, reps),
            ),
            "Nyquist diagram of the loop": ("nyquist.png", ap.nyquist_plot(resp)),
            "Closed-loop poles over the grid": ("poles.png", ap.pole_map_plot(grid)),
            "|H| against bound (17)": ("h_bound.png", ap.h_bound_plot(resp)),
            "Nominal curvature step responses": (
                "step.png",
                ap.step_plot(resp, grid.thresholds.dy_nominal_m),
            ),
        }
        captions = {}
        for caption, (name, (fig, _ax)) in figs.items():
            fig.savefig(tmp / name, dpi=110)
            plt.close(fig)
            captions[caption] = name
        (tmp / "report.md").write_text(render_markdown(grid, captions, learned))
        data = grid.to_json()
        if learned is not None:
            data["trim"] = learned["trim"]
            data["validity"] = {**learned["validity"], "verdict": learned["verdict"]}
        (tmp / "audit.json").write_text(json.dumps(data, indent=1) + "\n")
        for name, text in (extra_files or {}).items():
            (tmp / name).write_text(text)
    return out


def write_audit(
    controller: Controller,
    grid: tuple[Sequence[float], Sequence[float], Sequence[float]],
    out_dir: str | Path | None = None,
    *,
    geometry=None,
) -> tuple[AuditGrid, dict | None]:
    """What ``lanekeep audit`` computes and (with ``out_dir``) writes: the audit over
    ``grid = (v, mu, actuator_hz)``, the linearization section of a learned policy, and in
    ``out_dir`` ``report.md``, figures, ``audit.json`` and ``loops.json`` (all or nothing).

    Returns
    -------
    (AuditGrid, dict or None)
        The audit and the learned policy's trim/validity section (None for classical ones).
    """
    from studies.audit import audit_grid
    from studies.learned import is_learned, learned_section, validity_point

    if out_dir is not None:
        check_new_output_dir(out_dir)  # before the work, not after it
    result = audit_grid(controller, *grid, geometry=geometry)
    learned = None
    if is_learned(controller):
        v = validity_point(controller, grid[0])
        learned = learned_section(controller, v, min(grid[1]), min(grid[2]))
    if out_dir is not None:
        from studies.loop_export import grid_loops_json

        loops = grid_loops_json(controller, *grid, geometry=geometry)
        write_report(
            result,
            controller,
            out_dir,
            learned=learned,
            extra_files={"loops.json": json.dumps(loops, allow_nan=False) + "\n"},
        )
    return result, learned

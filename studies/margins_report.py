"""Tables, figure and report directory of measured vs linear margins (``lanekeep margins``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from studies.measured_margins import MarginPoint
from studies.output import new_output_dir

__all__ = ["margins_markdown", "margins_plot", "write_margins"]

_KEYS = (
    ("gain_margin_up", "upper gain margin [factor]"),
    ("gain_margin_down", "lower gain margin [factor]"),
    ("delay_margin_s", "delay margin [s]"),
)


def _f(x) -> str:
    return "none" if x is None else f"{x:.4g}"


def margins_markdown(points: Sequence[MarginPoint]) -> list[str]:
    """The section "linear audit vs measured": one row per point and excitation."""
    L = [
        "Gain and delay margins measured on the real closed loop in the env (a gain or a "
        "delay inserted at the steering command until a small curvature pulse no longer "
        "decays; noise off; steering limits "
        + ("on" if points and points[0].limits else "off")
        + "), next to the linear audit's for the sampled loop. `none`: no margin within "
        "the search range (measured) or none at all (linear). Method and resolution: "
        "`studies/measured_margins.py`.",
        "",
        "| controller | v | µ | actuator [Hz] | excitation | GM up measured / linear "
        "| GM down measured / linear | delay measured / linear [s] | verdict |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p in points:
        m, lin = p.measured, p.linear
        note = "" if p.stable_measured else " (does not decay at k = 1)"
        L.append(
            f"| `{p.controller}` | {p.v:g} | {p.mu:g} | {p.actuator_hz:g} | {p.excitation:g} "
            f"| {_f(m.gain_margin_up)} / {_f(lin.gain_margin_up)} "
            f"| {_f(m.gain_margin_down)} / {_f(lin.gain_margin_down)} "
            f"| {_f(m.delay_margin_s)} / {_f(lin.delay_margin_s)} | {p.verdict}{note} |"
        )
    return [*L, ""]


def margins_plot(points: Sequence[MarginPoint]):
    """Measured against predicted margins, one panel per margin, one marker per controller
    (filled: smallest excitation, open: the others); the diagonal is agreement."""
    import matplotlib.pyplot as plt
    from matplotlib import ticker

    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    names = sorted({p.controller for p in points})
    markers = "osD^v<>ph*"
    e_min = min((p.excitation for p in points), default=0.0)
    for ax, (key, label) in zip(axes, _KEYS, strict=True):
        vals = []
        for i, name in enumerate(names):
            for filled in (True, False):
                pts = [
                    p for p in points if p.controller == name and (p.excitation == e_min) == filled
                ]
                xy = [(getattr(p.linear, key), getattr(p.measured, key)) for p in pts]
                xy = [(x, y) for x, y in xy if x is not None and y is not None and x > 0 and y > 0]
                if not xy:
                    continue
                x, y = np.array(xy).T
                vals += [*x, *y]
                ax.scatter(
                    x,
                    y,
                    marker=markers[i % len(markers)],
                    s=40,
                    facecolors=f"C{i}" if filled else "none",
                    edgecolors=f"C{i}",
                    label=name if filled else None,
                )
        if vals:
            lo, hi = min(vals) / 1.3, max(vals) * 1.3
            ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
            ax.fill_between(
                [lo, hi],
                [lo / 1.1, hi / 1.1],
                [lo * 1.1, hi * 1.1],
                color="0.9",
                zorder=0,
                label="±10 %",
            )
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlim(lo, hi)
            ax.set_ylim(lo, hi)
            for axis in (ax.xaxis, ax.yaxis):  # plain numbers at 1, 2, 5 x 10^k
                axis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
                axis.set_major_formatter(ticker.FormatStrFormatter("%.3g"))
                axis.set_minor_formatter(ticker.NullFormatter())
        ax.set_xlabel(f"linear audit: {label}")
        ax.set_ylabel(f"measured: {label}")
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="upper center", ncol=min(6, len(labels)), fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    return fig, axes


def write_margins(points: Sequence[MarginPoint], out_dir: str | Path) -> Path:
    """Write ``margins.md``, ``margins.json`` and ``margins.png`` into the new ``out_dir``."""
    import matplotlib.pyplot as plt

    with new_output_dir(out_dir) as tmp:
        fig, _ = margins_plot(points)
        fig.savefig(tmp / "margins.png", dpi=100)
        plt.close(fig)
        md = [
            "# Linear audit vs measured margins",
            "",
            *margins_markdown(points),
            "![measured vs linear margins](margins.png)",
            "",
        ]
        (tmp / "margins.md").write_text("\n".join(md))
        data = {"points": [p.to_json() for p in points]}
        (tmp / "margins.json").write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    return Path(out_dir)

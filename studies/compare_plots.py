"""Figures of the comparison report: several controllers side by side.

Each ``*_plot`` takes data computed elsewhere (:mod:`studies.audit`) and returns
``(fig, axes)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from studies.audit import AuditGrid, AuditPoint, LoopResponse

__all__ = ["bode_overlay_plot", "grid_heatmap_plot", "pole_overlay_plot"]

_LABELS = {
    "phase_margin_deg": "phase margin [deg]",
    "min_damping": "least closed-loop damping [-]",
    "gain_margin_db": "gain margin [dB]",
    "H_ratio": "‖H‖∞ / bound (17) [-]",
}


def _value(p: AuditPoint, key: str) -> float:
    if not p.stable:
        return math.nan
    if key == "H_ratio":
        return p.H_inf / p.H_bound
    return float(getattr(p, key))


def _grid_values(g: AuditGrid, key: str, pick):
    """``(Z, vs, mus, unstable)``: the worst ``key`` over actuators per (mu, v) cell."""
    vs = sorted({p.v for p in g.points})
    mus = sorted({p.mu for p in g.points})
    Z = np.full((len(mus), len(vs)), np.nan)
    unstable = np.zeros_like(Z, dtype=bool)
    for i, mu in enumerate(mus):
        for j, v in enumerate(vs):
            pts = [p for p in g.points if p.v == v and p.mu == mu]
            vals = np.array([_value(p, key) for p in pts], dtype=float)
            vals[~np.isfinite(vals) & ~np.isnan(vals)] = np.nan  # inf margins: not shown
            unstable[i, j] = not all(p.stable for p in pts)
            if np.isfinite(vals).any():
                Z[i, j] = pick(vals)
    return Z, vs, mus, unstable


def grid_heatmap_plot(grids: Mapping[str, AuditGrid], key: str, *, worst: str = "min"):
    """Heat maps of ``key`` over v x mu, one panel per controller.

    Over the actuator bandwidths of the grid the worst value is shown (``worst="min"`` for
    margins and damping, ``"max"`` for ``H_ratio``). Unstable points are marked ``x``;
    each cell is annotated with its value. All panels share one colour scale (the range of
    the finite values over every controller), so equal colours mean equal values.
    """
    names = list(grids)
    n = len(names)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.6 * cols + 1.0, 3.6 * rows), squeeze=False, layout="constrained"
    )
    pick = np.nanmin if worst == "min" else np.nanmax
    panels = {name: _grid_values(grids[name], key, pick) for name in names}
    finite = np.concatenate([Z[np.isfinite(Z)] for Z, _v, _m, _u in panels.values()] or [[]])
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    cmap = "viridis" if worst == "min" else "magma_r"
    im = None
    for ax, name in zip(axes.flat, names, strict=False):
        Z, vs, mus, unstable = panels[name]
        im = ax.imshow(Z, origin="lower", aspect="auto", cmap=cmap, vmin=vmin, vmax=vmax)
        ax.set_xticks(range(len(vs)), [f"{v:g}" for v in vs])
        ax.set_yticks(range(len(mus)), [f"{m:g}" for m in mus])
        ax.set_xlabel("speed v [m/s]")
        ax.set_ylabel("adhesion µ [-]")
        ax.set_title(name, fontsize=10)
        for i in range(len(mus)):
            for j in range(len(vs)):
                if unstable[i, j]:
                    ax.text(j, i, "×", ha="center", va="center", color="red", fontsize=12)
                elif np.isfinite(Z[i, j]):
                    ax.text(j, i, f"{Z[i, j]:.2g}", ha="center", va="center", color="w", fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    if im is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(), label=_LABELS.get(key, key))
    fig.suptitle(
        f"{_LABELS.get(key, key)} over the grid (worst over actuator bandwidths; × = unstable)"
    )
    return fig, axes


def bode_overlay_plot(responses: Mapping[str, LoopResponse]):
    """Loop L(jω) (broken at the steering command) of several controllers at one point."""
    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for name, r in responses.items():
        f = r.omega / (2 * np.pi)
        ax_m.semilogx(f, 20 * np.log10(np.abs(r.L)), label=name)
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(r.L))), label=name)
    ax_m.axhline(0.0, color="k", lw=0.8)
    ax_p.axhline(-180.0, color="k", lw=0.8)
    ax_m.set_ylabel("|L(jω)| [dB]")
    ax_p.set_ylabel("∠L(jω) [deg]")
    ax_p.set_xlabel("frequency f [Hz]")
    any_r = next(iter(responses.values()))
    ax_m.set_title(
        f"Loop at the steering command: v = {any_r.v:g} m/s, µ = {any_r.mu:g}, "
        f"actuator {any_r.actuator_hz:g} Hz"
    )
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    ax_m.set_ylim(-60, 80)
    fig.tight_layout()
    return fig, (ax_m, ax_p)


def pole_overlay_plot(points: Mapping[str, AuditPoint], max_abs_rad_s: float = 40.0):
    """Closed-loop poles (s-plane; discrete poles mapped by s = ln z / dt) at one point."""
    fig, ax = plt.subplots(figsize=(7, 5.5))
    markers = "ox+^sdv<>"
    for k, (name, p) in enumerate(points.items()):
        s = np.array(p.poles, dtype=complex)
        if p.dt:
            s = s[np.abs(s) > 1e-12]  # poles at z = 0 (pure delays) have no s-plane image
            s = np.log(s.astype(complex)) / p.dt
        s = s[np.abs(s) <= max_abs_rad_s]
        ax.plot(s.real, s.imag, markers[k % len(markers)], label=name, ms=7, mfc="none")
    for zeta in (0.2, 0.4, 0.6, 0.8):
        r = np.linspace(0, max_abs_rad_s, 2)
        th = math.acos(zeta)
        ax.plot(-r * math.cos(th), r * math.sin(th), ":", color="grey", lw=0.7)
        ax.plot(-r * math.cos(th), -r * math.sin(th), ":", color="grey", lw=0.7)
    ax.axvline(0.0, color="k", lw=0.8)
    any_p = next(iter(points.values()))
    ax.set_title(
        f"Closed-loop poles: v = {any_p.v:g} m/s, µ = {any_p.mu:g}, "
        f"actuator {any_p.actuator_hz:g} Hz\n(dotted: damping 0.2, 0.4, 0.6, 0.8)"
    )
    ax.set_xlabel("Re s [rad/s]")
    ax.set_ylabel("Im s [rad/s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig, ax

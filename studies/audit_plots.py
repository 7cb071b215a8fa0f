"""Figures of the loop audit: loop Bode with margins, Nyquist, closed-loop pole map,
|H| against bound (17), step responses. Each ``*_plot`` takes data from
:mod:`studies.audit` and returns ``(fig, axes)``; nothing is computed here beyond unit
conversions."""

from __future__ import annotations

import math
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from lanekeep_env.requirements import REQUIREMENTS
from studies.audit import AuditGrid, AuditPoint, LoopResponse

__all__ = ["bode_plot", "h_bound_plot", "nyquist_plot", "pole_map_plot", "step_plot"]


def _label(r: LoopResponse | AuditPoint) -> str:
    return f"v={r.v:g} m/s, mu={r.mu:g}, {r.actuator_hz:g} Hz"


def bode_plot(responses: Sequence[LoopResponse], points: Sequence[AuditPoint]):
    """Bode diagram of the loop L(j omega) (broken at the steering command) with the gain
    crossover (phase margin, circle) and phase crossover (gain margin, square) marked."""
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8, 6.5))
    for r, p in zip(responses, points, strict=True):
        f = r.omega / (2 * math.pi)
        (line,) = ax_m.semilogx(f, 20 * np.log10(np.abs(r.L)), label=_label(r))
        phase = np.degrees(np.unwrap(np.angle(r.L)))
        phase -= 360.0 * np.round((phase[0] + 180.0) / 360.0)  # start near -180 deg
        ax_p.semilogx(f, phase, color=line.get_color())
        if math.isfinite(p.crossover_hz):
            ax_m.plot(p.crossover_hz, 0.0, "o", color=line.get_color())
            ax_p.plot(p.crossover_hz, -180.0 + p.phase_margin_deg, "o", color=line.get_color())
        if math.isfinite(p.phase_crossover_hz):
            ax_m.plot(p.phase_crossover_hz, -p.gain_margin_db, "s", color=line.get_color())
            ax_p.plot(p.phase_crossover_hz, -180.0, "s", color=line.get_color())
    ax_m.axhline(0.0, color="k", lw=0.8)
    ax_p.axhline(-180.0, color="k", lw=0.8)
    ax_m.set_ylabel("|L| [dB]")
    ax_p.set_ylabel("phase of L [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_m.set_ylim(-80, 80)
    ax_p.set_ylim(-400, 0)
    ax_m.legend(fontsize=7)
    ax_m.set_title("Loop at the steering command (o: gain crossover, s: phase crossover)")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return fig, (ax_m, ax_p)


def nyquist_plot(responses: Sequence[LoopResponse], radius: float = 3.0):
    """Nyquist curves of L (omega > 0 solid, mirror dashed) near -1, with the unit circle."""
    fig, ax = plt.subplots(figsize=(6.5, 6))
    for r in responses:
        (line,) = ax.plot(r.L.real, r.L.imag, label=_label(r))
        ax.plot(r.L.real, -r.L.imag, "--", color=line.get_color(), lw=0.8)
    th = np.linspace(0, 2 * math.pi, 400)
    ax.plot(np.cos(th), np.sin(th), color="0.6", lw=0.8, label="|L| = 1")
    ax.plot([-1.0], [0.0], "r+", ms=12, mew=2, label="-1")
    ax.set_xlim(-radius, radius / 2)
    ax.set_ylim(-radius, radius)
    ax.set_aspect("equal")
    ax.set_xlabel("Re L(j omega)")
    ax.set_ylabel("Im L(j omega)")
    ax.set_title("Nyquist diagram of the loop (zoom on -1)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return fig, ax


def pole_map_plot(grid: AuditGrid, max_abs_rad_s: float | None = None):
    """Closed-loop poles over the whole grid (continuous-equivalent s = ln(z)/dt for
    discrete loops), coloured by speed, with the damping ray of the least car D_p."""
    fig, ax = plt.subplots(figsize=(7, 6))
    vs = np.array([p.v for p in grid.points])
    norm = matplotlib.colors.Normalize(vmin=vs.min(), vmax=max(vs.max(), vs.min() + 1e-9))
    cmap = matplotlib.colormaps["viridis"]
    hzs = sorted({p.actuator_hz for p in grid.points})
    markers = {hz: "ox^sdv"[i % 6] for i, hz in enumerate(hzs)}
    top = 0.0
    for p in grid.points:
        poles = np.asarray(p.poles, dtype=complex)
        if p.dt:
            poles = np.log(poles[np.abs(poles) > 1e-300]) / p.dt
        band = np.abs(poles) <= (
            max_abs_rad_s or grid.thresholds.damping_band_fraction * 2 * math.pi * p.actuator_hz
        )
        top = max(top, float(np.max(np.abs(poles[band]), initial=0.0)))
        ax.scatter(
            poles[band].real,
            poles[band].imag,
            s=14,
            color=cmap(norm(p.v)),
            marker=markers.get(p.actuator_hz, "o"),
        )
    D_min = min(p.car_D_p for p in grid.points)
    r = np.linspace(0, top * 1.05 + 1e-9, 2)
    ang = math.acos(min(max(D_min, -1.0), 1.0))
    for sgn in (1, -1):
        ax.plot(-r * math.cos(ang), sgn * r * math.sin(ang), "r--", lw=0.8)
    ax.plot([], [], "r--", lw=0.8, label=f"damping = least car D_p ({D_min:.3f})")
    for hz, m in markers.items():
        ax.scatter([], [], marker=m, color="0.4", label=f"actuator {hz:g} Hz")
    ax.axvline(0.0, color="k", lw=0.8)
    fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="v [m/s]")
    ax.set_xlabel("Re s [1/s]")
    ax.set_ylabel("Im s [rad/s]")
    ax.set_title("Closed-loop poles over the grid (band counted for min_damping)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig, ax


def h_bound_plot(responses: Sequence[LoopResponse]):
    """|H(j omega)| / H_bound over frequency; bound (17) is the line at 1."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for r in responses:
        ax.loglog(r.omega / (2 * math.pi), np.abs(r.H) / r.H_bound, label=_label(r))
    ax.axhline(1.0, color="r", lw=1.2, label="bound (17)")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("|H(j omega)| / (0.15 v^2 / (0.2 g))  [-]")
    ax.set_title("Curvature to displacement H = dy_S / rho_ref against bound (17)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig, ax


def step_plot(responses: Sequence[LoopResponse], limit_m: float = REQUIREMENTS.dy_nominal_m):
    """dy_S(t) for the nominal curvature step 0.2 g / v^2, with the +-``limit_m`` band
    (default the nominal requirement, 0.15 m)."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for r in responses:
        if len(r.t):
            ax.plot(r.t, r.dy_S, label=_label(r))
    for sgn in (1, -1):
        ax.axhline(sgn * limit_m, color="r", lw=1.0, ls="--")
    ax.plot([], [], "r--", label=f"+-{limit_m:g} m")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("dy_S [m]")
    ax.set_title("Displacement at S for the curvature step rho_ref = 0.2 g / v^2")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig, ax

"""Plots of the paper's figures 4-11 from the data of :mod:`studies.paper_data`.

Each ``*_plot(data)`` takes the data object and returns ``(fig, axes)``. Figures are built
as :class:`matplotlib.figure.Figure` objects (Agg canvas, no pyplot state), so they need no
closing. :data:`FIGURES` lists, per output file, the caption, the data function and the plot
function; :mod:`studies.paper_report` writes them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.layout_engine import ConstrainedLayoutEngine

from studies import paper_data as pd

__all__ = [
    "FIGURES",
    "FigureSpec",
    "bode_pair_plot",
    "damping_plot",
    "pole_zero_plot",
    "requirement_plot",
    "step_plot",
    "zero_damping_plot",
]

_LABEL = {"v": ("v", "m/s"), "mu": (r"$\mu$", ""), "d_s": (r"$d_S$", "m")}
_TF_TEX = {"V_CG": r"V_{CG}", "W": r"W", "V_S": r"V_S"}


def _fmt(param: str, value: float) -> str:
    name, unit = _LABEL[param]
    return f"{name} = {value:g} {unit}".rstrip()


def _colors(n: int) -> list:
    cmap = colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.9, n)]


def _fixed_text(fixed: dict) -> str:
    return ", ".join(_fmt(k, v) for k, v in fixed.items())


# ----------------------------------------------------------------------------------- Fig. 4


def step_plot(data: tuple[pd.StepFamily, pd.StepFamily]) -> tuple[Figure, np.ndarray]:
    """Fig. 4: step responses of ddot y_CG (top) and r (bottom), over v (left), mu (right)."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    for col, fam in enumerate(data):
        fixed = {"mu": fam.mu[0]} if fam.parameter == "v" else {"v": fam.v[0]}
        for color, value, ay, r in zip(
            _colors(len(fam.values)), fam.values, fam.ay_CG, fam.r, strict=True
        ):
            axes[0, col].plot(fam.t, ay, color=color, label=_fmt(fam.parameter, value))
            axes[1, col].plot(fam.t, r, color=color, label=_fmt(fam.parameter, value))
        axes[0, col].set_title(
            rf"$\delta_f$ = {fam.delta_f:g} rad step, {_fixed_text(fixed)}, no actuator"
        )
        axes[0, col].set_ylabel(r"lateral acceleration $\ddot y_{CG}$ [m/s$^2$]")
        axes[1, col].set_ylabel(r"yaw rate $\dot\psi$ [rad/s]")
        axes[1, col].set_xlabel("time t [s]")
        for ax in axes[:, col]:
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8, loc="lower right")
    fig.suptitle("Fig. 4: step responses of the single-track model, eqs. (4), (6)")
    return fig, axes


# ------------------------------------------------------------------------------ Figs. 5-7


def bode_pair_plot(
    data: tuple[pd.BodeFamily, pd.BodeFamily], title: str
) -> tuple[Figure, np.ndarray]:
    """Two Bode diagrams side by side (magnitude [dB] on top, phase [deg] below)."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    for col, fam in enumerate(data):
        tex = _TF_TEX.get(fam.name, fam.name)
        for color, value, mag, ph in zip(
            _colors(len(fam.values)), fam.values, fam.magnitude_db, fam.phase_deg, strict=True
        ):
            lab = _fmt(fam.parameter, value)
            axes[0, col].semilogx(fam.f_hz, mag, color=color, label=lab)
            axes[1, col].semilogx(fam.f_hz, ph, color=color, label=lab)
        axes[0, col].set_title(f"${tex}(j\\omega)$, {_fixed_text(fam.fixed)}")
        axes[0, col].set_ylabel(f"$|{tex}(j\\omega)|$ [dB re 1 {fam.unit}]")
        axes[1, col].set_ylabel(f"$\\angle {tex}(j\\omega)$ [deg]")
        axes[1, col].set_xlabel("frequency f [Hz]")
        for ax in axes[:, col]:
            ax.grid(True, which="both", alpha=0.3)
        axes[0, col].legend(fontsize=8)
    fig.suptitle(title)
    return fig, axes


# ----------------------------------------------------------------------------------- Fig. 8


def requirement_plot(data: pd.RequirementData) -> tuple[Figure, np.ndarray]:
    """Fig. 8: performance curves (bound 17), stability line and phase requirement on C."""
    fig = Figure(figsize=(10, 10), layout=ConstrainedLayoutEngine(rect=(0.0, 0.07, 1.0, 0.93)))
    ax_m, ax_p = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    f = data.f_hz
    for color, phi, curve in zip(
        _colors(len(data.controller_phases_deg)),
        data.controller_phases_deg,
        data.perf_curves,
        strict=True,
    ):
        ax_m.loglog(f, curve, color=color, lw=1.0, label=rf"performance, $\angle C$ = {phi:g}°")
    pm = data.phase_margin_deg
    ax_m.loglog(
        f, data.perf_curve_pm, "k-", lw=2.2, label=rf"performance, $\angle C$ = marked + {pm:g}°"
    )
    ax_m.loglog(
        f,
        data.perf_curve_pm_exact,
        "k--",
        lw=1.2,
        label=r"same, exact kinematics ($v^2 + d_S v s$ numerator)",
    )
    ax_m.loglog(
        f,
        data.stability_line,
        "r-",
        lw=2.0,
        label=rf"stability line $\omega^2/|A V_S|$ ({data.actuator_hz:g} Hz actuator)",
    )
    ax_m.loglog(f, data.stability_line_ideal, "r:", lw=1.2, label="stability line, ideal actuator")
    ax_p.semilogx(
        f, data.phase_pm0_deg, "r-", lw=2.0, label=r"marked value $-\angle A V_S$ (PM = 0°)"
    )
    ax_p.semilogx(f, data.phase_pm0_deg + pm, "k-", lw=2.0, label=f"marked value + {pm:g}°")
    for ax in (ax_m, ax_p):
        ax.axvspan(5.0, f[-1], color="tab:red", alpha=0.08)
        ax.axvspan(0.1, 0.5, color="tab:blue", alpha=0.06)
        ax.axvline(data.f_c_min_hz, color="k", ls="-.", lw=1.0)
        ax.axvline(data.f_p_hz, color="tab:green", ls=":", lw=1.2)
        ax.axvline(data.f_z_hz, color="tab:purple", ls=":", lw=1.2)
        ax.grid(True, which="both", alpha=0.3)
    ymax = np.nanmax(data.stability_line[data.f_hz <= 3.0])
    ax_m.set_ylim(1e-3, ymax)
    top = ax_m.get_ylim()[1]
    ax_m.text(5.2, top / 3, "closed-loop\nbandwidth < 5 Hz;\navoid 5-10 Hz", fontsize=8)
    ax_m.text(
        0.105, top / 3, "noise: no amplification\nto $\\ddot y_S$ above\n0.1-0.5 Hz", fontsize=8
    )
    ax_m.text(data.f_c_min_hz * 1.03, 2e-3, f"min. crossover\n{data.f_c_min_hz:.3f} Hz", fontsize=8)
    ax_m.text(
        data.f_p_hz * 1.03, 6e-3, f"poles\n{data.f_p_hz:.2f} Hz", fontsize=8, color="tab:green"
    )
    ax_m.text(
        data.f_z_hz * 1.03,
        2e-2,
        f"zeros of $V_S$\n{data.f_z_hz:.2f} Hz",
        fontsize=8,
        color="tab:purple",
    )
    ax_m.set_ylabel(r"controller gain $|C(j\omega)|$ [rad/m]")
    ax_p.set_ylabel(r"required controller phase $\angle C(j\omega)$ [deg]")
    ax_p.set_xlabel("frequency f [Hz]")
    ax_m.legend(fontsize=8, loc="lower left")
    ax_p.legend(fontsize=8, loc="upper left")
    ax_m.set_title(
        f"Fig. 8: requirements for C(s) at v = {data.v:g} m/s, mu = {data.mu:g}, "
        f"d_S = {data.d_s:g} m; bound (17): |H| <= {data.bound:.1f} m per 1/m"
    )
    fig.text(
        0.01,
        0.005,
        "Performance curves: the smallest |C| meeting bound (17), |v^2/(s^2 + C A V_S)| <= "
        "0.15/(0.2 g/v^2), for a fixed controller phase (thin) or for the phase that gives a "
        f"{pm:g} deg phase margin at every frequency (bold). Stability line: |C| where |C A V_S| "
        "= w^2 (crossover of G/s^2). Marked value: the controller phase for zero phase margin "
        f"at crossover; C needs {pm:g} deg more. The bold curve meets the stability line at "
        "the lowest admissible crossover. Shaded: 5-10 Hz (comfort, actuator) and 0.1-0.5 Hz "
        "(start of the noise roll-off).",
        fontsize=7.5,
        wrap=True,
        va="bottom",
    )
    return fig, np.array([ax_m, ax_p])


# ----------------------------------------------------------------------------- Figs. 9-11


def pole_zero_plot(data: tuple[pd.PoleZeroLoci, pd.PoleZeroLoci]) -> tuple[Figure, np.ndarray]:
    """Fig. 9: loci of the poles (x) and zeros (o) of V_CG over v (left) and mu (right)."""
    fig = Figure(figsize=(11, 5.5), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, loci in zip(axes, data, strict=True):
        name, unit = _LABEL[loci.parameter]
        cols = _colors(len(loci.values))
        for k in range(2):
            ax.plot(loci.poles[:, k].real, loci.poles[:, k].imag, "-", color="0.7", lw=0.8)
            ax.plot(loci.zeros[:, k].real, loci.zeros[:, k].imag, "-", color="0.7", lw=0.8)
            ax.scatter(loci.poles[:, k].real, loci.poles[:, k].imag, c=cols, marker="x", s=30)
            ax.scatter(
                loci.zeros[:, k].real,
                loci.zeros[:, k].imag,
                facecolors="none",
                edgecolors=cols,
                marker="o",
                s=30,
            )
        for end in (0, -1):
            lab = _fmt(loci.parameter, loci.values[end])
            ax.annotate(lab, (loci.poles[end, 1].real, loci.poles[end, 1].imag), fontsize=8)
            ax.annotate(lab, (loci.zeros[end, 1].real, loci.zeros[end, 1].imag), fontsize=8)
        ax.scatter([], [], marker="x", c="k", label="poles of $V_{CG}$ (roots of D(s), eq. 3)")
        ax.scatter([], [], marker="o", facecolors="none", edgecolors="k", label="zeros of $V_{CG}$")
        ax.axvline(0.0, color="k", lw=0.6)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel("Re s [rad/s]")
        ax.set_ylabel("Im s [rad/s]")
        lo, hi = loci.values[0], loci.values[-1]
        ax.set_title(
            f"{lo:g} <= {name} <= {hi:g} {unit}, {_fixed_text(loci.fixed)} (colour: {name})"
        )
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="lower left")
    fig.suptitle("Fig. 9: pole/zero loci of $V_{CG}(s)$, eq. (6)")
    return fig, axes


def damping_plot(data: pd.DampingData) -> tuple[Figure, np.ndarray]:
    """Fig. 10: damping of the zeros D_z (left) and poles D_p (right) of V_CG over v."""
    fig = Figure(figsize=(11, 5), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    for color, mu, dz, dp in zip(_colors(len(data.mus)), data.mus, data.D_z, data.D_p, strict=True):
        axes[0].plot(data.v, dz, color=color, label=rf"$\mu$ = {mu:g}")
        axes[1].plot(data.v, dp, color=color, label=rf"$\mu$ = {mu:g}")
    axes[0].plot([20, 40], [0.35, 0.2], "rv", label="paper: $D_z$ < 0.35 at 20, < 0.2 at 40 m/s")
    axes[1].plot(
        [40, 40], [0.6, 0.45], "rv", label=r"paper: $D_p$ < 0.6 ($\mu$=1), < 0.45 ($\mu$=0.5)"
    )
    axes[0].set_title("zeros of $V_{CG}(s)$")
    axes[1].set_title("poles of $V_{CG}(s)$ (D(s), eq. 22)")
    axes[0].set_ylabel("damping D [-]")
    for ax in axes:
        ax.set_xlabel("speed v [m/s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 10: damping $D_z$ of the zeros and $D_p$ of the poles of $V_{CG}$")
    return fig, axes


def zero_damping_plot(data: pd.ZeroDampingData) -> tuple[Figure, Axes]:
    """Fig. 11: zero damping of V_S over d_S, pole damping, and the d_S where they are equal."""
    fig = Figure(figsize=(8, 5), layout="constrained")
    ax = fig.subplots()
    for color, mu, dz, dp, deq in zip(
        _colors(len(data.mus)), data.mus, data.D_z, data.D_p, data.d_s_equal, strict=True
    ):
        ax.plot(data.d_s, dz, color=color, lw=2, label=rf"$D_z$ of $V_S$, $\mu$ = {mu:g}")
        ax.axhline(dp, color=color, ls="--", lw=1, label=rf"$D_p$, $\mu$ = {mu:g}")
        if math.isfinite(deq):
            ax.plot([deq], [dp], "o", color=color)
            ax.annotate(
                f"$d_S$ = {deq:.2f} m",
                (deq, dp),
                xytext=(6, -14),
                textcoords="offset points",
                fontsize=9,
            )
    ax.axvline(1.96, color="0.5", ls=":", label="front bumper, $d_S$ = 1.96 m")
    ax.set_xlabel("look-ahead $d_S$ [m]")
    ax.set_ylabel("damping D [-]")
    ax.set_title(f"Fig. 11: zero damping of $V_S(s)$ (eq. 7) over look-ahead, v = {data.v:g} m/s")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    return fig, ax


# ------------------------------------------------------------------------------- registry


@dataclass(frozen=True)
class FigureSpec:
    """One output figure: file name, caption, data function and plot function."""

    filename: str
    caption: str
    compute: Callable[[], Any]
    plot: Callable[[Any], tuple[Figure, Any]]


def _fig4_data() -> tuple[pd.StepFamily, pd.StepFamily]:
    over_v = pd.step_family_response([(v, 1.0) for v in pd.PAPER_SPEEDS], "v")
    over_mu = pd.step_family_response([(40.0, m) for m in pd.PAPER_MUS], "mu")
    return over_v, over_mu


def _pz_data() -> tuple[pd.PoleZeroLoci, pd.PoleZeroLoci]:
    return (
        pd.pole_zero_loci_response("v", np.linspace(10.0, 40.0, 13), 1.0),
        pd.pole_zero_loci_response("mu", np.linspace(0.5, 1.0, 11), 40.0),
    )


FIGURES: Sequence[FigureSpec] = (
    FigureSpec(
        "fig4_step_responses.png",
        "Step responses of ddot y_CG (eq. 6) and yaw rate r (eq. 4) to delta_f = 0.01 rad, no "
        "actuator: v = 10..40 m/s at mu = 1 (left) and mu = 0.5..1 at v = 40 m/s (right).",
        _fig4_data,
        step_plot,
    ),
    FigureSpec(
        "fig5_V_CG_bode.png",
        "Bode diagram of V_CG(s) (eq. 6), no actuator: over v at mu = 1 (left), over mu at "
        "v = 40 m/s (right).",
        pd.V_CG_bode_response,
        lambda d: bode_pair_plot(d, "Fig. 5: lateral acceleration at the CG, $V_{CG}(s)$"),
    ),
    FigureSpec(
        "fig6_W_bode.png",
        "Bode diagram of the yaw acceleration W(s) (eq. 5): over v at mu = 1 (left), over mu "
        "at v = 40 m/s (right).",
        pd.W_bode_response,
        lambda d: bode_pair_plot(d, "Fig. 6: yaw acceleration $W(s) = s\\,r(s)/\\delta_f(s)$"),
    ),
    FigureSpec(
        "fig7_V_S_bode.png",
        "Bode diagram of V_S(s) (eq. 7) at mu = 1: d_S = 2 m over v (left), d_S = 0..10 m at "
        "v = 40 m/s (right).",
        pd.V_S_bode_response,
        lambda d: bode_pair_plot(d, "Fig. 7: lateral acceleration at the sensor, $V_S(s)$"),
    ),
    FigureSpec(
        "fig8_controller_requirements.png",
        "Requirements for C(s) at v = 40 m/s, mu = 1, d_S = 2 m, 5 Hz actuator: performance "
        "curves from bound (17) (least |C| for a given controller phase; bold: the phase giving "
        "50 deg phase margin), stability line w^2/|A V_S| (crossover), and the controller phase "
        "needed at crossover for 0 and 50 deg phase margin. The bold curve meets the stability "
        "line at the lowest admissible crossover frequency.",
        pd.requirement_response,
        requirement_plot,
    ),
    FigureSpec(
        "fig9_V_CG_pole_zero_loci.png",
        "Poles (x) and zeros (o) of V_CG(s): v = 10..40 m/s at mu = 1 (left), mu = 0.5..1 at "
        "v = 40 m/s (right).",
        _pz_data,
        pole_zero_plot,
    ),
    FigureSpec(
        "fig10_damping.png",
        "Damping of the zero pair D_z (left) and of the pole pair D_p (right) of V_CG over "
        "v for mu = 0.5..1; red triangles: the paper's bounds.",
        pd.damping_response,
        damping_plot,
    ),
    FigureSpec(
        "fig11_V_S_zero_damping.png",
        "Zero damping of V_S(s) over d_S at v = 40 m/s (mu = 1 and 0.5), the pole damping "
        "D_p (dashed) and the d_S at which they are equal.",
        pd.vs_zero_damping_response,
        zero_damping_plot,
    ),
)

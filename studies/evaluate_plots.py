"""Time responses of one evaluated episode, one line per controller (``lanekeep evaluate``).

The data come from :func:`studies.evaluate.replay` (the controllers re-run on the episode
with its seed); :func:`episode_plot` takes that data and returns the figure and axes.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from studies.evaluate import Trajectory

__all__ = ["episode_plot"]

_PANELS = (
    ("dy_S", "Δy_S [m]", "lateral displacement at each controller's sensor S"),
    ("dy_CG", "Δy_CG [m]", "lateral displacement of the CG"),
    ("delta", "δ [rad]", "applied steering command"),
    ("ay_S", "a_y,S [m/s²]", "lateral acceleration at S"),
    ("mu", "μ [-]", "road adhesion"),
    ("rho_ref", "ρ_ref [1/m]", "road curvature at the CG"),
)


def episode_plot(
    traces: Mapping[str, Trajectory],
    *,
    title: str = "",
    dy_limit_m: float | None = None,
    delta_max: float | None = None,
):
    """Stacked time responses: Δy_S, Δy_CG, δ, a_y,S, μ and ρ_ref over t [s].

    Parameters
    ----------
    traces : mapping controller name -> Trajectory
        One episode per controller (the same seed: μ and ρ_ref coincide).
    title : str
        Figure title.
    dy_limit_m : float, optional
        Pass threshold on |Δy_S| [m], drawn dashed on the Δy_S panel.
    delta_max : float, optional
        Steering angle limit [rad], drawn dotted on the δ panel.

    Returns
    -------
    fig, axes
        The figure and its six axes (shared time axis).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not traces:
        raise ValueError("traces must contain at least one controller")
    fig, axes = plt.subplots(len(_PANELS), 1, sharex=True, figsize=(9.0, 11.0))
    for name, tr in traces.items():
        t = tr.signals["t"]
        label = f"{name} (d_S = {tr.geometry.d_s:g} m)" + (" left lane" if tr.terminated else "")
        for ax, (key, _, _) in zip(axes, _PANELS, strict=True):
            ax.plot(t, tr.signals[key], label=label, lw=1.2)
    for ax, (_key, ylabel, what) in zip(axes, _PANELS, strict=True):
        ax.set_ylabel(ylabel)
        ax.set_title(what, fontsize=9, loc="left")
        ax.grid(True, alpha=0.3)
    if dy_limit_m is not None:
        for sgn in (1.0, -1.0):
            axes[0].axhline(sgn * dy_limit_m, color="k", ls="--", lw=0.8)
        axes[0].plot([], [], "k--", lw=0.8, label=f"±{dy_limit_m:g} m requirement")
    if delta_max is not None:
        for sgn in (1.0, -1.0):
            axes[2].axhline(sgn * delta_max, color="k", ls=":", lw=0.8)
    ymax = max(float(np.max(np.abs(tr.signals["dy_S"]))) for tr in traces.values())
    if dy_limit_m is not None:
        axes[0].set_ylim(-1.1 * max(ymax, dy_limit_m), 1.1 * max(ymax, dy_limit_m))
    axes[0].legend(fontsize=7, loc="best")
    axes[-1].set_xlabel("t [s]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig, axes

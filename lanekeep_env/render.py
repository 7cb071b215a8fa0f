"""Rendering of the lane-keeping env: a top view of car and lane plus strip charts.

``rgb_array`` frames are drawn with matplotlib's Agg backend: left, the car (a 4.8 m box
at heading error ``dpsi``, sensor S marked) in the lane, in road coordinates (lateral
scale exaggerated 5x); right, strip charts of ``dy_S`` [m] (with the 0.15 m requirement
and the lane margin) and of the command ``delta`` and front-wheel angle ``delta_f`` [rad]
over the episode so far. ``human`` shows the same frame in a matplotlib window.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["LaneKeepRenderer"]

_LAT_EXAGGERATION = 5.0


class LaneKeepRenderer:
    """Keeps the episode's history of a :class:`~lanekeep_env.env.LaneKeepEnv` and draws it."""

    def __init__(self, env, width_px: int = 720, height_px: int = 360) -> None:
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.env = env
        self._fig = Figure(figsize=(width_px / 90, height_px / 90), dpi=90)
        FigureCanvasAgg(self._fig)
        self._window = None
        self.reset()

    def reset(self) -> None:
        self.t: list[float] = []
        self.dy_S: list[float] = []
        self.delta: list[float] = []
        self.delta_f: list[float] = []
        self._state: dict[str, Any] = {}

    def record(self, info: dict[str, Any]) -> None:
        self.t.append(info["t"])
        self.dy_S.append(info["dy_S"])
        self.delta.append(info["delta"])
        self.delta_f.append(info["delta_f"])
        self._state = info

    def frame(self) -> np.ndarray:
        """The current frame as an (H, W, 3) uint8 array."""
        fig = self._fig
        fig.clear()
        gs = fig.add_gridspec(2, 2, width_ratios=[1, 2])
        top = fig.add_subplot(gs[:, 0])
        ax1 = fig.add_subplot(gs[0, 1])
        ax2 = fig.add_subplot(gs[1, 1], sharex=ax1)
        st = self._state
        sc = self.env.scenario
        margin = sc.lane_margin
        # top view, road coordinates: x along the lane [m], y lateral (exaggerated)
        top.axhspan(-margin * _LAT_EXAGGERATION, margin * _LAT_EXAGGERATION, color="0.85")
        top.axhline(0.0, color="k", lw=0.8, ls="--")
        if st:
            ex = _LAT_EXAGGERATION
            psi = st["dpsi"] * ex
            width = 1.8
            c, s = np.cos(psi), np.sin(psi)
            front = sc.d_lane  # the car's front bumper (the sensor S may be far ahead of it)
            corners = np.array(
                [
                    [-sc.d_t, -width / 2],
                    [front, -width / 2],
                    [front, width / 2],
                    [-sc.d_t, width / 2],
                ]
            )
            rot = corners @ np.array([[c, s], [-s, c]])
            rot[:, 1] += st["dy_CG"] * ex
            top.fill(rot[:, 0], rot[:, 1], color="tab:blue", alpha=0.7, label="car")
            top.plot([sc.d_s * c], [st["dy_CG"] * ex + sc.d_s * s], "ro", label="sensor S")
            top.set_title(
                f"v = {st['v']:.1f} m/s, mu = {st['mu']:.2f}, t = {st['t']:.2f} s", fontsize=8
            )
        top.set_xlim(-6, 6)
        top.set_ylim(-margin * _LAT_EXAGGERATION * 1.3, margin * _LAT_EXAGGERATION * 1.3)
        top.set_xlabel("along lane [m]")
        top.set_ylabel(f"lateral [m] x{_LAT_EXAGGERATION:g}")
        top.legend(fontsize=7, loc="lower right")
        ax1.plot(self.t, self.dy_S, label="dy_S")
        bands = ((sc.dy_limit_m, ":"), (margin, "--"))  # the pass limit (if stated), the lane
        for b, style in ((b, style) for b, style in bands if b is not None):
            ax1.axhline(b, color="r", ls=style, lw=0.8)
            ax1.axhline(-b, color="r", ls=style, lw=0.8)
        ax1.set_ylabel("dy_S [m]")
        ax1.legend(fontsize=7, loc="upper right")
        ax2.plot(self.t, self.delta, label="delta (command)")
        ax2.plot(self.t, self.delta_f, label="delta_f (wheel)")
        ax2.set_xlabel("t [s]")
        ax2.set_ylabel("steering [rad]")
        ax2.legend(fontsize=7, loc="upper right")
        fig.tight_layout()
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()

    def show(self, frame: np.ndarray) -> None:
        """Show ``frame`` in a window (render_mode "human"); needs a display."""
        import matplotlib.pyplot as plt

        if self._window is None:
            plt.ion()
            fig, ax = plt.subplots()
            ax.axis("off")
            self._window = (fig, ax.imshow(frame))
        else:
            self._window[1].set_data(frame)
        self._window[0].canvas.draw_idle()
        plt.pause(1e-3)

    def close(self) -> None:
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window[0])
            self._window = None

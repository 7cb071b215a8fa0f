"""Speed scheduling of a design's loop gain by a stated robustness criterion.

Where the paper leaves a gain open (section 4.1: "possibly gain-scheduled with velocity
v"), the designs choose it here: at each speed of a grid, the *largest* gain k for which
the loop k L_1(s) is closed-loop stable and meets the phase and gain margins at every
adhesion mu in the set and every actuator bandwidth in the set (worst case 5 Hz). The
largest admissible gain is taken because it maximises low-frequency loop gain, which is
what bound (17) asks for. Between grid speeds, log k is interpolated linearly in v.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import control as ct
import numpy as np

from .loop import closed_loop, loop_gain, margins

__all__ = ["GainSchedule", "admissible", "tune_gain"]

#: (v, mu, actuator_hz) -> (K_1, P): unit-gain controller and plant at that point.
LoopFactory = Callable[[float, float, float], tuple[ct.StateSpace, ct.StateSpace]]


def admissible(
    K1: ct.StateSpace, P: ct.StateSpace, k: float, pm_min_deg: float, gm_min: float
) -> bool:
    """Whether delta = k K1 y closed around P is stable with PM >= pm_min, GM >= gm_min."""
    K = ct.ss(K1.A, K1.B, k * K1.C, k * K1.D, inputs=K1.input_labels, outputs=["delta"])
    if np.max(closed_loop(K, P).poles().real) >= 0.0:
        return False
    gm, _, pm, _ = margins(loop_gain(K, P))
    return (math.isnan(pm) or pm >= pm_min_deg) and gm >= gm_min


def tune_gain(
    factory: LoopFactory,
    v: float,
    mus: Sequence[float] = (0.5, 1.0),
    actuators_hz: Sequence[float] = (5.0, 10.0),
    pm_min_deg: float = 45.0,
    gm_min: float = 2.0,
    k_range: tuple[float, float] = (1e-3, 10.0),
    n_grid: int = 41,
    rel_tol: float = 1e-3,
) -> float:
    """Largest admissible gain at speed ``v`` (see the module docstring).

    Scans ``n_grid`` log-spaced gains over ``k_range``, takes the largest admissible one and
    refines by bisection towards the next (inadmissible) grid gain to ``rel_tol``.

    Raises
    ------
    ValueError
        If no gain on the grid is admissible (the structure cannot meet the margins).
    """
    points = [factory(v, mu, fa) for mu in mus for fa in actuators_hz]

    def ok(k: float) -> bool:
        return all(admissible(K1, P, k, pm_min_deg, gm_min) for K1, P in points)

    grid = np.geomspace(k_range[0], k_range[1], n_grid)
    good = [bool(ok(k)) for k in grid]
    if not any(good):
        raise ValueError(
            f"k_range: no gain in {k_range} meets PM >= {pm_min_deg} deg, GM >= {gm_min} "
            f"at v={v} m/s for all mu in {tuple(mus)} and actuators {tuple(actuators_hz)} Hz"
        )
    i = max(j for j, g in enumerate(good) if g)
    if i == len(grid) - 1:
        return float(grid[i])
    lo, hi = float(grid[i]), float(grid[i + 1])
    while hi / lo - 1.0 > rel_tol:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


@dataclass(frozen=True)
class GainSchedule:
    """A gain table over speed, interpolated linearly in log k.

    Attributes
    ----------
    speeds : tuple of float
        Grid speeds [m/s], increasing.
    gains : tuple of float
        Gains at those speeds [units of the design's loop gain].
    """

    speeds: tuple[float, ...]
    gains: tuple[float, ...]

    def __call__(self, v: float) -> float:
        """k(v); constant beyond the ends of the table (documented extrapolation)."""
        return float(np.exp(np.interp(float(v), self.speeds, np.log(self.gains))))

    @classmethod
    def tune(
        cls, factory: LoopFactory, speeds: Sequence[float] = (10, 15, 20, 25, 30, 35, 40), **kw
    ) -> GainSchedule:
        """Tune :func:`tune_gain` at each speed of ``speeds``."""
        speeds = tuple(float(s) for s in speeds)
        return cls(speeds, tuple(tune_gain(factory, v, **kw) for v in speeds))

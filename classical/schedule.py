"""Speed scheduling of a design's loop gain by the project's definition of enough margin.

Where the paper leaves a gain open (section 4.1: "possibly gain-scheduled with velocity
v"), the designs choose it here: at each speed of a grid, the *largest* gain k for which
the loop k L_1 is closed-loop stable and has enough margin
(:meth:`lanekeep_env.loop_analysis.LoopMargins.meets` against a
:class:`lanekeep_env.requirements.Requirements`, the same test as the audit's
``phase_margin`` and ``gain_margin`` verdicts) at every adhesion mu in the set and every
actuator bandwidth in the set (worst case 5 Hz). The loop is analysed by the
loop-analysis core as the env runs it (:func:`lanekeep_env.loop_analysis.sampled_loop`:
the controller sampled at ``settings.control_dt`` by its own method, the car with a
zero-order hold; ``control_dt = 0``: the continuous design on paper), as the audit
analyses it. The largest admissible gain is taken because it maximises low-frequency
loop gain, which is what bound (17) asks for. Between grid speeds, log k is interpolated
linearly in v.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import control as ct
import numpy as np

from lanekeep_env.loop_analysis import AnalysisSettings, is_stable, loop_margins, sampled_loop
from lanekeep_env.requirements import REQUIREMENTS, Requirements

__all__ = ["GainSchedule", "ScaledLoop", "admissible", "tune_gain"]

#: (v, mu, actuator_hz) -> (K_1, P): unit-gain controller and plant at that point.
LoopFactory = Callable[[float, float, float], tuple[ct.StateSpace, ct.StateSpace]]


class ScaledLoop:
    """The loop of ``delta = k K_1 y`` around ``P`` for any gain ``k``, analysed once.

    Sampling is linear in the controller's output matrices (Tustin and ZOH alike), so the
    loop of ``k K_1`` is ``k L_1`` with ``L_1`` the sampled unit loop: its poles are those
    of ``A_L - k B_L C_L``, its margins those of ``k L_1`` (for a discrete loop, python-control's
    frd method on the unit loop's response on the grid, computed once).

    Parameters
    ----------
    K1, P : StateSpace
        Unit-gain controller (continuous or discrete) and continuous plant.
    settings : AnalysisSettings, optional
        ``control_dt`` and the grid (default: the audit's, the loop as it runs).
    method : str
        The controller's sampling method (``ct.sample_system``), default Tustin.
    """

    def __init__(
        self,
        K1: ct.StateSpace,
        P: ct.StateSpace,
        settings: AnalysisSettings | None = None,
        method: str = "tustin",
    ) -> None:
        self.settings = settings or AnalysisSettings()
        self.loop = sampled_loop(K1, P, self.settings.control_dt, method)
        L = self.loop.L
        self.omega = self.settings.omega(self.loop.dt)
        self._frd = ct.frd(L, self.omega) if self.loop.dt else None

    def stable(self, k: float) -> bool:
        """Closed-loop stability at gain ``k``."""
        L = self.loop.L
        return is_stable(np.linalg.eigvals(L.A - k * L.B @ L.C), self.loop.dt)

    def margins(self, k: float):
        """:func:`~lanekeep_env.loop_analysis.loop_margins` of ``k L_1`` (no disk margin)."""
        L = self.loop.L
        Lk = k * self._frd if self._frd is not None else ct.ss(L.A, L.B, k * L.C, L.D, 0)
        return loop_margins(Lk, self.omega, self.settings, disk=False)

    def admissible(self, k: float, requirements: Requirements | None = None) -> bool:
        """Stable at ``k`` with enough margin (:meth:`LoopMargins.meets`)."""
        return self.stable(k) and all(self.margins(k).meets(requirements).values())


def admissible(
    K1: ct.StateSpace,
    P: ct.StateSpace,
    k: float,
    requirements: Requirements | None = None,
    settings: AnalysisSettings | None = None,
) -> bool:
    """Whether ``delta = k K1 y`` closed around ``P`` is stable with enough margin
    (see :class:`ScaledLoop`)."""
    return ScaledLoop(K1, P, settings).admissible(k, requirements)


def tune_gain(
    factory: LoopFactory,
    v: float,
    mus: Sequence[float] = (0.5, 1.0),
    actuators_hz: Sequence[float] = (5.0, 10.0),
    requirements: Requirements | None = None,
    settings: AnalysisSettings | None = None,
    k_range: tuple[float, float] = (1e-3, 10.0),
    n_grid: int = 41,
    rel_tol: float = 1e-3,
) -> float:
    """Largest admissible gain at speed ``v`` [m/s] (see the module docstring).

    Scans ``n_grid`` log-spaced gains over ``k_range``, takes the largest admissible one and
    refines by bisection towards the next (inadmissible) grid gain to ``rel_tol``. The
    returned gain is admissible. ``requirements`` defaults to
    :data:`~lanekeep_env.requirements.REQUIREMENTS`.

    Raises
    ------
    ValueError
        If no gain on the grid is admissible (the structure cannot meet the margins).
    """
    req = requirements or REQUIREMENTS
    loops = [ScaledLoop(*factory(v, mu, fa), settings) for mu in mus for fa in actuators_hz]

    def ok(k: float) -> bool:
        # the cheap eigenvalue test at every point first; then the margins, the point that
        # failed last tried first (the same verdict, fewer margin computations)
        if not all(loop.stable(k) for loop in loops):
            return False
        for i, loop in enumerate(loops):
            if not all(loop.margins(k).meets(req).values()):
                loops.insert(0, loops.pop(i))
                return False
        return True

    grid = np.geomspace(k_range[0], k_range[1], n_grid)
    # the largest admissible grid gain: scanned from the top (unstable gains are cheap)
    i = next((j for j in range(n_grid - 1, -1, -1) if ok(float(grid[j]))), None)
    if i is None:
        raise ValueError(
            f"k_range: no gain in {k_range} meets PM >= {req.phase_margin_min_deg} deg, "
            f"GM >= {req.gain_margin_min_db} dB at v={v} m/s for all mu in {tuple(mus)} and "
            f"actuators {tuple(actuators_hz)} Hz"
        )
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

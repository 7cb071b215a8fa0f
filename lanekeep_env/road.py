"""Road curvature profiles: circular arcs joined without transitions (curvature steps).

California highways are circular arcs joined without transition curves, so the reference
curvature ``rho_ref`` [1/m] is piecewise constant with steps (section II of the paper). The
largest curvature at speed ``v`` follows from the lateral acceleration limit, eq. (10):

.. math:: \\rho_{max} = \\frac{(a_{ref})_{max}}{v^2}, \\qquad (a_{ref})_{max} = 0.2\\, g.

Road types (:data:`ROAD_TYPES`):

``"straight"``
    ``rho_ref = 0`` throughout.
``"steps"``
    ``n`` curvature steps of magnitude ``rho_max`` at the given times: the road alternates
    between straight and an arc, ``0 -> s_1 rho_max -> 0 -> s_2 rho_max -> ...`` with random
    signs ``s_i``.
``"reversal"``
    Straight, then at ``t_1`` an arc ``s rho_max``, then at ``t_2`` the opposite arc
    ``-s rho_max`` with no straight between: the paper's extreme case (a step of
    ``2 rho_max``).
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["A_REF_MAX", "ROAD_TYPES", "G", "curvature_events", "rho_max"]

#: Gravitational acceleration [m/s^2] (eq. 10).
G = 9.81
#: Largest lateral acceleration demanded by the road, 0.2 g [m/s^2] (eq. 10).
A_REF_MAX = 0.2 * G
#: Known road types.
ROAD_TYPES = ("straight", "steps", "reversal")


def rho_max(v: float, scale: float = 1.0) -> float:
    """Largest curvature at speed ``v`` [m/s], ``scale * 0.2 g / v^2`` [1/m], eq. (10)."""
    return scale * A_REF_MAX / (v * v)


def curvature_events(
    road: str, rho: float, times: Sequence[float], signs: Sequence[float]
) -> list[tuple[float, float]]:
    """The curvature steps of one road as ``(time [s], new curvature [1/m])`` pairs.

    Parameters
    ----------
    road : str
        One of :data:`ROAD_TYPES`.
    rho : float
        Step magnitude [1/m] (usually :func:`rho_max`).
    times : sequence of float
        Increasing step times [s]; ``"steps"`` uses all of them, ``"reversal"`` the first
        two, ``"straight"`` none.
    signs : sequence of float
        +1 (left) or -1 (right) per arc; ``"reversal"`` uses the first.

    Returns
    -------
    list of (float, float)
    """
    if road == "straight":
        return []
    if road == "steps":
        events = []
        for i, t in enumerate(times):
            events.append((float(t), float(signs[i]) * rho if i % 2 == 0 else 0.0))
        return events
    if road == "reversal":
        if len(times) < 2:
            raise ValueError("times: a reversal needs two step times")
        s = float(signs[0])
        return [(float(times[0]), s * rho), (float(times[1]), -s * rho)]
    raise ValueError(f"road must be one of {ROAD_TYPES}, got {road!r}")

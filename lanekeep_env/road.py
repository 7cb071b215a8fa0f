"""Road curvature profiles: circular arcs joined without transitions (curvature steps).

The profiles are drawn per episode by the compiled kernel
(:func:`lanekeep_env.kernel.sample_into`); this module defines them and their constants.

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

from .requirements import REQUIREMENTS

__all__ = ["A_REF_MAX", "ROAD_TYPES", "rho_max"]

#: Largest lateral acceleration demanded by the road, 0.2 g [m/s^2] (eq. 10): the
#: requirements' ``a_ref_max`` (:data:`~lanekeep_env.requirements.REQUIREMENTS`, where g
#: and the 0.2 are defined).
A_REF_MAX = REQUIREMENTS.a_ref_max
#: Known road types.
ROAD_TYPES = ("straight", "steps", "reversal")


def rho_max(v: float, scale: float = 1.0) -> float:
    """Largest curvature at speed ``v`` [m/s], ``scale * 0.2 g / v^2`` [1/m], eq. (10)."""
    return scale * A_REF_MAX / (v * v)

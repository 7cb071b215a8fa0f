"""Time ``lanekeep audit`` over the default 84-point grid (7 speeds x 6 mu x 2 actuators).

Usage: ``python benchmarks/audit_speed.py [CONTROLLER ...]`` (registry names; default: the
paper's Case I P controller delta = -0.03 dy_S at d_S = 16.9 m, built here, and every
registered design). Prints wall time and process CPU time of :func:`studies.audit.audit_grid`;
the controllers' own ``lti(v)`` schedules are computed (and timed) first, separately.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import control as ct

from lanekeep_env.controller import LTIController
from lanekeep_env.params import SensorGeometry
from studies.audit import DEFAULT_V, audit_grid
from studies.resolve import controller_geometry, resolve_controller


class _Cached(LTIController):
    """Wraps a controller so that lti(v) is precomputed (its cost is timed apart)."""

    def __init__(self, inner, table):
        super().__init__(inner.name, inner.inputs, lambda v: table[v])
        self.required_geometry = controller_geometry(inner)


def bench(controller, geometry=None) -> None:
    t0 = time.perf_counter()
    table = {v: ct.ss(controller.lti(v)) for v in DEFAULT_V}
    t_lti = time.perf_counter() - t0
    c = _Cached(controller, table)
    w0, c0 = time.perf_counter(), time.process_time()
    res = audit_grid(c, geometry=geometry or controller_geometry(controller))
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    print(
        f"{controller.name:16s} {len(res.points)} points: audit {wall:6.2f} s wall, "
        f"{cpu:6.2f} s CPU; controller.lti schedule {t_lti:6.2f} s"
    )


def main(argv: list[str]) -> int:
    names = argv
    if not names:
        case1 = LTIController("P_caseI", ("dy_S",), lambda v: ct.tf(-0.03, 1))
        bench(case1, SensorGeometry(d_s=16.9))
        from classical.registry import list_controllers

        names = list(list_controllers())
    for name in names:
        bench(resolve_controller(name))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

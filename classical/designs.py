"""Imports every design module so that each registers its controllers (see registry)."""

from __future__ import annotations

from lanekeep_env.controller import LTIController

from .registry import register


def _p_lookdown() -> LTIController:
    import control as ct

    return LTIController(
        "p_lookdown",
        ("dy_S",),
        lambda v: ct.tf(-0.03, 1),
        description="placeholder P controller delta = -0.03 dy_S (to be replaced by designs)",
    )


register("p_lookdown", _p_lookdown)

"""The learned-policy sections of the audit and the comparison report: trim, Jacobian check
and validity of the linearization at one operating point (:mod:`agents.linearize`,
:mod:`agents.validity`).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

from lanekeep_env.controller import Controller

__all__ = ["is_learned", "learned_markdown", "learned_section", "validity_point"]


def is_learned(c: Controller) -> bool:
    """True for a trained policy (:class:`agents.policy.LearnedController`)."""
    return hasattr(c, "linearization") and hasattr(c, "policy")


def validity_point(c: Controller, vs: list[float]) -> float:
    """The speed of the validity study: the training speed if it was fixed, else the
    fastest audited speed."""
    lo, hi = c.policy.config.env.get("v_range", (None, None)) or (None, None)
    if lo is not None and lo == hi:
        return float(lo)
    return float(max(vs))


def learned_section(c: Controller, v: float, mu: float, actuator_hz: float) -> dict[str, Any]:
    """Trim, offset, Jacobian check and validity study (JSON-ready) at (v, mu, actuator)."""
    from agents.validity import validity_study

    lin = c.linearization(v)
    study = validity_study(c.policy, lin, mu=mu, bandwidth_hz=actuator_hz)
    return {
        "v": v,
        "mu": mu,
        "actuator_hz": actuator_hz,
        "trim": {
            "trim_rad": lin.trim,
            "trim_action": lin.trim_action,
            "offset": asdict(lin.offset),
            "action_clip_active": lin.action_clip_active,
            "obs_clip_active": list(lin.obs_clip_active),
            "jacobian_check": asdict(lin.jacobian_check),
            "v_range": list(lin.v_range),
        },
        "validity": study.to_json(),
        "verdict": study.verdict(),
    }


def _fmt(x: Any, f: str) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return format(x, f)


def learned_markdown(name: str, d: dict[str, Any], level: str = "###") -> list[str]:
    """Markdown lines of one learned section (from :func:`learned_section`)."""
    t, jc, off = d["trim"], d["trim"]["jacobian_check"], d["trim"]["offset"]
    fd = ", ".join(f"h = {h:g}: {e:.1e}" for h, e in zip(jc["steps"], jc["rel_error"], strict=True))
    if off["integral_action"]:
        offset = "0 (the linear controller has integral action)"
    elif off["stable"]:
        offset = f"{_fmt(off['offset_dy_S'], '.3e')} m"
    else:
        offset = "undefined (the linear closed loop is unstable)"
    return [
        f"{level} {name}: trim and validity of the linearization",
        "",
        f"At v = {d['v']:g} m/s, µ = {d['mu']:g}, actuator {d['actuator_hz']:g} Hz.",
        "",
        f"- Trim: δ* = {_fmt(t['trim_rad'], '.3e')} rad (action {_fmt(t['trim_action'], '.3e')});"
        f" steady Δy_S offset on a straight road: {offset}; the policy's own equilibrium: "
        f"{_fmt(off['offset_policy'], '.3e')} m.",
        f"- Jacobian (autograd) vs central finite differences, ‖J_fd − J‖/‖J‖: {fd}.",
        f"- Action clip active at the operating point: {t['action_clip_active']}; observation "
        f"clip active: {', '.join(t['obs_clip_active']) or 'none'}; trained speed range "
        f"{t['v_range']} m/s (audit points outside it are extrapolation).",
        f"- **How far the linear verdict can be trusted**: {d['verdict']}",
        "",
    ]

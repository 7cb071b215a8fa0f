"""The learned-policy sections of the audit and the comparison report: trim, Jacobian check
and validity of the linearization at one operating point (:mod:`agents.linearize`,
:mod:`agents.validity`): closed- and open-loop comparison, loop amplification, and the case
(nonlinear controller, fragile loop, trustworthy) in one sentence,
:meth:`agents.validity.ValidityStudy.verdict`.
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
    """Trim, offset, Jacobian check and validity study (JSON-ready) at (v, mu, actuator).

    The linearization is the one the audit analyses (zero history, ``c.linearization``);
    ``operating_point`` reports how far the policy's own equilibrium is from it.
    """
    from agents.validity import validity_study

    lin = c.linearization(v)
    study = validity_study(c.policy, lin, mu=mu, bandwidth_hz=actuator_hz)
    return {
        "v": v,
        "mu": mu,
        "actuator_hz": actuator_hz,
        "operating_point": {
            "at": lin.at,
            "equilibrium_dy_m": lin.equilibrium_dy,
            "jacobian_difference": lin.jacobian_difference,
        },
        "case": study.case,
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


_AT = {"zero": "zero history (the audit's)", "equilibrium": "the policy's equilibrium"}


def _from(f: Any) -> str:
    """The parting point as text: "from 0.05 x", or "not up to ..." for None and inf."""
    if f is None or (isinstance(f, float) and not math.isfinite(f)):
        return "not up to the largest step tried"
    return f"from {f:.3g} x"


def _pct(x: Any) -> str:
    """A fraction as a percentage, two significant digits ("—" for None, inf, NaN)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{100 * x:.2g} %"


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
    va = d["validity"]
    op = d.get("operating_point", {})
    amp = va.get("amplification") or {}
    keep = {0.01, 0.1, 1.0, 2.0, va.get("parting_fraction"), va.get("open_loop_parting_fraction")}
    steps = "; ".join(
        f"{c['fraction']:.3g} x: {_pct(c['deviation'])} / {_pct(c.get('open_loop_deviation'))}"
        for c in va["comparisons"]
        if c["fraction"] in keep
    )
    return [
        f"{level} {name}: trim and validity of the linearization",
        "",
        f"At v = {d['v']:g} m/s, µ = {d['mu']:g}, actuator {d['actuator_hz']:g} Hz.",
        "",
        f"- **Case: {d.get('case', '—')}**. Curvature steps (× 0.2 g/v²), closed-loop deviation "
        f"/ open-loop (controller) fidelity: {steps}. The closed loops part "
        f"{_from(va.get('parting_fraction'))}, the controller alone "
        f"{_from(va.get('open_loop_parting_fraction'))} (by more than "
        f"{_pct(va.get('threshold'))}).",
        f"- Loop amplification (linear loop): max|S| = {_fmt(amp.get('max_S'), '.3g')}, "
        f"max|T| = {_fmt(amp.get('max_T'), '.3g')}; a 1 % change of the controller changes "
        f"the curvature-step response by {_fmt(amp.get('step_change'), '.2g')} % "
        f"(|H(jω)|: {_fmt(amp.get('H_change'), '.2g')} %).",
        f"- Operating point: {_AT.get(op.get('at', 'zero'), '—')}; the policy's straight-road "
        f"equilibrium Δy = {_fmt(op.get('equilibrium_dy_m'), '.3e')} m, where its Jacobian "
        f"differs by {_pct(op.get('jacobian_difference'))} (‖J_eq − J_zero‖/‖J_zero‖).",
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

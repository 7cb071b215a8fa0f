"""The audit's loop L as a file for python-control users.

A learned policy's exported controller (``lanekeep linearize``) has 3-4 inputs, so
``ct.stability_margins`` and ``ct.disk_margins`` do not apply to it. What they apply to is
the SISO loop the audit analyses (:mod:`studies.audit`): ``L = -K_y P_y`` broken at the
steering command ``delta`` (the actuator input), negative feedback, sampled as the env runs
it (controller at its period, plant zero-order held; continuous only with
``AuditSettings.control_dt = 0``). :func:`loop_json` writes that ``L``, taken from
:func:`lanekeep_env.loop_analysis.closed_loop_at` (not rebuilt), as plain JSON.

Rebuilding L with python-control alone
--------------------------------------
::

    import json, control as ct
    d = json.load(open("lin.json"))["loop"]          # lanekeep linearize --out lin.json
    # or: json.load(open("DIR/loops.json"))["points"][i]  (lanekeep audit --out DIR)
    L = ct.ss(d["A"], d["B"], d["C"], d["D"], d["dt"])    # the loop as it runs (dt > 0)
    w = d["w_plane"]
    Lw = ct.ss(w["A"], w["B"], w["C"], w["D"])            # its w-plane form (continuous)
    gm, pm, sm, wpc, wgc, wms = ct.stability_margins(Lw, returnall=True)
    alpha = ct.disk_margins(L, omega)[0]                  # omega [rad/s] below pi/dt

Margins of a discrete loop: use the w-plane form
------------------------------------------------
``ct.stability_margins`` (python-control 0.10.2) converts any ``StateSpace`` to a transfer
function in z first. The loops here have a double (plant kinematics) or triple (integral
action) pole at z = 1 and further poles near it at dt = 0.02 s; a polynomial in z with such
a root cluster cannot be evaluated near z = 1 in double precision (its value there is
~(omega dt)^3 times the other factors, far below the rounding error of its coefficients).
The z transfer function is then wrong below about 0.3-1 rad/s (measured: relative error
1 below 0.1 rad/s for the LQG loop at v = 40 m/s, mu = 0.5, 5 Hz), and every method of
``ct.stability_margins`` on ``L`` inherits this: the default ('best') falls back to the frd
method on that transfer function and reports dozens of spurious phase and gain crossings
below 0.2 rad/s (e.g. a gain margin of -1.7 dB at 1.9e-6 rad/s instead of the audit's
10.98 dB); 'poly' misses and misplaces crossings. No state-space realization helps (the
transfer function does not depend on it; ``ct.minreal`` removes no state).

The w-plane form ``Lw(s) = L(z)`` with ``z = (1 + s dt/2)/(1 - s dt/2)`` (the inverse
bilinear map, :func:`to_w_plane`) is exact, not an approximation: it maps the unit circle
onto the imaginary axis, ``L(exp(j omega dt)) = Lw(j nu)`` with ``nu = (2/dt) tan(omega
dt/2)``, and the unit disc onto the left half plane, so Lw's closed loop is stable exactly
when L's is and its gains and phases at the crossovers, hence gain and phase margins, are
L's. Its poles at z = 1 become poles at s = 0, where a polynomial in s is well
conditioned, and ``ct.stability_margins(Lw)`` (continuous: the polynomial method)
reproduces the audit's margins. Only its crossover frequencies are warped: map them back
with ``omega = (2/dt) arctan(nu dt/2)`` (a delay margin needs omega). The alternative,
what the audit itself does, is ``ct.stability_margins(ct.frd(L, omega))`` on a dense grid
below pi/dt (``ct.frd`` evaluates the state space, not the transfer function).

Reading the margins as the audit does (:func:`lanekeep_env.loop_analysis.loop_margins`):
drop crossings below ``epsw`` = 1e-4 rad/s (the double integrator's at omega -> 0; Lw may
report it as a gain margin of 0 at nu = 0); the audit's ``gain_margin_db`` is ``20
log10(min(gm[gm > 1]))``, ``gain_margin_lower_db`` ``20 log10(max(gm[gm < 1]))`` (a
conditionally stable loop has both; without ``returnall`` python-control returns the one
nearest 0 dB, which can be the lower one), ``phase_margin_deg`` the ``pm`` of smallest
magnitude. ``ct.disk_margins`` evaluates the state space and applies to the discrete ``L``
directly (frequencies below pi/dt). A continuous loop (``dt`` = 0, ``w_plane`` null) is its
own continuous form: apply ``ct.stability_margins`` to ``L`` (the audit's method for it).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import control as ct
import numpy as np

from lanekeep_env.controller import Controller
from lanekeep_env.params import (
    SensorGeometry,
    VehicleParams,
    check_actuator_hz,
    check_mu,
    check_v,
)
from lanekeep_env.serialize import jsonify
from studies.audit import AuditSettings, check_grid, closed_loop_at

__all__ = [
    "FORMAT",
    "GRID_FORMAT",
    "SIGN_CONVENTION",
    "grid_loops_json",
    "loop_from_json",
    "loop_json",
    "to_w_plane",
]

#: Format id of one loop (:func:`loop_json`).
FORMAT = "lanekeep-loop/1"
#: Format id of the loops of an audit grid (:func:`grid_loops_json`, ``loops.json``).
GRID_FORMAT = "lanekeep-loops/1"
#: How L is defined.
SIGN_CONVENTION = "L = -K P, negative feedback"
#: Smallest distance of an eigenvalue of ``A`` from z = -1 accepted by :func:`to_w_plane`.
_W_PLANE_MIN_DISTANCE = 1e-6

_DESCRIPTION = (
    "SISO loop L broken at the steering command delta (the actuator input) of the lanekeep "
    "audit, L = -K P with P the car from delta to the controller's measured outputs and K "
    "the controller from them to delta; negative feedback: the closed loop is stable when "
    "1 + L has no zeros outside the unit disc (discrete) / in the right half plane "
    "(continuous). Input 'u' (a steering command [rad]), output '-delta' [rad]. Sampled as "
    "it runs: controller at its period dt [s], plant zero-order held (dt = 0: the "
    "continuous idealization). Rebuild with control.ss(A, B, C, D, dt). Curvature "
    "feedforward inputs are not in L."
)
_W_DESCRIPTION = (
    "Exact continuous w-plane form of L: Lw(s) = L(z), z = (1 + s dt/2)/(1 - s dt/2); "
    "L(exp(j omega dt)) = Lw(j nu), nu = (2/dt) tan(omega dt/2). Same stability, same gain "
    "and phase at the crossovers, hence the same gain and phase margins; crossover "
    "frequencies map back by omega = (2/dt) arctan(nu dt/2). Use it for "
    "control.stability_margins (on the discrete L that function works on an ill-conditioned "
    "transfer function in z). Rebuild with control.ss(A, B, C, D)."
)
_RECIPE = (
    "gm, pm, sm, wpc, wgc, wms = control.stability_margins(Lw, returnall=True); drop "
    "crossings below 1e-4 rad/s; audit gain_margin_db = 20 log10(min(gm[gm > 1])), "
    "gain_margin_lower_db = 20 log10(max(gm[gm < 1])), phase_margin_deg = pm of smallest "
    "magnitude; disk_margin_alpha = control.disk_margins(L, omega)[0] on a dense grid "
    "omega < pi/dt [rad/s]."
)


def to_w_plane(L: ct.StateSpace) -> ct.StateSpace:
    """The exact continuous w-plane form of a discrete system (inverse bilinear map).

    ``Lw(s) = L(z)`` with ``z = (1 + s dt/2) / (1 - s dt/2)``: with ``M = (I + A)^-1``,
    ``A_w = (2/dt) M (A - I)``, ``B_w = (2/sqrt(dt)) M B``, ``C_w = (2/sqrt(dt)) C M``,
    ``D_w = D - C M B``. Then ``L(exp(j omega dt)) = Lw(j nu)`` with
    ``nu = (2/dt) tan(omega dt / 2)`` [rad/s], and eigenvalues inside the unit circle map
    to the open left half plane.

    Parameters
    ----------
    L : StateSpace
        Discrete system, ``dt > 0`` [s], without an eigenvalue at ``z = -1``.

    Returns
    -------
    StateSpace
        Continuous (``dt = 0``), same inputs, outputs and states.

    Raises
    ------
    ValueError
        If ``L`` is not discrete, or has an eigenvalue within 1e-6 of ``z = -1`` (the
        Nyquist frequency, which the map sends to infinity).
    """
    dt = L.dt
    if dt is True or not dt or float(dt) <= 0:
        raise ValueError(f"L: the w-plane form needs a discrete system with dt > 0, got {dt!r}")
    dt = float(dt)
    A, B, C, D = (np.asarray(X, dtype=float) for X in (L.A, L.B, L.C, L.D))
    n = A.shape[0]
    eye = np.eye(n)
    if n and np.min(np.abs(1.0 + np.linalg.eigvals(A))) < _W_PLANE_MIN_DISTANCE:
        raise ValueError("L: an eigenvalue at z = -1 (the Nyquist frequency): no w-plane form")
    MB = np.linalg.solve(eye + A, B) if n else np.zeros((0, B.shape[1]))
    CM = np.linalg.solve((eye + A).T, C.T).T if n else np.zeros((C.shape[0], 0))
    MA = np.linalg.solve(eye + A, A - eye) if n else np.zeros((0, 0))
    return ct.ss(
        (2.0 / dt) * MA,
        (2.0 / np.sqrt(dt)) * MB,
        (2.0 / np.sqrt(dt)) * CM,
        D - C @ MB,
        0,
        inputs=list(L.input_labels),
        outputs=list(L.output_labels),
        states=list(L.state_labels),
    )


def _matrices(sys: ct.StateSpace) -> dict[str, list]:
    return {k: np.asarray(getattr(sys, k), dtype=float).tolist() for k in ("A", "B", "C", "D")}


def loop_json(
    controller: Controller,
    v: float,
    mu: float,
    actuator_hz: float,
    *,
    K: ct.StateSpace | None = None,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    settings: AuditSettings | None = None,
) -> dict[str, Any]:
    """The audit's loop L at one plant point as a JSON-ready dict.

    ``L`` is :attr:`lanekeep_env.loop_analysis.ClosedLoop.L` of
    :func:`lanekeep_env.loop_analysis.closed_loop_at` with the same arguments, i.e. the loop
    :func:`studies.audit.audit_point` analyses.

    Parameters
    ----------
    controller : Controller
        Classical design or learned policy; its LTI form at ``v`` is used unless ``K`` is
        given.
    v : float
        Speed [m/s], > 0.
    mu : float
        Road adhesion, in (0, 1].
    actuator_hz : float
        Actuator -3 dB bandwidth [Hz], > 0 (eq. 8).
    K : StateSpace, optional
        ``controller.lti(v)``, if already computed (for a learned policy: its
        linearization's controller).
    vehicle : VehicleParams, optional
        Car (default Table 1).
    geometry : SensorGeometry, optional
        Sensor geometry; default :func:`studies.resolve.controller_geometry` of the
        controller, as :func:`studies.audit.audit_grid` uses.
    settings : AuditSettings, optional
        Only ``control_dt`` matters (default 0.02 s: the loop as it runs; 0: continuous).

    Returns
    -------
    dict
        ``format`` (:data:`FORMAT`), ``description``, ``controller``, ``v`` [m/s], ``mu``,
        ``actuator_hz`` [Hz], ``geometry`` (``d_s``, ``d_t`` [m]), ``vehicle``,
        ``sign_convention`` (:data:`SIGN_CONVENTION`), ``broken_at``, ``inputs``
        (``["u"]``), ``outputs`` (``["-delta"]``), ``states``, ``feedback_inputs`` and
        ``feedforward_inputs`` (the controller's inputs inside L and those left out),
        ``A``, ``B``, ``C``, ``D`` (nested lists), ``dt`` [s] (0: continuous),
        ``w_plane`` (for ``dt > 0``: ``A``, ``B``, ``C``, ``D``, ``dt`` = 0 and
        ``description`` of :func:`to_w_plane`'s form; else None) and ``margins_recipe``.

    Raises
    ------
    ValueError
        Naming ``v``, ``mu`` or ``actuator_hz`` if out of range.
    """
    v, mu = check_v(v), check_mu(mu)
    actuator_hz = check_actuator_hz(actuator_hz)
    if geometry is None:
        from studies.resolve import controller_geometry

        geometry = controller_geometry(controller)
    cl = closed_loop_at(
        controller,
        v,
        mu,
        actuator_hz,
        K=K,
        vehicle=vehicle,
        geometry=geometry,
        settings=settings,
    )
    L = cl.L
    w_plane = None
    if cl.dt:
        Lw = to_w_plane(L)
        w_plane = {**_matrices(Lw), "dt": 0.0, "description": _W_DESCRIPTION}
    return jsonify(
        {
            "format": FORMAT,
            "description": _DESCRIPTION,
            "controller": str(getattr(controller, "name", "")),
            "v": v,
            "mu": mu,
            "actuator_hz": actuator_hz,
            "geometry": asdict(geometry),
            "vehicle": asdict(vehicle or VehicleParams()),
            "sign_convention": SIGN_CONVENTION,
            "broken_at": "steering command delta (actuator input)",
            "inputs": list(L.input_labels),
            "outputs": list(L.output_labels),
            "states": list(L.state_labels),
            "feedback_inputs": list(cl.feedback_inputs),
            "feedforward_inputs": list(cl.feedforward_inputs),
            **_matrices(L),
            "dt": float(cl.dt),
            "w_plane": w_plane,
            "margins_recipe": _RECIPE,
        }
    )


def grid_loops_json(
    controller: Controller,
    v: list[float] | tuple[float, ...],
    mu: list[float] | tuple[float, ...],
    actuator_hz: list[float] | tuple[float, ...],
    *,
    vehicle: VehicleParams | None = None,
    geometry: SensorGeometry | None = None,
    settings: AuditSettings | None = None,
) -> dict[str, Any]:
    """:func:`loop_json` over the grid ``v x mu x actuator_hz`` (``loops.json``).

    Parameters
    ----------
    controller : Controller
    v, mu, actuator_hz : sequence of float
        Speeds [m/s], adhesions and actuator bandwidths [Hz], validated as by
        :func:`studies.audit.check_grid`.
    vehicle, geometry, settings : optional
        As for :func:`loop_json` (one geometry for all points).

    Returns
    -------
    dict
        ``format`` (:data:`GRID_FORMAT`), ``controller``, ``geometry`` and ``points``: one
        :func:`loop_json` dict per grid point in the order of
        :func:`studies.audit.audit_grid` (v outer, mu, actuator inner), so that
        ``points[i]`` is the loop of ``audit.json``'s ``points[i]``.
    """
    vs, mus, hzs = check_grid(v, mu, actuator_hz)
    if geometry is None:
        from studies.resolve import controller_geometry

        geometry = controller_geometry(controller)
    kw = {"vehicle": vehicle, "geometry": geometry, "settings": settings}
    points = []
    for vi in vs:
        K = ct.ss(controller.lti(vi))
        points += [loop_json(controller, vi, mi, hi, K=K, **kw) for mi in mus for hi in hzs]
    return {
        "format": GRID_FORMAT,
        "controller": str(getattr(controller, "name", "")),
        "geometry": asdict(geometry),
        "points": points,
    }


def loop_from_json(data: dict[str, Any], *, w_plane: bool = False) -> ct.StateSpace:
    """Rebuild L (or its w-plane form) from :func:`loop_json`'s dict.

    Equivalent to ``ct.ss(d["A"], d["B"], d["C"], d["D"], d["dt"])`` (or the same on
    ``d["w_plane"]``, continuous), with the input, output and state names and checks.

    Parameters
    ----------
    data : dict
        One loop (``format`` :data:`FORMAT`).
    w_plane : bool
        Return the continuous w-plane form (see :func:`to_w_plane`) instead of L.

    Returns
    -------
    StateSpace
        SISO, input ``u``, output ``-delta``; discrete with period ``dt`` [s] unless
        ``w_plane`` or the loop is continuous.

    Raises
    ------
    ValueError
        Naming the bad or missing key (or the format).
    """
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"not a loop: 'format' must be {FORMAT!r}")
    src = data
    dt: float = 0.0
    if w_plane:
        src = data.get("w_plane")
        if not isinstance(src, dict):
            raise ValueError("loop has no 'w_plane' form (it is continuous: use L itself)")
    else:
        try:
            dt = float(data["dt"])
        except (KeyError, TypeError, ValueError):
            raise ValueError("loop: missing or bad key 'dt'") from None
        if not np.isfinite(dt) or dt < 0:
            raise ValueError(f"loop: 'dt' must be a finite number >= 0 [s], got {dt!r}")
    mats = {}
    for k in ("A", "B", "C", "D"):
        try:
            mats[k] = np.array(src[k], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"loop: missing or bad key {k!r}") from None
    n = len(mats["A"])
    try:
        A = mats["A"].reshape(n, n)
        B = mats["B"].reshape(n, 1)
        C = mats["C"].reshape(1, n)
        D = mats["D"].reshape(1, 1)
    except ValueError:
        raise ValueError(
            f"loop: A, B, C, D must be {n}x{n}, {n}x1, 1x{n}, 1x1 (SISO), got shapes "
            f"{[list(mats[k].shape) for k in 'ABCD']}"
        ) from None
    labels = {
        "inputs": list(data.get("inputs", ["u"])),
        "outputs": list(data.get("outputs", ["-delta"])),
    }
    if len(data.get("states", [])) == n:
        labels["states"] = list(data["states"])
    return ct.ss(A, B, C, D, dt, name="Lw" if w_plane else "L", **labels)

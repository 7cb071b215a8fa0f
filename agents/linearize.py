"""Linearization of a deployed learned steering policy at the lane centre.

The deployed path of a policy (:mod:`agents.policy`) is a memoryless map of the observation
``o_k`` to the steering command,

.. math::
    \\delta_k = \\delta_{max}\\,\\mathrm{clip}\\big(\\pi(n(o_k)), -1, 1\\big), \\qquad
    n(o) = \\mathrm{clip}\\Big(\\frac{o - m}{\\sqrt{\\sigma^2 + \\epsilon}}, \\pm c\\Big),

with ``n`` the VecNormalize transform (mean ``m``, variance ``sigma^2``, clip ``c``) and
``pi`` the deterministic actor (PPO: the Gaussian mean, clipped by SB3 to [-1, 1]; SAC:
``tanh`` of the squashed Gaussian's mean; TD3: the ``tanh`` actor). The observation itself
is a linear dynamic map of the raw signals and of the policy's own past commands
(:meth:`lanekeep_env.observation.ObservationBuilder.linear_map`, states ``xi``):

.. math::
    \\xi_{k+1} = A_o \\xi_k + B_{oy} y_k + B_{o\\delta} \\delta_k, \\qquad
    o_k - b = C_o \\xi_k + D_{oy} y_k.

Operating point (``at``)
    ``at="zero"`` (default): the lane centre on a straight road with zero history: every
    measurement and every past command zero, except the speed entries, which equal the
    given ``v`` (all lags). ``at="equilibrium"``: the policy's own closed-loop equilibrium on
    a straight road: the real policy runs in the env (noise off, no curvature, no adhesion
    steps, steering-rate limit off, adhesion ``mu`` and actuator ``bandwidth_hz``) from the
    lane centre until its observation settles (:func:`settle`), and the settled observation
    is the point. A steady state on a straight road has ``r = beta = 0``, hence ``delta = 0``
    (eq. 1), ``dpsi = 0`` and equal readings ``dy_S = dy_T = dy_CG`` in every lag: it is
    the root ``dy_eq`` of the policy's straight-road command (:func:`policy_equilibrium`),
    which is the check of the settled point. Either observation is ``o*``; the policy's
    output there is the *trim* ``delta* = delta_max clip(pi(n(o*)))`` [rad] (a nonzero
    trim at the lane centre is a steady steering bias; at the equilibrium it is ~0).
Jacobian difference of the two points
    ``||J_eq - J_zero||_2 / ||J_zero||_2`` over the entries other than the speed's
    (:attr:`Linearization.jacobian_difference`), with ``J_eq`` at the equilibrium
    observation (for ``at="zero"`` at ``o(dy_eq)`` from the root
    :func:`policy_equilibrium`, no simulation; for ``at="equilibrium"`` at the settled
    observation). Near 0: both points give the same controller; large: the trim's offset
    moves the policy to where its gains differ, and the zero-history linearization
    describes a point the policy does not sit at.
Jacobian
    ``J = d a / d o`` at ``o*`` [1 per observation unit], by torch autograd through a
    float64 copy of the actor, including the VecNormalize clip (derivative 0 for an entry
    clipped at ``o*``) and the action clip / ``tanh`` (derivative 0 if saturated). It is
    checked against central finite differences of the independent SB3 ``predict`` path
    (float32, :meth:`agents.policy.DeployedPolicy.action`) at several step sizes.
LTI controller
    With ``K = delta_max J`` the linear part ``delta_k - delta* = K (o_k - o*)`` closes
    the internal loop through the command history:

    .. math::
        A = A_o + B_{o\\delta} K C_o, \\quad B = B_{oy} + B_{o\\delta} K D_{oy}, \\quad
        C = K C_o, \\quad D = K D_{oy},

    a discrete ``StateSpace`` at the env's ``dt`` with inputs the observed signals except
    ``v`` (its deviation is zero at fixed speed; ``rho_ref`` is the curvature-preview
    feedforward) and output ``delta``. The trim enters the affine form as the constant
    input ``trim`` (= 1): state ``B_{o delta} delta_0``, output ``delta_0``
    (:meth:`Linearization.affine_controller`), with ``delta_0 = delta* + K (o_0 - o*)``
    the affine law's command at the zero-history lane-centre observation ``o_0``
    (:attr:`Linearization.affine_trim`; ``= delta*`` for ``at="zero"``): the LTI form's
    inputs and states are the raw signals and their history, all zero at the lane centre.
Trim offset
    On a straight road the trim drives the car to a steady displacement. At steady state
    ``r = beta = 0`` requires ``delta = 0`` (eq. 1) and then ``dpsi = 0``, so
    ``dy_S = dy_T = dy_CG`` and ``0 = K_0(1) + (K_S(1) + K_T(1)) dy_S`` with ``K_S(1)``,
    ``K_T(1)`` the DC gains of the controller from ``dy_S``, ``dy_T`` and ``K_0(1)`` that of
    the affine form from its ``trim`` input: ``delta_0 / (1 - K O_delta(1))``, ``delta_0``
    passed through the internal loop of the command history ``O_delta`` (``= delta_0``
    without command history; for ``at="equilibrium"`` the offset is ~``dy_eq``). The offset is
    computed from the closed loop with the plant (ZOH at ``dt``) and this formula is its
    check. A controller with a pole at z = 1 (integral action) has offset 0. The real
    policy's own equilibrium (the displacement at which it commands 0) is reported next
    to it: with a trim the zero-history point is not an equilibrium of the policy, and
    the linearization describes the policy near the equilibrium only as far as the
    Jacobian spread (:mod:`agents.validity`) allows.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import control as ct
import numpy as np

from lanekeep_env.blas import one_blas_thread
from lanekeep_env.loop_analysis import build_closed_loop, dc_gain, is_stable
from lanekeep_env.params import (
    ActuatorParams,
    SensorGeometry,
    check_actuator_hz,
    check_mu,
    check_positive,
    check_v,
)
from lanekeep_env.plant import lateral_plant_ss
from lanekeep_env.serialize import jsonify as _jsonify

__all__ = [
    "AT",
    "FD_STEPS",
    "FORMAT",
    "Equilibrium",
    "JacobianCheck",
    "Linearization",
    "TrimOffset",
    "actor_function",
    "closed_loop",
    "discrete_plant",
    "equilibrium_observation",
    "jacobian",
    "jacobian_difference",
    "linearize",
    "operating_observation",
    "policy_equilibrium",
    "quiet_env",
    "run_scenario",
    "settle",
    "trim_offset",
]

#: Identifier of the JSON format written by :meth:`Linearization.to_json`.
FORMAT = "lanekeep.linearization/1"
#: Default step sizes of the finite-difference check [observation units].
FD_STEPS: tuple[float, ...] = (1e-1, 1e-2, 1e-3, 1e-4)
#: A controller eigenvalue within this distance of z = 1 counts as integral action.
_INTEGRATOR_TOL = 1e-9
#: Operating points of :func:`linearize` (module docstring).
AT: tuple[str, ...] = ("zero", "equilibrium")


# ---------------------------------------------------------------------------------------
# The deployed path in torch (float64)
# ---------------------------------------------------------------------------------------


def actor_function(policy) -> tuple[Any, str]:
    """The deterministic actor as a float64 torch function of the normalized observation.

    Parameters
    ----------
    policy : DeployedPolicy

    Returns
    -------
    fn : callable
        ``fn(n) -> a``: ``n`` a float64 tensor (N, dim) of VecNormalize outputs, ``a`` (N,)
        the action before SB3's final clip to [-1, 1] (PPO: Gaussian mean; SAC:
        ``tanh(mean)``; TD3: the ``tanh`` actor output).
    kind : str
        ``"clip"`` (PPO: SB3 clips to the Box) or ``"squash"`` (SAC/TD3: already in
        [-1, 1], SB3 unscales with the identity).

    Notes
    -----
    The modules are deep-copied and cast to float64: the same weights, evaluated without
    float32 rounding. SB3's own forward casts observations to float32 (``preprocess_obs``),
    so the modules are called directly; :func:`_check_actor` verifies against SB3's
    internal path (``get_distribution(...).distribution.mean``, ``actor(obs,
    deterministic=True)``, ``actor(obs)``).
    """
    import torch

    algo = policy.config.algo
    pol = policy.model.policy
    if algo == "ppo":
        if getattr(pol, "squash_output", False):
            raise ValueError("PPO with squash_output (gSDE) is not supported by linearize")
        fe = copy.deepcopy(pol.pi_features_extractor).double()
        body = copy.deepcopy(pol.mlp_extractor).double()
        head = copy.deepcopy(pol.action_net).double()

        def fn(n: torch.Tensor) -> torch.Tensor:
            return head(body.forward_actor(fe(n)))[:, 0]

        return fn, "clip"
    if algo == "sac":
        actor = pol.actor
        fe = copy.deepcopy(actor.features_extractor).double()
        body = copy.deepcopy(actor.latent_pi).double()
        head = copy.deepcopy(actor.mu).double()

        def fn(n: torch.Tensor) -> torch.Tensor:
            return torch.tanh(head(body(fe(n))))[:, 0]

        return fn, "squash"
    if algo == "td3":
        actor = pol.actor
        fe = copy.deepcopy(actor.features_extractor).double()
        mu = copy.deepcopy(actor.mu).double()  # Sequential ending in Tanh

        def fn(n: torch.Tensor) -> torch.Tensor:
            return mu(fe(n))[:, 0]

        return fn, "squash"
    raise ValueError(f"algo must be one of ppo, sac, td3, got {algo!r}")


def _sb3_internal(policy, n: np.ndarray) -> float:
    """The actor output at normalized ``n`` through SB3's own modules (float32)."""
    import torch

    pol = policy.model.policy
    x = torch.as_tensor(np.asarray(n, dtype=np.float32)[None])
    with torch.no_grad():
        if policy.config.algo == "ppo":
            out = pol.get_distribution(x).distribution.mean
        elif policy.config.algo == "sac":
            out = pol.actor(x, deterministic=True)
        else:
            out = pol.actor(x)
    return float(out.reshape(-1)[0])


def _check_actor(policy, fn, n: np.ndarray) -> float:
    """|float64 copy - SB3 internal path| at ``n`` (raises if they disagree)."""
    import torch

    with torch.no_grad():
        a64 = float(fn(torch.as_tensor(np.asarray(n, dtype=np.float64)[None]))[0])
    a32 = _sb3_internal(policy, n)
    err = abs(a64 - a32)
    if err > 1e-4 * max(1.0, abs(a32)):
        raise RuntimeError(
            f"linearize: the float64 actor copy gives {a64} but SB3's path gives {a32} "
            "(unsupported policy architecture?)"
        )
    return err


def jacobian(policy, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Actions and Jacobians ``d a / d o`` of the deployed path at raw env observations.

    Parameters
    ----------
    policy : DeployedPolicy
    obs : ndarray (dim,) or (N, dim)
        Env observations (the builder's units, before VecNormalize).

    Returns
    -------
    a : ndarray (N,)
        Action in [-1, 1] (after SB3's clip / squash).
    J : ndarray (N, dim)
        ``d a / d o`` [1 per observation unit] by autograd; entries clipped by VecNormalize
        and saturated actions (PPO mean outside [-1, 1]) have derivative 0.
    """
    import torch

    fn, kind = actor_function(policy)
    o = np.atleast_2d(np.asarray(obs, dtype=np.float64))
    std = np.sqrt(policy.obs_var + policy.epsilon)
    x = torch.tensor(o, dtype=torch.float64, requires_grad=True)
    mean = torch.as_tensor(policy.obs_mean, dtype=torch.float64)
    n = torch.clamp((x - mean) / torch.as_tensor(std), -policy.clip_obs, policy.clip_obs)
    a = fn(n)
    if kind == "clip":
        a = torch.clamp(a, -1.0, 1.0)
    (g,) = torch.autograd.grad(a.sum(), x)  # rows are independent: per-sample gradients
    return a.detach().numpy().copy(), g.numpy().copy()


def operating_observation(policy, v: float) -> np.ndarray:
    """Observation ``o*`` at the lane centre, straight road, zero history, speed ``v``."""
    b = policy.builder
    raw = {s: (float(v) if s == "v" else 0.0) for s in b.signals}
    b = type(b)(b.signals, b.history, b.command_history, b.delta_max, b.dt)  # fresh copy
    return b.reset(raw)


# ---------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class JacobianCheck:
    """Autograd Jacobian against central finite differences of SB3's ``predict`` path.

    Attributes
    ----------
    steps : tuple of float
        Step sizes h [observation units].
    max_abs_error : tuple of float
        ``max_i |J_fd,i - J_i|`` per step size.
    rel_error : tuple of float
        ``||J_fd - J||_2 / ||J||_2`` per step size (inf if J = 0 and J_fd != 0), over the
        entries other than the speed's.
    best_rel_error : float
        Smallest of ``rel_error``.
    actor_copy_error : float
        |float64 actor copy - SB3 internal float32 path| at the operating point.
    """

    steps: tuple[float, ...]
    max_abs_error: tuple[float, ...]
    rel_error: tuple[float, ...]
    best_rel_error: float
    actor_copy_error: float


@dataclass(frozen=True)
class TrimOffset:
    """The steady state on a straight road caused by the trim (linear closed loop).

    Attributes
    ----------
    offset_dy_S : float
        Steady ``dy_S`` [m] (NaN if the linear closed loop is unstable).
    offset_formula : float
        ``-K_0(1) / (K_S(1) + K_T(1))`` [m] (see the module docstring), its check.
    integral_action : bool
        The controller has a pole at z = 1 (then the offset is 0).
    stable : bool
        The linear closed loop with the plant is stable.
    dc_gain_displacement : float
        ``K_S(1) + K_T(1)`` [rad/m] (inf with integral action).
    mu, bandwidth_hz : float
        Plant used for the closed loop (adhesion, actuator bandwidth [Hz]).
    offset_policy : float
        The real (nonlinear) policy's equilibrium on a straight road [m]: the root of
        ``a(o(dy)) = 0`` with every displacement entry ``dy``, all else zero (v = v), as
        at steady state ``delta = 0``; NaN if there is none within +-2 m (its stability
        is not implied).
    """

    offset_dy_S: float
    offset_formula: float
    integral_action: bool
    stable: bool
    dc_gain_displacement: float
    mu: float
    bandwidth_hz: float
    offset_policy: float = math.nan


@dataclass
class Linearization:
    """The linearization of a deployed policy at one operating point (module docstring).

    Attributes
    ----------
    controller : StateSpace
        Discrete LTI controller (dt = env dt [s]), inputs the observed signals except
        ``v``, output ``delta`` [rad]; states the observation history.
    v : float
        Speed of the operating point [m/s].
    obs_names : tuple of str
        Observation entry names.
    obs_point : ndarray
        ``o*`` (env observation units): zero history, or the settled equilibrium (``at``).
    normalized_point : ndarray
        VecNormalize output at ``o*`` (before its clip).
    trim_action : float
        Action at ``o*`` in [-1, 1].
    trim : float
        ``delta* = delta_max trim_action`` [rad].
    actor_output : float
        Actor output before SB3's final clip (PPO mean; SAC/TD3 equal ``trim_action``).
    jacobian : ndarray
        ``d a / d o`` at ``o*`` [1 per observation unit].
    gains : dict
        ``d delta / d(raw entry)`` by entry name [rad per raw unit, e.g. rad/m].
    trim_state : ndarray
        State update of the trim per period, ``B_{o delta} delta_0`` (``affine_trim``).
    obs_clip_active : tuple of str
        Entries clipped by VecNormalize at ``o*`` (their derivative is 0).
    action_clip_active : bool
        The action is saturated at ``o*`` (the whole Jacobian is 0).
    jacobian_check : JacobianCheck
    offset : TrimOffset
    scheduling_gain : float
        ``d delta / d v`` over all speed lags [rad/(m/s)] (0 if v is not observed).
    algo, delta_max, dt, d_s, d_t : metadata
        Algorithm, steering scale [rad], period [s], sensor geometry [m].
    v_range : (float, float)
        Speed range of the training scenario [m/s] (is ``v`` inside it?).
    source : str
        Run directory or description.
    extra : dict
        Further JSON-ready results (e.g. ``"validity"``).
    at : str
        Operating point, ``"zero"`` or ``"equilibrium"`` (:data:`AT`).
    point_dy : float
        Lateral displacement of the car's CG at the operating point [m] (0 for ``"zero"``;
        the settled ``dy_CG`` for ``"equilibrium"``); episodes of :mod:`agents.validity`
        start there.
    settle_time_s : float
        Time the policy took to settle (``"equilibrium"``) [s]; NaN for ``"zero"``.
    affine_trim : float
        ``delta_0 = delta* + K (o_0 - o*)`` [rad], the affine law's command at the
        zero-history lane centre ``o_0`` (equals ``trim`` for ``"zero"``; NaN: ``trim``).
    command_state : ndarray or None
        ``B_{o delta}``: how a command enters the controller's states (its command
        history) [state units per rad]; None if unknown (then taken as zero).
    jacobian_difference : float
        ``||J_eq - J_zero|| / ||J_zero||`` over the non-speed entries (module docstring);
        NaN if the policy has no equilibrium within +-2 m.
    equilibrium_dy : float
        ``dy_eq`` [m] of that equilibrium (for ``"equilibrium"``: the settled ``dy_S``).
    """

    controller: ct.StateSpace
    v: float
    obs_names: tuple[str, ...]
    obs_point: np.ndarray
    normalized_point: np.ndarray
    trim_action: float
    trim: float
    actor_output: float
    jacobian: np.ndarray
    gains: dict[str, float]
    trim_state: np.ndarray
    obs_clip_active: tuple[str, ...]
    action_clip_active: bool
    jacobian_check: JacobianCheck
    offset: TrimOffset
    scheduling_gain: float
    algo: str
    delta_max: float
    dt: float
    d_s: float
    d_t: float
    v_range: tuple[float, float]
    source: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    at: str = "zero"
    point_dy: float = 0.0
    settle_time_s: float = math.nan
    affine_trim: float = math.nan
    command_state: np.ndarray | None = None
    jacobian_difference: float = math.nan
    equilibrium_dy: float = math.nan

    def __post_init__(self) -> None:
        if self.at not in AT:
            raise ValueError(f"at must be one of {AT}, got {self.at!r}")
        if math.isnan(self.affine_trim):
            self.affine_trim = float(self.trim)

    @property
    def geometry(self) -> SensorGeometry:
        """The sensor geometry of the run's env."""
        return SensorGeometry(d_s=self.d_s, d_t=self.d_t)

    @property
    def v_in_training_range(self) -> bool:
        return self.v_range[0] <= self.v <= self.v_range[1]

    def affine_controller(self) -> ct.StateSpace:
        """The affine controller: :attr:`controller` with the extra constant input ``trim``.

        With ``trim = 1`` it is the linearized policy including its bias: output
        ``delta_0 + delta_lin`` [rad], state update ``+ B_{o delta} delta_0``
        (``delta_0 = affine_trim``, ``= delta*`` for ``at="zero"``).
        """
        K = self.controller
        B = np.hstack([K.B, self.trim_state.reshape(-1, 1)])
        D = np.hstack([K.D, [[self.affine_trim]]])
        return ct.ss(
            K.A,
            B,
            K.C,
            D,
            K.dt,
            inputs=[*K.input_labels, "trim"],
            outputs=["delta"],
            states=K.state_labels,
            name="affine_controller",
        )

    # ------------------------------------------------------------------ JSON
    def to_json(self) -> dict[str, Any]:
        """Plain JSON-ready dict; rebuild with ``control.ss(A, B, C, D, dt)``."""
        K = self.controller
        return _jsonify(
            {
                "format": FORMAT,
                "description": (
                    "Linearized learned steering policy at the operating point 'at': "
                    "x[k+1] = A x[k] + B u[k], delta[k] = C x[k] + D u[k] + affine_trim_rad, "
                    "with u the raw signals named in 'inputs' (SI units, zero at the lane "
                    "centre); the trim also adds trim_state to x[k+1]. Discrete, period "
                    "dt [s]."
                ),
                "source": self.source,
                "algo": self.algo,
                "at": self.at,
                "A": K.A.tolist(),
                "B": K.B.tolist(),
                "C": K.C.tolist(),
                "D": K.D.tolist(),
                "dt": float(K.dt),
                "inputs": list(K.input_labels),
                "outputs": list(K.output_labels),
                "states": list(K.state_labels),
                "operating_point": {
                    "v": self.v,
                    "at": self.at,
                    "description": _AT_TEXT[self.at],
                    "dy_CG_m": self.point_dy,
                    "settle_time_s": self.settle_time_s,
                    "obs_names": list(self.obs_names),
                    "obs": self.obs_point.tolist(),
                    "normalized_obs": self.normalized_point.tolist(),
                    "v_range_training": list(self.v_range),
                    "v_in_training_range": self.v_in_training_range,
                },
                "trim": {
                    "action": self.trim_action,
                    "actor_output": self.actor_output,
                    "trim_rad": self.trim,
                    "affine_trim_rad": self.affine_trim,
                    "trim_state": self.trim_state.tolist(),
                    "offset": asdict(self.offset),
                },
                "jacobian": {
                    "d_action_d_obs": self.jacobian.tolist(),
                    "gains_rad_per_raw_unit": self.gains,
                    "scheduling_gain_rad_per_mps": self.scheduling_gain,
                    "obs_clip_active": list(self.obs_clip_active),
                    "action_clip_active": self.action_clip_active,
                    "check": asdict(self.jacobian_check),
                    "command_state": (
                        None if self.command_state is None else self.command_state.tolist()
                    ),
                    "difference_equilibrium_zero": {
                        "rel_norm": self.jacobian_difference,
                        "equilibrium_dy_m": self.equilibrium_dy,
                        "description": (
                            "||J_eq - J_zero|| / ||J_zero|| over the non-speed entries, J_eq "
                            "at the policy's straight-road equilibrium dy_eq"
                        ),
                    },
                },
                "env": {
                    "delta_max": self.delta_max,
                    "dt": self.dt,
                    "d_s": self.d_s,
                    "d_t": self.d_t,
                },
                **({"extra": self.extra} if self.extra else {}),
            }
        )

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Linearization:
        """Inverse of :meth:`to_json` (a ``ValueError`` names a missing or bad key)."""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"not a linearization file: 'format' must be {FORMAT!r}")
        try:
            K = ct.ss(
                np.array(data["A"], dtype=float).reshape(len(data["states"]), -1),
                np.array(data["B"], dtype=float).reshape(len(data["states"]), -1),
                np.array(data["C"], dtype=float).reshape(1, -1),
                np.array(data["D"], dtype=float).reshape(1, -1),
                float(data["dt"]),
                inputs=data["inputs"],
                outputs=data["outputs"],
                states=data["states"],
                name="linearized_policy",
            )
            op, tr, jac, env = data["operating_point"], data["trim"], data["jacobian"], data["env"]
            chk = jac["check"]
            return cls(
                controller=K,
                v=float(op["v"]),
                obs_names=tuple(op["obs_names"]),
                obs_point=np.array(op["obs"], dtype=float),
                normalized_point=np.array(op["normalized_obs"], dtype=float),
                trim_action=float(tr["action"]),
                trim=float(tr["trim_rad"]),
                actor_output=float(tr["actor_output"]),
                jacobian=np.array(jac["d_action_d_obs"], dtype=float),
                gains={k: float(x) for k, x in jac["gains_rad_per_raw_unit"].items()},
                trim_state=np.array(tr["trim_state"], dtype=float),
                obs_clip_active=tuple(jac["obs_clip_active"]),
                action_clip_active=bool(jac["action_clip_active"]),
                jacobian_check=JacobianCheck(
                    steps=tuple(chk["steps"]),
                    max_abs_error=tuple(_num(x) for x in chk["max_abs_error"]),
                    rel_error=tuple(_num(x) for x in chk["rel_error"]),
                    best_rel_error=_num(chk["best_rel_error"]),
                    actor_copy_error=_num(chk["actor_copy_error"]),
                ),
                offset=TrimOffset(**{k: _num(x) for k, x in tr["offset"].items()}),
                scheduling_gain=float(jac["scheduling_gain_rad_per_mps"]),
                algo=str(data["algo"]),
                delta_max=float(env["delta_max"]),
                dt=float(env["dt"]),
                d_s=float(env["d_s"]),
                d_t=float(env["d_t"]),
                v_range=tuple(op["v_range_training"]),
                source=str(data.get("source", "")),
                extra=dict(data.get("extra", {})),
                at=str(data.get("at", "zero")),
                point_dy=_num(op.get("dy_CG_m", 0.0)),
                settle_time_s=_num(op.get("settle_time_s")),
                affine_trim=_num(tr.get("affine_trim_rad", tr["trim_rad"])),
                command_state=(
                    None
                    if jac.get("command_state") is None
                    else np.array(jac["command_state"], dtype=float)
                ),
                jacobian_difference=_num(
                    jac.get("difference_equilibrium_zero", {}).get("rel_norm")
                ),
                equilibrium_dy=_num(
                    jac.get("difference_equilibrium_zero", {}).get("equilibrium_dy_m")
                ),
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"corrupt linearization data: missing or bad key {exc}") from None

    def dumps(self) -> str:
        """:meth:`to_json` as a JSON string (strict JSON: no NaN/inf)."""
        return json.dumps(self.to_json(), indent=2, allow_nan=False)


_AT_TEXT = {
    "zero": "lane centre, straight road, zero history",
    "equilibrium": "the policy's settled closed-loop equilibrium on a straight road",
}


def _num(x):
    if x is None:
        return math.nan
    if isinstance(x, bool):
        return x
    return float(x)


# ---------------------------------------------------------------------------------------
# Plant, closed loop, offset
# ---------------------------------------------------------------------------------------


def run_scenario(policy):
    """The :class:`~lanekeep_env.scenarios.Scenario` the run was trained on."""
    from lanekeep_env.scenarios import get_scenario

    return get_scenario(policy.config.scenario, **policy.config.env)


def discrete_plant(
    v: float, mu: float, bandwidth_hz: float, dt: float, geometry: SensorGeometry
) -> ct.StateSpace:
    """The plant of :func:`lateral_plant_ss` ZOH-discretized at ``dt`` (as in the env)."""
    P = lateral_plant_ss(v, mu, None, geometry, ActuatorParams(bandwidth_hz))
    return ct.sample_system(P, dt, method="zoh", name="plant")


def closed_loop(controller: ct.StateSpace, plant: ct.StateSpace) -> ct.StateSpace:
    """Close ``delta = K y`` around the discrete plant: the loop-analysis core's closed loop
    (:func:`lanekeep_env.loop_analysis.build_closed_loop`), outputs ``dy_S`` and ``delta``.

    Parameters
    ----------
    controller : StateSpace
        Inputs among ``dy_S, dy_T, r, rho_ref`` (and optionally ``trim``), output ``delta``.
    plant : StateSpace
        :func:`discrete_plant` (inputs ``delta, rho_ref``), same dt.

    Returns
    -------
    StateSpace
        Inputs ``rho_ref`` [1/m] (and ``trim`` if the controller has it), outputs ``dy_S``
        [m] and ``delta`` [rad]; states: the plant's, then the controller's.
    """
    T = build_closed_loop(ct.ss(controller), plant).T
    return ct.ss(
        T.A,
        T.B,
        T.C[[0, 2]],
        T.D[[0, 2]],
        T.dt,
        inputs=list(T.input_labels),
        outputs=["dy_S", "delta"],
        name="closed_loop",
    )


def quiet_env(policy, n_steps: int, *, rate_limit: bool = False):
    """The run's env with sensor noise off, a 5 m lane margin and >= ``n_steps`` steps.

    Parameters
    ----------
    policy : DeployedPolicy
    n_steps : int
        Steps the episode must allow (> 0).
    rate_limit : bool
        Keep the steering-rate limit (default off: the env is then the linear plant).
    """
    from lanekeep_env.env import LaneKeepEnv

    if int(n_steps) < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps!r}")
    sc = run_scenario(policy)
    noise = {k: 0.0 for k in ("noise_dy_S", "noise_dy_T", "noise_r", "noise_v", "noise_rho_ref")}
    sc = sc.replace(
        **noise,
        lane_margin=5.0,
        episode_steps=max(int(n_steps) + 1, sc.episode_steps),
        **({} if rate_limit else {"delta_rate_max": math.inf}),
    )
    return LaneKeepEnv(scenario=sc)


@dataclass(frozen=True)
class Equilibrium:
    """Where the real policy settles on a straight road (:func:`settle`).

    Attributes
    ----------
    obs : ndarray
        The settled observation (env observation units, float32 values).
    dy_CG, dy_S : float
        Settled lateral displacements of the CG and at the front sensor [m].
    delta : float
        Settled steering command [rad] (~0: eq. 1).
    time_s : float
        Time until the settling window was complete [s].
    max_step_change : float
        ``max |o_k - o_{k-1}|`` over the settling window [observation units].
    """

    obs: np.ndarray
    dy_CG: float
    dy_S: float
    delta: float
    time_s: float
    max_step_change: float


def settle(
    policy,
    v: float,
    *,
    mu: float = 1.0,
    bandwidth_hz: float = ActuatorParams.bandwidth_hz,
    t_max: float = 120.0,
    tol: float = 1e-6,
    window: float = 1.0,
) -> Equilibrium:
    """Run the real policy on a straight road from the lane centre until it settles.

    Noise off, no curvature or adhesion steps, steering-rate limit off (:func:`quiet_env`),
    initial state zero. Settled: every observation entry changed by less than ``tol`` per
    step over the last ``window`` seconds.

    Parameters
    ----------
    policy : DeployedPolicy
    v : float
        Speed [m/s] (> 0).
    mu, bandwidth_hz : float
        Adhesion in (0, 1] and actuator bandwidth [Hz] (the equilibrium does not depend on
        them, the way there does).
    t_max : float
        Longest simulated time [s] (> 0).
    tol : float
        Per-step change that counts as settled [observation units] (> 0; the env's
        observations are float32, whose spacing near 2 is 2.4e-7, and a float32 policy
        keeps a settled loop moving at that level).
    window : float
        Length of the settled stretch [s] (> 0).

    Raises
    ------
    ValueError
        The policy does not settle within ``t_max`` (a limit cycle, a drift, an unstable
        loop) or leaves the 5 m margin; the message names ``at='equilibrium'``.
    """
    v = check_v(v)
    mu = check_mu(mu)
    bandwidth_hz = check_actuator_hz(bandwidth_hz, "bandwidth_hz")
    t_max = check_positive("t_max", t_max)
    tol = check_positive("tol", tol)
    window = check_positive("window", window)
    n = round(t_max / policy.dt)
    need = max(1, round(window / policy.dt))
    env = quiet_env(policy, n)
    opts = dict(
        v0=v,
        mu0=mu,
        bandwidth_hz=bandwidth_hz,
        dy0=0.0,
        accel=0.0,
        rho_events=(),
        mu_events=(),
    )
    obs, info = env.reset(seed=0, options=opts)
    prev = np.asarray(obs, dtype=np.float64)
    calm, worst = 0, 0.0
    try:
        for k in range(n):
            a = float(np.squeeze(policy.action(prev)))
            obs, _, terminated, _, info = env.step(np.array([a], dtype=np.float32))
            o = np.asarray(obs, dtype=np.float64)
            if terminated:
                raise ValueError(
                    f"at='equilibrium': the policy leaves the 5 m margin on a straight road at "
                    f"v = {v:g} m/s after {(k + 1) * policy.dt:.3g} s (no equilibrium)"
                )
            step = float(np.max(np.abs(o - prev)))
            if step < tol:
                calm, worst = calm + 1, max(worst, step)
            else:
                calm, worst = 0, 0.0
            prev = o
            if calm >= need:
                return Equilibrium(
                    obs=o,
                    dy_CG=float(info["dy_CG"]),
                    dy_S=float(info["dy_S"]),
                    delta=float(info["delta_cmd"]),
                    time_s=(k + 1) * policy.dt,
                    max_step_change=worst,
                )
    finally:
        env.close()
    raise ValueError(
        f"at='equilibrium': the policy does not settle on a straight road at v = {v:g} m/s "
        f"within t_max = {t_max:g} s (per-step changes below tol = {tol:g} obs units for "
        f"only {calm * policy.dt:.3g} of the required {window:g} s, last {step:.3g}: a limit "
        "cycle or a slow drift); linearize at='zero' instead"
    )


def equilibrium_observation(policy, v: float, dy: float) -> np.ndarray:
    """Observation of a straight-road steady state at displacement ``dy`` [m].

    Every displacement entry (``dy_S``, ``dy_T``, all lags) reads ``dy``; yaw rate,
    curvature and past commands zero; speed ``v`` (module docstring).
    """
    b = policy.builder
    o0 = operating_observation(policy, v)
    disp = np.array([nm.split("[")[0] in ("dy_S", "dy_T") for nm in b.names])
    return o0 + float(dy) * np.where(disp, 1.0 / b.scales, 0.0)


def jacobian_difference(policy, J: np.ndarray, J_ref: np.ndarray) -> float:
    """``||J - J_ref||_2 / ||J_ref||_2`` over the non-speed entries (inf if J_ref = 0 != J)."""
    keep = np.array([not nm.startswith("v[") for nm in policy.builder.names])
    d = float(np.linalg.norm((np.asarray(J) - np.asarray(J_ref))[keep]))
    n = float(np.linalg.norm(np.asarray(J_ref)[keep]))
    return d / n if n > 0 else (0.0 if d == 0 else math.inf)


def policy_equilibrium(policy, v: float, span: float = 2.0) -> float:
    """Displacement [m] at which the policy commands 0 on a straight road (see TrimOffset).

    All displacement entries (``dy_S``, ``dy_T``, every lag) equal ``dy``; yaw rate,
    curvature and past commands zero; speed ``v``. NaN if ``a(dy)`` has no sign change in
    ``[-span, span]`` or the policy reads no displacement.
    """
    from scipy.optimize import brentq

    b = policy.builder
    o0 = operating_observation(policy, v)
    disp = np.array([nm.split("[")[0] in ("dy_S", "dy_T") for nm in b.names])
    if not disp.any():
        return math.nan
    unit = np.where(disp, 1.0 / b.scales, 0.0)

    def a(dy: float) -> float:
        return float(np.squeeze(policy.action(o0 + dy * unit)))

    a0 = a(0.0)
    if a0 == 0.0:
        return 0.0
    grid = np.concatenate(
        [-np.geomspace(1e-4, span, 30)[::-1], [0.0], np.geomspace(1e-4, span, 30)]
    )
    vals = np.array([a(x) for x in grid])
    i0, best_i = 30, 0
    best = math.nan
    for i in range(len(grid) - 1):  # the sign change nearest to 0
        if vals[i] == 0.0 or vals[i] * vals[i + 1] < 0.0:
            root = grid[i] if vals[i] == 0.0 else brentq(a, grid[i], grid[i + 1], xtol=1e-9)
            if math.isnan(best) or abs(i + 0.5 - i0) < abs(best_i + 0.5 - i0):
                best, best_i = float(root), i
    return best


def trim_offset(
    lin: Linearization, mu: float = 1.0, bandwidth_hz: float = ActuatorParams.bandwidth_hz
) -> TrimOffset:
    """Steady ``dy_S`` [m] on a straight road caused by the trim (module docstring).

    Parameters
    ----------
    lin : Linearization
    mu : float
        Adhesion in (0, 1] of the plant (the offset does not depend on it if stable).
    bandwidth_hz : float
        Actuator -3 dB bandwidth [Hz] (eq. 8).
    """
    mu = check_mu(mu)
    bandwidth_hz = check_actuator_hz(bandwidth_hz, "bandwidth_hz")
    K = lin.controller
    eig = np.linalg.eigvals(K.A) if K.nstates else np.array([])
    integral = bool(np.any(np.abs(eig - 1.0) < _INTEGRATOR_TOL))
    labels = list(K.input_labels)
    disp = [labels.index(s) for s in ("dy_S", "dy_T") if s in labels]
    if integral:
        dc_disp = math.inf
        formula = 0.0
    else:
        dc_disp = sum(dc_gain(K, 0, j) for j in disp)
        # the trim's own DC gain through the command history (delta_0 without history)
        aff = lin.affine_controller()
        dc_trim = dc_gain(aff, 0, list(aff.input_labels).index("trim"))
        formula = -dc_trim / dc_disp if dc_disp != 0.0 else math.nan
        if lin.affine_trim == 0.0:
            formula = 0.0
    P = discrete_plant(lin.v, mu, bandwidth_hz, lin.dt, lin.geometry)
    cl = closed_loop(lin.affine_controller(), P)
    stable = is_stable(np.linalg.eigvals(cl.A), cl.dt)
    offset = dc_gain(cl, 0, list(cl.input_labels).index("trim")) if stable else math.nan
    return TrimOffset(
        offset_dy_S=offset,
        offset_formula=formula,
        integral_action=integral,
        stable=stable,
        dc_gain_displacement=dc_disp,
        mu=mu,
        bandwidth_hz=bandwidth_hz,
    )


# ---------------------------------------------------------------------------------------
# The linearization
# ---------------------------------------------------------------------------------------


def _fd_check(policy, o_star: np.ndarray, J: np.ndarray, steps, copy_err: float) -> JacobianCheck:
    """Central differences of ``policy.action`` (SB3 predict, float32) at ``o*``.

    Over the entries that enter the LTI form (the speed entries, a scheduling input, are
    left out: a run trained at one speed has a near-zero variance there, and any step
    crosses VecNormalize's clip).
    """
    keep = np.array([not nm.startswith("v[") for nm in policy.builder.names])
    steps = tuple(float(check_positive("fd step", h)) for h in steps)
    max_abs, rel = [], []
    nJ = float(np.linalg.norm(J[keep]))
    for h in steps:
        fd = np.empty_like(J)
        for i in np.flatnonzero(keep):
            e = np.zeros_like(o_star)
            e[i] = h
            ap = float(np.squeeze(policy.action(o_star + e)))
            am = float(np.squeeze(policy.action(o_star - e)))
            fd[i] = (ap - am) / (2 * h)
        err = (fd - J)[keep]
        max_abs.append(float(np.max(np.abs(err))))
        ne = float(np.linalg.norm(err))
        rel.append(ne / nJ if nJ > 0 else (0.0 if ne == 0 else math.inf))
    return JacobianCheck(steps, tuple(max_abs), tuple(rel), min(rel), copy_err)


@one_blas_thread
def linearize(
    policy,
    v: float,
    *,
    at: str = "zero",
    mu: float = 1.0,
    bandwidth_hz: float = ActuatorParams.bandwidth_hz,
    fd_steps: tuple[float, ...] = FD_STEPS,
    source: str = "",
) -> Linearization:
    """Linearize a deployed policy at speed ``v`` at the operating point ``at``.

    Parameters
    ----------
    policy : DeployedPolicy
        From :func:`agents.policy.load_deployed` (or built directly).
    v : float
        Speed of the operating point [m/s] (> 0).
    at : {"zero", "equilibrium"}
        ``"zero"``: the lane centre with zero history; ``"equilibrium"``: where the real
        policy settles on a straight road (:func:`settle`; module docstring).
    mu, bandwidth_hz : float
        Plant (adhesion in (0, 1], actuator bandwidth [Hz]) for the trim offset and the
        settling run; no policy observes mu, so the controller does not depend on them.
    fd_steps : tuple of float
        Finite-difference step sizes [observation units] of the Jacobian check.
    source : str
        Label stored in the result (e.g. the run directory).

    Returns
    -------
    Linearization

    Raises
    ------
    ValueError
        Bad ``v``, ``at``, ``mu``, ``bandwidth_hz`` or ``fd_steps``; for
        ``at="equilibrium"`` also if the policy does not settle.
    """
    import torch

    v = check_v(v)
    if at not in AT:
        raise ValueError(f"at must be one of {', '.join(AT)}, got {at!r}")
    mu = check_mu(mu)
    bandwidth_hz = check_actuator_hz(bandwidth_hz, "bandwidth_hz")
    if not fd_steps:
        raise ValueError("fd_steps must hold at least one step size")
    b = policy.builder
    sc = run_scenario(policy)
    o_zero = operating_observation(policy, v)
    eq = None
    if at == "equilibrium":
        eq = settle(policy, v, mu=mu, bandwidth_hz=bandwidth_hz)
        o_star = eq.obs
    else:
        o_star = o_zero
    std = np.sqrt(policy.obs_var + policy.epsilon)
    n_raw = (o_star - policy.obs_mean) / std
    clipped = tuple(nm for nm, x in zip(b.names, n_raw, strict=True) if abs(x) >= policy.clip_obs)

    with torch.no_grad():
        fn, kind = actor_function(policy)
        n_c = np.clip(n_raw, -policy.clip_obs, policy.clip_obs)
        actor_out = float(fn(torch.as_tensor(n_c[None]))[0])
    copy_err = _check_actor(policy, fn, n_c)
    a_arr, J_arr = jacobian(policy, o_star)
    a_star, J = float(a_arr[0]), J_arr[0]
    sat = kind == "clip" and abs(actor_out) > 1.0
    trim = policy.delta_max * a_star
    # the affine law's command at the zero-history lane centre (the LTI form's origin)
    affine_trim = policy.delta_max * (a_star + float(J @ (o_zero - o_star)))

    # delta_k - delta* = K (o_k - o*), o_k - bias = C_o xi + D_oy y  (linear_map)
    M = b.linear_map()
    S = len(b.signals)
    K = policy.delta_max * J.reshape(1, -1)
    if np.any(M.D[:, S] != 0.0):
        raise RuntimeError("observation depends on the current command: algebraic loop")
    Bd = M.B[:, [S]]
    A = M.A + Bd @ K @ M.C
    B = M.B[:, :S] + Bd @ K @ M.D[:, :S]
    C = K @ M.C
    D = K @ M.D[:, :S]
    keep = [j for j, s in enumerate(b.signals) if s != "v"]
    inputs = [b.signals[j] for j in keep]
    ctrl = ct.ss(
        A,
        B[:, keep],
        C,
        D[:, keep],
        policy.dt,
        inputs=inputs,
        outputs=["delta"],
        states=list(M.state_labels),
        name="linearized_policy",
    )

    gains = {nm: float(policy.delta_max * J[i] / b.scales[i]) for i, nm in enumerate(b.names)}
    sched = sum(g for nm, g in gains.items() if nm.startswith("v["))
    check = _fd_check(policy, o_star, J, fd_steps, copy_err)
    # the other operating point, for the Jacobian difference
    dy_root = policy_equilibrium(policy, v)
    if eq is not None:
        J_zero, dy_eq, J_eq = jacobian(policy, o_zero)[1][0], eq.dy_S, J
    else:
        J_zero, dy_eq = J, dy_root
        J_eq = (
            jacobian(policy, equilibrium_observation(policy, v, dy_root))[1][0]
            if math.isfinite(dy_root)
            else None
        )
    jdiff = math.nan if J_eq is None else jacobian_difference(policy, J_eq, J_zero)
    lin = Linearization(
        controller=ctrl,
        v=v,
        obs_names=tuple(b.names),
        obs_point=o_star,
        normalized_point=n_raw,
        trim_action=a_star,
        trim=trim,
        actor_output=actor_out,
        jacobian=J,
        gains=gains,
        trim_state=(Bd[:, 0] * affine_trim),
        obs_clip_active=clipped,
        action_clip_active=bool(sat),
        jacobian_check=check,
        offset=TrimOffset(math.nan, math.nan, False, False, math.nan, mu, bandwidth_hz),
        scheduling_gain=float(sched),
        algo=policy.config.algo,
        delta_max=float(policy.delta_max),
        dt=float(policy.dt),
        d_s=float(sc.d_s),
        d_t=float(sc.d_t),
        v_range=tuple(float(x) for x in sc.v_range),
        source=source,
        at=at,
        point_dy=0.0 if eq is None else eq.dy_CG,
        settle_time_s=math.nan if eq is None else eq.time_s,
        affine_trim=affine_trim,
        command_state=Bd[:, 0].copy(),
        jacobian_difference=jdiff,
        equilibrium_dy=dy_eq,
    )
    off = trim_offset(lin, mu, bandwidth_hz)
    lin.offset = dataclasses.replace(off, offset_policy=dy_root)
    return lin

"""How far the linearization of a learned policy can be trusted, and why not.

A closed-loop difference between a policy and its linearization has two sources: the
controller's own nonlinearity, and the loop, which amplifies any small controller difference
(strongly if lightly damped). The study measures them apart. All at the operating point of
the linearization (:func:`agents.linearize.linearize`, ``at="zero"`` or
``"equilibrium"``); every episode starts there (``dy0 = lin.point_dy``).

Step comparison (closed loop)
    The real policy in closed loop with the env (noise off, fixed v, mu and actuator, one
    curvature step of amplitude ``f * 0.2 g / v^2`` (eq. 10) at ``step_time``; the
    steering-rate limit off unless asked for) against the linear closed loop of its LTI form
    with the same plant (:func:`agents.linearize.discrete_plant`, ``ct.forced_response``).
    The policy's response at amplitude 0 (the trim's own transient; constant at an
    equilibrium) is subtracted, so both are responses to the curvature step. The deviation
    of a signal is ``max_k |s_policy - s_linear| / max_k |s_linear|`` for ``dy_S`` and
    ``delta``; the step's deviation is the larger of the two. The *parting amplitude* is the
    smallest fraction ``f`` at which the deviation exceeds the threshold (10 %), found by
    bisection in ``log f`` between grid points.
Open-loop (controller) fidelity
    The same episodes, the loop cut: the policy and its linear law are fed the same recorded
    observations ``o_k^f`` of the policy's own closed-loop episode at amplitude ``f``. With
    ``delta_pol,k^f`` the policy's commands (what it steered) and ``delta_lin,k^f =
    delta* + K (o_k^f - o*)`` (``K = delta_max J``, ``delta*`` the trim at ``o*``) the
    linear law's,

    .. math::
        e_{ol}(f) = \\frac{\\max_k |(\\delta^f_{pol,k} - \\delta^0_{pol,k})
                    - (\\delta^f_{lin,k} - \\delta^0_{lin,k})|}
                   {\\max_k |\\delta^f_{lin,k} - \\delta^0_{lin,k}|}

    with the amplitude-0 episode's values subtracted as in the closed-loop comparison. When
    that episode stays at ``o*`` (no trim, or ``at="equilibrium"``) it is ``max_k
    |delta_pol - delta_lin| / max_k |delta_lin - delta*|``. It is the controller's own
    nonlinearity along the trajectory it actually flies, free of loop amplification: the
    error does not feed back (past commands in the observation are the recorded ones); 0:
    the policy is its linearization there. The *open-loop parting amplitude* is the
    smallest ``f`` with ``e_ol > threshold``, searched like the closed-loop one.
Loop amplification
    ``L`` the SISO loop broken at the steering command
    (:func:`lanekeep_env.loop_analysis.build_closed_loop`, the loop of the audit and its
    margins), ``S = 1/(1+L)``, ``T = L/(1+L)``; ``max|S|`` and
    ``max|T|`` over ``0 < omega < pi/dt`` (the audit's grid, refined at the peak). A
    relative change ``eps`` of the policy's law (``delta_pol = (1 + eps) delta_lin``: an
    open-loop error of ``eps``) adds the error ``e = eps delta`` to the command, which
    enters the plant and the command history (state input ``B_{o delta}``). To first order
    the closed-loop state changes by ``eps x'`` with ``x'_{k+1} = A_cl x'_k + B_e delta_k``,
    ``B_e = [B_delta; B_{o delta}]``, so

    .. math::
        \\frac{\\partial H}{\\partial \\epsilon} = G_e \\, \\frac{\\delta}{\\rho_{ref}}, \\qquad
        G_e = C_{dy_S} (zI - A_{cl})^{-1} B_e,

    for the curvature response ``H = dy_S / rho_ref`` [m per 1/m] (``delta / rho_ref`` the
    closed loop's steering response [rad per 1/m]); ``d delta/d eps = delta + C_delta x'``.
    Without command history (``B_{o delta} = 0``, or a relative change of the LTI transfer
    function ``K(z)`` itself) ``G_e = P_{S delta} S`` and this is ``dH/d eps = S (H -
    P_{S rho})``, ``P_{S rho}`` the car's own (unsteered) curvature response; for a
    controller reading ``dy_S`` alone without curvature feedforward ``H = S P_{S rho}`` and
    it is ``dH/H = -T d eps``: the classical ``-T dK/K``, whose size ``max|T|`` is the
    amplification of that case. In general (``dy_T``, ``r``, feedforward) it is not ``T``,
    so the number used is computed from the formula above: ``X`` =
    :attr:`LoopAmplification.step_change`, the relative change of the curvature-step
    response, ``max_k |d s_k / d eps| / max_k |s_k|`` for ``s = dy_S`` and ``delta``, the
    larger (the normalization of the closed-loop deviation, same step and window), and
    ``H_change = max_omega |dH/d eps| / max_omega |H|`` (both dimensionless). The sentence:
    "a 1 % change of the controller changes this loop's response by about X %". ``X`` can
    exceed ``max|S|``: where the steering nearly cancels the curve, ``H`` is a small
    difference of large terms. It is measured over the comparison's window: a loop whose
    ringing outlasts it has a larger ``H_change`` (the steady sinusoidal measure).
Case (:func:`classify_validity`)
    (c) *trustworthy*: the linear loop is stable and the closed loop does not part up to the
    largest amplitude; (a) *nonlinear*: it parts, and the open-loop fidelity at the
    parting amplitude exceeds the threshold (the controller itself is not its
    linearization there); (b) *fragile*: it parts, the controller is within the threshold
    open-loop but the loop amplifies (``X >=`` :data:`AMPLIFICATION_THRESHOLD` = 2, a
    controller error at least doubled) or the linear loop is unstable: the deviation is
    the loop's amplification of a small difference, and the linear margins are poor and
    real. A closed loop that parts with a controller within the threshold and ``X < 2``
    counts as (a): the deviation is the controller's own error, at most mildly amplified.
Jacobian spread
    Observations drawn uniformly from the ball of radius ``radius`` around ``o*`` (env
    observation units: radius 1 is 0.15 m of displacement, 0.2 rad/s of yaw rate, ...; the
    speed entries are held at v); reported: ``max ||J - J*|| / ||J*||``, the largest
    ``||J||`` (a sampled estimate of the local Lipschitz constant of the action, 1 per
    observation unit), the largest ``||J - J*|| / ||o - o*||`` (of the Jacobian), and
    ``lipschitz_bound``, the product of the layers' spectral norms times the largest
    VecNormalize gain (a global upper bound, activations 1-Lipschitz).

:class:`AffinePolicy` runs the affine law ``a* + J (o - o*)`` of a linearization in the
env. The tests verify the pipeline on policies with known weights (``tests/known_policies.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import control as ct
import numpy as np

from lanekeep_env.loop_analysis import AnalysisSettings, build_closed_loop, freqresp, is_stable
from lanekeep_env.params import ActuatorParams, check_actuator_hz, check_mu, check_positive, check_v
from lanekeep_env.requirements import REQUIREMENTS

from .linearize import (
    Linearization,
    _jsonify,
    closed_loop,
    discrete_plant,
    jacobian,
    quiet_env,
)

__all__ = [
    "AMPLIFICATION_THRESHOLD",
    "CASES",
    "FIDELITY_THRESHOLD",
    "FRACTIONS",
    "AffinePolicy",
    "G",
    "JacobianSpread",
    "LoopAmplification",
    "StepComparison",
    "ValidityStudy",
    "amplification_sentence",
    "classify_validity",
    "compare_step",
    "jacobian_spread",
    "linear_loop",
    "linear_step_response",
    "lipschitz_bound",
    "loop_amplification",
    "open_loop_deviation",
    "policy_step_response",
    "validity_study",
]

#: Gravity [m/s^2] of the nominal step 0.2 g / v^2 (eq. 10), ``REQUIREMENTS.g``.
G = REQUIREMENTS.g
#: Default step amplitudes, fractions of the nominal step.
FRACTIONS: tuple[float, ...] = (0.01, 0.1, 1.0, 2.0)
#: Open-loop deviation above which the controller is not its linearization (10 %, the
#: closed loop's parting threshold).
FIDELITY_THRESHOLD = 0.1
#: Loop amplification X (relative change of the step response per relative change of the
#: controller) from which the loop is fragile: a controller difference at least doubled.
AMPLIFICATION_THRESHOLD = 2.0
#: The cases of :func:`classify_validity`: (a), (b), (c) of the module docstring.
CASES: tuple[str, ...] = ("nonlinear", "fragile", "trustworthy")


def _nominal_rho(v: float) -> float:
    return REQUIREMENTS.rho_ref_max(v)


# ---------------------------------------------------------------------------------------
# Simulations
# ---------------------------------------------------------------------------------------


def policy_step_response(
    policy,
    amplitude: float,
    v: float,
    *,
    mu: float = 1.0,
    bandwidth_hz: float = ActuatorParams.bandwidth_hz,
    step_time: float = 0.2,
    duration: float = 6.0,
    rate_limit: bool = False,
    dy0: float = 0.0,
) -> dict[str, Any]:
    """The real policy in the env: curvature step ``amplitude`` [1/m] at ``step_time`` [s].

    Parameters
    ----------
    policy : DeployedPolicy
        Or anything with ``action(obs)``, ``dt`` and ``config`` (:class:`AffinePolicy`).
    amplitude : float
        Curvature step [1/m].
    v : float
        Speed [m/s].
    mu, bandwidth_hz : float
        Adhesion in (0, 1] and actuator bandwidth [Hz].
    step_time, duration : float
        Time of the step and simulated duration [s].
    rate_limit : bool
        Keep the env's steering-rate limit.
    dy0 : float
        Initial lateral displacement of the CG [m] (all else zero: a straight-road steady
        state if it is the policy's equilibrium).

    Returns
    -------
    dict
        ``t`` [s], ``dy_S`` [m] (true), ``delta`` [rad] (commanded) per sample, ``obs``
        (n, dim) the observation the policy acted on at each sample (NaN after a
        termination), and flags ``angle_limit_active`` (|action| reached 1),
        ``rate_limit_active``, ``terminated``.
    """
    n = round(duration / policy.dt)
    k0 = round(step_time / policy.dt)
    if k0 < 1 or k0 >= n:
        raise ValueError(f"step_time must lie in [dt, duration), got {step_time}")
    env = quiet_env(policy, n, rate_limit=rate_limit)
    events = ((k0, float(amplitude)),) if amplitude != 0.0 else ()
    opts = dict(
        v0=float(v),
        mu0=float(mu),
        bandwidth_hz=float(bandwidth_hz),
        dy0=float(dy0),
        accel=0.0,
        rho_events=events,
        mu_events=(),
    )
    obs, info = env.reset(seed=0, options=opts)
    dy = np.full(n, np.nan)
    de = np.full(n, np.nan)
    ob = np.full((n, np.size(obs)), np.nan)
    angle = rate = term = False
    for k in range(n):
        dy[k] = info["dy_S"]
        ob[k] = obs
        a = float(np.squeeze(policy.action(obs)))
        angle |= abs(a) >= 1.0
        obs, _, terminated, _, info = env.step(np.array([a], dtype=np.float32))
        de[k] = info["delta_cmd"]
        rate |= info["delta"] != info["delta_cmd"]
        if terminated:
            term = True
            break
    env.close()
    return {
        "t": np.arange(n) * policy.dt,
        "dy_S": dy,
        "delta": de,
        "obs": ob,
        "angle_limit_active": bool(angle),
        "rate_limit_active": bool(rate),
        "terminated": term,
    }


def linear_step_response(
    lin: Linearization,
    amplitude: float,
    *,
    mu: float = 1.0,
    bandwidth_hz: float = ActuatorParams.bandwidth_hz,
    step_time: float = 0.2,
    duration: float = 6.0,
    trim: bool = False,
) -> dict[str, np.ndarray]:
    """The linear closed loop (``ct.forced_response``), same step and plant as the env.

    With ``trim=True`` the affine controller (trim included) is used.
    """
    n = round(duration / lin.dt)
    k0 = round(step_time / lin.dt)
    P = discrete_plant(lin.v, mu, bandwidth_hz, lin.dt, lin.geometry)
    K = lin.affine_controller() if trim else lin.controller
    cl = closed_loop(K, P)
    t = np.arange(n) * lin.dt
    U = np.zeros((cl.ninputs, n))
    U[0, k0:] = amplitude
    if trim:
        U[1, :] = 1.0
    r = ct.forced_response(cl, T=t, U=U)
    y = np.atleast_2d(r.outputs)
    return {"t": t, "dy_S": y[0], "delta": y[1]}


@dataclass(frozen=True)
class StepComparison:
    """Policy against linear closed loop for one curvature step (module docstring).

    Attributes
    ----------
    fraction : float
        Amplitude as a fraction of the nominal step 0.2 g / v^2.
    amplitude : float
        Curvature step [1/m].
    deviation_dy_S, deviation_delta, deviation : float
        Normalized deviations (inf if the env episode terminated).
    peak_dy_S_policy, peak_dy_S_linear : float
        ``max |dy_S|`` of the incremental responses [m].
    angle_limit_active, rate_limit_active, terminated : bool
        Whether the steering limits acted / the car left the 5 m margin.
    open_loop_deviation : float
        Open-loop (controller) fidelity ``e_ol`` on the episode's observations (module
        docstring; over the samples recorded before a termination).
    """

    fraction: float
    amplitude: float
    deviation_dy_S: float
    deviation_delta: float
    deviation: float
    peak_dy_S_policy: float
    peak_dy_S_linear: float
    angle_limit_active: bool
    rate_limit_active: bool
    terminated: bool
    open_loop_deviation: float = math.nan


def _dev(a: np.ndarray, b: np.ndarray) -> float:
    den = float(np.max(np.abs(b)))
    num = float(np.max(np.abs(a - b)))
    return num / den if den > 0 else (0.0 if num == 0 else math.inf)


def open_loop_deviation(
    lin: Linearization,
    obs: np.ndarray,
    delta: np.ndarray,
    base_obs: np.ndarray | None = None,
    base_delta: np.ndarray | None = None,
) -> float:
    """Open-loop (controller) fidelity ``e_ol`` of recorded observations (module docstring).

    Parameters
    ----------
    lin : Linearization
        The linear law ``delta* + delta_max J (o - o*)``.
    obs : ndarray (n, dim)
        Observations the policy acted on (env observation units).
    delta : ndarray (n,)
        The policy's commands for them [rad].
    base_obs, base_delta : ndarray, optional
        The same for the amplitude-0 episode (subtracted from both laws); without them the
        reference is ``o*`` and ``delta*``.

    Returns
    -------
    float
        ``max_k |increment of delta_pol - increment of delta_lin| / max_k |increment of
        delta_lin|`` over the rows where all inputs are finite (inf if the linear increment
        is 0 and the policy's is not, 0 if both are).
    """
    o = np.atleast_2d(np.asarray(obs, dtype=np.float64))
    d = np.asarray(delta, dtype=np.float64).reshape(-1)
    if o.shape != (d.size, lin.jacobian.size):
        raise ValueError(
            f"obs must have shape (len(delta), {lin.jacobian.size}), got {o.shape} for "
            f"{d.size} commands"
        )
    lin_inc = lin.delta_max * ((o - lin.obs_point) @ lin.jacobian)  # delta_lin - delta*
    pol_inc = d - lin.trim
    if (base_obs is None) != (base_delta is None):
        raise ValueError("base_obs and base_delta must be given together")
    if base_obs is not None:
        bo = np.atleast_2d(np.asarray(base_obs, dtype=np.float64))
        bd = np.asarray(base_delta, dtype=np.float64).reshape(-1)
        if bo.shape != o.shape or bd.shape != d.shape:
            raise ValueError("base_obs and base_delta must have the shapes of obs and delta")
        lin_inc = lin_inc - lin.delta_max * ((bo - lin.obs_point) @ lin.jacobian)
        pol_inc = pol_inc - (bd - lin.trim)
    ok = np.isfinite(lin_inc) & np.isfinite(pol_inc)
    if not ok.any():
        return math.nan
    return _dev(pol_inc[ok], lin_inc[ok])


def compare_step(
    policy,
    lin: Linearization,
    fraction: float,
    *,
    mu: float = 1.0,
    bandwidth_hz: float = ActuatorParams.bandwidth_hz,
    step_time: float = 0.2,
    duration: float = 6.0,
    rate_limit: bool = False,
    baseline: dict[str, Any] | None = None,
) -> StepComparison:
    """Compare the policy and its linearization for a step of ``fraction`` x nominal.

    Closed loop (deviations) and open loop (:func:`open_loop_deviation` on the policy's
    observations); the episodes start at the operating point (``dy0 = lin.point_dy``).
    ``baseline`` is the amplitude-0 :func:`policy_step_response` (computed if None).
    """
    kw = dict(mu=mu, bandwidth_hz=bandwidth_hz, step_time=step_time, duration=duration)
    amp = float(fraction) * _nominal_rho(lin.v)
    dy0 = lin.point_dy
    if baseline is None:
        baseline = policy_step_response(policy, 0.0, lin.v, rate_limit=rate_limit, dy0=dy0, **kw)
    pol = policy_step_response(policy, amp, lin.v, rate_limit=rate_limit, dy0=dy0, **kw)
    e_ol = open_loop_deviation(lin, pol["obs"], pol["delta"], baseline["obs"], baseline["delta"])
    li = linear_step_response(lin, amp, **kw)
    if pol["terminated"] or baseline["terminated"]:
        ddy = dde = math.inf
        peak_p = math.inf
    else:
        dy_p = pol["dy_S"] - baseline["dy_S"]
        de_p = pol["delta"] - baseline["delta"]
        ddy, dde = _dev(dy_p, li["dy_S"]), _dev(de_p, li["delta"])
        peak_p = float(np.max(np.abs(dy_p)))
    return StepComparison(
        fraction=float(fraction),
        amplitude=amp,
        deviation_dy_S=ddy,
        deviation_delta=dde,
        deviation=max(ddy, dde),
        peak_dy_S_policy=peak_p,
        peak_dy_S_linear=float(np.max(np.abs(li["dy_S"]))),
        angle_limit_active=pol["angle_limit_active"],
        rate_limit_active=pol["rate_limit_active"],
        terminated=pol["terminated"] or baseline["terminated"],
        open_loop_deviation=e_ol,
    )


# ---------------------------------------------------------------------------------------
# Loop amplification
# ---------------------------------------------------------------------------------------


def linear_loop(lin: Linearization, mu: float = 1.0, bandwidth_hz: float = 10.0):
    """The audit's loop of ``lin.controller`` at ``(lin.v, mu, bandwidth_hz)``.

    :func:`lanekeep_env.loop_analysis.build_closed_loop` around
    :func:`agents.linearize.discrete_plant` (ZOH at ``lin.dt``, the run's sensor geometry),
    as :func:`lanekeep_env.loop_analysis.closed_loop_at` builds it for a learned
    controller. Returns a :class:`lanekeep_env.loop_analysis.ClosedLoop`.
    """
    mu = check_mu(mu)
    bandwidth_hz = check_actuator_hz(bandwidth_hz, "bandwidth_hz")
    return build_closed_loop(
        lin.controller, discrete_plant(lin.v, mu, bandwidth_hz, lin.dt, lin.geometry)
    )


def _fresp(A, B, C, D, dt: float, omega: np.ndarray) -> np.ndarray:
    """SISO ``C (zI - A)^-1 B + D`` at ``z = exp(j omega dt)`` (``s = j omega`` if dt = 0):
    the core's :func:`~lanekeep_env.loop_analysis.freqresp`."""
    n = A.shape[0]
    sys = ct.ss(A, np.reshape(B, (n, 1)), np.reshape(C, (1, n)), np.reshape(D, (1, 1)), dt)
    return freqresp(sys, np.atleast_1d(np.asarray(omega, dtype=float)))[:, 0, 0]


def _peak(f, omega: np.ndarray) -> tuple[float, float]:
    """Peak of ``|f(omega)|`` on the grid, refined between the neighbours of its maximum."""
    from scipy.optimize import minimize_scalar

    mag = np.abs(f(omega))
    i = int(np.argmax(mag))
    best, w = float(mag[i]), float(omega[i])
    lo, hi = np.log10(omega[max(i - 1, 0)]), np.log10(omega[min(i + 1, len(omega) - 1)])
    if hi > lo:
        r = minimize_scalar(
            lambda x: -float(np.abs(f(np.array([10.0**x])))[0]),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-8},
        )
        if -r.fun > best:
            best, w = float(-r.fun), float(10.0**r.x)
    return best, w


@dataclass(frozen=True)
class LoopAmplification:
    """How much the linear loop amplifies a controller difference (module docstring).

    Attributes
    ----------
    stable : bool
        The linear closed loop is stable (else the amplification is unbounded: inf).
    max_S, max_T : float
        Peaks of ``|S|`` and ``|T|`` over ``0 < omega < pi/dt`` (``S = 1/(1+L)``,
        ``T = L/(1+L)``, ``L`` broken at the steering command).
    omega_S, omega_T : float
        Where they peak [rad/s].
    step_change : float
        ``X``: relative change of the curvature-step response per relative change of the
        controller, the larger of ``step_change_dy_S`` and ``step_change_delta``
        (``max_k |d s_k/d eps| / max_k |s_k|``); "a 1 % change of the controller changes
        this loop's response by about X %".
    step_change_dy_S, step_change_delta : float
        The same for ``dy_S`` and ``delta`` alone.
    H_change : float
        ``max_omega |dH/d eps| / max_omega |H|``, the frequency-domain counterpart.
    command_history : bool
        The perturbation enters the controller's command history too (a relative change
        of the policy's law); False: a relative change of the transfer function ``K(z)``.
    step_time_s, duration_s : float
        The step and window of ``step_change`` [s].
    """

    stable: bool
    max_S: float
    omega_S: float
    max_T: float
    omega_T: float
    step_change: float
    step_change_dy_S: float
    step_change_delta: float
    H_change: float
    command_history: bool
    step_time_s: float
    duration_s: float


def _sensitivity_input(cl, command_state: np.ndarray | None) -> np.ndarray:
    """``B_e``: where an additive error of the controller's command enters the closed loop."""
    B_e = np.array(cl.L.B, dtype=float).reshape(-1).copy()  # [B_delta; 0]
    if command_state is not None:
        cs = np.asarray(command_state, dtype=float).reshape(-1)
        n = B_e.size
        if cs.size > n:
            raise ValueError(f"command_state has {cs.size} entries but the loop has {n} states")
        B_e[n - cs.size :] += cs  # the controller's states come after the plant's
    return B_e


def loop_amplification(
    cl,
    *,
    command_state: np.ndarray | None = None,
    step_time: float = 0.2,
    duration: float = 6.0,
    omega: np.ndarray | None = None,
) -> LoopAmplification:
    """Peak sensitivities and the amplification ``X`` of a controller change.

    Parameters
    ----------
    cl : lanekeep_env.loop_analysis.ClosedLoop
        The loop (:func:`linear_loop`, :func:`lanekeep_env.loop_analysis.closed_loop_at`),
        discrete or continuous.
    command_state : ndarray, optional
        ``B_{o delta}`` of the controller (:attr:`Linearization.command_state`): the
        perturbed quantity is the policy's law, whose output also enters its command
        history. None: the transfer function ``K(z)`` is scaled.
    step_time, duration : float
        Unit curvature step at ``step_time`` [s], window ``duration`` [s] (as in the
        closed-loop comparison).
    omega : ndarray, optional
        Frequency grid [rad/s] (default the audit's, up to Nyquist for a discrete loop).

    Returns
    -------
    LoopAmplification
    """
    step_time = check_positive("step_time", step_time)
    duration = check_positive("duration", duration)
    if step_time >= duration:
        raise ValueError(f"step_time must lie in (0, duration), got {step_time}")
    dt = float(cl.dt or 0.0)
    w = AnalysisSettings().omega(dt) if omega is None else np.asarray(omega, dtype=float)
    if w.ndim != 1 or w.size == 0 or np.any(~np.isfinite(w)) or np.any(w <= 0):
        raise ValueError("omega must be a non-empty 1-D grid of frequencies > 0 [rad/s]")
    L = cl.L
    T = cl.T
    A, Bc = T.A, T.B[:, 0]
    out = list(T.output_labels)
    iy, idl = out.index("dy_S"), out.index("delta")
    Cy, Cd = T.C[iy], T.C[idl]
    Dy, Dd = T.D[iy, 0], T.D[idl, 0]
    B_e = _sensitivity_input(cl, command_state)

    def Lf(x):
        return _fresp(L.A, L.B, L.C, L.D, dt, x)

    max_S, w_S = _peak(lambda x: 1.0 / (1.0 + Lf(x)), w)
    max_T, w_T = _peak(lambda x: Lf(x) / (1.0 + Lf(x)), w)
    poles = np.linalg.eigvals(A) if A.size else np.zeros(0)
    stable = is_stable(poles, dt)
    if not stable:
        inf = math.inf
        return LoopAmplification(
            False,
            max_S,
            w_S,
            max_T,
            w_T,
            inf,
            inf,
            inf,
            inf,
            command_state is not None,
            step_time,
            duration,
        )
    H = _fresp(A, Bc, Cy, np.array([Dy]), dt, w)
    dH = _fresp(A, B_e, Cy, np.zeros(1), dt, w) * _fresp(A, Bc, Cd, np.array([Dd]), dt, w)
    H_change = float(np.max(np.abs(dH)) / np.max(np.abs(H)))
    # time domain: [x; x'] with x'_{k+1} = A x'_k + B_e delta_k
    n = A.shape[0]
    Aa = np.block([[A, np.zeros((n, n))], [np.outer(B_e, Cd), A]])
    Ba = np.concatenate([Bc, B_e * Dd]).reshape(-1, 1)
    Ca = np.vstack(
        [
            np.concatenate([Cy, np.zeros(n)]),
            np.concatenate([Cd, np.zeros(n)]),
            np.concatenate([np.zeros(n), Cy]),
            np.concatenate([Cd, Cd]),  # d delta / d eps = delta + C_delta x'
        ]
    )
    Da = np.array([[Dy], [Dd], [0.0], [Dd]])
    if dt:
        t = np.arange(round(duration / dt)) * dt
        u = (np.arange(t.size) >= round(step_time / dt)).astype(float)
    else:
        t = np.linspace(0.0, duration, 3001)
        u = (t >= step_time).astype(float)
    r = ct.forced_response(ct.ss(Aa, Ba, Ca, Da, dt), T=t, U=u)
    y = np.atleast_2d(r.outputs)
    ch_dy = float(np.max(np.abs(y[2])) / np.max(np.abs(y[0])))
    ch_de = float(np.max(np.abs(y[3])) / np.max(np.abs(y[1])))
    return LoopAmplification(
        stable=True,
        max_S=max_S,
        omega_S=w_S,
        max_T=max_T,
        omega_T=w_T,
        step_change=max(ch_dy, ch_de),
        step_change_dy_S=ch_dy,
        step_change_delta=ch_de,
        H_change=H_change,
        command_history=command_state is not None,
        step_time_s=step_time,
        duration_s=duration,
    )


def amplification_sentence(amp: LoopAmplification) -> str:
    """The sentence "a 1 % change of the controller changes this loop's response by about X %"."""
    sens = f"max|S| = {amp.max_S:.3g}, max|T| = {amp.max_T:.3g}"
    if not amp.stable:
        return (
            "the linear loop is unstable, so it amplifies any controller change without "
            f"bound ({sens})"
        )
    return (
        f"a 1 % change of the controller changes this loop's response by about "
        f"{amp.step_change:.2g} % ({sens}; |H(jω)|: {amp.H_change:.2g} %)"
    )


def classify_validity(
    parting_fraction: float,
    open_loop_at_parting: float,
    amplification: float,
    *,
    linear_stable: bool = True,
    fidelity_threshold: float = FIDELITY_THRESHOLD,
    amplification_threshold: float = AMPLIFICATION_THRESHOLD,
) -> str:
    """Which effect makes the linear closed loop differ from the policy's (one of :data:`CASES`).

    Parameters
    ----------
    parting_fraction : float
        Closed-loop parting amplitude, fraction of the nominal step (>= 0; inf: the closed
        loops do not part up to the largest amplitude tried).
    open_loop_at_parting : float
        Open-loop fidelity ``e_ol`` at that amplitude (>= 0; NaN allowed only if
        ``parting_fraction`` is inf).
    amplification : float
        ``X`` = :attr:`LoopAmplification.step_change` (>= 0; inf for an unstable loop).
    linear_stable : bool
        The linear closed loop is stable.
    fidelity_threshold : float
        ``e_ol`` above which the controller is not its linearization (default 0.1).
    amplification_threshold : float
        ``X`` from which the loop is fragile (default 2: a controller difference doubled).

    Returns
    -------
    str
        ``"trustworthy"`` (c): stable and not parted; ``"nonlinear"`` (a): parted with
        ``e_ol > fidelity_threshold``, or parted with ``e_ol`` within it but ``X <
        amplification_threshold`` (the deviation is the controller's own error, at most
        mildly amplified); ``"fragile"`` (b): parted with ``e_ol <= fidelity_threshold`` and
        ``X >= amplification_threshold`` or an unstable linear loop (also: unstable and not
        parted).
    """
    f, e, x = float(parting_fraction), float(open_loop_at_parting), float(amplification)
    if math.isnan(f) or f < 0:
        raise ValueError(f"parting_fraction must be >= 0 or inf, got {parting_fraction!r}")
    if math.isnan(x) or x < 0:
        raise ValueError(f"amplification must be >= 0 or inf, got {amplification!r}")
    if math.isfinite(f) and (math.isnan(e) or e < 0):
        raise ValueError(
            f"open_loop_at_parting must be >= 0 where the closed loop parts, got "
            f"{open_loop_at_parting!r}"
        )
    check_positive("fidelity_threshold", fidelity_threshold)
    check_positive("amplification_threshold", amplification_threshold)
    if math.isinf(f):
        return "trustworthy" if linear_stable else "fragile"
    if e > fidelity_threshold:
        return "nonlinear"
    if not linear_stable or x >= amplification_threshold:
        return "fragile"
    return "nonlinear"


# ---------------------------------------------------------------------------------------
# Jacobian spread
# ---------------------------------------------------------------------------------------


def lipschitz_bound(policy) -> float:
    """Global upper bound on ``||d a / d o||_2`` [1 per observation unit].

    Product of the spectral norms of the actor's linear layers times the largest
    VecNormalize gain ``1/sqrt(var + eps)``; activations (Tanh, ReLU, the squash and the
    clips) are 1-Lipschitz. NaN for an activation not known to be 1-Lipschitz.
    """
    from torch import nn

    pol = policy.model.policy
    algo = policy.config.algo
    if algo == "ppo":
        parts = [pol.mlp_extractor.policy_net, pol.action_net]
    elif algo == "sac":
        parts = [pol.actor.latent_pi, pol.actor.mu]
    else:
        parts = [pol.actor.mu]
    ok = (nn.Tanh, nn.ReLU, nn.Identity, nn.Flatten, nn.Sequential, nn.Hardtanh)
    bound = float(np.max(1.0 / np.sqrt(policy.obs_var + policy.epsilon)))
    for part in parts:
        for m in part.modules():
            if isinstance(m, nn.Linear):
                bound *= float(np.linalg.norm(m.weight.detach().double().numpy(), 2))
            elif isinstance(m, nn.LeakyReLU) and m.negative_slope <= 1.0:
                continue
            elif not isinstance(m, ok):
                return math.nan
    return bound


@dataclass(frozen=True)
class JacobianSpread:
    """Spread of the Jacobian over a ball around ``o*`` (module docstring).

    Attributes
    ----------
    radius : float
        Ball radius [observation units] (1 = 0.15 m of displacement).
    n_samples, seed : int
    max_rel_deviation, mean_rel_deviation : float
        ``||J - J*|| / ||J*||`` over the samples.
    lipschitz_estimate : float
        Largest ``||J||`` sampled [1 per observation unit] (times ``delta_max``: rad).
    jacobian_lipschitz : float
        Largest ``||J - J*|| / ||o - o*||``.
    lipschitz_bound : float
        :func:`lipschitz_bound`.
    saturated_fraction : float
        Fraction of samples where the action is saturated.
    """

    radius: float
    n_samples: int
    seed: int
    max_rel_deviation: float
    mean_rel_deviation: float
    lipschitz_estimate: float
    jacobian_lipschitz: float
    lipschitz_bound: float
    saturated_fraction: float


def jacobian_spread(
    policy, lin: Linearization, *, radius: float = 1.0, n_samples: int = 256, seed: int = 0
) -> JacobianSpread:
    """Sample the Jacobian in the ball of ``radius`` around ``o*`` (speed entries fixed)."""
    radius = check_positive("radius", radius)
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    rng = np.random.default_rng(seed)
    names = lin.obs_names
    free = np.array([not nm.startswith("v[") for nm in names])
    d = int(free.sum())
    u = rng.standard_normal((n_samples, d))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = radius * rng.random(n_samples) ** (1.0 / d)
    dx = np.zeros((n_samples, len(names)))
    dx[:, free] = u * r[:, None]
    a, J = jacobian(policy, lin.obs_point[None] + dx)
    J0 = lin.jacobian
    n0 = float(np.linalg.norm(J0))
    dJ = np.linalg.norm(J - J0, axis=1)
    rel = dJ / n0 if n0 > 0 else np.where(dJ > 0, math.inf, 0.0)
    sat = np.mean(np.abs(a) >= 1.0)
    return JacobianSpread(
        radius=radius,
        n_samples=int(n_samples),
        seed=int(seed),
        max_rel_deviation=float(np.max(rel)),
        mean_rel_deviation=float(np.mean(rel)),
        lipschitz_estimate=float(np.max(np.linalg.norm(J, axis=1))),
        jacobian_lipschitz=float(np.max(dJ / np.linalg.norm(dx, axis=1))),
        lipschitz_bound=lipschitz_bound(policy),
        saturated_fraction=float(sat),
    )


# ---------------------------------------------------------------------------------------
# The study
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ValidityStudy:
    """Result of :func:`validity_study`.

    Attributes
    ----------
    v, mu, bandwidth_hz : float
        Operating point [m/s], adhesion, actuator bandwidth [Hz].
    nominal_rho : float
        Nominal step ``0.2 g / v^2`` [1/m].
    threshold : float
        Deviation that counts as parted (0.1), closed and open loop.
    linear_stable : bool
        Stability of the linear closed loop.
    comparisons : tuple of StepComparison
        The grid and the bisection evaluations, sorted by amplitude.
    parting_fraction : float
        Smallest fraction of the nominal step with deviation > threshold (inf: not within
        ``max_fraction``; 0: already at the smallest fraction).
    parting_amplitude : float
        The same [1/m].
    spread : JacobianSpread
    rate_limit : bool
        Whether the env's steering-rate limit was on.
    open_loop_parting_fraction : float
        Smallest fraction with open-loop fidelity ``e_ol`` > threshold (inf: none).
    open_loop_at_parting : float
        ``e_ol`` at ``parting_fraction`` (NaN if the closed loops do not part).
    amplification : LoopAmplification
        Of the linear loop at (v, mu, bandwidth_hz).
    case : str
        :func:`classify_validity` of the above, one of :data:`CASES`.
    at : str
        Operating point of the linearization (``"zero"``, ``"equilibrium"``).
    trim : float
        The policy's command at that point, ``delta*`` [rad].
    settings : dict
        Numerical settings.
    """

    v: float
    mu: float
    bandwidth_hz: float
    nominal_rho: float
    threshold: float
    linear_stable: bool
    comparisons: tuple[StepComparison, ...]
    parting_fraction: float
    parting_amplitude: float
    spread: JacobianSpread
    rate_limit: bool
    open_loop_parting_fraction: float
    open_loop_at_parting: float
    amplification: LoopAmplification
    case: str
    at: str = "zero"
    trim: float = 0.0
    settings: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return _jsonify(asdict(self))

    def comparison(self, fraction: float) -> StepComparison:
        """The comparison at ``fraction`` (one of those evaluated)."""
        for c in self.comparisons:
            if c.fraction == fraction:
                return c
        raise ValueError(f"fraction {fraction!r} was not evaluated")

    def verdict(self) -> str:
        """The sentence on how far the linear verdict can be trusted, and why (the case)."""
        thr, f, amp = self.threshold, self.parting_fraction, self.amplification
        pre = "The linear closed loop is unstable. " if not self.linear_stable else ""
        x = amplification_sentence(amp)
        nom = "the nominal step 0.2 g/v^2"
        if self.case == "trustworthy":
            fmax = max(c.fraction for c in self.comparisons)
            ol = max(
                (
                    c.open_loop_deviation
                    for c in self.comparisons
                    if not math.isnan(c.open_loop_deviation)
                ),
                default=math.nan,
            )
            return (
                f"The linearization is trustworthy (case c): the policy and its linear closed "
                f"loop agree within {_pct(thr)} for curvature steps up to {fmax:g} x {nom}, the "
                f"policy itself stays within {_pct(ol)} of its linear law on the same "
                f"observations (open loop), and {x}."
            )
        c = self.comparison(f)
        smallest = f <= min(q.fraction for q in self.comparisons)
        where = (
            f"already at the smallest step tried, {f:.3g} x {nom}"
            if smallest
            else f"from {f:.3g} x {nom} ({self.parting_amplitude:.3g} 1/m)"
        )
        part = f"the policy and its linear closed loop part by more than {_pct(thr)} {where}"
        # a difference that does not vanish for small steps, with a trim at the zero point:
        # the amplitude-0 episode is the trim's transient, away from o*
        note = ""
        if smallest and self.at == "zero" and self.trim != 0.0 and self.linear_stable:
            note = (
                " The difference does not vanish for small steps: the policy's trim "
                f"({self.trim:.3g} rad) carries it away from the zero-history point; "
                "linearizing at its equilibrium (at='equilibrium') removes that part."
            )
        e = self.open_loop_at_parting
        if self.case == "fragile":
            return (
                f"{pre}The loop is fragile (case b): {part}, yet the policy is nearly linear "
                f"there (fed the same observations it stays within {_pct(e)} of its linear "
                f"law, open loop, against {_pct(c.deviation)} in closed loop), but {x}: the "
                "closed-loop deviation is the loop's amplification of a small controller "
                "difference. Its linear margins are poor and real; the measured margins "
                f"(`lanekeep margins`) are the direct check.{note}"
            )
        fol = self.open_loop_parting_fraction
        if e > thr:
            own = (
                f"there the policy itself, fed the same observations, departs from its linear "
                f"law by {_pct(e)} (open loop; by more than {_pct(thr)} from {fol:.3g} x)"
            )
        else:
            own = (
                f"there the policy itself, fed the same observations, departs from its linear "
                f"law by {_pct(e)} (open loop) and the loop amplifies that only mildly"
            )
        return (
            f"{pre}The policy is nonlinear at that amplitude (case a): {part}; {own}; {x}. "
            "At and beyond that amplitude the linear verdict does not describe this "
            f"policy.{note}"
        )


def _pct(x: float) -> str:
    """A fraction as a percentage with two significant digits ("inf %" for inf)."""
    if not math.isfinite(x):
        return f"{x} %"
    return f"{100 * x:.2g} %"


#: Factor between the downward trial amplitudes of :func:`validity_study`.
_DOWN = math.sqrt(10.0)


def validity_study(
    policy,
    lin: Linearization,
    *,
    mu: float = 1.0,
    bandwidth_hz: float = ActuatorParams.bandwidth_hz,
    fractions: Sequence[float] = FRACTIONS,
    threshold: float = 0.1,
    max_fraction: float = 2.0,
    min_fraction: float = 1e-4,
    rel_tol: float = 0.02,
    step_time: float = 0.2,
    duration: float = 6.0,
    rate_limit: bool = False,
    radius: float = 1.0,
    n_samples: int = 256,
    seed: int = 0,
) -> ValidityStudy:
    """Closed- and open-loop comparisons, both parting amplitudes, amplification, case.

    Step comparisons on ``fractions`` (extended by doubling up to ``max_fraction``), the
    bisection of the closed-loop and of the open-loop parting amplitude, the loop
    amplification of the linear loop, the case (:func:`classify_validity`) and the Jacobian
    spread; the episodes start at the linearization's operating point (module docstring).

    Parameters
    ----------
    policy : DeployedPolicy
    lin : Linearization
        Its linearization (at ``lin.v``).
    mu, bandwidth_hz : float
        Plant: adhesion in (0, 1], actuator bandwidth [Hz].
    fractions : sequence of float
        Step amplitudes as fractions of 0.2 g / v^2 (> 0).
    threshold : float
        Parting deviation (0.1 = 10 %).
    max_fraction : float
        Largest fraction searched (the grid is extended by doubling up to it).
    min_fraction : float
        Smallest fraction searched: if the policy parts already at the smallest of
        ``fractions``, smaller steps (factors of sqrt(10)) are tried down to this one.
    rel_tol : float
        Relative accuracy of the bisection in the fraction.
    step_time, duration : float
        Time of the step and simulated duration [s].
    rate_limit : bool
        Keep the env's steering-rate limit (default off: the env is the linear plant).
    radius, n_samples, seed : Jacobian spread settings.
    """
    mu = check_mu(mu)
    bandwidth_hz = check_actuator_hz(bandwidth_hz, "bandwidth_hz")
    check_v(lin.v)
    threshold = check_positive("threshold", threshold)
    fr = sorted(float(check_positive("fractions", f)) for f in fractions)
    if not fr:
        raise ValueError("fractions must not be empty")
    max_fraction = max(check_positive("max_fraction", max_fraction), fr[-1])
    kw = dict(mu=mu, bandwidth_hz=bandwidth_hz, step_time=step_time, duration=duration)
    base = policy_step_response(policy, 0.0, lin.v, rate_limit=rate_limit, dy0=lin.point_dy, **kw)
    done: dict[float, StepComparison] = {}

    def ev(f: float) -> StepComparison:
        if f not in done:
            done[f] = compare_step(policy, lin, f, rate_limit=rate_limit, baseline=base, **kw)
        return done[f]

    grid = list(fr)
    while grid[-1] * 2 <= max_fraction:
        grid.append(grid[-1] * 2)
    search = dict(grid=grid, threshold=threshold, min_fraction=min_fraction, rel_tol=rel_tol)
    parting = _parting(lambda f: ev(f).deviation, **search)
    parting_ol = _parting(lambda f: ev(f).open_loop_deviation, **search)
    P = discrete_plant(lin.v, mu, bandwidth_hz, lin.dt, lin.geometry)
    cl = closed_loop(lin.controller, P)
    stable = bool(np.all(np.abs(np.linalg.eigvals(cl.A)) < 1.0))
    amp = loop_amplification(
        linear_loop(lin, mu, bandwidth_hz),
        command_state=lin.command_state,
        step_time=step_time,
        duration=duration,
    )
    e_at = done[parting].open_loop_deviation if math.isfinite(parting) else math.nan
    case = classify_validity(
        parting, e_at, amp.step_change, linear_stable=stable, fidelity_threshold=threshold
    )
    spread = jacobian_spread(policy, lin, radius=radius, n_samples=n_samples, seed=seed)
    nom = _nominal_rho(lin.v)
    return ValidityStudy(
        v=lin.v,
        mu=mu,
        bandwidth_hz=bandwidth_hz,
        nominal_rho=nom,
        threshold=threshold,
        linear_stable=stable,
        comparisons=tuple(done[f] for f in sorted(done)),
        parting_fraction=parting,
        parting_amplitude=parting * nom,
        spread=spread,
        rate_limit=rate_limit,
        open_loop_parting_fraction=parting_ol,
        open_loop_at_parting=e_at,
        amplification=amp,
        case=case,
        at=lin.at,
        trim=lin.trim,
        settings={
            "step_time_s": step_time,
            "duration_s": duration,
            "rel_tol": rel_tol,
            "max_fraction": max_fraction,
            "min_fraction": min_fraction,
        },
    )


def _parting(dev, *, grid, threshold, min_fraction, rel_tol) -> float:
    """Smallest fraction with ``dev(f) > threshold``: the grid, downwards, bisection."""
    parting = math.inf
    lo = None
    for f in grid:
        if dev(f) > threshold:
            parting = f
            break
        lo = f
    if math.isfinite(parting) and lo is None:  # parted at the smallest: search downwards
        f = parting
        while f / _DOWN >= min_fraction:
            f /= _DOWN
            if dev(f) <= threshold:
                lo = f
                break
            parting = f
    if math.isfinite(parting) and lo is not None:
        hi = parting
        while hi / lo - 1.0 > rel_tol:
            mid = math.sqrt(lo * hi)
            if dev(mid) > threshold:
                hi = mid
            else:
                lo = mid
        parting = hi
    return parting


# ---------------------------------------------------------------------------------------
# Reference policies with known weights
# ---------------------------------------------------------------------------------------


class AffinePolicy:
    """The affine law of a linearization, ``a(o) = a* + J (o - o*)``, run like a policy.

    It has the interface :func:`policy_step_response` uses (``action``, ``delta``, ``dt``,
    ``config``, ``builder``, ``delta_max``): in the env it is exactly the linear closed loop
    (up to the float32 observations and actions of the env), the reference that separates
    the controller's nonlinearity from everything else.

    Parameters
    ----------
    policy : DeployedPolicy
        The policy (its env config, period and observation builder).
    lin : Linearization
        Its linearization (``obs_point``, ``trim_action``, ``jacobian``).
    """

    def __init__(self, policy, lin: Linearization) -> None:
        if lin.jacobian.size != policy.builder.dim:
            raise ValueError(
                f"lin: Jacobian of {lin.jacobian.size} entries for an observation of "
                f"{policy.builder.dim}"
            )
        self.policy, self.lin = policy, lin
        self.dt, self.config = policy.dt, policy.config
        self.builder, self.delta_max = policy.builder, policy.delta_max

    def action(self, obs: np.ndarray) -> np.ndarray:
        """``a* + J (o - o*)`` (not clipped; the env clips to [-1, 1])."""
        o = np.asarray(obs, dtype=np.float64).reshape(-1)
        lin = self.lin
        return np.array([lin.trim_action + float(lin.jacobian @ (o - lin.obs_point))])

    def delta(self, obs: np.ndarray) -> float:
        """The command [rad] the env applies: ``delta_max clip(a, -1, 1)``."""
        a = float(self.action(obs)[0])
        return self.delta_max * min(1.0, max(-1.0, a))

"""How far the linearization of a learned policy can be trusted.

Two measures, both at the operating point of :func:`agents.linearize.linearize`:

Step comparison
    The real policy in closed loop with the env (noise off, fixed v, mu and actuator,
    initial state zero, one curvature step of amplitude ``f * 0.2 g / v^2`` (eq. 10) at
    ``step_time``; the steering-rate limit off unless asked for) against the linear closed
    loop of its LTI form with the same plant (:func:`agents.linearize.discrete_plant`,
    ``ct.forced_response``). The trim's own transient is removed from the policy response
    (the response at amplitude 0 is subtracted), so both are responses to the curvature
    step. The deviation of a signal is ``max_k |s_policy - s_linear| / max_k |s_linear|``
    for ``dy_S`` and ``delta``; the step's deviation is the larger of the two. The *parting
    amplitude* is the smallest fraction ``f`` at which the deviation exceeds the threshold
    (10 %), found by bisection in ``log f`` between grid points.
Jacobian spread
    Observations drawn uniformly from the ball of radius ``radius`` around ``o*`` (env
    observation units: radius 1 is 0.15 m of displacement, 0.2 rad/s of yaw rate, ...; the
    speed entries are held at v); reported: ``max ||J - J*|| / ||J*||``, the largest
    ``||J||`` (a sampled estimate of the local Lipschitz constant of the action, 1 per
    observation unit), the largest ``||J - J*|| / ||o - o*||`` (of the Jacobian), and
    ``lipschitz_bound``, the product of the layers' spectral norms times the largest
    VecNormalize gain (a global upper bound, activations 1-Lipschitz).

:func:`reference_policy` builds policies with known weights (exactly linear, or a linear
law saturated by ``tanh``) as real SB3 models, to verify the pipeline.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import control as ct
import numpy as np

from lanekeep_env.params import ActuatorParams, check_mu, check_positive, check_v

from .linearize import (
    Linearization,
    _jsonify,
    closed_loop,
    discrete_plant,
    jacobian,
    run_scenario,
)

__all__ = [
    "FRACTIONS",
    "G",
    "JacobianSpread",
    "StepComparison",
    "ValidityStudy",
    "compare_step",
    "jacobian_spread",
    "linear_step_response",
    "lipschitz_bound",
    "policy_step_response",
    "reference_policy",
    "save_run",
    "validity_study",
]

#: Gravity [m/s^2] of the nominal step 0.2 g / v^2 (eq. 10).
G = 9.81
#: Default step amplitudes, fractions of the nominal step.
FRACTIONS: tuple[float, ...] = (0.01, 0.1, 1.0, 2.0)


def _nominal_rho(v: float) -> float:
    return 0.2 * G / v**2


# ---------------------------------------------------------------------------------------
# Simulations
# ---------------------------------------------------------------------------------------


def _sim_env(policy, v: float, mu: float, bandwidth_hz: float, rate_limit: bool, n: int):
    from lanekeep_env.env import LaneKeepEnv

    sc = run_scenario(policy)
    noise = {k: 0.0 for k in ("noise_dy_S", "noise_dy_T", "noise_r", "noise_v", "noise_rho_ref")}
    sc = sc.replace(
        **noise, lane_margin=5.0, episode_steps=max(n + 1, sc.episode_steps),
        **({} if rate_limit else {"delta_rate_max": math.inf}),
    )  # fmt: skip
    return LaneKeepEnv(scenario=sc)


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
) -> dict[str, Any]:
    """The real policy in the env: curvature step ``amplitude`` [1/m] at ``step_time`` [s].

    Returns
    -------
    dict
        ``t`` [s], ``dy_S`` [m] (true), ``delta`` [rad] (commanded) per sample, and flags
        ``angle_limit_active`` (|action| reached 1), ``rate_limit_active``, ``terminated``.
    """
    n = round(duration / policy.dt)
    k0 = round(step_time / policy.dt)
    if k0 < 1 or k0 >= n:
        raise ValueError(f"step_time must lie in [dt, duration), got {step_time}")
    env = _sim_env(policy, v, mu, bandwidth_hz, rate_limit, n)
    events = ((k0, float(amplitude)),) if amplitude != 0.0 else ()
    opts = dict(
        v0=float(v), mu0=float(mu), bandwidth_hz=float(bandwidth_hz), dy0=0.0, accel=0.0,
        rho_events=events, mu_events=(),
    )  # fmt: skip
    obs, info = env.reset(seed=0, options=opts)
    dy = np.full(n, np.nan)
    de = np.full(n, np.nan)
    angle = rate = term = False
    for k in range(n):
        dy[k] = info["dy_S"]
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


def _dev(a: np.ndarray, b: np.ndarray) -> float:
    den = float(np.max(np.abs(b)))
    num = float(np.max(np.abs(a - b)))
    return num / den if den > 0 else (0.0 if num == 0 else math.inf)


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
    """Compare the policy and its linearization for a step of ``fraction`` x nominal."""
    kw = dict(mu=mu, bandwidth_hz=bandwidth_hz, step_time=step_time, duration=duration)
    amp = float(fraction) * _nominal_rho(lin.v)
    if baseline is None:
        baseline = policy_step_response(policy, 0.0, lin.v, rate_limit=rate_limit, **kw)
    pol = policy_step_response(policy, amp, lin.v, rate_limit=rate_limit, **kw)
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
    )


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
        Deviation that counts as parted (0.1).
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
    settings: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return _jsonify(asdict(self))

    def verdict(self) -> str:
        """One sentence on how far the linear verdict can be trusted."""
        f = self.parting_fraction
        if not self.linear_stable:
            pre = "The linear closed loop is unstable; "
        else:
            pre = ""
        if math.isinf(f):
            return (
                f"{pre}the linearization matches the policy within {self.threshold:.0%} for "
                f"curvature steps up to {max(c.fraction for c in self.comparisons):g} x "
                "the nominal step 0.2 g/v^2."
            )
        if f <= min(c.fraction for c in self.comparisons):
            return (
                f"{pre}the policy and its linearization differ by more than "
                f"{self.threshold:.0%} already at {f:g} x the nominal step: the linear "
                "verdict does not describe this policy."
            )
        return (
            f"{pre}the linearization holds within {self.threshold:.0%} for curvature steps "
            f"below {f:.3g} x the nominal step ({self.parting_amplitude:.3g} 1/m); beyond, "
            "the linear verdict does not apply."
        )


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
    """Step comparisons on ``fractions``, bisection of the parting amplitude, spread.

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
    bandwidth_hz = check_positive("bandwidth_hz", bandwidth_hz)
    check_v(lin.v)
    threshold = check_positive("threshold", threshold)
    fr = sorted(float(check_positive("fractions", f)) for f in fractions)
    if not fr:
        raise ValueError("fractions must not be empty")
    max_fraction = max(check_positive("max_fraction", max_fraction), fr[-1])
    kw = dict(mu=mu, bandwidth_hz=bandwidth_hz, step_time=step_time, duration=duration)
    base = policy_step_response(policy, 0.0, lin.v, rate_limit=rate_limit, **kw)
    done: dict[float, StepComparison] = {}

    def ev(f: float) -> StepComparison:
        if f not in done:
            done[f] = compare_step(policy, lin, f, rate_limit=rate_limit, baseline=base, **kw)
        return done[f]

    grid = list(fr)
    while grid[-1] * 2 <= max_fraction:
        grid.append(grid[-1] * 2)
    parting = math.inf
    lo = None
    for f in grid:
        if ev(f).deviation > threshold:
            parting = f
            break
        lo = f
    if math.isfinite(parting) and lo is None:  # parted at the smallest: search downwards
        f = parting
        while f / _DOWN >= min_fraction:
            f /= _DOWN
            if ev(f).deviation <= threshold:
                lo = f
                break
            parting = f
    if math.isfinite(parting) and lo is not None:
        hi = parting
        while hi / lo - 1.0 > rel_tol:
            mid = math.sqrt(lo * hi)
            if ev(mid).deviation > threshold:
                hi = mid
            else:
                lo = mid
        parting = hi
    P = discrete_plant(lin.v, mu, bandwidth_hz, lin.dt, lin.geometry)
    cl = closed_loop(lin.controller, P)
    stable = bool(np.all(np.abs(np.linalg.eigvals(cl.A)) < 1.0))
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
        settings={
            "step_time_s": step_time,
            "duration_s": duration,
            "rel_tol": rel_tol,
            "max_fraction": max_fraction,
            "min_fraction": min_fraction,
        },
    )


# ---------------------------------------------------------------------------------------
# Reference policies with known weights
# ---------------------------------------------------------------------------------------


def reference_policy(
    weights: Mapping[str, float],
    *,
    bias: float = 0.0,
    saturation: float | None = None,
    env: Mapping[str, Any] | None = None,
    scenario: str = "nominal",
):
    """A PPO :class:`~agents.policy.DeployedPolicy` whose deterministic action is known.

    With VecNormalize mean 0, variance 1 and epsilon 0 the network input is the env
    observation ``o`` itself, and the action is

    - ``a = w . o + bias`` (``saturation=None``: no hidden layer, the action net is one
      ``Linear``), or
    - ``a = s tanh(w . o / s) + bias`` (``saturation=s``: one ``tanh`` hidden unit),

    both clipped to [-1, 1] by SB3. ``weights`` maps observation entry names (e.g.
    ``"dy_S[k]"``) to ``w``; others are 0. Weights are stored in float32 (the exact values
    used are those of :attr:`model.policy`).

    Parameters
    ----------
    weights : mapping
        Entry name -> weight [1 per observation unit].
    bias : float
        Action bias (a trim of ``delta_max * bias`` [rad]).
    saturation : float, optional
        ``s`` > 0 of the tanh law.
    env : mapping, optional
        Env kwargs (e.g. ``{"observe": ["dy_S"], "history": 1, "command_history": 0}``).
    scenario : str
        Env scenario preset.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from .config import TrainConfig
    from .policy import DeployedPolicy
    from .train import make_env

    env_kw = dict(env or {})
    e = make_env(scenario, env_kw)
    u = e.unwrapped
    names = list(u.observation_builder.names)
    unknown = sorted(set(weights) - set(names))
    if unknown:
        raise ValueError(f"weights: unknown observation entries {unknown}; known: {names}")
    w = np.array([float(weights.get(nm, 0.0)) for nm in names])
    net = [] if saturation is None else [1]
    if saturation is not None:
        check_positive("saturation", saturation)
    model = PPO(
        "MlpPolicy", DummyVecEnv([lambda: e]), n_steps=64, batch_size=64, seed=0, device="cpu",
        policy_kwargs={"net_arch": {"pi": net, "vf": [8]}}, verbose=0,
    )  # fmt: skip
    pol = model.policy
    with torch.no_grad():
        if saturation is None:
            pol.action_net.weight.copy_(torch.as_tensor(w[None], dtype=torch.float32))
            pol.action_net.bias.fill_(float(bias))
        else:
            lin0 = pol.mlp_extractor.policy_net[0]
            lin0.weight.copy_(torch.as_tensor(w[None] / saturation, dtype=torch.float32))
            lin0.bias.zero_()
            pol.action_net.weight.fill_(float(saturation))
            pol.action_net.bias.fill_(float(bias))
    b = u.observation_builder
    from lanekeep_env.observation import ObservationBuilder

    cfg = TrainConfig(
        algo="ppo", scenario=scenario, preset="reference_policy", steps=1, seed=0, n_envs=1,
        env=env_kw,
    )  # fmt: skip
    return DeployedPolicy(
        model=model,
        obs_mean=np.zeros(b.dim),
        obs_var=np.ones(b.dim),
        clip_obs=10.0,
        epsilon=0.0,
        builder=ObservationBuilder(b.signals, b.history, b.command_history, b.delta_max, b.dt),
        delta_max=float(u.delta_max),
        dt=float(u.dt),
        config=cfg,
    )


def save_run(policy, out: Path) -> Path:
    """Write ``policy`` as a minimal run directory (config.yml, model, VecNormalize, best/).

    ``out`` must not exist; files are written to a temporary sibling and renamed.
    """
    import shutil

    import yaml
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from .train import make_env

    out = Path(out)
    if out.exists():
        raise ValueError(f"out: {out} exists")
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    cfg = policy.config
    try:
        (tmp / "best").mkdir(parents=True)
        (tmp / "config.yml").write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
        vn = VecNormalize(
            DummyVecEnv([lambda: make_env(cfg.scenario, cfg.env)]), norm_obs=True,
            norm_reward=False, clip_obs=policy.clip_obs, epsilon=policy.epsilon,
        )  # fmt: skip
        vn.obs_rms.mean = np.asarray(policy.obs_mean, dtype=np.float64).copy()
        vn.obs_rms.var = np.asarray(policy.obs_var, dtype=np.float64).copy()
        for d in (tmp, tmp / "best"):
            policy.model.save(d / "model.zip")
            vn.save(str(d / "vecnormalize.pkl"))
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out

"""Policies with known weights, as real SB3 models and run directories (test fixtures).

:func:`reference_policy` builds a PPO :class:`~agents.policy.DeployedPolicy` whose action is
a known law of the observation (exactly linear, or a linear law saturated by ``tanh``), so
the tests can verify the pipeline (linearization, validity study, audit, evaluation)
against it; :func:`save_run` writes one as a minimal run directory.
"""

from __future__ import annotations

import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.run_dir import make_env
from lanekeep_env.observation import ObservationBuilder
from lanekeep_env.params import check_positive

__all__ = ["float32_resolution", "reference_policy", "save_run"]


def reference_policy(
    weights: Mapping[str, float],
    *,
    bias: float = 0.0,
    saturation: float | None = None,
    env: Mapping[str, Any] | None = None,
    scenario: str = "nominal",
    use_sde: bool = False,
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
    use_sde : bool
        Build the PPO with gSDE exploration (as the ``reference`` preset); the
        deterministic action is the same law.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.config import TrainConfig
    from agents.policy import DeployedPolicy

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
        "MlpPolicy",
        DummyVecEnv([lambda: e]),
        n_steps=64,
        batch_size=64,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": {"pi": net, "vf": [8]}},
        use_sde=use_sde,
        verbose=0,
    )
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
    cfg = TrainConfig(
        algo="ppo",
        scenario=scenario,
        preset="reference_policy",
        steps=1,
        seed=0,
        n_envs=1,
        env=env_kw,
    )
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


def float32_resolution(policy, weights: Mapping[str, float]) -> float:
    """Relative float32 resolution of a known law's command where its ``dy_S`` entries
    cancel (a steady state, or a response slower than the sample time: dy_S[k] ~ dy_S[k-1]).

    The network computes ``w . o + bias`` in float32 from float32 observations: the dot
    product errs by at most gamma_m sum |w_i o_i| (m = entries + 1, gamma_m ~ m u,
    u = 2^-24) and the observations' own rounding adds u sum |w_i o_i|. Where the ``dy_S``
    weights cancel, sum |w_i o_i| is ``C = sum |w_dy| / |sum w_dy|`` times the command
    (129 for the PD law ``-0.5078125, 0.5`` of the tests), so the command, and a
    displacement solved from it, is resolved to ``(m + 1) u C`` relative; an activation
    and the output layer add an ulp each, below that.
    """
    names = list(policy.builder.names)
    w_dy = [float(weights.get(nm, 0.0)) for nm in names if nm.startswith("dy_S[")]
    C = sum(abs(x) for x in w_dy) / abs(sum(w_dy))
    m = len(names) + 1
    return (m + 1) * 2.0**-24 * C


def save_run(policy, out: Path) -> Path:
    """Write ``policy`` as a minimal run directory (config.yml, model, VecNormalize, best/).

    ``out`` must not exist; files are written to a temporary sibling and renamed.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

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
            DummyVecEnv([lambda: make_env(cfg.scenario, cfg.env)]),
            norm_obs=True,
            norm_reward=False,
            clip_obs=policy.clip_obs,
            epsilon=policy.epsilon,
        )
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

"""Margin-aware training: the loop loss of :mod:`agents.loop_loss` in PPO and SAC.

Mechanism (``LoopSpec.mode``): ``augment`` adds ``coef * loop_penalty`` to the actor loss of
SB3's own optimizer steps (every ``every``-th step, by a thin wrapper of the actor's
optimizer that adds the loop loss's gradient before the step; SB3 clips its own loss's
gradient norm before that, the loop gradient is clipped separately to ``grad_clip``).
``steps`` takes separate Adam steps on the loop loss after each SB3 update. Either acts on
the actor's weights only (PPO: the policy MLP and the action head; SAC: the actor's MLP and
mean head; the log-std, the critics and the value function are untouched). The loss is
evaluated at the lane-centre operating point
with the live VecNormalize statistics, so it acts on the deployed map.

:class:`LoopPPO` and :class:`LoopSAC` are the SB3 classes with that hook; their saved
files are ordinary PPO / SAC files (the regularizer is not saved) and load with either.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from stable_baselines3 import PPO, SAC

from lanekeep_env.params import SensorGeometry

from .loop_loss import LoopModel, LoopSpec, actor_forward, loop_metrics, loop_penalty, policy_gain

__all__ = ["LoopPPO", "LoopRegularizer", "LoopSAC", "audit_summary", "loop_class", "meets"]


def _actor_parameters(model, algo: str) -> list:
    pol = model.policy
    if algo == "ppo":
        return [*pol.mlp_extractor.policy_net.parameters(), *pol.action_net.parameters()]
    if algo == "sac":
        a = pol.actor
        return [*a.latent_pi.parameters(), *a.mu.parameters()]
    raise ValueError(f"loop loss: algo must be ppo or sac, got {algo!r}")


class LoopRegularizer:
    """The extra actor steps on the loop loss (see the module docstring).

    Parameters
    ----------
    model : PPO or SAC
        The model being trained (its env must be a VecNormalize).
    algo : str
        ``ppo`` or ``sac``.
    spec : LoopSpec
    builder : ObservationBuilder
        The env's observation.
    geometry : SensorGeometry
        The env's sensor positions.
    delta_max : float
        The env's command scale [rad].
    pretrain : bool
        Take ``spec.pretrain_steps`` at the first update (False for a resumed run).
    """

    def __init__(
        self,
        model,
        algo: str,
        spec: LoopSpec,
        builder,
        geometry: SensorGeometry,
        delta_max: float,
        *,
        pretrain: bool = True,
    ) -> None:
        import torch

        self.model, self.algo, self.spec = model, algo, spec
        self.delta_max = float(delta_max)
        self.fn, self.kind = actor_forward(model, algo)
        self.params = _actor_parameters(model, algo)
        self.opt = torch.optim.Adam(self.params, lr=spec.learning_rate)
        # one model (and operating point) per speed: o* holds v in its speed entries
        self.models = []
        for v in spec.v:
            sub = LoopSpec(**{**spec.to_dict(), "v": (v,)})
            o_star = np.array(
                [
                    (v - off) / sc if nm.startswith("v[") else -off / sc
                    for nm, off, sc in zip(
                        builder.names, builder.offsets, builder.scales, strict=True
                    )
                ]
            )
            self.models.append((LoopModel(builder, geometry, sub), o_star))
        self._calls = 0
        self._samples_cache: np.ndarray | None = None
        #: Take ``spec.pretrain_steps`` at the next update (a new run, not a resumed one).
        self.pretrain_pending = bool(pretrain)
        self.last_terms: dict[str, float] = {}

    def _stats(self):
        vn = self.model.get_vec_normalize_env()
        if vn is None:
            raise ValueError("loop loss: the model's env must be a VecNormalize")
        return vn.obs_rms.mean, vn.obs_rms.var, float(vn.clip_obs), float(vn.epsilon)

    def metrics(self, *, create_graph: bool = False) -> list[dict[str, Any]]:
        """The loop metrics at every training plant for the current weights."""
        mean, var, clip, eps = self._stats()
        out = []
        for lm, o_star in self.models:
            K, a_star = policy_gain(
                self.fn,
                self.kind,
                o_star,
                mean,
                var,
                clip,
                eps,
                self.delta_max,
                create_graph=create_graph,
            )
            out += loop_metrics(lm, K, a_star)
        return out

    def loss(self, samples: np.ndarray | None = None):
        """The loop loss at the current weights (a graph to them), and its terms; with
        ``samples`` (raw observations) also the Jacobian-consistency term."""
        import torch

        mean, var, clip, eps = self._stats()
        ms, Ks = [], []
        for lm, o_star in self.models:
            K, a_star = policy_gain(
                self.fn, self.kind, o_star, mean, var, clip, eps, self.delta_max, create_graph=True
            )
            ms += loop_metrics(lm, K, a_star, step_action=self.spec.weights["step_action"] > 0)
            Ks.append(K)
        loss, terms = loop_penalty(ms, self.spec)
        if samples is not None and self.spec.smoothness > 0:
            std = np.sqrt(var + eps)
            n = torch.as_tensor(np.clip((samples - mean) / std, -clip, clip), dtype=torch.float32)
            n.requires_grad_(True)
            (g,) = torch.autograd.grad(self.fn(n).sum(), n, create_graph=True)
            J = self.delta_max * g.to(torch.float64) / torch.as_tensor(std)
            K0 = Ks[0].detach()
            smooth = ((J - K0) ** 2).sum(dim=1).mean() / (K0**2).sum()
            terms["smoothness"] = float(smooth.detach())
            loss = loss + self.spec.smoothness * smooth
        return loss, terms

    def _samples(self) -> np.ndarray | None:
        """Raw observations of the last rollout (PPO's buffer, SAC's replay buffer)."""
        if self.spec.smoothness <= 0:
            return None
        buf = getattr(self.model, "rollout_buffer", None)
        buf = buf if buf is not None else getattr(self.model, "replay_buffer", None)
        if buf is None:
            return None
        obs = buf.observations  # (buffer size, n_envs, dim), a view
        flat = obs.reshape(-1, obs.shape[-1])
        filled = (buf.buffer_size if getattr(buf, "full", False) else buf.pos) * obs.shape[1]
        if filled == 0:
            return None
        rng = np.random.default_rng(self._calls)
        k = min(filled, self.spec.smoothness_samples)
        picked = flat[rng.choice(filled, size=k, replace=False)]
        vn = self.model.get_vec_normalize_env()
        return vn.unnormalize_obs(picked) if vn is not None else picked  # buffers: normalized

    def install(self) -> None:
        """``augment`` mode: route the actor's optimizer steps through :meth:`augment`."""
        if self.spec.mode != "augment":
            return
        pol = self.model.policy
        owner = pol if self.algo == "ppo" else pol.actor
        if not isinstance(owner.optimizer, _AugmentedOptimizer):
            owner.optimizer = _AugmentedOptimizer(owner.optimizer, self)

    def augment(self) -> None:
        """Add ``coef * d loop / d weights`` (norm clipped) to the actor's gradients, every
        ``spec.every``-th optimizer step from ``spec.start_steps`` env steps on."""
        import torch

        if int(self.model.num_timesteps) < self.spec.start_steps:
            return
        self._calls += 1
        if (self._calls - 1) % self.spec.every:
            return
        loss, terms = self.loss(self._samples_cache)
        grads = torch.autograd.grad(self.spec.coef * loss, self.params, allow_unused=True)
        grads = [
            torch.zeros_like(p) if g is None else g for p, g in zip(self.params, grads, strict=True)
        ]
        norm = torch.sqrt(sum((g.float() ** 2).sum() for g in grads))
        scale = min(1.0, self.spec.grad_clip / (float(norm) + 1e-12))
        for p, g in zip(self.params, grads, strict=True):
            g = (g * scale).to(p.dtype)
            p.grad = g if p.grad is None else p.grad + g
        self.last_terms = {"total": float(loss.detach()), "grad_norm": float(norm), **terms}

    def after_update(self) -> None:
        """After an SB3 update: log; ``steps`` mode: the extra actor steps."""
        if self.spec.mode == "steps":
            self.step()
        elif self.spec.smoothness > 0:
            self._samples_cache = self._samples()
        for k, v in self.last_terms.items():
            self.model.logger.record(f"loop/{k}", v)

    def step(self) -> None:
        """One round of extra actor steps (from ``spec.start_steps`` env steps on, every
        ``spec.every`` calls; the first round of a new run also takes
        ``spec.pretrain_steps``)."""
        if int(self.model.num_timesteps) < self.spec.start_steps:
            return
        self._calls += 1
        n = self.spec.steps if (self._calls - 1) % self.spec.every == 0 else 0
        if self.pretrain_pending:
            n += self.spec.pretrain_steps
            self.pretrain_pending = False
        if n == 0:
            return
        was_training = self.model.policy.training
        self.model.policy.set_training_mode(False)
        samples = self._samples()
        for _ in range(n):
            loss, terms = self.loss(samples)
            self.opt.zero_grad(set_to_none=True)
            (self.spec.coef * loss).backward()
            self.opt.step()
            self.last_terms = {"total": float(loss.detach()), **terms}
        self.model.policy.set_training_mode(was_training)


def meets(summary: dict[str, float], requirements: dict[str, float]) -> bool:
    """Whether the worst values of :func:`audit_summary` meet ``requirements``
    (:attr:`agents.loop_loss.LoopSpec.requirements`)."""
    r = requirements
    return bool(
        summary["stable_points"] == summary["points"]
        and summary["worst_phase_margin_deg"] >= r["pm_min_deg"]
        and summary["worst_gain_margin_up_db"] >= r["gm_min_db"]
        and summary["worst_gain_margin_down_db"] <= -r["gm_min_db"]
        and summary["worst_disk_alpha"] >= r["alpha_min"]
        and summary["least_damping"] >= r["zeta_min"]
        and summary["worst_H_ratio"] <= r["H_ratio_max"]
        and summary.get("worst_step_action", 0.0) <= r.get("step_action_max", math.inf)
    )


def audit_summary(metrics) -> dict[str, float]:
    """Worst values over the points: stable count, disk alpha, phase margin [deg], gain
    margins [dB], least damping, ||H|| / bound, the largest nominal-step action
    (``step_action``; the checkpoint score is the worst alpha)."""

    def f(x) -> float:
        return float(x.detach()) if hasattr(x, "detach") else float(x)

    stable = [m for m in metrics if m["stable"]]
    worst = {
        "points": len(metrics),
        "stable_points": len(stable),
        "worst_disk_alpha": min((f(m["disk_alpha"]) for m in stable), default=0.0),
        "worst_phase_margin_deg": min((f(m["phase_margin_deg"]) for m in stable), default=0.0),
        "worst_gain_margin_up_db": min(
            (20 * math.log10(f(m["gain_margin_up"])) for m in stable), default=0.0
        ),
        "worst_gain_margin_down_db": max(
            (
                20 * math.log10(f(m["gain_margin_down"]))
                if f(m["gain_margin_down"]) > 0
                else -math.inf
                for m in stable
            ),
            default=0.0,
        ),
        "least_damping": min((f(m["min_damping"]) for m in stable), default=0.0),
        "worst_H_ratio": max((f(m["H_ratio"]) for m in stable), default=math.inf),
        "worst_step_action": max(
            (f(m["step_action"]) for m in stable if "step_action" in m), default=math.inf
        ),
    }
    if len(stable) < len(metrics):
        worst["worst_disk_alpha"] = 0.0
    return worst


class _AugmentedOptimizer:
    """An SB3 optimizer whose ``step`` first adds the loop loss's gradient (every other
    attribute, ``zero_grad``, ``state_dict``, ``param_groups``, is the wrapped optimizer's)."""

    def __init__(self, inner, reg: LoopRegularizer) -> None:
        self.inner, self.reg = inner, reg

    def step(self, closure=None):
        self.reg.augment()
        return self.inner.step(closure)

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


class LoopPPO(PPO):
    """PPO with the loop loss's extra actor steps after each update."""

    loop_regularizer: LoopRegularizer | None = None

    def train(self) -> None:
        super().train()
        if self.loop_regularizer is not None:
            self.loop_regularizer.after_update()

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "loop_regularizer"]


class LoopSAC(SAC):
    """SAC with the loop loss's extra actor steps after each update."""

    loop_regularizer: LoopRegularizer | None = None

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        super().train(gradient_steps, batch_size)
        if self.loop_regularizer is not None:
            self.loop_regularizer.after_update()

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "loop_regularizer"]


def loop_class(algo: str):
    """The SB3 class with the loop hook for ``algo`` (``ppo`` or ``sac``)."""
    if algo == "ppo":
        return LoopPPO
    if algo == "sac":
        return LoopSAC
    raise ValueError(f"loop loss: algo must be ppo or sac, got {algo!r}")

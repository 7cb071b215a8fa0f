"""A gain-scheduled linear actor: a policy linear in the observation at every speed.

A linear actor ``a = W o + b`` (``net_arch pi: []``) is its own linearization, which is what
lets the loop loss of :mod:`agents.loop_loss` shape its margins directly. It has one law for
all speeds, though, and the car's loop changes a lot from v = 20 to 40 m/s. The scheduled
actor lets the gains depend on the observed speed::

    a = W(s) o + b(s),   W(s) = W_0 + s W_1 + ... + s^p W_p,   s = n[v[k]]

with ``n`` the normalized observation (VecNormalize) and ``s`` its ``v[k]`` entry (the
current speed, normalized). At a fixed speed the actor is again exactly linear in the other
entries, so the audit's linearization at the lane centre (and at any speed) is exact up to
the action clip, and the loop loss shapes ``W(s)`` at each training speed. Only the speed
enters nonlinearly.

:class:`SpeedScheduledFeatures` is the SB3 features extractor that returns
``[n, s n, ..., s^p n]``; with ``net_arch pi: []`` the action net is the linear map on top.
Presets name it ``features_extractor_class: speed_scheduled`` and
:func:`resolve_extractor` replaces the name by the class and the index of ``v[k]`` (from the
env's ``observe`` list; the observation starts with the current samples in that order, see
:mod:`lanekeep_env.observation`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

__all__ = ["EXTRACTORS", "SpeedScheduledFeatures", "resolve_extractor"]


class SpeedScheduledFeatures(BaseFeaturesExtractor):
    """Features ``[n, s n, ..., s^p n]`` with ``s = n[index]`` (no trainable weights).

    Parameters
    ----------
    observation_space : gymnasium.spaces.Box
        The (flat) observation space.
    index : int
        Position of the scheduling variable (``v[k]``) in the observation.
    degree : int
        Polynomial degree ``p`` of the schedule, in [1, 3].
    """

    def __init__(self, observation_space: gym.spaces.Box, index: int, degree: int = 1) -> None:
        n = int(observation_space.shape[0])
        if not 0 <= int(index) < n:
            raise ValueError(f"speed_scheduled: index must be in [0, {n - 1}], got {index!r}")
        if int(degree) not in (1, 2, 3):
            raise ValueError(f"speed_scheduled: degree must be 1, 2 or 3, got {degree!r}")
        super().__init__(observation_space, features_dim=n * (int(degree) + 1))
        self.index = int(index)
        self.degree = int(degree)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        s = observations[:, self.index : self.index + 1]
        parts, term = [observations], observations
        for _ in range(self.degree):
            term = term * s
            parts.append(term)
        return torch.cat(parts, dim=1)


#: Extractor names allowed in presets.
EXTRACTORS = ("speed_scheduled",)


def resolve_extractor(policy_kwargs: Mapping[str, Any], observe: Sequence[str]) -> dict:
    """``policy_kwargs`` with ``features_extractor_class: speed_scheduled`` replaced by the
    class and ``features_extractor_kwargs.index`` set to the position of ``v[k]``.

    Raises
    ------
    ValueError
        If the name is unknown, or ``v`` is not observed.
    """
    out = dict(policy_kwargs)
    name = out.get("features_extractor_class")
    if not isinstance(name, str):
        return out
    if name not in EXTRACTORS:
        raise ValueError(
            f"--params: policy_kwargs.features_extractor_class must be one of "
            f"{', '.join(EXTRACTORS)}, got {name!r}"
        )
    if "v" not in observe:
        raise ValueError(
            "policy_kwargs.features_extractor_class speed_scheduled needs the speed observed: "
            f"env observe must contain 'v', got {list(observe)}"
        )
    kw = dict(out.get("features_extractor_kwargs") or {})
    kw["index"] = list(observe).index("v")
    out["features_extractor_class"] = SpeedScheduledFeatures
    out["features_extractor_kwargs"] = kw
    return out

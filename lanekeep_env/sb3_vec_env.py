"""stable-baselines3 ``VecEnv`` adapter of the batched LaneKeep vector env.

Wraps :class:`~lanekeep_env.vector_env.LaneKeepVectorEnv`.

SB3 resets finished envs within the same step: the returned observation of such an env is
the first of its new episode, ``infos[i]["terminal_observation"]`` its last one and
``infos[i]["TimeLimit.truncated"]`` is True when the episode was truncated, not terminated.
At the end of an episode ``infos[i]["episode"]`` is SB3's ``Monitor`` record, ``{"r": raw
return, "l": length [steps], "t": wall time since the first reset [s]}``, plus
``"peak_dy_S_m"``: the peak |dy_S| [m] over the episode's steps (SB3 fills its
``ep_info_buffer`` from it; no ``VecMonitor`` needed). Env ``i`` is seeded ``seed + i`` at the
first reset (as the single env and the gymnasium vector env); with the same actions env ``i``
gives the observations, rewards and records of a ``Monitor``-wrapped single env seeded
``seed + i``, bit for bit. Example::

    from stable_baselines3 import PPO
    from lanekeep_env.sb3_vec_env import SB3VecEnv
    venv = SB3VecEnv(64, scenario="train", seed=0)
    PPO("MlpPolicy", venv).learn(10_000)
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from .scenarios import Scenario
from .vector_env import LaneKeepVectorEnv

__all__ = ["SB3VecEnv"]


class SB3VecEnv(VecEnv):
    """A stable-baselines3 VecEnv of ``num_envs`` batched LaneKeep envs.

    Parameters
    ----------
    num_envs : int
    scenario : str, Scenario or dict
        Preset or config, as for :class:`~lanekeep_env.env.LaneKeepEnv`.
    seed : int, optional
        Env ``i`` gets ``seed + i`` at the first reset.
    **overrides
        Scenario fields.
    """

    def __init__(
        self,
        num_envs: int,
        scenario: str | Scenario | Mapping[str, Any] = "nominal",
        seed: int | None = None,
        **overrides: Any,
    ) -> None:
        self.venv = LaneKeepVectorEnv(num_envs, scenario, same_step_reset=True, **overrides)
        super().__init__(
            num_envs, self.venv.single_observation_space, self.venv.single_action_space
        )
        self._seed = seed
        self._actions: np.ndarray | None = None
        self._return = np.zeros(num_envs)  # of the running episodes: raw return,
        self._length = np.zeros(num_envs, dtype=np.int64)  # steps,
        self._peak = np.zeros(num_envs)  # peak |dy_S| [m]
        self._t0 = time.time()

    def reset(self) -> np.ndarray:
        obs, _ = self.venv.reset(seed=self._seed)
        self._seed = None
        self._return[:], self._length[:], self._peak[:] = 0.0, 0, 0.0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rew, term, trunc, info = self.venv.step(self._actions)
        done = term | trunc
        last = self.venv.final_info if done.any() else info  # before the resets
        self._return += rew  # summed as Monitor does (float64, step by step)
        self._length += 1
        np.maximum(self._peak, np.abs(last["dy_S"]), out=self._peak)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            final = self.venv.final_obs
            t = round(time.time() - self._t0, 6)
            for i in np.flatnonzero(done).tolist():
                infos[i]["terminal_observation"] = final[i]
                infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
                infos[i]["episode"] = {
                    "r": round(float(self._return[i]), 6),
                    "l": int(self._length[i]),
                    "t": t,
                    "peak_dy_S_m": float(self._peak[i]),
                }
            self._return[done], self._length[done], self._peak[done] = 0.0, 0, 0.0
        return obs, rew.astype(np.float32), done, infos

    def close(self) -> None:
        return None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.venv, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        raise NotImplementedError("env_method: the batched env has no per-env objects")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)

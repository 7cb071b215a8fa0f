"""Batched ``VectorEnv`` of LaneKeep-v0 on the compiled kernel of :mod:`lanekeep_env.kernel`.

:class:`LaneKeepVectorEnv` steps N copies of :class:`lanekeep_env.env.LaneKeepEnv` with one
call of the numba kernel :class:`lanekeep_env.kernel.Batch` per step, the kernel the single
env runs with N = 1: in passes over chunks of 32 envs it does the limits, the exact ZOH
step (each env holds a copy of its step matrix, taken from a table of the distinct ones),
the event walk (curvature and mu steps, speed ramp), the reward, the noisy measurements of
the signal table (:mod:`lanekeep_env.signals`), the observation (each env's last one
shifted by a lag, the new measurements and command in front), termination and the
autoreset (episodes are drawn in the kernel from each env's own PCG64 stream). For large N
the chunks are split into ranges stepped in parallel Python threads (the kernel releases
the GIL; ``parallel_from``, ``threads``).

Seeding: ``reset(seed=s)`` seeds env ``i`` with ``s + i`` (a list seeds each env), exactly as
``LaneKeepEnv.reset(seed=s + i)``; then env ``i`` of the batch follows the same trajectory
as a single env with that seed and the same actions, bit for bit (same kernel).

Autoreset follows gymnasium's ``AutoresetMode.NEXT_STEP``: the step after an episode ended,
that env is reset (its action ignored) and returns the first observation of the new
episode with reward 0 and ``terminated = truncated = False``. ``info`` holds arrays (N,)
of the single env's info keys and ``info["measured"]`` a dict of arrays.

Registered as the ``vector_entry_point`` of ``lanekeep/LaneKeep-v0``::

    gymnasium.make_vec("lanekeep/LaneKeep-v0", num_envs=N, vectorization_mode="vector_entry_point")

:class:`lanekeep_env.sb3_vec_env.SB3VecEnv` adapts it to stable-baselines3 (same-step
reset, ``terminal_observation`` and ``TimeLimit.truncated`` in the infos).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .env import LaneKeepEnv, apply_episode_options, parse_actions
from .kernel import INFO, MODE_NEXT_STEP, MODE_NONE, O_MEAS, O_REW, Batch, seeded_generators
from .observation import ObservationBuilder
from .scenarios import Scenario, get_scenario

__all__ = ["LaneKeepVectorEnv"]


class LaneKeepVectorEnv(VectorEnv):
    """N lane-keeping envs stepped as arrays (see the module docstring).

    Parameters
    ----------
    num_envs : int
        Batch size N >= 1.
    scenario, **overrides
        As for :class:`~lanekeep_env.env.LaneKeepEnv`.
    render_mode : None or "rgb_array"
        Renders env 0 (as the single env does).
    same_step_reset : bool
        Reset finished envs within the same step (stable-baselines3 convention; used by
        :class:`SB3VecEnv`); the final observation is then in ``self.final_obs`` and the
        info of that step (before the resets) in ``self.final_info``.
    parallel_from : int
        From this batch size on, the kernel runs on ``threads`` threads, each stepping a
        range of envs (below, in the calling thread: a threaded step costs some tens of
        microseconds to start).
    threads : int, optional
        Threads of a parallel step (default: the CPUs available to the process).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | Scenario | Mapping[str, Any] = "nominal",
        render_mode: str | None = None,
        *,
        same_step_reset: bool = False,
        parallel_from: int = 2048,
        threads: int | None = None,
        **overrides: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.scenario = sc = get_scenario(scenario, **overrides)
        self.num_envs = n = num_envs
        self.render_mode = render_mode
        self.same_step_reset = bool(same_step_reset)
        if same_step_reset:
            self.metadata = {**self.metadata, "autoreset_mode": AutoresetMode.SAME_STEP}
        self.dt, self.delta_max = sc.dt, sc.delta_max
        self.observation_builder = ObservationBuilder(
            sc.observe, sc.history, sc.command_history, sc.delta_max, sc.dt
        )  # the observation's definition (names, scales, linear_map); the kernel applies it
        proto = LaneKeepEnv(sc)  # the spaces are the single env's
        self.single_action_space = proto.action_space
        self.single_observation_space = proto.observation_space
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._batch = Batch(sc, n, parallel_from=parallel_from, threads=threads)
        self._set_generators([None] * n)
        self._all = np.arange(n, dtype=np.int64)
        self._started = False
        self._render_env: LaneKeepEnv | None = None
        self._renderer = None
        self._last: dict[str, Any] | None = None
        self.final_obs: np.ndarray | None = None
        self.final_info: dict[str, Any] | None = None

    def _set_generators(self, seeds) -> None:
        for i, g in enumerate(seeded_generators(seeds)):
            self._batch.set_state(i, g)

    @property
    def episodes(self) -> list:
        """The current :class:`~lanekeep_env.scenarios.Episode` of each env (built on access)."""
        return [self._batch.episode(i) for i in range(self.num_envs)]

    def _info(self, out: np.ndarray) -> dict[str, Any]:
        # the arrays of info are rows of the fresh output block of this step; the slices
        # have as many rows as names (O_REW = len(INFO)), and zip(strict=True) costs a
        # third of this function (1.3 us of 3.9 at N = 1024)
        info: dict[str, Any] = dict(zip(INFO, out[:O_REW]))  # noqa: B905
        m = self._batch.measured
        info["measured"] = dict(zip(m, out[O_MEAS : O_MEAS + len(m)]))  # noqa: B905
        return info

    # ------------------------------------------------------------------ gym API
    def reset(
        self,
        *,
        seed: int | Sequence[int] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        if seed is not None:
            seeds = (
                [seed + i for i in range(n)] if isinstance(seed, (int, np.integer)) else list(seed)
            )
            if len(seeds) != n:
                raise ValueError(f"seed: expected an int or {n} seeds, got {len(seeds)}")
            self._set_generators(seeds)
        fn = None
        if options:
            apply_episode_options(self._batch.episode(0), options)  # validate once
            fn = lambda i, ep: apply_episode_options(ep, options)  # noqa: E731
        obs, out = self._batch.reset(self._all, fn)
        self._started = True
        self._render_env = None
        self._last = info = self._info(out)
        return obs, info

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        # the batch of the action space (n, 1), or (n,); nothing else is reshaped
        n = self.num_envs
        if (
            type(actions) is np.ndarray
            and actions.dtype.kind == "f"
            and (actions.shape == (n, 1) or actions.shape == (n,))
        ):  # a float array of the batch: the kernel checks that it is finite
            a = actions.reshape(n)
        else:
            a = parse_actions(actions, (n, 1) if np.ndim(actions) == 2 else (n,))
        if not self.same_step_reset:
            obs, out, done = self._batch.step(a, MODE_NEXT_STEP)
        else:  # the finished envs' last step is kept, then they are reset
            obs, out, done = self._batch.step(a, MODE_NONE)
            ended = np.flatnonzero(done[0] | done[1])
            self.final_obs = self.final_info = None
            if len(ended):
                self.final_obs, self.final_info = obs.copy(), self._info(out.copy())
                obs0, out0 = self._batch.reset(ended)
                obs[ended] = obs0[ended]
                rew = out[O_REW, ended]  # this step's reward is kept
                out[:, ended] = out0[:, ended]
                out[O_REW, ended] = rew
        self._last = info = self._info(out)
        return obs, out[O_REW], done[0], done[1], info

    def close_extras(self, **kwargs: Any) -> None:
        self._batch.close()

    def render(self):
        """Env 0 as an RGB frame (replays its current state through the single renderer)."""
        if self.render_mode != "rgb_array":
            return None
        from .render import LaneKeepRenderer

        if self._render_env is None:
            self._render_env = LaneKeepEnv(self.scenario, render_mode="rgb_array")
            self._renderer = LaneKeepRenderer(self._render_env)
        info = self._last
        self._renderer.record(
            {k: (v[0] if not isinstance(v, dict) else None) for k, v in info.items()}
        )
        return self._renderer.frame()

"""Batched numpy ``VectorEnv`` of LaneKeep-v0 and a stable-baselines3 ``VecEnv`` adapter.

:class:`LaneKeepVectorEnv` steps N copies of :class:`lanekeep_env.env.LaneKeepEnv` with one
array operation per quantity: the exact ZOH step matrices of all envs are stacked
(N, 15, 9) and applied by one batched product; noise, limits, reward, termination and the
observation shift register are array operations. The per-episode sampling
(:func:`~lanekeep_env.scenarios.sample_episode`), the event walk
(:class:`~lanekeep_env.scenarios.EpisodeCursor`), the noise draws
(:mod:`lanekeep_env.sensors`), the reward (:func:`~lanekeep_env.reward.step_reward`) and the
observation builder are the single env's own code.

Seeding: ``reset(seed=s)`` seeds env ``i`` with ``s + i`` (a list seeds each env), exactly as
``LaneKeepEnv.reset(seed=s + i)``; then env ``i`` of the batch follows the same trajectory
as a single env with that seed and the same actions (to floating-point rounding of the
batched product, <= 1e-12 relative; identical events, noise and episodes).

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
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .discretize import N_STATES, STEP_OUTPUTS, output_matrix, step_matrix
from .env import LaneKeepEnv, apply_episode_options, initial_state
from .observation import ObservationBuilder
from .reward import step_reward
from .scenarios import EpisodeCursor, Scenario, get_scenario, sample_episode
from .sensors import MEASURED, NOISE_TABLE, block_rows, draw_noise_indices, noise_std

__all__ = ["LaneKeepVectorEnv"]

_OUT = {name: N_STATES + i for i, name in enumerate(STEP_OUTPUTS)}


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
        :class:`SB3VecEnv`); the final observation is then in ``self.final_obs``.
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
            sc.observe, sc.history, sc.command_history, sc.delta_max, sc.dt, n=n
        )
        proto = LaneKeepEnv(sc)  # the spaces are the single env's
        self.single_action_space = proto.action_space
        self.single_observation_space = proto.observation_space
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n)]
        self._obs_idx = [MEASURED.index(s) for s in sc.observe]
        self._std = noise_std(sc)
        self._rows = block_rows(sc)
        self._rate = sc.delta_rate_max * sc.dt
        self._w = (sc.reward_w_dy, sc.reward_w_acc, sc.reward_w_jerk, sc.reward_w_rate)
        nz = N_STATES + 2
        self._G = np.zeros((n, N_STATES + len(STEP_OUTPUTS), nz))
        self._Z = np.zeros((n, nz, 1))
        self._out = np.zeros((n, N_STATES + len(STEP_OUTPUTS), 1))
        self._v, self._mu, self._rho = np.zeros(n), np.zeros(n), np.zeros(n)
        self._delta, self._cmd, self._ay = np.zeros(n), np.zeros(n), np.zeros(n)
        self._k = np.zeros(n, dtype=np.int64)
        self._next = np.zeros(n, dtype=np.int64)  # next step with an event, per env
        self._busy = np.zeros(n, dtype=bool)  # speed ramps: cursor every step
        self._noise_idx = np.zeros((n, self._rows, len(MEASURED)), dtype=np.uint16)
        self._j = np.zeros(n, dtype=np.int64)
        self._meas = np.zeros((n, len(MEASURED)))
        self._ar = np.arange(n)
        self._cursors: list[EpisodeCursor | None] = [None] * n
        self.episodes: list = [None] * n
        self._autoreset = np.zeros(n, dtype=bool)
        self._started = False
        self._render_env: LaneKeepEnv | None = None
        self.final_obs: np.ndarray | None = None

    # ------------------------------------------------------------------ per-env resets
    def _reset_env(self, i: int, options: Mapping[str, Any] | None = None) -> None:
        sc, rng = self.scenario, self._rngs[i]
        ep = apply_episode_options(sample_episode(sc, rng), options)
        self._noise_idx[i] = draw_noise_indices(rng, self._rows)
        self._j[i] = 0
        cur = EpisodeCursor(ep, sc)
        cur.advance(0)
        self.episodes[i], self._cursors[i] = ep, cur
        self._v[i], self._mu[i], self._rho[i] = cur.v, cur.mu, cur.rho
        self._G[i] = step_matrix(cur.v, cur.mu, ep.bandwidth_hz, sc.dt, sc.d_s, sc.d_t)
        x0 = initial_state(ep)
        self._Z[i, :N_STATES, 0] = x0
        self._Z[i, N_STATES:, 0] = 0.0
        self._out[i, :N_STATES, 0] = x0
        self._out[i, N_STATES:, 0] = (
            output_matrix(cur.v, cur.mu, ep.bandwidth_hz, sc.d_s, sc.d_t) @ x0
        )
        self._delta[i] = self._cmd[i] = self._ay[i] = 0.0
        self._k[i] = 0
        self._next[i] = cur.next_step
        self._busy[i] = cur.busy

    def _events(self, idx: np.ndarray) -> None:
        sc = self.scenario
        for i in idx.tolist():
            cur = self._cursors[i]
            if cur.advance(int(self._k[i])):
                ep = self.episodes[i]
                self._G[i] = step_matrix(cur.v, cur.mu, ep.bandwidth_hz, sc.dt, sc.d_s, sc.d_t)
            self._v[i], self._mu[i], self._rho[i] = cur.v, cur.mu, cur.rho
            self._next[i] = cur.next_step

    def _measure(self, rows: np.ndarray | slice, skip: np.ndarray | None = None) -> None:
        """Noisy measurements (MEASURED order) of ``rows`` from the current outputs.

        Envs in ``skip`` (about to be reset) draw no new noise block (their values are
        discarded), so every env's generator sees exactly the single env's draws.
        """
        j = self._j[rows]
        full = j == self._rows
        if skip is not None:
            full &= ~skip
        if np.any(full):
            ids = np.flatnonzero(full) if isinstance(rows, slice) else np.asarray(rows)[full]
            for i in ids.tolist():
                self._noise_idx[i] = draw_noise_indices(self._rngs[i], self._rows)
                self._j[i] = 0
            j = self._j[rows]
        j = np.minimum(j, self._rows - 1)
        ar = self._ar[rows]
        noise = NOISE_TABLE[self._noise_idx[ar, j]] * self._std
        self._j[rows] = j + 1
        out = self._out[rows, :, 0]
        m = self._meas
        m[rows, 0] = out[:, _OUT["dy_S"]] + noise[:, 0]
        m[rows, 1] = out[:, _OUT["dy_T"]] + noise[:, 1]
        m[rows, 2] = out[:, _OUT["r"]] + noise[:, 2]
        m[rows, 3] = self._v[rows] + noise[:, 3]
        m[rows, 4] = self._rho[rows] + noise[:, 4]

    def _info(self) -> dict[str, Any]:
        out = self._out[:, :, 0]
        info: dict[str, Any] = {name: out[:, _OUT[name]].copy() for name in STEP_OUTPUTS}
        info.update(
            delta=self._delta.copy(), delta_cmd=self._cmd.copy(), mu=self._mu.copy(),
            rho_ref=self._rho.copy(), v=self._v.copy(), t=self._k * self.dt,
            measured={name: self._meas[:, i].copy() for i, name in enumerate(MEASURED)},
        )  # fmt: skip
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
            self._rngs = [seeding.np_random(int(s))[0] for s in seeds]
        for i in range(n):
            self._reset_env(i, options)
        self._measure(slice(None))
        y = self._meas[:, self._obs_idx]
        self.observation_builder.reset_rows(slice(None), y)
        self._autoreset[:] = False
        self._started = True
        if self._render_env is not None:
            self._render_env = None
        return self.observation_builder.buffer.astype(np.float32), self._info()

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)[:, 0]
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.isfinite(a)).tolist()
            raise ValueError(f"actions must be finite; non-finite at envs {bad}")
        sc = self.scenario
        resetting = self._autoreset.copy() if not self.same_step_reset else None
        # limits act on the command (same arithmetic as LaneKeepEnv.step)
        cmd = np.clip(a, -1.0, 1.0) * self.delta_max
        prev = self._delta
        d = cmd - prev
        rate = self._rate
        delta = np.where(np.abs(d) <= rate, cmd, prev + np.copysign(rate, d))
        # one batched exact ZOH step for all envs
        Z = self._Z
        Z[:, N_STATES, 0] = delta
        Z[:, N_STATES + 1, 0] = self._rho
        np.matmul(self._G, Z, out=self._out)
        Z[:, :N_STATES] = self._out[:, :N_STATES]
        self._k += 1
        due = (self._k >= self._next) | self._busy
        if due.any():
            self._events(np.flatnonzero(due))
        out = self._out[:, :, 0]
        dy_S, ay_S = out[:, _OUT["dy_S"]], out[:, _OUT["ay_S"]]
        reward = step_reward(
            dy_S, ay_S - self._v * self._v * self._rho, (ay_S - self._ay) / self.dt,
            (delta - prev) / self.dt, *self._w,
        )  # fmt: skip
        self._ay = ay_S.copy()
        self._cmd, self._delta = cmd, delta
        self._measure(slice(None), skip=resetting)
        terminated = np.abs(dy_S) > sc.lane_margin
        truncated = self._k >= sc.episode_steps
        obs = self.observation_builder.push(self._meas[:, self._obs_idx], cmd)
        done = terminated | truncated
        if self.same_step_reset:
            self.final_obs = obs.astype(np.float32) if done.any() else None
            if done.any():
                self._reset_rows(np.flatnonzero(done))
        elif resetting.any():
            idx = np.flatnonzero(resetting)
            self._reset_rows(idx)
            reward[idx] = 0.0
            terminated[idx] = truncated[idx] = False
        info = self._info()
        self._autoreset = terminated | truncated
        return (
            self.observation_builder.buffer.astype(np.float32),
            reward,
            terminated,
            truncated,
            info,
        )

    def _reset_rows(self, idx: np.ndarray) -> None:
        for i in idx.tolist():
            self._reset_env(i)
        self._measure(idx)
        self.observation_builder.reset_rows(idx, self._meas[np.ix_(idx, self._obs_idx)])

    def render(self):
        """Env 0 as an RGB frame (replays its current state through the single renderer)."""
        if self.render_mode != "rgb_array":
            return None
        from .render import LaneKeepRenderer

        if self._render_env is None:
            self._render_env = LaneKeepEnv(self.scenario, render_mode="rgb_array")
            self._renderer = LaneKeepRenderer(self._render_env)
        info = self._info()
        self._renderer.record(
            {k: (v[0] if not isinstance(v, dict) else None) for k, v in info.items()}
        )
        return self._renderer.frame()

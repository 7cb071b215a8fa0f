"""Batched numpy ``VectorEnv`` of LaneKeep-v0 and a stable-baselines3 ``VecEnv`` adapter.

:class:`LaneKeepVectorEnv` steps N copies of :class:`lanekeep_env.env.LaneKeepEnv` with one
array operation per quantity: the exact ZOH step matrices of all envs are stacked
(N, 15, 9) and applied by one batched product; noise, limits, reward, termination and the
observation shift register are array operations. Autoresets are batched: each resetting
env draws its episode (:func:`~lanekeep_env.scenarios.sample_episode`) and its noise block
from its own generator, then all their tables and matrices are set in one pass; the event
walk of :class:`~lanekeep_env.scenarios.EpisodeCursor` runs on per-env event arrays. The
episode sampling, the noise draws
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
from .env import LaneKeepEnv, apply_episode_options
from .observation import ObservationBuilder
from .reward import step_reward
from .scenarios import Scenario, get_scenario, ramp_speed, sample_episode
from .sensors import MEASURED, NOISE_TABLE, block_rows, draw_noise_indices, noise_std

__all__ = ["LaneKeepVectorEnv"]

_OUT = {name: N_STATES + i for i, name in enumerate(STEP_OUTPUTS)}
_NEVER = 1 << 62  # step of a padding event (never reached)
_DYCG = 3  # state index of dy_CG


def _event_table(events: list, width: int) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, values)`` arrays (len(events), width) of event lists, ``_NEVER`` padded."""
    t = np.full((len(events), width), _NEVER, dtype=np.int64)
    x = np.zeros((len(events), width))
    for r, ev in enumerate(events):
        if ev:
            k, val = zip(*ev, strict=True)
            t[r, : len(ev)] = k
            x[r, : len(ev)] = val
    return t, x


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
        self._busy = np.zeros(n, dtype=bool)  # speed ramps: events every step
        # per-env episode tables (the EpisodeCursor walk as arrays)
        self._v0, self._accel = np.zeros(n), np.zeros(n)
        self._a_start = np.zeros(n, dtype=np.int64)
        self._a_end = np.zeros(n, dtype=np.int64)
        self._bw = np.zeros(n)
        self._rho_t = np.full((n, 1), _NEVER, dtype=np.int64)  # event steps, _NEVER padded
        self._rho_x = np.zeros((n, 1))
        self._mu_t = np.full((n, 1), _NEVER, dtype=np.int64)
        self._mu_x = np.zeros((n, 1))
        self._ir = np.zeros(n, dtype=np.int64)
        self._imu = np.zeros(n, dtype=np.int64)
        self._mats: dict[tuple[float, float, float], tuple[np.ndarray, np.ndarray]] = {}
        self._noise_idx = np.zeros((n, self._rows, len(MEASURED)), dtype=np.uint16)
        self._j = np.zeros(n, dtype=np.int64)
        self._meas = np.zeros((n, len(MEASURED)))
        self._ar = np.arange(n)
        self.episodes: list = [None] * n
        self._autoreset = np.zeros(n, dtype=bool)
        self._started = False
        self._render_env: LaneKeepEnv | None = None
        self.final_obs: np.ndarray | None = None

    # ------------------------------------------------------------------ batched resets
    def _matrices(self, v: float, mu: float, bw: float) -> tuple[np.ndarray, np.ndarray]:
        """``(G, C[:, dy_CG])`` of :func:`step_matrix` / :func:`output_matrix` (memoized)."""
        key = (v, mu, bw)
        m = self._mats.get(key)
        if m is None:
            sc = self.scenario
            G = step_matrix(v, mu, bw, sc.dt, sc.d_s, sc.d_t)
            C = output_matrix(v, mu, bw, sc.d_s, sc.d_t)
            if len(self._mats) >= 65536:
                self._mats.clear()
            m = self._mats[key] = (G, np.ascontiguousarray(C[:, _DYCG]))
        return m

    def _set_matrices(self, idx: np.ndarray) -> None:
        v, mu, bw = self._v[idx].tolist(), self._mu[idx].tolist(), self._bw[idx].tolist()
        self._G[idx] = [self._matrices(*key)[0] for key in zip(v, mu, bw, strict=True)]

    def _grow(self, name: str, width: int) -> None:
        t, x = getattr(self, f"_{name}_t"), getattr(self, f"_{name}_x")
        if width > t.shape[1]:
            n = self.num_envs
            t2 = np.full((n, width), _NEVER, dtype=np.int64)
            x2 = np.zeros((n, width))
            t2[:, : t.shape[1]], x2[:, : x.shape[1]] = t, x
            setattr(self, f"_{name}_t", t2)
            setattr(self, f"_{name}_x", x2)

    def _reset_rows(self, idx: np.ndarray, options: Mapping[str, Any] | None = None) -> None:
        """Start new episodes in the envs ``idx`` (in one batch).

        Each env draws from its own generator exactly what ``LaneKeepEnv.reset`` draws (the
        episode's uniforms, then a noise block), so env ``i`` gets the single env's episode.
        """
        sc, rows = self.scenario, self._rows
        n_raw = (rows * len(MEASURED) + 3) // 4  # as draw_noise_indices
        ids = idx.tolist()
        raw = np.empty((len(ids), n_raw), dtype=np.uint64)
        eps = []
        for r, i in enumerate(ids):
            rng = self._rngs[i]
            ep = sample_episode(sc, rng)
            if options:
                ep = apply_episode_options(ep, options)
            raw[r] = rng.bit_generator.random_raw(n_raw)
            eps.append(ep)
            self.episodes[i] = ep
        self._noise_idx[idx] = raw.view(np.uint16)[:, : rows * len(MEASURED)].reshape(
            len(ids), rows, len(MEASURED)
        )
        self._j[idx] = 0
        self._v0[idx] = self._v[idx] = [ep.v0 for ep in eps]
        self._mu[idx] = [ep.mu0 for ep in eps]
        self._bw[idx] = [ep.bandwidth_hz for ep in eps]
        self._accel[idx] = [ep.accel for ep in eps]
        self._a_start[idx] = [ep.accel_start for ep in eps]
        self._a_end[idx] = [ep.accel_end for ep in eps]
        self._busy[idx] = self._accel[idx] != 0.0
        self._rho[idx] = 0.0
        for name, evs in (("rho", [ep.rho_events for ep in eps]),
                          ("mu", [ep.mu_events for ep in eps])):  # fmt: skip
            self._grow(name, max(map(len, evs)) + 1)
            t, x = _event_table(evs, getattr(self, f"_{name}_t").shape[1])
            getattr(self, f"_{name}_t")[idx] = t
            getattr(self, f"_{name}_x")[idx] = x
        self._ir[idx] = self._imu[idx] = 0
        self._k[idx] = 0
        self._advance(idx)  # events of step 0 (EpisodeCursor.advance(0))
        self._set_matrices(idx)
        dy0 = np.array([ep.dy0 for ep in eps])
        c = np.array(
            [self._matrices(*key)[1] for key in zip(self._v[idx].tolist(), self._mu[idx].tolist(),
                                                     self._bw[idx].tolist(), strict=True)]
        )  # fmt: skip
        self._Z[idx] = 0.0
        self._Z[idx, _DYCG, 0] = dy0
        self._out[idx] = 0.0
        self._out[idx, _DYCG, 0] = dy0
        self._out[idx, N_STATES:, 0] = c * dy0[:, None]  # C x0, x0 = dy0 e_dyCG
        self._delta[idx] = self._cmd[idx] = self._ay[idx] = 0.0

    def _advance(self, idx: np.ndarray) -> np.ndarray:
        """:meth:`EpisodeCursor.advance` of the envs ``idx`` at their steps ``self._k``.

        Returns the envs whose plant matrices change (a mu event or a new ramp speed).
        """
        k = self._k[idx]
        changed = np.zeros(len(idx), dtype=bool)
        for name in ("rho", "mu"):
            t_all, x_all = getattr(self, f"_{name}_t"), getattr(self, f"_{name}_x")
            ptr = self._ir if name == "rho" else self._imu
            val = self._rho if name == "rho" else self._mu
            while True:
                p = ptr[idx]
                hit = t_all[idx, p] <= k
                if not hit.any():
                    break
                h = idx[hit]
                val[h] = x_all[h, p[hit]]
                ptr[h] += 1
                if name == "mu":
                    changed |= hit
        ramp = self._busy[idx] & (self._a_start[idx] <= k) & (k <= self._a_end[idx])
        if ramp.any():
            b = idx[ramp]
            t = (np.minimum(k[ramp], self._a_end[b]) - self._a_start[b]) * self.scenario.dt
            v = ramp_speed(self._v0[b], self._accel[b], t, self.scenario)
            changed[ramp] |= v != self._v[b]
            self._v[b] = v
        self._next[idx] = np.minimum(
            self._rho_t[idx, self._ir[idx]], self._mu_t[idx, self._imu[idx]]
        )
        return idx[changed]

    def _events(self, idx: np.ndarray) -> None:
        changed = self._advance(idx)
        if len(changed):
            self._set_matrices(changed)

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
        self._j[rows] = j + 1
        flat = self._noise_idx.reshape(-1, len(MEASURED))  # (n * rows, 5) view
        noise = NOISE_TABLE.take(flat[self._ar[rows] * self._rows + j])
        noise *= self._std
        out = self._out[rows, N_STATES:, 0]
        m = noise  # true + noise, in place (MEASURED order: dy_S dy_T r v rho_ref)
        m[:, :2] = out[:, _OUT["dy_S"] - N_STATES : _OUT["dy_T"] - N_STATES + 1] + m[:, :2]
        m[:, 2] = out[:, _OUT["r"] - N_STATES] + m[:, 2]
        m[:, 3] = self._v[rows] + m[:, 3]
        m[:, 4] = self._rho[rows] + m[:, 4]
        self._meas[rows] = m

    def _info(self) -> dict[str, Any]:
        # one copy per block; the arrays of info are rows of these fresh blocks
        out = self._out[:, N_STATES:, 0].T.copy()
        info: dict[str, Any] = dict(zip(STEP_OUTPUTS, out, strict=True))
        info.update(
            delta=self._delta.copy(), delta_cmd=self._cmd.copy(), mu=self._mu.copy(),
            rho_ref=self._rho.copy(), v=self._v.copy(), t=self._k * self.dt,
            measured=dict(zip(MEASURED, self._meas.T.copy(), strict=True)),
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
        self._reset_rows(self._ar, options)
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
                self._restart(np.flatnonzero(done))
        elif resetting.any():
            idx = np.flatnonzero(resetting)
            self._restart(idx)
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

    def _restart(self, idx: np.ndarray) -> None:
        """Autoreset of the envs ``idx``: new episodes, first measurements and observations."""
        self._reset_rows(idx)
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

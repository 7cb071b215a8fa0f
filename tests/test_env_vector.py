"""The batched vector env: same trajectories as N single envs, gymnasium and SB3 interfaces."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import lanekeep_env  # noqa: F401
from lanekeep_env.env import LaneKeepEnv
from lanekeep_env.vector_env import LaneKeepVectorEnv

SHORT = dict(episode_steps=120, event_time_range=(0.2, 2.0))


@pytest.mark.parametrize(
    ("scenario", "n"), [("nominal", 5), ("extreme", 5), ("train", 5), ("train", 70)]
)
def test_vector_equals_single_envs_step_for_step(scenario: str, n: int) -> None:
    """Includes autoresets (NEXT_STEP), exhausted noise blocks, mu steps and speed ramps.

    70 envs: a full chunk of the kernel (64 envs, its vectorized loops) and a part chunk
    (6 envs, the env-by-env copies)."""
    venv = gym.make_vec(
        "lanekeep/LaneKeep-v0",
        num_envs=n,
        vectorization_mode="vector_entry_point",
        scenario=scenario,
        **SHORT,
    )
    assert isinstance(venv, LaneKeepVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    singles = [LaneKeepEnv(scenario, **SHORT) for _ in range(n)]
    obs_v, info_v = venv.reset(seed=7)
    for i, e in enumerate(singles):
        o, info = e.reset(seed=7 + i)
        np.testing.assert_array_equal(o, obs_v[i])
        assert info["measured"]["dy_S"] == info_v["measured"]["dy_S"][i]
    rng = np.random.default_rng(0)
    auto, resets = [False] * n, 0
    for _ in range(300):
        a = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        obs_v, rew_v, term_v, trunc_v, info_v = venv.step(a)
        assert venv.observation_space.contains(obs_v)
        for i, e in enumerate(singles):
            if auto[i]:
                o, info = e.reset()
                r, te, tr = 0.0, False, False
                resets += 1
            else:
                o, r, te, tr, info = e.step(a[i])
            auto[i] = te or tr
            np.testing.assert_array_equal(o, obs_v[i])
            assert (r, te, tr) == (rew_v[i], term_v[i], trunc_v[i])
            for key in ("dy_S", "ay_S", "delta", "mu", "v", "rho_ref"):
                assert info[key] == info_v[key][i], key
            for key, val in info["measured"].items():
                assert val == info_v["measured"][key][i], key
    assert resets >= 2 * n  # autoresets happened (terminations and truncations)


def test_threads_step_as_one_thread() -> None:
    """Two threads, each stepping its range of chunks, give the one-thread batch bit for bit
    (600 envs: 10 chunks, the last one partial)."""
    n, rng = 600, np.random.default_rng(3)
    one = LaneKeepVectorEnv(n, "train", threads=1, **SHORT)
    two = LaneKeepVectorEnv(n, "train", parallel_from=512, threads=2, **SHORT)
    assert (one._batch.threads, two._batch.threads) == (1, 2)
    for a, b in zip(one.reset(seed=5), two.reset(seed=5), strict=True):
        np.testing.assert_equal(a, b)
    ended = 0
    for _ in range(150):
        act = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        out1, out2 = one.step(act), two.step(act)
        for a, b in zip(out1, out2, strict=True):
            np.testing.assert_equal(a, b)
        ended += int(np.sum(out1[2] | out1[3]))
    assert ended > n  # autoresets in both


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_steps_no_env(bad: float) -> None:
    """A non-finite action, in either thread's range of chunks, raises before any env is
    stepped: the state is unchanged, and the batch then steps as a twin that never saw the
    bad action."""
    n, rng = 600, np.random.default_rng(4)
    venv = LaneKeepVectorEnv(n, "train", parallel_from=512, threads=2, **SHORT)
    twin = LaneKeepVectorEnv(n, "train", parallel_from=512, threads=2, **SHORT)
    assert venv._batch.threads == 2
    venv.reset(seed=1), twin.reset(seed=1)
    for _ in range(20):  # past some ends of episodes (autoresets pending)
        act = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        venv.step(act), twin.step(act)
    b = venv._batch
    before = [x.copy() for x in (b.f, b.i, b.ring, b.ci)]
    for i in (3, n - 2):  # in the first and in the second thread's chunks
        act = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        act[i] = bad
        with pytest.raises(ValueError, match=f"finite.*at env indices \\[{i}\\]"):
            venv.step(act)
        after = [x.copy() for x in (b.f, b.i, b.ring, b.ci)]
        for x, y in zip(before, after, strict=True):
            np.testing.assert_array_equal(x, y)
    for _ in range(30):
        act = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        for x, y in zip(venv.step(act), twin.step(act), strict=True):
            np.testing.assert_equal(x, y)


def test_vector_nan_action_and_bad_num_envs() -> None:
    venv = LaneKeepVectorEnv(3)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.array([[0.0], [np.nan], [0.0]], np.float32))
    with pytest.raises(ValueError, match="num_envs"):
        LaneKeepVectorEnv(0)


def test_sb3_adapter_resets_in_the_same_step() -> None:
    """Same-step resets, terminal observations and Monitor-like episode records (return,
    length, peak |dy_S| over the steps) against single envs."""
    from stable_baselines3 import PPO

    from lanekeep_env.sb3_vec_env import SB3VecEnv

    n = 3
    venv = SB3VecEnv(n, "nominal", seed=4, **SHORT)
    singles = [LaneKeepEnv("nominal", **SHORT) for _ in range(n)]
    obs = venv.reset()
    for i, e in enumerate(singles):
        np.testing.assert_array_equal(obs[i], e.reset(seed=4 + i)[0])
    rng = np.random.default_rng(1)
    n_done, n_term = 0, 0
    ret, length, peak = [0.0] * n, [0] * n, [0.0] * n
    for _ in range(250):
        a = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        obs, rew, done, infos = venv.step(a)
        for i, e in enumerate(singles):
            o, r, te, tr, info = e.step(a[i])
            assert rew[i] == np.float32(r) and done[i] == (te or tr)
            ret[i], length[i] = ret[i] + r, length[i] + 1
            peak[i] = max(peak[i], abs(info["dy_S"]))
            if te or tr:
                n_done, n_term = n_done + 1, n_term + te
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] == (tr and not te)
                ep = infos[i]["episode"]
                assert (ep["r"], ep["l"]) == (round(ret[i], 6), length[i])
                assert ep["peak_dy_S_m"] == peak[i]
                ret[i], length[i], peak[i] = 0.0, 0, 0.0
                o, _ = e.reset()
            else:
                assert "episode" not in infos[i]
            np.testing.assert_array_equal(obs[i], o)
    assert n_done >= n and n_term >= 1  # the peak of a departure is its last step's
    model = PPO(
        "MlpPolicy",
        SB3VecEnv(4, "train", seed=0, **SHORT),
        n_steps=16,
        batch_size=32,
        n_epochs=1,
        seed=0,
        device="cpu",
    )
    model.learn(512)
    assert model.ep_info_buffer and all(ep["l"] <= 120 for ep in model.ep_info_buffer)


def test_batched_reset_with_options_equals_single_envs() -> None:
    """Batched episode tables: options, mu/rho events, a ramp from step 0, table growth."""
    n = 4
    opts = dict(
        rho_events=((3, 0.002), (5, -0.001), (9, 0.0), (12, 0.001)),
        mu_events=((10, 0.6), (10, 0.7), (13, 0.9)),
        accel=-4.0,
        accel_start=0,
        accel_end=6,
    )
    venv = LaneKeepVectorEnv(n, "train", **SHORT)
    singles = [LaneKeepEnv("train", **SHORT) for _ in range(n)]
    obs_v, info_v = venv.reset(seed=11, options=opts)
    for i, e in enumerate(singles):
        o, info = e.reset(seed=11 + i, options=opts)
        np.testing.assert_array_equal(o, obs_v[i])
        assert venv.episodes[i] == e.episode
        assert info["v"] == info_v["v"][i] and info["mu"] == info_v["mu"][i]
    rng = np.random.default_rng(2)
    for _ in range(15):
        a = rng.uniform(-0.3, 0.3, (n, 1)).astype(np.float32)
        obs_v, rew_v, _, _, info_v = venv.step(a)
        for i, e in enumerate(singles):
            o, r, _, _, info = e.step(a[i])
            np.testing.assert_array_equal(o, obs_v[i])
            assert r == rew_v[i]
            for key in ("v", "mu", "rho_ref", "dy_S", "ay_S"):
                assert info[key] == info_v[key][i], key


def test_single_env_fast_step_survives_matrix_table_growth() -> None:
    """The single env's step (the compiled step's entry point, bound to the matrix table it
    saw) equals the batched env's while the table grows past its first allocation."""
    kw = dict(episode_steps=5, event_time_range=(0.02, 0.08), mu_steps=(0, 2))
    single = LaneKeepEnv("train", **kw)
    venv = LaneKeepVectorEnv(1, "train", **kw)
    o, _ = single.reset(seed=3)
    ov, _ = venv.reset(seed=3)
    first_table = single._batch.table.P
    rng = np.random.default_rng(1)
    for _ in range(600):
        a = rng.uniform(-1, 1, (1, 1)).astype(np.float32)
        o, r, te, tr, _ = single.step(a[0])
        ov, rv, tev, trv, _ = venv.step(a)
        np.testing.assert_array_equal(o, ov[0])
        assert (r, te, tr) == (rv[0], tev[0], trv[0])
        if te or tr:
            o, _ = single.reset()
            ov, _, _, _, _ = venv.step(a)  # the vector env's autoreset step
            np.testing.assert_array_equal(o, ov[0])
    assert single._batch.table.P is not first_table  # the table was reallocated

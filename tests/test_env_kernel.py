"""The compiled kernel against the Python references of tests/reference_env.py: its PCG64 is
numpy's, its episodes are sample_episode's, its noise is draw_noise_indices' blocks, its
speed ramp is Episode.speed; the matrix table prunes safely; its layout is the tables'."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from gymnasium.utils import seeding
from reference_env import draw_noise_indices, sample_episode

from lanekeep_env.env import LaneKeepEnv
from lanekeep_env.kernel import (
    K_NRAW,
    K_WM,
    K_WR,
    Batch,
    _next64,
    _skip,
    _uniform,
    seeded_generators,
)
from lanekeep_env.scenarios import SCENARIOS, get_scenario
from lanekeep_env.sensors import NOISE_TABLE, block_rows
from lanekeep_env.signals import measured, noise_std
from lanekeep_env.vector_env import LaneKeepVectorEnv

MEASURED = measured()
M = len(MEASURED)


def _batch_of(gen: np.random.Generator) -> Batch:
    b = Batch(get_scenario("nominal"), 1)
    b.set_state(0, gen)
    return b


def test_pcg64_port_draws_what_numpy_draws() -> None:
    ref = seeding.np_random(123)[0]
    b = _batch_of(seeding.np_random(123)[0])
    raw = [int(_next64(b.rng, 0)) for _ in range(50)]
    assert raw == ref.bit_generator.random_raw(50).tolist()
    u = [_uniform(b.rng, 0) for _ in range(50)]
    assert u == ref.random(50).tolist()
    for delta in (0, 1, 7, 1000, int(b.ci[K_NRAW])):  # the table's range (a noise block)
        _skip(b.rng, 0, b.ci, delta)
        ref.bit_generator.advance(delta)
        assert int(_next64(b.rng, 0)) == int(ref.bit_generator.random_raw())
    # write-back into a numpy generator continues the same stream
    g = seeding.np_random(0)[0]
    b.store_state(0, g)
    assert g.bit_generator.random_raw(3).tolist() == ref.bit_generator.random_raw(3).tolist()


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_kernel_episodes_equal_sample_episode(name: str) -> None:
    """Several consecutive episodes per seed: the stream skips the unused noise blocks."""
    sc = SCENARIOS[name]
    rows = block_rows(sc)
    for seed in range(8):
        env = LaneKeepEnv(sc)
        ref = seeding.np_random(seed)[0]
        env.reset(seed=seed)
        for _ in range(3):
            assert env.episode == sample_episode(sc, ref)
            draw_noise_indices(ref, rows, M)  # the episode's noise block
            for _ in range(seed * 7):  # use part of the block
                env.step(np.zeros(1, np.float32))
            env.reset()


def test_noise_is_the_block_scheme_across_a_refill() -> None:
    """Episode of 1100 steps (noise blocks of 1024 rows): two blocks, then a new episode."""
    sc = get_scenario("nominal", roads=("straight",), episode_steps=1100)
    std = noise_std(sc)
    env = LaneKeepEnv(sc)
    ref = seeding.np_random(5)[0]
    _, info = env.reset(seed=5)
    eps = [sample_episode(sc, ref)]
    idx = np.vstack([draw_noise_indices(ref, 1024, M), draw_noise_indices(ref, 1024, M)])
    infos = [info]
    trunc = False
    while not trunc:
        *_, trunc, info = env.step(np.zeros(1, np.float32))
        infos.append(info)
    assert len(infos) == 1101
    _, info = env.reset()
    eps.append(sample_episode(sc, ref))
    idx = np.vstack([idx[:1101], draw_noise_indices(ref, 1024, M)[:1]])
    infos.append(info)
    assert env.episode == eps[1]
    true_of = {"dy_S": "dy_S", "dy_T": "dy_T", "r": "r", "v": "v", "rho_ref": "rho_ref"}
    for k, info in enumerate(infos):
        for s, name in enumerate(MEASURED):
            expected = info[true_of[name]] + NOISE_TABLE[idx[k, s]] * std[s]
            assert info["measured"][name] == expected, (k, name)


def test_np_random_is_synchronised_with_the_kernel() -> None:
    sc = get_scenario("train")
    env = LaneKeepEnv(sc)
    env.reset(seed=9)
    for _ in range(10):
        env.step(np.zeros(1, np.float32))
    ref = seeding.np_random(9)[0]
    sample_episode(sc, ref)
    ref.bit_generator.random_raw((11 * len(MEASURED) + 3) // 4)  # 11 noise rows drawn
    assert env.np_random.bit_generator.state == ref.bit_generator.state
    # the next reset continues from np_random's state (here after a draw made from it)
    env.np_random.random()
    env.reset()
    ref.random()
    assert env.episode == sample_episode(sc, ref)


def test_speed_ramp_equals_episode_speed() -> None:
    env = LaneKeepEnv("extreme")
    env.reset(seed=2, options=dict(accel=3.3, accel_start=4, accel_end=90))
    ep, sc = env.episode, env.scenario
    vs = [env.step(np.zeros(1, np.float32))[4]["v"] for _ in range(120)]
    assert vs == [float(ep.speed(k, sc)) for k in range(1, 121)]
    assert vs[-1] > vs[0]


def test_pruned_matrix_table_keeps_vector_equal_to_single() -> None:
    n, kw = 4, dict(episode_steps=60, event_time_range=(0.1, 1.0))
    venv = LaneKeepVectorEnv(n, "train", **kw)
    venv._batch.table._LIMIT = 3  # prune at nearly every new key
    singles = [LaneKeepEnv("train", **kw) for _ in range(n)]
    obs_v, _ = venv.reset(seed=1)
    for i, e in enumerate(singles):
        e.reset(seed=1 + i)
    auto = [False] * n
    rng = np.random.default_rng(3)
    for _ in range(150):
        a = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        obs_v, rew_v, *_ = venv.step(a)
        for i, e in enumerate(singles):
            if auto[i]:
                o, _ = e.reset()
                r = 0.0
                auto[i] = False
            else:
                o, r, te, tr, _ = e.step(a[i])
                auto[i] = te or tr
            np.testing.assert_array_equal(o, obs_v[i])
            assert r == rew_v[i]
    assert venv._batch.table.count <= 3 + n


def test_packed_step_record_is_the_state_rows_of_step_matrix() -> None:
    """The kernel's record holds exactly the nonzero entries of the ZOH state rows (the
    rest is exactly zero) and the ay_S row of C; a matrix without that structure is refused."""
    from lanekeep_env.discretize import N_STATES, output_matrix, step_matrix
    from lanekeep_env.kernel import P_AY, PACK_COLS, pack_step

    for v, mu, bw in ((10.0, 0.5, 5.0), (37.0, 1.0, 10.0)):
        G, C = step_matrix(v, mu, bw, 0.02, 16.9, 2.84), output_matrix(v, mu, bw, 16.9, 2.84)
        rec = pack_step(G, C, 16.9, 2.84)
        rebuilt = np.zeros((N_STATES, N_STATES + 2))
        p = 0
        for r, cols in enumerate(PACK_COLS):
            rebuilt[r, list(cols)] = rec[p : p + len(cols)]
            p += len(cols)
        np.testing.assert_array_equal(rebuilt, G[:N_STATES])
        assert rec[P_AY : P_AY + 3].tolist() == C[6, [0, 1, 4]].tolist()
        bad = G.copy()
        bad[4, 0] = 1e-30  # the actuator would see beta
        with pytest.raises(RuntimeError, match="row 4"):
            pack_step(bad, C, 16.9, 2.84)
        with pytest.raises(RuntimeError, match="output matrix"):
            pack_step(G, C, 1.96, 2.84)  # C of d_s = 16.9 is not the map with d_s = 1.96


def test_widened_event_columns_keep_every_episode() -> None:
    """Reset options with more events than the columns hold widen the rows of all envs;
    the other envs' episodes (and the option's) read back unchanged."""
    b = Batch(get_scenario("train"), 3)
    for i, g in enumerate(seeded_generators([4, 5, 6])):
        b.set_state(i, g)
    b.reset(np.arange(3, dtype=np.int64))
    before = [b.episode(i) for i in range(3)]
    wr, wm = int(b.ci[K_WR]), int(b.ci[K_WM])
    many = dataclasses.replace(
        before[1],
        rho_events=tuple((5 + j, 1e-3) for j in range(wr + 2)),
        mu_events=tuple((7 + j, 0.6) for j in range(wm + 1)),
    )
    b.set_episode(1, many)
    assert int(b.ci[K_WR]) == wr + 3 and int(b.ci[K_WM]) == wm + 2
    assert [b.episode(i) for i in range(3)] == [before[0], many, before[2]]

"""The signal table is the one place a sensor is defined: a lateral accelerometer added as
one entry (its plant output ay_S exists) is measured by the env and the vector env with its
noise, observed with its scale, read by a controller through the audit's input sets, and
a policy trains on it; outside the ``with`` block the table is back to its five signals."""

from __future__ import annotations

from contextlib import ExitStack

import control as ct
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env
from reference_env import draw_noise_indices, sample_episode

from lanekeep_env.controller import SIGNALS, LTIController
from lanekeep_env.env import LaneKeepEnv
from lanekeep_env.sensors import NOISE_TABLE, block_rows
from lanekeep_env.signals import Signal, add_signal, measured, noise_std, signal
from lanekeep_env.vector_env import LaneKeepVectorEnv

ACCEL = Signal(
    "ay_S", "m/s^2", "lateral accelerometer at S [m/s^2]", 0.05, 0.0, 2.0, "ay_S", "feedback"
)
OBSERVE = ("dy_S", "r", "v", "rho_ref", "ay_S")
BASE = ("dy_S", "dy_T", "r", "v", "rho_ref")


def test_the_table_is_the_five_signals() -> None:
    assert measured() == BASE
    assert tuple(SIGNALS) == BASE
    assert [signal(s).role for s in BASE] == [
        "feedback",
        "feedback",
        "feedback",
        "scheduling",
        "feedforward",
    ]
    with pytest.raises(ValueError, match="dy_X"):
        signal("dy_X")
    with pytest.raises(ValueError, match="scale of s"):
        Signal("s", "m", "", 0.0, 0.0, 0.0, "dy_S", "feedback")
    with pytest.raises(ValueError, match="role of s"):
        Signal("s", "m", "", 0.0, 0.0, 1.0, "dy_S", "loop")


def test_a_source_that_is_not_an_info_row_is_named() -> None:
    with add_signal(Signal("gps", "m", "", 0.1, 0.0, 1.0, "y_gps", "feedback")):
        with pytest.raises(ValueError, match="gps"):
            LaneKeepEnv("nominal")


def test_an_added_sensor_is_measured_observed_and_audited() -> None:
    with add_signal(ACCEL):
        assert measured() == (*BASE, "ay_S") and "ay_S" in SIGNALS
        sc_env = LaneKeepEnv("nominal", observe=OBSERVE)
        sc = sc_env.scenario
        M = len(measured())
        # the noise: the block scheme of the reference with six signals per sample
        ref = seeding.np_random(7)[0]
        _, info = sc_env.reset(seed=7)
        assert sc_env.episode == sample_episode(sc, ref)
        idx = draw_noise_indices(ref, block_rows(sc), M)
        infos, obs = [info], []
        for _ in range(40):
            o, _, _, _, info = sc_env.step(np.array([0.2], np.float32))
            infos.append(info)
            obs.append(o)
        std = [signal(s).noise if s == "ay_S" else getattr(sc, f"noise_{s}") for s in measured()]
        for k, info in enumerate(infos):
            for j, name in enumerate(measured()):
                expected = info[signal(name).source] + NOISE_TABLE[idx[k, j]] * std[j]
                assert info["measured"][name] == expected, (k, name)
        # the observation: ay_S[k] is (measured - 0) / 2.0, in float32
        b = sc_env.observation_builder
        j = b.names.index("ay_S[k]")
        assert b.scales[j] == 2.0
        assert obs[-1][j] == np.float32(infos[-1]["measured"]["ay_S"] / 2.0)
        assert np.any(np.asarray(infos[-1]["measured"]["ay_S"]) != 0.0)
        check_env(LaneKeepEnv("nominal", observe=OBSERVE), skip_render_check=True)
        # the vector env measures it as the single envs do
        venv = LaneKeepVectorEnv(2, "nominal", observe=OBSERVE)
        o_v, i_v = venv.reset(seed=7)
        single = LaneKeepEnv("nominal", observe=OBSERVE)
        o_s, i_s = single.reset(seed=8)
        np.testing.assert_array_equal(o_v[1], o_s)
        assert i_v["measured"]["ay_S"][1] == i_s["measured"]["ay_S"]
        # a controller reading it: the audit closes the loop through ay_S (plant output)
        from lanekeep_env.loop_analysis import closed_loop_at
        from studies.audit import audit_point

        def lead(k_ay: float) -> LTIController:
            # delta = -(0.8 s + 1.6) / (0.1 s + 1) dy_S - k_ay ay_S
            K = ct.ss(ct.tf([[[-0.8, -1.6], [-k_ay]]], [[[0.1, 1.0], [1.0]]]))
            return LTIController("acc", ("dy_S", "ay_S"), lambda v: K)

        c = lead(0.01)
        assert c.lti_inputs == ("dy_S", "ay_S")
        assert closed_loop_at(c, 25.0, 1.0, 8.0).feedback_inputs == ("dy_S", "ay_S")
        with_ay, without = audit_point(c, 25.0, 1.0, 8.0), audit_point(lead(0.0), 25.0, 1.0, 8.0)
        assert np.isfinite(with_ay.phase_margin_deg) and np.isfinite(without.phase_margin_deg)
        assert with_ay.phase_margin_deg != without.phase_margin_deg
    assert measured() == BASE and "ay_S" not in SIGNALS


def test_ten_signals_are_drawn_as_the_reference_draws_them() -> None:
    """Ten measured signals need up to three new raw draws a step (40 bits more than eight
    16-bit quarters): the single env (the kernel's env-by-env loops) draws the reference's
    noise blocks, and a batch of 70 (a chunk of 64 in vectorized loops, one of 6) measures
    as 70 single envs, through autoresets."""
    sources = ("dy_S", "dy_T", "r", "ay_S", "dy_CG")
    extra = [
        Signal(f"x{k}", "m", f"extra sensor {k}", 0.01 * (k + 1), 0.0, 1.0, src, "feedback")
        for k, src in enumerate(sources)
    ]
    kw = dict(episode_steps=60, event_time_range=(0.2, 1.0))
    with ExitStack() as stack:
        for sig in extra:
            stack.enter_context(add_signal(sig))
        names = measured()
        assert len(names) == 10
        env = LaneKeepEnv("nominal", **kw)
        sc = env.scenario
        ref = seeding.np_random(11)[0]
        _, info = env.reset(seed=11)
        assert env.episode == sample_episode(sc, ref)
        idx = draw_noise_indices(ref, block_rows(sc), len(names))
        infos = [info]
        for _ in range(40):
            infos.append(env.step(np.array([0.05], np.float32))[4])
        std = noise_std(sc, names)
        for k, info in enumerate(infos):
            for j, name in enumerate(names):
                expected = info[signal(name).source] + NOISE_TABLE[idx[k, j]] * std[j]
                assert info["measured"][name] == expected, (k, name)
        n, rng = 70, np.random.default_rng(2)
        venv = LaneKeepVectorEnv(n, "nominal", **kw)
        singles = [LaneKeepEnv("nominal", **kw) for _ in range(n)]
        _, i_v = venv.reset(seed=20)
        i_s = [e.reset(seed=20 + i)[1] for i, e in enumerate(singles)]
        auto, resets = [False] * n, 0
        for _ in range(130):
            for i in range(n):
                for name in names:
                    assert i_v["measured"][name][i] == i_s[i]["measured"][name], (i, name)
            a = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
            i_v = venv.step(a)[4]
            for i, e in enumerate(singles):
                if auto[i]:
                    i_s[i] = e.reset()[1]
                    resets += 1
                    auto[i] = False
                else:
                    _, _, t1, t2, i_s[i] = e.step(a[i])
                    auto[i] = t1 or t2
        assert resets >= n
    assert measured() == BASE


def test_a_policy_trains_on_an_added_sensor() -> None:
    from stable_baselines3 import PPO

    with add_signal(ACCEL):
        env = LaneKeepEnv("nominal", observe=OBSERVE, history=1, command_history=1)
        assert env.observation_space.shape == (len(OBSERVE) * 2 + 1,)
        model = PPO(
            "MlpPolicy",
            env,
            n_steps=32,
            batch_size=32,
            n_epochs=1,
            seed=0,
            device="cpu",
            policy_kwargs=dict(net_arch=[8]),
        )
        before = [p.detach().clone() for p in model.policy.parameters()]
        model.learn(total_timesteps=32)
        after = list(model.policy.parameters())
        assert any(
            not np.array_equal(a.detach().numpy(), b.numpy())
            for a, b in zip(after, before, strict=True)
        )

"""LaneKeep-v0: exact dynamics against python-control, API, scenarios, seeding, checkers."""

from __future__ import annotations

import json
import math
import warnings

import control as ct
import gymnasium as gym
import numpy as np
import pytest
import scipy.stats

import lanekeep_env  # noqa: F401  (registers the ids)
from lanekeep_env.env import LaneKeepEnv, info_function
from lanekeep_env.kernel import INFO, O_MEAS
from lanekeep_env.observation import ObservationBuilder
from lanekeep_env.params import ActuatorParams, SensorGeometry
from lanekeep_env.plant import lateral_plant_ss
from lanekeep_env.road import rho_max
from lanekeep_env.scenarios import SCENARIOS, Scenario, get_scenario
from lanekeep_env.sensors import NOISE_TABLE

SIGNALS_COMPARED = ("dy_S", "dy_T", "dy_CG", "dpsi", "r", "beta", "ay_S", "delta_f")


def _reference(v, bw, mu_of_step, rho_of_step, delta_seq, dt, x0):
    """Independent reference: ct.forced_response of lateral_plant_ss on each hold interval
    (constant inputs on a 9-point grid), the state chained across intervals."""
    out = {name: [] for name in SIGNALS_COMPARED}
    x = np.array(x0, dtype=float)
    geom = SensorGeometry()
    for k, delta in enumerate(delta_seq):
        sys = lateral_plant_ss(v, mu_of_step(k), geometry=geom, actuator=ActuatorParams(bw))
        T = np.linspace(k * dt, (k + 1) * dt, 9)
        U = np.vstack([np.full(T.size, delta), np.full(T.size, rho_of_step(k))])
        res = ct.forced_response(sys, T, U, X0=x, return_x=True)
        x = res.states[:, -1]
        for name in SIGNALS_COMPARED:
            out[name].append(res.outputs[list(sys.output_labels).index(name), -1])
    return {k: np.array(v) for k, v in out.items()}


def test_open_loop_matches_forced_response() -> None:
    """A known command and curvature sequence, with a mu step: env == continuous simulation."""
    dt, n, v, bw = 0.02, 250, 23.0, 6.0
    env = LaneKeepEnv("nominal", delta_rate_max=math.inf)
    rho = rho_max(v)
    k_rho, k_mu = 40, 120
    env.reset(
        seed=3,
        options=dict(
            v0=v,
            mu0=0.9,
            bandwidth_hz=bw,
            dy0=0.05,
            accel=0.0,
            rho_events=[(k_rho, rho), (180, -rho)],
            mu_events=[(k_mu, 0.55)],
        ),
    )
    actions = 0.4 * np.sin(0.07 * np.arange(n)) + 0.2 * (np.arange(n) > 60)
    got = {name: [] for name in SIGNALS_COMPARED}
    for a in actions:
        *_, info = env.step(np.array([a], dtype=np.float32))
        for name in SIGNALS_COMPARED:
            got[name].append(info[name])
    delta_seq = env.delta_max * actions.astype(np.float32).astype(float)
    ref = _reference(
        v,
        bw,
        lambda k: 0.9 if k < k_mu else 0.55,
        lambda k: 0.0 if k < k_rho else (rho if k < 180 else -rho),
        delta_seq,
        dt,
        [0, 0, 0, 0.05, 0, 0, 0],
    )
    for name in SIGNALS_COMPARED:
        g = np.array(got[name])
        scale = np.abs(ref[name]).max()
        assert scale > 0
        np.testing.assert_allclose(g, ref[name], rtol=0, atol=1e-9 * scale, err_msg=name)


def test_limits_act_on_the_command() -> None:
    env = LaneKeepEnv("nominal")
    env.reset(seed=0)
    rate = env.scenario.delta_rate_max * env.dt
    _, _, _, _, info = env.step(np.array([1.0], np.float32))
    assert info["delta_cmd"] == pytest.approx(env.delta_max)
    assert info["delta"] == pytest.approx(rate)  # rate limited
    _, _, _, _, info = env.step(np.array([5.0], np.float32))  # beyond [-1, 1]: angle limit
    assert info["delta_cmd"] == pytest.approx(env.delta_max)
    assert info["delta"] == pytest.approx(2 * rate)
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([5.0], np.float32))
    assert info["delta"] == pytest.approx(env.delta_max)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_action_is_an_error(bad: float) -> None:
    env = LaneKeepEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([bad], np.float32))


@pytest.mark.parametrize("name", ["nominal", "extreme", "train"])
def test_checkers_pass_without_warnings(name: str) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("lanekeep/LaneKeep-v0", scenario=name).unwrapped)
        sb3_check_env(LaneKeepEnv(name))


def _rollout(env: gym.Env, seed: int, n: int = 300):
    rng = np.random.default_rng(99)
    obs, info = env.reset(seed=seed)
    out = [obs, info["measured"]]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 1).astype(np.float32))
        out += [obs, r, info["dy_S"], info["measured"]]
        if term or trunc:
            obs, info = env.reset()
            out += [obs, info["measured"]]
    return out


def _equal(a, b) -> bool:
    return json.dumps(a, default=lambda x: x.tolist()) == json.dumps(
        b, default=lambda x: x.tolist()
    )


def test_seed_determinism() -> None:
    a = _rollout(gym.make("lanekeep/LaneKeep-train-v0"), 11)
    b = _rollout(gym.make("lanekeep/LaneKeep-train-v0"), 11)
    c = _rollout(gym.make("lanekeep/LaneKeep-train-v0"), 12)
    assert _equal(a, b)
    assert not _equal(a, c)


def test_registration_and_attributes() -> None:
    env = gym.make("lanekeep/LaneKeep-v0", scenario="extreme", dt=0.01)
    u = env.unwrapped
    assert isinstance(u, LaneKeepEnv)
    assert u.scenario == get_scenario("extreme", dt=0.01)
    assert u.dt == 0.01 and u.delta_max == 0.15
    assert isinstance(u.observation_builder, ObservationBuilder)
    for name in SCENARIOS:
        assert gym.make(f"lanekeep/LaneKeep-{name}-v0").unwrapped.scenario.name == name
    with pytest.raises(ValueError, match="no_such_field"):
        gym.make("lanekeep/LaneKeep-v0", no_such_field=1)
    with pytest.raises(ValueError, match="scenario"):
        gym.make("lanekeep/LaneKeep-v0", scenario="bogus")


BAD_FIELDS = [
    ("dt", 0.0),
    ("dt", 0.5),
    ("episode_steps", 0),
    ("episode_steps", 2.5),
    ("v_range", (0.5, 10)),
    ("v_range", (30, 20)),
    ("v_range", 5),
    ("v_grid", -1),
    ("accel_prob", 1.5),
    ("accel_range", (-1, 2)),
    ("accel_duration", 0),
    ("v_bounds", (0, 50)),
    ("v_ramp_grid", 0),
    ("mu_range", (0, 1)),
    ("mu_range", (0.5, 1.2)),
    ("mu_grid", 0.7),
    ("mu_steps", (0, 21)),
    ("mu_steps", (2, 1)),
    ("mu_step_with_curve", "yes"),
    ("bandwidth_hz_range", (0.5, 10)),
    ("bandwidth_grid_hz", -0.1),
    ("roads", ("bumpy",)),
    ("roads", ()),
    ("curve_steps", (-1, 2)),
    ("curve_scale", 0),
    ("curve_scale", 3),
    ("event_time_range", (1, 100)),
    ("dy0_max", 0.6),
    ("d_s", 50),
    ("d_t", -1),
    ("delta_max", 0),
    ("delta_max", 1.0),
    ("delta_rate_max", 0),
    ("observe", ("dy_X",)),
    ("observe", ()),
    ("observe", ("dy_S", "dy_S")),
    ("history", -1),
    ("command_history", 51),
    ("noise_dy_S", -0.1),
    ("noise_dy_T", 2),
    ("noise_r", math.nan),
    ("noise_v", 11),
    ("noise_rho_ref", 1),
    ("lane_margin", 0),
    ("d_lane", 10.5),
    ("d_lane", -11),
    ("reward_w_dy", -1),
    ("reward_w_acc", 101),
    ("reward_w_jerk", math.inf),
    ("reward_w_rate", -0.5),
    ("name", ""),
    ("dy_limit_m", 0),
    ("dy_limit_m", 5.5),
]


@pytest.mark.parametrize(("field", "value"), BAD_FIELDS)
def test_each_bad_field_is_named(field: str, value) -> None:
    with pytest.raises(ValueError, match=field):
        Scenario(**{field: value})


def test_every_field_has_a_bad_value_test() -> None:
    tested = {f for f, _ in BAD_FIELDS}
    assert set(Scenario().to_dict()) <= tested


def test_scenario_round_trip_and_unknown_keys() -> None:
    for sc in SCENARIOS.values():
        d = json.loads(json.dumps(sc.to_dict()))
        assert Scenario.from_dict(d) == sc
    with pytest.raises(ValueError, match="speed_limit"):
        Scenario.from_dict({"speed_limit": 3})
    with pytest.raises(ValueError, match="mu_range"):
        get_scenario("nominal", mu_range=(0.2, 1.1))


def test_presets_draw_their_roads() -> None:
    for seed in range(5):
        env = LaneKeepEnv("nominal")
        env.reset(seed=seed)
        ep = env.episode
        assert len(ep.rho_events) == 1 and ep.mu_events == () and ep.accel == 0.0
        assert abs(ep.rho_events[0][1]) == pytest.approx(0.2 * 9.81 / ep.v0**2)  # eq. (10)
        assert 10 <= ep.v0 <= 40 and 0.5 <= ep.mu0 <= 1 and 5 <= ep.bandwidth_hz <= 10
        env = LaneKeepEnv("extreme")
        env.reset(seed=seed)
        ep = env.episode
        (k1, r1), (k2, r2) = ep.rho_events
        assert r2 == -r1 and abs(r1) == pytest.approx(0.2 * 9.81 / ep.v0**2) and k2 >= k1
        assert [k for k, _ in ep.mu_events] == [k2]  # concurrent mu step
        assert 2.0 <= abs(ep.accel) <= 6.0


def test_speed_ramp_is_on_the_grid_and_exact_per_step() -> None:
    env = LaneKeepEnv("extreme")
    env.reset(seed=1, options=dict(accel=-5.0, accel_start=10, accel_end=160))
    vs = [env.step(np.zeros(1, np.float32))[4]["v"] for _ in range(200)]
    v0 = env.episode.v0
    assert vs[0] == v0 and vs[-1] == pytest.approx(v0 - 5.0 * 150 * env.dt, abs=0.03)
    grid = np.round(np.array(vs) / 0.05)
    np.testing.assert_allclose(np.array(vs), grid * 0.05, atol=1e-9)
    assert np.all(np.diff(vs) <= 0)


def test_observation_is_the_builder_applied_to_measurements() -> None:
    env = LaneKeepEnv("train", observe=("dy_S", "dy_T", "r", "v", "rho_ref"), history=3)
    obs, info = env.reset(seed=5)
    b = ObservationBuilder(("dy_S", "dy_T", "r", "v", "rho_ref"), 3, 4, env.delta_max, env.dt)
    np.testing.assert_array_equal(obs, b.reset(info["measured"]).astype(np.float32))
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs, _, _, _, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        expected = b.step(info["measured"], info["delta_cmd"]).astype(np.float32)
        np.testing.assert_array_equal(obs, expected)
    assert env.observation_space.contains(obs)


def test_reward_is_positive_and_termination_at_margin() -> None:
    env = LaneKeepEnv("nominal", lane_margin=0.2)
    env.reset(seed=0, options=dict(dy0=0.0))
    rewards, term = [], False
    while not term:
        _, r, term, trunc, info = env.step(np.array([1.0], np.float32))
        rewards.append(r)
        assert not trunc
    assert abs(info["dy_S"]) > 0.2 and all(0 < r <= 1 for r in rewards)


def test_truncation_at_episode_length() -> None:
    env = LaneKeepEnv("nominal", episode_steps=30, event_time_range=(0.1, 0.5))
    env.reset(seed=0)
    for k in range(30):
        *_, term, trunc, _ = env.step(np.zeros(1, np.float32))
        assert not term and trunc == (k == 29)


def test_noise_statistics() -> None:
    assert np.mean(NOISE_TABLE) == pytest.approx(0, abs=1e-12)
    assert np.mean(NOISE_TABLE**2) == pytest.approx(1, rel=1e-12)
    # the 4096 levels: Gaussian quantiles at the midpoints, each for 16 consecutive indices
    level = scipy.stats.norm.ppf((np.arange(65536) // 16 + 0.5) / 4096)
    np.testing.assert_allclose(NOISE_TABLE, level / np.sqrt(np.mean(level**2)), rtol=1e-12)
    env = LaneKeepEnv(
        "nominal", noise_dy_S=0.02, noise_r=0.0, episode_steps=4000, event_time_range=(1, 2)
    )
    _, info = env.reset(seed=0)
    err_y, err_r = [], []
    for _ in range(3000):
        *_, info = env.step(np.zeros(1, np.float32))
        err_y.append(info["measured"]["dy_S"] - info["dy_S"])
        err_r.append(info["measured"]["r"] - info["r"])
    assert np.std(err_y) == pytest.approx(0.02, rel=0.05)
    assert np.all(np.array(err_r) == 0.0)
    # white: lag-1 autocorrelation small
    e = np.array(err_y)
    assert abs(np.corrcoef(e[1:], e[:-1])[0, 1]) < 0.06


def test_render_rgb_array() -> None:
    env = LaneKeepEnv("nominal", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.array([0.2], np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0
    env.close()


@pytest.mark.parametrize("scenario, band", [("extreme", 0.3), ("nominal", 0.15)])
def test_render_draws_the_scenarios_pass_limit(scenario: str, band: float) -> None:
    """The dy_S panel marks the scenario's own pass limit (and the lane margin), not 0.15 m
    for every scenario."""
    env = LaneKeepEnv(scenario, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.2], np.float32))
    env.render()
    ax1 = env._renderer._fig.axes[1]
    levels = {round(abs(ln.get_ydata()[0]), 9) for ln in ax1.get_lines()[1:]}
    assert levels == {band, env.scenario.lane_margin}
    env.close()


def test_info_function_names_the_rows() -> None:
    f = info_function(("a", "it's"), ("x", "y"), 3)
    vals = [0.5, 1.5, 2.5, 3.5, 4.5]
    assert f(vals) == {"a": 0.5, "it's": 1.5, "measured": {"x": 3.5, "y": 4.5}}
    env = LaneKeepEnv("nominal")
    _, info = env.reset(seed=1)
    _, _, _, _, info = env.step(np.array([0.01], dtype=np.float32))
    rows = env._out_col.tolist()
    m = env._measured
    named = dict(zip(INFO, rows[: len(INFO)], strict=True))
    assert info == {**named, "measured": dict(zip(m, rows[O_MEAS : O_MEAS + len(m)], strict=True))}
    with pytest.raises(TypeError, match="strings"):
        info_function(("a", 1), (), 0)

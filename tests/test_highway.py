"""LaneKeepHighway-v0: the Table 1 car on highway-env's nonlinear BicycleVehicle.

References are independent of the code under test: eq. (1) of lanekeep_env.plant (as
python-control systems), LaneKeep-v0 itself, and closed-form geometry.
"""

from __future__ import annotations

import math
import warnings

import control as ct
import gymnasium as gym
import numpy as np
import pytest

import lanekeep_env  # noqa: F401  (registers the ids)
from lanekeep_env.env import LaneKeepEnv
from lanekeep_env.highway import (
    DEFAULT_SIM_HZ,
    HIGHWAY_ENV_ID,
    LaneKeepHighwayEnv,
    TableOneVehicle,
    integration_error,
    lpv_yaw_input_gain,
    per_tyre_stiffness,
    steering_step_response,
)
from lanekeep_env.params import ActuatorParams, SensorGeometry, VehicleParams
from lanekeep_env.plant import lateral_plant_ss, single_track_matrices

P = VehicleParams.table1()


def _jacobian(veh: TableOneVehicle, eps: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of highway-env's derivative_func in (v_y, r) and delta_f."""

    def f(vy: float, r: float, d: float) -> np.ndarray:
        veh.lateral_speed, veh.yaw_rate = vy, r
        veh.action["steering"] = d
        out = veh.derivative_func(None, veh.state)
        return out[4:, 0]

    A = np.column_stack(
        [(f(eps, 0, 0) - f(-eps, 0, 0)) / (2 * eps), (f(0, eps, 0) - f(0, -eps, 0)) / (2 * eps)]
    )
    B = (f(0, 0, eps) - f(0, 0, -eps)) / (2 * eps)
    return A, B


@pytest.mark.parametrize("v", [10.0, 25.0, 40.0])
@pytest.mark.parametrize("mu", [0.5, 1.0])
def test_per_tyre_stiffness_gives_eq1_at_small_slip(v: float, mu: float) -> None:
    veh = TableOneVehicle(None, [0.0, 0.0], 0.0, v, mu=mu)
    assert veh.FRICTION_FRONT == per_tyre_stiffness(P.c_f, mu) == mu * P.c_f / 2
    assert veh.FRICTION_REAR == mu * P.c_r / 2
    assert (veh.MASS, veh.INERTIA_Z, veh.LENGTH_A, veh.LENGTH_B) == (P.M, P.I, P.l_f, P.l_r)
    A, B = single_track_matrices(v, mu, P)  # eq. (1) in (beta, r), beta = v_y / v
    T = np.diag([v, 1.0])  # (v_y, r) = T (beta, r)
    A_expected, B_expected = T @ A @ np.linalg.inv(T), (T @ B)[:, 0]
    A_hw, B_hw = _jacobian(veh)
    np.testing.assert_allclose(A_hw, A_expected, rtol=1e-6)
    np.testing.assert_allclose(B_hw, B_expected, rtol=1e-6)


def test_lpv_yaw_input_is_half_the_nonlinear_one() -> None:
    lpv, nonlinear = lpv_yaw_input_gain(TableOneVehicle(None, [0.0, 0.0], 0.0, 20.0))
    assert nonlinear == pytest.approx(P.c_f * P.l_f / P.I)  # eq. (1), B[1] at mu = 1
    assert lpv == pytest.approx(nonlinear / 2)


def test_mu_step_changes_both_stiffnesses_at_the_event() -> None:
    env = LaneKeepHighwayEnv("nominal")
    env.reset(seed=0, options={"mu0": 1.0, "mu_events": [(5, 0.5)]})
    for k in range(1, 7):
        _, _, _, _, info = env.step(np.zeros(1))
        mu = 0.5 if k >= 5 else 1.0
        assert info["mu"] == mu
        assert env.vehicle.FRICTION_FRONT == mu * P.c_f / 2
        assert env.vehicle.FRICTION_REAR == mu * P.c_r / 2


@pytest.mark.parametrize("v", [10.0, 25.0, 40.0])
@pytest.mark.parametrize("mu", [0.5, 1.0])
def test_small_steering_step_reproduces_the_linear_model(v: float, mu: float) -> None:
    bw = 10.0
    x = steering_step_response(v, mu, math.radians(0.1), duration=3.0, bandwidth_hz=bw)
    lin = lateral_plant_ss(v, mu, P, SensorGeometry(d_s=1.96), ActuatorParams(bw))
    y = ct.forced_response(lin[["r", "ay_S"], "delta"], x.t, np.full(x.t.size, x.delta)).outputs
    for name, ref, got in (("r", y[0], x.r), ("ay_S", y[1], x.ay_S)):
        err = np.max(np.abs(got - ref)) / np.max(np.abs(ref))
        assert err <= 0.02, f"{name}: {err:.2%} at v = {v}, mu = {mu}"


def test_euler_error_is_first_order_and_small_at_the_default() -> None:
    e = integration_error(
        (DEFAULT_SIM_HZ / 2, DEFAULT_SIM_HZ),
        reference_hz=16 * DEFAULT_SIM_HZ,
        points=((10.0, 1.0),),
        duration=1.0,
    )
    # explicit Euler: the global error halves with the step (to within the reference's own)
    assert 1.8 <= e.worst(0) / e.worst(1) <= 2.2
    assert e.worst(1) < 0.005


def test_sensors_on_a_straight_road_match_the_linear_definitions() -> None:
    env = LaneKeepHighwayEnv(
        "nominal", noise_dy_S=0.0, noise_dy_T=0.0, roads=("straight",), delta_rate_max=math.inf
    )
    sc = env.scenario
    _, info = env.reset(seed=3, options={"dy0": 0.1, "v0": 20.0})
    assert info["dy_S"] == pytest.approx(0.1, abs=1e-12)
    assert info["dy_T"] == pytest.approx(0.1, abs=1e-12)
    worst = 0.0
    for k in range(100):
        a = np.array([0.02 if k < 20 else -0.02])  # heading errors of a few degrees
        _, _, _, _, info = env.step(a)
        veh = env.vehicle
        # the road is the x axis: lane coordinates are world coordinates
        assert info["dy_CG"] == pytest.approx(veh.position[1], abs=1e-9)
        assert info["dpsi"] == pytest.approx(veh.heading, abs=1e-12)
        dpsi = info["dpsi"]
        for name, d in (("dy_S", sc.d_s), ("dy_T", -sc.d_t)):
            linear = info["dy_CG"] + d * dpsi  # LaneKeep-v0's definition (eq. 9)
            assert abs(info[name] - linear) <= abs(d) * abs(dpsi) ** 3 / 6 + 1e-12
        worst = max(worst, abs(dpsi))
    assert 0.005 < worst < 0.2  # the run did produce small, nonzero heading errors


def test_sensor_ahead_on_an_arc_sees_the_lane_curve_away() -> None:
    env = LaneKeepHighwayEnv("nominal", noise_dy_S=0.0)
    rho = 0.01
    _, info = env.reset(seed=0, options={"v0": 10.0, "rho_events": [(1, rho)], "dy0": 0.0})
    s1, d, R = 10.0 * env.dt, env.scenario.d_s, 1.0 / rho  # arc from s1 ahead of the CG
    # S at (d, 0); the arc's centre at (s1, R): lateral offset = R - distance to the centre
    assert info["dy_S"] == pytest.approx(R - math.hypot(d - s1, R), abs=1e-9)
    assert info["dy_CG"] == pytest.approx(0.0, abs=1e-12)


def test_same_episode_observation_and_noise_as_lanekeep_v0() -> None:
    hw, lin = LaneKeepHighwayEnv("train"), LaneKeepEnv("train")
    opts = {"v0": 30.0, "rho_events": [(10, 0.002)], "mu_events": [(20, 0.7)]}
    for seed, options in ((0, None), (1, None), (7, opts)):
        o1, i1 = hw.reset(seed=seed, options=options)
        o2, i2 = lin.reset(seed=seed, options=options)
        assert hw.episode == lin.episode
        assert set(i1) == set(i2)
        assert set(i1["measured"]) == set(i2["measured"])
        np.testing.assert_allclose(o1, o2, atol=1e-6)
        a = np.array([0.01])
        for _ in range(30):
            _, _, _, _, i1 = hw.step(a)
            _, _, _, _, i2 = lin.step(a)
            for name in ("dy_S", "r", "v", "rho_ref"):
                n1 = i1["measured"][name] - i1[name]
                n2 = i2["measured"][name] - i2[name]
                assert n1 == pytest.approx(n2, abs=1e-12)
            assert i1["mu"] == i2["mu"] and i1["v"] == i2["v"] and i1["t"] == i2["t"]
            assert i1["delta"] == i2["delta"] and i1["delta_cmd"] == i2["delta_cmd"]


def test_bad_options_and_unsupported_scenarios_are_named() -> None:
    env = LaneKeepHighwayEnv("nominal")
    with pytest.raises(ValueError, match="mu"):
        env.reset(seed=0, options={"mu0": 1.5})
    with pytest.raises(ValueError, match="v_range"):
        LaneKeepHighwayEnv("nominal", v_range=(1.0, 40.0))
    with pytest.raises(ValueError, match="d_s"):
        LaneKeepHighwayEnv("nominal", d_s=30.0)
    for hz in (75.0, 0.0, -50.0, math.inf, math.nan, 1e9, 100_050.0):  # 1e9 Hz: no hang
        with pytest.raises(
            ValueError,
            match=r"sim_hz must be a multiple of 1/dt = 50 Hz in "
            r"\[50, 100000\] Hz",
        ):
            LaneKeepHighwayEnv("nominal", sim_hz=hz)
    assert LaneKeepHighwayEnv("nominal", sim_hz=100_000.0).substeps == 2000  # the top end
    with pytest.raises(ValueError, match="action"):
        env.reset(seed=0)
        env.step(np.array([np.nan]))


@pytest.mark.parametrize("name", ["nominal", "extreme"])
def test_checkers_pass_without_warnings(name: str) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(HIGHWAY_ENV_ID, scenario=name)
        assert (
            env.observation_space
            == gym.make("lanekeep/LaneKeep-v0", scenario=name).observation_space
        )
        check_env(env.unwrapped)
        sb3_check_env(LaneKeepHighwayEnv(name))

"""Bad reset options and actions are refused with the option or the expected shape named;
good ones still run."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import lanekeep_env  # noqa: F401  (registers the env)
from lanekeep_env.env import OPTION_RANGES
from lanekeep_env.vector_env import LaneKeepVectorEnv

BAD_OPTIONS = [
    ({"dy0": math.nan}, "dy0"),
    ({"dy0": 0.6}, "dy0"),
    ({"v0": 1e6}, "v0"),
    ({"v0": 0.5}, "v0"),
    ({"v0": "fast"}, "v0"),
    ({"mu0": math.inf}, "mu0"),
    ({"mu0": 1.5}, "mu"),
    ({"bandwidth_hz": 0.0}, "bandwidth_hz"),
    ({"accel": math.nan}, "accel"),
    ({"accel_start": -3}, "accel_start"),
    ({"accel_end": 2.5}, "accel_end"),
    ({"rho_events": ((10, math.nan),)}, "rho_events value"),
    ({"rho_events": ((10, 1e3),)}, "rho_events value"),
    ({"rho_events": ((0, 1e-3),)}, "rho_events steps"),
    ({"rho_events": ((math.nan, 1e-3),)}, "rho_events step"),
    ({"rho_events": 5}, "rho_events must be"),
    ({"mu_events": ((10, 0.0),)}, "mu_events value"),
    ({"road": "gravel"}, "road"),
    ({"speed": 30.0}, "unknown key"),
]


@pytest.mark.parametrize(("options", "named"), BAD_OPTIONS)
def test_bad_reset_options_are_refused_by_name(options, named):
    env = gym.make("lanekeep/LaneKeep-v0")
    with pytest.raises(ValueError, match=named):
        env.reset(seed=0, options=options)
    venv = LaneKeepVectorEnv(2)
    with pytest.raises(ValueError, match=named):
        venv.reset(seed=0, options=options)


def test_options_at_the_ends_of_their_ranges_give_finite_observations_in_the_space():
    lo_v, hi_v = OPTION_RANGES["v0"]
    env = gym.make("lanekeep/LaneKeep-v0")
    for v0 in (lo_v, hi_v):
        opts = {"v0": v0, "dy0": 0.5, "mu0": 1.0, "rho_events": ((5, 0.2 * 9.81 / v0**2),)}
        obs, _ = env.reset(seed=1, options=opts)
        for _ in range(20):
            obs, *_ = env.step(np.zeros(1, np.float32))
            assert np.isfinite(obs).all() and env.observation_space.contains(obs)


@pytest.mark.parametrize(
    "action",
    [
        np.zeros(2),
        np.zeros((1, 1)),
        np.zeros(()),
        np.array([1j]),
        np.array(["0.1"]),
        np.array([None], dtype=object),
        "0.1",
        [0.1, 0.2],
        np.array([True]),
    ],
)
def test_single_env_refuses_wrong_shapes_and_non_real_actions(action):
    env = gym.make("lanekeep/LaneKeep-v0").unwrapped  # the env itself, not the checker
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must"):
        env.step(action)


@pytest.mark.parametrize(
    "action", [np.zeros(8), np.zeros((4, 2)), np.zeros((2, 2)), np.zeros((4, 1, 1)), np.full(4, 1j)]
)
def test_vector_env_refuses_a_batch_of_the_wrong_shape(action):
    venv = LaneKeepVectorEnv(4)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must"):
        venv.step(action)


def test_vector_env_takes_the_batch_shape_and_its_flat_form_alike():
    a, b = LaneKeepVectorEnv(4), LaneKeepVectorEnv(4)
    a.reset(seed=3)
    b.reset(seed=3)
    act = np.linspace(-0.5, 0.5, 4)
    oa = a.step(act.reshape(4, 1).astype(np.float32))[0]
    ob = b.step(act.astype(np.float32))[0]
    np.testing.assert_array_equal(oa, ob)

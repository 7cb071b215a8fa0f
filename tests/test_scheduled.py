"""The speed-scheduled linear actor (agents/scheduled.py): exactly linear at a fixed speed,
gains that change with the speed, and clear errors for a bad configuration."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from agents.config import resolve_config, sb3_hyperparams
from agents.linearize import linearize
from agents.policy import load_deployed
from agents.scheduled import SpeedScheduledFeatures, resolve_extractor
from agents.train import train

OBSERVE = ["dy_S", "dy_T", "r", "v", "rho_ref"]
ENV = {
    "episode_steps": 200,
    "event_time_range": [0.5, 3.0],
    "v_range": [20.0, 40.0],
    "observe": OBSERVE,
    "delta_max": 0.1,
}
POLICY = {
    "net_arch": {"pi": [], "vf": [16]},
    "features_extractor_class": "speed_scheduled",
    "features_extractor_kwargs": {"degree": 2},
}


def test_features_are_the_polynomial_products():
    import gymnasium as gym

    fe = SpeedScheduledFeatures(gym.spaces.Box(-10, 10, (4,)), index=1, degree=2)
    x = torch.tensor([[1.0, 2.0, 3.0, -1.0]])
    f = fe(x)[0].numpy()
    np.testing.assert_array_equal(f, [1, 2, 3, -1, 2, 4, 6, -2, 4, 8, 12, -4])
    assert fe.features_dim == 12


def test_resolve_extractor_finds_v_and_refuses_bad_configs():
    pk = resolve_extractor(POLICY, OBSERVE)
    assert pk["features_extractor_class"] is SpeedScheduledFeatures
    assert pk["features_extractor_kwargs"] == {"degree": 2, "index": 3}  # v[k] is entry 3
    with pytest.raises(ValueError, match="observe must contain 'v'"):
        resolve_extractor(POLICY, ["dy_S", "r"])
    with pytest.raises(ValueError, match="features_extractor_class must be one of"):
        resolve_extractor({"features_extractor_class": "gain_scheduled"}, OBSERVE)
    with pytest.raises(ValueError, match="needs observe"):
        sb3_hyperparams({"policy_kwargs": POLICY})
    import gymnasium as gym

    with pytest.raises(ValueError, match="degree must be 1, 2 or 3"):
        SpeedScheduledFeatures(gym.spaces.Box(-1, 1, (4,)), index=0, degree=4)
    with pytest.raises(ValueError, match="index must be in"):
        SpeedScheduledFeatures(gym.spaces.Box(-1, 1, (4,)), index=4)


@pytest.fixture(scope="module")
def scheduled_run(tmp_path_factory):
    torch.set_num_threads(1)
    cfg = resolve_config(
        algo="ppo",
        scenario="nominal",
        preset="small",
        steps=2048,
        seed=3,
        params={"policy_kwargs": POLICY},
        env_kwargs=ENV,
        eval_episodes=1,
        eval_freq=2048,
    )
    cfg = dataclasses.replace(cfg, loop={})
    return train(cfg, tmp_path_factory.mktemp("sched") / "run", progress=False).run_dir


def test_policy_is_exactly_linear_at_a_fixed_speed_and_scheduled_on_it(scheduled_run):
    """At a fixed observed speed the deployed action is affine in every other entry (checked
    far beyond a finite-difference step), and the slope changes with the speed."""
    pol = load_deployed(scheduled_run, "final")
    names = pol.builder.names
    slopes = {}
    for v in (20.0, 40.0):
        lin = linearize(pol, v)
        o = lin.obs_point  # the lane centre at speed v, zero history
        a0 = float(pol.action(o)[0])
        assert abs(a0) < 0.9  # not at the clip
        slope = np.zeros(len(names))
        for j, n in enumerate(names):
            if n.startswith("v["):
                continue
            h = 0.02  # observation units
            e = np.zeros(len(names))
            e[j] = h
            ap, am = float(pol.action(o + e)[0]), float(pol.action(o - e)[0])
            slope[j] = (ap - am) / (2 * h)
            if abs(a0 + 3 * h * slope[j]) < 0.9:  # affine well beyond the step (float32)
                a3 = float(pol.action(o + 3 * e)[0])
                assert a3 == pytest.approx(a0 + 3 * h * slope[j], abs=2e-5)
        slopes[v] = slope
        keep = [j for j, n in enumerate(names) if not n.startswith("v[")]
        np.testing.assert_allclose(lin.jacobian[keep], slope[keep], rtol=2e-3, atol=1e-4)
        assert lin.jacobian_check.best_rel_error < 1e-3
    keep = [j for j, n in enumerate(names) if not n.startswith("v[")]
    assert np.linalg.norm(slopes[20.0][keep] - slopes[40.0][keep]) > 0.05 * np.linalg.norm(
        slopes[40.0][keep]
    )

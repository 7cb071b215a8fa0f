"""Lane departure is judged at a fixed point of the car (d_lane ahead of the CG), not at the
sensor S; the reward stays on dy_S. Open loop on a curve with zero steering: the car drives
straight, so points further ahead leave the lane first."""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference_env import step_reward

from lanekeep_env.env import LaneKeepEnv
from lanekeep_env.road import rho_max
from lanekeep_env.vector_env import LaneKeepVectorEnv

V = 30.0
OPTIONS = dict(
    v0=V, mu0=1.0, bandwidth_hz=8.0, dy0=0.0, accel=0.0, rho_events=[(10, rho_max(V))], mu_events=[]
)


def _drift(d_s: float, d_lane: float | None, steps: int = 300) -> list[tuple]:
    """(info, reward, terminated) per step of a zero-steering drift on a left curve."""
    kw = {} if d_lane is None else {"d_lane": d_lane}
    env = LaneKeepEnv("nominal", d_s=d_s, **kw)
    env.reset(seed=0, options=OPTIONS)
    out = []
    for _ in range(steps):
        _, r, term, trunc, info = env.step(np.zeros(1, np.float32))
        out.append((info, r, term))
        if term or trunc:
            break
    return out


def _first_beyond(values: list[float], margin: float) -> int:
    return next(k for k, y in enumerate(values) if abs(y) > margin)


def test_long_look_ahead_sensor_leaving_the_lane_does_not_terminate() -> None:
    """d_s = 16.9 m (Case I), d_lane = 1.96 m: S leaves the 0.6 m margin first, the episode
    ends when the bumper does, at the step where an env with its sensor at the bumper
    (d_s = 1.96, plant output dy_S) first sees |dy_S| > 0.6."""
    traj = _drift(16.9, 1.96)
    infos = [t[0] for t in traj]
    assert traj[-1][2] and not any(t[2] for t in traj[:-1])
    k_end = len(traj) - 1
    bumper = [i["dy_CG"] + 1.96 * i["dpsi"] for i in infos]
    assert k_end == _first_beyond(bumper, 0.6)
    k_s = _first_beyond([i["dy_S"] for i in infos], 0.6)
    assert k_s < k_end - 5  # S beyond the margin for several steps without termination
    ref = _drift(1.96, None)  # the default d_lane is the bumper, = d_s here
    assert len(ref) - 1 == _first_beyond([t[0]["dy_S"] for t in ref], 0.6) == k_end
    # the reward is on dy_S at 16.9 m (reference_env.step_reward on the true signals)
    sc = LaneKeepEnv("nominal").scenario
    ay_prev, d_prev = 0.0, 0.0
    for info, r, _ in traj:
        expected = step_reward(
            info["dy_S"],
            info["ay_S"] - info["v"] ** 2 * info["rho_ref"],
            (info["ay_S"] - ay_prev) / sc.dt,
            (info["delta"] - d_prev) / sc.dt,
            sc.reward_w_dy,
            sc.reward_w_acc,
            sc.reward_w_jerk,
            sc.reward_w_rate,
        )
        assert r == pytest.approx(expected, rel=1e-12)
        ay_prev, d_prev = info["ay_S"], info["delta"]
    assert traj[k_s][1] < traj[0][1]  # dy_S beyond the margin costs reward


def test_departure_point_ahead_of_the_sensor_terminates() -> None:
    """d_s = 0 (S at the CG), d_lane = 5 m: the episode ends while |dy_S| <= 0.6, at the
    step where an env with d_s = 5 first sees |dy_S| > 0.6."""
    traj = _drift(0.0, 5.0)
    info = traj[-1][0]
    assert traj[-1][2] and abs(info["dy_S"]) <= 0.6
    assert abs(info["dy_CG"] + 5.0 * info["dpsi"]) > 0.6
    ref = _drift(5.0, 1.96)  # departure judged at 1.96 m: this env runs longer
    k_ref = _first_beyond([t[0]["dy_S"] for t in ref], 0.6)
    assert k_ref == len(traj) - 1 < len(ref) - 1


def test_vector_env_judges_departure_at_d_lane() -> None:
    """Same rule in the vector env (same kernel): env 0 of a batch ends at the single
    env's step."""
    n_single = len(_drift(16.9, 1.96))
    venv = LaneKeepVectorEnv(2, "nominal", d_s=16.9, d_lane=1.96)
    venv.reset(seed=0, options=OPTIONS)
    for k in range(n_single):
        _, _, term, _, _ = venv.step(np.zeros((2, 1), np.float32))
        assert bool(term[0]) == (k == n_single - 1)


@pytest.mark.parametrize("bad", [10.5, -10.01, math.nan, math.inf, "front"])
def test_bad_d_lane_is_named(bad) -> None:
    with pytest.raises(ValueError, match=r"d_lane must"):
        LaneKeepEnv("nominal", d_lane=bad)

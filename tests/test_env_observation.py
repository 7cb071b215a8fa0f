"""The observation builder: step-by-step form == its StateSpace == the batched form."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from lanekeep_env.observation import ObservationBuilder
from lanekeep_env.signals import signal


@pytest.mark.parametrize(
    ("signals", "H", "Hu"),
    [(("dy_S",), 0, 0), (("dy_S", "r", "v"), 3, 2), (("dy_S", "dy_T", "rho_ref"), 1, 5)],
)
def test_linear_map_reproduces_the_builder(signals, H, Hu) -> None:
    rng = np.random.default_rng(4)
    n = 40
    b = ObservationBuilder(signals, H, Hu, delta_max=0.15, dt=0.02)
    Y = rng.normal(size=(n, len(signals))) * 0.1 + 20.0 * (np.array(signals) == "v")
    delta = rng.normal(size=n) * 0.05
    y0 = dict(zip(signals, Y[0], strict=True))
    obs = [b.reset(y0)]
    for k in range(1, n):
        obs.append(b.step(dict(zip(signals, Y[k], strict=True)), delta[k - 1]))
    obs = np.array(obs)
    sys = b.linear_map()
    assert sys.dt == 0.02 and list(sys.output_labels) == list(b.names)
    assert list(sys.input_labels) == [*signals, "delta"]
    U = np.vstack([Y.T, delta])
    res = ct.forced_response(sys, np.arange(n) * 0.02, U, X0=b.initial_state(y0))
    np.testing.assert_allclose(res.outputs.T + b.bias, obs, rtol=1e-12, atol=1e-12)
    # batched form (rows = independent copies) gives the same numbers, bit for bit
    bb = ObservationBuilder(signals, H, Hu, delta_max=0.15, dt=0.02, n=3)
    bb.reset_rows(slice(None), np.tile(Y[0], (3, 1)))
    np.testing.assert_array_equal(bb.buffer[1], obs[0])
    for k in range(1, n):
        out = bb.push(np.tile(Y[k], (3, 1)), np.full(3, delta[k - 1]))
        np.testing.assert_array_equal(out[2], obs[k])
    # names, scales, inverse map
    assert b.names[0] == f"{signals[0]}[k]"
    if Hu:
        assert b.names[-1] == f"delta[k-{Hu}]"
        assert b.scales[-1] == 0.15
    raw = b.raw(obs[-1])
    assert raw[f"{signals[0]}[k]"] == pytest.approx(Y[-1, 0], abs=1e-12)
    assert b.scales[0] == signal(signals[0]).scale and b.offsets[0] == signal(signals[0]).offset


def test_builder_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="signals"):
        ObservationBuilder(("dy_X",), 1, 1, 0.15, 0.02)
    b = ObservationBuilder(("dy_S", "r"), 1, 1, 0.15, 0.02)
    with pytest.raises(ValueError, match="'r'"):
        b.reset({"dy_S": 0.0})


@pytest.mark.parametrize("n", [5, 41])  # env by env; vectorized (a chunk of 32 and one of 9)
@pytest.mark.parametrize(
    ("observe", "H", "Hu"),
    [
        (("dy_S",), 0, 0),
        (("dy_S", "r"), 0, 1),
        (("dy_S", "dy_T", "r", "v", "rho_ref"), 3, 4),
        (("dy_S", "r", "rho_ref"), 12, 9),
    ],
)
def test_vector_env_observations_are_the_batched_builder(n, observe, H, Hu) -> None:
    """The kernel's observations (each env's last one shifted by a lag in its ring row) are
    the builder's batched form fed with the env's measurements and commands, through
    autoresets (the builder restarts the rows whose episode ended at the step before)."""
    from lanekeep_env.vector_env import LaneKeepVectorEnv

    venv = LaneKeepVectorEnv(n, "train", observe=observe, history=H, command_history=Hu)
    obs, info = venv.reset(seed=3)
    b = ObservationBuilder(observe, H, Hu, delta_max=venv.scenario.delta_max, dt=0.02, n=n)

    def measured(info):
        return np.stack([info["measured"][s] for s in observe], axis=1)

    b.reset_rows(slice(None), measured(info))
    np.testing.assert_array_equal(obs, b.buffer.astype(np.float32))
    rng, ended, resets = np.random.default_rng(2), np.zeros(n, bool), 0
    for _ in range(150):
        obs, _, term, trunc, info = venv.step(rng.uniform(-1, 1, (n, 1)).astype(np.float32))
        b.push(measured(info), info["delta_cmd"])
        if ended.any():
            b.reset_rows(ended, measured(info)[ended])
        np.testing.assert_array_equal(obs, b.buffer.astype(np.float32))
        resets += int(ended.sum())
        ended = term | trunc
    assert resets > n  # through autoresets

"""Property-based tests (hypothesis) of the inputs users and agents give: the env's
``reset`` options and ``step`` actions (single and vector env), and the CLI's argument
parsers. Any float, any shape, any dtype gives either a valid result or a ``ValueError`` /
exit 2 naming the parameter, and never a traceback, a hang or a NaN observation."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import lanekeep_env  # noqa: F401  (registers the env)
from lanekeep_env.env import OPTION_RANGES
from lanekeep_env.params import MU_RANGE
from lanekeep_env.scenarios import MAX_EPISODE_STEPS
from lanekeep_env.vector_env import LaneKeepVectorEnv
from studies.cli import main

FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 1e-155, 1e300, -1e300, 0.5, 40.0, 1e4]),
)
FUZZ = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@pytest.fixture(scope="module")
def env():
    e = gym.make("lanekeep/LaneKeep-v0", scenario="nominal").unwrapped
    yield e
    e.close()


def _in_range(name: str, x: float) -> bool:
    lo, hi = OPTION_RANGES[name]
    return math.isfinite(x) and lo <= x <= hi


@FUZZ
@given(name=st.sampled_from(["v0", "accel", "bandwidth_hz", "dy0"]), value=FLOATS)
def test_reset_options_any_float(env, name: str, value: float) -> None:
    try:
        obs, _info = env.reset(seed=1, options={name: value})
    except ValueError as exc:
        assert name in str(exc)
        assert not _in_range(name, value), f"{name}={value!r} is in range but was refused"
        return
    assert _in_range(name, value)
    assert np.isfinite(obs).all() and env.observation_space.contains(obs)
    for _ in range(5):
        obs, *_ = env.step(np.zeros(1))
        assert np.isfinite(obs).all()


@FUZZ
@given(
    key=st.sampled_from(["rho_events", "mu_events"]),
    step=st.one_of(st.integers(-3, 10**9), FLOATS),
    value=FLOATS,
)
def test_reset_option_events(env, key: str, step, value: float) -> None:
    lo, hi = OPTION_RANGES["rho"] if key == "rho_events" else MU_RANGE
    ok_value = math.isfinite(value) and lo <= value <= hi
    ok_step = (
        isinstance(step, int) or (math.isfinite(step) and float(step).is_integer())
    ) and 1 <= step <= MAX_EPISODE_STEPS
    try:
        obs, _ = env.reset(seed=2, options={key: [(step, value)]})
    except ValueError as exc:
        assert key in str(exc) and not (ok_value and ok_step)
        return
    assert ok_value and ok_step and np.isfinite(obs).all()
    for _ in range(3):
        obs, *_ = env.step(np.zeros(1))
        assert np.isfinite(obs).all()


@FUZZ
@given(mu=FLOATS)
def test_reset_option_mu0(env, mu: float) -> None:
    try:
        obs, _ = env.reset(seed=2, options={"mu0": mu})
    except ValueError as exc:
        assert "mu0" in str(exc) and not (math.isfinite(mu) and MU_RANGE[0] <= mu <= MU_RANGE[1])
        return
    assert MU_RANGE[0] <= mu <= MU_RANGE[1] and np.isfinite(obs).all()


ACTIONS = st.one_of(
    hnp.arrays(
        dtype=st.sampled_from(
            [np.float16, np.float32, np.float64, np.int32, np.uint8, np.bool_, np.complex128]
        ),
        shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=3),
        elements=None,
    ),
    FLOATS,
    st.lists(FLOATS, max_size=3),
    st.text(max_size=3),
    st.none(),
)


def _valid_single(action) -> bool:
    arr = np.asarray(action) if not isinstance(action, str | type(None)) else None
    return (
        arr is not None
        and arr.dtype.kind in "fiu"
        and arr.shape == (1,)
        and bool(np.isfinite(arr.astype(np.float64)).all())
    )


@FUZZ
@given(action=ACTIONS)
def test_single_env_step_any_action(env, action) -> None:
    env.reset(seed=3)
    try:
        obs, reward, *_ = env.step(action)
    except ValueError as exc:
        assert "action" in str(exc) and not _valid_single(action)
        return
    assert _valid_single(action)
    assert np.isfinite(obs).all() and math.isfinite(reward)


@pytest.fixture(scope="module")
def venv():
    v = LaneKeepVectorEnv(4, scenario="nominal")
    yield v
    v.close()


@FUZZ
@given(
    action=hnp.arrays(
        dtype=st.sampled_from([np.float32, np.float64, np.int64, np.complex64, np.bool_]),
        shape=st.sampled_from([(4, 1), (4,), (8,), (4, 2), (1, 4), (2, 2), (4, 1, 1), ()]),
        elements=None,
    )
)
def test_vector_env_step_any_action(venv, action) -> None:
    venv.reset(seed=4)
    ok = (
        action.dtype.kind in "fiu"
        and action.shape in ((4, 1), (4,))
        and bool(np.isfinite(action.astype(np.float64)).all())
    )
    try:
        obs, rewards, *_ = venv.step(action)
    except ValueError as exc:
        assert "action" in str(exc) and not ok
        return
    assert ok and np.isfinite(obs).all() and np.isfinite(rewards).all()


def _cli(capsys, argv: list[str]) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    err = capsys.readouterr().err
    return int(code), err


def _text(x: float) -> str:
    return repr(x) if not isinstance(x, str) else x


NUMBER_TEXT = st.one_of(
    FLOATS.map(_text),
    st.text(max_size=6),
    st.sampled_from(["", ",", "1,,2", "nan", "-inf", "1e999", "0x10"]),
)


@FUZZ
@given(v=NUMBER_TEXT, mu=NUMBER_TEXT, d_s=NUMBER_TEXT)
def test_plant_cli_any_number(capsys, v: str, mu: str, d_s: str) -> None:
    code, err = _cli(capsys, ["plant", "--v", v, "--mu", mu, "--d-s", d_s, "--json"])
    assert code in (0, 2), err
    if code == 2:
        assert "error:" in err and "Traceback" not in err
        assert any(k in err for k in ("--v", "--mu", "--d-s", "v (speed)", "mu (road", "d_s"))


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(v=NUMBER_TEXT, mu=NUMBER_TEXT, hz=NUMBER_TEXT)
def test_audit_cli_any_grid(capsys, v: str, mu: str, hz: str) -> None:
    code, err = _cli(capsys, ["audit", "lqg", "--v", v, "--mu", mu, "--actuator-hz", hz, "--json"])
    assert code in (0, 2), err
    if code == 2:
        assert "error:" in err and "Traceback" not in err


@FUZZ
@given(
    key=st.sampled_from(
        [
            "v_range",
            "mu_range",
            "dy0_max",
            "d_s",
            "history",
            "episode_steps",
            "noise_dy",
            "colour",
            "observe",
        ]
    ),
    value=st.one_of(FLOATS.map(_text), st.text(max_size=8), st.lists(FLOATS, max_size=3).map(str)),
)
def test_env_kwargs_parser_any_value(key: str, value: str) -> None:
    from agents.config import parse_overrides, resolve_config
    from agents.run_dir import make_env

    try:
        kw = parse_overrides([f"{key}:{value}"], "--env-kwargs")
        cfg = resolve_config(algo="ppo", scenario="nominal", preset="small", env_kwargs=kw)
        e = make_env(cfg.scenario, cfg.env)
    except (ValueError, TypeError) as exc:
        assert key in str(exc) or "--env-kwargs" in str(exc), str(exc)
        return
    obs, _ = e.reset(seed=0)
    assert np.isfinite(obs).all()
    e.close()

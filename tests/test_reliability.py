"""Reliability: physical ranges of every numeric parameter, one error line for bad paths and
a closed pipe, errors that blame the file the user changed, the env's step after the end
of an episode, and a first render mid-episode."""

from __future__ import annotations

import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from lanekeep_env.env import LaneKeepEnv
from lanekeep_env.params import (
    ACTUATOR_HZ_RANGE,
    MU_RANGE,
    V_RANGE,
    ActuatorParams,
    check_actuator_hz,
    check_mu,
    check_v,
)
from studies.cli import main


@pytest.mark.parametrize("v", [0.0, 1e-155, 1e-300, 0.5, 151.0, 1e4, 1e300, float("nan")])
def test_speed_outside_its_range_is_refused_everywhere(v: float, capsys) -> None:
    with pytest.raises(ValueError, match=r"v \(speed\) must lie in \[1, 150\]"):
        check_v(v)
    assert main(["plant", "--v", repr(v)]) == 2  # once hung in slycot (1e-155)
    assert main(["audit", "lqg", "--v", repr(v), "--mu", "1", "--actuator-hz", "5"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all("v (speed) must lie in [1, 150]" in e for e in err)
    with pytest.raises(ValueError, match="v_range"):
        LaneKeepEnv("nominal", v_range=(v, 40.0))


def test_range_ends_are_accepted() -> None:
    for v in V_RANGE:
        assert check_v(v) == v
    for mu in MU_RANGE:
        assert check_mu(mu) == mu
    for hz in ACTUATOR_HZ_RANGE:
        assert check_actuator_hz(hz) == hz
        ActuatorParams(bandwidth_hz=hz)
    env = LaneKeepEnv(
        "nominal", v_range=V_RANGE, mu_range=MU_RANGE, bandwidth_hz_range=ACTUATOR_HZ_RANGE
    )
    obs, _ = env.reset(
        seed=0, options={"v0": V_RANGE[1], "mu0": MU_RANGE[0], "bandwidth_hz": ACTUATOR_HZ_RANGE[1]}
    )
    for _ in range(20):
        obs, *_ = env.step(np.zeros(1))
    assert np.isfinite(obs).all()


@pytest.mark.parametrize("mu", [1e-300, 0.01, 1.01])
def test_adhesion_outside_its_range(mu: float, capsys) -> None:
    assert main(["plant", "--v", "40", "--mu", repr(mu)]) == 2
    assert "mu (road adhesion) must lie in [0.05, 1]" in capsys.readouterr().err
    with pytest.raises(ValueError, match="mu0"):
        LaneKeepEnv("nominal").reset(seed=0, options={"mu0": mu})


@pytest.mark.parametrize("hz", [0.1, 1e-300, 60.0, 1e6])
def test_actuator_bandwidth_outside_its_range(hz: float, capsys) -> None:
    assert main(["audit", "lqg", "--v", "40", "--mu", "1", "--actuator-hz", repr(hz)]) == 2
    assert "actuator bandwidth [Hz]) must lie in [1, 50] Hz" in capsys.readouterr().err
    with pytest.raises(ValueError, match="bandwidth_hz"):
        ActuatorParams(bandwidth_hz=hz)


@pytest.mark.parametrize("dpi", ["0", "5", "100000"])
def test_dpi_range(dpi: str, tmp_path: Path, capsys) -> None:
    assert main(["paper", "--out", str(tmp_path / "p"), "--dpi", dpi, "--quiet"]) == 2
    assert "--dpi must be an integer in [20, 600]" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


# --------------------------------------------------------------------------- paths
def _paths(tmp_path: Path) -> dict[str, str]:
    f = tmp_path / "afile"
    f.write_text("x")
    d = tmp_path / "adir"
    d.mkdir()
    (d / "x").write_text("x")
    return {"inside a file": str(f / "sub"), "unwritable": "/proc/lanekeep-out", "empty": ""}


COMMANDS = {
    "evaluate": ["evaluate", "lqg", "--episodes", "1", "--no-progress", "--out"],
    "audit": ["audit", "lqg", "--v", "40", "--mu", "1", "--actuator-hz", "5", "--out"],
    "report": [
        "report",
        "lqg",
        "--episodes",
        "1",
        "--v",
        "40",
        "--mu",
        "1",
        "--actuator-hz",
        "5",
        "--no-margins",
        "--quiet",
        "--out",
    ],
    "margins": ["margins", "lqg", "--v", "40", "--mu", "1", "--actuator-hz", "5", "--out"],
    "paper": ["paper", "--quiet", "--out"],
    "train": ["train", "--steps", "64", "--no-progress", "--out"],
    "crosscheck": ["crosscheck", "lqg", "--episodes", "1", "--out"],
}


@pytest.mark.parametrize("case", ["inside a file", "unwritable", "empty"])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_bad_output_paths_give_one_line(command: str, case: str, tmp_path: Path, capsys) -> None:
    path = _paths(tmp_path)[case]
    assert main([*COMMANDS[command], path]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"lanekeep {command}: error: --out"), err
    assert ".lanekeep-probe" not in err[0]
    if case != "empty":
        assert path in err[0]  # the user's path, not an internal temporary one
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile"]


def test_existing_directory_given_as_a_file(tiny_run: Path, tmp_path: Path, capsys) -> None:
    _paths(tmp_path)
    out = tmp_path / "adir"
    assert main(["linearize", str(tiny_run), "--v", "40", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"lanekeep linearize: error: --out: {out} is a directory"]
    assert sorted(p.name for p in out.iterdir()) == ["x"]


def test_closed_pipe_is_one_line_not_a_traceback() -> None:
    cmd = f"{sys.executable} -m studies.cli controllers --json | head -c 10"
    res = subprocess.run(
        ["bash", "-c", f"set -o pipefail; {cmd}"], capture_output=True, text=True, timeout=120
    )
    assert len(res.stdout) == 10
    assert "Traceback" not in res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines in ([], ["lanekeep controllers: error: the output pipe was closed early"])


# --------------------------------------------------------------------------- blame
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("blame") / "run"
    assert (
        main(
            [
                "train",
                "--steps",
                "64",
                "--no-progress",
                "--scenario",
                "nominal",
                "--eval-episodes",
                "1",
                "--env-kwargs",
                "episode_steps:100",
                "event_time_range:[0.2, 1.5]",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


def _edited(run: Path, tmp_path: Path, edit) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    cfg = yaml.safe_load((copy / "config.yml").read_text())
    edit(cfg)
    (copy / "config.yml").write_text(yaml.safe_dump(cfg) if cfg else "")
    return copy


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda c: c.update(algo="dqn"), "algo 'dqn' is not one of ppo, sac, td3"),
        (lambda c: c.update(algo="sac"), "says algo sac, but"),
        (lambda c: c["env"].update(history=9), "disagree: the config's env gives observations"),
        (lambda c: c["env"].update(v_range=[-1, 5]), "v_range[0] must lie in [1.0, 150.0]"),
        (lambda c: c["eval_env"].update(mu_range=[0.5, 2]), "mu_range"),
        (lambda c: c.clear(), "expected a mapping of config keys, got an empty file"),
    ],
    ids=[
        "unknown algo",
        "other algo",
        "other history",
        "bad env value",
        "bad eval env value",
        "empty",
    ],
)
def test_an_edited_config_is_blamed_not_the_model(tiny_run, tmp_path, edit, words, capsys):
    run = _edited(tiny_run, tmp_path, edit)
    assert main(["evaluate", str(run), "--episodes", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert words in err and "config.yml" in err and "corrupt model" not in err, err


def test_a_model_with_non_finite_weights_is_named(tiny_run, tmp_path, capsys) -> None:
    """A model file whose weights are NaN (a diverged training, or an edited file) is named
    when it is loaded, not reported as torch's complaint about a NaN distribution."""
    import torch
    from stable_baselines3 import PPO

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    model = PPO.load(run / "best" / "model.zip", device="cpu")
    with torch.no_grad():
        model.policy.action_net.bias.fill_(float("nan"))
    model.save(run / "best" / "model.zip")
    out = tmp_path / "ev"
    assert main(["evaluate", str(run), "--episodes", "1", "--no-progress", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "best/model.zip: the policy's weights are not finite" in err and "action_net.bias" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_a_corrupt_replay_buffer_is_named(tmp_path: Path, capsys) -> None:
    out = tmp_path / "sac"
    args = [
        "train",
        "--algo",
        "sac",
        "--steps",
        "600",
        "--eval-freq",
        "300",
        "--eval-episodes",
        "1",
        "--no-progress",
        "--env-kwargs",
        "episode_steps:100",
        "event_time_range:[0.2, 1.5]",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    buf = next((out / "checkpoints").glob("replay_buffer_*_steps.pkl"))
    buf.write_bytes(b"not a pickle")
    for p in (out / "checkpoints").glob("*"):  # keep only the checkpoint of that buffer
        if buf.name.split("_")[2] not in p.name:
            p.unlink()
    assert main(["train", "--resume", "--out", str(out), "--steps", "900", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"corrupt checkpoint file {buf}" in err and "model.zip" not in err


def test_report_eval_v_and_short_episode_name_what_the_user_gave(capsys, tmp_path) -> None:
    assert main(["report", "lqg", "--eval-v", "-4", "--out", str(tmp_path / "r")]) == 2
    assert "--eval-v (evaluation speed) must lie in" in capsys.readouterr().err
    assert main(["evaluate", "lqg", "--episodes", "1", "--env-kwargs", "episode_steps:10"]) == 2
    assert "episode_steps 10 x dt 0.02 s = 0.2 s" in capsys.readouterr().err


# --------------------------------------------------------------------------- env
def test_step_after_the_end_warns_once_per_episode() -> None:
    env = LaneKeepEnv("nominal", episode_steps=5, event_time_range=(0.0, 0.05))
    env.reset(seed=0)
    for _ in range(5):
        *_, trunc, _info = env.step(np.zeros(1))
    assert trunc
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        obs, *_ = env.step(np.zeros(1))
        env.step(np.zeros(1))
    msgs = [str(w.message) for w in got if "after the episode ended" in str(w.message)]
    assert len(msgs) == 1 and np.isfinite(obs).all()
    env.reset(seed=1)
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        env.step(np.zeros(1))
    assert not [w for w in got if "after the episode ended" in str(w.message)]


def test_first_render_mid_episode_shows_the_whole_episode() -> None:
    env = LaneKeepEnv("nominal", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(30):
        env.step(np.array([0.1]))
    frame = env.render()
    assert frame.ndim == 3
    assert len(env._renderer.t) == 31  # the reset and every step, not only the last one

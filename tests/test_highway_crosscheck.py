"""``lanekeep crosscheck``: paired runs on the linear env and on highway-env's vehicle."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import pytest
from known_policies import reference_policy, save_run

from studies.cli import main
from studies.crosscheck import _limit, crosscheck, linearity_sweep
from studies.evaluate import evaluate

#: Shortened nominal episodes for the fast tests: 5 s, the curvature step in 1-4 s.
SHORT = {"episode_steps": 250, "event_time_range": (1.0, 4.0)}


@pytest.fixture(scope="module")
def learned_run(tmp_path_factory) -> Path:
    """A run directory of a PPO policy with known weights (a PD law on dy_S with curvature
    feedforward), as the README's learned runs are loaded."""
    pol = reference_policy(
        {"dy_S[k]": -0.5078125, "dy_S[k-1]": 0.5, "rho_ref[k]": 0.09375},
        saturation=0.05,
        env={"observe": ["dy_S", "v", "rho_ref"], "history": 1, "command_history": 1},
    )
    return save_run(pol, tmp_path_factory.mktemp("runs") / "pd")


def test_lqg_and_a_learned_run_complete_20_nominal_episodes(learned_run: Path) -> None:
    specs = ["lqg", str(learned_run)]
    res = crosscheck(specs, "nominal", 20, 0, progress=False, **SHORT)
    ev = evaluate(specs, "nominal", 20, 0, progress=False, **SHORT)
    for name in res.controllers:
        lin, hw = res.per_episode[name]["linear"], res.per_episode[name]["highway"]
        assert len(lin) == len(hw) == 20
        # the linear column is `lanekeep evaluate` on the same seeds, exactly
        assert [asdict(m) for m in lin] == [asdict(m) for m in ev.per_episode[name]]
        s = res.summary[name]
        for k in ("peak_dy_m", "rms_dy_m", "peak_ay"):
            diffs = [getattr(b, k) - getattr(a, k) for a, b in zip(lin, hw, strict=True)]
            assert s[k]["diff"] == pytest.approx(sum(diffs) / 20)
        assert s["departures"]["highway"] == sum(m.failed for m in hw)
        worst = res.worst[name]
        assert worst["linear"].episode == worst["highway-env"].episode
        assert [m.seed for m in hw] == list(range(20))
    assert res.draws == ev.draws


def test_cli_writes_the_report(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cc"
    rc = main(
        [
            "crosscheck",
            "lqg",
            "--episodes",
            "2",
            "--env-kwargs",
            "episode_steps:150",
            "event_time_range:[1,2]",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "crosscheck.json",
        "crosscheck_worst_0.png",
        "report.md",
    ]
    data = json.loads((out / "crosscheck.json").read_text())
    lin = data["per_episode"]["lqg"]["linear"]
    assert data["summary"]["lqg"]["peak_dy_m"]["linear"] == pytest.approx(
        sum(m["peak_dy_m"] for m in lin) / 2
    )
    assert "| lqg | lane departures |" in (out / "report.md").read_text()
    assert "highway-env" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["nosuch"], "nosuch"),
        (["lqg", "--scenario", "nosuch"], "scenario"),
        (["lqg", "--env-kwargs", "v_range:[1,40]"], "v_range"),
        (["lqg", "--episodes", "0"], "episodes"),
    ],
)
def test_bad_input_is_a_clear_error_and_writes_nothing(tmp_path, capsys, argv, message) -> None:
    out = tmp_path / "never"
    assert main(["crosscheck", *argv, "--no-progress", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "lanekeep crosscheck: error:" in err and message in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_limit_is_the_log_interpolated_crossing() -> None:
    # crossing between 2 and 4, a third of the way in deviation: 2 * 2^(1/3) in amplitude
    assert _limit([1, 2, 4], [0.01, 0.03, 0.09], 0.05) == pytest.approx(2 * 2 ** (1 / 3))
    assert _limit([1, 2], [0.01, 0.02], 0.05) is None
    assert _limit([1, 2], [0.06, 0.07], 0.05) == 1


def test_sweep_small_amplitudes_hold_and_the_limit_is_consistent() -> None:
    sw = linearity_sweep(
        "lqg", speeds=(40.0,), curve_scales=(1.0,), steer_deg=(0.1, 30.0), duration=2.0
    )
    # the 0.1 deg step is the step-response test's case: within 2 %
    assert sw.steer_dev[40.0][0] < 0.02
    lim = sw.steer_limit[40.0]
    if sw.steer_dev[40.0][1] > sw.threshold:
        assert 0.1 < lim < 30.0
    else:
        assert lim is None


@pytest.mark.slow
def test_a_trained_run_completes_20_full_nominal_episodes(tmp_path: Path) -> None:
    """A PPO run trained here (not known weights) and lqg through the CLI on 20 full-length
    nominal episodes at v = 40 m/s on both simulators."""
    from agents.config import resolve_config
    from agents.train import train

    cfg = resolve_config(
        algo="ppo",
        scenario="nominal",
        preset="small",
        steps=4096,
        seed=0,
        env_kwargs={"v_range": [40.0, 40.0]},
        eval_episodes=1,
        eval_freq=4096,
    )
    run = train(cfg, tmp_path / "run", progress=False).run_dir
    out = tmp_path / "cc"
    assert (
        main(
            [
                "crosscheck",
                "lqg",
                str(run),
                "--env-kwargs",
                "v_range:[40,40]",
                "--no-progress",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    data = json.loads((out / "crosscheck.json").read_text())
    for name in data["controllers"]:
        assert len(data["per_episode"][name]["highway"]) == 20
        assert len(data["per_episode"][name]["linear"]) == 20
    assert not math.isnan(data["summary"][data["controllers"][1]]["peak_dy_m"]["highway"])

"""Margin-aware training (agents/loop_training.py): the loop loss inside PPO and SAC runs."""

from __future__ import annotations

import csv
import dataclasses

import pytest

from agents.config import resolve_config
from agents.loop_loss import LoopSpec
from agents.policy import LearnedController
from agents.train import train
from studies.audit import audit_grid

ENV = {
    "episode_steps": 200,
    "event_time_range": [0.5, 3.0],
    "v_range": [40.0, 40.0],
    "observe": ["dy_S", "dy_T", "r", "rho_ref"],
    "delta_max": 0.05,
}
LOOP = {"mu": [0.5, 1.0], "actuator_hz": [5.0], "n_omega": 300, "steps": 2, "learning_rate": 1e-3}


def _cfg(algo: str, steps: int, loop: dict | None, **params):
    cfg = resolve_config(
        algo=algo,
        scenario="nominal",
        preset="small",
        steps=steps,
        seed=2,
        params=params or None,
        env_kwargs=ENV,
        eval_episodes=1,
        eval_freq=steps // 2,
    )
    return dataclasses.replace(cfg, loop=LoopSpec.from_dict(loop).to_dict() if loop else {})


@pytest.mark.parametrize(
    ("algo", "params"),
    [("ppo", {}), ("sac", {"learning_starts": 100, "policy_kwargs": {"net_arch": [16, 16]}})],
)
def test_loop_run_logs_the_audit_and_loads_as_plain_sb3(tmp_path, algo, params):
    steps = 4096 if algo == "ppo" else 1000  # enough iterations for SB3 to dump its logs
    loop = {**LOOP, "every": 1 if algo == "ppo" else 50}
    res = train(_cfg(algo, steps, loop, **params), tmp_path / "run", progress=False)
    run = res.run_dir
    with (run / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2  # eval_freq = steps / 2
    for key in (
        "meets_requirement",
        "worst_disk_alpha",
        "worst_phase_margin_deg",
        "least_damping",
        "worst_H_ratio",
        "stable_points",
    ):
        assert key in rows[0]
    assert {float(r["points"]) for r in rows} == {2.0}
    progress = next((run / "tb").rglob("progress.csv")).read_text()
    assert "loop/total" in progress and "audit/worst_disk_alpha" in progress
    c = LearnedController(run, "final")  # an ordinary PPO / SAC file
    assert c.policy.config.loop["mu"] == [0.5, 1.0]


def test_bad_loop_config_names_the_key():
    from agents.loop_training import loop_class

    with pytest.raises(ValueError, match="unknown key"):
        _cfg("ppo", 1024, {"targts": {}})
    with pytest.raises(ValueError, match="ppo or sac"):
        loop_class("td3")


@pytest.mark.slow
def test_loop_loss_raises_the_worst_disk_margin(tmp_path):
    """The robust preset (linear actor) with and without its loop loss, same seed, same
    steps (400k): the run with the loss ends with a larger worst disk margin (python-control
    audit of the final models at v = 40, mu 0.5 and 1, 5 and 10 Hz)."""
    alphas = {}
    for name in ("plain", "loop"):
        cfg = resolve_config(
            algo="ppo",
            scenario="train",
            preset="robust",
            steps=400_000,
            seed=0,
            eval_episodes=1,
            eval_freq=200_000,
        )
        if name == "plain":
            cfg = dataclasses.replace(cfg, loop={})
        train(cfg, tmp_path / name, progress=False)
        g = audit_grid(LearnedController(tmp_path / name, "final"), [40.0], [0.5, 1.0], [5.0, 10.0])
        alphas[name] = min(p.disk_margin_alpha for p in g.points)
    assert alphas["loop"] > alphas["plain"] + 0.05, alphas

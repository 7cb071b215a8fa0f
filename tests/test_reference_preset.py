"""The PPO ``reference`` preset meets the nominal requirement (slow: one full training run).

It trains ``lanekeep train --algo ppo --scenario train --preset reference`` (2M steps on 32
batched envs, about 2 min on the 2-core machine) and checks what
``benchmarks/train_reference.py`` reports: a periodic evaluation meets 0.15 m, and the run's
best model, rebuilt from the run directory as deployed, keeps peak |dy_S| <= 0.15 m with no
lane departure on 20 seeded ``nominal`` episodes at v = 40 m/s, with constant mu and with
0-2 abrupt mu steps per episode.
"""

from __future__ import annotations

import csv

import pytest

from agents.callbacks import evaluate_policy_batched
from agents.config import resolve_config
from agents.policy import load_deployed
from agents.train import train
from lanekeep_env.requirements import REQUIREMENTS
from lanekeep_env.vector_env import LaneKeepVectorEnv


@pytest.mark.slow
def test_reference_ppo_meets_the_nominal_requirement(tmp_path):
    cfg = resolve_config(algo="ppo", scenario="train", preset="reference", seed=0)
    assert cfg.hyperparams["use_sde"] and cfg.n_envs == 32 and cfg.vec_env == "batched"
    out = tmp_path / "run"
    train(cfg, out, progress=False)
    limit = REQUIREMENTS.dy_nominal_m
    with (out / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    met = [
        int(r["steps"])
        for r in rows
        if float(r["failures"]) == 0 and float(r["max_peak_dy_S_m"]) <= limit
    ]
    assert met, [r["max_peak_dy_S_m"] for r in rows]
    pol = load_deployed(out, "best")
    for mu_steps in ([0, 0], [0, 2]):  # constant mu per episode; 0-2 abrupt mu steps
        kw = {**pol.config.env, "v_range": [40.0, 40.0], "mu_steps": mu_steps}
        res = evaluate_policy_batched(
            pol.action, lambda n, kw=kw: LaneKeepVectorEnv(n, "nominal", **kw), list(range(20))
        )
        assert res["failures"] == 0 and res["max_peak_dy_S_m"] <= limit, (mu_steps, res)

"""The sweep statistics against independent derivations: the IQM against scipy's trimmed
mean, the probability of improvement against a direct count over all pairs, performance
profiles against direct fractions, and the audit metrics of a hand-made audit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from studies.sweep_stats import (
    METRICS,
    SweepScores,
    audit_scores,
    env_scores,
    iqm,
    performance_profile,
    probability_of_improvement,
    summarize,
)


def test_iqm_is_the_25_percent_trimmed_mean() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5, 20))
    assert iqm(x) == pytest.approx(sps.trim_mean(x.ravel(), 0.25), rel=1e-12)
    y = np.arange(8.0)  # the middle half of 0..7 is 2..5
    assert iqm(y[None, :]) == pytest.approx(3.5)


def _poi_direct(x: np.ndarray, y: np.ndarray) -> float:
    """Mean over tasks of P(x > y) + P(x = y)/2 over every run pair."""
    per_task = []
    for t in range(x.shape[1]):
        a, b = x[:, t][:, None], y[:, t][None, :]
        per_task.append(np.mean((a > b) + 0.5 * (a == b)))
    return float(np.mean(per_task))


def test_probability_of_improvement_counts_pairs() -> None:
    rng = np.random.default_rng(2)
    x = rng.normal(0.3, 1, size=(4, 7))
    y = rng.normal(0.0, 1, size=(1, 7))
    assert probability_of_improvement(x, y, True) == pytest.approx(_poi_direct(x, y))
    # lower is better: P(x < y) + ties/2
    assert probability_of_improvement(x, y, False) == pytest.approx(_poi_direct(-x, -y))
    ties = np.ones((3, 2))
    assert probability_of_improvement(ties, ties, True) == pytest.approx(0.5)


def test_probability_of_improvement_equals_rliables() -> None:
    """The vectorized form against rliable's own per-task Mann-Whitney function, on scores
    with ties (rounded), equal columns, infinities and a NaN: equal to float64 rounding of a
    mean of a few hundred halves (1e-12 relative)."""
    from rliable import metrics

    rng = np.random.default_rng(9)
    for nx, ny, tasks in ((5, 1, 8), (3, 4, 2), (6, 6, 3)):
        x = np.round(rng.normal(0.2, 1, size=(nx, tasks)), 1)
        y = np.round(rng.normal(0.0, 1, size=(ny, tasks)), 1)
        x[0, 0], y[0, -1] = np.inf, -np.inf
        if nx == ny:
            y[:, 1] = x[:, 1]
        with np.errstate(invalid="ignore"):
            want = metrics.probability_of_improvement(x, y)
        assert probability_of_improvement(x, y, True) == pytest.approx(want, rel=1e-12)
    x[1, 1] = np.nan
    assert math.isnan(probability_of_improvement(x, y, True))


def test_performance_profile_is_the_fraction_better_than_tau() -> None:
    rng = np.random.default_rng(3)
    s = rng.uniform(size=(3, 10))
    taus = np.linspace(-0.1, 1.1, 13)
    assert performance_profile(s, taus, True) == pytest.approx([np.mean(s > t) for t in taus])
    assert performance_profile(s, taus, False) == pytest.approx([np.mean(s < t) for t in taus])


def _point(stable=True, pm=40.0, alpha=0.6, damp=0.4, h=0.5, bound=1.0) -> dict:
    return {
        "stable": stable,
        "phase_margin_deg": pm,
        "disk_margin_alpha": alpha,
        "min_damping": damp,
        "H_inf": h,
        "H_bound": bound,
    }


def test_audit_scores_worst_over_points_and_unstable_as_zero_margin() -> None:
    audit = {
        "points": [
            _point(),
            _point(pm=30.0, alpha=0.7, h=2.0, bound=4.0),
            _point(pm=None, alpha=None, damp=0.2),
        ],
        "summary": {"all": {"fraction": 1 / 3}},
    }
    s = audit_scores(audit)
    assert s == {
        "worst_pm_deg": 30.0,
        "worst_disk_alpha": 0.6,
        "least_damping": 0.2,
        "H_ratio": 0.5,
        "all_pass": pytest.approx(1 / 3),
    }
    audit["points"].append(_point(stable=False, pm=50.0, alpha=0.9, damp=-0.1, h=1.0))
    s = audit_scores(audit)
    assert s["worst_pm_deg"] == 0.0 and s["worst_disk_alpha"] == 0.0
    assert s["least_damping"] == -0.1 and s["H_ratio"] == math.inf


def test_env_scores_per_episode() -> None:
    eps = [
        {"peak_dy_m": 0.1, "passed": True, "failed": False, "rms_ay": 1.0},
        {"peak_dy_m": 0.4, "passed": False, "failed": True, "rms_ay": 2.0},
    ]
    s = env_scores({"controllers": ["c"], "per_episode": {"c": eps}})
    assert s["peak_dy_m"].tolist() == [0.1, 0.4] and s["pass"].tolist() == [1.0, 0.0]
    assert s["departure"].tolist() == [0.0, 1.0] and s["rms_ay"].tolist() == [1.0, 2.0]


def _scores(rng, runs: int, episodes: int, shift: float) -> dict[str, np.ndarray]:
    out = {}
    for m in METRICS:
        tasks = episodes if m.kind == "env" else 1
        out[m.key] = rng.normal(shift, 1.0, size=(runs, tasks))
    return out


def test_summarize_intervals_bracket_the_iqm_and_are_reproducible() -> None:
    rng = np.random.default_rng(4)
    scores = SweepScores(
        learned={"ppo/x/train": _scores(rng, 5, 8, 1.0)},
        classical={"lqg": _scores(rng, 1, 8, 0.0)},
        cells={"ppo/x/train": [f"c{i}" for i in range(5)]},
    )
    a = summarize(scores, reps=300, seed=7)
    assert a == summarize(scores, reps=300, seed=7)
    for m in METRICS:
        e = a["learned"]["ppo/x/train"][m.key]
        assert e["iqm"] == pytest.approx(iqm(scores.learned["ppo/x/train"][m.key]))
        assert e["ci"][0] <= e["iqm"] <= e["ci"][1] and e["ci"][0] < e["ci"][1]
        c = a["classical"]["lqg"][m.key]
        if m.kind == "audit":  # one deterministic value: exact, no interval
            assert c["exact"] and c["ci"][0] == c["ci"][1] == c["iqm"]
        else:  # bootstrapped over the episodes
            assert c["ci"][0] < c["iqm"] < c["ci"][1]
        p = a["improvement"]["ppo/x/train vs lqg"][m.key]
        x, y = scores.learned["ppo/x/train"][m.key], scores.classical["lqg"][m.key]
        sign = 1 if m.higher_is_better else -1
        assert p["p"] == pytest.approx(_poi_direct(sign * x, sign * y))
        assert p["ci"][0] <= p["p"] <= p["ci"][1]

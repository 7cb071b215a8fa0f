"""The H-infinity design (classical.hinf): the achieved weighted norm against the gamma of
the synthesis by an independent frequency sweep, and the design as it runs."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from classical.hinf import HinfWeights, hinf_design

FULL = HinfWeights(measure=("dy_S", "dy_T", "r", "rho_ref"))


@pytest.mark.parametrize(
    "v, w",
    [(20.0, HinfWeights()), (40.0, HinfWeights()), (40.0, FULL)],
    ids=["v20", "v40", "v40-four-signals"],
)
def test_weighted_closed_loop_norm_is_below_the_gamma_of_the_synthesis(v, w):
    """||T_zw||inf of the generalized plant closed by K, from the largest singular value on
    a dense grid (20 000 points, log-spaced 1e-4 to 1e5 rad/s, and DC): below the
    suboptimal gamma that sb10fd was given, and not below the optimal gamma of hinfsyn
    (the infimum; the grid can only underestimate the peak, so the bound is one-sided)."""
    d = hinf_design(v, w)
    m = len(w.measure)
    assert list(d.K.input_labels) == list(w.measure)
    ys, ws = [f"y{j}" for j in range(1, m + 1)], [f"w{j}" for j in range(1, m + 1)]
    K = ct.ss(d.K.A, d.K.B, d.K.C, d.K.D, inputs=ys, outputs=["u"])
    cl = ct.interconnect([d.plant, K], inputs=["rho", *ws], outputs=["zH", "zu", "za"])
    assert np.max(np.real(ct.poles(cl))) < 0  # internally stable on the design model
    om = np.concatenate([[0.0], np.geomspace(1e-4, 1e5, 20_000)])
    F = ct.frequency_response(cl, om).complex  # (outputs, inputs, omega)
    sv = np.array([np.linalg.svd(F[:, :, k], compute_uv=False)[0] for k in range(len(om))])
    peak = float(sv.max())
    assert peak < d.gamma
    # no stabilizing controller does better than gamma_opt; the grid misses a peak by
    # less than its 0.06 % spacing in frequency can hide at these broad peaks
    assert peak >= d.gamma_opt * (1 - 1e-3)
    assert d.gamma == pytest.approx(w.gamma_factor * d.gamma_opt)


def test_bad_weights_are_refused():
    with pytest.raises(ValueError, match="gamma_factor must be > 1"):
        HinfWeights(gamma_factor=1.0)
    with pytest.raises(ValueError, match="kb must be a finite number > 0"):
        HinfWeights(kb=-1.0)
    with pytest.raises(ValueError, match="measure: distinct signals"):
        HinfWeights(measure=("dy_S", "gps"))


def test_weight_tuning_keeps_the_best_synthesis_it_scored():
    """tune_weights: every candidate lies within the search bounds, and the best one's
    score is what weights_score gives it again (the same synthesis and audit)."""
    from dataclasses import replace

    from studies.hinf_tuning import TUNED, tune_weights, weights_score

    grid = ((40.0,), (0.5,), (5.0,))
    res = tune_weights(FULL, "paper", grid=grid, fevals=2, popsize=2, seed=3)
    assert res["fevals"] == 2 and len(res["history"]) == 2
    for h in res["history"]:
        for name, (lo, hi) in TUNED.items():
            assert lo * (1 - 1e-12) <= h[name] <= hi * (1 + 1e-12), name
    assert res["worst_ratio"] == max(h["worst_ratio"] for h in res["history"])
    w = replace(FULL, **{k: res["weights"][k] for k in TUNED})
    assert weights_score(w, "paper", grid)[0] == res["worst_ratio"]

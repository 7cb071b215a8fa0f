"""The H-infinity design (classical.hinf): the achieved weighted norm against the gamma of
the synthesis by an independent frequency sweep, and the design as it runs."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from classical.hinf import HinfWeights, hinf_design


@pytest.mark.parametrize("v", [20.0, 40.0])
def test_weighted_closed_loop_norm_is_below_the_gamma_of_the_synthesis(v):
    """||T_zw||inf of the generalized plant closed by K, from the largest singular value on
    a dense grid (20 000 points, log-spaced 1e-4 to 1e5 rad/s, and DC): below the
    suboptimal gamma that sb10fd was given, and not below the optimal gamma of hinfsyn
    (the infimum; the grid can only underestimate the peak, so the bound is one-sided)."""
    d = hinf_design(v)
    K = ct.ss(d.K.A, d.K.B, d.K.C, d.K.D, inputs=["y1", "y2"], outputs=["u"])
    cl = ct.interconnect([d.plant, K], inputs=["rho", "w1", "w2"], outputs=["zH", "zu", "za"])
    assert np.max(np.real(ct.poles(cl))) < 0  # internally stable on the design model
    w = np.concatenate([[0.0], np.geomspace(1e-4, 1e5, 20_000)])
    F = ct.frequency_response(cl, w).complex  # (outputs, inputs, omega)
    sv = np.array([np.linalg.svd(F[:, :, k], compute_uv=False)[0] for k in range(len(w))])
    peak = float(sv.max())
    assert peak < d.gamma
    # no stabilizing controller does better than gamma_opt; the grid misses a peak by
    # less than its 0.06 % spacing in frequency can hide at these broad peaks
    assert peak >= d.gamma_opt * (1 - 1e-3)
    assert d.gamma == pytest.approx(HinfWeights().gamma_factor * d.gamma_opt)


def test_bad_weights_are_refused():
    with pytest.raises(ValueError, match="gamma_factor must be > 1"):
        HinfWeights(gamma_factor=1.0)
    with pytest.raises(ValueError, match="kb must be a finite number > 0"):
        HinfWeights(kb=-1.0)

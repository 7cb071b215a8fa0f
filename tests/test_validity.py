"""Validity of the linearization (agents/validity.py) on policies with known weights."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from known_policies import float32_resolution, reference_policy

from agents.linearize import discrete_plant, linearize
from agents.validity import (
    compare_step,
    jacobian_spread,
    lipschitz_bound,
    validity_study,
)
from lanekeep_env.params import SensorGeometry

V = 40.0
W_PD = {"dy_S[k]": -0.5078125, "dy_S[k-1]": 0.5, "rho_ref[k]": 0.09375}
ENV_PD = {"observe": ["dy_S", "v", "rho_ref"], "history": 1, "command_history": 1}


def test_linear_policy_env_equals_forced_response():
    """An exactly linear policy: env closed loop == ct.forced_response at every amplitude."""
    p = reference_policy(W_PD, env=ENV_PD)
    lin = linearize(p, V)
    # up to 1.5 x: |dy_S| < 1.5 m stays inside VecNormalize's clip (10 x 0.15 m)
    st = validity_study(p, lin, fractions=(0.01, 1.0, 1.5), max_fraction=1.5, n_samples=16)
    assert st.linear_stable and math.isinf(st.parting_fraction)
    # the float32 network's resolution, through the loop's amplification X of a relative
    # change of the law (agents.validity): deviation <= (1 + X) (m + 1) u C
    tol = (1.0 + st.amplification.step_change) * float32_resolution(p, W_PD)
    for c in st.comparisons:
        assert c.deviation < tol, (c, tol)
        assert not (c.angle_limit_active or c.rate_limit_active or c.terminated)
    assert st.spread.max_rel_deviation == 0.0
    assert "up to 1.5 x" in st.verdict()
    # beyond, the observation clip saturates the command: the study sees it
    c = compare_step(p, lin, 2.0)
    assert c.deviation > 0.1


def _tanh_loop_numpy(w: np.ndarray, s: float, amp: float, n: int, k0: int) -> np.ndarray:
    """Independent simulation: ZOH plant by ct.sample_system, a = s tanh(w.o/s) by hand."""
    P = discrete_plant(V, 1.0, 10.0, 0.02, SensorGeometry())
    A, B, C = P.A, P.B, P.C
    iS = list(P.output_labels).index("dy_S")
    x = np.zeros(A.shape[0])
    prev_dy = 0.0
    dys = np.zeros(n)
    for k in range(n):
        rho = amp if k >= k0 else 0.0
        dy = float(C[iS] @ x)
        if k == 0:
            prev_dy = dy  # reset fills the history with the first sample
        o = np.array([dy / 0.15, rho / 0.005, prev_dy / 0.15])
        a = min(1.0, max(-1.0, s * math.tanh(float(w @ o) / s)))
        x = A @ x + B @ np.array([0.15 * a, rho])
        dys[k], prev_dy = dy, dy
    return dys


def test_tanh_policy_parts_at_bisected_amplitude():
    s = 0.2
    p = reference_policy(W_PD, env=ENV_PD, saturation=s)
    lin = linearize(p, V)
    st = validity_study(p, lin, n_samples=64, rel_tol=0.01)
    f = st.parting_fraction
    assert 0.01 < f < 2.0
    devs = {c.fraction: c.deviation for c in st.comparisons}
    below = max(x for x in devs if x < f)
    assert devs[f] > 0.1 >= devs[below] and f / below - 1 <= 0.011
    # deviation grows with amplitude (up to the parting point)
    fr = sorted(x for x in devs if x <= f)
    assert all(devs[a] <= devs[b] for a, b in itertools.pairwise(fr))
    # the policy response of the study equals an independent simulation
    c = compare_step(p, lin, 0.5, duration=2.0)
    ref = _tanh_loop_numpy(
        np.array([W_PD["dy_S[k]"], W_PD["rho_ref[k]"], W_PD["dy_S[k-1]"]]),
        s,
        0.5 * 0.2 * 9.81 / V**2,
        100,
        10,
    )
    assert c.peak_dy_S_policy == pytest.approx(np.max(np.abs(ref)), rel=1e-5)


def test_jacobian_spread_bounds_for_tanh_policy():
    s = 0.2
    w = np.array([W_PD["dy_S[k]"], W_PD["dy_S[k-1]"], W_PD["rho_ref[k]"]])
    p = reference_policy(W_PD, env=ENV_PD, saturation=s)
    lin = linearize(p, V)
    nw = float(np.linalg.norm(w))
    assert lipschitz_bound(p) == pytest.approx(nw, rel=1e-6)  # ||W1|| ||W2|| = (|w|/s) s
    tiny = jacobian_spread(p, lin, radius=1e-4, n_samples=32)
    assert tiny.max_rel_deviation < 1e-6
    for r in (0.1, 0.5):
        sp = jacobian_spread(p, lin, radius=r, n_samples=128, seed=1)
        # J = w sech^2(w.o/s), |w.o| <= r |w|: the deviation is at most 1 - sech^2(r|w|/s)
        assert 0.0 < sp.max_rel_deviation <= 1 - 1 / math.cosh(r * nw / s) ** 2 + 1e-9
        assert sp.lipschitz_estimate <= nw * (1 + 1e-6) <= sp.lipschitz_bound * (1 + 1e-6)
    with pytest.raises(ValueError, match="radius"):
        jacobian_spread(p, lin, radius=0.0)


def test_bad_inputs_raise():
    p = reference_policy(W_PD, env=ENV_PD)
    lin = linearize(p, V)
    with pytest.raises(ValueError, match="mu"):
        validity_study(p, lin, mu=0.0)
    with pytest.raises(ValueError, match="fractions"):
        validity_study(p, lin, fractions=(0.1, -1.0))
    with pytest.raises(ValueError, match="weights"):
        reference_policy({"nope[k]": 1.0}, env=ENV_PD)

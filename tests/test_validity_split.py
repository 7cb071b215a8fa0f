"""Validity split into its two effects (agents/validity.py): the controller's own
nonlinearity (open-loop fidelity), the loop's amplification, the operating point, the case.

Policies with known weights (:func:`known_policies.reference_policy`); every expected
number is derived here by hand from the weights, not taken from the code under test.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from known_policies import float32_resolution, reference_policy
from scipy.optimize import brentq

from agents.linearize import Linearization, closed_loop, discrete_plant, linearize
from agents.validity import (
    AffinePolicy,
    classify_validity,
    compare_step,
    linear_loop,
    linear_step_response,
    loop_amplification,
    open_loop_deviation,
    policy_step_response,
    validity_study,
)

V = 40.0
NOMINAL = 0.2 * 9.81 / V**2
#: PD on dy_S plus curvature feedforward (as in test_validity.py), float32-exact weights.
W_PD = {"dy_S[k]": -0.5078125, "dy_S[k-1]": 0.5, "rho_ref[k]": 0.09375}
ENV_PD = {"observe": ["dy_S", "v", "rho_ref"], "history": 1, "command_history": 1}
#: A lightly damped PD (closed-loop damping ~0.01 at mu = 1, 10 Hz): a fragile loop.
W_LIGHT = {"dy_S[k]": -0.5, "dy_S[k-1]": 0.46875, "rho_ref[k]": 0.09375}


def _w(policy, weights) -> np.ndarray:
    """The weight vector over the observation entries (others 0)."""
    return np.array([weights.get(nm, 0.0) for nm in policy.builder.names])


def _dev(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# ---------------------------------------------------------------------------------------
# Open-loop (controller) fidelity
# ---------------------------------------------------------------------------------------


def _float32_bound(policy, w, bias, obs, a, ulps: float = 1.0) -> np.ndarray:
    """Per-sample bound [rad] on the float32 error of the policy's command ``a``.

    The observations and weights are float32 numbers (the same for the policy and the hand
    or float64 law). The float32 dot product w.o plus the bias errs by at most
    gamma_{n+1} (sum |w_i o_i| + |bias|), gamma_m = m u / (1 - m u), u = 2^-24, in any
    summation order (it cancels: the terms are ~10x the result); a 1-Lipschitz activation
    passes that on and adds its own rounding, the output layer and SB3's float32 action one
    more each: ``ulps`` u |a| in all.
    """
    u = 2.0**-24
    m = w.size + 1
    gamma = m * u / (1 - m * u)
    terms = np.abs(obs * w).sum(axis=1) + abs(bias)
    return policy.delta_max * (gamma * terms + ulps * u * np.abs(a))


@pytest.mark.parametrize("bias", [0.0, 0.015625])
def test_exactly_linear_policy_has_open_loop_fidelity_zero(bias):
    """a = w.o + bias is its own linearization: e_ol = 0 at every amplitude up to float32
    rounding (bounded by hand), also with a trim, whose transient the amplitude-0 episode
    carries (the incremental definition)."""
    p = reference_policy(W_PD, bias=bias, env=ENV_PD)
    lin = linearize(p, V)
    w = _w(p, W_PD)
    assert lin.trim == pytest.approx(p.delta_max * bias, rel=1e-6)
    fr = (1e-3, 0.01, 0.1, 1.0)
    st = validity_study(p, lin, fractions=fr, max_fraction=1.0, n_samples=8)
    assert {c.fraction for c in st.comparisons} == set(fr)
    b = policy_step_response(p, 0.0, V)
    for c in st.comparisons:
        r = policy_step_response(p, c.amplitude, V)
        lin_inc = p.delta_max * ((r["obs"] - b["obs"]) @ w)
        bound = sum(_float32_bound(p, w, bias, x["obs"], x["obs"] @ w + bias) for x in (r, b))
        assert c.open_loop_deviation <= np.max(bound) / np.max(np.abs(lin_inc)), c
        if bias == 0.0:  # then the baseline is o* itself: the float32 resolution of the law
            res = float32_resolution(p, W_PD)  # (m + 1) u C, and through the loop (1 + X)
            assert c.open_loop_deviation < res, (c, res)
            assert c.deviation < (1.0 + st.amplification.step_change) * res, (c, res)
    assert math.isinf(st.open_loop_parting_fraction) and math.isinf(st.parting_fraction)
    assert st.case == "trustworthy" and "(case c)" in st.verdict()
    # the measure is not blind: the same observations against a 1 % stronger law give 1 %
    r = policy_step_response(p, NOMINAL, V)
    lin2 = dataclasses.replace(lin, jacobian=lin.jacobian * 1.01)
    e = open_loop_deviation(lin2, r["obs"], r["delta"], b["obs"], b["delta"])
    assert e == pytest.approx(0.01 / 1.01, rel=1e-3)


def test_tanh_policy_open_loop_parts_where_its_saturation_begins():
    """a = s tanh(w.o/s): with u_k = w.o_k on the recorded observations and U = max|u_k|,
    e_ol = max|s tanh(u/s) - u| / max|u| = 1 - s tanh(U/s)/U (x - s tanh(x/s) is odd and
    grows with |x|), so e_ol > 10 % exactly where U/s passes x0, tanh(x0)/x0 = 0.9."""
    s = 0.2
    p = reference_policy(W_PD, env=ENV_PD, saturation=s)
    lin = linearize(p, V)
    w = _w(p, W_PD)
    x0 = brentq(lambda x: math.tanh(x) / x - 0.9, 0.1, 2.0)
    st = validity_study(p, lin, n_samples=8, rel_tol=0.01)

    def hand(f: float) -> tuple[float, float, float]:
        r = policy_step_response(p, f * NOMINAL, V)
        ok = np.all(np.isfinite(r["obs"]), axis=1)
        o = r["obs"][ok]
        u = o @ w  # the linear law (delta_lin / delta_max); here o* = 0 in w's entries
        U = float(np.max(np.abs(u)))
        # the policy steered delta_max s tanh(w.n/s), n = o clipped by VecNormalize at
        # +-10, up to float32 (tanh: 4 ulps, 2 more)
        oc = np.clip(o, -p.clip_obs, p.clip_obs)
        a = s * np.tanh((oc @ w) / s)
        bound = _float32_bound(p, w, 0.0, oc, a, ulps=6.0)
        assert np.all(np.abs(r["delta"][ok] - p.delta_max * a) <= bound)
        # |max|x + err| - max|x|| <= max|err|: the hand value's float32 uncertainty
        tol = float(np.max(bound)) / (p.delta_max * U)
        e = float(np.max(np.abs(a - u))) / U
        if np.all(np.abs(o) < p.clip_obs):  # then the closed form holds
            assert e == pytest.approx(1.0 - s * math.tanh(U / s) / U, rel=1e-9, abs=1e-15)
        return e, U / s, tol

    for c in st.comparisons:
        e, _, tol = hand(c.fraction)
        assert abs(c.open_loop_deviation - e) <= tol + 1e-12, c
    f_ol = st.open_loop_parting_fraction
    assert 0.01 < f_ol < 2.0
    below = max(c.fraction for c in st.comparisons if c.fraction < f_ol)
    assert f_ol / below - 1 <= 0.011
    (e_hi, x_hi, _), (e_lo, x_lo, _) = hand(f_ol), hand(below)
    assert e_hi > 0.1 >= e_lo and x_hi > x0 >= x_lo
    # the closed loop parts too (W_PD amplifies little: case a, the controller's own)
    assert st.case == "nonlinear" and "(case a)" in st.verdict()
    assert st.amplification.step_change < 2.0


def test_affine_law_in_env_reproduces_linear_closed_loop():
    """a* + J (o - o*) run in the env is the linear closed loop (< 1e-4), at both points."""
    p = reference_policy(W_PD, env=ENV_PD, saturation=0.2, bias=0.015625)
    lin = linearize(p, V)
    aff = AffinePolicy(p, lin)
    assert lin.trim != 0.0
    for f in (0.01, 1.0):
        r = policy_step_response(aff, f * NOMINAL, V)
        li = linear_step_response(lin, f * NOMINAL, trim=True)
        assert not r["terminated"]
        assert _dev(r["dy_S"], li["dy_S"]) < 1e-4 and _dev(r["delta"], li["delta"]) < 1e-4
    # at the equilibrium: episodes start there (dy0), increments against the linear loop
    leq = linearize(p, V, at="equilibrium")
    aff = AffinePolicy(p, leq)
    base = policy_step_response(aff, 0.0, V, dy0=leq.point_dy)
    r = policy_step_response(aff, NOMINAL, V, dy0=leq.point_dy)
    li = linear_step_response(leq, NOMINAL)
    assert _dev(r["dy_S"] - base["dy_S"], li["dy_S"]) < 1e-4
    assert _dev(r["delta"] - base["delta"], li["delta"]) < 1e-4
    # ... while the real (tanh) policy is not the affine law at that amplitude
    assert compare_step(p, leq, 1.0).deviation > 1e-2


# ---------------------------------------------------------------------------------------
# Loop amplification
# ---------------------------------------------------------------------------------------


def _scaled(weights, env, factor):
    return linearize(reference_policy({k: factor * x for k, x in weights.items()}, env=env), V)


def _H(lin: Linearization, omega: np.ndarray) -> np.ndarray:
    P = discrete_plant(V, 1.0, 10.0, lin.dt, lin.geometry)
    return closed_loop(lin.controller, P).frequency_response(omega).complex[0, 0]


def test_amplification_matches_a_one_percent_change_of_the_law():
    """X predicts the change of the step response when the policy's law is 1 % larger.

    With command history the law's error also enters the command history: the prediction
    for the law, not for K(z), is the one that matches. Central differences (0.99, 1.01)
    are O(eps^2) accurate; the one-sided 1.01 change is within eps X of the derivative."""
    w = {**W_PD, "delta[k-1]": 0.25}
    lin, lp, lm = (_scaled(w, ENV_PD, f) for f in (1.0, 1.01, 0.99))
    amp = loop_amplification(linear_loop(lin, 1.0, 10.0), command_state=lin.command_state)
    kz = loop_amplification(linear_loop(lin, 1.0, 10.0))  # K(z) scaled instead
    r0, rp, rm = (linear_step_response(x, 1e-3) for x in (lin, lp, lm))
    for sig, pred in (("dy_S", amp.step_change_dy_S), ("delta", amp.step_change_delta)):
        central = np.max(np.abs(rp[sig] - rm[sig])) / 0.02 / np.max(np.abs(r0[sig]))
        assert pred == pytest.approx(central, rel=2e-3), sig
    assert amp.step_change == max(amp.step_change_dy_S, amp.step_change_delta)
    one_sided = _dev(rp["dy_S"], r0["dy_S"]) / 0.01
    assert abs(one_sided - amp.step_change_dy_S) <= 0.01 * amp.step_change_dy_S**2
    assert abs(kz.step_change_dy_S - amp.step_change_dy_S) > 0.1 * amp.step_change_dy_S
    # frequency domain: max |dH/deps| / max |H|
    om = np.logspace(-2, math.log10(math.pi / lin.dt * 0.999), 400)
    dH = (_H(lp, om) - _H(lm, om)) / 0.02
    assert amp.H_change == pytest.approx(np.max(np.abs(dH)) / np.max(np.abs(_H(lin, om))), rel=2e-3)


def test_relative_change_of_H_is_minus_T_only_for_a_dy_S_loop_without_feedforward():
    """dH/H = -T deps for a controller reading dy_S alone (no feedforward, no command
    history): H = S P_Srho, so X_H <= max|T|. With curvature feedforward it is not -T."""
    om = np.logspace(-2, math.log10(math.pi / 0.02 * 0.999), 400)
    for w, env, is_T in (
        (
            {"dy_S[k]": -0.5078125, "dy_S[k-1]": 0.5},
            {"observe": ["dy_S", "v"], "history": 1, "command_history": 0},
            True,
        ),
        (W_PD, ENV_PD, False),
    ):
        lin, lp, lm = (_scaled(w, env, f) for f in (1.0, 1.01, 0.99))
        cl = linear_loop(lin, 1.0, 10.0)
        L = cl.L.frequency_response(om).complex.reshape(-1)
        T = L / (1 + L)
        H = _H(lin, om)
        dH = (_H(lp, om) - _H(lm, om)) / 0.02
        err = np.max(np.abs(dH + T * H)) / np.max(np.abs(dH))
        amp = loop_amplification(cl, command_state=lin.command_state)
        assert amp.H_change == pytest.approx(np.max(np.abs(dH)) / np.max(np.abs(H)), rel=2e-3)
        assert amp.max_T == pytest.approx(np.max(np.abs(T)), rel=1e-3)  # grid vs refined
        assert amp.max_S >= np.max(np.abs(1 / (1 + L))) * (1 - 1e-9)
        if is_T:
            assert err < 2e-3
            assert amp.H_change <= amp.max_T * (1 + 1e-6)
        else:
            assert err > 0.1


@pytest.mark.parametrize("control_dt", [0.0, 0.02])
def test_amplification_of_a_classical_loop_continuous_and_sampled(control_dt):
    """Any audit loop (closed_loop_at): K(z) of the paper's Case II design 1 % larger."""
    import control as ct

    from classical.registry import get_controller
    from studies.audit import AuditSettings, closed_loop_at

    c, st = get_controller("case2"), AuditSettings(control_dt=control_dt)
    K = ct.ss(c.lti(V))

    def step(f):
        Kf = ct.ss(
            K.A,
            K.B,
            f * K.C,
            f * K.D,
            K.dt,
            inputs=list(K.input_labels),
            outputs=list(K.output_labels),
        )
        T = closed_loop_at(c, V, 1.0, 10.0, K=Kf, settings=st).T
        t = np.arange(300) * 0.02 if control_dt else np.linspace(0.0, 6.0, 3001)
        return ct.forced_response(T, T=t, U=(t >= 0.2 - 1e-9).astype(float)).outputs[0]

    amp = loop_amplification(closed_loop_at(c, V, 1.0, 10.0, settings=st))
    y0, yp, ym = step(1.0), step(1.01), step(0.99)
    central = np.max(np.abs(yp - ym)) / 0.02 / np.max(np.abs(y0))
    assert amp.stable and amp.step_change_dy_S == pytest.approx(central, rel=2e-3)


def test_unstable_linear_loop_amplifies_without_bound():
    p = reference_policy({"dy_S[k]": -0.5}, env=ENV_PD)  # P alone: unstable
    lin = linearize(p, V)
    amp = loop_amplification(linear_loop(lin, 1.0, 10.0), command_state=lin.command_state)
    assert not amp.stable and math.isinf(amp.step_change) and math.isinf(amp.H_change)
    assert classify_validity(0.01, 0.0, amp.step_change, linear_stable=False) == "fragile"


# ---------------------------------------------------------------------------------------
# The case
# ---------------------------------------------------------------------------------------


def test_classification_picks_each_case():
    # (c) not parted, stable
    assert classify_validity(math.inf, math.nan, 1.0) == "trustworthy"
    assert classify_validity(math.inf, 0.05, 50.0) == "trustworthy"
    # (a) the controller alone is > 10 % off where the closed loop parts, loop or not
    assert classify_validity(0.05, 0.3, 1.0) == "nonlinear"
    assert classify_validity(0.05, 0.3, 5.0) == "nonlinear"
    # (b) controller within 10 %, loop amplification >= 2, or an unstable linear loop
    assert classify_validity(0.05, 0.03, 4.0) == "fragile"
    assert classify_validity(0.05, 0.1, 2.0) == "fragile"  # both thresholds inclusive
    assert classify_validity(0.05, 0.03, math.inf, linear_stable=False) == "fragile"
    assert classify_validity(math.inf, math.nan, math.inf, linear_stable=False) == "fragile"
    # parted, controller within 10 %, little amplification: the controller's own error
    assert classify_validity(0.05, 0.08, 1.5) == "nonlinear"
    # thresholds are parameters
    assert classify_validity(0.05, 0.08, 1.5, fidelity_threshold=0.05) == "nonlinear"
    assert classify_validity(0.05, 0.03, 1.5, amplification_threshold=1.2) == "fragile"


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"parting_fraction": math.nan}, "parting_fraction"),
        ({"parting_fraction": -1.0}, "parting_fraction"),
        ({"amplification": math.nan}, "amplification"),
        ({"amplification": -1.0}, "amplification"),
        ({"open_loop_at_parting": math.nan}, "open_loop_at_parting"),
        ({"fidelity_threshold": 0.0}, "fidelity_threshold"),
        ({"amplification_threshold": -2.0}, "amplification_threshold"),
    ],
)
def test_classification_bad_input_names_the_parameter(kwargs, name):
    args = {"parting_fraction": 0.05, "open_loop_at_parting": 0.03, "amplification": 3.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        classify_validity(**args)


def test_fragile_loop_is_reported_as_such():
    """A lightly damped PD with a mild tanh: nearly linear open loop where the closed loops
    part (case b), the deviation ~ the amplification X times the open-loop difference."""
    p = reference_policy(W_LIGHT, env=ENV_PD, saturation=0.2)
    lin = linearize(p, V)
    st = validity_study(p, lin, n_samples=8)
    amp = st.amplification
    assert amp.stable and amp.max_T > 10 and amp.step_change >= 2.0
    c = st.comparison(st.parting_fraction)
    assert c.deviation > 0.1 >= st.open_loop_at_parting == c.open_loop_deviation
    assert st.case == "fragile"
    v = st.verdict()
    assert "(case b)" in v and "lanekeep margins" in v
    assert f"about {amp.step_change:.2g} %" in v
    # the sentence for the other cases is built from the same numbers
    assert "(case a)" in dataclasses.replace(st, case="nonlinear").verdict()
    js = json.loads(json.dumps(st.to_json()))
    assert js["case"] == "fragile" and js["amplification"]["max_T"] == pytest.approx(amp.max_T)


# ---------------------------------------------------------------------------------------
# The operating point
# ---------------------------------------------------------------------------------------


def test_equilibrium_point_of_a_biased_tanh_law():
    """a = s tanh(w.o/s) + b: at the straight-road equilibrium tanh(w.o/s) = -b/s, so
    J_eq = w sech^2 = w (1 - (b/s)^2) and ||J_eq - J_zero||/||J_zero|| = (b/s)^2; the
    displacement is dy = 0.15 s artanh(-b/s) / (w_dyS[k] + w_dyS[k-1])."""
    s, b = 0.2, 0.015625
    p = reference_policy(W_PD, env=ENV_PD, saturation=s, bias=b)
    dy = 0.15 * s * math.atanh(-b / s) / (W_PD["dy_S[k]"] + W_PD["dy_S[k-1]"])
    lz = linearize(p, V)
    le = linearize(p, V, at="equilibrium")
    assert (lz.at, le.at) == ("zero", "equilibrium")
    # the settled float32 policy resolves its equilibrium to (m + 1) u C (the PD pair
    # cancels by C = 129; settle's 1e-6-per-step criterion stops well inside that band)
    res = float32_resolution(p, W_PD)
    for lin in (lz, le):
        assert lin.jacobian_difference == pytest.approx((b / s) ** 2, rel=1e-4)
        assert lin.equilibrium_dy == pytest.approx(dy, rel=res)
    assert le.point_dy == pytest.approx(dy, rel=res) and lz.point_dy == 0.0
    assert abs(le.trim) < 1e-6 * p.delta_max and 0 < le.settle_time_s < 120
    np.testing.assert_allclose(le.jacobian, _w(p, W_PD) * (1 - (b / s) ** 2), rtol=1e-5)
    # the affine law through the equilibrium: its linear offset is that equilibrium
    assert le.offset.offset_dy_S == pytest.approx(dy, rel=1e-4)
    d = json.loads(le.dumps())
    assert d["at"] == "equilibrium" and d["operating_point"]["dy_CG_m"] == pytest.approx(dy, res)
    back = Linearization.from_json(d)
    assert back.at == "equilibrium" and back.affine_trim == le.affine_trim
    np.testing.assert_array_equal(back.command_state, le.command_state)
    # small steps: at the zero point the amplitude-0 episode is the trim's transient over
    # 0.3 m, along which J moves by up to (b/s)^2 = 0.6 %: a floor of ~1e-2 after the loop;
    # at the equilibrium the error is second order, tanh''/tanh' dx/2 = (b/s) dx ~ 4e-4 at
    # 1 % of the nominal step (dx = 0.01 U(1)/s ~ 5e-3): expected ratio ~25
    kw = dict(fractions=(0.01,), max_fraction=0.01, n_samples=8)
    ce = validity_study(p, le, **kw).comparison(0.01)
    cz = validity_study(p, lz, **kw).comparison(0.01)
    assert cz.deviation > 10 * ce.deviation and cz.open_loop_deviation > 10 * ce.open_loop_deviation


def test_linearize_at_bad_input():
    p = reference_policy(W_PD, env=ENV_PD)
    with pytest.raises(ValueError, match="at must be one of"):
        linearize(p, V, at="centre")
    q = reference_policy({"dy_S[k]": -0.5}, bias=0.01, env=ENV_PD)  # unstable: no settling
    with pytest.raises(ValueError, match="at='equilibrium'"):
        linearize(q, V, at="equilibrium")

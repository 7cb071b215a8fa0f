"""claims.json values against independent computations from the paper's closed forms."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from lanekeep_env import closed_form as cf
from lanekeep_env.params import VehicleParams
from studies.claims import NOT_CHECKED, Claim, claims_markdown, claims_summary, compute_claims

CAR = VehicleParams.table1()


@pytest.fixture(scope="module")
def claims() -> dict[str, Claim]:
    return {c.id: c for c in compute_claims()}


def _phase_deg(num, den, f_lo=0.01, f_hi=10.0, n=4000) -> np.ndarray:
    w = 2 * np.pi * np.logspace(np.log10(f_lo), np.log10(f_hi), n)
    return np.degrees(np.unwrap(np.angle(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))))


def _damping(p) -> float:
    a, b, c = p
    return b / (2 * math.sqrt(a * c))


def test_claims_are_complete_and_serialisable(claims) -> None:
    assert len(claims) >= 40
    for c in claims.values():
        d = c.to_json()
        json.dumps(d, allow_nan=False)
        assert d["statement"] and d["criterion"] and d["section"]
        assert d["source"] in ("text", "read off figure", "equation")
        assert isinstance(d["agree"], bool)
    s = claims_summary(list(claims.values()))
    assert s["n_agree"] + s["n_disagree"] == s["n_claims"]
    md = claims_markdown(list(claims.values()))
    assert all(f"`{i}`" in md for i in claims)
    assert all(t in md for _, t, _ in NOT_CHECKED)


def test_V_CG0_equals_V_CG_inf_speed(claims) -> None:
    c = claims["fig5_V_CG_0_equals_V_CG_inf_speed"]
    for mu in (1.0, 0.5):
        # V_CG(0) = V_CG(inf) (eqs. 13, 14) solved for v: v^2 = mu c_f c_r l^2 / (M l_f (c_f+c_r))
        v_exact = math.sqrt(
            mu * CAR.c_f * CAR.c_r * CAR.l**2 / (CAR.M * CAR.l_f * (CAR.c_f + CAR.c_r))
        )
        v_root = brentq(lambda v, mu=mu: cf.V_CG_0(v, mu, CAR) - cf.V_CG_inf(mu, CAR), 1, 100)
        assert v_root == pytest.approx(v_exact, rel=1e-9)
        assert c.computed_value[f"mu={mu:g}"] == pytest.approx(v_exact, abs=1e-3)
    assert c.paper_value == 14.0
    assert c.agree == (abs(c.computed_value["mu=1"] - 14.0) <= 1.4)


@pytest.mark.parametrize(("v", "paper"), [(10.0, 10.0), (40.0, 40.0)])
def test_mu_gain_drop(claims, v: float, paper: float) -> None:
    c = claims[f"fig5_mu_gain_drop_v{v:g}"]
    drop = 100 * (1 - cf.V_CG_0(v, 0.5, CAR) / cf.V_CG_0(v, 1.0, CAR))
    assert c.computed_value == pytest.approx(drop, abs=0.01)
    assert c.agree == (abs(drop - paper) <= 5.0)


def test_damping_bounds(claims) -> None:
    dz40 = max(_damping(cf.V_CG_num(40.0, m, CAR)) for m in np.linspace(0.5, 1, 11))
    dz20 = max(_damping(cf.V_CG_num(20.0, m, CAR)) for m in np.linspace(0.5, 1, 11))
    assert claims["fig10_Dz_v40"].computed_value["max_over_mu"] == pytest.approx(dz40, abs=1e-4)
    assert claims["fig10_Dz_v20"].computed_value["max_over_mu"] == pytest.approx(dz20, abs=1e-4)
    assert claims["fig10_Dz_v40"].agree == (dz40 < 0.2)
    dp = _damping(cf.D_poly(40.0, 0.5, CAR))
    assert claims["fig10_Dp_v40_mu0.5"].computed_value["max_over_mu"] == pytest.approx(dp, abs=1e-4)
    vs = claims["sec4_Dz_below_0p2_at_40"].computed_value
    assert vs["d_S=1.96"]["mu=1"] == pytest.approx(_damping(cf.V_S_num(40, 1, 1.96, CAR)), abs=1e-4)


def test_equal_damping_dS(claims) -> None:
    for mu in (1.0, 0.5):
        dp = _damping(cf.D_poly(40.0, mu, CAR))
        d = brentq(lambda x, mu=mu, dp=dp: _damping(cf.V_S_num(40.0, mu, x, CAR)) - dp, 0, 100)
        assert claims["fig11_equal_damping_dS"].computed_value[f"mu={mu:g}"] == pytest.approx(
            d, abs=1e-3
        )


def test_dS0_values(claims) -> None:
    c = claims["sec41_case2_dS_near_dS0"]
    for mu in (1.0, 0.5, 0.75):
        assert c.computed_value[f"mu={mu:g}"] == pytest.approx(cf.d_S0(40.0, mu, CAR), abs=1e-3)
    assert c.computed_value["mu=0.5"] == pytest.approx(5.83, abs=0.01)
    assert c.computed_value["mu=1"] == pytest.approx(4.62, abs=0.01)


def test_phase_lead_and_lag_claims(claims) -> None:
    for mu in (1.0, 0.5):
        ph = _phase_deg(cf.V_S_num(40.0, mu, 16.9, CAR), cf.D_poly(40.0, mu, CAR))
        lead = claims["sec41_case1_min_lead_50"].computed_value["max_lead_of_V_S_deg"][f"mu={mu:g}"]
        assert lead == pytest.approx(ph.max(), abs=0.1)
    ph = _phase_deg(cf.V_S_num(40.0, 0.5, 2.0, CAR), cf.D_poly(40.0, 0.5, CAR))
    lag = claims["sec41_lag_70deg_poor_road_40"].computed_value["d_S=2"]["mu=0.5"]
    assert lag == pytest.approx(-ph.min(), abs=0.1)
    assert claims["sec41_lag_70deg_poor_road_40"].agree == (abs(lag - 70) <= 7)


def test_steady_state_and_kappa(claims) -> None:
    c = claims["sec32_V_CG_low_freq_almost_quadratic"]
    ratio = cf.V_CG_0(40.0, 1.0, CAR) / cf.V_CG_0(10.0, 1.0, CAR)
    assert c.computed_value["V_CG0_ratio_40_to_10"] == pytest.approx(ratio, abs=1e-3)
    assert c.agree is False  # 5.8 x, not the 16 x of v^2
    # kappa = 1 where M v^2 (c_r l_r - c_f l_f) = mu c_f c_r l^2 (log-derivative of eq. 13)
    v1 = math.sqrt(CAR.c_f * CAR.c_r * CAR.l**2 / (CAR.M * CAR.steer_balance))
    assert claims["sec34_kappa"].computed_value["speed_where_kappa_is_1"]["mu=1"] == pytest.approx(
        v1, abs=0.01
    )


def test_initial_value_claim(claims) -> None:
    c = claims["fig4_initial_value"]
    assert c.computed_value["ddot_y_CG_0_per_mu"] == pytest.approx(CAR.c_f * 0.01 / CAR.M, abs=1e-5)
    assert c.agree

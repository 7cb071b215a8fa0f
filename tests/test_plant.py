"""The state-space plant against the paper's closed forms, eqs. (2)-(7), (13)-(16), (20)-(23)."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math

import control as ct
import numpy as np
import pytest

from lanekeep_env import closed_form as cf
from lanekeep_env.analysis import analyse_plant, d_S0, gain_at_infinity, pole_pair, zero_pair
from lanekeep_env.params import ActuatorParams, OperatingPoint, SensorGeometry, VehicleParams
from lanekeep_env.plant import PLANT_OUTPUTS, actuator_ss, lateral_plant_ss, single_track_ss
from lanekeep_env.transfer import V_CG, V_S, V_T, A_tf, D_poly, H_tf, W, beta_tf, r_tf

P = VehicleParams.table1()
RNG = np.random.default_rng(20261212)
POINTS = [
    (float(RNG.uniform(5, 45)), float(RNG.uniform(0.2, 1.0)), float(RNG.uniform(-3, 20)))
    for _ in range(12)
]


def _coeffs(tf: ct.TransferFunction) -> tuple[np.ndarray, np.ndarray]:
    num = np.trim_zeros(np.atleast_1d(np.squeeze(tf.num[0][0])), "f")
    den = np.atleast_1d(np.squeeze(tf.den[0][0]))
    return num / den[0], den / den[0]


def _assert_tf(tf: ct.TransferFunction, num_cf: np.ndarray, den_cf: np.ndarray) -> None:
    num, den = _coeffs(tf)
    num_cf = np.trim_zeros(num_cf, "f") / den_cf[0]
    den_cf = den_cf / den_cf[0]
    # pad to the same length (a numerator coefficient may be exactly zero)
    n = max(len(num), len(num_cf))
    num = np.concatenate([np.zeros(n - len(num)), num])
    num_cf = np.concatenate([np.zeros(n - len(num_cf)), num_cf])
    np.testing.assert_allclose(den, den_cf, rtol=1e-9)
    np.testing.assert_allclose(num, num_cf, rtol=1e-8, atol=1e-9 * np.abs(num_cf).max())


@pytest.mark.parametrize(("v", "mu", "d_s"), POINTS)
def test_transfer_functions_match_closed_forms(v: float, mu: float, d_s: float) -> None:
    den = cf.D_poly(v, mu, P)
    _assert_tf(beta_tf(v, mu), cf.beta_num(v, mu, P), den)  # eq. (2)
    _assert_tf(r_tf(v, mu), cf.r_num(v, mu, P), den)  # eq. (4)
    _assert_tf(W(v, mu), cf.W_num(v, mu, P), den)  # eq. (5)
    _assert_tf(V_CG(v, mu), cf.V_CG_num(v, mu, P), den)  # eq. (6)
    _assert_tf(V_S(v, mu, d_s), cf.V_S_num(v, mu, d_s, P), den)  # eq. (7)
    # V_T is V_S with the sensor at -d_T
    _assert_tf(V_T(v, mu, d_s), cf.V_S_num(v, mu, -d_s, P), den)
    np.testing.assert_allclose(D_poly(v, mu), den, rtol=1e-9)  # eq. (3)


@pytest.mark.parametrize(("v", "mu", "d_s"), POINTS[:6])
def test_gains_at_zero_and_infinity(v: float, mu: float, d_s: float) -> None:
    assert ct.dcgain(V_S(v, mu, d_s)) == pytest.approx(cf.V_S_0(v, mu, P), rel=1e-9)  # (15)
    assert ct.dcgain(V_CG(v, mu)) == pytest.approx(cf.V_CG_0(v, mu, P), rel=1e-9)  # (13)
    assert gain_at_infinity(V_CG(v, mu)) == pytest.approx(cf.V_CG_inf(mu, P), rel=1e-9)  # (14)
    assert gain_at_infinity(V_S(v, mu, d_s)) == pytest.approx(cf.V_S_inf(mu, d_s, P), rel=1e-9)


@pytest.mark.parametrize(("v", "mu"), [(10.0, 1.0), (25.0, 0.7), (40.0, 0.5)])
def test_d_S0_gives_equal_gains(v: float, mu: float) -> None:
    ds0 = d_S0(v, mu)
    assert ds0 == pytest.approx(cf.d_S0(v, mu, P), rel=1e-9)  # eq. (23)
    vs = V_S(v, mu, ds0)
    assert ct.dcgain(vs) == pytest.approx(gain_at_infinity(vs), rel=1e-9)
    # and not at a different look-ahead
    assert ct.dcgain(V_S(v, mu, ds0 + 1)) != pytest.approx(gain_at_infinity(V_S(v, mu, ds0 + 1)))


def test_paper_example_d_S0_at_40() -> None:
    """Section 4.1 Case II uses d_S = 5.8 m near d_S0 at v = 40 m/s: that is d_S0 on the wet
    road (mu = 0.5); on the dry road d_S0 is shorter."""
    assert d_S0(40.0, 0.5) == pytest.approx(5.8, abs=0.05)
    assert d_S0(40.0, 1.0) == pytest.approx(4.62, abs=0.01)


@pytest.mark.parametrize(("v", "mu"), [(12.0, 1.0), (30.0, 0.6)])
def test_neutral_steer_identities(v: float, mu: float) -> None:
    neutral = VehicleParams(c_f=80000.0, c_r=80000.0 * 1.1 / 1.58)  # c_f l_f = c_r l_r
    assert neutral.steer_balance == pytest.approx(0.0, abs=1e-9)
    assert ct.dcgain(V_CG(v, mu, neutral)) == pytest.approx(v**2 / neutral.l, rel=1e-9)  # (20)
    poles = np.sort(np.roots(D_poly(v, mu, neutral)).real)
    np.testing.assert_allclose(poles, np.sort(cf.neutral_steer_poles(v, mu, neutral)), rtol=1e-9)
    assert np.all(np.abs(np.roots(D_poly(v, mu, neutral)).imag) < 1e-9)  # (21): real poles


@pytest.mark.parametrize("v", [10.0, 20.0, 40.0])
def test_initial_value_of_ay_CG_step_is_mu_cf_delta_over_M(v: float) -> None:
    delta_f, mu = 0.01, 0.7
    sys = single_track_ss(v, mu)["ay_CG", "delta_f"]
    t = np.linspace(0, 2, 401)
    resp = ct.step_response(sys * delta_f, t)
    assert resp.outputs[0] == pytest.approx(mu * P.c_f * delta_f / P.M, rel=1e-9)


@pytest.mark.parametrize(("v", "mu", "d_s"), POINTS[:4])
def test_zeros_of_V_S_do_not_depend_on_c_f(v: float, mu: float, d_s: float) -> None:
    z1 = np.sort_complex(zero_pair(V_S(v, mu, d_s, P))[0])
    other = dataclasses.replace(P, c_f=P.c_f * 1.7)
    z2 = np.sort_complex(zero_pair(V_S(v, mu, d_s, other))[0])
    np.testing.assert_allclose(z1, z2, rtol=1e-8)
    # ... but the poles do
    assert pole_pair(v, mu, P)[0] != pytest.approx(pole_pair(v, mu, other)[0], rel=1e-3)


def test_zero_damping_grows_with_look_ahead() -> None:
    damp = [zero_pair(V_S(40.0, 1.0, d))[2] for d in (0.0, 2.0, 5.0, 10.0)]
    assert all(a < b for a, b in itertools.pairwise(damp))


def test_simulated_response_equals_transfer_function() -> None:
    """lsim of the full state space against the product A(s) V_S(s) / s^2 built from TFs."""
    v, mu, d_s = 30.0, 0.8, 1.96
    act = ActuatorParams(bandwidth_hz=7.0)
    plant = lateral_plant_ss(v, mu, geometry=SensorGeometry(d_s=d_s), actuator=act)
    t = np.linspace(0.0, 3.0, 3001)
    u = 0.01 * np.sin(2 * np.pi * 0.7 * t) * (t > 0.2)
    y_ss = ct.forced_response(plant[["dy_S", "ay_S"], "delta"], t, u).outputs
    s = ct.tf("s")
    tf_ay = A_tf(act) * V_S(v, mu, d_s)
    y_ay = ct.forced_response(tf_ay, t, u).outputs
    y_dy = ct.forced_response(tf_ay / s**2, t, u).outputs
    np.testing.assert_allclose(y_ss[1], y_ay, atol=1e-8 * np.abs(y_ay).max() + 1e-12)
    np.testing.assert_allclose(y_ss[0], y_dy, rtol=1e-6, atol=1e-6 * np.abs(y_dy).max())


def test_curvature_input_drives_relative_displacement() -> None:
    """With delta = 0: dpsi = -v rho t, dy_CG = -v^2 rho t^2/2, dy_S = dy_CG + d_S dpsi."""
    v, rho, d_s = 20.0, 1e-3, 1.96
    plant = lateral_plant_ss(v, 1.0, geometry=SensorGeometry(d_s=d_s))
    t = np.linspace(0, 1, 101)
    y = ct.forced_response(plant["dy_S", "rho_ref"], t, np.full_like(t, rho)).outputs
    np.testing.assert_allclose(
        y, -(v**2) * rho * t**2 / 2 - d_s * v * rho * t, rtol=1e-9, atol=1e-12
    )


def test_actuator_unit_dc_gain_and_minus_3db_at_bandwidth() -> None:
    for hz in (5.0, 10.0):
        a = actuator_ss(ActuatorParams(bandwidth_hz=hz))
        assert ct.dcgain(a) == pytest.approx(1.0)
        mag = abs(complex(np.squeeze(a(2j * np.pi * hz))))
        assert mag == pytest.approx(1 / math.sqrt(2), rel=1e-9)
        assert a.nstates == 3


def test_plant_signal_names() -> None:
    plant = lateral_plant_ss(20.0, 1.0)
    assert plant.input_labels == ["delta", "rho_ref"]
    assert plant.output_labels == list(PLANT_OUTPUTS)
    assert plant.state_labels[:4] == ["beta", "r", "dpsi", "dy_CG"]
    assert plant.nstates == 7


def test_closed_loop_H_matches_paper_form() -> None:
    """H(s) = -(v^2 + d_S v s)/(s^2 + C A V_S) for a P controller (eq. 19 with the exact
    kinematics' zero), at s = j omega."""
    v, mu, d_s, C = 40.0, 1.0, 16.9, 0.03
    H = H_tf(ct.tf(C, 1), v, mu, geometry=SensorGeometry(d_s=d_s))
    for w in (0.1, 1.0, 5.0):
        s = 1j * w
        expect = -(v**2 + d_s * v * s) / (
            s**2 + C * complex(np.squeeze(A_tf()(s))) * V_S(v, mu, d_s)(s)
        )
        assert complex(np.squeeze(H(s))) == pytest.approx(expect, rel=1e-8)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"M": -1.0}, "M"), ({"I": 0.0}, "I"), ({"l_f": float("nan")}, "l_f"), ({"c_r": -5.0}, "c_r")],
)
def test_vehicle_params_validation(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        VehicleParams(**kwargs)


@pytest.mark.parametrize(
    ("v", "mu", "word"), [(-1.0, 1.0, "v"), (10.0, 0.0, "mu"), (10.0, 1.2, "mu")]
)
def test_operating_point_validation(v: float, mu: float, word: str) -> None:
    with pytest.raises(ValueError, match=rf"^{word} "):
        OperatingPoint(v=v, mu=mu)
    with pytest.raises(ValueError, match=rf"^{word} "):
        lateral_plant_ss(v, mu)


def test_actuator_validation() -> None:
    with pytest.raises(ValueError, match="bandwidth_hz"):
        ActuatorParams(bandwidth_hz=0.0)


def test_analysis_json_keys_and_values() -> None:
    a = analyse_plant(40.0, 0.5, 2.0).to_json()
    for key in (
        "v mu d_s poles omega_p D_p zeros_V_CG D_z_V_CG zeros_V_S D_z_V_S V_CG_0 V_CG_inf "
        "V_S_0 V_S_inf d_S0 max_phase_lag_V_S_deg max_phase_lead_V_S_deg"
    ).split():
        assert key in a
    json.dumps(a)
    re, im = a["poles"][0]
    assert re == pytest.approx(np.roots(cf.D_poly(40.0, 0.5, P))[0].real)
    assert abs(im) == pytest.approx(abs(np.roots(cf.D_poly(40.0, 0.5, P))[0].imag))
    wp, Dp = a["omega_p"], a["D_p"]
    assert complex(re, im) == pytest.approx(complex(-Dp * wp, -wp * math.sqrt(1 - Dp**2)))

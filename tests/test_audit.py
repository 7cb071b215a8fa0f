"""Tests of studies.audit against independent derivations (closed forms, python-control
interconnections, simulation, dense frequency grids)."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
import scipy.signal as sig
from scipy.optimize import brentq

from lanekeep_env.controller import LTIController
from lanekeep_env.params import ActuatorParams, SensorGeometry
from lanekeep_env.plant import lateral_plant_ss
from lanekeep_env.transfer import V_S, A_tf, H_tf
from studies.audit import (
    VERDICT_SETS,
    VERDICTS,
    AuditSettings,
    G,
    H_bound,
    audit_grid,
    audit_point,
    build_closed_loop,
    loop_margins,
)

CASE1 = SensorGeometry(d_s=16.9)
#: The continuous idealization: these tests hold the audit against continuous references.
CONT = AuditSettings(control_dt=0.0)


def p_controller(gain: float = 0.03) -> LTIController:
    return LTIController("p", ("dy_S",), lambda v: ct.tf(-gain, 1))


def lead_tf() -> ct.TransferFunction:
    """A lead with extra roll-off: -0.03 (s/1.5 + 1)/(s/15 + 1) / (s/60 + 1)."""
    return -0.03 * ct.tf([1 / 1.5, 1], [1 / 15.0, 1]) * ct.tf([1], [1 / 60.0, 1])


def lead_controller(dt: float = 0.0) -> LTIController:
    if dt:
        return LTIController(
            "lead_d", ("dy_S",), lambda v: ct.sample_system(ct.ss(lead_tf()), dt, "tustin")
        )
    return LTIController("lead", ("dy_S",), lambda v: lead_tf())


# --- the margin core on a loop with known margins ---------------------------------------


@pytest.mark.parametrize("k", [0.5, 2.0, 4.0])
def test_toy_loop_margins_closed_form(k):
    """L = k/(s(s+1)(s+2)): GM = 6/k at omega = sqrt(2); PM, delay, disk from formulas."""
    L = ct.ss(ct.tf([k], [1, 3, 2, 0]))
    m = loop_margins(L, settings=AuditSettings(frd_check=True))
    assert m.gain_margin == pytest.approx(6.0 / k, rel=1e-8)
    assert m.phase_crossover == pytest.approx(math.sqrt(2.0), rel=1e-8)
    # gain crossover: omega sqrt(omega^2+1) sqrt(omega^2+4) = k
    wc = brentq(lambda w: w * math.sqrt(w**2 + 1) * math.sqrt(w**2 + 4) - k, 1e-6, 10)
    pm = 90.0 - math.degrees(math.atan(wc) + math.atan(wc / 2))
    assert m.gain_crossover == pytest.approx(wc, rel=1e-8)
    assert m.phase_margin_deg == pytest.approx(pm, abs=1e-7)
    assert m.delay_margin_s == pytest.approx(math.radians(pm) / wc, rel=1e-7)
    # balanced disk margin: alpha = 1 / max |1/(1+L) - 1/2| (SISO)
    w = np.logspace(-3, 3, 200001)
    Ljw = k / (1j * w * (1j * w + 1) * (1j * w + 2))
    alpha = 1.0 / np.max(np.abs(1 / (1 + Ljw) - 0.5))
    assert m.disk_alpha == pytest.approx(alpha, rel=1e-4)
    assert m.frd_gain_margin == pytest.approx(6.0 / k, rel=1e-4)


def test_toy_loop_unstable_has_gm_below_one():
    m = loop_margins(ct.ss(ct.tf([12.0], [1, 3, 2, 0])))
    assert m.gain_margin_lower == pytest.approx(0.5, rel=1e-8)
    assert m.gain_margin == math.inf and m.phase_margin_deg < 0
    assert m.gain_margin_lower_db == pytest.approx(20 * math.log10(0.5))


# --- the lanekeep loop ------------------------------------------------------------------


@pytest.mark.parametrize(("v", "mu", "hz"), [(40, 1.0, 10), (40, 0.5, 5), (10, 0.5, 5)])
def test_gain_margin_puts_pole_on_axis(v, mu, hz):
    """Scaling the controller by the GM (independent loop via ct.feedback) is marginal."""
    p = audit_point(p_controller(), v, mu, hz, geometry=CASE1, settings=CONT)
    gm = 10 ** (p.gain_margin_db / 20)
    assert p.gain_margin_lower_db == -math.inf  # P control: no lower margin
    P = lateral_plant_ss(v, mu, geometry=CASE1, actuator=ActuatorParams(hz))[0, 0]

    def max_real(scale):
        return np.max(ct.poles(ct.feedback(scale * 0.03 * P, 1)).real)

    assert p.stable and max_real(1.0) < 0
    assert abs(max_real(gm)) < 1e-6
    assert max_real(0.98 * gm) < 0 < max_real(1.02 * gm)
    assert p.checks["gm_pole_distance"] < 1e-6


def test_margins_match_frd_method_and_loop_matches_minus_KP():
    v, mu, hz = 30.0, 0.7, 5.0
    geom = SensorGeometry(d_s=5.8)
    p = audit_point(lead_controller(), v, mu, hz, geometry=geom, settings=CONT)
    P = lateral_plant_ss(v, mu, geometry=geom, actuator=ActuatorParams(hz))[0, 0]
    L_ref = -lead_tf() * ct.tf(P)  # L = -K P_y
    w = np.logspace(-3, 3, 3000)
    gm, pm, *_ = ct.stability_margins(ct.frd(L_ref, w))
    assert p.gain_margin_db == pytest.approx(20 * math.log10(gm), abs=0.01)
    assert p.phase_margin_deg == pytest.approx(pm, abs=0.01)
    cl = build_closed_loop(
        ct.ss(lead_controller().lti(v)),
        lateral_plant_ss(v, mu, geometry=geom, actuator=ActuatorParams(hz)),
    )
    w5 = np.array([0.3, 3.0, 30.0])
    np.testing.assert_allclose(
        ct.frequency_response(cl.L, w5).complex.ravel(),
        ct.frequency_response(L_ref, w5).complex.ravel(),
        rtol=1e-8,
    )


def test_continuous_vs_tustin_small_dt():
    g = SensorGeometry(d_s=5.8)
    cont = audit_point(lead_controller(), 40, 1.0, 10, geometry=g, settings=CONT)
    disc = audit_point(lead_controller(0.001), 40, 1.0, 10, geometry=g, settings=CONT)
    assert disc.dt == 0.001 and cont.dt == 0.0
    assert disc.gain_margin_db == pytest.approx(cont.gain_margin_db, abs=0.2)
    assert disc.phase_margin_deg == pytest.approx(cont.phase_margin_deg, abs=0.5)
    assert disc.crossover_hz == pytest.approx(cont.crossover_hz, rel=0.01)
    assert disc.disk_margin_alpha == pytest.approx(cont.disk_margin_alpha, rel=0.01)
    assert disc.H_inf == pytest.approx(cont.H_inf, rel=0.01)
    assert disc.peak_dy_step_m == pytest.approx(cont.peak_dy_step_m, rel=0.01)
    assert disc.checks["gm_pole_distance"] < 1e-6


def test_discrete_unstable_controller_detected():
    c = LTIController(
        "hot", ("dy_S",), lambda v: ct.ss([], [], [], [[-1.0]], 0.02, inputs=["dy_S"])
    )
    p = audit_point(c, 40, 1.0, 5, geometry=CASE1, settings=CONT)
    K = ct.ss([], [], [], [[-1.0]], 0.02)
    P = ct.sample_system(
        lateral_plant_ss(40, 1.0, geometry=CASE1, actuator=ActuatorParams(5)), 0.02
    )
    cl = ct.feedback(-K * P[0, 0], 1)
    assert np.max(np.abs(ct.poles(cl))) > 1.0
    assert p.stable is False and not any(p.verdicts.values())
    assert p.gain_margin_lower_db < 0  # gain must be reduced
    assert p.to_json()["H_inf"] is None and p.to_json()["peak_dy_step_m"] is None


def test_H_inf_and_paper_form_vs_dense_grid():
    v, mu = 40.0, 1.0
    p = audit_point(p_controller(), v, mu, 10, geometry=CASE1, settings=CONT)
    H = H_tf(ct.tf(0.03, 1), v, mu, geometry=CASE1, actuator=ActuatorParams(10))
    w = np.logspace(-3, 3, 200001)
    mag = np.abs(ct.frequency_response(H, w).complex.ravel())
    assert p.H_inf == pytest.approx(mag.max(), rel=1e-6)
    assert p.H_inf >= mag.max() * (1 - 1e-9)
    # paper form (19): v^2 / (s^2 + C A V_S)
    CAV = 0.03 * A_tf(ActuatorParams(10)) * V_S(v, mu, 16.9)
    Hp = ct.tf([v**2], [1]) / (ct.tf([1, 0, 0], [1]) + CAV)
    magp = np.abs(ct.frequency_response(Hp, w).complex.ravel())
    assert p.H_paper_inf == pytest.approx(magp.max(), rel=1e-5)
    assert p.H_bound == pytest.approx(0.15 * v**2 / (0.2 * 9.81))
    assert H_bound(v) == p.H_bound


def test_peak_step_vs_independent_simulation():
    v, mu = 25.0, 0.6
    p = audit_point(p_controller(), v, mu, 5, geometry=CASE1, settings=CONT)
    H = ct.ss(H_tf(ct.tf(0.03, 1), v, mu, geometry=CASE1, actuator=ActuatorParams(5)))
    t = np.linspace(0, 120, 240001)
    _, y = sig.step((H.A, H.B, H.C, H.D), T=t)
    peak = 0.2 * G / v**2 * np.max(np.abs(y))
    assert p.peak_dy_step_m == pytest.approx(peak, rel=1e-3)


def test_bandwidth_vs_ct_bandwidth():
    v, mu, hz = 40.0, 1.0, 10.0
    p = audit_point(p_controller(), v, mu, hz, geometry=CASE1, settings=CONT)
    P = lateral_plant_ss(v, mu, geometry=CASE1, actuator=ActuatorParams(hz))
    K = ct.ss([], [], [], [[-0.03]], inputs=["dy_S"], outputs=["delta"])
    cl = ct.interconnect([P, K], inplist=["rho_ref"], outlist=["ay_S"], check_unused=False)
    Ta = ct.tf(cl) / v**2
    # the DC gain of the state space (one solve; the transfer function's polynomial
    # coefficients carry slycot's conversion error instead): n eps cond(A) relative
    dc_tol = 10 * cl.nstates * np.finfo(float).eps * np.linalg.cond(cl.A)
    assert abs(float(np.squeeze(ct.dcgain(cl)))) / v**2 == pytest.approx(1.0, rel=dc_tol)
    assert p.bandwidth_hz == pytest.approx(ct.bandwidth(Ta) / (2 * math.pi), rel=1e-4)


def test_mimo_feedforward_closed_loop_vs_interconnect():
    """A controller reading dy_S, dy_T, r and rho_ref: H and stability vs ct.interconnect."""
    K = ct.ss(
        [[-5.0]],
        [[1.0, 0.0, 0.0, 0.0]],
        [[-0.05]],
        [[-0.02, 0.01, -0.05, 2.0]],
        inputs=["dy_S", "dy_T", "r", "rho_ref"],
        outputs=["delta"],
    )
    c = LTIController("mimo", K.input_labels, lambda v: K)
    v, mu, hz = 30.0, 0.8, 10.0
    p = audit_point(c, v, mu, hz, settings=CONT)
    P = lateral_plant_ss(v, mu, actuator=ActuatorParams(hz))
    cl = ct.interconnect([P, K], inplist=["rho_ref"], outlist=["dy_S"], check_unused=False)
    assert p.stable == bool(np.max(ct.poles(cl).real) < 0)
    if p.stable:
        w = np.logspace(-3, 3, 100001)
        mag = np.abs(ct.frequency_response(cl, w).complex.ravel())
        assert p.H_inf == pytest.approx(mag.max(), rel=1e-5)
    assert p.H_paper_inf != p.H_paper_inf  # NaN: paper form only for dy_S-only controllers
    # loop: L = -(K_y P_y) summed over the three feedback channels
    w3 = np.array([0.5, 5.0])
    Py = ct.frequency_response(P, w3).complex[[0, 1, 4], 0, :]  # dy_S, dy_T, r from delta
    Ky = ct.frequency_response(K, w3).complex[0, :3, :]
    L_ref = -np.sum(Ky * Py, axis=0)
    cl_build = build_closed_loop(K, P)
    np.testing.assert_allclose(
        ct.frequency_response(cl_build.L, w3).complex.ravel(), L_ref, rtol=1e-8
    )


def test_noise_gain_and_damping_definitions():
    v, mu, hz = 20.0, 0.9, 10.0
    g = SensorGeometry(d_s=5.8)
    p = audit_point(lead_controller(), v, mu, hz, geometry=g, settings=CONT)
    w = 2 * np.pi * np.linspace(5, 50, 20001)
    K = np.abs(ct.frequency_response(lead_tf(), w).complex.ravel())
    assert p.noise_gain_hf == pytest.approx(K.max(), rel=1e-3)
    Kc = abs(ct.frequency_response(lead_tf(), [2 * np.pi * p.crossover_hz]).complex.ravel()[0])
    assert p.noise_gain_crossover == pytest.approx(Kc, rel=1e-9)
    assert p.verdicts["noise_rolloff"] == (p.noise_gain_hf <= 0.5 * Kc)
    # damping: poles of the closed loop by ct.feedback, those below 0.5 omega_a
    P = lateral_plant_ss(v, mu, geometry=SensorGeometry(d_s=5.8), actuator=ActuatorParams(hz))
    poles = ct.poles(ct.feedback(-lead_tf() * ct.tf(P[0, 0]), 1))
    band = np.abs(poles) <= 0.5 * 2 * np.pi * hz
    assert p.min_damping == pytest.approx(np.min(-poles[band].real / np.abs(poles[band])), 1e-6)
    assert p.verdicts["damping"] == (p.min_damping >= p.car_D_p)


REQUIRED_KEYS = {
    "v",
    "mu",
    "actuator_hz",
    "stable",
    "gain_margin_db",
    "phase_margin_deg",
    "delay_margin_s",
    "disk_margin_alpha",
    "crossover_hz",
    "min_damping",
    "car_D_p",
    "H_inf",
    "H_bound",
    "bandwidth_hz",
    "noise_gain_hf",
    "peak_dy_step_m",
    "verdicts",
}


def test_grid_json_keys_and_summary():
    res = audit_grid(p_controller(), v=[20, 40], mu=[0.5, 1.0], actuator_hz=[5], geometry=CASE1)
    d = res.to_json()
    assert d["controller"] == "p" and len(d["points"]) == 4
    for pt in d["points"]:
        assert REQUIRED_KEYS <= set(pt)
        assert tuple(pt["verdicts"]) == VERDICTS
    s = d["summary"]
    assert set(s) == {*VERDICTS, *VERDICT_SETS, "all"}
    for name, keys in VERDICT_SETS.items():  # a set passes where each of its verdicts does
        assert s[name]["passed"] == sum(all(pt["verdicts"][k] for k in keys) for pt in d["points"])
    n_stable = sum(pt["stable"] for pt in d["points"])
    assert s["stable"]["passed"] == n_stable and s["stable"]["total"] == 4
    assert [(pt["v"], pt["mu"]) for pt in d["points"]] == [(20, 0.5), (20, 1), (40, 0.5), (40, 1)]


def test_bad_grid_values_raise():
    with pytest.raises(ValueError, match="v"):
        audit_grid(p_controller(), v=[-1.0])
    with pytest.raises(ValueError, match="mu"):
        audit_grid(p_controller(), mu=[1.5])
    with pytest.raises(ValueError, match="actuator"):
        audit_grid(p_controller(), actuator_hz=[0.0])
    with pytest.raises(ValueError, match="empty"):
        audit_grid(p_controller(), v=[])


def test_default_grid_runtime(capsys):
    res = audit_grid(p_controller(), geometry=CASE1, settings=AuditSettings())
    assert len(res.points) == 84
    with capsys.disabled():
        print(f"\n[audit] default 84-point grid, P controller: {res.runtime_s:.2f} s")


def test_lower_gain_margin_of_pi_loop_puts_pole_on_axis():
    """PI on the double integrator is conditionally stable: both margins vs eigenvalues."""
    C = 0.03 * ct.tf([1, 0.3], [1, 0])  # C(s) = 0.03 (1 + 0.3/s)
    c = LTIController("pi", ("dy_S",), lambda v: -C)
    v, mu, hz = 40.0, 1.0, 10.0
    p = audit_point(c, v, mu, hz, geometry=CASE1, settings=CONT)
    assert p.stable and p.gain_margin_lower_db < 0 < p.gain_margin_db
    P = lateral_plant_ss(v, mu, geometry=CASE1, actuator=ActuatorParams(hz))[0, 0]

    def max_real(scale):
        return np.max(ct.poles(ct.feedback(scale * C * ct.tf(P), 1)).real)

    lo = 10 ** (p.gain_margin_lower_db / 20)
    assert abs(max_real(lo)) < 1e-5
    assert max_real(0.97 * lo) > 0 > max_real(1.03 * lo)
    assert p.checks["gm_pole_distance"] < 1e-6


def test_default_audit_is_the_sampled_loop_as_it_runs():
    """By default a continuous design is audited in the form the env runs: its Tustin
    discretization at 0.02 s against the ZOH plant (the same as auditing that discrete form)."""
    g = SensorGeometry(d_s=5.8)
    sampled = audit_point(lead_controller(), 40, 1.0, 10, geometry=g)
    disc = audit_point(lead_controller(0.02), 40, 1.0, 10, geometry=g, settings=CONT)
    cont = audit_point(lead_controller(), 40, 1.0, 10, geometry=g, settings=CONT)
    assert sampled.dt == 0.02 and cont.dt == 0.0
    for key in ("gain_margin_db", "phase_margin_deg", "delay_margin_s", "H_inf", "min_damping"):
        assert getattr(sampled, key) == pytest.approx(getattr(disc, key), rel=1e-9), key
    # sampling costs phase: the sampled loop has less phase margin than the idealization
    assert sampled.phase_margin_deg < cont.phase_margin_deg

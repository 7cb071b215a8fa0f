"""Classical designs (section 4): stability over the grid, the paper's numerical claims,
algebraic identities, LTI form vs policy, and input checks."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import control as ct
import numpy as np
import pytest

from classical.compensators import lead, lead_phase_deg, pidmtn
from classical.designs import DESIGN_NAMES
from classical.dual_roles import case1_tf
from classical.loop import loop_gain, margins
from classical.registry import get_controller, list_controllers
from classical.virtual_lookahead import heading_kalman_gain, method2_lti, tail_sensor_split
from classical.zero_modification import V_v, zeromod_lti
from lanekeep_env.params import ActuatorParams, SensorGeometry
from lanekeep_env.plant import lateral_plant_ss
from lanekeep_env.transfer import V_S

#: on one xdist worker with the other tests that build the gain-scheduled designs (vla1-3,
#: zeromod): their schedules are tuned once per process (classical.designs.schedule), ~5 s each
pytestmark = pytest.mark.xdist_group("gain_schedules")

GRID = [(v, mu, fa) for v in (10.0, 25.0, 40.0) for mu in (0.5, 1.0) for fa in (5.0, 10.0)]
STABLE_DESIGNS = [n for n in DESIGN_NAMES if n != "case1_lookdown"]


def _plant(c, v, mu, fa):
    g = c.required_geometry or SensorGeometry()
    return lateral_plant_ss(v, mu, geometry=g, actuator=ActuatorParams(fa))


def _closed_loop_A(P: ct.StateSpace, K: ct.StateSpace) -> np.ndarray:
    """Closed-loop state matrix written out by hand (rho_ref = 0), independent of interconnect."""
    meas = [s for s in K.input_labels if s != "rho_ref"]
    rows = [list(P.output_labels).index(s) for s in meas]
    cols = [list(K.input_labels).index(s) for s in meas]
    Cy = P.C[rows]
    Bd = P.B[:, [0]]
    Dk = K.D[:, cols]
    return (
        np.block([[P.A + Bd @ Dk @ Cy, Bd @ K.C], [K.B[:, cols] @ Cy, K.A]])
        if K.nstates
        else P.A + Bd @ Dk @ Cy
    )


def test_registry_has_required_names() -> None:
    names = set(list_controllers())
    assert {"case1", "case2", "vla1", "vla2", "vla3", "zeromod", "lqg"} <= names
    assert "case1_lookdown" in names
    with pytest.raises(ValueError, match="unknown controller"):
        get_controller("nope")


@pytest.mark.parametrize("name", STABLE_DESIGNS)
def test_closed_loop_stable_on_grid(name: str) -> None:
    """Continuous laws: every eigenvalue in the left half-plane; discrete laws (a shipped
    LTI file): closed around the ZOH-sampled plant, every eigenvalue inside the unit circle."""
    c = get_controller(name)
    for v, mu, fa in GRID:
        K, P = c.lti(v), _plant(c, v, mu, fa)
        if K.dt:
            eig = np.linalg.eigvals(_closed_loop_A(ct.sample_system(P, K.dt, "zoh"), K))
            assert np.abs(eig).max() < 1.0, (name, v, mu, fa, np.abs(eig).max())
        else:
            eig = np.linalg.eigvals(_closed_loop_A(P, K))
            assert eig.real.max() < 0.0, (name, v, mu, fa, eig.real.max())


def test_case1_lookdown_unstable_at_speed() -> None:
    """The paper's point: P control of look-down d_S fails at 40 m/s (section 4.1)."""
    c = get_controller("case1_lookdown")
    for mu in (0.5, 1.0):
        eig = np.linalg.eigvals(_closed_loop_A(_plant(c, 40.0, mu, 10.0), c.lti(40.0)))
        assert eig.real.max() > 0.0


def test_case1_phase_margin_is_phase_lead_of_V_S() -> None:
    """v = 40, d_S = 16.9, C = 0.03: with an ideal actuator PM = arg V_S(j omega_c) (the
    double integrator contributes -180 deg), and it is about the paper's 50 deg."""
    pms = []
    for mu in (0.5, 1.0):
        P = lateral_plant_ss(40.0, mu, geometry=SensorGeometry(d_s=16.9), ideal_actuator=True)
        K = ct.ss(-case1_tf(0.03))
        K = ct.ss(K.A, K.B, K.C, K.D, inputs=["dy_S"], outputs=["delta"])
        _, _, pm, wc = margins(loop_gain(K, P))
        lead_deg = np.degrees(np.angle(V_S(40.0, mu, 16.9)(1j * wc)))
        assert pm == pytest.approx(lead_deg, abs=1e-6)
        # cross-over from |0.03 V_S(j w)| = w^2, independently
        assert abs(0.03 * V_S(40.0, mu, 16.9)(1j * wc)) == pytest.approx(wc**2, rel=1e-6)
        pms.append(pm)
    assert min(pms) == pytest.approx(50.0, abs=3.0)  # measured 47.9 (mu = 1), 53.3 (0.5)


def test_lead_50_phase_matches_closed_form() -> None:
    L = lead(50.0, 1.0, 6.0, 3)
    w = np.geomspace(0.1, 60.0, 200)
    resp = np.squeeze(ct.frequency_response(L.tf(), w).complex)
    assert np.degrees(np.angle(resp)) == pytest.approx(lead_phase_deg(w, L.zeros, L.poles))
    band = np.geomspace(1.0, 6.0, 400)
    ph = lead_phase_deg(band, L.zeros, L.poles)
    assert ph.min() == pytest.approx(50.0, abs=1e-6)
    assert ph.max() < 62.0  # "about 50 deg consistently over the band"
    assert abs(L.tf()(1j * np.sqrt(6.0))) == pytest.approx(1.0)


def test_eq29_split_reproduces_cg_and_heading_feedback() -> None:
    rng = np.random.default_rng(0)
    C_CG = ct.tf([0.3, 1.0], [0.1, 1.0, 2.0])
    C_psi = ct.tf([2.0, 0.5], [1.0, 3.0])
    d_s, d_t = 1.96, 2.84
    C_S, C_T = tail_sensor_split(C_CG, C_psi, d_s, d_t)
    for w in (0.1, 1.0, 7.0):
        y_cg, dpsi = rng.normal(size=2) + 1j * rng.normal(size=2)
        lhs = C_S(1j * w) * (y_cg + d_s * dpsi) + C_T(1j * w) * (y_cg - d_t * dpsi)
        rhs = C_CG(1j * w) * y_cg + C_psi(1j * w) * dpsi
        assert lhs == pytest.approx(rhs, rel=1e-12)
    # method II controller = -C0 (dy_CG + d_v dpsi) on the sensor outputs
    C0 = ct.tf([1.0, 0.5], [1.0, 0.0])
    K = method2_lti(C0, 25.0, SensorGeometry())
    y_cg, dpsi, w = 0.7, -0.2, 2.0
    y = np.array([y_cg + d_s * dpsi, y_cg - d_t * dpsi])
    got = (ct.ss2tf(K)(1j * w) @ y).item()
    assert got == pytest.approx(-C0(1j * w) * (y_cg + 25.0 * dpsi), rel=1e-9)


def test_method3_loop_equals_method2_loop() -> None:
    """The kinematic Kalman filter is exact in the noise-free model, so the continuous loops
    coincide at equal gain (each design's scheduled gain is tuned on its own sampled loop,
    where the two differ: Tustin of K and ZOH of P do not commute with the cancellation)."""
    from classical.designs import schedule

    c2, c3 = get_controller("vla2"), get_controller("vla3")
    P = lateral_plant_ss(40.0, 0.5, actuator=ActuatorParams(5.0))
    w = np.geomspace(0.05, 50.0, 50)
    k2, k3 = schedule("vla2")(40.0), schedule("vla3")(40.0)
    r2 = ct.frequency_response(loop_gain(c2.lti(40.0), P), w).complex / k2
    r3 = ct.frequency_response(loop_gain(c3.lti(40.0), P), w).complex / k3
    assert np.squeeze(r3) == pytest.approx(np.squeeze(r2), rel=1e-6)


def test_heading_kalman_gain_closed_form() -> None:
    assert heading_kalman_gain(4e-6, 1e-6) == pytest.approx(2.0)


def test_zeromod_filter_dc_gain() -> None:
    """V_v(0) = (1 - K_T) V_S(0) since V_S(0) = V_T(0) (eqs. 13, 15)."""
    vv = V_v(40.0, 1.0, 0.4, 0.05, 0.02)
    vs0 = float(np.real(ct.dcgain(V_S(40.0, 1.0, 1.96))))
    assert float(np.real(ct.dcgain(vv))) == pytest.approx(0.6 * vs0, rel=1e-9)


@pytest.mark.parametrize("name", DESIGN_NAMES)
def test_policy_matches_lti_form(name: str) -> None:
    """act() against the ZOH plant = forced_response of the discrete closed loop, 1e-9."""
    c = get_controller(name)
    v, mu, n = 25.0, 0.75, 300
    dt = c.lti(v).dt or 0.01  # a discrete law runs at its own period
    Pd = ct.sample_system(_plant(c, v, mu, 10.0), dt, method="zoh")
    Kd = c.discrete(v, dt)
    rho = np.where(np.arange(n) >= 10, 1e-3, 0.0)
    # policy loop
    c.reset(v=v, dt=dt)
    x = np.zeros(Pd.nstates)
    out = list(Pd.output_labels)
    ys = []
    for k in range(n):
        y = Pd.C @ x + Pd.D @ np.array([0.0, rho[k]])
        meas = {s: float(y[out.index(s)]) for s in ("dy_S", "dy_T", "r")}
        meas.update(rho_ref=float(rho[k]), v=v)
        delta = c.act(meas)
        ys.append(y[out.index("dy_S")])
        x = Pd.A @ x + Pd.B @ np.array([delta, rho[k]])
    # LTI form
    Kn = ct.ss(Kd.A, Kd.B, Kd.C, Kd.D, dt, inputs=Kd.input_labels, outputs=["delta"])
    cl = ct.interconnect([Pd, Kn], inplist=["rho_ref"], outlist=["dy_S"], check_unused=False)
    ref = ct.forced_response(cl, T=np.arange(n) * dt, U=rho).outputs
    assert np.max(np.abs(np.asarray(ys) - np.squeeze(ref))) < 1e-9
    assert np.max(np.abs(ref)) > 1e-4  # the response is not trivially zero


def test_bad_parameters_raise() -> None:
    with pytest.raises(ValueError, match="phi_deg"):
        lead(95.0, 1.0, 6.0, 1)
    with pytest.raises(ValueError, match="omega_hi"):
        lead(50.0, 6.0, 1.0, 2)
    with pytest.raises(ValueError, match="sections"):
        lead(50.0, 1.0, 6.0, 0)
    with pytest.raises(ValueError, match="poles"):
        pidmtn(1.0, None, (1.0, 2.0), (10.0, 20.0))
    with pytest.raises(ValueError, match="kp"):
        pidmtn(-1.0, None, (), (10.0,))
    with pytest.raises(ValueError, match="ti"):
        pidmtn(1.0, 0.0, (), (10.0,))
    with pytest.raises(ValueError, match="T_S"):
        zeromod_lti(ct.tf(1, 1), 0.3, 0.01, 0.02)
    with pytest.raises(ValueError, match="K_T"):
        zeromod_lti(ct.tf(1, 1), 1.0, 0.05, 0.02)
    with pytest.raises(ValueError, match="gyro_psd"):
        heading_kalman_gain(-1.0, 1.0)
    with pytest.raises(ValueError, match="geometry"):
        tail_sensor_split(ct.tf(1, 1), ct.tf(1, 1), -3.0, 2.0)
    with pytest.raises(ValueError, match="gain"):
        case1_tf(0.0)


def test_cli_controllers_json() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "studies.cli", "controllers", "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    rows = {r["name"]: r for r in json.loads(out.stdout)}
    assert set(DESIGN_NAMES) <= set(rows)
    assert rows["case1"]["geometry"]["d_s"] == pytest.approx(16.9)
    assert rows["vla2"]["sensors"] == ["dy_S", "dy_T", "v"]


def test_design_summary_matches_H_tf_and_bound17() -> None:
    from classical.loop import design_summary
    from lanekeep_env.requirements import REQUIREMENTS
    from lanekeep_env.transfer import H_tf

    assert REQUIREMENTS.bound17(40.0) == pytest.approx(0.15 / (0.2 * 9.81 / 40.0**2))
    s = design_summary(get_controller("case1"), vs=(40.0,), mus=(1.0,), actuators_hz=(5.0,))
    r = s.reports[0]
    H = H_tf(case1_tf(), 40.0, 1.0, geometry=SensorGeometry(d_s=16.9), actuator=ActuatorParams(5.0))
    assert r.h_inf == pytest.approx(float(ct.linfnorm(H)[0]), rel=1e-6)
    assert r.stable and s.met()["stable"] and not s.met()["bound17"]
    json.dumps(s.to_json())


@pytest.mark.parametrize("v, mu", [(10.0, 0.5), (25.0, 0.75), (40.0, 1.0)])
def test_steady_state_feedforward_is_inverse_dc_gain(v: float, mu: float) -> None:
    """N_u = v D(0) / r_num(0), the steering for r = v rho from eqs. (3), (4) at s = 0;
    and N_x has r = v rho, dy_S = 0, and the actuator holding delta_f = N_u."""
    from classical.lqg import steady_state_feedforward
    from lanekeep_env.closed_form import D_poly, r_num
    from lanekeep_env.params import VehicleParams

    p = VehicleParams()
    Nx, Nu = steady_state_feedforward(v, mu, 5.0, SensorGeometry())
    assert Nu == pytest.approx(v * D_poly(v, mu, p)[-1] / r_num(v, mu, p)[-1], rel=1e-9)
    # textbook form: l + M v^2 (c_r l_r - c_f l_f) / (mu c_f c_r l)
    us = p.M * v**2 * (p.c_r * p.l_r - p.c_f * p.l_f) / (mu * p.c_f * p.c_r * p.l)
    assert Nu == pytest.approx(p.l + us, rel=1e-9)
    x = Nx[:, 0]
    assert x[1] == pytest.approx(v)  # r per unit curvature
    assert x[3] + SensorGeometry().d_s * x[2] == pytest.approx(0.0, abs=1e-9)  # dy_S = 0
    assert x[4] == pytest.approx(Nu)


@pytest.mark.parametrize("mu", [0.5, 1.0])
def test_lqg_closed_loop_dc_steering_equals_true_car_inverse(mu: float) -> None:
    """Integral action: in steady cornering the closed loop steers the *true* car's
    N_u(mu) (not the design model's) and leaves dy_S = 0 (closed-loop DC gains)."""
    from classical.loop import closed_loop
    from classical.lqg import steady_state_feedforward

    c = get_controller("lqg")
    v = 30.0
    P = lateral_plant_ss(v, mu, geometry=SensorGeometry(), actuator=ActuatorParams(10.0))
    cl = closed_loop(c.lti(v), P, outputs=("dy_S", "delta_f"))
    dc = np.real(np.squeeze(ct.dcgain(cl)))
    assert dc[0] == pytest.approx(0.0, abs=1e-6)
    assert dc[1] == pytest.approx(steady_state_feedforward(v, mu, 10.0)[1], rel=1e-6)


def test_lqg_feedforward_cancels_on_design_model() -> None:
    """On its own design model the servo's H is the feedback-only H reduced > 5x
    (measured 0.11 at v = 25: the feedforward leaves only the transient)."""
    from classical.loop import closed_loop
    from classical.lqg import lqg_lti, scheduled_weights

    v = 25.0
    w = scheduled_weights(v)
    P = lateral_plant_ss(
        v, w.mu_design, geometry=SensorGeometry(), actuator=ActuatorParams(w.actuator_hz)
    )
    om = np.geomspace(0.01, 100.0, 400)
    h = {}
    for ff in (True, False):
        K = lqg_lti(v, dataclasses.replace(w, feedforward=ff), SensorGeometry())
        h[ff] = np.abs(np.squeeze(ct.frequency_response(closed_loop(K, P), om).complex)).max()
    assert h[True] < 0.2 * h[False]


@pytest.mark.parametrize("v, mu, fa", [(10.0, 0.5, 5.0), (20.0, 1.0, 10.0), (25.0, 0.5, 10.0)])
def test_lqg_meets_bound17_and_margins(v: float, mu: float, fa: float) -> None:
    from studies.audit import audit_point

    p = audit_point(get_controller("lqg"), v, mu, fa, geometry=SensorGeometry())
    assert p.stable and p.H_inf <= p.H_bound, p.H_inf / p.H_bound
    assert p.peak_dy_step_m <= 0.15
    assert p.phase_margin_deg >= 35.0 and abs(p.gain_margin_db) >= 6.0


@pytest.mark.parametrize("name", ["vla1", "vla3"])
def test_vla_feedforward_reduces_H(name: str) -> None:
    """The curvature feedforward (steady cornering at MU_FF) lowers ||H|| at v = 40, and the
    feedforward is N_u rho_ref exactly (the rho_ref column minus the feedback-only one)."""
    from classical.designs import MU_FF, curvature_feedforward
    from classical.lqg import steady_state_feedforward

    assert float(np.real(ct.dcgain(curvature_feedforward(40.0)))) == pytest.approx(
        steady_state_feedforward(40.0, MU_FF)[1]
    )
    c = get_controller(name)
    P = lateral_plant_ss(40.0, 1.0, geometry=SensorGeometry(), actuator=ActuatorParams(5.0))
    from classical.loop import closed_loop

    K = c.lti(40.0)
    j = list(K.input_labels).index("rho_ref")
    B0, D0 = K.B.copy(), K.D.copy()
    B0[:, j] = 0.0
    D0[:, j] = 0.0
    K0 = ct.ss(K.A, B0, K.C, D0, inputs=K.input_labels, outputs=["delta"])
    om = np.geomspace(0.01, 100.0, 400)
    hn = [
        np.abs(np.squeeze(ct.frequency_response(closed_loop(k, P), om).complex)).max()
        for k in (K, K0)
    ]
    assert hn[0] < 0.8 * hn[1]

"""The audit's checks beyond the margins (lanekeep_env.loop_checks), each against an
independent computation, and laws built for each gap the margins leave, which the audit
must now fail."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from classical.registry import get_controller
from lanekeep_env.controller import LTIController, sampled
from lanekeep_env.loop_analysis import AnalysisSettings, closed_loop_at, loop_margins
from lanekeep_env.loop_checks import (
    SteeringLimits,
    band_peak,
    noise_steering,
    rolloff_ratios,
    step_steering,
)
from lanekeep_env.params import SensorGeometry
from lanekeep_env.requirements import REQUIREMENTS
from studies.audit import VERDICTS, AuditSettings, audit_point
from studies.evaluate import evaluate, make_env, rollout
from studies.resolve import controller_geometry

V, MU, HZ, DT = 40.0, 0.7, 10.0, 0.02
CASE2 = SensorGeometry(d_s=5.8)
#: the verdicts the audit had before these checks: a law built for a gap passes or fails
#: them exactly as the law it was built from
OLD_VERDICTS = (
    "stable",
    "H_bound",
    "peak_dy",
    "bandwidth",
    "damping",
    "noise_rolloff",
    "gain_margin",
)


def _named(K, inputs: list[str]) -> ct.StateSpace:
    K = ct.ss(K)
    return ct.ss(K.A, K.B, K.C, K.D, DT, inputs=inputs, outputs=["delta"])


def _law(name: str, K: ct.StateSpace) -> LTIController:
    return LTIController(name, tuple(K.input_labels), lambda v: K, required_geometry=CASE2)


def _z(num, den) -> ct.TransferFunction:
    return ct.tf(num, den, DT)


def _base() -> ct.TransferFunction:
    """Case II's controller as it runs (Tustin at 0.02 s), the law the gaps are built on."""
    return ct.tf(sampled(ct.ss(get_controller("case2").lti(V)), DT))


def _audit(K: ct.StateSpace):
    return audit_point(_law("law", K), V, MU, HZ, geometry=CASE2)


def _two_inputs(a: ct.TransferFunction, b: ct.TransferFunction, names: list[str]):
    return _named(ct.tf([[a.num[0][0], b.num[0][0]]], [[a.den[0][0], b.den[0][0]]], DT), names)


def _batch_se(x: np.ndarray, batches: int = 20) -> float:
    """Standard error of mean(x) by batch means (the samples are correlated)."""
    m = x[: len(x) // batches * batches].reshape(batches, -1).mean(axis=1)
    return float(np.std(m, ddof=1) / math.sqrt(batches))


# --------------------------------------------------------------------------- the checks
@pytest.mark.parametrize("name", ["lqg", "case2"])
def test_noise_steering_equals_a_long_noise_only_env_run(name):
    """The Lyapunov RMS of delta and of its rate against 20 000 env samples with sensor
    noise and nothing else (straight road, no limits). Tolerance: 4 standard errors of the
    sample mean square (batch means), the sampling error of the run."""
    c = get_controller(name)
    geom = controller_geometry(c)
    lim = SteeringLimits.from_scenario("nominal")
    cl = closed_loop_at(c, V, MU, HZ, geometry=geom, settings=AuditSettings())
    rms_delta, rms_rate = noise_steering(cl, lim.noise)
    env = make_env(
        {
            "name": "noise_only",
            "curve_steps": (0, 0),
            "mu_range": (MU, MU),
            "v_range": (V, V),
            "bandwidth_hz_range": (HZ, HZ),
            "delta_rate_max": math.inf,
            "delta_max": 0.6,
            "episode_steps": 20_000,
            "lane_margin": 5.0,
            "dy_limit_m": 0.15,
        },
        geom,
    )
    tr = rollout(c, env, seed=3)
    assert not tr.terminated
    d = tr.signals["delta"][250:]  # after the start-up transient (5 s)
    rate = np.diff(d) / DT
    for x, rms in ((d, rms_delta), (rate, rms_rate)):
        ms = float(np.mean(x**2))
        assert abs(ms - rms**2) <= 4 * _batch_se(x**2), (name, ms, rms**2)


@pytest.mark.parametrize("name", ["lqg", "case2"])
def test_step_steering_equals_the_env_on_a_noise_free_curvature_step(name):
    """Peak steering angle and rate for the nominal step against the env with the noise
    off, the limits off and one curvature step (the env is the same exact ZOH recursion:
    agreement to 1e-9 relative, a thousand steps of float64 rounding of a stable loop)."""
    c = get_controller(name)
    geom = controller_geometry(c)
    cl = closed_loop_at(c, V, MU, HZ, geometry=geom, settings=AuditSettings())
    rho = REQUIREMENTS.rho_ref_max(V)
    peak_delta, peak_rate = step_steering(cl, rho)
    env = make_env(
        {
            "name": "one_step",
            "curve_steps": (1, 1),
            "mu_range": (MU, MU),
            "v_range": (V, V),
            "bandwidth_hz_range": (HZ, HZ),
            "delta_rate_max": math.inf,
            "delta_max": 0.6,
            "episode_steps": 1500,
            "lane_margin": 5.0,
            "dy_limit_m": 0.15,
            "event_time_range": (1.0, 1.0),
            "noise_dy_S": 0.0,
            "noise_dy_T": 0.0,
            "noise_r": 0.0,
            "noise_v": 0.0,
            "noise_rho_ref": 0.0,
        },
        geom,
    )
    tr = rollout(c, env, seed=0)
    assert np.max(np.abs(tr.signals["rho_ref"])) == pytest.approx(rho, rel=1e-12)
    d = tr.signals["delta"]
    assert np.max(np.abs(d)) == pytest.approx(peak_delta, rel=1e-9)
    assert np.max(np.abs(np.diff(d))) / DT == pytest.approx(peak_rate, rel=1e-9)


def test_band_peak_against_a_dense_grid():
    """The refined peak is at least the dense grid's and above it by no more than the
    grid's own miss (a flat peak: second order in the grid step, < 1e-6 here)."""
    cl = closed_loop_at(get_controller("lqg"), V, MU, 5.0, settings=AuditSettings())
    w = AnalysisSettings().omega(DT)
    peak, w_peak = band_peak(cl.T, w, 2 * math.pi * 5, out=1, scale=V**2)
    dense = np.geomspace(2 * math.pi * 5, w[-1], 100_001)
    mag = np.abs(ct.frequency_response(cl.T[1, 0], dense).complex.ravel()) / V**2
    assert peak >= mag.max() * (1 - 1e-12)
    assert peak <= mag.max() * (1 + 1e-6)
    assert w_peak == pytest.approx(dense[np.argmax(mag)], rel=1e-3)


def test_rolloff_ratios_against_python_control():
    """Each input's ratio from python-control's frequency response of that input's column
    (float64 evaluation of the same rational function: 1e-9 relative)."""
    c = get_controller("lqg")
    cl = closed_loop_at(c, V, MU, HZ, settings=AuditSettings())
    m = loop_margins(cl.L, AnalysisSettings().omega(DT), disk=False)
    wc = min(m.gain_crossovers)
    band = 2 * math.pi * np.linspace(5, 24.9, 400)
    ratios = rolloff_ratios(cl, band, wc)
    assert set(ratios) == {"dy_S", "dy_T", "r", "rho_ref"}
    for i, name in enumerate(cl.K.input_labels):
        col = cl.K[0, i]
        hf = np.abs(ct.frequency_response(col, band).complex.ravel()).max()
        at_c = abs(ct.frequency_response(col, [wc]).complex.ravel()[0])
        assert ratios[name] == pytest.approx(hf / at_c, rel=1e-9)


def test_phase_margin_is_the_worst_over_all_crossovers():
    """A loop with a benign first crossover and a resonance that brings |L| back above 1
    where the phase is wrong: L = (1/s) R(s)^2, R a 2nd-order low-pass at 100 rad/s with
    damping 0.045. The margin reported is the least of the crossovers' margins, each equal
    to 180 + angle L(j omega_c) from numpy (1e-6 deg: the crossing is found to 1e-6 in |L|)."""
    w2, zeta = 100.0, 0.045
    R = ct.tf([w2**2], [1, 2 * zeta * w2, w2**2])
    L = ct.ss(ct.tf([1], [1, 0]) * R * R)
    m = loop_margins(L, np.logspace(-3, 3, 2000), disk=False)
    assert len(m.gain_crossovers) == 3
    for wc, pm in zip(m.gain_crossovers, m.phase_margins_deg, strict=True):
        s = 1j * wc
        Ljw = (1 / s) * (w2**2 / (s**2 + 2 * zeta * w2 * s + w2**2)) ** 2
        assert abs(Ljw) == pytest.approx(1.0, abs=1e-6)
        assert (pm - (180 + np.degrees(np.angle(Ljw))) + 180) % 360 - 180 == pytest.approx(
            0.0, abs=1e-4
        )
    first = m.phase_margins_deg[int(np.argmin(m.gain_crossovers))]
    assert first > 85  # the benign one, at omega = 1
    assert m.phase_margin_deg == min(m.phase_margins_deg) < 0
    assert m.gain_crossover == m.gain_crossovers[int(np.argmin(m.phase_margins_deg))]
    assert not m.meets()["phase_margin"]


# --------------------------------------------------------------------------- the gaps
def test_a_cancelled_pole_near_z_minus_1_fails_damping_all():
    """K (z + 1 - 2e-3) / (z + 1 - 1e-3): a controller mode ringing at 25 Hz, almost
    cancelled, so the margins and the in-band damping do not see it."""
    base, bad = (
        _named(_base(), ["dy_S"]),
        _named(_base() * _z([1, 1 - 2e-3], [1, 1 - 1e-3]), ["dy_S"]),
    )
    pb, pa = _audit(base), _audit(bad)
    assert pb.verdicts["damping_all"] and not pa.verdicts["damping_all"]
    assert pa.min_damping_all < 1e-3
    assert all(pa.verdicts[k] == pb.verdicts[k] for k in OLD_VERDICTS)
    assert pa.phase_margin_deg == pytest.approx(pb.phase_margin_deg, abs=0.5)


def test_a_curvature_resonance_above_5_hz_fails_hf_gain_not_bandwidth():
    """A band-pass at 7 Hz on the curvature preview: the first -3 dB point stays below
    5 Hz (the old bandwidth verdict passes), the closed loop is far above -3 dB at 7 Hz."""
    w7 = 2 * math.pi * 7
    F = ct.sample_system(ct.tf([30 * 2 * 0.5 * w7, 0], [1, 2 * 0.5 * w7, w7**2]), DT, "tustin")
    pa = _audit(_two_inputs(_base(), F, ["dy_S", "rho_ref"]))
    pb = _audit(_named(_base(), ["dy_S"]))
    assert pa.verdicts["bandwidth"] and pa.bandwidth_hz < 5
    assert pb.verdicts["hf_gain"] and not pa.verdicts["hf_gain"]
    assert pa.hf_gain > 2 * REQUIREMENTS.hf_gain_max and 5 <= pa.hf_gain_hz <= 10
    assert not pa.verdicts["rolloff_inputs"] and pa.rolloff["rho_ref"] > 10


def test_a_gyro_gain_growing_towards_nyquist_fails_rolloff_inputs():
    """A high-pass on the yaw rate, added to a law whose displacement gain rolls off (Case
    II behind a 12 rad/s low-pass): the displacement roll-off is unchanged and passes; the
    roll-off of every input does not."""
    lp = ct.sample_system(ct.tf([144.0], [1, 2 * 0.7 * 12, 144.0]), DT, "tustin")
    core = _base() * lp
    pb = _audit(_named(core, ["dy_S"]))
    pa = _audit(_two_inputs(core, 0.05 * _z([1, -1], [1, 0.5]), ["dy_S", "r"]))
    assert pb.verdicts["rolloff_inputs"] and pb.verdicts["noise_rolloff"]
    assert pa.verdicts["noise_rolloff"] and not pa.verdicts["rolloff_inputs"]
    assert pa.rolloff["dy_S"] == pytest.approx(pb.rolloff["dy_S"], rel=0.01)
    assert pa.rolloff["r"] > 100


def test_a_large_curvature_feedforward_fails_steering_peak():
    """A static preview gain of 100 rad per 1/m: the nominal step asks for a steering
    jump of 0.12 rad in one period, 6 rad/s against the env's 0.6 rad/s."""
    pa = _audit(_two_inputs(_base(), _z([100.0], [1]), ["dy_S", "rho_ref"]))
    pb = _audit(_named(_base(), ["dy_S"]))
    assert pb.verdicts["steering_peak"] and not pa.verdicts["steering_peak"]
    assert pa.step_rate_peak_rad_s > 10 * pa.delta_rate_max
    assert all(pa.verdicts[k] == pb.verdicts[k] for k in ("stable", "damping", "gain_margin"))


def test_noise_amplification_fails_steering_noise_and_rate_limits_the_env():
    """A derivative on dy_S, K - 0.6 (1 - z^-1): the phase margin improves (the paper's
    50 deg passes), and the env's 0.01 m sensor noise drives the steering into its rate
    limit. With the noise off the same law is rarely rate-limited."""
    bad = _named(_base() - 0.6 * _z([1, -1], [1, 0]), ["dy_S"])
    pa, pb = _audit(bad), _audit(_named(_base(), ["dy_S"]))
    assert pa.verdicts["phase_margin_paper"] and not pb.verdicts["phase_margin"]
    assert pb.verdicts["steering_noise"] and not pa.verdicts["steering_noise"]
    assert pa.noise_rate_rms_rad_s > REQUIREMENTS.noise_rate_rms_max(pa.delta_rate_max)
    law = _law("derivative", bad)
    fixed = {
        "mu_range": (MU, MU),
        "v_range": (V, V),
        "bandwidth_hz_range": (HZ, HZ),
        "episode_steps": 300,
    }
    noisy = evaluate([law], "nominal", episodes=3, seed=0, progress=False, **fixed)
    quiet = evaluate(
        [law],
        "nominal",
        episodes=3,
        seed=0,
        progress=False,
        noise_dy_S=0.0,
        noise_dy_T=0.0,
        noise_r=0.0,
        noise_rho_ref=0.0,
        **fixed,
    )
    assert noisy.summary["derivative"].rate_limited_fraction > 0.3
    assert quiet.summary["derivative"].rate_limited_fraction < 0.05


def test_every_verdict_is_in_a_set():
    from studies.audit import VERDICT_SETS

    assert set(VERDICTS) == set(VERDICT_SETS["project"]) | set(VERDICT_SETS["paper"])
    assert "phase_margin_paper" in VERDICT_SETS["paper"]
    assert "phase_margin_paper" not in VERDICT_SETS["project"]

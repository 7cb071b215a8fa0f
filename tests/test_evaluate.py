"""Paired evaluation (studies/evaluate.py): pairing of draws and noise across controllers
and geometries, metrics against independent computations, env rollout vs python-control."""

from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np
import pytest

from lanekeep_env.controller import LTIController
from lanekeep_env.params import ActuatorParams, SensorGeometry
from lanekeep_env.plant import lateral_plant_ss
from lanekeep_env.scenarios import get_scenario
from studies.evaluate import (
    BAND_HZ,
    Trajectory,
    band_rms,
    cvar,
    episode_metrics,
    evaluate,
    make_env,
    rollout,
    window_jerk,
)
from studies.resolve import controller_geometry

LOOKAHEAD = SensorGeometry(d_s=16.9)


def p_controller(name: str = "p", gain: float = 0.03, geometry=None) -> LTIController:
    """delta = -gain dy_S [rad/m]."""
    return LTIController(
        name, ("dy_S",), lambda v: ct.ss([], [], [], [[-gain]]), required_geometry=geometry
    )


def lead_controller(name: str = "lead") -> LTIController:
    """delta = -0.03 (1 + s/0.8) / (1 + s/4) dy_S: a lead around the Case I gain."""
    tf = -0.03 * ct.tf([1.0 / 0.8, 1.0], [1.0 / 4.0, 1.0])
    return LTIController(name, ("dy_S",), lambda v: ct.ss(tf), required_geometry=LOOKAHEAD)


# ----------------------------------------------------------------------------- pairing
def test_pairing_identical_draws_and_noise_across_geometries():
    sc = get_scenario("train", episode_steps=300, event_time_range=(0.5, 5.0), lane_margin=5.0)
    from classical.registry import get_controller

    a = p_controller("a", 0.03, LOOKAHEAD)
    b = get_controller("lqg")  # d_S = 1.96 m, reads dy_S, dy_T, r, rho_ref, v
    ga, gb = controller_geometry(a), controller_geometry(b)
    assert ga.d_s == 16.9 and gb.d_s == SensorGeometry().d_s
    env_a, env_b = make_env(sc, ga), make_env(sc, gb)
    differs = 0
    for seed in (3, 4, 5):
        ta, tb = rollout(a, env_a, seed), rollout(b, env_b, seed)
        assert ta.geometry == ga and tb.geometry == gb
        assert ta.episode == tb.episode
        n = min(len(ta.noise), len(tb.noise))
        assert n == 301
        # measured - true: equal up to the rounding of (true + noise) - true (|true| < 50)
        np.testing.assert_allclose(ta.noise[:n], tb.noise[:n], rtol=0, atol=1e-13)
        assert np.all(np.std(ta.noise, axis=0) > 0)  # every signal is noisy
        np.testing.assert_array_equal(ta.signals["rho_ref"], tb.signals["rho_ref"])
        np.testing.assert_array_equal(ta.signals["mu"], tb.signals["mu"])
        differs += not np.allclose(ta.signals["dy_CG"], tb.signals["dy_CG"])
    assert differs == 3  # the controllers really act differently
    # another seed draws another episode and other noise
    tc = rollout(a, env_a, 6)
    assert tc.episode != ta.episode and not np.allclose(tc.noise[:10], ta.noise[:10])


def test_evaluate_is_paired_and_reproducible():
    kw = dict(episode_steps=250, progress=False)
    ctrls = [p_controller("a", 0.03, LOOKAHEAD), lead_controller("b")]
    r1 = evaluate(ctrls, "nominal", 3, 7, **kw)
    r2 = evaluate(ctrls[::-1], "nominal", 3, 7, **kw)
    assert r1.controllers == ["a", "b"] and r2.controllers == ["b", "a"]
    assert r1.draws == r2.draws
    assert [m.seed for m in r1.per_episode["a"]] == [7, 8, 9]
    for name in ("a", "b"):
        assert r1.per_episode[name] == r2.per_episode[name]
    assert r1.summary["a"].mean != r1.summary["b"].mean
    j = r1.to_json()
    assert j["summary"]["a"]["geometry"]["d_s"] == 16.9
    assert len(j["per_episode"]["b"]) == 3


# ----------------------------------------------------------------------------- metrics
def test_cvar_definition():
    x = np.arange(1.0, 21.0)
    rng = np.random.default_rng(0)
    rng.shuffle(x)
    assert cvar(x, 0.1) == pytest.approx(19.5)  # mean of the two worst
    assert cvar(x, 0.15) == pytest.approx(19.0)  # 20, 19, 18
    assert cvar(x, 0.125) == pytest.approx((20 + 19 + 0.5 * 18) / 2.5)
    assert cvar(x, 1.0) == pytest.approx(10.5)
    assert cvar([4.0], 0.1) == 4.0
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="alpha"):
            cvar(x, bad)


def _synthetic(dt: float = 0.02, n: int = 1000) -> tuple[Trajectory, dict[str, float]]:
    t = np.arange(n + 1) * dt
    a1, a7, a15 = 2.0, 0.3, 0.5
    ay = (
        a1 * np.sin(2 * np.pi * 1.0 * t)
        + a7 * np.sin(2 * np.pi * 7.0 * t + 0.4)
        + a15 * np.sin(2 * np.pi * 15.0 * t + 1.0)
    )
    dy = 0.2 * np.sin(2 * np.pi * 0.25 * t)  # whole periods: RMS 0.2 / sqrt(2)
    slope = 0.01  # delta ramps at 0.01 rad/s for the first half, then holds
    delta = np.minimum(t, t[n // 2]) * slope
    zeros = np.zeros_like(t)
    sig = dict(
        t=t,
        dy_S=dy,
        dy_T=zeros,
        dy_CG=-2 * dy,
        ay_S=ay,
        delta=delta,
        delta_cmd=delta.copy(),
        delta_f=zeros,
        mu=zeros + 1,
        rho_ref=zeros,
        v=zeros + 20,
    )
    sig["delta_cmd"][10] += 1e-3  # one rate-limited step
    cmd = delta[:-1].copy()
    cmd[[3, 5]] = [0.2, -0.16]  # two saturated commands (delta_max 0.15)
    traj = Trajectory(sig, cmd, np.zeros((n + 1, 5)), None, False, dt, 0.15, SensorGeometry())
    # independent references
    x = ay - ay.mean()
    X = np.fft.rfft(x[:n])  # n samples = 20 s: 1, 7, 15 Hz are exact bins (df = 0.05 Hz)
    f = np.fft.rfftfreq(n, dt)
    sel = (f >= BAND_HZ[0]) & (f <= BAND_HZ[1])
    band_power = 2 * np.sum(np.abs(X[sel]) ** 2) / n**2  # Parseval, one-sided
    ref = dict(
        rms_dy=0.2 / math.sqrt(2),
        peak_dy=0.2,
        rms_ay=math.sqrt((a1**2 + a7**2 + a15**2) / 2),
        band=math.sqrt(band_power),
        band_exact=a7 / math.sqrt(2),
        rms_rate=slope * math.sqrt((n // 2) / n),
        jerk_max_bound=2 * np.pi * (a1 * 1 + a7 * 7 + a15 * 15),
    )
    return traj, ref


def test_metrics_against_independent_computation():
    traj, ref = _synthetic()
    m = episode_metrics(traj, seed=5, dy_limit_m=0.15)
    assert m.seed == 5 and m.steps == 1000
    assert m.rms_dy_m == pytest.approx(ref["rms_dy"], rel=1e-3)
    assert m.peak_dy_m == pytest.approx(ref["peak_dy"], rel=1e-6)
    assert m.peak_dy_cg_m == pytest.approx(2 * ref["peak_dy"], rel=1e-6)
    assert m.rms_ay == pytest.approx(ref["rms_ay"], rel=1e-3)
    assert ref["band"] == pytest.approx(ref["band_exact"], rel=1e-6)  # Parseval check
    assert m.ay_5_10hz == pytest.approx(ref["band"], rel=0.02)  # Welch vs exact
    assert m.rms_steer_rate == pytest.approx(ref["rms_rate"], rel=1e-9)
    # finite-difference jerk: below the continuous bound, above 95 % of it at dt = 0.02
    assert 0.9 * ref["jerk_max_bound"] < m.peak_jerk <= ref["jerk_max_bound"]
    assert m.peak_ay == pytest.approx(np.max(np.abs(traj.signals["ay_S"])))
    assert m.saturated_steps == 2 and m.rate_limited_steps == 1
    assert not m.failed and not m.passed  # 0.2 m > 0.15 m
    assert episode_metrics(traj, 0, 0.25).passed
    failed = dataclasses.replace(traj, terminated=True)
    mf = episode_metrics(failed, 0, 0.25)
    assert mf.failed and not mf.passed


def _trace(ay: np.ndarray, dt: float) -> Trajectory:
    n = len(ay) - 1
    z = np.zeros_like(ay)
    sig = dict(
        t=np.arange(n + 1) * dt,
        dy_S=z,
        dy_T=z,
        dy_CG=z,
        ay_S=ay,
        delta=z,
        delta_cmd=z,
        delta_f=z,
        mu=z + 1,
        rho_ref=z,
        v=z + 20,
    )
    return Trajectory(
        sig, np.zeros(n), np.zeros((n + 1, 5)), None, False, dt, 0.15, SensorGeometry()
    )


def test_iso_comfort_metrics_of_a_ramp_and_a_sine():
    """ISO 11270's jerk, averaged over 0.5 s, against hand computation. A ramp of slope
    4 m/s^3 (rising to 2 m/s^2, then held): every full window averages 4. A sine
    ``A sin(w t)``: the window average is ``(2A/T) cos(w (t - T/2)) sin(w T/2)``, whose peak
    ``(2A/T) sin(w T/2)`` a sample reaches (t = T/2 + k pi/w on the 0.01 s grid). Both to
    float64 rounding of a difference of O(1) values over 0.5 s (1e-12)."""
    dt = 0.01
    t = np.arange(301) * dt
    ramp = np.minimum(4.0 * t, 2.0)
    m = episode_metrics(_trace(ramp, dt), 0, 0.15)
    assert m.jerk_0p5s == pytest.approx(4.0, rel=1e-12)
    assert m.peak_jerk == pytest.approx(4.0, rel=1e-9)
    assert m.comfort_jerk_passed and m.comfort_ay_passed
    A, w, T = 3.5, 2 * np.pi * 1.0, 0.5
    sine = A * np.sin(w * t)
    m = episode_metrics(_trace(sine, dt), 0, 0.15)
    expected = 2 * A / T * np.sin(w * T / 2)  # 14 m/s^3
    assert window_jerk(sine, dt, T) == pytest.approx(expected, rel=1e-12)
    assert m.jerk_0p5s == pytest.approx(expected, rel=1e-12)
    assert m.peak_ay == pytest.approx(A, rel=1e-12)  # sin reaches 1 at t = 0.25 s
    assert not m.comfort_jerk_passed and not m.comfort_ay_passed  # 14 > 5, 3.5 > 3
    # the one-sample jerk of the same sine: w A, larger than the windowed one
    assert m.peak_jerk == pytest.approx(w * A, rel=1e-3)
    # a window longer than the trace: over the whole trace; one sample: no jerk
    assert window_jerk(np.array([0.0, 1.0, 2.0]), 0.1, 0.5) == pytest.approx(10.0)
    assert window_jerk(np.array([1.0]), 0.1, 0.5) == 0.0


def test_band_rms_rejects_bands_above_nyquist_and_tones_outside():
    t = np.arange(2000) * 0.02
    assert band_rms(np.sin(2 * np.pi * 2.0 * t), 0.02) < 1e-3  # out of band: leakage only
    assert band_rms(np.sin(2 * np.pi * 6.0 * t), 0.02) == pytest.approx(1 / math.sqrt(2), rel=0.01)
    t5 = np.arange(400) * 0.05
    assert band_rms(np.sin(2 * np.pi * 7.0 * t5), 0.05) == pytest.approx(1 / math.sqrt(2), rel=0.02)
    with pytest.raises(ValueError, match="dt"):
        band_rms(t, 0.06)


# ------------------------------------------------------------- env rollout vs control
def _lti_reference(controller, traj: Trajectory, mu: float):
    """python-control: the controller discretized at dt against the ZOH plant."""
    ep, dt, v = traj.episode, traj.dt, traj.episode.v0
    P = lateral_plant_ss(
        v, mu, geometry=traj.geometry, actuator=ActuatorParams(bandwidth_hz=ep.bandwidth_hz)
    )
    Pd = ct.sample_system(P, dt, method="zoh", name="plant")
    Kd = controller.discrete(v, dt)
    Kd = ct.ss(Kd.A, Kd.B, Kd.C, Kd.D, dt, inputs=Kd.input_labels, outputs=["delta"], name="K")
    cl = ct.interconnect(
        [Pd, Kd],
        inplist=["rho_ref"],
        inputs=["rho_ref"],
        outlist=["dy_S", "ay_S", "delta"],
        outputs=["dy_S", "ay_S", "delta"],
        check_unused=False,
    )
    n = len(traj.signals["t"])
    rho = np.zeros(n)
    for k, value in ep.rho_events:
        rho[k:] = value
    return ct.forced_response(cl, np.arange(n) * dt, rho).outputs


@pytest.mark.parametrize("which", ["lead", "lqg"])
def test_env_rollout_equals_lti_closed_loop(which):
    if which == "lead":
        c = lead_controller()
    else:
        from classical.registry import get_controller

        c = get_controller("lqg")
    geom = controller_geometry(c)
    sc = get_scenario(
        "nominal",
        v_range=(25.0, 25.0),
        delta_max=0.6,
        delta_rate_max=math.inf,
        lane_margin=5.0,
        noise_dy_S=0,
        noise_dy_T=0,
        noise_r=0,
        noise_v=0,
        noise_rho_ref=0,
    )
    traj = rollout(c, make_env(sc, geom), seed=11)
    assert not traj.terminated and np.all(traj.noise == 0.0)
    assert np.max(np.abs(traj.command)) < 0.5 * sc.delta_max  # limits inactive
    assert np.array_equal(traj.signals["delta"], traj.signals["delta_cmd"])
    assert len(traj.episode.rho_events) == 1 and not traj.episode.mu_events
    y = _lti_reference(c, traj, traj.episode.mu0)
    s = traj.signals
    for i, name in enumerate(("dy_S", "ay_S")):
        scale = np.max(np.abs(y[i]))
        assert scale > 1e-3
        assert np.max(np.abs(s[name] - y[i])) <= 1e-9 * scale, name
    # env delta[k] is the command applied over step k-1 -> k; lsim's delta[k] is the next one
    d = y[2][:-1]
    assert np.max(np.abs(traj.command - d)) <= 1e-9 * np.max(np.abs(d))


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(episodes=0), "episodes"),
        (dict(episodes=2.5), "episodes"),
        (dict(seed=-1), "seed"),
        (dict(scenario="bumpy"), "scenario"),
        (dict(cvar_alpha=0.0), "cvar_alpha"),
        (dict(dt=0.08), "dt"),
        (dict(d_s=3.0), "geometry"),
        (dict(dy_limit_m=-1.0), "dy_limit_m"),
    ],
)
def test_evaluate_rejects_bad_arguments(kwargs, match):
    args = dict(scenario="nominal", episodes=1, seed=0, progress=False)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        evaluate([p_controller()], **args)


def test_evaluate_rejects_unknown_and_duplicate_controllers():
    with pytest.raises(ValueError, match="unknown controller"):
        evaluate(["no_such_design"], "nominal", 1, 0, progress=False)
    with pytest.raises(ValueError, match="unique"):
        evaluate([p_controller(), p_controller()], "nominal", 1, 0, progress=False)

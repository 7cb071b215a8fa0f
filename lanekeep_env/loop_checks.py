"""What a steering loop can get wrong while its margins look right, computed from its LTI form.

A law can pass every margin and bound verdict and still fail in the env: a lightly damped
controller mode far above the car's band, a closed loop that amplifies above 5 Hz after a
first -3 dB point below it, a yaw-rate gain that grows towards the Nyquist frequency, a
steering command for the nominal curve beyond the angle or rate limit, or sensor noise
that drives the steering into its rate limit. Each function here measures one of these on
a :class:`~lanekeep_env.loop_analysis.ClosedLoop` (the loop as it runs, sampled at the
env's period, or its continuous idealization); the audit (:mod:`studies.audit`) turns
them into verdicts against :class:`~lanekeep_env.requirements.Requirements` and the env's
limits, :class:`SteeringLimits`.

Definitions (frequencies in rad/s unless the name ends ``_hz``)
------------------------------------------------------------------
Band peak
    ``max |G(j omega)|`` of one path over ``omega >= omega_lo`` (discrete: up to pi/dt),
    on the grid and refined around its largest value (:func:`band_peak`).
Roll-off of an input
    ``max |K_i|`` over a band divided by ``|K_i|`` at the loop's first gain crossover,
    for each signal ``i`` the controller reads (:func:`rolloff_ratios`).
Steering for a step
    ``max_t |delta(t)|`` and ``max_t |d delta/dt|`` for a step of ``rho_ref``
    (:func:`step_steering`). Discrete loops: the samples, with ``delta = 0`` before the
    step, the rate ``(delta_k - delta_{k-1}) / dt`` (what the env's rate limit bounds).
    Continuous loops: ``d delta/dt = C_delta (A x + B u)`` on the simulation grid; a
    direct feedthrough from ``rho_ref`` to ``delta`` makes the rate of an ideal step
    infinite.
Steering from sensor noise
    The stationary RMS of ``delta`` and of its rate when every signal the controller reads
    carries the env's white measurement noise (independent, standard deviations of
    :class:`SteeringLimits`; the speed sensor, a scheduling input outside the LTI form, is
    left out), from the discrete Lyapunov equation of the closed loop
    (:func:`noise_steering`). Defined for sampled loops only: white noise in continuous
    time has no finite rate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import control as ct
import numpy as np
from scipy.linalg import solve_discrete_lyapunov
from scipy.optimize import minimize_scalar

from .loop_analysis import ClosedLoop, freqresp
from .signals import noise_std

__all__ = [
    "SteeringLimits",
    "band_peak",
    "noise_steering",
    "rolloff_ratios",
    "step_horizon",
    "step_steering",
]


@dataclass(frozen=True)
class SteeringLimits:
    """The env's steering limits and sensor noise, which the steering checks are held to.

    Attributes
    ----------
    delta_max : float
        Steering angle limit [rad] (``Scenario.delta_max``).
    delta_rate_max : float
        Steering rate limit [rad/s] (``Scenario.delta_rate_max``).
    noise : mapping
        Standard deviation of each signal's white measurement noise [its unit]
        (``Scenario.noise_<name>``, else the signal table's).
    """

    delta_max: float
    delta_rate_max: float
    noise: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def from_scenario(cls, scenario: object | str = "nominal") -> SteeringLimits:
        """The limits of ``scenario`` (a :class:`~lanekeep_env.scenarios.Scenario` or a
        preset name)."""
        from .scenarios import get_scenario
        from .signals import measured

        sc = get_scenario(scenario)
        names = measured()
        return cls(
            delta_max=float(sc.delta_max),
            delta_rate_max=float(sc.delta_rate_max),
            noise=dict(zip(names, noise_std(sc, names), strict=True)),
        )


def band_peak(
    sys: ct.StateSpace, omega: np.ndarray, omega_lo: float, out: int = 0, scale: float = 1.0
) -> tuple[float, float]:
    """``(peak, omega_peak)``: the largest ``|G|/scale`` of output ``out`` (input 0) for
    ``omega >= omega_lo``: at ``omega_lo`` and the points of the grid ``omega`` above it,
    refined between the neighbours of the largest value; ``(nan, nan)`` if the grid ends
    below ``omega_lo``."""
    w = np.asarray(omega, dtype=float)
    if not len(w) or w[-1] < omega_lo:
        return math.nan, math.nan
    w = np.concatenate([[omega_lo], w[w > omega_lo]])  # the band's edge, where a falling
    # gain has its largest value
    mag = np.abs(freqresp(sys, w)[:, out, 0]) / scale
    i = int(np.argmax(mag))
    best, w_best = float(mag[i]), float(w[i])
    lo, hi = np.log10(w[max(i - 1, 0)]), np.log10(w[min(i + 1, len(w) - 1)])
    if hi > lo:
        res = minimize_scalar(
            lambda x: -float(np.abs(freqresp(sys, np.array([10.0**x]))[0, out, 0])) / scale,
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-9},
        )
        if -float(res.fun) > best:
            best, w_best = -float(res.fun), float(10.0**res.x)
    return best, w_best


def rolloff_ratios(cl: ClosedLoop, omega_band: np.ndarray, omega_c: float) -> dict[str, float]:
    """Per signal the controller reads (its inputs without ``trim``): ``max |K_i|`` over
    ``omega_band`` / ``|K_i(j omega_c)|`` (columns of one signal summed, as the signal
    enters them all). ``inf`` where the gain at ``omega_c`` is 0 and the band's is not,
    NaN if ``omega_c`` or the band is missing."""
    K = cl.K
    names = [s for s in dict.fromkeys(K.input_labels) if s != "trim"]
    out: dict[str, float] = {}
    if not (math.isfinite(omega_c) and len(omega_band)):
        return {s: math.nan for s in names}
    F = freqresp(K, np.append(np.asarray(omega_band, dtype=float), omega_c))
    labels = list(K.input_labels)
    for s in names:
        cols = [j for j, x in enumerate(labels) if x == s]
        g = np.abs(F[:, 0, cols].sum(axis=1))
        hf, wc = float(np.max(g[:-1])), float(g[-1])
        out[s] = hf / wc if wc > 0 else (math.inf if hf > 0 else 0.0)
    return out


def step_horizon(poles: np.ndarray, dt: float, factor: float, t_min: float, t_max: float) -> float:
    """Simulated time: ``factor`` over the slowest decay rate, within [t_min, t_max] [s]."""
    if dt:
        pp = poles[np.abs(poles) > 1e-300].astype(complex)
        rates = -np.log(pp).real / dt
    else:
        rates = -np.asarray(poles).real
    sigma = float(np.min(rates)) if len(rates) else 1.0
    return min(max(factor / max(sigma, 1e-12), t_min), t_max)


def step_steering(
    cl: ClosedLoop,
    amplitude: float,
    *,
    factor: float = 10.0,
    t_min: float = 10.0,
    t_max: float = 120.0,
    dt_cont: float = 0.005,
) -> tuple[float, float]:
    """``(peak |delta| [rad], peak |d delta/dt| [rad/s])`` for a step of ``amplitude`` [1/m]
    in ``rho_ref`` (see the module docstring; horizon as the audit's step, simulation
    step ``dt_cont`` [s] for continuous loops). ``(nan, nan)`` for an unstable loop."""
    T = cl.T
    poles = cl.poles()
    if not cl.stable:
        return math.nan, math.nan
    t_end = step_horizon(poles, cl.dt, factor, t_min, t_max)
    j = list(T.output_labels).index("delta")
    sys = ct.ss(T.A, T.B[:, [0]], T.C[[j]], T.D[[j], :][:, [0]], T.dt)
    if cl.dt:
        t = np.arange(0.0, t_end + cl.dt / 2, cl.dt)
        d = np.asarray(ct.forced_response(sys, t, amplitude * np.ones_like(t)).outputs)
        rate = np.diff(np.concatenate([[0.0], d])) / cl.dt
        return float(np.max(np.abs(d))), float(np.max(np.abs(rate)))
    t = np.arange(0.0, t_end + dt_cont / 2, dt_cont)
    u = amplitude * np.ones_like(t)
    r = ct.forced_response(sys, t, u, return_x=True)
    d = np.asarray(r.outputs)
    X = np.asarray(r.states)
    rate = sys.C @ (sys.A @ X + sys.B * u) if sys.nstates else np.zeros((1, len(t)))
    jump = abs(float(sys.D[0, 0])) * abs(amplitude)
    peak_rate = math.inf if jump > 0 else float(np.max(np.abs(rate)))
    return float(np.max(np.abs(d))), peak_rate


def noise_steering(cl: ClosedLoop, noise: Mapping[str, float]) -> tuple[float, float]:
    """``(RMS delta [rad], RMS d delta/dt [rad/s])`` driven by the white measurement noise
    ``noise`` (standard deviation per signal name; signals the controller reads that are
    absent count as noise-free) in the stationary closed loop (module docstring).

    Rate ``(delta_k - delta_{k-1}) / dt``: the loop is augmented by the state
    ``delta_{k-1}``, and the output variance is ``C P C^T + D W D^T`` with
    ``P = A P A^T + B W B^T`` (``scipy.linalg.solve_discrete_lyapunov``), ``W`` the diagonal
    of noise variances. ``(nan, nan)`` for a continuous or unstable loop.
    """
    N = cl.N
    if not cl.dt or not cl.stable:
        return math.nan, math.nan
    j = list(N.output_labels).index("delta")
    sig = np.array([float(noise.get(s, 0.0)) for s in N.input_labels])
    A, B = N.A, N.B * sig
    C, D = N.C[[j]], N.D[[j]] * sig
    n = A.shape[0]
    A_aug = np.block([[A, np.zeros((n, 1))], [C, np.zeros((1, 1))]])
    B_aug = np.vstack([B, D])
    C_aug = np.vstack([np.hstack([C, np.zeros((1, 1))]), np.hstack([C, -np.ones((1, 1))]) / cl.dt])
    D_aug = np.vstack([D, D / cl.dt])
    P = solve_discrete_lyapunov(A_aug, B_aug @ B_aug.T)
    var = np.diag(C_aug @ P @ C_aug.T + D_aug @ D_aug.T)
    rms = np.sqrt(np.maximum(var, 0.0))
    return float(rms[0]), float(rms[1])

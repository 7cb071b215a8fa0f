"""Open-loop steering-step responses of LaneKeepHighway-v0 and its integration error.

:func:`steering_step_response` runs the env on a straight road without noise or rate
limit, with a constant command ``delta`` from ``t = 0`` (through the actuator, eq. 8), and
returns the true yaw rate ``r`` and lateral acceleration ``ay_S`` at the control samples.
:func:`integration_error` compares those responses at a simulation frequency against a
much finer one: the error of the explicit Euler scheme, relative to the peak response.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .env import LaneKeepHighwayEnv

__all__ = ["IntegrationError", "StepResponse", "integration_error", "steering_step_response"]


@dataclass(frozen=True)
class StepResponse:
    """Samples ``t`` [s] of the yaw rate ``r`` [rad/s] and lateral acceleration at S
    ``ay_S`` [m/s^2] (``d_s`` ahead of the CG) after a steering step ``delta`` [rad]."""

    t: np.ndarray
    r: np.ndarray
    ay_S: np.ndarray
    delta: float
    v: float
    mu: float
    bandwidth_hz: float
    sim_hz: float


def steering_step_response(
    v: float,
    mu: float,
    delta: float = math.radians(0.1),
    *,
    duration: float = 3.0,
    bandwidth_hz: float = 10.0,
    sim_hz: float | None = None,
    dt: float = 0.02,
    d_s: float = 1.96,
) -> StepResponse:
    """The step response of the highway-env plant to a command step ``delta`` [rad].

    Parameters
    ----------
    v, mu : float
        Speed [m/s] and adhesion.
    delta : float
        Commanded steering angle [rad], held from ``t = 0`` (default 0.1 deg); it must be
        below the angle limit 0.15 rad.
    duration : float
        Length [s], a multiple of ``dt``.
    bandwidth_hz : float
        Actuator bandwidth [Hz].
    sim_hz : float, optional
        Simulation frequency [Hz] (default the env's).
    dt : float
        Control period [s] (sample spacing).
    d_s : float
        Position of S ahead of the CG [m] (for ``ay_S``).
    """
    steps = round(duration / dt)
    kw = {} if sim_hz is None else {"sim_hz": sim_hz}
    env = LaneKeepHighwayEnv(
        "nominal",
        v_range=(v, v),
        mu_range=(mu, mu),
        bandwidth_hz_range=(bandwidth_hz,) * 2,
        roads=("straight",),
        dt=dt,
        episode_steps=steps,
        event_time_range=(0.0, 0.0),
        delta_rate_max=math.inf,
        noise_dy_S=0.0,
        noise_dy_T=0.0,
        noise_r=0.0,
        noise_v=0.0,
        noise_rho_ref=0.0,
        d_s=d_s,
        lane_margin=5.0,
        **kw,
    )
    _, info = env.reset(seed=0)
    a = np.array([delta / env.delta_max])
    if abs(a[0]) > 1.0:
        raise ValueError(f"delta must be within the angle limit {env.delta_max} rad, got {delta}")
    rows = [(info["t"], info["r"], info["ay_S"])]
    for _ in range(steps):
        _, _, term, _, info = env.step(a)
        rows.append((info["t"], info["r"], info["ay_S"]))
        if term:
            break
    env.close()
    t, r, ay = (np.array(c) for c in zip(*rows, strict=True))
    return StepResponse(
        t, r, ay, float(delta), float(v), float(mu), float(bandwidth_hz), float(env.sim_hz)
    )


@dataclass(frozen=True)
class IntegrationError:
    """Largest step-response error at each simulation frequency, relative to the peak of
    the reference response, over the operating points (``max |x - x_ref| / max |x_ref|``
    for ``x = r`` and ``ay_S``)."""

    sim_hz: tuple[float, ...]
    reference_hz: float
    r: tuple[float, ...]
    ay_S: tuple[float, ...]
    points: tuple[tuple[float, float], ...]

    def worst(self, i: int) -> float:
        """The larger of the two errors at ``sim_hz[i]``."""
        return max(self.r[i], self.ay_S[i])


def integration_error(
    sim_hz: Sequence[float] = (100.0, 200.0, 500.0, 1000.0, 2000.0),
    *,
    reference_hz: float = 20000.0,
    points: Sequence[tuple[float, float]] = ((10.0, 1.0), (40.0, 0.5)),
    delta: float = 0.01,
    duration: float = 2.0,
) -> IntegrationError:
    """The Euler integration error of the plant at ``sim_hz`` against ``reference_hz``.

    Steering steps of ``delta`` [rad] (the paper's Fig. 4 amplitude) through a 10 Hz
    actuator at each ``(v, mu)`` of ``points`` (default the fastest and the slowest
    vehicle dynamics of the 10-40 m/s, 0.5-1 range).
    """
    err_r = [0.0] * len(sim_hz)
    err_a = [0.0] * len(sim_hz)
    for v, mu in points:
        ref = steering_step_response(v, mu, delta, duration=duration, sim_hz=reference_hz)
        for i, f in enumerate(sim_hz):
            x = steering_step_response(v, mu, delta, duration=duration, sim_hz=f)
            err_r[i] = max(err_r[i], float(np.max(np.abs(x.r - ref.r)) / np.max(np.abs(ref.r))))
            err_a[i] = max(
                err_a[i], float(np.max(np.abs(x.ay_S - ref.ay_S)) / np.max(np.abs(ref.ay_S)))
            )
    pts = tuple((float(v), float(m)) for v, m in points)
    return IntegrationError(
        tuple(map(float, sim_hz)), float(reference_hz), tuple(err_r), tuple(err_a), pts
    )

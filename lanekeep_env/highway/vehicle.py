"""The Table 1 car as a highway-env :class:`~highway_env.vehicle.dynamics.BicycleVehicle`.

highway-env's nonlinear single-track model (``BicycleVehicle.derivative_func``, after
Rajamani 2011, ch. 2) has, with body-frame speeds ``u`` (longitudinal) and ``v_y``
(lateral) and yaw rate ``r``,

.. math::
    \\theta_f = \\arctan\\frac{v_y + a r}{u}, \\quad
    \\theta_r = \\arctan\\frac{v_y - b r}{u}, \\quad
    F_f = 2 C_f (\\delta_f - \\theta_f), \\quad F_r = 2 C_r (0 - \\theta_r),

    \\dot v_y = \\frac{F_f + F_r}{m} - r u, \\qquad
    \\dot r = \\frac{a F_f - b F_r}{I_z},

with ``C_f, C_r`` its ``FRICTION_FRONT, FRICTION_REAR`` (one tyre each: the factor 2 counts
the two tyres of an axle), ``a, b`` its ``LENGTH_A, LENGTH_B`` and ``m, I_z`` its ``MASS,
INERTIA_Z``. Linearized at small slip angles (``arctan x ~ x``, ``beta = v_y / u``) this is
the paper's eq. (1) with ``M = m``, ``I = I_z``, ``l_f = a``, ``l_r = b`` and the axle
stiffness ``mu c_f = 2 C_f``, ``mu c_r = 2 C_r``. Table 1 gives ``c_f, c_r`` per axle
("both wheels", :class:`~lanekeep_env.params.VehicleParams`), so the per-tyre value is
``C = mu c / 2`` (:func:`per_tyre_stiffness`).

highway-env's LPV matrices are not used. ``BicycleVehicle.lateral_lpv_structure`` has
``B = [2 C_f / m, C_f a / I_z]``: its yaw row is half of what the nonlinear model implies,
``d(r_dot)/d(delta_f) = 2 C_f a / I_z`` (highway-env 1.12.1; :func:`lpv_yaw_input_gain`
returns both, and the tests check the nonlinear one against eq. 1). Only the nonlinear
``derivative_func`` is integrated here.

Integration: explicit Euler of ``derivative_func`` at the substep ``h`` the env chooses
(highway-env 1.12.1's own ``BicycleVehicle.step`` is RK4; :meth:`TableOneVehicle.step`
replaces it). The speed ``u`` is held per control step by the env, as LaneKeep-v0 holds v.

Sign conventions: highway-env's world frame is right-handed in ``(x, y)`` (it is drawn
with y downwards), its heading is positive from x towards y, lateral lane coordinates are
positive towards +y of the lane direction. Read in the right-handed frame these are
lanekeep's conventions (:mod:`lanekeep_env.plant`): positive to the left,
counter-clockwise.
"""

from __future__ import annotations

import numpy as np
from highway_env.vehicle.dynamics import BicycleVehicle

from ..params import VehicleParams, check_mu

__all__ = [
    "MAX_SPEED",
    "SteeredVehicle",
    "TableOneVehicle",
    "command_response",
    "lpv_yaw_input_gain",
    "per_tyre_stiffness",
]

#: Speed limit of the vehicle [m/s]: the largest speed a Scenario allows (``v_range``,
#: ``v_bounds`` within [1, 80] m/s), so that 10-40 m/s and the extreme ramps are covered.
MAX_SPEED = 80.0


def per_tyre_stiffness(c_axle: float, mu: float) -> float:
    """highway-env's ``FRICTION_*`` [N/rad] for an axle cornering stiffness ``c_axle`` [N/rad].

    Its force law is ``F = 2 FRICTION (delta - theta)`` per axle (two tyres), so
    ``FRICTION = mu c_axle / 2``.
    """
    return check_mu(mu) * float(c_axle) / 2.0


def lpv_yaw_input_gain(vehicle: BicycleVehicle) -> tuple[float, float]:
    """``d(r_dot)/d(delta_f)`` [1/s^2] of highway-env's LPV ``B`` matrix and of its nonlinear
    model (``2 FRICTION_FRONT LENGTH_A / INERTIA_Z``); the first is half the second."""
    _, _, B = vehicle.lateral_lpv_structure()
    nonlinear = 2.0 * vehicle.FRICTION_FRONT * vehicle.LENGTH_A / vehicle.INERTIA_Z
    return float(B[1, 0]), float(nonlinear)


class TableOneVehicle(BicycleVehicle):
    """highway-env's nonlinear bicycle with the Table 1 car and an adhesion ``mu``.

    Parameters
    ----------
    road : highway_env Road or None
    position : array (2,)
        Position of the CG in the world frame [m].
    heading : float
        Heading [rad].
    speed : float
        Longitudinal speed u [m/s], held by the env per control step.
    mu : float
        Road adhesion in (0, 1], scales both stiffnesses (:meth:`set_mu`).
    vehicle : VehicleParams, optional
        Table 1 by default.

    All the class constants that highway-env derives from ``MASS`` at class definition
    (``INERTIA_Z``, ``FRICTION_*``) are set on the instance from ``vehicle``.
    """

    MAX_SPEED = MAX_SPEED

    def __init__(
        self,
        road,
        position,
        heading: float = 0.0,
        speed: float = 0.0,
        *,
        mu: float = 1.0,
        vehicle: VehicleParams | None = None,
    ) -> None:
        p = vehicle or VehicleParams.table1()
        self.params = p
        self.MASS = p.M  # Table 1
        self.INERTIA_Z = p.I
        self.LENGTH_A = p.l_f
        self.LENGTH_B = p.l_r
        self.mu = check_mu(mu)
        self.FRICTION_FRONT = per_tyre_stiffness(p.c_f, self.mu)
        self.FRICTION_REAR = per_tyre_stiffness(p.c_r, self.mu)
        super().__init__(road, np.asarray(position, dtype=float), heading, speed)

    def set_mu(self, mu: float) -> None:
        """Abrupt adhesion change: both per-tyre stiffnesses become ``mu c / 2``."""
        self.mu = check_mu(mu)
        self.FRICTION_FRONT = per_tyre_stiffness(self.params.c_f, self.mu)
        self.FRICTION_REAR = per_tyre_stiffness(self.params.c_r, self.mu)
        self.A_lat, self.B_lat = self.lateral_lpv_dynamics()  # highway-env's own bookkeeping

    def step(self, dt: float) -> None:
        """One explicit Euler step of ``derivative_func`` over ``dt`` [s].

        Neither highway-env's ``clip_actions`` nor its lane lookup (``on_state_update``) run
        here: the env calls ``clip_actions`` once per control step (its limits, steering
        +-pi/2 and yaw rate +-2 pi rad/s, are far from LaneKeep-v0's, |delta| <= 0.6 rad)
        and locates the car on its road once per control step.
        """
        x = self.state
        x = x + dt * self.derivative_func(None, x)
        self.position = x[0:2, 0]
        self.heading = float(x[2, 0])
        self.speed = float(x[3, 0])
        self.lateral_speed = float(x[4, 0])
        self.yaw_rate = float(x[5, 0])

    def accelerations(self) -> tuple[float, float]:
        """Body lateral acceleration of the CG ``dv_y/dt + u r`` [m/s^2] and yaw
        acceleration ``dr/dt`` [rad/s^2] at the current state and steering action."""
        d = self.derivative_func(None, self.state)
        return float(d[4, 0] + self.yaw_rate * self.speed), float(d[5, 0])

    @property
    def beta(self) -> float:
        """Side-slip angle at the CG, ``arctan(v_y / u)`` [rad]."""
        return float(np.arctan2(self.lateral_speed, self.speed))


class SteeredVehicle:
    """A :class:`TableOneVehicle` behind lanekeep's steering actuator, eq. (8).

    The commanded angle ``delta`` [rad] (after the env's limits) is held over a control
    period ``dt`` and drives the actuator :func:`lanekeep_env.plant.actuator_ss`, sampled
    exactly (ZOH) over each of ``substeps`` substeps; its output ``delta_f`` at the start
    of a substep is the vehicle's steering action for an explicit Euler substep.

    Parameters
    ----------
    vehicle : TableOneVehicle
    bandwidth_hz : float
        Actuator bandwidth [Hz].
    dt : float
        Control period [s].
    substeps : int
        Euler substeps per control period (the simulation frequency is ``substeps / dt``).
    """

    def __init__(self, vehicle: TableOneVehicle, bandwidth_hz: float, dt: float, substeps: int):
        import control as ct

        from ..params import ActuatorParams
        from ..plant import actuator_ss

        d = ct.sample_system(actuator_ss(ActuatorParams(bandwidth_hz)), dt / substeps, "zoh")
        A, B, C = np.asarray(d.A), np.asarray(d.B)[:, 0], np.asarray(d.C)[0]
        # over a control period with delta held: delta_f at the start of substep j is
        # C A^j x + C (A^{j-1} + ... + I) B delta, and the state at its end A^n x + G delta
        Aj, Gj, rows_x, rows_d = np.eye(3), np.zeros(3), [], []
        for _ in range(int(substeps)):
            rows_x.append(C @ Aj)
            rows_d.append(C @ Gj)
            Aj, Gj = A @ Aj, A @ Gj + B
        self._Mx, self._Md = np.array(rows_x), np.array(rows_d)
        self._An, self._Gn, self._C = Aj, Gj, C
        self.vehicle = vehicle
        self.h = dt / substeps
        self.substeps = int(substeps)
        self._x = np.zeros(3)

    @property
    def delta_f(self) -> float:
        """Front-wheel angle, the actuator output [rad]."""
        return float(self._C @ self._x)

    def advance(self, delta: float) -> None:
        """One control period with the command ``delta`` [rad] held."""
        veh, x, h = self.vehicle, self._x, self.h
        veh.clip_actions()
        for delta_f in (self._Mx @ x + self._Md * delta).tolist():
            veh.action["steering"] = delta_f
            veh.step(h)
        self._x = self._An @ x + self._Gn * delta
        veh.action["steering"] = float(self._C @ self._x)

    def accelerations_at(self, d: float) -> tuple[float, float]:
        """Lateral acceleration at the point ``d`` ahead of the CG [m/s^2] and the yaw
        rate [rad/s] at the current state (steering action ``delta_f``)."""
        ay_cg, r_dot = self.vehicle.accelerations()
        return ay_cg + d * r_dot, float(self.vehicle.yaw_rate)


def command_response(
    commands,
    v: float,
    mu: float,
    *,
    bandwidth_hz: float = 10.0,
    dt: float = 0.02,
    substeps: int = 20,
    d_s: float = 1.96,
) -> tuple[np.ndarray, np.ndarray]:
    """Yaw rate ``r`` [rad/s] and lateral acceleration at S ``ay_S`` [m/s^2] of the vehicle
    at samples ``0 .. len(commands)`` for commands ``delta_k`` [rad] held over ``dt`` each,
    from straight running at speed ``v`` [m/s] (no road: these do not depend on it)."""
    sv = SteeredVehicle(
        TableOneVehicle(None, [0.0, 0.0], 0.0, v, mu=mu), bandwidth_hz, dt, substeps
    )
    ay, r = [0.0], [0.0]
    for delta in np.asarray(commands, dtype=float):
        sv.advance(float(delta))
        a, rr = sv.accelerations_at(d_s)
        ay.append(a)
        r.append(rr)
    return np.array(r), np.array(ay)

"""Parameters of the linear car model, the steering actuator and the sensor geometry.

Symbols follow the paper (Ackermann/Guldner/Sienel/Steinhauser/Utkin style single-track
model, Table 1, 1986 Pontiac 6000 STE):

- ``M``    total mass [kg]
- ``I``    yaw inertia about the centre of gravity (CG), the paper's I_psi [kg m^2]
- ``l_f``  CG to front axle [m]; ``l_r`` CG to rear axle [m]; ``l = l_f + l_r``
- ``c_f``  front cornering stiffness [N/rad]; ``c_r`` rear cornering stiffness [N/rad]
- ``mu``   road adhesion factor, scales both stiffnesses [-]; 1 dry, 0.5 wet
- ``v``    speed [m/s], measured, > 0

Physical ranges, each defined once here and checked wherever the parameter enters (CLI,
env, API): :data:`V_RANGE`, :data:`MU_RANGE`, :data:`ACTUATOR_HZ_RANGE`, :data:`D_S_RANGE`,
:data:`D_T_RANGE`.
- ``d_s``  distance of the displacement sensor S ahead of the CG [m] ("look-ahead")
- ``d_t``  distance of the optional tail sensor T behind the CG [m]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = [
    "ACTUATOR_HZ_RANGE",
    "D_S_RANGE",
    "D_T_RANGE",
    "MU_RANGE",
    "V_RANGE",
    "ActuatorParams",
    "OperatingPoint",
    "SensorGeometry",
    "VehicleParams",
    "check_actuator_hz",
    "check_mu",
    "check_positive",
    "check_v",
]


def check_positive(name: str, value: float) -> float:
    """Return ``value`` as float if it is finite and > 0, else raise a ``ValueError`` naming it."""
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def check_nonnegative(name: str, value: float) -> float:
    """Return ``value`` as float if it is finite and >= 0, else raise a ``ValueError``."""
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return value


#: speeds the model is used at [m/s]: the single-track model divides by v (its poles run off
#: to infinity as v -> 0); the paper's analysis takes 100 m/s (360 km/h) for "v -> inf" and
#: differentiates around it; beyond 150 m/s nothing is a road car
V_RANGE = (1.0, 150.0)
#: road adhesion [-]: 1 dry asphalt, 0.5 wet, about 0.05-0.1 on ice; below that the linear
#: tyre model means nothing (and the plant is numerically singular)
MU_RANGE = (0.05, 1.0)
#: steering-actuator -3 dB bandwidths [Hz] (the paper: 5-10 Hz)
ACTUATOR_HZ_RANGE = (1.0, 50.0)
#: front sensor S ahead of the CG [m] (negative: behind it, for eq. 7; the paper's virtual
#: look-aheads reach 16.9 m and its figures 30 m)
D_S_RANGE = (-10.0, 30.0)
#: tail sensor T behind the CG [m], for the analysis (V_T(d_T) = V_S(-d_T), so a negative
#: d_T is a sensor ahead); the env's tail sensor is a real one, 0-10 m behind (scenarios)
D_T_RANGE = (-30.0, 30.0)


def _in_range(value: float, lo: float, hi: float) -> bool:
    return math.isfinite(value) and lo <= value <= hi


def check_mu(mu: float, name: str = "mu (road adhesion)") -> float:
    """Validate the road adhesion factor: ``mu`` must lie in :data:`MU_RANGE`."""
    mu = float(mu)
    if not _in_range(mu, *MU_RANGE):
        raise ValueError(f"{name} must lie in [{MU_RANGE[0]:g}, {MU_RANGE[1]:g}], got {mu!r}")
    return mu


def check_v(v: float, name: str = "v (speed)") -> float:
    """Validate the speed: ``v`` [m/s] must lie in :data:`V_RANGE`."""
    v = float(v)
    if not _in_range(v, *V_RANGE):
        raise ValueError(f"{name} must lie in [{V_RANGE[0]:g}, {V_RANGE[1]:g}] m/s, got {v!r}")
    return v


def check_actuator_hz(hz: float, name: str = "actuator_hz (actuator bandwidth [Hz])") -> float:
    """Validate an actuator bandwidth [Hz]: it must lie in :data:`ACTUATOR_HZ_RANGE`."""
    hz = float(hz)
    if not _in_range(hz, *ACTUATOR_HZ_RANGE):
        raise ValueError(
            f"{name} must lie in [{ACTUATOR_HZ_RANGE[0]:g}, "
            f"{ACTUATOR_HZ_RANGE[1]:g}] Hz, got {hz!r}"
        )
    return hz


@dataclass(frozen=True)
class VehicleParams:
    """Single-track model parameters (Table 1 of the paper).

    Attributes
    ----------
    M : float
        Total mass [kg].
    I : float
        Yaw inertia about the CG [kg m^2] (the paper's I_psi).
    l_f : float
        Distance from the CG to the front axle [m].
    l_r : float
        Distance from the CG to the rear axle [m].
    c_f : float
        Front cornering stiffness (both wheels) [N/rad].
    c_r : float
        Rear cornering stiffness (both wheels) [N/rad].
    """

    M: float = 1573.0
    I: float = 2873.0
    l_f: float = 1.10
    l_r: float = 1.58
    c_f: float = 80000.0
    c_r: float = 80000.0

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, check_positive(f.name, getattr(self, f.name)))

    @classmethod
    def table1(cls) -> VehicleParams:
        """The paper's Table 1 car (1986 Pontiac 6000 STE)."""
        return cls()

    @property
    def l(self) -> float:
        """Wheel base ``l = l_f + l_r`` [m]."""
        return self.l_f + self.l_r

    @property
    def steer_balance(self) -> float:
        """``c_r l_r - c_f l_f`` [N m/rad]: > 0 understeer, 0 neutral steer, < 0 oversteer."""
        return self.c_r * self.l_r - self.c_f * self.l_f


@dataclass(frozen=True)
class SensorGeometry:
    """Where the lateral displacement sensors sit along the car's axis.

    Attributes
    ----------
    d_s : float
        Front sensor S ahead of the CG [m]. Default 1.96 m: the Table 1 car's front bumper
        (look-down sensing). May be negative (behind the CG) for studies of eq. (7).
    d_t : float
        Tail sensor T behind the CG [m] (virtual look-ahead method II, eq. 26). Default
        2.84 m: the rear bumper of a 4.8 m long car whose front bumper is 1.96 m ahead of
        the CG (the paper gives no value; this is an assumption).
    """

    d_s: float = 1.96
    d_t: float = 2.84

    def __post_init__(self) -> None:
        for name, (lo, hi) in (("d_s", D_S_RANGE), ("d_t", D_T_RANGE)):
            value = float(getattr(self, name))
            if not _in_range(value, lo, hi):
                raise ValueError(
                    f"{name} (sensor distance [m]) must lie in [{lo:g}, {hi:g}] m, got {value!r}"
                )
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class ActuatorParams:
    """Position-controlled steering actuator A(s), eq. (8).

    A(s) is a third-order Butterworth low-pass with unit DC gain,

    .. math:: A(s) = \\frac{\\omega_a^3}{(s + \\omega_a)(s^2 + \\omega_a s + \\omega_a^2)},
              \\qquad \\omega_a = 2 \\pi f_a,

    so its -3 dB point lies exactly at ``bandwidth_hz`` (|A(j omega_a)| = 1/sqrt(2)) and its
    phase there is -135 deg. The paper asks for third or higher order, at most 10 Hz,
    worst case 5 Hz.

    Attributes
    ----------
    bandwidth_hz : float
        -3 dB bandwidth f_a [Hz], in :data:`ACTUATOR_HZ_RANGE` (the paper's range is 5-10 Hz).
    """

    bandwidth_hz: float = 10.0

    def __post_init__(self) -> None:
        bw = check_actuator_hz(self.bandwidth_hz, "bandwidth_hz")
        object.__setattr__(self, "bandwidth_hz", bw)

    @property
    def omega_a(self) -> float:
        """Bandwidth as angular frequency ``omega_a = 2 pi f_a`` [rad/s]."""
        return 2.0 * math.pi * self.bandwidth_hz


@dataclass(frozen=True)
class OperatingPoint:
    """Speed and adhesion at which the linear model is evaluated.

    Attributes
    ----------
    v : float
        Speed [m/s], > 0.
    mu : float
        Road adhesion factor in :data:`MU_RANGE`.
    """

    v: float = 40.0
    mu: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "v", check_v(self.v))
        object.__setattr__(self, "mu", check_mu(self.mu))

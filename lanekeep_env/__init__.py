"""lanekeep_env: the linear car model (plant, transfer functions, analysis) and its env."""

from .params import ActuatorParams, OperatingPoint, SensorGeometry, VehicleParams

__all__ = ["ActuatorParams", "OperatingPoint", "SensorGeometry", "VehicleParams"]

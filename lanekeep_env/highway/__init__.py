"""The cross-check plant: the Table 1 car on highway-env's nonlinear ``BicycleVehicle``.

- :mod:`.vehicle`: :class:`TableOneVehicle` (Table 1, per-tyre stiffness ``mu c / 2``,
  abrupt mu steps, explicit Euler), and the LPV-matrix discrepancy of highway-env;
- :mod:`.road`: :class:`CurvatureRoad`, curvature steps of ``StraightLane`` /
  ``CircularLane`` segments in a ``RoadNetwork``;
- :mod:`.env`: the Gymnasium env ``lanekeep/LaneKeepHighway-v0``
  (:class:`LaneKeepHighwayEnv`), LaneKeep-v0's task and episodes on that plant;
- :mod:`.response`: open-loop steering-step responses through the env and the
  integration error of its Euler scheme (how :data:`DEFAULT_SIM_HZ` was chosen).
"""

from .env import DEFAULT_SIM_HZ, HIGHWAY_ENV_ID, LaneKeepHighwayEnv, check_supported
from .response import integration_error, steering_step_response
from .road import CurvatureRoad
from .vehicle import TableOneVehicle, lpv_yaw_input_gain, per_tyre_stiffness

__all__ = [
    "DEFAULT_SIM_HZ",
    "HIGHWAY_ENV_ID",
    "CurvatureRoad",
    "LaneKeepHighwayEnv",
    "TableOneVehicle",
    "check_supported",
    "integration_error",
    "lpv_yaw_input_gain",
    "per_tyre_stiffness",
    "steering_step_response",
]

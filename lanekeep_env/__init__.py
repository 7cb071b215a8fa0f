"""lanekeep_env: the linear car model (plant, transfer functions, analysis) and its env.

Importing the package registers the Gymnasium ids ``lanekeep/LaneKeep-v0`` (keyword
``scenario`` selects a preset, default ``nominal``) and ``lanekeep/LaneKeep-<preset>-v0``
for each preset of :data:`lanekeep_env.scenarios.SCENARIOS`, each with the batched
:class:`lanekeep_env.vector_env.LaneKeepVectorEnv` as ``vector_entry_point``.
"""

import gymnasium as _gym

from .params import ActuatorParams, OperatingPoint, SensorGeometry, VehicleParams

__all__ = ["ENV_ID", "ActuatorParams", "OperatingPoint", "SensorGeometry", "VehicleParams"]

#: The Gymnasium id of the env.
ENV_ID = "lanekeep/LaneKeep-v0"


def _register() -> None:
    from .scenarios import SCENARIOS

    ids = {ENV_ID: {}}
    ids.update({f"lanekeep/LaneKeep-{name}-v0": {"scenario": name} for name in SCENARIOS})
    for env_id, kwargs in ids.items():
        if env_id not in _gym.registry:
            _gym.register(
                id=env_id,
                entry_point="lanekeep_env.env:LaneKeepEnv",
                vector_entry_point="lanekeep_env.vector_env:LaneKeepVectorEnv",
                kwargs=kwargs,
                disable_env_checker=False,
            )
    if "lanekeep/LaneKeepHighway-v0" not in _gym.registry:  # lanekeep_env.highway
        _gym.register(
            id="lanekeep/LaneKeepHighway-v0",
            disable_env_checker=False,
            entry_point="lanekeep_env.highway.env:LaneKeepHighwayEnv",
        )


_register()

"""The panelnav world and its PettingZoo/Gymnasium faces.

Scenarios describe tasks (:mod:`panelnav.envs.scenario`), the world simulates them with pymunk
(:mod:`panelnav.envs.world`), and ``nav_v0`` is the versioned PettingZoo environment.
"""

from panelnav.envs.registration import ENV_ID, register_envs
from panelnav.envs.scenario import (
    Arena,
    ConstantVelocity,
    MovingObstacle,
    RobotSpec,
    Scenario,
    ScenarioError,
    Waypoints,
)
from panelnav.envs.scenario_io import read_scenario_file, save_scenario
from panelnav.envs.scenario_library import BUILTINS, list_scenarios, load_scenario
from panelnav.envs.snapshot import WorldSnapshot

register_envs()

__all__ = [
    "BUILTINS",
    "ENV_ID",
    "Arena",
    "ConstantVelocity",
    "MovingObstacle",
    "RobotSpec",
    "Scenario",
    "ScenarioError",
    "Waypoints",
    "WorldSnapshot",
    "list_scenarios",
    "load_scenario",
    "read_scenario_file",
    "register_envs",
    "save_scenario",
]

"""Scenario files: TOML in, TOML out, with errors that name the offending key.

The format mirrors :class:`~panelnav.envs.scenario.Scenario` field for field (see README,
"Scenario files"). Unknown keys are errors, not silently ignored.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from panelnav.envs.scenario import (
    Arena,
    ConstantVelocity,
    MovingObstacle,
    RobotSpec,
    Scenario,
    ScenarioError,
    Waypoints,
)

_TOP = {
    "name": True,
    "description": False,
    "physics_dt": False,
    "control_dt": False,
    "time_limit": False,
    "goal_tolerance": False,
    "arena": True,
    "robots": True,
    "static_obstacles": False,
    "moving_obstacles": False,
}
_ARENA = {"x_min": True, "y_min": True, "x_max": True, "y_max": True, "walled": False}
_ROBOT = {
    "start": True,
    "goal": True,
    "heading": False,
    "length": False,
    "width": False,
    "max_speed": False,
    "max_turn_rate": False,
}
_STATIC = {"vertices": True}
_MOVING = {"shape": True, "motion": True}
_MOTIONS: dict[str, tuple[type, dict[str, bool]]] = {
    "constant_velocity": (
        ConstantVelocity,
        {"kind": True, "start": True, "velocity": True, "start_time": False, "stop_time": False},
    ),
    "waypoints": (Waypoints, {"kind": True, "times": True, "points": True, "loop": False}),
}


def _table(path: str, value: Any, keys: dict[str, bool]) -> dict[str, Any]:
    """Check a TOML table's keys against ``keys`` (name -> required)."""
    if not isinstance(value, dict):
        raise ScenarioError(path, f"expected a table, got {value!r}")
    for key in value:
        if key not in keys:
            known = ", ".join(sorted(keys))
            raise ScenarioError(f"{path}.{key}" if path else key, f"unknown key (known: {known})")
    for key, required in keys.items():
        if required and key not in value:
            raise ScenarioError(f"{path}.{key}" if path else key, "missing required key")
    return value


def _array(path: str, value: Any) -> list[Any]:
    if not isinstance(value, list):
        raise ScenarioError(path, f"expected an array, got {value!r}")
    return value


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Build and validate a scenario from a parsed TOML document."""
    _table("", data, _TOP)
    arena = Arena(**_table("arena", data["arena"], _ARENA))
    robots = tuple(
        RobotSpec(**_table(f"robots[{i}]", r, _ROBOT))
        for i, r in enumerate(_array("robots", data["robots"]))
    )
    statics = tuple(
        _table(f"static_obstacles[{i}]", o, _STATIC)["vertices"]
        for i, o in enumerate(_array("static_obstacles", data.get("static_obstacles", [])))
    )
    movers = []
    for i, entry in enumerate(_array("moving_obstacles", data.get("moving_obstacles", []))):
        path = f"moving_obstacles[{i}]"
        entry = _table(path, entry, _MOVING)
        motion = entry["motion"]
        if not isinstance(motion, dict):
            raise ScenarioError(f"{path}.motion", f"expected a table, got {motion!r}")
        kind = motion.get("kind")
        if kind not in _MOTIONS:
            raise ScenarioError(
                f"{path}.motion.kind", f"expected one of {sorted(_MOTIONS)}, got {kind!r}"
            )
        cls, keys = _MOTIONS[kind]
        fields = dict(_table(f"{path}.motion", motion, keys))
        fields.pop("kind")
        movers.append(MovingObstacle(shape=entry["shape"], motion=cls(**fields)))
    options = {
        k: data[k]
        for k in ("physics_dt", "control_dt", "time_limit", "goal_tolerance", "description")
        if k in data
    }
    try:
        return Scenario(
            name=data["name"],
            arena=arena,
            robots=robots,
            static_obstacles=statics,
            moving_obstacles=tuple(movers),
            **options,
        )
    except ScenarioError as error:
        # A static obstacle is a bare vertex list in Python but a table in the file: point at
        # the file's ``vertices`` key.
        vertex = re.fullmatch(r"(static_obstacles\[\d+\])(\[.*)", error.path)
        if vertex is None:
            raise
        message = str(error)[len(error.path) + 2 :]
        raise ScenarioError(f"{vertex[1]}.vertices{vertex[2]}", message) from None


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """A TOML-ready dictionary that :func:`scenario_from_dict` turns back into ``scenario``."""
    arena = scenario.arena
    data: dict[str, Any] = {
        "name": scenario.name,
        "description": scenario.description,
        "physics_dt": scenario.physics_dt,
        "control_dt": scenario.control_dt,
        "time_limit": scenario.time_limit,
        "goal_tolerance": scenario.goal_tolerance,
        "arena": {
            "x_min": arena.x_min,
            "y_min": arena.y_min,
            "x_max": arena.x_max,
            "y_max": arena.y_max,
            "walled": arena.walled,
        },
        "robots": [
            {
                "start": list(r.start),
                "goal": list(r.goal),
                "heading": r.heading,
                "length": r.length,
                "width": r.width,
                "max_speed": r.max_speed,
                "max_turn_rate": r.max_turn_rate,
            }
            for r in scenario.robots
        ],
        "static_obstacles": [
            {"vertices": [list(v) for v in poly]} for poly in scenario.static_obstacles
        ],
        "moving_obstacles": [],
    }
    for mover in scenario.moving_obstacles:
        motion = mover.motion
        if isinstance(motion, ConstantVelocity):
            spec: dict[str, Any] = {
                "kind": motion.kind,
                "start": list(motion.start),
                "velocity": list(motion.velocity),
                "start_time": motion.start_time,
                "stop_time": motion.stop_time,
            }
        else:
            spec = {
                "kind": motion.kind,
                "times": list(motion.times),
                "points": [list(p) for p in motion.points],
                "loop": motion.loop,
            }
        data["moving_obstacles"].append({"shape": [list(v) for v in mover.shape], "motion": spec})
    return data


def dumps_scenario(scenario: Scenario) -> str:
    """The scenario as TOML text (``inf`` is written as TOML's ``inf``)."""
    data = scenario_to_dict(scenario)
    for mover in data["moving_obstacles"]:
        stop = mover["motion"].get("stop_time")
        if stop is not None and math.isinf(stop):
            mover["motion"]["stop_time"] = math.inf
    return tomli_w.dumps(data)


def loads_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate TOML text; a syntax error names ``source`` and the line."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(source, f"invalid TOML: {error}") from None
    return scenario_from_dict(data)


def save_scenario(scenario: Scenario, path: str | Path) -> Path:
    """Write ``scenario`` to a TOML file; returns the path."""
    path = Path(path)
    path.write_text(dumps_scenario(scenario))
    return path


def read_scenario_file(path: str | Path) -> Scenario:
    """Load and validate a scenario TOML file."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(str(path), "no such scenario file")
    return loads_scenario(path.read_text(), source=str(path))

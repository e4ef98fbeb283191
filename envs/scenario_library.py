"""Built-in scenarios: the paper's examples and standard multi-robot benchmarks.

Each built-in is a function with parameters; :data:`BUILTINS` registers it by name with its
defaults. :func:`load_scenario` takes a built-in name (with optional keyword overrides), a path
to a TOML file, or a :class:`Scenario`. Paper coordinates are from Fahimi, Nataraj and
Ashrafiuon (2009); the paper omits obstacle coordinates, so those are reconstructions.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from panelnav.envs.clutter import random_clutter
from panelnav.envs.geometry import box
from panelnav.envs.scenario import (
    Arena,
    ConstantVelocity,
    MovingObstacle,
    RobotSpec,
    Scenario,
    ScenarioError,
    make_robots,
)
from panelnav.envs.scenario_io import read_scenario_file

_PAPER_ROBOT = {"length": 0.20, "width": 0.15, "max_speed": 0.1, "max_turn_rate": 1.0}


def _poly(array: np.ndarray) -> tuple[tuple[float, float], ...]:
    return tuple(map(tuple, np.asarray(array, dtype=float).tolist()))


def paper_example_1(wall_half_length: float = 3.8, gap: float = 0.6) -> Scenario:
    """Paper Example 1: three robots swap sides through a gap that fits one at a time.

    Two thin walls on y = 0 leave a ``gap`` (metres) at x = 0; robot 3 starts in line with it.
    """
    half_gap = 0.5 * gap
    walls = (
        _poly(box(half_gap, -0.05, wall_half_length, 0.05)),
        _poly(box(-wall_half_length, -0.05, -half_gap, 0.05)),
    )
    return Scenario(
        name="paper_example_1",
        description="3 robots, narrow passage between two walls (paper Example 1)",
        arena=Arena(-4.0, -2.5, 4.0, 2.5, walled=False),
        robots=make_robots(
            [(0.6, 1.5), (-0.6, 1.5), (0.0, 1.5)],
            [(-0.6, -1.2), (0.6, -1.5), (0.0, -1.2)],
            **_PAPER_ROBOT,
        ),
        static_obstacles=walls,
        time_limit=150.0,
    )


def paper_example_2(obstacle_speed_scale: float = 1.0) -> Scenario:
    """Paper Example 2: five robots cross a field with two boxes and a moving obstacle."""
    mover = MovingObstacle(
        shape=_poly(box(-0.1, -0.1, 0.1, 0.1)),
        motion=ConstantVelocity(
            start=(5.0, -1.5),
            velocity=(-0.045 * obstacle_speed_scale, 0.030 * obstacle_speed_scale),
        ),
    )
    return Scenario(
        name="paper_example_2",
        description="5 robots, two static boxes, one moving obstacle (paper Example 2)",
        arena=Arena(-1.0, -2.5, 7.0, 2.5, walled=False),
        robots=make_robots(
            [(0.0, 1.5), (0.5, -1.0), (0.5, 0.5), (1.0, 1.0), (1.0, -0.5)],
            [(5.0, -1.0), (5.0, 1.0), (5.0, 0.0), (6.0, -0.5), (6.0, 0.5)],
            **_PAPER_ROBOT,
        ),
        static_obstacles=(_poly(box(2.0, 0.5, 2.6, 1.1)), _poly(box(3.3, -1.1, 3.9, -0.5))),
        moving_obstacles=(mover,),
        time_limit=300.0,
    )


def paper_hardware(passage_width: float = 1.4) -> Scenario:
    """Paper hardware test: two 0.20 x 0.12 m robots cross through a passage past a dummy robot.

    The dummy (0.20 x 0.15 m) drives from (-1.5, 0) along +x at 0.1 m/s and stops after 27 s.
    """
    half = 0.5 * passage_width
    robot = {"length": 0.20, "width": 0.12, "max_speed": 0.1, "max_turn_rate": 1.5}
    dummy = MovingObstacle(
        shape=_poly(box(-0.10, -0.075, 0.10, 0.075)),
        motion=ConstantVelocity(start=(-1.5, 0.0), velocity=(0.1, 0.0), stop_time=27.0),
    )
    return Scenario(
        name="paper_hardware",
        description="2 robots and a scripted dummy robot through a passage (paper hardware test)",
        arena=Arena(-2.2, -1.6, 2.0, 1.6, walled=False),
        robots=make_robots([(-1.5, 0.6), (-1.5, -0.6)], [(1.2, -0.6), (1.2, 0.6)], **robot),
        static_obstacles=(
            _poly(box(-0.3, half, 0.3, half + 0.8)),
            _poly(box(-0.3, -half - 0.8, 0.3, -half)),
        ),
        moving_obstacles=(dummy,),
        time_limit=120.0,
    )


def circle_swap(n: int = 8, radius: float = 2.0, max_speed: float = 0.2) -> Scenario:
    """``n`` robots evenly spaced on a circle each drive to the antipodal point."""
    if int(n) != n or n < 1:
        raise ScenarioError("n", f"must be a positive integer, got {n!r}")
    n = int(n)
    angles = 2.0 * np.pi * np.arange(n) / n
    starts = np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])
    margin = 0.6
    extent = radius + margin
    return Scenario(
        name="circle_swap",
        description=f"{n} robots on a circle of radius {radius} m swap to antipodes",
        arena=Arena(-extent, -extent, extent, extent, walled=True),
        robots=make_robots(starts, -starts, max_speed=max_speed),
        time_limit=max(60.0, 6.0 * 2 * radius / max_speed),
    )


def corridor_swap(
    n_per_side: int = 2, corridor_length: float = 2.0, corridor_width: float = 0.8
) -> Scenario:
    """Two groups at the two ends of a corridor exchange places through it."""
    half_l, half_w = 0.5 * corridor_length, 0.5 * corridor_width
    room = 1.2
    x_end = half_l + room
    height = max(1.2, 0.45 * n_per_side + 0.4)
    y_out = max(height, half_w + 0.6)
    walls = (
        _poly(box(-half_l, half_w, half_l, y_out)),
        _poly(box(-half_l, -y_out, half_l, -half_w)),
    )
    ys = (np.arange(n_per_side) - 0.5 * (n_per_side - 1)) * 0.45
    left = [(-half_l - 0.6, y) for y in ys]
    right = [(half_l + 0.6, y) for y in ys]
    return Scenario(
        name="corridor_swap",
        description=f"two groups of {n_per_side} swap ends through a {corridor_width} m corridor",
        arena=Arena(-x_end, -y_out, x_end, y_out, walled=True),
        robots=make_robots(left + right, right + left, max_speed=0.2),
        static_obstacles=walls,
        time_limit=120.0,
    )


def crossing(n_per_group: int = 2, arm_width: float = 1.0, arm_length: float = 1.6) -> Scenario:
    """Four groups enter a junction from its four arms and each leaves by the opposite arm."""
    half_w = 0.5 * arm_width
    extent = half_w + arm_length
    corners = tuple(
        _poly(box(*b))
        for b in (
            (half_w, half_w, extent, extent),
            (-extent, half_w, -half_w, extent),
            (-extent, -extent, -half_w, -half_w),
            (half_w, -extent, extent, -half_w),
        )
    )
    offsets = (np.arange(n_per_group) - 0.5 * (n_per_group - 1)) * 0.3
    depth = extent - 0.35
    starts, goals = [], []
    for direction in ((1, 0), (0, 1), (-1, 0), (0, -1)):
        dx, dy = direction
        for off in offsets:
            along = depth
            sx, sy = dx * along - dy * off, dy * along + dx * off
            starts.append((sx, sy))
            goals.append((-dx * along - dy * off, -dy * along + dx * off))
    return Scenario(
        name="crossing",
        description=f"four groups of {n_per_group} cross at a junction",
        arena=Arena(-extent, -extent, extent, extent, walled=True),
        robots=make_robots(starts, goals, max_speed=0.2),
        static_obstacles=corners,
        time_limit=120.0,
    )


def doorway(n: int = 4, door_width: float = 0.5) -> Scenario:
    """A group on one side of a wall passes through a door one at a time."""
    half_door = 0.5 * door_width
    height = max(1.5, 0.35 * n)
    wall = (
        _poly(box(-0.05, half_door, 0.05, height)),
        _poly(box(-0.05, -height, 0.05, -half_door)),
    )
    ys = (np.arange(n) - 0.5 * (n - 1)) * 0.4
    starts = [(-1.2 - 0.3 * (i % 2), y) for i, y in enumerate(ys)]
    goals = [(1.2 + 0.3 * (i % 2), y) for i, y in enumerate(ys)]
    return Scenario(
        name="doorway",
        description=f"{n} robots pass a {door_width} m door one at a time",
        arena=Arena(-2.2, -height, 2.2, height, walled=True),
        robots=make_robots(starts, goals, max_speed=0.2),
        static_obstacles=wall,
        time_limit=120.0,
    )


def open_single(distance: float = 2.0, max_speed: float = 0.5) -> Scenario:
    """One robot, an empty walled arena, goal ``distance`` metres away (RL sanity task)."""
    extent = 0.5 * distance + 1.0
    return Scenario(
        name="open_single",
        description="one robot in an empty arena",
        arena=Arena(-extent, -extent, extent, extent, walled=True),
        robots=(
            RobotSpec(
                start=(-0.5 * distance, 0.0),
                goal=(0.5 * distance, 0.0),
                max_speed=max_speed,
                max_turn_rate=2.0,
            ),
        ),
        time_limit=max(10.0, 4.0 * distance / max_speed),
        goal_tolerance=0.1,
    )


BUILTINS: dict[str, Callable[..., Scenario]] = {
    "paper_example_1": paper_example_1,
    "paper_example_2": paper_example_2,
    "paper_hardware": paper_hardware,
    "circle_swap": circle_swap,
    "corridor_swap": corridor_swap,
    "crossing": crossing,
    "doorway": doorway,
    "open_single": open_single,
    "random_clutter": random_clutter,
}
"""Built-in scenario constructors by name; each is callable with no arguments."""


def list_scenarios() -> list[str]:
    """Names of the built-in scenarios."""
    return sorted(BUILTINS)


def load_scenario(source: str | Path | Scenario, **params: Any) -> Scenario:
    """A scenario from a built-in name (``params`` override its defaults), a TOML path, or a
    :class:`Scenario` (returned as is)."""
    if isinstance(source, Scenario):
        if params:
            raise ScenarioError("params", f"cannot apply {sorted(params)} to a Scenario object")
        return source
    if not isinstance(source, str | Path):
        raise ScenarioError("scenario", f"expected a name, a path or a Scenario, got {source!r}")
    text = str(source)
    if text in BUILTINS:
        try:
            return BUILTINS[text](**params)
        except TypeError as error:
            raise ScenarioError(f"{text}", f"bad parameters {params}: {error}") from None
    if text.endswith(".toml") or Path(text).exists():
        if params:
            raise ScenarioError("params", f"cannot apply {sorted(params)} to a scenario file")
        return read_scenario_file(text)
    known = ", ".join(list_scenarios())
    raise ScenarioError("scenario", f"unknown scenario {text!r} (built-ins: {known})")


__all__ = [
    "BUILTINS",
    "circle_swap",
    "corridor_swap",
    "crossing",
    "doorway",
    "list_scenarios",
    "load_scenario",
    "open_single",
    "paper_example_1",
    "paper_example_2",
    "paper_hardware",
    "random_clutter",
]

"""Typed, immutable description of a navigation task, validated at construction.

A :class:`Scenario` says what the world is (arena, static and moving obstacles), who is in it
(robots: size, limits, start pose, goal) and how it is simulated (physics step, control period,
time limit). World frame, metres, seconds, radians throughout. Every mistake raises
:class:`ScenarioError` with the dotted path of the offending field, e.g. ``robots[2].goal``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from panelnav.envs import geometry
from panelnav.envs.snapshot import rectangle_corners


class ScenarioError(ValueError):
    """A scenario field is missing, malformed or makes the task invalid."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path


def _finite(path: str, value: float) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(path, f"expected a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ScenarioError(path, f"must be finite, got {value!r}")
    return number


def _positive(path: str, value: float) -> float:
    number = _finite(path, value)
    if number <= 0.0:
        raise ScenarioError(path, f"must be > 0, got {value!r}")
    return number


def _point(path: str, value: Sequence[float]) -> tuple[float, float]:
    if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != 2:
        raise ScenarioError(path, f"expected a point [x, y], got {value!r}")
    return (_finite(f"{path}[0]", value[0]), _finite(f"{path}[1]", value[1]))


def _polygon(path: str, value: Sequence[Sequence[float]]) -> tuple[tuple[float, float], ...]:
    """Validate a simple polygon and return it counter-clockwise as a tuple of points."""
    if isinstance(value, str) or not hasattr(value, "__len__"):
        raise ScenarioError(path, f"expected a list of [x, y] vertices, got {value!r}")
    points = [_point(f"{path}[{i}]", v) for i, v in enumerate(value)]
    if len(points) < 3:
        raise ScenarioError(path, f"a polygon needs at least 3 vertices, got {len(points)}")
    array = np.array(points)
    area = geometry.signed_area(array)
    if abs(area) < 1e-9:
        raise ScenarioError(path, f"polygon has zero area ({area:.3g} m²)")
    crossing = geometry.self_intersection(array)
    if crossing is not None:
        raise ScenarioError(
            path, f"polygon is not simple: edges {crossing[0]} and {crossing[1]} intersect"
        )
    return tuple(map(tuple, geometry.as_ccw(array).tolist()))


@dataclass(frozen=True)
class Arena:
    """Rectangular region the task lives in."""

    x_min: float
    """Left bound, metres."""
    y_min: float
    """Bottom bound, metres."""
    x_max: float
    """Right bound, metres."""
    y_max: float
    """Top bound, metres."""
    walled: bool = True
    """Whether the bounds are physical walls; an open arena only bounds validation and drawing."""

    def __post_init__(self) -> None:
        for name in ("x_min", "y_min", "x_max", "y_max"):
            object.__setattr__(self, name, _finite(f"arena.{name}", getattr(self, name)))
        if self.x_max <= self.x_min:
            raise ScenarioError("arena.x_max", f"must exceed x_min={self.x_min}, got {self.x_max}")
        if self.y_max <= self.y_min:
            raise ScenarioError("arena.y_max", f"must exceed y_min={self.y_min}, got {self.y_max}")
        if not isinstance(self.walled, bool):
            raise ScenarioError("arena.walled", f"expected true or false, got {self.walled!r}")

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max), metres."""
        return (self.x_min, self.y_min, self.x_max, self.y_max)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Which of (N, 2) points lie in the arena shrunk by ``margin`` metres (bounds count)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        return (
            (points[:, 0] >= self.x_min + margin - 1e-9)
            & (points[:, 0] <= self.x_max - margin + 1e-9)
            & (points[:, 1] >= self.y_min + margin - 1e-9)
            & (points[:, 1] <= self.y_max - margin + 1e-9)
        )


@dataclass(frozen=True)
class RobotSpec:
    """One rectangular robot and its task."""

    start: tuple[float, float]
    """Start position of the body's centre, world frame, metres."""
    goal: tuple[float, float]
    """Goal position for the body's centre, world frame, metres."""
    heading: float = 0.0
    """Start heading of the body's length axis, radians, CCW from +x."""
    length: float = 0.20
    """Body length along the heading, metres."""
    width: float = 0.15
    """Body width across the heading, metres."""
    max_speed: float = 0.1
    """Speed limit, m/s."""
    max_turn_rate: float = 1.0
    """Turn-rate limit (unicycle dynamics), rad/s."""

    def validate(self, path: str) -> RobotSpec:
        """A validated copy; errors name fields under ``path``."""
        return RobotSpec(
            start=_point(f"{path}.start", self.start),
            goal=_point(f"{path}.goal", self.goal),
            heading=_finite(f"{path}.heading", self.heading),
            length=_positive(f"{path}.length", self.length),
            width=_positive(f"{path}.width", self.width),
            max_speed=_positive(f"{path}.max_speed", self.max_speed),
            max_turn_rate=_positive(f"{path}.max_turn_rate", self.max_turn_rate),
        )

    @property
    def circumradius(self) -> float:
        """Half the body's diagonal, metres: the radius of the smallest enclosing disc."""
        return 0.5 * math.hypot(self.length, self.width)

    def footprint(self, at_goal: bool = False) -> np.ndarray:
        """The body's (4, 2) corners at the start pose, or at the goal with the start heading."""
        centre = self.goal if at_goal else self.start
        return rectangle_corners(
            np.array([centre]), np.array([self.heading]), np.array([[self.length, self.width]])
        )[0]


@dataclass(frozen=True)
class ConstantVelocity:
    """Reference point at ``start`` until ``start_time``, then moving at ``velocity`` until
    ``stop_time``, then still."""

    start: tuple[float, float]
    """Reference position at t = 0, world frame, metres."""
    velocity: tuple[float, float]
    """Velocity while moving, world frame, m/s."""
    start_time: float = 0.0
    """When motion begins, seconds."""
    stop_time: float = math.inf
    """When motion ends, seconds (``inf``: never)."""

    kind = "constant_velocity"

    def validate(self, path: str) -> ConstantVelocity:
        """A validated copy; errors name fields under ``path``."""
        start_time = _finite(f"{path}.start_time", self.start_time)
        try:
            stop_time = float(self.stop_time)
        except (TypeError, ValueError):
            raise ScenarioError(
                f"{path}.stop_time", f"expected a number, got {self.stop_time!r}"
            ) from None
        if math.isnan(stop_time) or stop_time < start_time:
            raise ScenarioError(
                f"{path}.stop_time", f"must be >= start_time={start_time}, got {self.stop_time!r}"
            )
        if start_time < 0:
            raise ScenarioError(f"{path}.start_time", f"must be >= 0, got {start_time}")
        return ConstantVelocity(
            start=_point(f"{path}.start", self.start),
            velocity=_point(f"{path}.velocity", self.velocity),
            start_time=start_time,
            stop_time=stop_time,
        )

    def position(self, time_s: float) -> np.ndarray:
        """Reference position at ``time_s`` seconds, metres, (2,)."""
        moving = min(max(time_s, self.start_time), self.stop_time) - self.start_time
        return np.asarray(self.start) + moving * np.asarray(self.velocity)

    def keyframes(self, horizon_s: float) -> np.ndarray:
        """Positions where the motion changes, up to ``horizon_s``: its path is their polyline."""
        times = [0.0, min(self.start_time, horizon_s), min(self.stop_time, horizon_s)]
        return np.array([self.position(t) for t in times])


@dataclass(frozen=True)
class Waypoints:
    """Piecewise-linear motion through ``points`` at ``times``; still before and after."""

    times: tuple[float, ...]
    """Strictly increasing times, seconds, the first >= 0."""
    points: tuple[tuple[float, float], ...]
    """Reference positions at those times, world frame, metres."""
    loop: bool = False
    """Repeat the schedule from the first point after the last time (the path should close)."""

    kind = "waypoints"

    def validate(self, path: str) -> Waypoints:
        """A validated copy; errors name fields under ``path``."""
        if isinstance(self.times, str) or not hasattr(self.times, "__len__"):
            raise ScenarioError(f"{path}.times", f"expected a list of numbers, got {self.times!r}")
        times = tuple(_finite(f"{path}.times[{i}]", t) for i, t in enumerate(self.times))
        if isinstance(self.points, str) or not hasattr(self.points, "__len__"):
            raise ScenarioError(f"{path}.points", f"expected a list of points, got {self.points!r}")
        points = tuple(_point(f"{path}.points[{i}]", p) for i, p in enumerate(self.points))
        if len(times) < 1:
            raise ScenarioError(f"{path}.times", "needs at least one waypoint")
        if len(times) != len(points):
            raise ScenarioError(
                f"{path}.points", f"has {len(points)} entries but times has {len(times)}"
            )
        if times[0] < 0 or any(b <= a for a, b in itertools.pairwise(times)):
            raise ScenarioError(f"{path}.times", f"must be >= 0 and increasing, got {times}")
        if not isinstance(self.loop, bool):
            raise ScenarioError(f"{path}.loop", f"expected true or false, got {self.loop!r}")
        return Waypoints(times=times, points=points, loop=self.loop)

    def position(self, time_s: float) -> np.ndarray:
        """Reference position at ``time_s`` seconds, metres, (2,)."""
        times = np.asarray(self.times)
        points = np.asarray(self.points)
        if self.loop and len(times) > 1 and time_s > times[-1]:
            period = times[-1] - times[0]
            time_s = times[0] + (time_s - times[0]) % period
        return np.array(
            [np.interp(time_s, times, points[:, 0]), np.interp(time_s, times, points[:, 1])]
        )

    def keyframes(self, horizon_s: float) -> np.ndarray:
        """Positions where the motion changes: its path is their polyline."""
        return np.asarray(self.points, dtype=float)


Motion = ConstantVelocity | Waypoints


@dataclass(frozen=True)
class MovingObstacle:
    """A rigid polygon translating along a scripted path (it does not rotate)."""

    shape: tuple[tuple[float, float], ...]
    """Polygon relative to the reference point, metres (CCW after validation)."""
    motion: Motion
    """Where the reference point is over time."""

    def validate(self, path: str) -> MovingObstacle:
        """A validated copy; errors name fields under ``path``."""
        if not isinstance(self.motion, ConstantVelocity | Waypoints):
            raise ScenarioError(f"{path}.motion", f"unknown motion {self.motion!r}")
        return MovingObstacle(
            shape=_polygon(f"{path}.shape", self.shape),
            motion=self.motion.validate(f"{path}.motion"),
        )

    def polygon(self, time_s: float) -> np.ndarray:
        """The obstacle's (k, 2) CCW polygon at ``time_s``, world frame, metres."""
        return np.asarray(self.shape) + self.motion.position(time_s)

    def swept_hull(self, horizon_s: float) -> list[np.ndarray]:
        """Convex polygons covering every place the obstacle occupies up to ``horizon_s``."""
        keys = self.motion.keyframes(horizon_s)
        shape = np.asarray(self.shape)
        if len(keys) == 1:
            return [shape + keys[0]]
        hulls = []
        for a, b in itertools.pairwise(keys):
            hulls.append(_convex_hull(np.vstack([shape + a, shape + b])))
        return hulls


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (CCW) of (N, 2) points by Andrew's monotone chain."""
    pts = sorted(set(map(tuple, np.round(points, 12).tolist())))
    if len(pts) <= 2:
        return np.array(pts)

    def half(seq: list) -> list:
        out: list = []
        for p in seq:
            while (
                len(out) >= 2
                and (
                    (out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                    - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])
                )
                <= 0
            ):
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


@dataclass(frozen=True)
class Scenario:
    """A complete navigation task. Construction validates everything (see module docstring)."""

    name: str
    """Identifier, e.g. ``paper_example_1``."""
    arena: Arena
    """Region of the task; walls if ``arena.walled``."""
    robots: tuple[RobotSpec, ...]
    """The robots, in agent order (``robot_0``, ``robot_1``, ...)."""
    static_obstacles: tuple[tuple[tuple[float, float], ...], ...] = ()
    """Static polygons (simple, convex or not), world frame, metres."""
    moving_obstacles: tuple[MovingObstacle, ...] = ()
    """Scripted moving polygons."""
    physics_dt: float = 0.01
    """Physics substep, seconds."""
    control_dt: float = 0.1
    """Control period (one env step), seconds; a whole multiple of ``physics_dt``."""
    time_limit: float = 120.0
    """Episode length before truncation, seconds."""
    goal_tolerance: float = 0.05
    """A robot whose centre is this close to its goal has arrived, metres."""
    description: str = ""
    """One line for listings."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ScenarioError("name", f"expected a non-empty string, got {self.name!r}")
        if not isinstance(self.arena, Arena):
            raise ScenarioError("arena", f"expected an Arena, got {self.arena!r}")
        if isinstance(self.robots, RobotSpec) or not hasattr(self.robots, "__len__"):
            raise ScenarioError("robots", f"expected a list of robots, got {self.robots!r}")
        if len(self.robots) == 0:
            raise ScenarioError("robots", "a scenario needs at least one robot")
        robots = []
        for i, robot in enumerate(self.robots):
            if not isinstance(robot, RobotSpec):
                raise ScenarioError(f"robots[{i}]", f"expected a RobotSpec, got {robot!r}")
            robots.append(robot.validate(f"robots[{i}]"))
        statics = tuple(
            _polygon(f"static_obstacles[{i}]", p) for i, p in enumerate(self.static_obstacles)
        )
        movers = []
        for i, mover in enumerate(self.moving_obstacles):
            if not isinstance(mover, MovingObstacle):
                raise ScenarioError(
                    f"moving_obstacles[{i}]", f"expected a MovingObstacle, got {mover!r}"
                )
            movers.append(mover.validate(f"moving_obstacles[{i}]"))
        physics_dt = _positive("physics_dt", self.physics_dt)
        control_dt = _positive("control_dt", self.control_dt)
        ratio = control_dt / physics_dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ScenarioError(
                "control_dt",
                f"must be a whole multiple of physics_dt={physics_dt}, got {control_dt}",
            )
        set_ = object.__setattr__
        set_(self, "robots", tuple(robots))
        set_(self, "static_obstacles", statics)
        set_(self, "moving_obstacles", tuple(movers))
        set_(self, "physics_dt", physics_dt)
        set_(self, "control_dt", control_dt)
        set_(self, "time_limit", _positive("time_limit", self.time_limit))
        set_(self, "goal_tolerance", _positive("goal_tolerance", self.goal_tolerance))
        if not isinstance(self.description, str):
            raise ScenarioError("description", f"expected a string, got {self.description!r}")
        self._check_layout()

    @property
    def substeps(self) -> int:
        """Physics substeps per control period."""
        return round(self.control_dt / self.physics_dt)

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return len(self.robots)

    def _check_layout(self) -> None:
        """Starts and goals free and inside the arena; obstacles inside the arena."""
        arena = self.arena
        statics = [np.asarray(p) for p in self.static_obstacles]
        for i, polygon in enumerate(statics):
            if not np.all(arena.contains(polygon)):
                raise ScenarioError(f"static_obstacles[{i}]", "lies (partly) outside the arena")
        for i, mover in enumerate(self.moving_obstacles):
            places = mover.swept_hull(self.time_limit) if arena.walled else [mover.polygon(0.0)]
            if not all(np.all(arena.contains(p)) for p in places):
                what = "its path leaves the walled arena" if arena.walled else "starts outside"
                raise ScenarioError(f"moving_obstacles[{i}]", f"{what} the arena")
        starts = [r.footprint() for r in self.robots]
        goals = [r.footprint(at_goal=True) for r in self.robots]
        movers_now = [m.polygon(0.0) for m in self.moving_obstacles]
        for i, _robot in enumerate(self.robots):
            for label, body in (("start", starts[i]), ("goal", goals[i])):
                path = f"robots[{i}].{label}"
                if not np.all(arena.contains(body)):
                    raise ScenarioError(path, "the robot's body lies (partly) outside the arena")
                for j, polygon in enumerate(statics):
                    if geometry.polygons_overlap(body, polygon):
                        raise ScenarioError(
                            path, f"the robot's body overlaps static_obstacles[{j}]"
                        )
            for j, polygon in enumerate(movers_now):
                if geometry.polygons_overlap(starts[i], polygon):
                    raise ScenarioError(
                        f"robots[{i}].start",
                        f"the robot's body overlaps moving_obstacles[{j}] at t=0",
                    )
            for j in range(i):
                if geometry.polygons_overlap(starts[i], starts[j]):
                    raise ScenarioError(f"robots[{i}].start", f"overlaps robots[{j}].start")
                if geometry.polygons_overlap(goals[i], goals[j]):
                    raise ScenarioError(f"robots[{i}].goal", f"overlaps robots[{j}].goal")


def make_robots(
    starts: Sequence[Sequence[float]],
    goals: Sequence[Sequence[float]],
    face_goal: bool = True,
    **spec: float,
) -> tuple[RobotSpec, ...]:
    """Robots from paired starts and goals; each heads at its goal when ``face_goal``."""
    robots = []
    for start, goal in zip(starts, goals, strict=True):
        heading = math.atan2(goal[1] - start[1], goal[0] - start[0]) if face_goal else 0.0
        robots.append(RobotSpec(start=tuple(start), goal=tuple(goal), heading=heading, **spec))
    return tuple(robots)


__all__ = [
    "Arena",
    "ConstantVelocity",
    "MovingObstacle",
    "RobotSpec",
    "Scenario",
    "ScenarioError",
    "Waypoints",
    "make_robots",
]

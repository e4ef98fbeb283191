"""Random cluttered scenarios that are always valid and feasible, reproducible from a seed.

Feasibility by construction: every static obstacle, every parked robot (at its goal), every
moving obstacle's swept lane and the arena walls are kept at least ``clearance`` apart, where
``clearance`` exceeds a robot's diameter. The free space of such discs in a rectangle is
connected, so every goal stays reachable even when all other robots have parked.
"""

from __future__ import annotations

import math

import numpy as np

from panelnav.envs.scenario import (
    Arena,
    MovingObstacle,
    RobotSpec,
    Scenario,
    ScenarioError,
    Waypoints,
)

_ROBOT_LENGTH, _ROBOT_WIDTH = 0.20, 0.15
_MAX_TRIES = 4000
"""Draws per obstacle, lane or robot before the first layout is given up."""
_RETRY_TRIES = 400
"""Draws per item in the later layouts (a fresh layout is the better use of the draws)."""
_LAYOUTS = 25
"""Layouts drawn (each from its own generator derived from the seed) before giving up."""


class _OutOfRoom(ScenarioError):
    """A layout ran out of room for the next obstacle, lane or robot."""


def _random_convex(rng: np.random.Generator, radius: float) -> np.ndarray:
    """A random convex polygon inscribed in a circle of ``radius`` about the origin, CCW."""
    sides = int(rng.integers(3, 8))
    gaps = rng.uniform(0.5, 1.5, size=sides)
    angles = np.cumsum(gaps) / gaps.sum() * 2.0 * np.pi + rng.uniform(0.0, 2.0 * np.pi)
    # Points on one circle in angular order are always convex.
    return np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])


def _segment_point_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(a + t * ab - p))


def _segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> float:
    return min(
        _segment_point_distance(a, b, c),
        _segment_point_distance(a, b, d),
        _segment_point_distance(c, d, a),
        _segment_point_distance(c, d, b),
    )


def random_clutter(
    n_robots: int = 4,
    n_obstacles: int = 6,
    n_moving: int = 1,
    seed: int = 0,
    arena_size: float = 6.0,
    max_speed: float = 0.2,
) -> Scenario:
    """A walled square arena of side ``arena_size`` metres with random convex obstacles.

    Obstacles, lanes and robots are placed one after another by rejection sampling. A layout
    whose early draws leave no room for a later item is drawn again from a generator derived
    from the seed (``default_rng([seed, attempt])``, up to 25 layouts), so the same seed always
    gives the same scenario.

    Args:
        n_robots: robots, 0.20 x 0.15 m each, with random starts and goals.
        n_obstacles: static convex polygons (circumradius 0.25-0.6 m).
        n_moving: small obstacles shuttling back and forth along straight lanes (0.05-0.15 m/s).
        seed: the only source of randomness, an integer >= 0.
        arena_size: side of the square arena, metres.
        max_speed: robots' speed limit, m/s.

    Raises:
        ScenarioError: when the requested clutter does not fit the arena with its clearances.
    """
    for name, value, low in (
        ("n_robots", n_robots, 1),
        ("n_obstacles", n_obstacles, 0),
        ("n_moving", n_moving, 0),
        ("seed", seed, 0),
    ):
        if int(value) != value or value < low:
            raise ScenarioError(name, f"must be an integer >= {low}, got {value!r}")
    error: _OutOfRoom | None = None
    for attempt in range(_LAYOUTS):
        rng = np.random.default_rng(int(seed) if attempt == 0 else [int(seed), attempt])
        try:
            tries = _MAX_TRIES if attempt == 0 else _RETRY_TRIES
            return _layout(
                rng,
                int(n_robots),
                int(n_obstacles),
                int(n_moving),
                seed,
                arena_size,
                max_speed,
                tries,
            )
        except _OutOfRoom as out_of_room:
            error = out_of_room
    assert error is not None
    raise error


def _layout(
    rng: np.random.Generator,
    n_robots: int,
    n_obstacles: int,
    n_moving: int,
    seed: int,
    arena_size: float,
    max_speed: float,
    tries: int,
) -> Scenario:
    """One random layout of :func:`random_clutter` drawn from ``rng``; raises
    :class:`_OutOfRoom` if an item finds no room in ``tries`` draws."""
    half = 0.5 * arena_size
    robot_radius = 0.5 * math.hypot(_ROBOT_LENGTH, _ROBOT_WIDTH)
    clearance = 2.0 * robot_radius + 0.2

    def sample_centre(margin: float) -> np.ndarray:
        if margin >= half:
            raise ScenarioError("arena_size", f"{arena_size} m is too small for the clearances")
        return rng.uniform(-half + margin, half - margin, size=2)

    def give_up(what: str) -> _OutOfRoom:
        return _OutOfRoom(
            what,
            f"could not place it with {clearance:.2f} m clearance in a {arena_size} m arena "
            f"(in {_LAYOUTS} layouts)",
        )

    discs: list[tuple[np.ndarray, float]] = []  # static obstacles and goals: (centre, radius)
    statics = []
    for i in range(int(n_obstacles)):
        for _ in range(tries):
            radius = float(rng.uniform(0.25, 0.6))
            centre = sample_centre(radius + clearance)
            if all(np.linalg.norm(centre - c) >= radius + r + clearance for c, r in discs):
                break
        else:
            raise give_up(f"static_obstacles[{i}]")
        discs.append((centre, radius))
        statics.append(_random_convex(rng, radius) + centre)

    lanes: list[tuple[np.ndarray, np.ndarray, float]] = []
    movers = []
    for i in range(int(n_moving)):
        for _ in range(tries):
            radius = float(rng.uniform(0.1, 0.2))
            a = sample_centre(radius + clearance)
            angle = rng.uniform(0.0, 2.0 * np.pi)
            b = a + rng.uniform(1.0, 2.5) * np.array([math.cos(angle), math.sin(angle)])
            inside = np.all(np.abs(b) <= half - radius - clearance)
            if (
                inside
                and all(
                    _segment_point_distance(a, b, c) >= radius + r + clearance for c, r in discs
                )
                and all(
                    _segment_distance(a, b, c, d) >= radius + r + clearance for c, d, r in lanes
                )
            ):
                break
        else:
            raise give_up(f"moving_obstacles[{i}]")
        lanes.append((a, b, radius))
        speed = float(rng.uniform(0.05, 0.15))
        travel = float(np.linalg.norm(b - a)) / speed
        movers.append(
            MovingObstacle(
                shape=tuple(map(tuple, _random_convex(rng, radius).tolist())),
                motion=Waypoints(
                    times=(0.0, travel, 2.0 * travel),
                    points=(tuple(a), tuple(b), tuple(a)),
                    loop=True,
                ),
            )
        )

    robots = []
    starts: list[np.ndarray] = []
    goal_discs: list[np.ndarray] = []
    for i in range(int(n_robots)):
        for _ in range(tries):
            goal = sample_centre(robot_radius + clearance)
            start = sample_centre(robot_radius + 0.1)
            if np.linalg.norm(goal - start) < 1.0:
                continue
            goal_ok = all(
                np.linalg.norm(goal - c) >= r + robot_radius + clearance for c, r in discs
            ) and all(
                _segment_point_distance(a, b, goal) >= r + robot_radius + clearance
                for a, b, r in lanes
            )
            start_ok = (
                all(np.linalg.norm(start - c) >= r + robot_radius + 0.1 for c, r in discs)
                and all(
                    _segment_point_distance(a, b, start) >= r + robot_radius + 0.15
                    for a, b, r in lanes
                )
                and all(np.linalg.norm(start - s) >= 2 * robot_radius + 0.2 for s in starts)
                and all(np.linalg.norm(start - g) >= 2 * robot_radius + 0.1 for g in goal_discs)
                and all(np.linalg.norm(goal - s) >= 2 * robot_radius + 0.1 for s in starts)
            )
            if goal_ok and start_ok:
                break
        else:
            raise give_up(f"robots[{i}]")
        starts.append(start)
        goal_discs.append(goal)
        discs.append((goal, robot_radius))
        heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
        robots.append(
            RobotSpec(
                start=tuple(start.tolist()),
                goal=tuple(goal.tolist()),
                heading=heading,
                length=_ROBOT_LENGTH,
                width=_ROBOT_WIDTH,
                max_speed=max_speed,
                max_turn_rate=1.5,
            )
        )
    longest = max(float(np.linalg.norm(np.subtract(r.goal, r.start))) for r in robots)
    return Scenario(
        name="random_clutter",
        description=(
            f"{n_robots} robots, {n_obstacles} static and {n_moving} moving obstacles, seed {seed}"
        ),
        arena=Arena(-half, -half, half, half, walled=True),
        robots=tuple(robots),
        static_obstacles=tuple(tuple(map(tuple, p.tolist())) for p in statics),
        moving_obstacles=tuple(movers),
        time_limit=round(30.0 + 4.0 * longest / max_speed),
    )

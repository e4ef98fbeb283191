"""Classical planners (straight line, potential field, ORCA) on hand-built world snapshots.

Rollouts integrate positions kinematically (x += v dt) from snapshots built here, so these
tests need no physics.
"""

from __future__ import annotations

import math
import pickle
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from panelnav.envs.snapshot import WorldSnapshot, rectangle_corners
from panelnav.planners.apf import PotentialFieldConfig, PotentialFieldPlanner
from panelnav.planners.base import Planner, PlanResult
from panelnav.planners.orca import OrcaConfig, OrcaPlanner
from panelnav.planners.straight import StraightToGoalPlanner, goal_seeking_velocities

DT_S = 0.1
SIZE = (0.4, 0.3)  # robot length and width, metres
CIRCUMRADIUS = 0.5 * math.hypot(*SIZE)


def box(x_min: float, y_min: float, x_max: float, y_max: float) -> np.ndarray:
    """Axis-aligned rectangle, (4, 2), counter-clockwise."""
    return np.array([[x_min, y_min], [x_max, y_min], [x_max, y_max], [x_min, y_max]], float)


def box_clearance(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance from (N, 2) points to an axis-aligned box polygon (0 inside), metres."""
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    gap = np.maximum(np.maximum(lo - points, points - hi), 0.0)
    return np.hypot(gap[:, 0], gap[:, 1])


def snapshot(
    positions: Sequence[Sequence[float]] | np.ndarray,
    goals: Sequence[Sequence[float]] | np.ndarray,
    *,
    velocities: np.ndarray | None = None,
    active: Sequence[bool] | np.ndarray | None = None,
    arrived: Sequence[bool] | np.ndarray | None = None,
    static: Sequence[np.ndarray] = (),
    moving: Sequence[np.ndarray] = (),
    moving_velocities: np.ndarray | None = None,
    walls: Sequence[np.ndarray] = (),
    max_speed: float = 1.0,
    time_s: float = 0.0,
) -> WorldSnapshot:
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    n = len(positions)
    headings = np.zeros(n)
    sizes = np.tile(SIZE, (n, 1))
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    return WorldSnapshot(
        time_s=time_s,
        control_dt_s=DT_S,
        agent_ids=tuple(f"robot_{i}" for i in range(n)),
        positions=positions,
        headings=headings,
        velocities=np.zeros((n, 2)) if velocities is None else np.asarray(velocities, float),
        angular_velocities=np.zeros(n),
        sizes=sizes,
        goals=np.asarray(goals, dtype=float).reshape(-1, 2),
        max_speeds=np.full(n, max_speed),
        max_turn_rates=np.full(n, 3.0),
        active=active,
        arrived=np.zeros(n, bool) if arrived is None else np.asarray(arrived, bool),
        robot_polygons=rectangle_corners(positions, headings, sizes),
        static_polygons=tuple(static),
        moving_polygons=tuple(moving),
        moving_velocities=(
            np.zeros((len(moving), 2))
            if moving_velocities is None
            else np.asarray(moving_velocities, float).reshape(-1, 2)
        ),
        wall_polygons=tuple(walls),
        arena=(-10.0, -10.0, 10.0, 10.0),
        walled=bool(walls),
        goal_tolerance_m=0.05,
    )


def rollout(
    planner: Planner,
    starts: Sequence[Sequence[float]],
    goals: Sequence[Sequence[float]],
    steps: int,
    *,
    moving: Sequence[np.ndarray] = (),
    moving_velocities: np.ndarray | None = None,
    goal_tolerance_m: float = 0.05,
    **world: object,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[list[np.ndarray]]]:
    """Kinematic rollout: robots within the goal tolerance (from the start on) stop there and
    become inactive (arrived).

    Returns (steps + 1, n, 2) positions, (steps, n, 2) velocities, (n,) arrived flags and
    the moving obstacles at every step (they translate at their constant velocities).
    """
    positions = np.asarray(starts, dtype=float).copy()
    goals_arr = np.asarray(goals, dtype=float)
    n = len(positions)
    velocities = np.zeros((n, 2))
    arrived = np.hypot(*(positions - goals_arr).T) <= goal_tolerance_m
    moving_now = [np.asarray(p, float).copy() for p in moving]
    moving_v = np.zeros((len(moving), 2)) if moving_velocities is None else moving_velocities
    trajectory, commands, obstacles = [positions.copy()], [], [moving_now]
    for k in range(steps):
        snap = snapshot(
            positions,
            goals_arr,
            velocities=velocities,
            active=~arrived,
            arrived=arrived,
            moving=moving_now,
            moving_velocities=moving_v,
            time_s=k * DT_S,
            **world,
        )
        velocities = planner.plan(snap).velocities.copy()
        positions = positions + velocities * DT_S
        moving_now = [p + v * DT_S for p, v in zip(moving_now, moving_v, strict=True)]
        arrived |= np.hypot(*(positions - goals_arr).T) <= goal_tolerance_m
        velocities[arrived] = 0.0
        trajectory.append(positions.copy())
        commands.append(velocities.copy())
        obstacles.append(moving_now)
    return np.array(trajectory), np.array(commands), arrived, obstacles


def seeded(planner: Planner, seed: int = 0) -> Planner:
    planner.reset(np.random.default_rng(seed))
    return planner


ALL_PLANNERS = [StraightToGoalPlanner, PotentialFieldPlanner, OrcaPlanner]


# ---------------------------------------------------------------------------------------------
# Shared behaviour


@pytest.mark.parametrize("make", ALL_PLANNERS)
def test_planners_follow_the_protocol_and_zero_inactive_robots(make: type) -> None:
    planner = seeded(make())
    assert isinstance(planner, Planner)
    snap = snapshot(
        [[0.0, 0.0], [2.0, 2.0], [-2.0, 1.0]],
        [[3.0, 0.0], [5.0, 5.0], [0.0, 0.0]],
        active=[True, False, True],
        arrived=[False, True, False],
        static=[box(1.0, 3.0, 2.0, 4.0)],
    )
    result = planner.plan(snap)
    assert isinstance(result, PlanResult)
    assert result.velocities.shape == (3, 2)
    assert np.all(np.isfinite(result.velocities))
    np.testing.assert_array_equal(result.velocities[1], 0.0)
    assert np.all(np.hypot(*result.velocities.T) <= 1.0 + 1e-9)
    assert np.hypot(*result.velocities[0]) > 0.5  # the active robots move
    for values in result.diagnostics.values():
        assert np.shape(values) == (3,)


@st.composite
def random_worlds(draw: st.DrawFn) -> WorldSnapshot:
    """Robots anywhere (overlapping each other and obstacles included), some inactive."""
    coordinate = st.floats(-4.0, 4.0, allow_nan=False)
    n = draw(st.integers(1, 5))
    positions = draw(st.lists(st.tuples(coordinate, coordinate), min_size=n, max_size=n))
    goals = draw(st.lists(st.tuples(coordinate, coordinate), min_size=n, max_size=n))
    active = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    boxes = [
        box(x, y, x + w, y + h)
        for x, y, w, h in draw(
            st.lists(
                st.tuples(coordinate, coordinate, st.floats(0.1, 2.0), st.floats(0.1, 2.0)),
                max_size=4,
            )
        )
    ]
    n_moving = draw(st.integers(0, len(boxes)))
    speed = st.floats(-1.0, 1.0)
    moving_v = draw(st.lists(st.tuples(speed, speed), min_size=n_moving, max_size=n_moving))
    velocities = draw(st.lists(st.tuples(speed, speed), min_size=n, max_size=n))
    return snapshot(
        positions,
        goals,
        velocities=np.array(velocities),
        active=active,
        arrived=[not a for a in active],
        static=boxes[n_moving:],
        moving=boxes[:n_moving],
        moving_velocities=np.array(moving_v).reshape(-1, 2),
        walls=[box(-6.0, -6.0, 6.0, -5.0)],
    )


@pytest.mark.parametrize("make", ALL_PLANNERS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(world=random_worlds())
def test_planner_output_is_finite_capped_and_zero_when_inactive(
    make: type, world: WorldSnapshot
) -> None:
    velocities = seeded(make()).plan(world).velocities
    assert velocities.shape == (world.n_robots, 2)
    assert np.all(np.isfinite(velocities))
    assert np.all(np.hypot(*velocities.T) <= world.max_speeds + 1e-9)
    np.testing.assert_array_equal(velocities[~world.active], 0.0)


@pytest.mark.parametrize("make", ALL_PLANNERS)
def test_planners_handle_an_empty_world(make: type) -> None:
    result = seeded(make()).plan(snapshot(np.zeros((0, 2)), np.zeros((0, 2))))
    assert result.velocities.shape == (0, 2)


# ---------------------------------------------------------------------------------------------
# Straight to goal


def test_straight_goes_at_the_goal_at_full_speed() -> None:
    result = StraightToGoalPlanner().plan(
        snapshot([[0.0, 0.0], [1.0, 1.0]], [[3.0, 4.0], [1.0, 1.0]], max_speed=2.0)
    )
    np.testing.assert_allclose(result.velocities, [[1.2, 1.6], [0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(result.diagnostics["distance_to_goal_m"], [5.0, 0.0])


def test_straight_lands_exactly_on_the_goal() -> None:
    start, goal = np.array([[0.3, -0.2]]), np.array([[1.534, 0.71]])
    distance = float(np.hypot(*(goal - start)[0]))
    steps = math.ceil(distance / (1.0 * DT_S))
    trajectory, commands, arrived, _ = rollout(
        StraightToGoalPlanner(), start, goal, steps + 3, goal_tolerance_m=1e-9
    )
    speeds = np.hypot(*commands[:, 0].T)
    np.testing.assert_allclose(speeds[: steps - 1], 1.0)  # full speed until the last period
    np.testing.assert_allclose(trajectory[steps, 0], goal[0], atol=1e-12)
    assert arrived[0]
    np.testing.assert_array_equal(commands[steps:, 0], 0.0)


def test_goal_seeking_rejects_a_bad_period() -> None:
    with pytest.raises(ValueError, match="control_dt_s"):
        goal_seeking_velocities(np.zeros((1, 2)), np.ones((1, 2)), np.ones(1), 0.0)


# ---------------------------------------------------------------------------------------------
# Potential field

# A U-shaped (concave) obstacle open towards -x, its base between the robot and the goal.
U_OBSTACLE = np.array(
    [
        [0.0, 1.2],
        [2.0, 1.2],
        [2.0, -1.2],
        [0.0, -1.2],
        [0.0, -1.5],
        [2.3, -1.5],
        [2.3, 1.5],
        [0.0, 1.5],
    ]
)


@pytest.mark.parametrize("start", [[-1.0, 0.0], [-1.0, 0.3], [0.5, -0.4]])
def test_apf_is_trapped_by_a_concave_obstacle(start: list[float]) -> None:
    goal = [[5.0, 0.0]]
    trajectory, commands, arrived, _ = rollout(
        PotentialFieldPlanner(), [start], goal, 400, static=[U_OBSTACLE]
    )
    final = trajectory[-1, 0]
    assert not arrived[0]
    assert np.hypot(*(final - goal[0])) > 3.0  # stuck inside the U, far from the goal
    assert 1.0 < final[0] < 2.0 - CIRCUMRADIUS and abs(final[1]) < 0.1
    assert np.hypot(*commands[-1, 0]) < 1e-3  # at rest: a local minimum of the potential
    assert np.all(trajectory[:, 0, 0] < 2.0 - CIRCUMRADIUS)  # never touched the base


def test_apf_reaches_the_goal_in_open_space() -> None:
    _, commands, arrived, _ = rollout(PotentialFieldPlanner(), [[-3.0, -2.0]], [[3.0, 1.0]], 200)
    assert arrived[0]
    assert np.all(np.hypot(*commands[:, 0].T) <= 1.0 + 1e-12)


def test_apf_alone_in_open_space_is_pure_attraction() -> None:
    planner = PotentialFieldPlanner(
        PotentialFieldConfig(attractive_gain_per_s=0.5, quadratic_radius_m=2.0)
    )
    far = planner.plan(snapshot([[0.0, 0.0]], [[6.0, 8.0]], max_speed=5.0))
    np.testing.assert_allclose(far.velocities, [[0.6, 0.8]])  # conic: k d* along the way
    near = planner.plan(snapshot([[0.0, 0.0]], [[0.6, 0.8]], max_speed=5.0))
    np.testing.assert_allclose(near.velocities, [[0.3, 0.4]])  # quadratic: k d
    np.testing.assert_array_equal(near.diagnostics["repulsion_mps"], [0.0])


def test_apf_repulsion_points_away_from_obstacles_and_robots() -> None:
    planner = PotentialFieldPlanner()
    # A wall 0.5 m to the right of a robot whose goal is straight up.
    wall = box(0.5, -5.0, 1.0, 5.0)
    result = planner.plan(snapshot([[0.0, 0.0]], [[0.0, 5.0]], walls=[wall]))
    assert result.velocities[0, 0] < 0.0 and result.velocities[0, 1] > 0.0
    expected = 0.05 * (1 / (0.5 - CIRCUMRADIUS) - 1.0) / (0.5 - CIRCUMRADIUS) ** 2
    np.testing.assert_allclose(result.diagnostics["repulsion_mps"], [expected])
    # Two robots side by side push each other apart; a parked one still repels.
    pair = planner.plan(
        snapshot([[0.0, 0.0], [0.6, 0.0]], [[0.0, 5.0], [0.6, 5.0]], active=[True, False])
    )
    assert pair.velocities[0, 0] < 0.0
    np.testing.assert_array_equal(pair.velocities[1], 0.0)


def test_apf_pushes_out_of_an_obstacle_it_is_inside() -> None:
    result = PotentialFieldPlanner().plan(
        snapshot([[0.9, 0.0]], [[0.9, 0.0]], static=[box(-1.0, -1.0, 1.0, 1.0)])
    )
    assert result.velocities[0, 0] > 0.9  # out through the nearest face, at full speed


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"attractive_gain_per_s": 0.0}, "attractive_gain_per_s"),
        ({"quadratic_radius_m": -1.0}, "quadratic_radius_m"),
        ({"repulsive_gain_m3_per_s": math.nan}, "repulsive_gain_m3_per_s"),
        ({"influence_distance_m": math.inf}, "influence_distance_m"),
        ({"min_clearance_m": 2.0}, "min_clearance_m"),
        ({"influence_distance_m": "1"}, "influence_distance_m"),
    ],
)
def test_apf_rejects_bad_config(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PotentialFieldConfig(**kwargs)


# ---------------------------------------------------------------------------------------------
# ORCA


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_orca_swaps_two_robots_without_overlap(seed: int) -> None:
    starts, goals = [[-3.0, 0.0], [3.0, 0.0]], [[3.0, 0.0], [-3.0, 0.0]]
    trajectory, _, arrived, _ = rollout(seeded(OrcaPlanner(), seed), starts, goals, 150)
    assert arrived.all()
    gap = np.hypot(*(trajectory[:, 0] - trajectory[:, 1]).T)
    assert gap.min() >= 2 * CIRCUMRADIUS


def test_orca_swaps_four_robots_through_the_centre_without_overlap() -> None:
    starts = [[-3.0, 0.0], [3.0, 0.0], [0.0, -3.0], [0.0, 3.0]]
    goals = [[3.0, 0.0], [-3.0, 0.0], [0.0, 3.0], [0.0, -3.0]]
    trajectory, _, arrived, _ = rollout(seeded(OrcaPlanner(), 5), starts, goals, 250)
    assert arrived.all()
    i, j = np.triu_indices(4, 1)
    gaps = np.hypot(*(trajectory[:, i] - trajectory[:, j]).transpose(2, 0, 1))
    assert gaps.min() >= 2 * CIRCUMRADIUS


def test_orca_goes_around_a_static_box_in_its_way() -> None:
    # The straight line clips the box's lower part: ORCA slides past its corner.
    obstacle = box(-0.5, 0.1, 0.5, 1.1)
    trajectory, _, arrived, _ = rollout(
        seeded(OrcaPlanner()), [[-3.0, 0.0]], [[3.0, 0.0]], 150, static=[obstacle]
    )
    assert arrived[0]
    assert box_clearance(trajectory[:, 0], obstacle).min() >= CIRCUMRADIUS
    assert trajectory[:, 0, 1].min() < -0.1  # it did deviate


def test_orca_never_enters_a_box_it_faces_squarely() -> None:
    # Aimed at the middle of a flat face ORCA stops in front of it (no global guidance) but
    # never goes in.
    obstacle = box(-0.5, -0.5, 0.5, 0.5)
    trajectory, _, arrived, _ = rollout(
        seeded(OrcaPlanner()), [[-3.0, 0.0]], [[3.0, 0.0]], 150, static=[obstacle]
    )
    assert not arrived[0]
    assert box_clearance(trajectory[:, 0], obstacle).min() >= CIRCUMRADIUS


def test_orca_respects_walls() -> None:
    walls = [box(-3.0, 1.0, 3.0, 2.0)]
    trajectory, _, _, _ = rollout(
        seeded(OrcaPlanner()), [[0.0, 0.0]], [[0.0, 5.0]], 60, walls=walls
    )
    assert box_clearance(trajectory[:, 0], walls[0]).min() >= CIRCUMRADIUS
    assert trajectory[-1, 0, 1] > 1.0 - CIRCUMRADIUS - 0.05  # came up against it


def test_orca_goes_around_a_parked_robot() -> None:
    # Robot 1 sits on robot 0's path, already arrived: it does not move and does not react.
    starts, goals = [[-3.0, 0.0], [0.0, 0.05]], [[3.0, 0.0], [0.0, 0.05]]
    trajectory, _, arrived, _ = rollout(seeded(OrcaPlanner()), starts, goals, 150)
    assert arrived.all()
    np.testing.assert_array_equal(trajectory[:, 1], trajectory[:1, 1].repeat(151, axis=0))
    gap = np.hypot(*(trajectory[:, 0] - trajectory[:, 1]).T)
    assert gap.min() >= 2 * CIRCUMRADIUS


@pytest.mark.parametrize("heading", [math.pi, 0.75 * math.pi, 0.5 * math.pi])
def test_orca_avoids_a_moving_obstacle(heading: float) -> None:
    # A 0.4 m box that would meet the robot at the origin, coming head-on or across.
    velocity = 0.8 * np.array([[math.cos(heading), math.sin(heading)]])
    centre = -velocity[0] * 3.0
    obstacle = box(centre[0] - 0.2, centre[1] - 0.2, centre[0] + 0.2, centre[1] + 0.2)
    trajectory, _, arrived, obstacles = rollout(
        seeded(OrcaPlanner()),
        [[-3.0, 0.0]],
        [[3.0, 0.0]],
        120,
        moving=[obstacle],
        moving_velocities=velocity,
    )
    assert arrived[0]
    clearance = [
        box_clearance(p[None, 0], obs[0])[0] for p, obs in zip(trajectory, obstacles, strict=True)
    ]
    assert min(clearance) >= CIRCUMRADIUS


def test_orca_is_reproducible_from_the_generator() -> None:
    snap = snapshot([[-1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]])
    first = seeded(OrcaPlanner(), 7).plan(snap).velocities
    again = seeded(OrcaPlanner(), 7).plan(snap).velocities
    other = seeded(OrcaPlanner(), 8).plan(snap).velocities
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)


def test_orca_needs_reset_unless_deterministic() -> None:
    snap = snapshot([[0.0, 0.0]], [[1.0, 0.0]])
    with pytest.raises(RuntimeError, match="reset"):
        OrcaPlanner().plan(snap)
    result = OrcaPlanner(OrcaConfig(symmetry_nudge_mps=0.0)).plan(snap)
    np.testing.assert_allclose(result.velocities, [[1.0, 0.0]], atol=1e-6)
    with pytest.raises(ValueError, match="rng"):
        OrcaPlanner().reset(np.random.RandomState(0))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"neighbour_dist_m": 0.0}, "neighbour_dist_m"),
        ({"max_neighbours": 0}, "max_neighbours"),
        ({"max_neighbours": 2.5}, "max_neighbours"),
        ({"time_horizon_s": -1.0}, "time_horizon_s"),
        ({"obstacle_time_horizon_s": math.inf}, "obstacle_time_horizon_s"),
        ({"radius_margin_m": -0.01}, "radius_margin_m"),
        ({"symmetry_nudge_mps": math.nan}, "symmetry_nudge_mps"),
    ],
)
def test_orca_rejects_bad_config(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        OrcaConfig(**kwargs)


@pytest.mark.parametrize("make", [PotentialFieldPlanner, OrcaPlanner])
def test_planners_reject_a_wrong_config_type(make: type) -> None:
    with pytest.raises(ValueError, match="config"):
        make(config={"attractive_gain_per_s": 1.0})


def test_orca_keeps_no_state_between_cycles() -> None:
    # A planner that has run a rollout plans a snapshot exactly like a fresh one.
    config = OrcaConfig(symmetry_nudge_mps=0.0)
    used = OrcaPlanner(config)
    starts = [[-3.0, 0.1], [3.0, 0.0], [0.2, -3.0], [0.0, 3.0]]
    goals = [[3.0, 0.0], [-3.0, 0.0], [0.0, 3.0], [0.0, -3.0]]
    static = [box(-0.3, 1.0, 0.3, 1.4)]
    trajectory, commands, _, _ = rollout(used, starts, goals, 40, static=static)
    snap = snapshot(trajectory[-1], goals, velocities=commands[-1], static=static)
    np.testing.assert_array_equal(
        used.plan(snap).velocities, OrcaPlanner(config).plan(snap).velocities
    )


def test_orca_planner_pickles_mid_episode() -> None:
    planner = seeded(OrcaPlanner(), 3)
    snap = snapshot(
        [[-1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]], static=[box(-0.2, 0.5, 0.2, 0.9)]
    )
    planner.plan(snap)
    copy = pickle.loads(pickle.dumps(planner))
    np.testing.assert_array_equal(copy.plan(snap).velocities, planner.plan(snap).velocities)

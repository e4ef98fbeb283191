"""The multi-robot coordinator and its batched solvers (paper §4, spec §2-4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panelnav.envs.snapshot import WorldSnapshot, rectangle_corners
from panelnav.planners.base import PlanResult
from panelnav.planners.multi import (
    PanelConfig,
    PanelMethodPlanner,
    batch_velocity_direction_error_deg,
    field_problem,
    robot_panel_sets,
    solve_fields_block,
    solve_fields_local,
    solve_fields_naive,
    wall_limited_velocities,
)
from panelnav.planners.panel import solve_field

SIZE = (0.2, 0.15)


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def make_snapshot(
    positions,
    goals,
    headings=None,
    static=(),
    active=None,
    arrived=None,
    max_speed: float = 0.1,
    dt: float = 0.1,
) -> WorldSnapshot:
    positions = np.asarray(positions, dtype=float)
    n = len(positions)
    headings = np.zeros(n) if headings is None else np.asarray(headings, dtype=float)
    sizes = np.tile(SIZE, (n, 1))
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    arrived = np.zeros(n, bool) if arrived is None else np.asarray(arrived, bool)
    return WorldSnapshot(
        time_s=0.0,
        control_dt_s=dt,
        agent_ids=tuple(f"robot_{i}" for i in range(n)),
        positions=positions,
        headings=headings,
        velocities=np.zeros((n, 2)),
        angular_velocities=np.zeros(n),
        sizes=sizes,
        goals=np.asarray(goals, dtype=float),
        max_speeds=np.full(n, max_speed),
        max_turn_rates=np.ones(n),
        active=active,
        arrived=arrived,
        robot_polygons=rectangle_corners(positions, headings, sizes),
        static_polygons=tuple(np.asarray(p, float) for p in static),
        moving_polygons=(),
        moving_velocities=np.zeros((0, 2)),
        wall_polygons=(),
        arena=(-5.0, -5.0, 5.0, 5.0),
        walled=False,
        goal_tolerance_m=0.05,
    )


def crowded_snapshot(n: int, seed: int) -> WorldSnapshot:
    """Robots close enough that their bodies overlap each other and the boxes."""
    rng = np.random.default_rng(seed)
    side = 0.5 * math.sqrt(n) + 1.0
    static = [box(-0.4, -0.4, 0.0, 0.0), box(0.6, 0.5, 1.0, 0.8)]
    return make_snapshot(
        rng.uniform(-side, side, (n, 2)),
        rng.uniform(-side, side, (n, 2)),
        headings=rng.uniform(-math.pi, math.pi, n),
        static=static,
    )


PAIR_WALLS = [box(0.3, -0.05, 4.0, 0.05), box(-4.0, -0.05, -0.3, 0.05)]


def mirror_pair_snapshot() -> WorldSnapshot:
    """Two robots mirror-symmetric about x = 0 heading for a gap in a wall."""
    return make_snapshot(
        [(0.6, 1.5), (-0.6, 1.5)],
        [(-0.6, -1.2), (0.6, -1.2)],
        headings=[-math.pi / 2, -math.pi / 2],
        static=PAIR_WALLS,
    )


# -- exact solvers agree ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "config",
    [PanelConfig.robust(), PanelConfig.paper(), PanelConfig.robust(max_panel_length_m=0.15)],
    ids=["robust", "paper", "robust-split"],
)
@pytest.mark.parametrize("seed", [0, 1])
def test_block_removal_matches_naive_per_robot_solve(config: PanelConfig, seed: int) -> None:
    snapshot = crowded_snapshot(12, seed)
    problem, _ = PanelMethodPlanner(config).build_problem(snapshot)
    sets = robot_panel_sets(problem)
    if config.union_panels:
        assert sets.exposed.count > 0  # the bordering path is exercised
    fast = solve_fields_block(problem, "per_robot")
    slow = solve_fields_naive(problem)
    scale = np.abs(slow.velocity).max()
    np.testing.assert_allclose(fast.velocity, slow.velocity, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(fast.a_max, slow.a_max, rtol=1e-10)
    np.testing.assert_allclose(
        fast.total_source_strength, slow.total_source_strength, rtol=1e-10, atol=1e-12
    )
    np.testing.assert_array_equal(fast.n_panels, slow.n_panels)
    # Hager's estimate and LAPACK's agree within the usual factor of an estimator.
    ratio = fast.condition / slow.condition
    assert np.all((ratio > 0.3) & (ratio < 3.0))


def test_block_solver_equals_single_field_for_each_robot() -> None:
    snapshot = make_snapshot(
        [(-1.0, 0.0), (1.0, 0.3)], [(2.0, 0.0), (-2.0, 0.5)], static=[box(-0.2, -0.2, 0.2, 0.2)]
    )
    problem, _ = PanelMethodPlanner(PanelConfig.paper()).build_problem(snapshot)
    batch = solve_fields_block(problem)
    for k in range(2):
        others = [b for i, b in enumerate(problem.bodies) if i != problem.robot_body[k]]
        field = solve_field(
            others, goal=problem.goals[k], position=problem.positions[k], union=False
        )
        np.testing.assert_allclose(batch.velocity[k], field.velocity(problem.positions[k])[0])
        assert batch.a_max[k] == pytest.approx(field.a_max, rel=1e-10)


def test_robot_field_boundary_is_the_union_of_the_other_bodies() -> None:
    # Robot 0's body covers part of the box; without it that part must be a panel again.
    snapshot = make_snapshot(
        [(0.1, 0.0), (2.0, 2.0)], [(3.0, 0.0), (-3.0, 0.0)], static=[box(0.2, -0.3, 1.0, 0.3)]
    )
    problem, _ = PanelMethodPlanner().build_problem(snapshot)
    sets = robot_panel_sets(problem)
    panels = sets.panels_of(0)
    box_body = 0
    on_box = panels.body_index == box_body
    perimeter = 2 * (0.8 + 0.6) + 8 * PanelMethodPlanner().inflation_radius(np.array([SIZE]))
    assert panels.lengths[on_box].sum() == pytest.approx(perimeter, rel=1e-9)


# -- the local approximation ------------------------------------------------------------------


def test_local_approximation_is_close_to_the_exact_field() -> None:
    rng = np.random.default_rng(7)
    n = 60
    positions = np.stack(np.meshgrid(np.arange(10) * 0.8, np.arange(6) * 0.8), -1).reshape(-1, 2)
    positions = positions + rng.uniform(-0.1, 0.1, positions.shape)
    # Goals in an empty region to the right, so no goal is covered by another robot.
    goals = positions[rng.permutation(n)] + [10.0, 0.0] + rng.uniform(-0.2, 0.2, positions.shape)
    snapshot = make_snapshot(
        positions, goals, headings=rng.uniform(-3, 3, n), static=[box(3.0, 1.7, 3.4, 2.1)]
    )
    planner = PanelMethodPlanner()
    problem, _ = planner.build_problem(snapshot)
    exact = solve_fields_block(problem)
    approx = solve_fields_local(problem, neighbours=8, goal_neighbours=4)
    error = batch_velocity_direction_error_deg(exact, approx)
    usable = exact.a_max > 0
    assert usable.sum() > 50
    # A dense block of robots is the hard case (strong mutual interaction): a few degrees.
    assert np.median(error[usable]) < 4.0
    assert np.quantile(error[usable], 0.9) < 10.0
    wider = solve_fields_local(problem, neighbours=30, goal_neighbours=4)
    wider_error = batch_velocity_direction_error_deg(exact, wider)
    assert np.median(wider_error[usable]) < 0.6 * np.median(error[usable])
    # Everything exact when every robot is a neighbour.
    full = solve_fields_local(problem, neighbours=n, goal_neighbours=0)
    np.testing.assert_allclose(full.velocity, exact.velocity, rtol=1e-3, atol=1e-4)


# -- the coordinator --------------------------------------------------------------------------


def test_result_shapes_and_types() -> None:
    snapshot = crowded_snapshot(7, 3)
    result = PanelMethodPlanner().plan(snapshot)
    assert isinstance(result, PlanResult)
    assert result.velocities.shape == (7, 2)
    for name in (
        "a_max",
        "omega_ratio",
        "condition",
        "held",
        "symmetry_slowed",
        "escaped_stagnation",
        "converged",
        "field_speed",
        "snapped",
        "goal_covered",
    ):
        assert result.diagnostics[name].shape == (7,)
        np.testing.assert_array_equal(getattr(result, name), result.diagnostics[name])
    for name in ("held", "symmetry_slowed", "escaped_stagnation", "converged"):
        assert result.diagnostics[name].dtype == bool
    speeds = np.hypot(*result.velocities.T)
    assert np.all(speeds <= snapshot.max_speeds + 1e-12)


def test_normalisation_fastest_robot_moves_at_v_max() -> None:
    snapshot = make_snapshot(
        [(-2.0, 0.0), (0.0, 2.0), (1.5, -1.5)],
        [(2.0, 0.5), (0.3, -2.0), (-1.0, 1.0)],
        static=[box(-0.3, -0.3, 0.3, 0.3)],
        max_speed=0.2,
    )
    result = PanelMethodPlanner(PanelConfig.paper()).plan(snapshot)
    speeds = np.hypot(*result.velocities.T)
    assert speeds.max() == pytest.approx(0.2)
    field_speed = result.field_speed
    np.testing.assert_allclose(speeds, 0.2 * field_speed / field_speed.max())
    # Directions are the field's.
    assert np.all(result.converged)


def test_inactive_robots_get_zero_velocity() -> None:
    snapshot = make_snapshot(
        [(-2.0, 0.0), (0.0, 2.0), (1.5, -1.5)],
        [(2.0, 0.5), (0.3, -2.0), (-1.0, 1.0)],
        active=[True, False, True],
        arrived=[False, True, False],
    )
    for config in (PanelConfig.robust(), PanelConfig.paper()):
        result = PanelMethodPlanner(config).plan(snapshot)
        np.testing.assert_array_equal(result.velocities[1], [0.0, 0.0])
        assert np.all(np.hypot(*result.velocities[[0, 2]].T) > 0)
    removed = make_snapshot(
        [(-2.0, 0.0), (0.0, 2.0)], [(2.0, 0.5), (0.3, -2.0)], active=[True, False]
    )
    result = PanelMethodPlanner().plan(removed)
    np.testing.assert_array_equal(result.velocities[1], [0.0, 0.0])
    assert math.isnan(result.a_max[1])


def test_symmetric_pair_gets_one_slowed_robot_in_robust_mode() -> None:
    result = PanelMethodPlanner(PanelConfig.robust()).plan(mirror_pair_snapshot())
    speed = result.field_speed
    assert abs(speed[0] - speed[1]) <= 1e-9 * speed[0]  # mirror images, up to rounding
    assert result.symmetry_slowed.tolist() == [False, True]
    np.testing.assert_array_equal(result.velocities[1], [0.0, 0.0])
    assert np.hypot(*result.velocities[0]) == pytest.approx(0.1)


def test_paper_symmetry_uses_exact_equality() -> None:
    snapshot = make_snapshot(
        [(0.6, 1.5), (-0.6, 1.5)], [(-0.6, -1.2), (0.6, -1.2)], static=PAIR_WALLS
    )
    config = PanelConfig.paper()
    result = PanelMethodPlanner(config).plan(snapshot)
    exact_tie = result.field_speed[0] == result.field_speed[1]
    assert result.symmetry_slowed[1] == exact_tie
    # A tolerance makes it fire whatever the last bits say.
    loose = PanelMethodPlanner(config.replace(symmetry_rel_tol=0.01)).plan(snapshot)
    assert loose.symmetry_slowed.tolist() == [False, True]


def test_three_way_symmetry_interpolates_linearly() -> None:
    snapshot = make_snapshot(
        [(0.0, 0.0), (10.0, 0.0), (20.0, 0.0)], [(1.0, 0.0), (11.0, 0.0), (21.0, 0.0)]
    )
    result = PanelMethodPlanner(PanelConfig.paper(symmetry_rel_tol=0.5)).plan(snapshot)
    speeds = np.hypot(*result.velocities.T)
    np.testing.assert_allclose(speeds / speeds[0], [1.0, 0.5, 0.0], atol=0.05)
    assert result.symmetry_slowed.tolist() == [False, True, True]


def test_goal_covered_robot_holds_in_robust_mode_only() -> None:
    # Robot 1 is parked on robot 0's goal.
    snapshot = make_snapshot(
        [(-2.0, 0.0), (1.0, 0.0)],
        [(1.05, 0.0), (1.0, 0.0)],
        active=[True, False],
        arrived=[False, True],
    )
    robust = PanelMethodPlanner(PanelConfig.robust()).plan(snapshot)
    assert robust.goal_covered[0] and robust.held[0]
    np.testing.assert_array_equal(robust.velocities[0], [0.0, 0.0])
    paper = PanelMethodPlanner(PanelConfig.paper()).plan(snapshot)
    assert not paper.held[0]
    assert np.hypot(*paper.velocities[0]) > 0


def test_arrival_snap_lands_on_the_goal_in_robust_mode_only() -> None:
    snapshot = make_snapshot([(0.0, 0.0), (-2.0, 1.0)], [(0.006, 0.0), (2.0, 1.0)])
    robust = PanelMethodPlanner(PanelConfig.robust()).plan(snapshot)
    assert robust.snapped.tolist() == [True, False]
    np.testing.assert_allclose(robust.velocities[0], [0.06, 0.0])
    # The snapping robot leaves u_max, so the other one moves at v_max.
    assert np.hypot(*robust.velocities[1]) == pytest.approx(0.1)
    paper = PanelMethodPlanner(PanelConfig.paper()).plan(snapshot)
    assert not paper.snapped.any()
    # Near its goal robot 0 sees |u| ~ g / (2 pi r), which freezes robot 1 (spec §3 fix 1).
    assert np.hypot(*paper.velocities[1]) < 0.001


def test_arrived_robots_count_in_u_max_only_in_paper_mode() -> None:
    snapshot = make_snapshot(
        [(0.0, 0.0), (-2.0, 1.0)],
        [(0.02, 0.0), (2.0, 1.0)],
        active=[False, True],
        arrived=[True, False],
    )
    robust = PanelMethodPlanner(PanelConfig.robust()).plan(snapshot)
    paper = PanelMethodPlanner(PanelConfig.paper()).plan(snapshot)
    assert np.hypot(*robust.velocities[1]) == pytest.approx(0.1)
    assert np.hypot(*paper.velocities[1]) < 0.01


def test_inside_escape_in_robust_mode() -> None:
    # Robot 1 starts inside robot 0's inflated body.
    snapshot = make_snapshot([(0.0, 0.0), (0.15, 0.0)], [(3.0, 0.0), (-3.0, 0.0)])
    result = PanelMethodPlanner(PanelConfig.robust()).plan(snapshot)
    assert result.diagnostics["escaped_inside"].all()
    # Each moves away from the other.
    assert result.velocities[0, 0] < 0 < result.velocities[1, 0]
    speeds = np.hypot(*result.velocities.T)
    np.testing.assert_allclose(speeds, 0.2 * 0.1)


def test_stagnation_push_points_away_from_the_obstacle() -> None:
    # Upstream of a box on its axis, the box's outflow and the uniform flow plus sink cancel
    # at a stagnation point (paper §5); find it by bisection and plan there.
    obstacle = box(-0.3, -0.3, 0.3, 0.3)
    planner = PanelMethodPlanner(PanelConfig.paper())
    radius = planner.inflation_radius(np.array([SIZE]))
    grown = box(-0.3 - radius, -0.3 - radius, 0.3 + radius, 0.3 + radius)

    def axial_speed(x: float) -> float:
        field = solve_field([grown], goal=(3.0, 0.0), position=(x, 0.0), union=False)
        return float(field.velocity([(x, 0.0)])[0, 0])

    low, high = -6.0, -0.3 - radius - 0.01
    assert axial_speed(low) > 0 > axial_speed(high)
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if axial_speed(middle) > 0 else (low, middle)
    snapshot = make_snapshot([(low, 0.0)], [(3.0, 0.0)], static=[obstacle])
    result = planner.plan(snapshot)
    assert result.field_speed[0] < 1e-3
    assert result.escaped_stagnation[0]
    assert result.velocities[0, 0] < 0  # away from the box
    assert np.hypot(*result.velocities[0]) == pytest.approx(0.2 * 0.1)


def test_moving_obstacles_are_obstacles() -> None:
    wall = box(-0.1, -1.0, 0.1, 1.0)
    moving = make_snapshot([(-2.0, 0.0)], [(2.0, 0.0)])
    moving = WorldSnapshot(
        **{**moving.__dict__, "moving_polygons": (wall,), "moving_velocities": np.zeros((1, 2))}
    )
    static = make_snapshot([(-2.0, 0.0)], [(2.0, 0.0)], static=[wall])
    planner = PanelMethodPlanner()
    reference = planner.plan(static)
    assert reference.n_panels[0] == 4
    np.testing.assert_allclose(planner.plan(moving).velocities, reference.velocities)
    assert planner.plan(make_snapshot([(-2.0, 0.0)], [(2.0, 0.0)])).n_panels[0] == 0


def _with_mover(snapshot: WorldSnapshot, polygon: np.ndarray, velocity) -> WorldSnapshot:
    return WorldSnapshot(
        **{
            **snapshot.__dict__,
            "moving_polygons": (polygon,),
            "moving_velocities": np.array([velocity], dtype=float),
        }
    )


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_robot_in_a_moving_obstacles_path_steps_across_it_at_full_speed(side: float) -> None:
    # A 0.3 m box 0.25 m to the left of the robot, driving right at 0.15 m/s: inflated by the
    # robot's circumradius, the region it sweeps in the 1 s look-ahead covers the robot.
    mover = box(-0.55, -0.15, -0.25, 0.15) + np.array([0.0, 0.05 * side])
    base = make_snapshot([(0.0, 0.0)], [(3.0, 0.0)], max_speed=0.2)
    result = PanelMethodPlanner().plan(_with_mover(base, mover, (0.15, 0.0)))
    assert result.dodged[0]
    assert not result.held[0]
    velocity = result.velocities[0]
    assert np.hypot(*velocity) == pytest.approx(0.2)
    # Across the line of travel, away from the side the obstacle's centre is on.
    assert velocity[0] == pytest.approx(0.0, abs=1e-12)
    assert np.sign(velocity[1]) == -side


def test_robots_outside_the_swept_region_and_paper_mode_do_not_dodge() -> None:
    mover = box(-0.8, -0.15, -0.5, 0.15)
    base = make_snapshot([(0.0, 0.0)], [(3.0, 0.0)], max_speed=0.2)
    # Moving away: its swept region never reaches the robot.
    away = PanelMethodPlanner().plan(_with_mover(base, mover, (-0.15, 0.0)))
    assert not away.dodged[0]
    paper = PanelMethodPlanner(PanelConfig.paper()).plan(_with_mover(base, mover, (0.15, 0.0)))
    assert not paper.dodged[0]


def test_a_robot_on_a_still_obstacles_centre_line_dodges_away_from_it() -> None:
    # A still obstacle just overlapping the robot's inflated disc: the dodge points away from
    # its centre.
    mover = box(-0.3, -0.1, -0.1, 0.1)
    base = make_snapshot([(0.0, 0.0)], [(0.0, 2.0)], max_speed=0.2)
    result = PanelMethodPlanner().plan(_with_mover(base, mover, (0.0, 0.0)))
    assert result.dodged[0]
    np.testing.assert_allclose(result.velocities[0], [0.2, 0.0], atol=1e-12)


def test_a_robot_pressed_against_a_wall_does_not_set_everyones_pace() -> None:
    # Robot 0 sits at the wall buffer with its goal beyond reach in the wall: its field (|u|
    # ~ 34 m/s near the sink) points straight into the wall. Normalised by it, robot 1 would
    # be slowed below the low-speed hold and everyone would stand still.
    base = make_snapshot([(0.0, 1.84), (0.0, -1.5)], [(0.0, 1.99), (0.0, 0.5)], max_speed=0.2)
    walled = WorldSnapshot(**{**base.__dict__, "walled": True, "arena": (-2.0, -2.0, 2.0, 2.0)})
    fixed = PanelMethodPlanner().plan(walled)
    assert not fixed.held[1]
    assert np.hypot(*fixed.velocities[1]) == pytest.approx(0.2)
    literal = PanelMethodPlanner(PanelConfig.robust(walls_limit_u_max=False)).plan(walled)
    assert literal.held[1]
    np.testing.assert_array_equal(literal.velocities[1], [0.0, 0.0])


def _blocked_gap_snapshot(extra: int) -> WorldSnapshot:
    """A wall with a 0.6 m gap; robot 0 sits in the gap (its inflated body touches both
    sides), robot 1 waits behind it for the same way through, robot 2 comes from the side far
    from the gap; ``extra`` more robots far away on the other side."""
    wall = (box(-0.1, -4.0, 0.1, -0.3), box(-0.1, 0.3, 0.1, 4.0))
    positions = [(0.0, 0.0), (-1.2, 0.05), (-1.0, 3.0)]
    goals = [(2.0, 0.0), (2.0, 0.3), (-3.0, 3.0)]
    for i in range(extra):
        positions.append((4.0 + 0.7 * (i % 4), -2.0 + 0.7 * (i // 4)))
        goals.append((4.0 + 0.7 * (i % 4), 2.0 + 0.7 * (i // 4)))
    return make_snapshot(positions, goals, static=wall)


def _bench_layout() -> WorldSnapshot:
    from panelnav.baselines.bench_planner import random_layout

    return random_layout(100, np.random.default_rng([0, 100]))


def _gap_blocked_by_a_mover() -> WorldSnapshot:
    """The blocked gap with a slow moving obstacle in the gap instead of robot 0."""
    snapshot = _blocked_gap_snapshot(14)
    positions = snapshot.positions.copy()
    positions[0] = (0.0, -3.0)
    moved = make_snapshot(positions, snapshot.goals, static=snapshot.static_polygons)
    mover = box(-0.15, -0.15, 0.15, 0.15)
    return WorldSnapshot(
        **{
            **moved.__dict__,
            "moving_polygons": (mover,),
            "moving_velocities": np.array([[0.0, 0.01]]),
        }
    )


@pytest.mark.parametrize(
    "layout", [_bench_layout, lambda: _blocked_gap_snapshot(14), _gap_blocked_by_a_mover]
)
def test_passage_fields_from_the_cycle_inverse_match_fresh_solves(
    layout, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The block solver's passage-yield test takes the fields without the blocking bodies from
    # the cycle's inverse; forcing its fallback (a fresh solve) gives the same plan.
    import panelnav.planners.multi as multi
    from panelnav.planners.field_updates import solve_fields_reduced

    used = []

    def counted(*args, **kwargs):
        batch = solve_fields_reduced(*args, **kwargs)
        used.append(batch is not None)
        return batch

    snapshot = layout()
    # Without the low-speed hold every robot is tested, however slow.
    config = PanelConfig.robust(low_speed_hold_fraction=0.0)
    monkeypatch.setattr(multi, "solve_fields_reduced", counted)
    result = PanelMethodPlanner(config).plan(snapshot)
    assert used and used[-1]
    monkeypatch.setattr(multi, "solve_fields_reduced", lambda *args, **kwargs: None)
    fresh = PanelMethodPlanner(config).plan(snapshot)
    np.testing.assert_array_equal(result.diagnostics["yielded"], fresh.diagnostics["yielded"])
    np.testing.assert_allclose(result.velocities, fresh.velocities, rtol=0, atol=1e-12)


@pytest.mark.parametrize("solver", ["block", "local"])
@pytest.mark.parametrize("extra", [0, 14])
def test_a_robot_waits_for_a_passage_another_robot_blocks(solver: str, extra: int) -> None:
    # Robot 0's inflated body closes the gap, so robot 1's field routes round the far end of
    # the wall; without robot 0 it would go through: robot 1 yields. Robot 0 (the blocker)
    # never yields; robot 2's way does not use the gap, so it does not yield.
    # Robot 1 is slow beside robot 0, whose goal is close: with the low-speed hold it would be
    # held anyway and is not tested (see the next test), so the hold is off here.
    kwargs = {"local_neighbours": 4, "local_goal_neighbours": 2} if solver == "local" else {}
    config = PanelConfig.robust(solver=solver, low_speed_hold_fraction=0.0, **kwargs)
    planner = PanelMethodPlanner(config)
    result = planner.plan(_blocked_gap_snapshot(extra))
    yielded = result.diagnostics["yielded"]
    assert yielded[1] and not yielded[0] and not yielded[2]
    assert not yielded[3:].any()
    assert np.all(result.velocities[1] == 0.0) and np.hypot(*result.velocities[0]) > 0.05
    # Without the blocker the gap is open and nobody yields.
    snapshot = _blocked_gap_snapshot(extra)
    moved = make_snapshot(
        np.concatenate([[[0.0, -3.0]], snapshot.positions[1:]]),
        snapshot.goals,
        static=snapshot.static_polygons,
    )
    assert not planner.plan(moved).diagnostics["yielded"].any()


@pytest.mark.parametrize("solver", ["block", "local"])
@pytest.mark.parametrize(
    "layout",
    [
        _bench_layout,
        lambda: _blocked_gap_snapshot(0),
        lambda: _blocked_gap_snapshot(14),
        _gap_blocked_by_a_mover,
    ],
)
def test_testing_only_robots_that_could_drive_leaves_the_plan_unchanged(
    solver: str, layout, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The passage test asks only robots fast enough to drive past the low-speed hold. Giving
    # every robot the same speed there makes it test them all; the plan must not change.
    import panelnav.planners.multi as multi

    snapshot = layout()
    config = PanelConfig.robust(solver=solver)
    lazy = PanelMethodPlanner(config).plan(snapshot)
    tested = []
    original = multi.PanelMethodPlanner._passage_yield

    def every_robot(self, snap, problem, u, candidates, drive_speed):
        tested.append(int(candidates.sum()))
        return original(self, snap, problem, u, candidates, np.ones_like(drive_speed))

    monkeypatch.setattr(multi.PanelMethodPlanner, "_passage_yield", every_robot)
    full = PanelMethodPlanner(config).plan(snapshot)
    assert tested and tested[0] > 0
    np.testing.assert_array_equal(lazy.velocities, full.velocities)
    np.testing.assert_array_equal(lazy.diagnostics["held"], full.diagnostics["held"])
    # A robot the lazy test skipped reads held, not yielded.
    assert not np.any(lazy.diagnostics["yielded"] & ~full.diagnostics["yielded"])


def crossing_end(positions, headings, driving: int) -> WorldSnapshot:
    """The end of a ``crossing`` run: every robot parked at the given pose but ``driving``."""
    from panelnav.envs.scenario_library import load_scenario

    scenario = load_scenario("crossing")
    base = make_snapshot(
        positions,
        [robot.goal for robot in scenario.robots],
        headings=headings,
        static=[np.asarray(polygon, float) for polygon in scenario.static_obstacles],
        active=[i == driving for i in range(8)],
        arrived=[i != driving for i in range(8)],
        max_speed=0.2,
    )
    return WorldSnapshot(**{**base.__dict__, "walled": True, "arena": scenario.arena.bounds})


def test_a_failed_field_with_a_clear_way_drives_straight_to_the_goal() -> None:
    # The end of a crossing run: seven robots parked on their goals at the arms' ends; robot 6
    # is still in the junction. Its goal lies 7 cm from the inflated body of robot 7, parked
    # 0.3 m beside it, and its field has a_max < 0, but the straight way up the arm is clear.
    positions = [
        (-1.7142, -0.1308),
        (-1.7183, 0.1553),
        (0.1364, -1.7162),
        (-0.1569, -1.7134),
        (1.7083, 0.1628),
        (1.7133, -0.1378),
        (0.0728, -0.2757),
        (0.1429, 1.7093),
    ]
    headings = np.array([1.0, 1.0, -0.5, -0.5, 0.0, 0.0, 0.5, 0.5]) * math.pi
    snapshot = crossing_end(positions, headings, driving=6)
    result = PanelMethodPlanner().plan(snapshot)
    assert not result.a_max[6] > 0
    assert result.straight[6] and not result.held[6]
    direction = snapshot.goals[6] - np.asarray(positions[6])
    expected = 0.2 * direction / np.hypot(*direction)
    np.testing.assert_allclose(result.velocities[6], expected, atol=1e-9)
    held = PanelMethodPlanner(PanelConfig.robust(straight_when_field_fails=False)).plan(snapshot)
    assert held.held[6] and not held.straight[6]


def test_a_goal_covered_only_by_the_inflation_is_reached_by_the_final_approach() -> None:
    # The end of a unicycle crossing run: robot 5 parked at 44° on its goal, and its inflated
    # body's corner covers robot 4's goal, 0.33 m from robot 5's centre, where robot 4 fits.
    # Goal proxies only move goals off active robots, so robot 4 held there for ever.
    positions = [
        (-1.714, -0.18),
        (-1.713, 0.151),
        (0.132, -1.708),
        (-0.168, -1.709),
        (1.251, 0.076),
        (1.716, -0.18),
        (-0.157, 1.704),
        (0.161, 1.706),
    ]
    headings = [2.33, 3.1, -1.07, -0.7, 0.29, 0.76, 1.64, 2.1]
    snapshot = crossing_end(positions, headings, driving=4)
    result = PanelMethodPlanner().plan(snapshot)
    assert result.goal_covered[4] and result.final_approach[4] and not result.held[4]
    direction = snapshot.goals[4] - np.asarray(positions[4])
    np.testing.assert_allclose(result.velocities[4], 0.2 * direction / np.hypot(*direction))
    # Off, too far for it, or without the clearance it needs: the robot holds.
    for changes in (
        {"final_approach_m": 0.0},
        {"final_approach_m": 0.4},
        {"final_approach_margin_m": 0.15},
    ):
        held = PanelMethodPlanner(PanelConfig.robust(**changes)).plan(snapshot)
        assert held.held[4] and not held.final_approach[4], changes
        assert not held.velocities[4].any()
    assert not PanelConfig.paper().final_approach_m


def test_segments_clear_of_bodies() -> None:
    from panelnav.planners.geometry import segments_clear_of_bodies

    square = box(0.0, 0.0, 1.0, 1.0)
    starts = np.array([[-1.0, 0.5], [-1.0, 1.5], [-1.0, 0.5], [-1.0, 0.5]])
    ends = np.array([[2.0, 0.5], [2.0, 1.5], [2.0, 0.5], [0.5, 0.5]])
    ignore = np.array([-1, -1, 0, -1])
    clear = segments_clear_of_bodies(starts, ends, [square], ignore)
    # Through it; beside it; through it but it is the ignored body; ending inside it.
    np.testing.assert_array_equal(clear, [False, True, True, False])
    # The one beside it passes 0.5 m from it.
    wide = segments_clear_of_bodies(starts, ends, [square], ignore, np.array([0, 0.6, 0, 0]))
    np.testing.assert_array_equal(wide, [False, False, True, False])
    assert segments_clear_of_bodies(starts[1:2], ends[1:2], [square], ignore[1:2], 0.49)[0]


def test_arena_walls_limit_the_approach_instead_of_enclosing_the_field() -> None:
    # A robot 0.2 m from the right wall whose goal lies beyond its reach along the wall.
    base = make_snapshot([(1.7, 0.0)], [(1.7, 1.5)], max_speed=0.2)
    walled = WorldSnapshot(
        **{
            **base.__dict__,
            "walled": True,
            "arena": (-2.0, -2.0, 1.9, 2.0),
            "wall_polygons": (box(1.9, -2.5, 2.4, 2.5),),
        }
    )
    planner = PanelMethodPlanner()
    free = planner.plan(base)
    limited = planner.plan(walled)
    assert limited.n_panels[0] == free.n_panels[0] == 0  # walls are not panels
    radius = 0.5 * np.hypot(*SIZE)
    gap = 1.9 - 1.7 - radius
    cfg = planner.config
    allowed = 0.2 * np.clip((gap - cfg.wall_buffer_m) / cfg.wall_taper_m, 0, 1)
    assert limited.velocities[0, 0] <= allowed + 1e-12
    assert limited.velocities[0, 1] == pytest.approx(free.velocities[0, 1])
    # Touching the buffer: no motion towards the wall at all, sliding along it is kept.
    pushed = wall_limited_velocities(
        np.array([[0.2, 0.1]]),
        np.array([[1.9 - radius - 0.01, 0.0]]),
        np.array([radius]),
        (-2.0, -2.0, 1.9, 2.0),
        np.array([0.2]),
        cfg.wall_buffer_m,
        cfg.wall_taper_m,
    )
    np.testing.assert_allclose(pushed, [[0.0, 0.1]])
    # The plan hands the same limit on, for robots that move along a heading.
    np.testing.assert_array_equal(limited.motion_limit(limited.velocities), limited.velocities)
    np.testing.assert_allclose(
        limited.motion_limit(np.array([[0.2, 0.1]])), [[allowed, 0.1]], rtol=0, atol=1e-12
    )
    # No arena, no wall limit: far from every body the motion is free.
    motion = np.array([[0.2, 0.1]])
    np.testing.assert_array_equal(free.motion_limit(motion), motion)
    assert (
        PanelMethodPlanner(PanelConfig.robust(body_approach_taper_m=0.0)).plan(base).motion_limit
        is None
    )


def _cornered(static: list[np.ndarray]) -> WorldSnapshot:
    """A robot in the bottom-left corner of a 6 m arena, its goal far up and to the right."""
    base = make_snapshot([(-2.84, -2.84)], [(1.8, 2.4)], static=static, max_speed=0.2)
    return WorldSnapshot(**{**base.__dict__, "walled": True, "arena": (-3.0, -3.0, 3.0, 3.0)})


def test_a_robot_whose_field_points_into_a_corner_slides_along_a_wall() -> None:
    # The obstacle between the robot and its goal pushes its field into the corner (walls are
    # not panels): the wall limit alone leaves it creeping into the corner for ever.
    cornered = _cornered([box(-2.3, -2.3, -1.3, -1.3)])
    literal = PanelMethodPlanner(PanelConfig.robust(wall_slide_fraction=0.0)).plan(cornered)
    assert np.all(literal.velocities[0] < 0.0)  # into the corner
    assert np.hypot(*literal.velocities[0]) < 0.01
    slid = PanelMethodPlanner().plan(cornered)
    # Up the left wall: of the two directions out of the corner, the one leading most
    # towards the goal, at full speed (the only robot sets u_max).
    np.testing.assert_allclose(slid.velocities[0], [0.0, 0.2], atol=1e-12)
    assert slid.wall_slide[0] and not slid.held[0] and not literal.wall_slide[0]
    # An obstacle against the left wall just above closes that way, and its outflow turns the
    # field along the bottom wall: the robot follows its field there, no slide needed.
    blocked = PanelMethodPlanner().plan(
        _cornered([box(-2.3, -2.3, -1.3, -1.3), box(-3.0, -2.5, -2.6, -2.1)])
    )
    assert blocked.velocities[0, 0] > 0.19 and abs(blocked.velocities[0, 1]) < 0.01
    assert not blocked.wall_slide[0]
    assert PanelConfig.paper().wall_slide_fraction == 0.0


MIRRORS = PanelConfig.robust(wall_image_range_m=0.45)
"""The planner with the arena walls as mirror lines (an option, off by default)."""


def test_with_the_walls_as_mirrors_a_corner_is_a_stagnation_point_the_slide_leaves() -> None:
    # The same corner, the field solved on the quarter-plane of the two walls' mirror lines:
    # its flow comes down the bisector into the corner and leaves along the walls, so on the
    # bisector it leads into the corner, and the slide takes the robot up the left wall ...
    planner = PanelMethodPlanner(MIRRORS)
    mirrored = planner.plan(_cornered([box(-2.3, -2.3, -1.3, -1.3)]))
    assert mirrored.wall_image_weight[0] == 1.0
    np.testing.assert_allclose(mirrored.velocities[0], [0.0, 0.2], atol=1e-12)
    assert mirrored.wall_slide[0] and not mirrored.held[0]
    # ... and with an obstacle against the left wall closing that way, the partly mirrored
    # field itself leads along the bottom wall, no slide needed.
    blocked = planner.plan(_cornered([box(-2.3, -2.3, -1.3, -1.3), box(-3.0, -2.5, -2.6, -2.1)]))
    assert 0.0 < blocked.wall_image_weight[0] < 1.0
    assert blocked.velocities[0, 0] > 0.19 and abs(blocked.velocities[0, 1]) < 0.01
    assert not blocked.wall_slide[0]
    assert PanelConfig.paper().wall_image_range_m == PanelConfig().wall_image_range_m == 0.0


def test_fields_away_from_the_walls_or_leading_away_from_them_are_not_mirrored() -> None:
    # In a walled 6 m arena: robots in the open, one by the west wall driving away from it,
    # one by the south wall whose goal lies by the same wall.
    base = make_snapshot(
        [(0.0, 0.0), (-2.8, 0.5), (1.0, -2.8), (1.5, 1.5)],
        [(1.0, 2.0), (2.0, 0.5), (2.5, -2.7), (-1.0, -1.0)],
        static=[box(-0.5, 0.8, 0.5, 1.2)],
        max_speed=0.2,
    )
    walled = WorldSnapshot(**{**base.__dict__, "walled": True, "arena": (-3.0, -3.0, 3.0, 3.0)})
    mirrored = PanelMethodPlanner(MIRRORS).plan(walled)
    free = PanelMethodPlanner().plan(walled)
    np.testing.assert_array_equal(mirrored.wall_image_weight, 0.0)
    np.testing.assert_array_equal(mirrored.velocities, free.velocities)
    # The same robot by the west wall, its field now leading into it (an obstacle east of
    # it, the goal behind the obstacle): mirrored, its way runs along the wall at nearly full
    # speed, where the free-space field, cut by the wall limit, crawls.
    blocked = WorldSnapshot(
        **{
            **walled.__dict__,
            "static_polygons": (box(-2.4, 0.0, -1.8, 1.0),),
            "goals": np.array([(1.0, 2.0), (-1.0, 1.2), (2.5, -2.7), (-1.0, -1.0)]),
        }
    )
    into = PanelMethodPlanner().plan(blocked)
    along = PanelMethodPlanner(MIRRORS).plan(blocked)
    assert into.wall_image_weight[1] == 0.0 and along.wall_image_weight[1] == 1.0
    assert into.velocities[1, 1] < 0.1 < 0.15 < along.velocities[1, 1]
    assert np.hypot(*along.velocities[1]) <= 0.2 + 1e-12


def test_approach_to_a_moving_obstacles_path_is_limited_near_it() -> None:
    from panelnav.planners.multi import approach_limited_velocities

    region = box(-1.0, -0.5, 1.0, 0.5)  # an obstacle's inflated swept region
    positions = np.array([[0.0, 0.55], [0.0, 0.6], [0.0, 1.0], [0.0, 0.0], [0.0, 0.55]])
    velocities = np.array([[0.1, -0.2], [0.0, -0.2], [0.0, -0.2], [0.0, 0.2], [0.1, 0.2]])
    out = approach_limited_velocities(velocities, positions, [region], np.full(5, 0.2), 0.15)
    # 5 cm from it: 1/3 of v_max towards it, the part along it kept; 10 cm: 2/3; beyond the
    # taper, inside it (the dodge's business) or moving away: unchanged.
    np.testing.assert_allclose(out[0], [0.1, -0.2 / 3])
    np.testing.assert_allclose(out[1], [0.0, -0.4 / 3])
    np.testing.assert_allclose(out[2:], velocities[2:])
    unlimited = approach_limited_velocities(velocities, positions, [], np.ones(5), 0.15)
    np.testing.assert_array_equal(unlimited, velocities)


def test_a_dodge_is_marked_urgent_for_the_tracker() -> None:
    from panelnav.envs.snapshot import WorldSnapshot as Snapshot

    base = make_snapshot([(0.0, 0.0)], [(0.0, 3.0)], max_speed=0.2)
    mover = box(-0.6, -0.1, -0.4, 0.1)
    snapshot = Snapshot(
        **{**base.__dict__, "moving_polygons": (mover,), "moving_velocities": np.array([[0.3, 0]])}
    )
    result = PanelMethodPlanner().plan(snapshot)
    assert result.dodged[0] and result.urgent[0]
    np.testing.assert_allclose(result.velocities[0], [0.0, 0.2])  # across its line of travel


def test_a_robot_entering_a_moving_obstacles_path_dodges_before_it_is_inside() -> None:
    from panelnav.envs.snapshot import WorldSnapshot as Snapshot

    base = make_snapshot([(0.0, 0.0)], [(3.0, 0.0)], max_speed=0.2)
    mover = box(-0.6, -0.1, -0.4, 0.1)  # heading +x at 0.3 m/s, swept region ahead of it
    planner = PanelMethodPlanner()

    def plan(y: float, velocity: tuple[float, float], mover_speed: float = 0.3):
        snapshot = Snapshot(
            **{
                **base.__dict__,
                "positions": np.array([[0.0, y]]),
                "velocities": np.array([velocity]),
                "moving_polygons": (mover if mover_speed else mover + np.array([0.5, 0.0]),),
                "moving_velocities": np.array([[mover_speed, 0.0]]),
            }
        )
        return planner.plan(snapshot)

    # The swept region, inflated by the robot's circumradius, reaches y = 0.225; 5 cm beyond
    # its edge the robot is clear while it stands still or drives along the path ...
    assert not plan(0.275, (0.0, 0.0)).dodged[0]
    assert not plan(0.275, (0.2, 0.0)).dodged[0]
    # ... and dodges (up, away from the path) when it is already moving into it.
    entering = plan(0.275, (0.0, -0.2))
    assert entering.dodged[0]
    np.testing.assert_allclose(entering.velocities[0], [0.0, 0.2])
    # An obstacle standing still (there, above the robot's x) is a body of the field like any
    # other: no dodge at its edge.
    assert not plan(0.275, (0.0, -0.2), mover_speed=0.0).dodged[0]


def test_goal_on_an_active_robot_is_moved_out_for_the_cycle() -> None:
    # Robot 0's goal is robot 1's start (a swap): holding would deadlock both.
    snapshot = make_snapshot([(-1.0, 0.0), (1.0, 0.0)], [(1.0, 0.0), (-1.0, 0.0)])
    robust = PanelMethodPlanner().plan(snapshot)
    assert robust.diagnostics["goal_proxied"].all()
    assert robust.converged.all() and not robust.diagnostics["goal_covered"].any()
    assert np.hypot(*robust.velocities[0]) == pytest.approx(0.1)  # the symmetry step picks one
    paper_like = PanelMethodPlanner(PanelConfig.robust(goal_proxy_margin_m=0.0)).plan(snapshot)
    assert paper_like.diagnostics["goal_covered"].all() and paper_like.held.all()


# -- configuration and input checking ---------------------------------------------------------


def test_paper_and_robust_factories() -> None:
    paper = PanelConfig.paper()
    assert paper == PanelConfig(mode="paper")
    assert paper.inflation == "half_largest_dimension"
    assert paper.robot_obstacle == "doubled"
    assert not paper.union_panels and paper.symmetry_rel_tol == 0.0
    assert paper.arrival_radius_m == 0.0 and paper.low_speed_hold_fraction == 0.0
    robust = PanelConfig.robust()
    assert robust == PanelConfig()
    assert robust.union_panels and robust.inflation == "circumradius"
    assert robust.arrival_radius_m == pytest.approx(0.01)
    # A fix can be switched on in paper mode.
    assert PanelConfig.paper(union_panels=True).union_panels


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"mode": "fast"}, "mode"),
        ({"ratio": -1.0}, "ratio"),
        ({"inflation": "radius"}, "inflation"),
        ({"solver": "gpu"}, "solver"),
        ({"merge_gap_m": -0.1}, "merge_gap_m"),
        ({"low_speed_hold_fraction": 1.5}, "low_speed_hold_fraction"),
        ({"max_panel_length_m": 0.0}, "max_panel_length_m"),
        ({"local_neighbours": 2.5}, "local_neighbours"),
        ({"union_panels": "yes"}, "union_panels"),
    ],
)
def test_config_validation(kwargs, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PanelConfig(**kwargs)
    with pytest.raises(TypeError):
        PanelConfig(not_a_field=1)  # type: ignore[call-arg]


def test_bad_snapshot_raises_naming_the_field() -> None:
    snapshot = make_snapshot([(0.0, 0.0)], [(1.0, 0.0)])
    bad = WorldSnapshot(**{**snapshot.__dict__, "positions": np.array([[np.nan, 0.0]])})
    with pytest.raises(ValueError, match="positions"):
        PanelMethodPlanner().plan(bad)
    wrong = WorldSnapshot(**{**snapshot.__dict__, "goals": np.zeros((2, 2))})
    with pytest.raises(ValueError, match="goals"):
        PanelMethodPlanner().plan(wrong)
    text = WorldSnapshot(**{**snapshot.__dict__, "max_speeds": ["fast"]})
    with pytest.raises(ValueError, match=r"snapshot.max_speeds must be numeric"):
        PanelMethodPlanner().plan(text)
    period = WorldSnapshot(**{**snapshot.__dict__, "control_dt_s": "0.1 s"})
    with pytest.raises(ValueError, match=r"snapshot.control_dt_s must be a positive"):
        PanelMethodPlanner().plan(period)
    with pytest.raises(ValueError, match=r"snapshot has no field 'positions'"):
        PanelMethodPlanner().plan(object())


def test_reset_takes_a_generator_and_planning_is_deterministic() -> None:
    planner = PanelMethodPlanner()
    with pytest.raises(ValueError, match="rng"):
        planner.reset(42)  # type: ignore[arg-type]
    planner.reset(np.random.default_rng(1))
    snapshot = crowded_snapshot(6, 4)
    first = planner.plan(snapshot).velocities
    np.testing.assert_array_equal(PanelMethodPlanner().plan(snapshot).velocities, first)


def test_solvers_selected_by_config_agree() -> None:
    snapshot = crowded_snapshot(6, 5)
    block = PanelMethodPlanner(PanelConfig(solver="block")).plan(snapshot)
    naive = PanelMethodPlanner(PanelConfig(solver="naive")).plan(snapshot)
    np.testing.assert_allclose(block.velocities, naive.velocities, atol=1e-12)


def test_field_problem_without_robots_or_panels() -> None:
    problem = field_problem([], np.zeros(0, int), np.array([-1]), np.zeros((1, 2)), np.ones((1, 2)))
    batch = solve_fields_block(problem)
    assert batch.n_panels[0] == 0 and batch.converged(30.0)[0]
    np.testing.assert_allclose(batch.velocity, solve_fields_naive(problem).velocity)


# -- paper scenarios, holonomic robots following the plan exactly (slow) ----------------------


def holonomic_rollout(config, starts, goals, static, moving=None, steps=2600, tol=0.05):
    """Integrate planned velocities (dt 0.1 s); moving = (start, velocity) of a 0.2 m box."""
    positions = np.array(starts, dtype=float)
    goals = np.array(goals, dtype=float)
    n = len(positions)
    arrived = np.zeros(n, dtype=bool)
    headings = np.arctan2(*(goals - positions)[:, ::-1].T)
    planner = PanelMethodPlanner(config)
    planner.reset(np.random.default_rng(0))
    arrival = np.full(n, np.nan)
    closest = np.inf
    box_centre = None if moving is None else np.array(moving[0], dtype=float)
    for step in range(steps):
        snapshot = make_snapshot(
            positions, goals, headings=headings, static=static, active=~arrived, arrived=arrived
        )
        if box_centre is not None:
            obstacle = box(*(box_centre - 0.1), *(box_centre + 0.1))
            snapshot = WorldSnapshot(
                **{
                    **snapshot.__dict__,
                    "moving_polygons": (obstacle,),
                    "moving_velocities": np.array([moving[1]]),
                }
            )
            box_centre = box_centre + 0.1 * np.asarray(moving[1])
        velocities = planner.plan(snapshot).velocities
        turning = np.hypot(*velocities.T) > 1e-9
        headings[turning] = np.arctan2(velocities[turning, 1], velocities[turning, 0])
        positions = positions + 0.1 * velocities
        gaps = np.linalg.norm(positions[:, None] - positions[None], axis=2) + 9 * np.eye(n)
        closest = min(closest, float(gaps.min()))
        reached = ~arrived & (np.hypot(*(goals - positions).T) <= tol)
        arrival[reached] = 0.1 * (step + 1)
        arrived |= reached
        if arrived.all():
            break
    return arrival, closest


@pytest.mark.slow
def test_paper_example_2_robust_mode_reaches_every_goal_without_contact() -> None:
    arrival, closest = holonomic_rollout(
        PanelConfig.robust(),
        [(0, 1.5), (0.5, -1), (0.5, 0.5), (1, 1), (1, -0.5)],
        [(5, -1), (5, 1), (5, 0), (6, -0.5), (6, 0.5)],
        [box(2, 0.5, 2.6, 1.1), box(3.3, -1.1, 3.9, -0.5)],
        moving=((5.0, -1.5), (-0.045, 0.030)),
        steps=3000,  # the scenario's 300 s time limit
    )
    assert np.all(np.isfinite(arrival)), arrival
    assert closest > 0.25  # two circumradii: the bodies never touched


@pytest.mark.slow
def test_paper_example_1_robust_mode_passes_the_gap() -> None:
    arrival, closest = holonomic_rollout(
        PanelConfig.robust(),
        [(0.6, 1.5), (-0.6, 1.5), (0.0, 1.5)],
        [(-0.6, -1.2), (0.6, -1.5), (0.0, -1.2)],
        PAIR_WALLS,
        steps=1500,
    )
    assert np.all(np.isfinite(arrival)), arrival
    assert closest > 0.25


@pytest.mark.parametrize("solver", ["block", "naive", "local"])
@pytest.mark.parametrize("mode", ["robust", "paper"])
def test_no_active_robot_plans_zero_velocities(mode: str, solver: str) -> None:
    """Every robot removed (inactive, not arrived) or no robot at all: nothing to solve, zero
    velocities, no error."""
    import dataclasses

    from panelnav.baselines.bench_planner import random_layout

    config = getattr(PanelConfig, mode)(solver=solver)
    planner = PanelMethodPlanner(config)
    snapshot = random_layout(5, np.random.default_rng(1))
    removed = dataclasses.replace(snapshot, active=np.zeros(5, dtype=bool))
    result = planner.plan(removed)
    np.testing.assert_array_equal(result.velocities, np.zeros((5, 2)))
    assert not result.diagnostics["held"].any()
    none = slice(0, 0)
    per_robot = (
        "positions", "goals", "sizes", "max_speeds", "active", "arrived", "robot_polygons",
        "headings", "velocities", "angular_velocities", "max_turn_rates",
    )  # fmt: skip
    empty = dataclasses.replace(
        snapshot, agent_ids=(), **{name: getattr(snapshot, name)[none] for name in per_robot}
    )
    assert planner.plan(empty).velocities.shape == (0, 2)
    # One robot left among the removed ones moves, the others stay still.
    active = np.zeros(5, dtype=bool)
    active[2] = True
    velocities = planner.plan(dataclasses.replace(snapshot, active=active)).velocities
    assert np.hypot(*velocities[2]) > 0 and not velocities[~active].any()


def test_a_planner_sees_static_obstacles_change_between_cycles() -> None:
    # The validated static obstacles are kept from cycle to cycle; a changed obstacle (a new
    # array, or the same array written in place) must be seen at once, walls included.
    obstacle = box(-0.3, -0.5, 0.3, 0.5)
    first = make_snapshot([[-1.5, 0.05]], [[1.5, 0.0]], static=[obstacle])
    planner = PanelMethodPlanner(PanelConfig.robust())
    before = planner.plan(first).velocities
    moved = make_snapshot([[-1.5, 0.05]], [[1.5, 0.0]], static=[box(-0.3, 0.2, 0.3, 1.2)])
    walled = WorldSnapshot(**{**moved.__dict__, "walled": True})
    for snapshot in (moved, walled, first):
        fresh = PanelMethodPlanner(PanelConfig.robust()).plan(snapshot).velocities
        np.testing.assert_array_equal(planner.plan(snapshot).velocities, fresh)
    in_place = first.static_polygons[0]
    in_place[:, 1] += 0.7
    fresh = PanelMethodPlanner(PanelConfig.robust()).plan(first).velocities
    np.testing.assert_array_equal(planner.plan(first).velocities, fresh)
    assert not np.allclose(fresh, before)


def test_approach_to_still_bodies_is_limited_so_that_no_step_crosses_into_one() -> None:
    from panelnav.planners.multi import body_approach_limited_velocities

    wall = box(-1.0, -1.0, 1.0, 0.0)  # an inflated body, top face y = 0
    positions = np.array([[0.0, 0.02], [0.0, 0.04], [0.0, 0.2], [0.0, -0.5], [0.3, 0.01]])
    velocities = np.array([[0.1, -0.2], [0.0, -0.2], [0.0, -0.2], [0.0, 0.2], [0.0, 0.1]])
    v_max = np.full(5, 0.2)
    out = body_approach_limited_velocities(velocities, positions, [wall], v_max, 0.05, 0.1)
    # 2 cm from it: 0.2 * 0.02 / 0.05 towards it, the part along it kept; 4 cm: 0.16; beyond
    # the taper, inside it (the escape's business) or moving away: unchanged.
    np.testing.assert_allclose(out[0], [0.1, -0.08])
    np.testing.assert_allclose(out[1], [0.0, -0.16])
    np.testing.assert_allclose(out[2:], velocities[2:])
    # A fast robot (v_max dt above the taper) closes at most the gap in one step.
    fast = body_approach_limited_velocities(
        np.array([[0.0, -1.0]]), np.array([[0.0, 0.03]]), [wall], np.ones(1), 0.05, 0.1
    )
    np.testing.assert_allclose(fast, [[0.0, -0.3]])
    # Stepping a robot that drives into the face: the gap shrinks but stays open.
    point = np.array([[0.0, 0.049]])
    for _ in range(200):
        step = body_approach_limited_velocities(
            np.array([[0.05, -0.3]]), point, [wall], np.full(1, 0.3), 0.05, 0.1
        )
        point = point + 0.1 * step
    assert 0.0 < point[0, 1] < 1e-6


def test_approach_limits_of_several_bodies_hold_together() -> None:
    from panelnav.planners.geometry import near_region_gaps
    from panelnav.planners.multi import body_approach_limited_velocities

    # A wedge of two bodies: removing the excess towards one leads towards the other.
    rng = np.random.default_rng(3)
    bodies = [box(-1.0, -1.0, 1.0, 0.0), np.array([[0.2, 0.0], [1.0, 0.0], [1.0, 0.8]])]
    positions = np.column_stack([rng.uniform(0.2, 0.9, 400), rng.uniform(0.001, 0.04, 400)])
    velocities = rng.normal(0.0, 0.3, (400, 2))
    v_max = np.full(400, 0.3)
    out = body_approach_limited_velocities(velocities, positions, bodies, v_max, 0.05, 0.1)
    point, _, gap, away = near_region_gaps(positions, bodies, 0.05)
    outside = gap > 0
    towards = -np.einsum("ij,ij->i", out[point], away)
    allowed = v_max[point] * gap / 0.05
    assert np.all(towards[outside] <= allowed[outside] * (1 + 1e-9) + 1e-15)
    assert np.sum(np.any(out != velocities, axis=1)) > 50  # the limits did act
    # Robots never speed up.
    assert np.all(np.hypot(*out.T) <= np.hypot(*velocities.T) + 1e-12)


def test_robust_plans_respect_the_approach_limit_next_to_obstacles() -> None:
    # Robots placed just outside the boxes' inflated bodies (where the flow between control
    # points of a long panel can lead into the body): every robot that follows its field
    # keeps to the limit, and those it slowed are marked; paper mode does not limit.
    from panelnav.baselines.bench_planner import random_layout
    from panelnav.planners.geometry import inflate_polygons, near_region_gaps

    limited = 0
    for seed in range(60):
        rng = np.random.default_rng(seed)
        base = random_layout(12, rng)
        bodies = inflate_polygons(list(base.static_polygons), 0.5 * math.hypot(*SIZE))
        positions = base.positions.copy()
        for i in range(6):
            body = bodies[rng.integers(len(bodies))]
            k = rng.integers(len(body))
            edge = body[(k + 1) % len(body)] - body[k]
            outward = np.array([edge[1], -edge[0]]) / np.hypot(*edge)
            positions[i] = body[k] + rng.uniform() * edge + rng.uniform(0.002, 0.05) * outward
        snapshot = make_snapshot(positions, base.goals, base.headings, base.static_polygons)
        snapshot = WorldSnapshot(**{**snapshot.__dict__, "max_speeds": np.full(12, 0.3)})
        plan = PanelMethodPlanner(PanelConfig.robust()).plan(snapshot)
        d = plan.diagnostics
        following = ~(d["held"] | d["snapped"] | d["escaped_inside"] | d["escaped_stagnation"])
        following &= ~(d["dodged"] | d["straight"] | d["final_approach"])
        rows = np.flatnonzero(following)
        point, _, gap, away = near_region_gaps(positions[rows], bodies, 0.05)
        towards = -np.einsum("ij,ij->i", plan.velocities[rows[point]], away)
        assert np.all(towards <= 0.3 * gap / 0.05 * (1 + 1e-9) + 1e-15)
        assert not np.any(d["body_limited"] & ~following)
        limited += int(d["body_limited"].sum())
        paper = PanelMethodPlanner(PanelConfig.paper()).plan(snapshot)
        assert not np.any(paper.diagnostics["body_limited"])
    assert limited > 0


def test_a_motion_along_a_heading_is_scaled_to_the_body_limit() -> None:
    # A unicycle cannot turn its motion aside: its motion towards a still body is slowed as a
    # whole, by the largest factor that meets the limit, and the plan hands that limit on.
    from panelnav.planners.multi import body_approach_limited_velocities

    wall = box(-1.0, -1.0, 1.0, 0.0)
    motion = np.array([[0.2, -0.2]])
    scaled = body_approach_limited_velocities(
        motion, np.array([[0.0, 0.02]]), [wall], np.full(1, 0.2), 0.05, 0.1, keep_direction=True
    )
    np.testing.assert_allclose(scaled, [[0.08, -0.08]])
    # In a plan: a robot following its field 2 cm above the box's inflated body; the plan's
    # motion limit slows a motion straight down onto the box the same way.
    radius = 0.5 * np.hypot(*SIZE)
    snapshot = make_snapshot([(0.5, radius + 0.02)], [(-1.5, 0.3)], static=[wall], max_speed=0.2)
    plan = PanelMethodPlanner().plan(snapshot)
    assert not (plan.held[0] or plan.escaped_inside[0] or plan.snapped[0])
    limited = plan.motion_limit(np.array([[0.0, -0.2]]))
    np.testing.assert_allclose(limited, [[0.0, -0.2 * 0.02 / 0.05]], rtol=1e-9)
    assert plan.velocities[0, 1] >= -0.2 * 0.02 / 0.05 - 1e-12

"""The approximate batched solver for very many robots (spec §4), checked against the exact one."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from panelnav.baselines.bench_planner import goal_against_body, random_layout, usable_fields
from panelnav.envs.snapshot import WorldSnapshot, rectangle_corners
from panelnav.planners import far_field, local_fields
from panelnav.planners.field_solvers import solve_fields_block
from panelnav.planners.fields import (
    FieldBatch,
    FieldProblem,
    batch_velocity_direction_error_deg,
    field_problem,
)
from panelnav.planners.geometry import polygon_pair_distances
from panelnav.planners.local_fields import solve_fields_local
from panelnav.planners.multi import PanelConfig, PanelMethodPlanner

SIZE = (0.2, 0.15)


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def snapshot_of(
    positions: np.ndarray,
    goals: np.ndarray,
    headings: np.ndarray,
    static: tuple[np.ndarray, ...] = (),
    moving: tuple[np.ndarray, ...] = (),
) -> WorldSnapshot:
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    n = len(positions)
    sizes = np.tile(SIZE, (n, 1))
    return WorldSnapshot(
        time_s=0.0,
        control_dt_s=0.1,
        agent_ids=tuple(f"robot_{i}" for i in range(n)),
        positions=positions,
        headings=np.asarray(headings, dtype=float),
        velocities=np.zeros((n, 2)),
        angular_velocities=np.zeros(n),
        sizes=sizes,
        goals=np.asarray(goals, dtype=float).reshape(-1, 2),
        max_speeds=np.full(n, 0.1),
        max_turn_rates=np.ones(n),
        active=np.ones(n, dtype=bool),
        arrived=np.zeros(n, dtype=bool),
        robot_polygons=rectangle_corners(positions, np.asarray(headings, float), sizes),
        static_polygons=tuple(static),
        moving_polygons=tuple(moving),
        moving_velocities=np.tile([0.05, 0.0], (len(moving), 1)),
        wall_polygons=(),
        arena=(-20.0, -20.0, 20.0, 20.0),
        walled=False,
        goal_tolerance_m=0.05,
    )


def problem_of(snapshot: WorldSnapshot, config: PanelConfig | None = None) -> FieldProblem:
    planner = PanelMethodPlanner(PanelConfig.robust() if config is None else config)
    return planner.build_problem(snapshot)[0]


def assert_same_fields(approx: FieldBatch, exact: FieldBatch, rtol: float = 1e-4) -> None:
    """Equal up to the single-precision matrices of the approximation."""
    scale = np.abs(exact.velocity).max()
    np.testing.assert_allclose(approx.velocity, exact.velocity, rtol=0, atol=rtol * scale)
    finite = np.isfinite(exact.a_max)
    np.testing.assert_allclose(approx.a_max[finite], exact.a_max[finite], rtol=rtol)
    np.testing.assert_allclose(
        approx.total_source_strength, exact.total_source_strength, rtol=rtol, atol=rtol
    )
    np.testing.assert_array_equal(approx.n_panels, exact.n_panels)


def everything_exact(problem: FieldProblem) -> FieldBatch:
    """The approximation with every other robot kept exactly (no far field, no goal bodies)."""
    return solve_fields_local(problem, neighbours=problem.n_fields + 1, goal_neighbours=0)


def crowded(n: int, seed: int, **kwargs: object) -> WorldSnapshot:
    """Robots close enough that their bodies overlap each other and the boxes."""
    rng = np.random.default_rng(seed)
    side = 0.5 * math.sqrt(n) + 1.0
    static = (box(-0.4, -0.4, 0.0, 0.0), box(0.6, 0.5, 1.0, 0.8))
    return snapshot_of(
        rng.uniform(-side, side, (n, 2)),
        rng.uniform(-side, side, (n, 2)),
        rng.uniform(-math.pi, math.pi, n),
        static=static,
        **kwargs,
    )


# -- agreement with the exact solver ----------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_direction_error_on_benchmark_layouts(seed: int) -> None:
    problem = problem_of(random_layout(150, np.random.default_rng(seed)))
    exact = solve_fields_block(problem)
    approx = solve_fields_local(problem, neighbours=8, goal_neighbours=4)
    followed = usable_fields(problem, exact.a_max)
    assert followed.sum() > 60
    error = batch_velocity_direction_error_deg(exact, approx)[followed]
    # Measured: median 0.6-0.9°, max 3-8° on these layouts.
    assert np.median(error) < 1.5
    assert np.quantile(error, 0.9) < 4.0
    assert error.max() < 15.0
    # The budget is global: a_max tracks the exact one (measured: median 2 %, p90 5 %) and
    # the convergence condition holds for every followed field.
    relative = np.abs(approx.a_max[followed] / exact.a_max[followed] - 1.0)
    assert np.median(relative) < 0.04
    assert np.quantile(relative, 0.9) < 0.1
    np.testing.assert_allclose(approx.a, problem.ratio * approx.a_max)
    omega = approx.total_source_strength[followed]
    assert np.all((-omega > 0) & (-omega < problem.goal_strength))


def test_more_neighbours_are_more_accurate() -> None:
    problem = problem_of(random_layout(120, np.random.default_rng(5)))
    exact = solve_fields_block(problem)
    followed = usable_fields(problem, exact.a_max)
    medians = []
    for neighbours in (4, 8, 24):
        approx = solve_fields_local(problem, neighbours=neighbours, goal_neighbours=4)
        medians.append(np.median(batch_velocity_direction_error_deg(exact, approx)[followed]))
    assert medians[0] > medians[1] > medians[2]


@pytest.mark.parametrize(
    "config",
    [PanelConfig.robust(), PanelConfig.paper(), PanelConfig.robust(max_panel_length_m=0.15)],
    ids=["robust", "paper", "robust-split"],
)
def test_exact_when_every_robot_is_a_neighbour(config: PanelConfig) -> None:
    # Crowded robots overlap each other and the boxes: covered pieces, exposed pieces and
    # obstacle panels hidden by robot bodies all occur.
    problem = problem_of(crowded(14, 3), config)
    if config.union_panels:
        assert len(problem.pieces.cover_piece) > 0
    assert_same_fields(everything_exact(problem), solve_fields_block(problem))


def test_exact_with_a_moving_obstacle() -> None:
    rng = np.random.default_rng(4)
    positions = rng.uniform(-2.0, 2.0, (9, 2))
    moving = (box(-0.2, -0.1, 0.3, 0.2),)
    problem = problem_of(snapshot_of(positions, -positions, rng.uniform(-3, 3, 9), moving=moving))
    assert (problem.body_robot < 0).sum() == 1
    assert_same_fields(everything_exact(problem), solve_fields_block(problem))


def test_exact_without_obstacles() -> None:
    rng = np.random.default_rng(6)
    positions = rng.uniform(-2.0, 2.0, (8, 2))
    problem = problem_of(snapshot_of(positions, positions[::-1] + 0.3, rng.uniform(-3, 3, 8)))
    assert (problem.body_robot < 0).sum() == 0
    assert_same_fields(everything_exact(problem), solve_fields_block(problem))


def test_far_field_of_one_distant_robot_is_close_to_exact() -> None:
    # Robot 0's only neighbour is 6 m away: with no neighbours kept it is pure far field.
    snapshot = snapshot_of(
        [(0.0, 0.0), (6.0, 0.5)], [(-3.0, 1.0), (9.0, 0.0)], [0.3, -0.7], static=()
    )
    problem = problem_of(snapshot)
    exact = solve_fields_block(problem)
    approx = solve_fields_local(problem, neighbours=0, goal_neighbours=0)
    # Source + dipole of the isolated body, 6 m away: measured 5e-4 of |u|.
    scale = np.abs(exact.velocity).max()
    np.testing.assert_allclose(approx.velocity, exact.velocity, rtol=0, atol=1e-3 * scale)
    np.testing.assert_allclose(approx.a_max, exact.a_max, rtol=1e-3)


def _anchored_world(last_y: float = -1.0) -> WorldSnapshot:
    """Robot 0 in the open; robot 1 overlaps the box, robot 2 overlaps robot 1, robot 3
    touches the box and robot 4 stands just clear of it (at ``last_y``)."""
    positions = np.array([(0.0, 0.0), (1.75, 0.05), (1.75, 0.4), (2.35, -0.4), (1.75, last_y)])
    goals = np.array([(4.0, 0.3), (-2.0, 1.0), (-1.0, 3.0), (3.0, -3.0), (0.0, -3.0)])
    return snapshot_of(positions, goals, np.zeros(5), static=(box(1.5, -0.6, 2.0, -0.2),))


def _obstacle_gaps(problem: FieldProblem) -> np.ndarray:
    obstacle = int(np.flatnonzero(problem.body_robot < 0)[0])
    pairs = [(obstacle, b) for b in problem.robot_body]
    return polygon_pair_distances(list(problem.bodies), pairs)


def test_bodies_touching_an_obstacle_are_anchored_to_it() -> None:
    problem = problem_of(_anchored_world())
    gaps = _obstacle_gaps(problem)  # between the inflated bodies (0.45 x 0.40 m robots)
    assert gaps[1] == gaps[3] == 0.0 and gaps[2] > 0.2 and 0.05 < gaps[4] < 0.1
    setup = local_fields.local_setup(problem)
    np.testing.assert_array_equal(
        setup.anchored[problem.robot_body], [False, True, True, True, True]
    )
    np.testing.assert_array_equal(setup.loose[problem.robot_body], [True] + 4 * [False])
    assert not setup.anchored[problem.body_robot < 0].any()
    # 0.175 m clear: more than ANCHOR_GAP (0.2) times the body's 0.6 m diagonal.
    apart = problem_of(_anchored_world(last_y=-1.1))
    assert 0.15 < _obstacle_gaps(apart)[4] < 0.2
    assert not local_fields.local_setup(apart).anchored[apart.robot_body[4]]


def test_anchored_bodies_are_exact_in_every_field() -> None:
    # One robot kept exactly per field: robot 0's field has no loose robot to keep, and the
    # others keep robot 0; the robots stuck to the box are in every field's obstacle block
    # (each anchored robot's own field with the box's panels it covered exposed again), so
    # every field is the exact one.
    problem = problem_of(_anchored_world())
    near, _ = local_fields.exact_sets(problem, 1, 0, local_fields.local_setup(problem))
    np.testing.assert_array_equal(near[:, 0], [-1] + 4 * [problem.robot_body[0]])
    approx = solve_fields_local(problem, neighbours=1, goal_neighbours=0)
    assert_same_fields(approx, solve_fields_block(problem))
    # Dropping an anchored body leaves the exact sets (loose bodies only) as they were, so
    # they may be passed in.
    setup = local_fields.local_setup(problem)
    rows = np.array([0, 2, 3, 4])
    subset = dataclasses.replace(
        problem,
        robot_body=problem.robot_body[rows],
        positions=problem.positions[rows],
        goals=problem.goals[rows],
    )
    dropped = problem.robot_body[[1]]
    near, goal = local_fields.exact_sets(problem, 1, 0, setup)
    given = solve_fields_local(
        subset, 1, 0, dropped=dropped, setup=setup, exact=(near[rows], goal[rows])
    )
    afresh = solve_fields_local(subset, 1, 0, dropped=dropped, setup=setup)
    assert given.velocity.tobytes() == afresh.velocity.tobytes()


def test_low_rank_block_inverses_equal_masked_inverses() -> None:
    # Fields whose block panels differ from the shared ones (panels removed, others added)
    # get the shared inverse plus a low-rank correction: the same as inverting their block.
    rng = np.random.default_rng(0)
    m = 40
    matrix = 0.5 * np.eye(m) + rng.normal(scale=0.05, size=(m, m))
    base = rng.random(m) < 0.8
    inverse = local_fields._masked_inverse(matrix, base)
    masks = [base.copy()]
    for removed, added in ((3, 2), (0, 4), (5, 0), (1, 1)):
        mask = base.copy()
        mask[rng.choice(np.flatnonzero(base), removed, replace=False)] = False
        mask[rng.choice(np.flatnonzero(~base), added, replace=False)] = True
        masks.append(mask)
    u, c, v = local_fields._low_rank_inverses(matrix, inverse, base, np.array(masks))
    np.testing.assert_allclose(
        inverse[None] + u @ c @ v, local_fields._masked_inverse(matrix, np.array(masks)), atol=1e-12
    )


def test_within_reach_of_the_exact_sets() -> None:
    # One near body per field: robot 0's field has no loose robot to keep, so every other body
    # is exact there (all anchored) and it reaches everything; the others keep robot 0,
    # 1.8-2.4 m away, so robot 3's body (0.4-1.4 m from robots 1, 2 and 4) is within their
    # reach.
    problem = problem_of(_anchored_world())
    setup = local_fields.local_setup(problem)
    exact = local_fields.exact_sets(problem, 1, 0, setup)
    reach = local_fields.within_reach(problem, setup, exact, problem.robot_body[[3]])
    assert reach.all()
    # With nothing kept exactly, a field with loose bodies around reaches nothing.
    none = local_fields.exact_sets(problem, 0, 0, setup)
    reach = local_fields.within_reach(problem, setup, none, problem.robot_body[[3]])
    np.testing.assert_array_equal(reach, [True, False, False, False, False])
    # In a crowd only the fields near the body reach it.
    crowd = problem_of(random_layout(120, np.random.default_rng(2)))
    setup = local_fields.local_setup(crowd)
    exact = local_fields.exact_sets(crowd, 4, 2, setup)
    body = int(np.flatnonzero(setup.loose)[0])
    reach = local_fields.within_reach(crowd, setup, exact, np.array([body]))
    centre = setup.response.centres[body]
    closest = np.minimum(
        np.hypot(*(crowd.positions - centre).T), np.hypot(*(crowd.goals - centre).T)
    )
    assert 0 < reach.sum() < 30
    assert closest[reach].max() < 2.0 < np.quantile(closest[~reach], 0.05)


def test_goals_against_a_body_are_told_apart() -> None:
    # Robot 0's goal 3.5 cm, then 7.5 cm and 0.8 m from robot 1's inflated body (its edge at
    # x = 0.225 m): only the first makes the bodies' net response to the free flow, Lᵀ K W,
    # outweigh the goal sink.
    flags = []
    for x in (0.26, 0.3, 1.0):
        snapshot = snapshot_of([(-3.0, 0.0), (0.0, 0.0)], [(x, 0.0), (3.0, 2.0)], [0.0, 0.0])
        problem = problem_of(snapshot)
        flags.append(goal_against_body(problem, solve_fields_block(problem)).tolist())
    assert flags == [[True, False], [False, False], [False, False]]


# -- degenerate inputs and invariances --------------------------------------------------------


def test_no_robots() -> None:
    problem = field_problem(
        [box(0.0, 0.0, 1.0, 1.0)],
        body_robot=np.array([-1]),
        robot_body=np.zeros(0, dtype=int),
        positions=np.zeros((0, 2)),
        goals=np.zeros((0, 2)),
    )
    batch = solve_fields_local(problem)
    assert batch.velocity.shape == (0, 2)
    assert batch.a_max.shape == batch.n_panels.shape == (0,)


def test_one_robot_among_obstacles_is_exact() -> None:
    snapshot = snapshot_of(
        [(0.0, 0.0)], [(4.0, 1.0)], [0.2], static=(box(1.5, -0.3, 2.0, 0.4), box(-1, 1, 0, 2))
    )
    problem = problem_of(snapshot)
    assert_same_fields(solve_fields_local(problem), solve_fields_block(problem))


def test_robots_without_bodies_and_without_obstacles() -> None:
    problem = field_problem(
        [],
        body_robot=np.zeros(0, dtype=int),
        robot_body=np.array([-1, -1]),
        positions=np.array([[0.0, 0.0], [1.0, 1.0]]),
        goals=np.array([[3.0, 0.0], [1.0, -2.0]]),
    )
    batch = solve_fields_local(problem)
    exact = solve_fields_block(problem)
    np.testing.assert_allclose(batch.velocity, exact.velocity)
    assert np.all(np.isinf(batch.a_max)) and np.all(batch.n_panels == 0)


def test_invariant_to_robot_order() -> None:
    rng = np.random.default_rng(8)
    snapshot = random_layout(80, rng)
    order = rng.permutation(80)
    permuted = snapshot_of(
        snapshot.positions[order],
        snapshot.goals[order],
        snapshot.headings[order],
        static=snapshot.static_polygons,
    )
    base = snapshot_of(
        snapshot.positions, snapshot.goals, snapshot.headings, static=snapshot.static_polygons
    )
    first = solve_fields_local(problem_of(base))
    second = solve_fields_local(problem_of(permuted))
    scale = np.abs(first.velocity).max()
    np.testing.assert_allclose(second.velocity, first.velocity[order], rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(second.a_max, first.a_max[order], rtol=1e-5)
    np.testing.assert_array_equal(second.n_panels, first.n_panels[order])


# -- the pieces -------------------------------------------------------------------------------


def test_isolated_responses_are_shared_by_rotated_copies() -> None:
    rng = np.random.default_rng(9)
    base = box(-0.2, -0.1, 0.2, 0.1)
    bodies = []
    for angle, shift in zip(rng.uniform(-3, 3, 5), rng.uniform(-5, 5, (5, 2)), strict=True):
        rotation = np.array(
            [[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]]
        )
        bodies.append(base @ rotation.T + shift)
    bodies.append(np.array([[0.0, 0.0], [1.0, 0.0], [0.2, 0.7]]))  # another shape
    shared, shapes = local_fields._isolated_responses(tuple(bodies), None)
    assert len(np.unique(shapes.shape)) == 2
    for i, body in enumerate(bodies):
        alone, _ = local_fields._isolated_responses((body + 0.0,), None)
        for name in ("centres", "kappa", "mu", "dipole_w", "dipole_l"):
            np.testing.assert_allclose(
                getattr(shared, name)[i], getattr(alone, name)[0], rtol=1e-9, atol=1e-12
            )
        starts, _, mask = shapes.panels(np.array([i]))
        np.testing.assert_allclose(starts[0][mask[0]], body, atol=1e-12)


def test_far_field_cells_match_pair_sums() -> None:
    rng = np.random.default_rng(10)
    problem = problem_of(random_layout(300, rng))
    setup = local_fields.local_setup(problem)
    bodies = setup.far_bodies
    near, goal = local_fields.exact_sets(problem, 8, 4, setup)
    robot_index = np.full(len(problem.bodies), -1)
    robot_index[setup.loose] = np.arange(len(bodies.centres))
    excluded = np.concatenate([near, goal, problem.robot_body[:, None]], axis=1)
    excluded = np.where(excluded >= 0, robot_index[np.maximum(excluded, 0)], -1)
    cells = far_field._far_field(problem, bodies, excluded)
    # Reference: every far body pair by pair, the sink's stream at each body.
    n, count = problem.n_fields, len(bodies.centres)
    weight = np.ones((n, count))
    rows = np.broadcast_to(np.arange(n)[:, None], excluded.shape)
    weight[rows[excluded >= 0], excluded[excluded >= 0]] = 0.0
    targets = far_field._Targets(
        problem.positions[:, 0] + 1j * problem.positions[:, 1],
        problem.goals[:, 0] + 1j * problem.goals[:, 1],
        problem.uniform_speed * np.exp(1j * problem.alphas),
        -problem.goal_strength / (2 * math.pi),
    )
    index = np.broadcast_to(np.arange(count), (n, count))
    w0, _, w1, _, _, sink_w0, _ = far_field._pair_sums(bodies, index, weight, weight, targets)
    # The sink's part alone is what the sums without the goal-free parts give.
    alone = far_field._pair_sums(bodies, index, None, weight, targets)
    np.testing.assert_allclose(sink_w0, alone[0], rtol=1e-5, atol=1e-6 * np.abs(sink_w0).max())
    assert np.median(np.abs(cells.sink_w0 - sink_w0)) < 0.1 * np.median(np.abs(sink_w0))
    # The a-independent part: far cells take the sink's stream at the cell centre (measured:
    # median error 5 % of the median, max 5 % of the largest); the push part is a plain
    # multipole sum (measured: below 1 %).
    assert np.median(np.abs(cells.w0 - w0)) < 0.1 * np.median(np.abs(w0))
    assert np.max(np.abs(cells.w0 - w0)) < 0.1 * np.max(np.abs(w0))
    assert np.max(np.abs(cells.w1 - w1)) < 0.02 * np.max(np.abs(w1))
    np.testing.assert_allclose(cells.lkl, weight @ bodies.kappa, rtol=1e-9)


def test_a_stronger_goal_sink_scales_the_sink_parts_of_the_far_field() -> None:
    # with_goal_sink(extra) is the far field of a goal sink of g + extra for the far bodies:
    # the sink's parts are linear in its strength, the rest does not see it.
    problem = problem_of(random_layout(120, np.random.default_rng(3)))
    setup = local_fields.local_setup(problem)
    near, goal = local_fields.exact_sets(problem, 7, 4, setup)
    robot_index = np.full(len(problem.bodies), -1)
    robot_index[setup.loose] = np.arange(len(setup.far_bodies.centres))
    excluded = np.concatenate([near, goal, problem.robot_body[:, None]], axis=1)
    excluded = np.where(excluded >= 0, robot_index[np.maximum(excluded, 0)], -1)
    base = far_field._far_field(problem, setup.far_bodies, excluded)
    extra = 45.0
    stronger = far_field._far_field(
        dataclasses.replace(problem, goal_strength=problem.goal_strength + extra),
        setup.far_bodies,
        excluded,
    )
    scaled = base.with_goal_sink(np.full(problem.n_fields, extra), problem.goal_strength)
    for name in ("w0", "dw0", "sink_w0", "sink_dw0", "lkw", "w1", "dw1", "lkl"):
        expected = getattr(stronger, name)
        atol = 1e-5 * max(np.abs(expected).max(), 1e-12)
        np.testing.assert_allclose(getattr(scaled, name), expected, rtol=1e-5, atol=atol)
    assert np.abs(scaled.sink_w0 - base.sink_w0).max() > 0.5 * np.abs(base.sink_w0).max()


def test_far_bodies_see_the_net_sink_of_the_goal_bodies() -> None:
    # A goal against another robot's body gives that body strengths of several times g (its
    # panels nearest the sink see the sink's singular stream); for the far bodies it is a second
    # sink at the goal. Benchmark layouts with such fields (seed 0, layouts 4, 6 and 10 of
    # bench_planner's error set); measured: max direction error 9.2° when the far bodies saw
    # only g, 3.4° with the goal bodies' net strength added.
    errors = []
    for layout in (4, 6, 10):
        problem = problem_of(random_layout(200, np.random.default_rng([0, 200, layout])))
        exact = solve_fields_block(problem)
        against = usable_fields(problem, exact.a_max) & goal_against_body(problem, exact)
        assert against.any()
        approx = solve_fields_local(problem, 7, 4)
        errors.append(batch_velocity_direction_error_deg(exact, approx)[against])
    assert np.concatenate(errors).max() < 5.0


# -- dropping bodies and reusing the setup ----------------------------------------------------


def _apart(n: int, seed: int) -> WorldSnapshot:
    """Robots on a jittered grid, far enough apart that no two bodies overlap, and one box."""
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(n))
    cells = np.array([(i % side, i // side) for i in range(n)], dtype=float)
    positions = 0.7 * cells + rng.uniform(-0.1, 0.1, (n, 2))
    goals = positions[rng.permutation(n)] + rng.uniform(-0.2, 0.2, (n, 2))
    centre = 0.7 * (side - 1) / 2
    return snapshot_of(
        positions,
        goals,
        rng.uniform(-math.pi, math.pi, n),
        static=(box(centre + 0.3, centre + 0.3, centre + 0.5, centre + 0.45),),
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dropped_bodies_are_absent_from_every_field(seed: int) -> None:
    # With every other robot exact the approximation is the exact field; dropping bodies that
    # touch nothing then gives the exact field of the world without them.
    snapshot = _apart(16, seed)
    problem = problem_of(snapshot)
    # Three robot bodies that touch no other body (so the union pieces are the same as in
    # the world without them).
    count = len(problem.bodies)
    pairs = np.array([(i, j) for i in range(count) for j in range(count) if i != j])
    touching = pairs[polygon_pair_distances(list(problem.bodies), pairs) <= 0.0, 0]
    free = np.setdiff1d(np.flatnonzero(problem.body_robot >= 0), touching)
    dropped = free[[1, len(free) // 2, -1]]
    kept = np.setdiff1d(np.arange(len(problem.bodies)), dropped)
    solved = np.flatnonzero(~np.isin(problem.robot_body, dropped))
    remap = np.full(len(problem.bodies), -1)
    remap[kept] = np.arange(len(kept))
    without = field_problem(
        [problem.bodies[b] for b in kept],
        problem.body_robot[kept],
        remap[problem.robot_body[solved]],
        problem.positions[solved],
        problem.goals[solved],
        problem.uniform_speed,
        problem.goal_strength,
        problem.ratio,
        max_panel_length=problem.max_panel_length,
        assume_normalised=True,
    )
    subset = dataclasses.replace(
        problem,
        robot_body=problem.robot_body[solved],
        positions=problem.positions[solved],
        goals=problem.goals[solved],
    )
    approx = solve_fields_local(
        subset, neighbours=problem.n_fields + 1, goal_neighbours=0, dropped=dropped
    )
    assert_same_fields(approx, solve_fields_block(without))
    # And the approximation proper leaves them out of the near sets, the far field and the
    # push stream alike: as if solving the smaller world with the same settings, up to the
    # far-field cells (laid out for all the bodies; measured: median 0.02, max 0.6 degrees).
    approx = solve_fields_local(subset, neighbours=4, goal_neighbours=2, dropped=dropped)
    reference = solve_fields_local(without, neighbours=4, goal_neighbours=2)
    error = batch_velocity_direction_error_deg(reference, approx)
    assert np.median(error) < 0.1 and error.max() < 1.0
    np.testing.assert_allclose(approx.a_max, reference.a_max, rtol=2e-3)
    np.testing.assert_array_equal(approx.n_panels, reference.n_panels)


def test_a_setup_is_reused_only_for_its_own_bodies() -> None:
    problem = problem_of(random_layout(60, np.random.default_rng(3)))
    setup = local_fields.local_setup(problem)
    fresh = solve_fields_local(problem, 8, 4)
    reused = solve_fields_local(problem, 8, 4, setup=setup)
    assert fresh.velocity.tobytes() == reused.velocity.tobytes()
    assert fresh.a_max.tobytes() == reused.a_max.tobytes()
    exact = local_fields.exact_sets(problem, 8, 4, setup)
    given = solve_fields_local(problem, 8, 4, setup=setup, exact=exact)
    assert fresh.velocity.tobytes() == given.velocity.tobytes()
    other = problem_of(random_layout(60, np.random.default_rng(4)))
    with pytest.raises(ValueError, match="setup"):
        solve_fields_local(other, 8, 4, setup=setup)
    with pytest.raises(ValueError, match="setup"):
        local_fields.exact_sets(other, 8, 4, setup)
    with pytest.raises(ValueError, match="exact"):
        solve_fields_local(problem, 8, 4, exact=(exact[0][:5], exact[1][:5]))
    loose = int(np.flatnonzero(setup.loose)[0])
    with pytest.raises(ValueError, match="exact"):
        solve_fields_local(problem, 8, 4, exact=exact, dropped=np.array([loose]))


@pytest.mark.parametrize("dropped", [[-1], [10**6], [0]])
def test_dropping_anything_but_a_robot_body_is_an_error(dropped: list[int]) -> None:
    problem = problem_of(crowded(6, 0))
    assert problem.body_robot[0] < 0  # body 0 is a box
    with pytest.raises(ValueError, match="dropped"):
        solve_fields_local(problem, dropped=np.array(dropped))

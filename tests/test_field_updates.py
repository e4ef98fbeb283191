"""Fields with a few bodies left out, from the cycle's inverse, against fresh solves."""

from __future__ import annotations

import numpy as np
import pytest

from panelnav.planners.field_solvers import solve_fields_block, solve_fields_block_cycle
from panelnav.planners.field_updates import solve_fields_reduced
from panelnav.planners.fields import field_problem, robot_panel_sets
from panelnav.planners.geometry import polygon_pair_distances


def _box(centre: np.ndarray, half: float, angle: float = 0.0) -> np.ndarray:
    corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    c, s = np.cos(angle), np.sin(angle)
    return centre + corners @ np.array([[c, s], [-s, c]])


def _crowded_problem(seed: int):
    """Robots dropped at random among three obstacles: bodies overlap robots and obstacles."""
    rng = np.random.default_rng(seed)
    obstacles = [_box(rng.uniform(0.5, 2.5, 2), 0.4, rng.uniform(0, 1)) for _ in range(3)]
    n = 14
    positions = rng.uniform(0.0, 3.0, (n, 2))
    robots = [_box(p, 0.12, rng.uniform(0, 1)) for p in positions]
    bodies = obstacles + robots
    goals = []
    while len(goals) < n:
        goal = rng.uniform(-0.5, 3.5, 2)
        probe = [_box(goal, 1e-3)]
        pairs = np.column_stack([np.zeros(len(bodies), int), np.arange(len(bodies)) + 1])
        if np.all(polygon_pair_distances(probe + bodies, pairs) > 0.05):
            goals.append(goal)
    body_robot = np.r_[np.full(3, -1), np.arange(n)]
    robot_body = 3 + np.arange(n)
    robot_body[0] = -1  # one robot without a body in the fields
    return field_problem(bodies, body_robot, robot_body, positions, np.array(goals)), rng


def _without(problem, dropped: np.ndarray):
    """The problem without the bodies ``dropped``, and the fields it keeps."""
    keep = np.setdiff1d(np.arange(len(problem.bodies)), dropped)
    remap = np.full(len(problem.bodies), -1)
    remap[keep] = np.arange(len(keep))
    fields = np.flatnonzero(~np.isin(problem.robot_body, dropped))
    own = problem.robot_body[fields]
    reduced = field_problem(
        [problem.bodies[b] for b in keep],
        problem.body_robot[keep],
        np.where(own >= 0, remap[np.maximum(own, 0)], -1),
        problem.positions[fields],
        problem.goals[fields],
    )
    return reduced, fields


def _changed_panels(before, after) -> tuple[int, int]:
    """(base panels gained, exposed panels) of ``after`` against ``before``."""
    keys = {tuple(row) for row in np.c_[before.base.starts, before.base.ends]}
    gained = sum(tuple(row) not in keys for row in np.c_[after.base.starts, after.base.ends])
    return gained, after.exposed.count


def test_reduced_fields_equal_fresh_solves() -> None:
    gained_total = exposed_total = 0
    for seed in range(12):
        problem, rng = _crowded_problem(seed)
        _, _, cycle = solve_fields_block_cycle(problem)
        assert cycle is not None
        robot_bodies = np.flatnonzero(problem.body_robot >= 0)
        dropped = rng.choice(robot_bodies, size=2, replace=False)
        reduced, fields = _without(problem, dropped)
        batch = solve_fields_reduced(cycle, reduced, fields)
        assert batch is not None
        fresh = solve_fields_block(reduced)
        scale = np.abs(fresh.velocity).max()
        assert np.abs(batch.velocity - fresh.velocity).max() < 1e-10 * scale
        np.testing.assert_allclose(batch.a_max, fresh.a_max, rtol=1e-10)
        np.testing.assert_allclose(
            batch.total_source_strength, fresh.total_source_strength, rtol=1e-9, atol=1e-11
        )
        np.testing.assert_array_equal(batch.n_panels, fresh.n_panels)
        gained, exposed = _changed_panels(cycle.sets, robot_panel_sets(reduced))
        gained_total += gained
        exposed_total += exposed
    # The layouts exercise both the bordering of uncovered pieces and per-field exposures.
    assert gained_total > 0 and exposed_total > 0


def test_reduced_fields_leave_the_cycle_unchanged() -> None:
    problem, _ = _crowded_problem(3)
    _, _, cycle = solve_fields_block_cycle(problem)
    products = cycle.w_products.copy()
    reduced, fields = _without(problem, np.array([5]))
    solve_fields_reduced(cycle, reduced, fields)
    np.testing.assert_array_equal(cycle.w_products, products)


def test_large_changes_are_left_to_a_fresh_solve() -> None:
    problem, _ = _crowded_problem(4)
    _, _, cycle = solve_fields_block_cycle(problem)
    reduced, fields = _without(problem, np.flatnonzero(problem.body_robot >= 0)[:7])
    assert solve_fields_reduced(cycle, reduced, fields) is None


def test_fields_must_match_the_problem() -> None:
    problem, _ = _crowded_problem(5)
    _, _, cycle = solve_fields_block_cycle(problem)
    reduced, fields = _without(problem, np.array([6]))
    with pytest.raises(ValueError, match="fields"):
        solve_fields_reduced(cycle, reduced, fields[:-1])
    with pytest.raises(ValueError, match="indices"):
        solve_fields_reduced(cycle, reduced, fields + 100)
    with pytest.raises(ValueError, match="positions and goals"):
        solve_fields_reduced(cycle, reduced, fields[::-1])

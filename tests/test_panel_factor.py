"""The all-panel factor: partitioned inverse, and updates that remove and add panels."""

from __future__ import annotations

import numpy as np
import pytest

from panelnav.planners.field_solvers import solve_fields_block, solve_fields_block_factored
from panelnav.planners.fields import field_problem, robot_panel_sets
from panelnav.planners.geometry import concatenate_panels, panel_arrays
from panelnav.planners.panel_factor import (
    RECURSION_MIN_SIZE,
    explicit_inverse,
    factorise,
    panel_factor,
)


def _boxes(centres: np.ndarray, half: float = 0.1) -> list[np.ndarray]:
    corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    return [c + corners for c in centres]


def _problem(n_robots: int, seed: int):
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(2 * n_robots + 3))) + 1
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
    cells = rng.permutation(len(grid))[: 2 * n_robots + 3]
    positions = grid[cells[:n_robots]] + 0.5
    goals = grid[cells[n_robots : 2 * n_robots]] + 0.5
    obstacles = _boxes(grid[cells[2 * n_robots :]] + 0.5, half=0.3)
    bodies = obstacles + _boxes(positions)
    body_robot = np.r_[np.full(len(obstacles), -1), np.arange(n_robots)]
    robot_body = len(obstacles) + np.arange(n_robots)
    return field_problem(bodies, body_robot, robot_body, positions, goals)


def _without(problem, dropped: np.ndarray):
    """The same fields with some bodies removed from every field (their robots not solved)."""
    keep = np.setdiff1d(np.arange(len(problem.bodies)), dropped)
    remap = np.full(len(problem.bodies), -1)
    remap[keep] = np.arange(len(keep))
    asked = np.flatnonzero(~np.isin(problem.robot_body, dropped))
    return field_problem(
        [problem.bodies[b] for b in keep],
        problem.body_robot[keep],
        remap[problem.robot_body[asked]],
        problem.positions[asked],
        problem.goals[asked],
    )


def test_partitioned_inverse_matches_lapack() -> None:
    rng = np.random.default_rng(0)
    size = 2 * RECURSION_MIN_SIZE + 7
    matrix = np.eye(size) + 0.3 * rng.standard_normal((size, size)) / np.sqrt(size)
    inverse = explicit_inverse(matrix)
    assert inverse is not None
    assert np.abs(matrix @ inverse - np.eye(size)).max() < 1e-12


def test_partitioned_inverse_falls_back_when_a_leading_block_is_singular() -> None:
    half = RECURSION_MIN_SIZE
    zero, eye = np.zeros((half, half)), np.eye(half)
    matrix = np.block([[zero, eye], [eye, zero]])  # leading block singular, whole one not
    inverse = explicit_inverse(matrix)
    assert inverse is not None
    np.testing.assert_allclose(inverse, matrix, atol=1e-15)
    assert explicit_inverse(np.zeros((3, 3))) is None
    assert explicit_inverse(np.full((3, 3), np.nan)) is None


def test_unchanged_panels_reuse_the_factor() -> None:
    problem = _problem(12, seed=1)
    base = robot_panel_sets(problem).base
    prior = factorise(base)
    assert panel_factor(base, prior) is prior


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_update_equals_a_fresh_factorisation(seed: int) -> None:
    problem = _problem(60, seed)
    first = robot_panel_sets(problem).base
    prior = factorise(first)
    robot_bodies = np.flatnonzero(problem.body_robot >= 0)
    reduced = _without(problem, robot_bodies[[3, 17, 40]])
    second = robot_panel_sets(reduced).base
    # Add two panels that are not in the first set as well.
    extra = panel_arrays(
        np.array([[-3.0, -3.0], [-3.0, -2.0]]),
        np.array([[-2.0, -3.0], [-3.0, -3.0]]),
        np.zeros(2, dtype=int),
    )
    second = concatenate_panels([second, extra])
    updated = panel_factor(second, prior)
    fresh = factorise(second)
    assert updated.updated
    np.testing.assert_allclose(updated.matrix, fresh.matrix, rtol=0, atol=1e-14)
    scale = np.abs(fresh.inverse).max()
    assert np.abs(updated.inverse - fresh.inverse).max() < 1e-12 * scale


def test_large_changes_refactorise() -> None:
    problem = _problem(12, seed=3)
    prior = factorise(robot_panel_sets(problem).base)
    robot_bodies = np.flatnonzero(problem.body_robot >= 0)
    reduced = _without(problem, robot_bodies[:6])
    assert not panel_factor(robot_panel_sets(reduced).base, prior).updated


def test_fields_solved_with_a_prior_equal_fresh_ones() -> None:
    problem = _problem(60, seed=4)
    _, prior = solve_fields_block_factored(problem)
    robot_bodies = np.flatnonzero(problem.body_robot >= 0)
    reduced = _without(problem, robot_bodies[[0, 5]])
    fresh = solve_fields_block(reduced)
    batch, factor = solve_fields_block_factored(reduced, prior=prior)
    assert factor is not None and factor.updated
    scale = np.abs(fresh.velocity).max()
    assert np.abs(batch.velocity - fresh.velocity).max() < 1e-11 * scale
    np.testing.assert_allclose(batch.a_max, fresh.a_max, rtol=1e-11)
    np.testing.assert_allclose(
        batch.total_source_strength, fresh.total_source_strength, rtol=1e-10, atol=1e-12
    )


def test_panel_keys_are_matched_by_their_exact_end_points() -> None:
    from panelnav.planners.panel_factor import match_keys

    rng = np.random.default_rng(5)
    known = rng.uniform(-1, 1, (50, 4))
    query = np.concatenate([known[[7, 0, 49]], known[[3]] + 1e-15, rng.uniform(-1, 1, (2, 4))])
    np.testing.assert_array_equal(match_keys(known, query), [7, 0, 49, -1, -1, -1])
    assert match_keys(known[:0], query).tolist() == [-1] * 6
    assert len(match_keys(known, query[:0])) == 0

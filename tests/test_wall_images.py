"""Arena walls as mirror lines: the mirrored field's mathematics and when the planner uses it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panelnav.planners.geometry import panel_arrays
from panelnav.planners.panel import influence_matrix, solve_strengths
from panelnav.planners.wall_images import (
    PROBE_DEPTH_M,
    blended_velocity,
    clip_panels,
    mirrored_field,
    probe_point,
    wall_mirrors,
)

U, G = 1.0, 30.0
ARENA = (-3.0, -3.0, 3.0, 3.0)
LINE_X, LINE_Y = -2.875, -2.875  # the west and south walls' mirror lines for r = 0.125


def polygon_panels(polygon: np.ndarray):
    return panel_arrays(polygon, np.roll(polygon, -1, axis=0))


@st.composite
def near_wall_layouts(draw: st.DrawFn):
    """A random convex polygon by the south-west corner (possibly across a mirror line), a
    robot between it and the walls, and a goal far off."""
    k = draw(st.integers(3, 7))
    gaps = np.array(draw(st.lists(st.floats(0.3, 1.0), min_size=k, max_size=k)))
    angles = np.cumsum(gaps / gaps.sum() * 2 * math.pi) + draw(st.floats(0, 2 * math.pi))
    radius = draw(st.floats(0.2, 0.6))
    centre = np.array([draw(st.floats(-2.9, -1.5)), draw(st.floats(-2.9, -1.5))])
    polygon = centre + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    goal = np.array([draw(st.floats(0.0, 2.5)), draw(st.floats(0.0, 2.5))])
    axes = draw(st.sampled_from([(0,), (1,), (0, 1)]))
    return polygon, goal, axes


def _field(polygon, goal, axes, ratio=0.99):
    lines, inside = np.array([LINE_X, LINE_Y]), np.array([1.0, 1.0])
    alpha = math.atan2(goal[1] + 2.5, goal[0] + 2.5)
    return mirrored_field(polygon_panels(polygon), goal, alpha, U, G, ratio, axes, lines, inside)


@settings(max_examples=40, deadline=None)
@given(layout=near_wall_layouts(), ratio=st.floats(0.3, 0.99))
def test_the_mirror_lines_are_streamlines_and_the_panels_keep_their_condition(
    layout, ratio: float
) -> None:
    polygon, goal, axes = layout
    field = _field(polygon, goal, axes, ratio)
    lines = (LINE_X, LINE_Y)
    # No flow across a mirror line anywhere along it (nor into the corner).
    along = np.linspace(-2.87, 2.9, 301)
    for axis in axes:
        points = np.zeros((len(along), 2))
        points[:, axis], points[:, 1 - axis] = lines[axis], along
        velocity = field.velocity(points)
        scale = max(1.0, float(np.abs(velocity).max()))
        np.testing.assert_allclose(velocity[:, axis], 0.0, atol=1e-9 * scale)
    # Every real panel lies on the arena side; the boundary condition u·n = a L holds there.
    panels = field.panels
    for axis in axes:
        assert np.all(panels.starts[:, axis] >= lines[axis] - 1e-12)
        assert np.all(panels.ends[:, axis] >= lines[axis] - 1e-12)
    if panels.count == 0:
        return
    velocity = field.velocity(panels.midpoints + 1e-10 * panels.normals)
    normal_velocity = np.einsum("ij,ij->i", velocity, panels.normals)
    scale = max(1.0, float(np.abs(field.strengths).max()))
    np.testing.assert_allclose(normal_velocity, field.a * panels.lengths, atol=1e-7 * scale)
    # The convergence complement holds per copy.
    assert field.converged
    assert field.a_max > 0 and 0 < -field.total_source_strength < G
    assert field.total_source_strength == pytest.approx(
        float(field.strengths @ panels.lengths), rel=1e-12
    )


@settings(max_examples=15, deadline=None)
@given(layout=near_wall_layouts())
def test_the_reduced_system_equals_the_full_system_of_every_copy(layout) -> None:
    polygon, goal, axes = layout
    field = _field(polygon, goal, axes)
    if field.panels.count == 0:
        return
    # All copies as one panel set: 2 or 4 sinks of g, every copy's own strengths unknown.
    starts = np.concatenate([s for s, _ in field.copies])
    ends = np.concatenate([e for _, e in field.copies])
    everything = panel_arrays(starts, ends)
    normal_free = np.einsum(
        "ij,ij->i", field.free_velocity(everything.midpoints), everything.normals
    )
    copies = len(field.copies)
    full = solve_strengths(
        influence_matrix(everything), normal_free, everything.lengths, copies * G, 0.99
    )
    m = field.panels.count
    np.testing.assert_allclose(
        full.strengths, np.tile(field.strengths, copies), rtol=1e-8, atol=1e-9
    )
    assert full.a_max == pytest.approx(field.a_max, rel=1e-9)
    assert len(field.goals) == copies == 2 ** len(axes)
    assert m * copies == everything.count


def test_the_goal_sink_takes_the_whole_flux_of_the_half_plane() -> None:
    # No bodies: a sink and its image by one wall. The flux into the real goal is g; the
    # stream keeps only its component along the wall.
    empty = panel_arrays(np.zeros((0, 2)), np.zeros((0, 2)))
    goal = np.array([-2.0, 1.0])
    field = mirrored_field(
        empty, goal, 0.3, U, G, 0.99, (0,), np.array([LINE_X, np.nan]), np.array([1.0, 0.0])
    )
    np.testing.assert_allclose(field.stream, [0.0, math.sin(0.3)])
    theta = (np.arange(4000) + 0.5) * 2 * math.pi / 4000
    normal = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    velocity = field.velocity(goal + 0.1 * normal)
    flux = float(np.einsum("ij,ij->i", velocity, normal).sum() * 2 * math.pi * 0.1 / 4000)
    assert flux == pytest.approx(-G, rel=1e-9)


def test_panels_are_cut_at_the_mirror_lines() -> None:
    square = np.array([[-3.1, -1.0], [-2.5, -1.0], [-2.5, -0.4], [-3.1, -0.4]])
    cut = clip_panels(
        polygon_panels(square), (0,), np.array([LINE_X, np.nan]), np.array([1.0, 0.0])
    )
    # The face beyond the line goes, the two faces across it keep their inside parts.
    assert cut.count == 3
    assert cut.lengths.sum() == pytest.approx(0.6 + 2 * (2.875 - 2.5))
    assert np.all(np.minimum(cut.starts[:, 0], cut.ends[:, 0]) >= LINE_X - 1e-12)


def test_which_walls_are_mirrored_and_how_much() -> None:
    radius = np.array([0.125])

    def mirrors(position, goal, velocity=None):
        v = None if velocity is None else np.array([velocity], dtype=float)
        return wall_mirrors(np.array([position]), np.array([goal]), radius, ARENA, 0.15, 0.45, v)

    # By the west wall: its line r inside, weight 1, the south wall's line 3 m off, whose
    # images count only within 2 m (fully within 1 m).
    m = mirrors((-2.8, 0.0), (2.0, 0.0))
    assert m.weights[0] == 1.0 and m.primary[0] == 0 and m.corner[0] == 0.0
    np.testing.assert_allclose(m.lines[0], [-2.875, -2.875])
    np.testing.assert_array_equal(m.inside[0], [1.0, 1.0])
    assert mirrors((-2.8, -1.375), (2.0, 0.0)).corner[0] == pytest.approx(0.5)
    assert mirrors((-2.8, -2.0), (2.0, 0.0)).corner[0] == 1.0
    # Half way through the ramp: 0.3 m from the line.
    assert mirrors((-2.575, 0.0), (2.0, 0.0)).weights[0] == pytest.approx(0.5)
    # A goal by the same wall: not mirrored; by the other one: mirrored for the near one.
    assert mirrors((-2.8, 0.0), (-2.7, 2.0)).weights[0] == 0.0
    m = mirrors((-2.8, -2.8), (2.0, -2.7))
    assert m.weights[0] == 1.0 and m.primary[0] == 0 and m.corner[0] == 1.0
    # The field decides: into the west wall, full; along it or away from it, none.
    assert mirrors((-2.8, 0.0), (2.0, 0.0), (-1.0, 0.0)).weights[0] == 1.0
    assert mirrors((-2.8, 0.0), (2.0, 0.0), (-1.0, 1.0)).weights[0] == 1.0  # 45° in
    assert mirrors((-2.8, 0.0), (2.0, 0.0), (0.0, 1.0)).weights[0] == 0.0
    assert mirrors((-2.8, 0.0), (2.0, 0.0), (1.0, 0.2)).weights[0] == 0.0
    assert mirrors((-2.8, 0.0), (2.0, 0.0), (-0.2, 1.0)).weights[0] == pytest.approx(
        (0.2 / math.hypot(0.2, 1.0)) / 0.5
    )
    # A robot or goal closer to the wall than r moves the line in front of it.
    assert mirrors((-2.9, 0.0), (2.0, 0.0)).lines[0, 0] == pytest.approx(-2.901)


def test_a_probe_a_little_inside_the_lines_and_never_across_them() -> None:
    lines, inside = np.array([LINE_X, LINE_Y]), np.array([1.0, 1.0])
    point = probe_point(np.array([-2.84, 0.5]), (0,), lines, inside)
    np.testing.assert_allclose(point, [LINE_X + PROBE_DEPTH_M, 0.5])
    point = probe_point(np.array([-2.84, -2.85]), (0, 1), lines, inside)
    np.testing.assert_allclose(point, [LINE_X + PROBE_DEPTH_M, LINE_Y + PROBE_DEPTH_M])
    far = np.array([-1.0, -1.0])
    np.testing.assert_array_equal(probe_point(far, (0, 1), lines, inside), far)


def test_the_blend_takes_directions_from_the_mirrors_and_the_speed_from_the_free_field() -> None:
    class Stub:
        converged = True

        def __init__(self, velocity):
            self._velocity = np.array(velocity, dtype=float)

        def velocity(self, points):
            return np.repeat(self._velocity[None], len(points), axis=0)

    base = np.array([-2.0, 0.0])
    at = np.zeros(2)
    velocity, used = blended_velocity(base, [(Stub([0.0, 3.0]), at, 1.0)], 1.0)
    np.testing.assert_allclose(velocity, [0.0, 2.0])
    assert used == 1.0
    # Half the weight, two mirrored fields sharing the direction.
    velocity, used = blended_velocity(
        base, [(Stub([0.0, 3.0]), at, 0.5), (Stub([5.0, 0.0]), at, 0.5)], 0.5
    )
    np.testing.assert_allclose(velocity, 0.5 * base + 0.5 * math.sqrt(2.0) * np.array([1, 1]))
    assert used == 0.5
    # A mirrored field that did not converge leaves the free one.
    failed = Stub([0.0, 3.0])
    failed.converged = False
    velocity, used = blended_velocity(base, [(failed, at, 1.0)], 1.0)
    np.testing.assert_array_equal(velocity, base)
    assert used == 0.0

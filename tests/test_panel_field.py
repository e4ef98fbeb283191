"""The single-robot harmonic field: closed forms, boundary condition, fluxes, a_max (spec §1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from panelnav.planners.geometry import (
    grow_close_bodies,
    inflate_polygon,
    normalise_polygon,
    points_in_polygon,
    polygon_panels,
)
from panelnav.planners.panel import (
    influence_matrix,
    normal_influence,
    paired_velocity_influence,
    solve_field,
    unit_potential_influence,
    unit_velocity_influence,
)

U, G = 1.0, 30.0


def square(cx: float, cy: float, half: float) -> np.ndarray:
    return np.array(
        [
            [cx - half, cy - half],
            [cx + half, cy - half],
            [cx + half, cy + half],
            [cx - half, cy + half],
        ]
    )


@st.composite
def convex_layouts(
    draw: st.DrawFn,
) -> tuple[list[np.ndarray], tuple[float, float], tuple[float, float]]:
    """1-3 disjoint random convex polygons on a row, a start on the left, a goal on the right."""
    count = draw(st.integers(1, 3))
    polygons = []
    for i in range(count):
        k = draw(st.integers(3, 7))
        gaps = np.array(draw(st.lists(st.floats(0.3, 1.0), min_size=k, max_size=k)))
        angles = np.cumsum(gaps / gaps.sum() * 2 * math.pi) + draw(st.floats(0, 2 * math.pi))
        radius = draw(st.floats(0.2, 0.6))
        centre = np.array([1.5 * i - 1.5, draw(st.floats(-0.5, 0.5))])
        polygons.append(centre + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1))
    start = (-4.0, draw(st.floats(-1.5, 1.5)))
    goal = (draw(st.floats(2.5, 4.0)), draw(st.floats(-1.5, 1.5)))
    return polygons, start, goal


def circle_flux(field, centre: np.ndarray, radius: float, samples: int = 4000) -> float:
    theta = (np.arange(samples) + 0.5) * 2 * math.pi / samples
    normal = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    velocity = field.velocity(centre + radius * normal)
    return float(np.einsum("ij,ij->i", velocity, normal).sum() * 2 * math.pi * radius / samples)


TWO_BOXES = [square(0, 0, 0.5), square(1.6, 0.4, 0.3)]


@pytest.fixture(scope="module")
def two_box_field():
    return solve_field(TWO_BOXES, goal=(3.5, 0.2), position=(-3.0, 0.3))


# -- closed forms against quadrature ----------------------------------------------------------


def quadrature_velocity(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    length = float(np.linalg.norm(b - a))
    tangent = (b - a) / length

    def component(k: int) -> float:
        def integrand(s: float) -> float:
            rel = point - (a + s * tangent)
            return -rel[k] / (2 * math.pi * float(rel @ rel))

        return quad(integrand, 0.0, length, epsabs=1e-14, epsrel=1e-13, limit=200)[0]

    return np.array([component(0), component(1)])


def quadrature_potential(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    length = float(np.linalg.norm(b - a))
    tangent = (b - a) / length
    return quad(
        lambda s: math.log(float(np.linalg.norm(point - (a + s * tangent)))) / (2 * math.pi),
        0.0,
        length,
        epsabs=1e-14,
        epsrel=1e-13,
        limit=200,
    )[0]


@settings(max_examples=30, deadline=None)
@given(
    coords=st.lists(st.floats(-2, 2), min_size=6, max_size=6),
)
def test_closed_forms_match_quadrature(coords: list[float]) -> None:
    a, b, point = np.array(coords[:2]), np.array(coords[2:4]), np.array(coords[4:])
    if np.linalg.norm(b - a) < 0.1:
        return
    # Keep the point off the panel (the integrand is singular there).
    length = np.linalg.norm(b - a)
    normal = np.array([(b - a)[1], -(b - a)[0]]) / length
    if abs((point - a) @ normal) < 0.05:
        point = point + 0.1 * normal
    closed = unit_velocity_influence(point[None], a[None], b[None])[0, 0]
    np.testing.assert_allclose(closed, quadrature_velocity(point, a, b), atol=1e-11, rtol=1e-9)
    phi = unit_potential_influence(point[None], a[None], b[None])[0, 0]
    assert phi == pytest.approx(quadrature_potential(point, a, b), abs=1e-11)


def test_on_panel_velocity_is_the_outside_limit_even_for_negative_zero() -> None:
    # Panel along +x ending at (1, -0.0): the midpoint's eta comes out as -0.0.
    start, end = np.array([[0.0, 0.0]]), np.array([[1.0, -0.0]])
    on = paired_velocity_influence(np.array([0.5, 0.0]), start[0], end[0])
    outside = paired_velocity_influence(np.array([0.5, -1e-12]), start[0], end[0])
    normal = np.array([0.0, -1.0])
    assert on @ normal == pytest.approx(-0.5)
    np.testing.assert_allclose(on, outside, atol=1e-11)


def test_influence_matrix_matches_batched_form_and_has_half_diagonal() -> None:
    panels = polygon_panels(TWO_BOXES, max_panel_length=0.3)
    matrix = influence_matrix(panels)
    batched = normal_influence(
        panels.midpoints[None], panels.normals[None], panels.starts[None], panels.ends[None], True
    )[0]
    np.testing.assert_allclose(matrix, batched, atol=1e-15)
    np.testing.assert_array_equal(np.diag(matrix), 0.5)


# -- the boundary condition and the budget ----------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(layout=convex_layouts(), ratio=st.floats(0.3, 0.99), split=st.sampled_from([None, 0.25]))
def test_boundary_condition_holds_at_every_control_point(layout, ratio: float, split) -> None:
    polygons, start, goal = layout
    field = solve_field(polygons, goal=goal, position=start, ratio=ratio, max_panel_length=split)
    panels = field.panels
    assert field.status == "ok"
    velocity = field.velocity(panels.midpoints + 1e-10 * panels.normals)
    normal_velocity = np.einsum("ij,ij->i", velocity, panels.normals)
    scale = max(1.0, float(np.abs(field.strengths).max()))
    np.testing.assert_allclose(normal_velocity, field.a * panels.lengths, atol=1e-8 * scale)
    # The complement: 0 < -Omega < g below a_max, and the -Omega identity.
    assert field.a_max > 0
    assert field.converges
    assert 0 < -field.total_source_strength < G
    identity = ratio * G - (1 - ratio) * field.lkw
    assert -field.total_source_strength == pytest.approx(identity, rel=1e-10, abs=1e-10)
    assert field.total_source_strength == pytest.approx(
        float(field.strengths @ panels.lengths), rel=1e-12
    )


def test_flux_round_goal_obstacles_and_everything(two_box_field) -> None:
    field = two_box_field
    assert circle_flux(field, np.array([3.5, 0.2]), 0.05) == pytest.approx(-G, rel=1e-6)
    for body, (centre, radius) in enumerate([((0.0, 0.0), 0.75), ((1.6, 0.4), 0.45)]):
        own = field.panels.body_index == body
        omega_body = float(field.strengths[own] @ field.panels.lengths[own])
        assert circle_flux(field, np.array(centre), radius) == pytest.approx(-omega_body, rel=1e-5)
    omega = field.total_source_strength
    assert circle_flux(field, np.array([0.5, 0.0]), 20.0, 20000) == pytest.approx(
        -(omega + G), abs=1e-5 * G
    )


def test_potential_is_harmonic_and_its_gradient_is_minus_velocity(two_box_field) -> None:
    field = two_box_field
    rng = np.random.default_rng(0)
    points = rng.uniform([-3, -2], [3, 2], (40, 2))
    outside = ~(points_in_polygon(points, inflate_polygon(TWO_BOXES[0], 0.2)))
    outside &= ~points_in_polygon(points, inflate_polygon(TWO_BOXES[1], 0.2))
    outside &= np.linalg.norm(points - [3.5, 0.2], axis=1) > 0.3
    points = points[outside]
    h = 1e-5
    ex, ey = np.array([h, 0.0]), np.array([0.0, h])
    grad = np.stack(
        [
            (field.potential(points + ex) - field.potential(points - ex)) / (2 * h),
            (field.potential(points + ey) - field.potential(points - ey)) / (2 * h),
        ],
        axis=1,
    )
    np.testing.assert_allclose(-grad, field.velocity(points), atol=1e-7)
    h = 1e-3
    laplacian = (
        field.potential(points + h * ex / np.linalg.norm(ex))
        + field.potential(points - h * ex / np.linalg.norm(ex))
        + field.potential(points + h * ey / np.linalg.norm(ey))
        + field.potential(points - h * ey / np.linalg.norm(ey))
        - 4 * field.potential(points)
    ) / h**2
    assert np.abs(laplacian).max() < 1e-3


def test_orientation_of_the_input_does_not_matter() -> None:
    ccw = solve_field(TWO_BOXES, goal=(3.5, 0.2), position=(-3.0, 0.3))
    cw = solve_field([p[::-1] for p in TWO_BOXES], goal=(3.5, 0.2), position=(-3.0, 0.3))
    assert cw.a_max == pytest.approx(ccw.a_max, rel=1e-12)
    point = np.array([[0.9, -0.7]])
    np.testing.assert_allclose(cw.velocity(point), ccw.velocity(point), rtol=1e-12)


# -- a_max <= 0 and other reported conditions -------------------------------------------------


@pytest.mark.parametrize("goal", [(0.1, 0.1), (0.3, 0.0), (-0.2, 0.0)])
def test_goal_inside_an_obstacle_gives_nonpositive_a_max(goal) -> None:
    field = solve_field([square(0, 0, 0.5), square(2, 2, 0.3)], goal=goal, position=(-3.0, 0.3))
    assert field.a_max <= 0
    assert field.status == "a_max_nonpositive"
    assert field.goal_inside
    assert not field.converges


def test_goal_just_inside_an_edge_can_give_positive_a_max_and_is_still_flagged() -> None:
    # Within about a panel length of the boundary the control points miss the sink's flux.
    field = solve_field([square(0, 0, 0.5)], goal=(0.45, -0.3), position=(-3.0, 0.3))
    assert field.a_max > 0
    assert field.status == "goal_inside"
    assert not field.converges
    fine = solve_field(
        [square(0, 0, 0.5)], goal=(0.45, -0.3), position=(-3.0, 0.3), max_panel_length=0.02
    )
    assert fine.a_max <= 0


def test_goal_inside_an_overlapping_union_is_detected() -> None:
    field = solve_field(
        [square(0, 0, 0.5), square(0.6, 0, 0.3)], goal=(0.75, 0.0), position=(-3.0, 0.0)
    )
    assert field.a_max <= 0 and not field.converges


def test_goal_on_a_control_point_is_reported_not_raised() -> None:
    field = solve_field([square(0, 0, 0.5)], goal=(0.5, 0.0), position=(-3.0, 0.0))
    assert field.status == "goal_on_panel"
    assert not field.converges
    assert np.all(np.isnan(field.strengths))


def test_no_polygons_is_uniform_flow_plus_sink() -> None:
    field = solve_field([], goal=(2.0, 1.0), position=(0.0, 0.0))
    assert field.status == "no_panels" and field.converges
    assert field.a_max == math.inf and field.a == 0.0
    point = np.array([[0.5, -0.5]])
    rel = point[0] - [2.0, 1.0]
    alpha = math.atan2(1.0, 2.0)
    expected = U * np.array([math.cos(alpha), math.sin(alpha)]) - G / (2 * math.pi) * rel / (
        rel @ rel
    )
    np.testing.assert_allclose(field.velocity(point)[0], expected)


def test_near_touching_faces_are_ill_conditioned_and_union_with_merging_fixes_it() -> None:
    bodies = [square(0, 0, 0.5), square(1.0 + 1e-7, 0, 0.5)]
    kwargs = {"goal": (3.0, 0.0), "position": (-3.0, 0.0)}
    plain = solve_field(bodies, union=False, condition_limit=1e5, **kwargs)
    assert plain.condition_number > 1e5
    assert plain.status == "ill_conditioned"
    merged, grown = grow_close_bodies(bodies, gap=0.03)
    assert grown.all()
    union = solve_field(merged, union=True, **kwargs)
    assert union.condition_number < 1e3
    assert union.status == "ok"
    touching = solve_field([square(0, 0, 0.5), square(1.0, 0, 0.5)], union=True, **kwargs)
    assert touching.condition_number < 1e3


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"goal": (np.nan, 0.0)}, "goal"),
        ({"goal": (1.0, 2.0, 3.0)}, "goal"),
        ({"position": (3.0, 0.0)}, "position"),
        ({"ratio": -0.1}, "ratio"),
        ({"goal_strength": 0.0}, "goal_strength"),
        ({"uniform_speed": math.inf}, "uniform_speed"),
        ({"max_panel_length": 0.0}, "max_panel_length"),
        ({"goal": "north"}, r"goal must be numeric"),
        ({"ratio": "high"}, r"ratio must be a non-negative finite number, got 'high'"),
        ({"polygons": [[(0, 0), (1,), (1, 1)]]}, r"polygons\[0\] must be numeric"),
        ({"polygons": ["abc"]}, r"polygons\[0\] must be numeric"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, message: str) -> None:
    arguments = {"polygons": TWO_BOXES, "goal": (3.0, 0.0), "position": (-3.0, 0.0)} | kwargs
    with pytest.raises(ValueError, match=message):
        solve_field(**arguments)


def test_velocity_rejects_bad_points(two_box_field) -> None:
    with pytest.raises(ValueError, match="points"):
        two_box_field.velocity(np.zeros((3, 3)))


# -- paper Fig. 2: the effect of a / a_max ----------------------------------------------------


def integrate_path(field, start, goal, step: float = 0.01, max_steps: int = 3000) -> np.ndarray:
    """Follow the field direction from ``start`` with fixed-length steps (α stays fixed)."""
    point = np.array(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    path = [point.copy()]
    for _ in range(max_steps):
        if np.linalg.norm(point - goal) < 2 * step:
            break
        # Midpoint (RK2) step along the unit direction.
        u = field.velocity(point[None])[0]
        half = point + 0.5 * step * u / np.linalg.norm(u)
        u = field.velocity(half[None])[0]
        point = point + step * u / np.linalg.norm(u)
        path.append(point.copy())
    return np.array(path)


def clearance(path: np.ndarray, polygon: np.ndarray) -> float:
    poly = normalise_polygon(polygon)
    starts, ends = poly, np.roll(poly, -1, axis=0)
    delta = ends - starts
    rel = path[:, None, :] - starts[None]
    s = np.clip(np.einsum("pek,ek->pe", rel, delta) / np.einsum("ek,ek->e", delta, delta), 0, 1)
    return float(np.linalg.norm(rel - s[..., None] * delta[None], axis=2).min())


def test_paper_fig2_clearance_grows_with_ratio_and_paths_reach_the_goal() -> None:
    obstacle = square(0.0, 0.0, 0.5)
    start, goal = (-3.0, 0.05), (3.0, 0.0)
    clearances = []
    for ratio in (0.2, 0.6, 0.99):
        field = solve_field([obstacle], goal=goal, position=start, ratio=ratio)
        assert field.converges
        path = integrate_path(field, start, goal)
        assert np.linalg.norm(path[-1] - goal) < 0.05, f"ratio {ratio} missed the goal"
        clearances.append(clearance(path, obstacle))
    assert clearances[0] < clearances[1] < clearances[2]
    assert clearances[0] > 0.0

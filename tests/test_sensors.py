"""Lidar ray casting and neighbour observations against hand-computed and brute-force answers."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from panelnav.envs import sensors
from panelnav.envs.sensors import Lidar, cast_rays, nearest_neighbours, segments_from_polygons


def box(x_min: float, y_min: float, x_max: float, y_max: float) -> np.ndarray:
    """Axis-aligned rectangle, (4, 2), counter-clockwise."""
    return np.array([[x_min, y_min], [x_max, y_min], [x_max, y_max], [x_min, y_max]], float)


# The 4 m x 2 m room x in [-2, 2], y in [-1, 1], walled by boxes just outside it.
ROOM_WALLS = [box(-3, -2, -2, 2), box(2, -2, 3, 2), box(-3, 1, 3, 2), box(-3, -2, 3, -1)]
ORIGIN = np.zeros((1, 2))


def room_segments() -> tuple[np.ndarray, np.ndarray]:
    return segments_from_polygons(ROOM_WALLS)


# ---------------------------------------------------------------------------------------------
# segments_from_polygons


def test_segments_close_each_polygon() -> None:
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    starts, ends = segments_from_polygons([tri, box(0, 0, 2, 1)])
    assert starts.shape == ends.shape == (7, 2)
    np.testing.assert_array_equal(starts[:3], tri)
    np.testing.assert_array_equal(ends[:3], tri[[1, 2, 0]])
    np.testing.assert_array_equal(ends[6], [0.0, 0.0])


def test_segments_from_no_polygons() -> None:
    starts, ends = segments_from_polygons([])
    assert starts.shape == ends.shape == (0, 2)


@pytest.mark.parametrize(
    "bad", [np.zeros((1, 2)), np.zeros((3, 3)), np.zeros(4), np.array([[0, 0], [np.nan, 1]])]
)
def test_segments_reject_bad_polygons(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match=r"polygons\[1\]"):
        segments_from_polygons([box(0, 0, 1, 1), bad])


# ---------------------------------------------------------------------------------------------
# cast_rays: hand-computed layouts

ROOM_CASES = [
    (0.0, 2.0),
    (math.pi / 2, 1.0),
    (math.pi, 2.0),
    (-math.pi / 2, 1.0),
    (math.pi / 4, math.sqrt(2.0)),  # hits the top wall at (1, 1)
    (-3 * math.pi / 4, math.sqrt(2.0)),
    (math.atan2(1.0, 2.0), math.sqrt(5.0)),  # exactly into the corner vertex (2, 1)
    (math.atan2(-1.0, -2.0), math.sqrt(5.0)),
    (math.atan2(1.0, -2.0), math.sqrt(5.0)),
]


@pytest.mark.parametrize(("angle", "expected"), ROOM_CASES)
def test_room_ranges(angle: float, expected: float) -> None:
    starts, ends = room_segments()
    ranges = cast_rays(ORIGIN, np.array([[angle]]), starts, ends, max_range=10.0)
    assert ranges.shape == (1, 1)
    assert ranges[0, 0] == pytest.approx(expected, abs=1e-12)


def test_room_ranges_do_not_depend_on_polygon_orientation() -> None:
    angles = np.array([[a for a, _ in ROOM_CASES]])
    ccw = cast_rays(ORIGIN, angles, *room_segments(), max_range=10.0)
    cw = cast_rays(ORIGIN, angles, *segments_from_polygons([w[::-1] for w in ROOM_WALLS]), 10.0)
    np.testing.assert_allclose(cw, ccw, atol=1e-12)
    np.testing.assert_allclose(ccw[0], [e for _, e in ROOM_CASES], atol=1e-12)


def test_square_obstacle_at_known_distance() -> None:
    starts, ends = segments_from_polygons([box(2.5, -0.5, 3.5, 0.5)])
    corner = math.atan2(0.5, 2.5)
    angles = np.array([[0.0, 0.1, corner, corner + 1e-6, math.pi, math.pi / 2]])
    ranges = cast_rays(ORIGIN, angles, starts, ends, max_range=8.0)
    expected = [2.5, 2.5 / math.cos(0.1), math.sqrt(2.5**2 + 0.5**2), 8.0, 8.0, 8.0]
    np.testing.assert_allclose(ranges[0], expected, atol=1e-12)


def test_max_range_when_nothing_or_too_far() -> None:
    angles = np.linspace(0.0, 2 * math.pi, 16, endpoint=False)[None]
    empty = cast_rays(ORIGIN, angles, np.zeros((0, 2)), np.zeros((0, 2)), max_range=4.0)
    np.testing.assert_array_equal(empty, 4.0)
    far = cast_rays(ORIGIN, angles, *segments_from_polygons([box(5, -1, 6, 1)]), max_range=4.0)
    np.testing.assert_array_equal(far, 4.0)


def test_ray_through_a_vertex_shared_by_two_edges() -> None:
    # A diamond: the ray along +x meets the vertex (1, 0) where two edges join.
    diamond = np.array([[1.0, 0.0], [2.0, 1.0], [3.0, 0.0], [2.0, -1.0]])
    starts, ends = segments_from_polygons([diamond])
    ranges = cast_rays(ORIGIN, np.array([[0.0]]), starts, ends, max_range=10.0)
    assert ranges[0, 0] == pytest.approx(1.0, abs=1e-12)
    # Rays from a generic point aimed exactly at every vertex hit the vertex.
    origin = np.array([[-0.37, 0.23]])
    aims = np.arctan2(diamond[:, 1] - origin[0, 1], diamond[:, 0] - origin[0, 0])
    ranges = cast_rays(origin, aims[None], starts, ends, max_range=10.0)
    dist = np.hypot(*(diamond - origin).T)
    # The far vertex (3, 0) is hidden behind the diamond; the others are seen directly.
    visible = [0, 1, 3]
    np.testing.assert_allclose(ranges[0, visible], dist[visible], rtol=1e-12)
    assert ranges[0, 2] < dist[2]


def test_own_body_is_excluded() -> None:
    body = box(-0.3, -0.2, 0.3, 0.2)
    polygons = [body, *ROOM_WALLS]
    starts, ends = segments_from_polygons(polygons)
    owner = np.repeat([0, -1, -1, -1, -1], [len(p) for p in polygons])
    angles = np.array([[0.0, math.pi / 2]])
    seen_self = cast_rays(ORIGIN, angles, starts, ends, 10.0, owner)
    np.testing.assert_allclose(seen_self[0], [0.3, 0.2], atol=1e-12)
    blind_to_self = cast_rays(ORIGIN, angles, starts, ends, 10.0, owner, np.array([0]))
    np.testing.assert_allclose(blind_to_self[0], [2.0, 1.0], atol=1e-12)


def test_robots_see_each_other_but_not_themselves() -> None:
    origins = np.array([[-1.0, 0.0], [1.0, 0.0]])
    bodies = [box(-1.2, -0.2, -0.8, 0.2), box(0.8, -0.2, 1.2, 0.2)]
    starts, ends = segments_from_polygons(bodies)
    owner = np.repeat([0, 1], 4)
    angles = np.array([[0.0, math.pi], [math.pi, 0.0]])
    ranges = cast_rays(origins, angles, starts, ends, 5.0, owner, np.array([0, 1]))
    np.testing.assert_allclose(ranges, [[1.8, 5.0], [1.8, 5.0]], atol=1e-12)


def test_origin_on_a_segment_gives_zero_not_nan() -> None:
    starts, ends = room_segments()
    angles = np.linspace(0.0, 2 * math.pi, 32, endpoint=False)[None]
    for origin in ([2.0, 0.0], [2.0, 1.0], [0.0, -1.0], [-2.0, -1.0]):
        ranges = cast_rays(np.array([origin]), angles, starts, ends, max_range=10.0)
        np.testing.assert_array_equal(ranges, 0.0)
    # A hair's breadth from the wall: tiny towards it, the room's width away from it.
    ranges = cast_rays(
        np.array([[2.0 - 1e-9, 0.3]]), np.array([[0.0, math.pi]]), starts, ends, max_range=10.0
    )
    assert np.all(np.isfinite(ranges)) and np.all(ranges >= 0.0)
    assert ranges[0, 0] < 1e-6
    assert ranges[0, 1] == pytest.approx(4.0)


def test_rays_along_and_parallel_to_segments() -> None:
    starts = np.array([[1.0, 0.0], [-1.0, 1.0], [4.0, 0.0], [0.5, 0.0]])
    ends = np.array([[3.0, 0.0], [5.0, 1.0], [4.0, 0.0], [0.5, 0.0]])
    angles = np.array([[0.0]])
    # Collinear segment ahead: hit at its nearer end; parallel one at y = 1: never hit.
    assert cast_rays(ORIGIN, angles, starts[:2], ends[:2], 10.0)[0, 0] == pytest.approx(1.0)
    assert cast_rays(ORIGIN, angles, starts[1:2], ends[1:2], 10.0)[0, 0] == 10.0
    # Reversed collinear segment, degenerate (point) segments on the ray.
    assert cast_rays(ORIGIN, angles, ends[:1], starts[:1], 10.0)[0, 0] == pytest.approx(1.0)
    assert cast_rays(ORIGIN, angles, starts[2:3], ends[2:3], 10.0)[0, 0] == pytest.approx(4.0)
    assert cast_rays(ORIGIN, angles, starts[2:], ends[2:], 10.0)[0, 0] == pytest.approx(0.5)
    # Behind the ray: missed; containing the origin: zero.
    assert cast_rays(ORIGIN, np.array([[math.pi]]), starts[:1], ends[:1], 10.0)[0, 0] == 10.0
    through = cast_rays(ORIGIN, angles, np.array([[-1.0, 0.0]]), np.array([[1.0, 0.0]]), 10.0)
    assert through[0, 0] == 0.0


def test_many_rays_and_segments_match_small_calls() -> None:
    # Large enough to be processed in blocks; each robot alone, few rays at a time, is not.
    rng = np.random.default_rng(3)
    starts = rng.uniform(-6, 6, (300, 2))
    ends = starts + rng.uniform(-1, 1, (300, 2))
    origins = rng.uniform(-6, 6, (7, 2))
    angles = rng.uniform(-math.pi, math.pi, (7, 64))
    owner = rng.integers(0, 7, 300)
    exclude = np.arange(7)
    whole = cast_rays(origins, angles, starts, ends, 5.0, owner, exclude)
    for i in range(7):
        for k in range(0, 64, 16):
            part = cast_rays(
                origins[i : i + 1],
                angles[i : i + 1, k : k + 16],
                starts,
                ends,
                5.0,
                owner,
                exclude[i : i + 1],
            )
            np.testing.assert_array_equal(part[0], whole[i, k : k + 16])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"origins": np.zeros((1, 3))}, "origins"),
        ({"angles": np.zeros((2, 4))}, "angles"),
        ({"seg_starts": np.zeros((3, 3))}, "seg_starts"),
        ({"seg_ends": np.zeros((2, 2))}, "seg_ends"),
        ({"max_range": 0.0}, "max_range"),
        ({"max_range": math.inf}, "max_range"),
        ({"origins": np.array([[np.nan, 0.0]])}, "origins"),
        ({"seg_owner": np.zeros(4)}, "seg_owner"),
        ({"seg_owner": np.zeros(3, int)}, "seg_owner"),
        ({"exclude_owner": np.zeros(1, int)}, "exclude_owner needs seg_owner"),
        ({"seg_owner": np.zeros(4, int), "exclude_owner": np.zeros(2, int)}, "exclude_owner"),
    ],
)
def test_cast_rays_rejects_bad_input(kwargs: dict, match: str) -> None:
    args = {
        "origins": ORIGIN,
        "angles": np.zeros((1, 3)),
        "seg_starts": box(1, 1, 2, 2),
        "seg_ends": box(1, 1, 2, 2)[[1, 2, 3, 0]],
        "max_range": 5.0,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        cast_rays(**args)


# ---------------------------------------------------------------------------------------------
# cast_rays against a brute-force exact oracle


def exact_ray_segment_range(
    origin: np.ndarray, direction: np.ndarray, start: np.ndarray, end: np.ndarray, slack: float
) -> float | None:
    """Exact (rational) ray parameter where the ray meets the segment, or None.

    ``slack`` extends (> 0) or shrinks (< 0) the segment at both ends, as a fraction of its
    length (inf: the whole line). Parallel segments are only hit when collinear (at the
    nearer point ahead).
    """
    ox, oy = (Fraction(v) for v in origin)
    dx, dy = (Fraction(v) for v in direction)
    ax, ay = (Fraction(v) for v in start)
    bx, by = (Fraction(v) for v in end)
    ex, ey = bx - ax, by - ay
    rx, ry = ax - ox, ay - oy
    denom = dx * ey - dy * ex
    if denom == 0:
        if rx * dy - ry * dx != 0:
            return None
        t_a, t_b = rx * dx + ry * dy, (bx - ox) * dx + (by - oy) * dy
        if max(t_a, t_b) < 0:
            return None
        return float(max(min(t_a, t_b), Fraction(0)))
    t = (rx * ey - ry * ex) / denom
    s = (rx * dy - ry * dx) / denom
    if t < 0:
        return None
    if math.isfinite(slack) and not (-Fraction(slack) <= s <= 1 + Fraction(slack)):
        return None
    return float(t)


def grazing_lower_bound(
    origin: np.ndarray, direction: np.ndarray, start: np.ndarray, end: np.ndarray
) -> float | None:
    """A lower bound on any range a caster may report for a ray that only grazes a segment.

    Covers rays passing within 1e-8 rad of a segment end (numerically, through the vertex)
    and segments seen edge-on from the origin (on a line through it, to 1e-11).
    """
    rel = [np.asarray(start, float) - origin, np.asarray(end, float) - origin]
    lengths = [math.hypot(*r) for r in rel]
    if min(lengths) <= 1e-9:
        return 0.0
    cross_ab = rel[0][0] * rel[1][1] - rel[0][1] * rel[1][0]
    if abs(cross_ab) <= 1e-11 * lengths[0] * lengths[1] and np.dot(rel[0], rel[1]) <= 0.0:
        return 0.0
    near_vertex = any(
        abs(r[0] * direction[1] - r[1] * direction[0]) <= 1e-8 * length
        and np.dot(r, direction) > 0.0
        for r, length in zip(rel, lengths, strict=True)
    )
    if not near_vertex:
        return None
    bounds = [max(0.0, min(float(np.dot(r, direction)) for r in rel))]
    line_hit = exact_ray_segment_range(origin, direction, start, end, slack=math.inf)
    if line_hit is not None:
        bounds.append(line_hit)
    return min(bounds)


def brute_force_ranges(
    origins: np.ndarray,
    angles: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    max_range: float,
    slack: float,
    owner: np.ndarray,
    exclude: np.ndarray,
) -> np.ndarray:
    """Nearest hit per ray by a loop over rays and segments; with ``slack > 0`` also the
    grazing bounds, so the result is a lower bound on any reasonable answer."""
    out = np.full(angles.shape, max_range)
    for i in range(angles.shape[0]):
        for k in range(angles.shape[1]):
            direction = np.array([math.cos(angles[i, k]), math.sin(angles[i, k])])
            for j in range(len(starts)):
                if owner[j] == exclude[i]:
                    continue
                candidates = [
                    exact_ray_segment_range(origins[i], direction, starts[j], ends[j], slack)
                ]
                if slack > 0:
                    candidates.append(
                        grazing_lower_bound(origins[i], direction, starts[j], ends[j])
                    )
                for t in candidates:
                    if t is not None:
                        out[i, k] = min(out[i, k], t)
    return out


coordinate = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coordinate, coordinate)


@st.composite
def ray_scenes(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    n_segments = draw(st.integers(1, 8))
    starts = np.array(draw(st.lists(point, min_size=n_segments, max_size=n_segments)))
    # Segments of at least 0.2 m keep the shrink/extend slack meaningful.
    direction = draw(st.lists(st.floats(0, 2 * math.pi), min_size=n_segments, max_size=n_segments))
    length = draw(st.lists(st.floats(0.2, 4.0), min_size=n_segments, max_size=n_segments))
    ends = (
        starts + np.column_stack([np.cos(direction), np.sin(direction)]) * np.array(length)[:, None]
    )
    n_robots = draw(st.integers(1, 3))
    origins = np.array(draw(st.lists(point, min_size=n_robots, max_size=n_robots)))
    n_rays = draw(st.integers(1, 6))
    angles = np.array(
        draw(
            st.lists(
                st.lists(st.floats(-math.pi, math.pi), min_size=n_rays, max_size=n_rays),
                min_size=n_robots,
                max_size=n_robots,
            )
        )
    )
    # Aim some rays exactly at segment ends: vertices are where casting goes wrong.
    for i in range(n_robots):
        if draw(st.booleans()):
            j = draw(st.integers(0, n_segments - 1))
            target = ends[j] if draw(st.booleans()) else starts[j]
            if np.any(target != origins[i]):
                angles[i, 0] = math.atan2(target[1] - origins[i, 1], target[0] - origins[i, 0])
    owner = np.array(draw(st.lists(st.integers(0, 3), min_size=n_segments, max_size=n_segments)))
    exclude = np.array(draw(st.lists(st.integers(0, 4), min_size=n_robots, max_size=n_robots)))
    return origins, angles, starts, ends, owner, exclude


@st.composite
def grid_scenes(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    """Integer coordinates: collinear, parallel, touching and zero-length segments, origins on
    segments and at vertices, rays along axes and diagonals or aimed at vertices."""
    grid = st.tuples(st.integers(-3, 3), st.integers(-3, 3))
    n_segments = draw(st.integers(1, 6))
    starts = np.array(draw(st.lists(grid, min_size=n_segments, max_size=n_segments)), float)
    ends = np.array(draw(st.lists(grid, min_size=n_segments, max_size=n_segments)), float)
    n_robots = draw(st.integers(1, 3))
    origins = np.array(draw(st.lists(grid, min_size=n_robots, max_size=n_robots)), float)
    targets = np.concatenate([starts, ends])
    angles = np.empty((n_robots, 4))
    for i in range(n_robots):
        for k in range(4):
            target = targets[draw(st.integers(0, len(targets) - 1))]
            if draw(st.booleans()) and np.any(target != origins[i]):
                angles[i, k] = math.atan2(*(target - origins[i])[::-1])
            else:
                angles[i, k] = draw(st.integers(-4, 4)) * math.pi / 4
    owner = np.zeros(n_segments, int)
    exclude = np.full(n_robots, -1)
    return origins, angles, starts, ends, owner, exclude


def check_against_brute_force(scene: tuple[np.ndarray, ...]) -> None:
    origins, angles, starts, ends, owner, exclude = scene
    max_range = 6.0
    got = cast_rays(origins, angles, starts, ends, max_range, owner, exclude)
    assert got.shape == angles.shape
    assert np.all(np.isfinite(got)) and np.all(got >= 0.0) and np.all(got <= max_range)
    # A ray grazing a segment's end within numerical slack may count as a hit or a miss, so
    # bound the range between the oracle on slightly shrunk segments and the oracle on
    # slightly extended ones (plus grazing hits); where they agree it must match exactly.
    slack = 1e-6
    at_most = brute_force_ranges(origins, angles, starts, ends, max_range, -slack, owner, exclude)
    at_least = brute_force_ranges(origins, angles, starts, ends, max_range, slack, owner, exclude)
    tol = 1e-9 * (1.0 + max_range)
    assert np.all(got <= at_most + tol), (got, at_most)
    assert np.all(got >= at_least - tol), (got, at_least)
    exact = brute_force_ranges(origins, angles, starts, ends, max_range, 0.0, owner, exclude)
    agree = at_most == at_least
    np.testing.assert_allclose(got[agree], exact[agree], rtol=1e-9, atol=1e-9)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ray_scenes())
@example(  # origin a hair above a segment end: once overflowed
    (
        np.array([[0.0, 0.0], [0.0, 1.86388791e-247]]),
        np.zeros((2, 1)),
        np.zeros((1, 2)),
        np.array([[1.0, 0.0]]),
        np.zeros(1, int),
        np.array([0, 1]),
    )
)
@example(  # a segment 1e-73 m beside the ray, parallel to it
    (
        np.zeros((1, 2)),
        np.zeros((1, 1)),
        np.array([[1.0, 5.4e-74]]),
        np.array([[2.0, 5.4e-74]]),
        np.zeros(1, int),
        np.array([1]),
    )
)
def test_ranges_match_brute_force_intersections(scene: tuple[np.ndarray, ...]) -> None:
    check_against_brute_force(scene)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(grid_scenes())
def test_degenerate_grid_layouts_match_brute_force(scene: tuple[np.ndarray, ...]) -> None:
    check_against_brute_force(scene)


# ---------------------------------------------------------------------------------------------
# Lidar


def test_lidar_rays_start_along_heading_and_turn_ccw() -> None:
    lidar = Lidar(n_rays=4, max_range_m=10.0)
    np.testing.assert_allclose(lidar.ray_angles_rad, [0, math.pi / 2, math.pi, 3 * math.pi / 2])
    starts, ends = room_segments()
    facing_x = lidar.scan(ORIGIN, np.array([0.0]), starts, ends)
    np.testing.assert_allclose(facing_x[0], [2.0, 1.0, 2.0, 1.0], atol=1e-12)
    facing_y = lidar.scan(ORIGIN, np.array([math.pi / 2]), starts, ends)
    np.testing.assert_allclose(facing_y[0], [1.0, 2.0, 1.0, 2.0], atol=1e-12)
    # Heading rotation is the same as adding the heading to world-frame angles.
    heading = 0.7
    scan = Lidar(n_rays=32, max_range_m=10.0).scan(ORIGIN, np.array([heading]), starts, ends)
    angles = heading + np.linspace(0.0, 2 * math.pi, 32, endpoint=False)
    np.testing.assert_allclose(
        scan, cast_rays(ORIGIN, angles[None], starts, ends, 10.0), atol=1e-12
    )


def test_lidar_partial_field_of_view_and_offset() -> None:
    lidar = Lidar(n_rays=3, max_range_m=10.0, fov_rad=math.pi / 2, angle_offset_rad=math.pi)
    np.testing.assert_allclose(lidar.ray_angles_rad, [3 * math.pi / 4, math.pi, 5 * math.pi / 4])
    ranges = lidar.scan(ORIGIN, np.array([0.0]), *room_segments())
    np.testing.assert_allclose(ranges[0], [math.sqrt(2), 2.0, math.sqrt(2)], atol=1e-12)
    assert Lidar(n_rays=1, max_range_m=1.0, fov_rad=1.0).ray_angles_rad.tolist() == [0.0]


def test_lidar_scan_excludes_own_body() -> None:
    poses = np.array([[-1.0, 0.0], [1.0, 0.0]])
    headings = np.array([0.0, math.pi])
    bodies = [box(-1.2, -0.2, -0.8, 0.2), box(0.8, -0.2, 1.2, 0.2)]
    polygons = [*bodies, *ROOM_WALLS]
    starts, ends = segments_from_polygons(polygons)
    owner = np.repeat([0, 1, -1, -1, -1, -1], [len(p) for p in polygons])
    scan = Lidar(n_rays=2, max_range_m=10.0).scan(
        poses, headings, starts, ends, owner, np.array([0, 1])
    )
    np.testing.assert_allclose(scan, [[1.8, 1.0], [1.8, 1.0]], atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_rays": 0}, "n_rays"),
        ({"n_rays": 2.0}, "n_rays"),
        ({"max_range_m": -1.0}, "max_range_m"),
        ({"fov_rad": 0.0}, "fov_rad"),
        ({"fov_rad": 7.0}, "fov_rad"),
        ({"angle_offset_rad": math.nan}, "angle_offset_rad"),
    ],
)
def test_lidar_rejects_bad_config(kwargs: dict, match: str) -> None:
    config = {"n_rays": 8, "max_range_m": 5.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        Lidar(**config)


def test_lidar_scan_rejects_mismatched_headings() -> None:
    with pytest.raises(ValueError, match="headings"):
        Lidar(4, 5.0).scan(np.zeros((2, 2)), np.zeros(3), *room_segments())


# ---------------------------------------------------------------------------------------------
# nearest_neighbours


def test_neighbours_sorted_by_distance_and_never_self() -> None:
    positions = np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 0.0], [0.0, -2.0]])
    velocities = np.zeros((4, 2))
    rel_pos, rel_vel, mask = nearest_neighbours(
        positions, velocities, np.zeros(4), np.ones(4, bool), k=3
    )
    assert rel_pos.shape == rel_vel.shape == (4, 3, 2) and mask.shape == (4, 3)
    assert mask.all()
    np.testing.assert_allclose(rel_pos[0], [[1.0, 0.0], [0.0, -2.0], [3.0, 0.0]])
    np.testing.assert_allclose(rel_pos[1], [[-2.0, 0.0], [-3.0, 0.0], [-3.0, -2.0]])
    for i in range(4):
        assert not np.any(np.all(rel_pos[i] == 0.0, axis=-1))


def test_neighbour_ties_break_by_index() -> None:
    positions = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [-1.0, 0.0]])
    rel_pos, _, _ = nearest_neighbours(
        positions, np.zeros((4, 2)), np.zeros(4), np.ones(4, bool), k=3
    )
    np.testing.assert_allclose(rel_pos[0], [[0.0, 1.0], [1.0, 0.0], [-1.0, 0.0]])


def test_neighbours_masked_when_absent_far_or_too_few() -> None:
    positions = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [10.0, 0.0]])
    velocities = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [0.0, 0.0]])
    present = np.array([True, False, True, True])
    rel_pos, rel_vel, mask = nearest_neighbours(
        positions, velocities, np.zeros(4), present, k=4, max_distance=5.0
    )
    # Robot 0: robot 1 is absent, robot 3 too far; only robot 2 is listed.
    np.testing.assert_array_equal(mask[0], [True, False, False, False])
    np.testing.assert_allclose(rel_pos[0, 0], [2.0, 0.0])
    np.testing.assert_allclose(rel_vel[0, 0], [2.0, 0.0])
    np.testing.assert_array_equal(rel_pos[0, 1:], 0.0)
    np.testing.assert_array_equal(rel_vel[0, 1:], 0.0)
    # Robot 1 (absent itself) still gets its row: robots 0 and 2.
    np.testing.assert_array_equal(mask[1], [True, True, False, False])
    # Robot 3 is alone within 5 m.
    assert not mask[3].any()


def test_neighbours_in_the_observer_frame() -> None:
    positions = np.array([[1.0, 1.0], [1.0, 3.0]])
    velocities = np.array([[0.0, 1.0], [1.0, 1.0]])
    headings = np.array([math.pi / 2, math.pi])
    rel_pos, rel_vel, mask = nearest_neighbours(
        positions, velocities, headings, np.ones(2, bool), k=1
    )
    assert mask.all()
    # Robot 0 faces +y: the other robot 2 m along +y is straight ahead; moving +x relative
    # to it is to its right (-y in its frame).
    np.testing.assert_allclose(rel_pos[0, 0], [2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rel_vel[0, 0], [0.0, -1.0], atol=1e-12)
    # Robot 1 faces -x: robot 0 at -y world is to its left (+y in its frame), and moving -x
    # relative to it, i.e. forwards in its frame.
    np.testing.assert_allclose(rel_pos[1, 0], [0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(rel_vel[1, 0], [1.0, 0.0], atol=1e-12)


def test_neighbours_with_no_slots_or_no_robots() -> None:
    rel_pos, _, mask = nearest_neighbours(
        np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(3), np.ones(3, bool), k=0
    )
    assert rel_pos.shape == (3, 0, 2) and mask.shape == (3, 0)
    rel_pos, _, mask = nearest_neighbours(
        np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.ones(0, bool), k=2
    )
    assert rel_pos.shape == (0, 2, 2) and mask.shape == (0, 2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k": -1}, "k must"),
        ({"k": 1.5}, "k must"),
        ({"max_distance": 0.0}, "max_distance"),
        ({"present": np.ones(3, int)}, "present"),
        ({"velocities": np.zeros((2, 2))}, "velocities"),
        ({"headings": np.zeros((3, 1))}, "headings"),
    ],
)
def test_neighbours_reject_bad_input(kwargs: dict, match: str) -> None:
    args = {
        "positions": np.zeros((3, 2)),
        "velocities": np.zeros((3, 2)),
        "headings": np.zeros(3),
        "present": np.ones(3, bool),
        "k": 2,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        nearest_neighbours(**args)


@pytest.mark.parametrize("seed", range(6))
def test_neighbours_with_python_floats_match_the_array_version(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Few robots are listed with Python floats, many with arrays: bit for bit the same, ties
    # (grid positions, a symmetric circle), zero offsets and robots all out of each other's
    # range (a row 5 m apart) included.
    rng = np.random.default_rng(seed)
    layouts = [
        rng.integers(-2, 3, (7, 2)).astype(float),
        rng.uniform(-4, 4, (7, 2)),
        np.column_stack([5.0 * np.arange(7), rng.uniform(-0.5, 0.5, 7)]),
        2.0
        * np.column_stack(
            [np.cos(np.arange(7) * 2 * np.pi / 7), np.sin(np.arange(7) * 2 * np.pi / 7)]
        ),
    ]
    for positions in layouts:
        n = len(positions)
        args = (
            positions,
            rng.uniform(-1, 1, (n, 2)),
            rng.uniform(-7, 7, n),
            rng.uniform(size=n) < 0.8,
        )
        for k, max_distance in [(3, math.inf), (8, 2.0), (1, 3.0), (0, 1.0)]:
            monkeypatch.setattr(sensors, "_FEW_ROBOTS", n)
            few = nearest_neighbours(*args, k=k, max_distance=max_distance)
            monkeypatch.setattr(sensors, "_FEW_ROBOTS", 0)
            many = nearest_neighbours(*args, k=k, max_distance=max_distance)
            for a, b in zip(few, many, strict=True):
                assert a.dtype == b.dtype and a.shape == b.shape
                assert a.tobytes() == b.tobytes()

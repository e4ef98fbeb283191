"""Polygons to panels: orientation, splitting, inflation, point in polygon, union boundaries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panelnav.planners.geometry import (
    boundary_pieces,
    grow_close_bodies,
    inflate_polygon,
    inflate_polygons,
    near_region_gaps,
    normalise_polygon,
    normalise_polygons,
    overlapping_box_pairs,
    points_in_polygon,
    polygon_pair_distances,
    polygon_panels,
    region_gaps,
    segment_body_distances,
    segments_clear_of_bodies,
    signed_area,
    split_segments,
    union_boundary_panels,
)


def square(cx: float, cy: float, half: float) -> np.ndarray:
    return np.array(
        [
            [cx - half, cy - half],
            [cx + half, cy - half],
            [cx + half, cy + half],
            [cx - half, cy + half],
        ]
    )


L_SHAPE = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)


def convex_polygon(draw: st.DrawFn, centre: tuple[float, float], radius: float) -> np.ndarray:
    k = draw(st.integers(3, 7))
    gaps = np.array(draw(st.lists(st.floats(0.3, 1.0), min_size=k, max_size=k)))
    angles = np.cumsum(gaps / gaps.sum() * 2 * math.pi) + draw(st.floats(0, 2 * math.pi))
    return np.asarray(centre) + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)


@st.composite
def convex_polygons(draw: st.DrawFn) -> np.ndarray:
    return convex_polygon(
        draw, (draw(st.floats(-2, 2)), draw(st.floats(-2, 2))), draw(st.floats(0.2, 1.5))
    )


# -- orientation and validation ---------------------------------------------------------------


def test_clockwise_polygon_is_returned_counter_clockwise() -> None:
    clockwise = square(0, 0, 1)[::-1]
    assert signed_area(clockwise) < 0
    ccw = normalise_polygon(clockwise)
    assert signed_area(ccw) == pytest.approx(4.0)
    panels = polygon_panels([clockwise])
    # Outward normals: from the centre to each midpoint, along the normal.
    assert np.all(np.einsum("ij,ij->i", panels.midpoints, panels.normals) > 0)


def test_repeated_and_closing_vertices_are_dropped() -> None:
    poly = np.array([[0, 0], [1, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=float)
    assert len(normalise_polygon(poly)) == 4


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((3, 3)), "shape"),
        (np.array([[0, 0], [1, 0]]), "at least 3"),
        (np.array([[0, 0], [1, 0], [2, 0]]), "degenerate"),
        (np.array([[0, 0], [1, np.nan], [0, 1]]), "finite"),
        # A bow tie with area: its first and third edges cross.
        (np.array([[0, 0], [2, 2], [2, 0], [0, 1]]), r"not a simple polygon: its edges 0 and 2"),
        # A vertex touching a non-adjacent edge (a pinched hexagon).
        (np.array([[0, 0], [2, 0], [1, 1], [2, 2], [0, 2], [1, 1.0]]), "not a simple polygon"),
    ],
)
def test_bad_polygons_raise_naming_the_argument(bad: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        normalise_polygon(bad, "obstacle")
    with pytest.raises(ValueError, match=r"polygons\[1\]"):
        normalise_polygons([square(0, 0, 1), bad])


def test_bad_polygons_in_a_stacked_batch_are_named() -> None:
    stack = np.array([square(0, 0, 1), [[0, 0], [2, 2], [2, 0], [0, 1]]], dtype=float)
    with pytest.raises(ValueError, match=r"robots\[1\] is not a simple polygon"):
        normalise_polygons(stack, "robots")


def test_a_star_whose_turns_all_agree_is_still_rejected() -> None:
    # A pentagram turns the same way at every vertex but winds twice: its edges cross.
    angles = np.radians(90.0 + 144.0 * np.arange(5))
    star = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    pentagon_angles = np.radians(90.0 + 72.0 * np.arange(5))
    pentagon = np.stack([np.cos(pentagon_angles), np.sin(pentagon_angles)], axis=1)
    for batch in ([pentagon, star[::-1]], np.stack([pentagon, star])):
        with pytest.raises(ValueError, match=r"\[1\] is not a simple polygon"):
            normalise_polygons(batch)
    np.testing.assert_array_equal(normalise_polygons([pentagon])[0], pentagon)


def test_batched_normalisation_matches_single() -> None:
    polys = [square(0, 0, 1), square(3, 0, 0.5)[::-1], L_SHAPE, L_SHAPE[::-1]]
    for batch, single in zip(normalise_polygons(polys), polys, strict=True):
        np.testing.assert_array_equal(batch, normalise_polygon(single))


# -- splitting ------------------------------------------------------------------------------


@given(length=st.floats(0.01, 10.0), max_length=st.floats(0.05, 3.0))
def test_split_panels_are_bounded_and_cover_the_segment(length: float, max_length: float) -> None:
    starts = np.array([[0.0, 0.0]])
    ends = np.array([[length * 0.6, length * 0.8]])
    s, e, parent = split_segments(starts, ends, max_length)
    lengths = np.linalg.norm(e - s, axis=1)
    assert len(s) == max(1, math.ceil(length / max_length - 1e-12))
    assert np.all(lengths <= max_length * (1 + 1e-9))
    assert lengths.sum() == pytest.approx(length)
    np.testing.assert_allclose(s[1:], e[:-1])  # consecutive, start to end
    assert np.all(parent == 0)


def test_polygon_panels_one_per_edge_by_default_and_split_on_request() -> None:
    assert polygon_panels([square(0, 0, 1)]).count == 4
    split = polygon_panels([square(0, 0, 1)], max_panel_length=0.5)
    assert split.count == 16
    assert split.lengths.sum() == pytest.approx(8.0)
    with pytest.raises(ValueError, match="max_panel_length"):
        polygon_panels([square(0, 0, 1)], max_panel_length=-1.0)


# -- inflation ------------------------------------------------------------------------------


def test_rectangle_inflation_stays_a_rectangle() -> None:
    grown = inflate_polygon(square(0, 0, 1), 0.25)
    np.testing.assert_allclose(grown, square(0, 0, 1.25))


@settings(max_examples=40, deadline=None)
@given(poly=convex_polygons(), radius=st.floats(0.01, 0.5))
def test_inflation_contains_the_minkowski_sum(poly: np.ndarray, radius: float) -> None:
    grown = inflate_polygon(poly, radius, max_corner_angle=math.pi / 4)
    ccw = normalise_polygon(poly)
    # Points at distance radius * 0.999 from the polygon, off every edge and round every corner.
    starts, ends = ccw, np.roll(ccw, -1, axis=0)
    t = np.linspace(0, 1, 7)
    delta = ends - starts
    normals = np.stack([delta[:, 1], -delta[:, 0]], axis=1) / np.linalg.norm(delta, axis=1)[:, None]
    edge_points = (starts[:, None] + t[None, :, None] * delta[:, None]) + 0.999 * radius * normals[
        :, None
    ]
    angles = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    corner_points = ccw[:, None] + 0.999 * radius * np.stack([np.cos(angles), np.sin(angles)], 1)
    probes = np.concatenate([edge_points.reshape(-1, 2), corner_points.reshape(-1, 2)])
    assert np.all(points_in_polygon(probes, grown))
    assert np.all(points_in_polygon(ccw, grown))
    # And it overshoots the exact offset by at most radius * (1/cos(step/2) - 1) <= 8.3 %.
    rel = grown[:, None, :] - starts[None, :, :]
    s = np.clip(np.einsum("vek,ek->ve", rel, delta) / np.einsum("ek,ek->e", delta, delta), 0, 1)
    gap = np.linalg.norm(rel - s[..., None] * delta[None], axis=2).min(axis=1)
    assert np.all(gap <= radius * 1.083 + 1e-12)
    assert np.all(gap >= radius * (1 - 1e-9))


def test_batched_inflation_matches_single() -> None:
    polys = [square(0, 0, 1), np.array([[0, 0], [1, 0], [0.5, 3]]), L_SHAPE]
    for batch, poly in zip(inflate_polygons(polys, 0.1), polys, strict=True):
        np.testing.assert_allclose(batch, inflate_polygon(poly, 0.1))


def test_non_convex_inflation_moves_reflex_corner_inwards() -> None:
    grown = inflate_polygon(L_SHAPE, 0.1)
    assert len(grown) == 6
    np.testing.assert_allclose(grown[3], [1.1, 1.1])  # the reflex corner
    assert signed_area(grown) > signed_area(L_SHAPE)


def test_non_convex_inflation_too_large_raises() -> None:
    notch = np.array([[0, 0], [3, 0], [3, 2], [1.6, 2], [1.5, 0.5], [1.4, 2], [0, 2]], dtype=float)
    with pytest.raises(ValueError, match="too large"):
        inflate_polygon(notch, 0.5)


def test_negative_radius_raises() -> None:
    with pytest.raises(ValueError, match="radius"):
        inflate_polygon(square(0, 0, 1), -0.1)


# -- point in polygon -----------------------------------------------------------------------


def test_point_in_polygon_known_cases() -> None:
    points = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5], [-0.1, 0.5], [2.1, 0.5]])
    expected = [True, True, True, False, False, False]
    assert points_in_polygon(points, L_SHAPE).tolist() == expected
    assert points_in_polygon(points, L_SHAPE[::-1]).tolist() == expected


# -- union boundary -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bodies, perimeter",
    [
        ([square(0, 0, 1), square(1, 1, 1)], 12.0),  # overlapping corners
        ([square(0, 0, 1), square(2, 0, 1)], 12.0),  # faces pressed together
        ([square(0, 0, 1), square(1, 0, 1)], 10.0),  # coincident top and bottom faces
        ([square(0, 0, 1), square(0, 0, 0.5)], 8.0),  # one inside the other
        ([square(0, 0, 1), square(5, 0, 1)], 16.0),  # apart
    ],
)
def test_union_boundary_perimeter(bodies: list[np.ndarray], perimeter: float) -> None:
    panels = union_boundary_panels(bodies)
    assert panels.lengths.sum() == pytest.approx(perimeter, abs=1e-9)


def test_union_of_disjoint_bodies_keeps_one_panel_per_edge() -> None:
    panels = union_boundary_panels([square(0, 0, 1), square(5, 0, 1)])
    assert panels.count == 8


def test_union_pieces_record_who_covers_them() -> None:
    pieces = boundary_pieces([square(0, 0, 1), square(1, 1, 1)])
    covered = pieces.cover_count > 0
    # Each body has two edge pieces inside the other, 1 m each.
    lengths = np.linalg.norm(pieces.ends - pieces.starts, axis=1)
    assert lengths[covered].sum() == pytest.approx(4.0)
    assert np.all(pieces.sole_cover[covered] == 1 - pieces.body_index[covered])


@st.composite
def overlapping_layouts(draw: st.DrawFn) -> list[np.ndarray]:
    count = draw(st.integers(2, 4))
    return [
        convex_polygon(
            draw, (draw(st.floats(-1, 1)), draw(st.floats(-1, 1))), draw(st.floats(0.4, 1.2))
        )
        for _ in range(count)
    ]


@settings(max_examples=40, deadline=None)
@given(bodies=overlapping_layouts())
def test_union_boundary_is_closed_and_outside_the_other_bodies(bodies: list[np.ndarray]) -> None:
    panels = union_boundary_panels(bodies)
    # Closed loops: every panel end is some panel's start.
    distance = np.linalg.norm(panels.ends[:, None, :] - panels.starts[None, :, :], axis=2)
    assert np.all(distance.min(axis=1) < 1e-6)
    # Just outside every panel is outside every body; just inside is inside its own body.
    outside = panels.midpoints + 1e-6 * panels.normals
    inside = panels.midpoints - 1e-6 * panels.normals
    polys = normalise_polygons(bodies)
    for b, poly in enumerate(polys):
        assert not np.any(points_in_polygon(outside, poly))
        own = panels.body_index == b
        assert np.all(points_in_polygon(inside[own], poly))


def _uncovered_length_per_body(pieces: object, count: int) -> np.ndarray:
    uncovered = pieces.cover_count == 0
    lengths = np.linalg.norm(pieces.ends - pieces.starts, axis=1)
    return np.bincount(pieces.body_index[uncovered], lengths[uncovered], minlength=count)


@settings(max_examples=40, deadline=None)
@given(bodies=overlapping_layouts(), data=st.data())
def test_pieces_of_some_bodies_bound_their_union(
    bodies: list[np.ndarray], data: st.DataObject
) -> None:
    # Leaving bodies out of the pieces gives the kept bodies' union boundary: the same
    # uncovered length on every kept body as pieces built afresh, only cut more finely.
    polys = normalise_polygons(bodies)
    keep = np.array(
        sorted(data.draw(st.sets(st.integers(0, len(polys) - 1), min_size=1, max_size=len(polys))))
    )
    pieces = boundary_pieces(polys)
    edge_counts = np.array([len(p) for p in polys])
    reduced = pieces.of_bodies(keep, edge_counts)
    fresh = boundary_pieces([polys[b] for b in keep])
    np.testing.assert_allclose(
        _uncovered_length_per_body(reduced, len(keep)),
        _uncovered_length_per_body(fresh, len(keep)),
        atol=1e-9,
    )
    assert reduced.count >= fresh.count
    # Edge numbers are those of the kept bodies alone; coverers are kept bodies.
    assert set(reduced.edge_index.tolist()) <= set(range(int(edge_counts[keep].sum())))
    assert set(reduced.edge_index.tolist()) == set(fresh.edge_index.tolist())
    assert np.all(reduced.cover_body < len(keep))
    assert np.all(reduced.cover_body != reduced.body_index[reduced.cover_piece])
    uncovered = reduced.cover_count == 0
    mids = 0.5 * (reduced.starts + reduced.ends)[uncovered]
    normals = reduced.ends[uncovered] - reduced.starts[uncovered]
    normals = np.stack([normals[:, 1], -normals[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    for b in keep:
        assert not np.any(points_in_polygon(mids + 1e-6 * normals, polys[b]))


# -- near-touching bodies and box pairs -------------------------------------------------------


def test_grow_close_bodies_grows_only_near_touching_pairs() -> None:
    bodies = [square(0, 0, 1), square(2.02, 0, 1), square(2, 0, 1)[:, :] + [0, 10], square(6, 0, 1)]
    grown_bodies, grown = grow_close_bodies(bodies, gap=0.03)
    assert grown.tolist() == [True, True, False, False]
    distance = polygon_pair_distances(grown_bodies, np.array([[0, 1]]))
    assert distance[0] == 0.0
    # Touching bodies are left to the union boundary.
    _, grown = grow_close_bodies([square(0, 0, 1), square(2, 0, 1)], gap=0.03)
    assert not grown.any()


@settings(max_examples=60, deadline=None)
@given(
    bodies=st.lists(convex_polygons(), min_size=1, max_size=3),
    ends=st.lists(st.floats(-4, 4), min_size=4, max_size=4),
)
def test_segment_body_distances_match_dense_sampling(bodies, ends) -> None:
    bodies = normalise_polygons(bodies)
    start, end = np.array(ends[:2]), np.array(ends[2:])
    pairs = np.stack([np.zeros(len(bodies), int), np.arange(len(bodies))], axis=1)
    distance = segment_body_distances(start[None], end[None], bodies, pairs)
    samples = start + np.linspace(0.0, 1.0, 4001)[:, None] * (end - start)
    spacing = np.hypot(*(end - start)) / 4000
    for body, found in zip(bodies, distance, strict=True):
        edges = np.roll(body, -1, axis=0)
        to_edges = np.min(
            [
                np.hypot(*(samples - _closest(samples, a, b)).T)
                for a, b in zip(body, edges, strict=True)
            ],
            axis=0,
        )
        sampled = np.where(points_in_polygon(samples, body), 0.0, to_edges).min()
        # The sampled minimum is an upper bound that misses the true one by < spacing / 2.
        assert sampled - 0.5 * spacing - 1e-9 <= found <= sampled + 1e-9


@settings(max_examples=40, deadline=None)
@given(
    bodies=st.lists(convex_polygons(), min_size=1, max_size=4),
    ends=st.lists(st.floats(-4, 4), min_size=12, max_size=12),
    clearance=st.floats(0.0, 1.0),
)
def test_clear_segments_agree_with_every_distance(bodies, ends, clearance) -> None:
    # The bounding-box prefilter drops no body that comes within the clearance.
    bodies = normalise_polygons(bodies)
    points = np.array(ends).reshape(6, 2)
    starts, stops = points[:3], points[3:]
    ignore = np.array([-1, 0, len(bodies) - 1])
    pairs = np.array([(i, j) for i in range(3) for j in range(len(bodies))])
    distance = segment_body_distances(starts, stops, bodies, pairs).reshape(3, len(bodies))
    distance[[1, 2], ignore[1:]] = np.inf
    expected = np.all(distance > clearance, axis=1)
    found = segments_clear_of_bodies(starts, stops, bodies, ignore, clearance)
    np.testing.assert_array_equal(found, expected)


def _closest(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    t = np.clip((points - a) @ (b - a) / max(float((b - a) @ (b - a)), 1e-300), 0.0, 1.0)
    return a + t[:, None] * (b - a)


def test_segment_body_distances_cases() -> None:
    unit = square(0, 0, 1)
    starts = np.array([[-3.0, 2.0], [-3.0, 0.0], [-0.5, 0.0], [3.0, 3.0]])
    ends = np.array([[3.0, 2.0], [3.0, 0.0], [0.5, 0.0], [3.0, 3.0]])
    pairs = np.array([(i, j) for i in range(4) for j in range(2)])
    distance = segment_body_distances(starts, ends, [unit, square(5, 0, 0.5)], pairs).reshape(4, 2)
    # Passing 1 m above; through it; inside it; a point at a corner's diagonal.
    np.testing.assert_allclose(distance[:, 0], [1.0, 0.0, 0.0, 2.0 * math.sqrt(2.0)])
    expected = [math.hypot(1.5, 1.5), 1.5, 4.0, math.hypot(1.5, 2.5)]
    np.testing.assert_allclose(distance[:, 1], expected)


def test_overlapping_box_pairs_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    lo = rng.uniform(0, 10, (60, 2))
    boxes = np.concatenate([lo, lo + rng.uniform(0.1, 1.5, (60, 2))], axis=1)
    pairs = {tuple(p) for p in overlapping_box_pairs(boxes, margin=0.05)}
    brute = {
        (i, j)
        for i in range(60)
        for j in range(i + 1, 60)
        if np.all(boxes[i, :2] - 0.05 <= boxes[j, 2:] + 0.05)
        and np.all(boxes[j, :2] - 0.05 <= boxes[i, 2:] + 0.05)
    }
    assert pairs == brute


@pytest.mark.parametrize(("side", "minimum"), [(15.0, 50), (3.0, 1000)])
def test_containing_bodies_with_many_bodies_matches_the_dense_box_test(
    side: float, minimum: int
) -> None:
    # Sparse bodies, and bodies so crowded that a point lies in dozens of them.
    import panelnav.planners.geometry as geometry

    rng = np.random.default_rng(0)
    unit = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    polygons = [c + rng.uniform(0.1, 0.4) * unit for c in rng.uniform(-side, side, (400, 2))]
    polygons.append(np.array([[-20.0, -1.0], [20.0, -1.0], [20.0, 1.0], [-20.0, 1.0]]))
    points = rng.uniform(-side, side, (400, 2))
    found = geometry.containing_bodies(points, polygons)
    limit = geometry._DENSE_BOX_TEST_PAIRS
    try:
        geometry._DENSE_BOX_TEST_PAIRS = 10**12
        dense = geometry.containing_bodies(points, polygons)
    finally:
        geometry._DENSE_BOX_TEST_PAIRS = limit
    assert len(found) > minimum
    np.testing.assert_array_equal(found, dense)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    reach=st.sampled_from([0.01, 0.05, 0.3]),
    crowded=st.booleans(),
)
def test_near_region_gaps_are_the_close_pairs_of_region_gaps(
    seed: int, reach: float, crowded: bool
) -> None:
    # The box-filtered pairs are exactly the dense measure's pairs closer than ``reach``, with
    # the same distances and directions (inside: 0 and 0); crowded bodies overlap each other.
    rng = np.random.default_rng(seed)
    side = 2.0 if crowded else 8.0
    regions = []
    for centre in rng.uniform(-side, side, (40, 2)):
        angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, rng.integers(3, 8)))
        radius = rng.uniform(0.1, 0.6)
        polygon = centre + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        if abs(signed_area(polygon)) > 1e-3:
            regions.append(normalise_polygon(polygon))
    points = rng.uniform(-side - 0.5, side + 0.5, (500, 2))
    point, region, gap, away = near_region_gaps(points, regions, reach)
    dense_gap, dense_away = region_gaps(points, regions)
    rows, cols = np.nonzero(dense_gap < reach)
    np.testing.assert_array_equal(point, rows)
    np.testing.assert_array_equal(region, cols)
    np.testing.assert_allclose(gap, dense_gap[rows, cols], rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(away, dense_away[rows, cols], rtol=0.0, atol=1e-9)
    assert len(point) > 0


def test_near_region_gaps_without_regions_or_points() -> None:
    for points, regions in ((np.zeros((0, 2)), [square(0, 0, 1)]), (np.zeros((3, 2)), [])):
        point, region, gap, away = near_region_gaps(points, regions, 0.1)
        assert point.shape == region.shape == gap.shape == (0,) and away.shape == (0, 2)

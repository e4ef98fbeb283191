"""Polygon predicates the simulator needs to validate tasks: orientation, simplicity, overlap.

World frame, metres. Polygons are (k, 2) vertex arrays, implicitly closed.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def signed_area(polygon: np.ndarray) -> float:
    """Shoelace area of a closed polygon, m²; positive for counter-clockwise vertices."""
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def as_ccw(polygon: np.ndarray) -> np.ndarray:
    """The polygon with counter-clockwise vertex order (a copy)."""
    polygon = np.asarray(polygon, dtype=float)
    return polygon.copy() if signed_area(polygon) >= 0 else polygon[::-1].copy()


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
        b[..., 0] - o[..., 0]
    )


def segments_intersect(
    p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray
) -> np.ndarray:
    """Whether segments p1-p2 and q1-q2 intersect (touching counts), broadcast over leading axes."""
    d1 = _cross(q1, q2, p1)
    d2 = _cross(q1, q2, p2)
    d3 = _cross(p1, p2, q1)
    d4 = _cross(p1, p2, q2)
    proper = (d1 * d2 < -_EPS) & (d3 * d4 < -_EPS)

    def on_segment(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
        within = (
            (np.minimum(a[..., 0], b[..., 0]) - 1e-12 <= c[..., 0])
            & (c[..., 0] <= np.maximum(a[..., 0], b[..., 0]) + 1e-12)
            & (np.minimum(a[..., 1], b[..., 1]) - 1e-12 <= c[..., 1])
            & (c[..., 1] <= np.maximum(a[..., 1], b[..., 1]) + 1e-12)
        )
        return (np.abs(d) <= _EPS) & within

    touching = (
        on_segment(q1, q2, p1, d1)
        | on_segment(q1, q2, p2, d2)
        | on_segment(p1, p2, q1, d3)
        | on_segment(p1, p2, q2, d4)
    )
    return proper | touching


def self_intersection(polygon: np.ndarray) -> tuple[int, int] | None:
    """Indices (i, j) of two non-adjacent edges that cross or touch, or None for a simple polygon.

    Edge ``i`` runs from vertex ``i`` to vertex ``i + 1`` (mod k). Repeated vertices count as
    touching edges.
    """
    k = len(polygon)
    starts = polygon
    ends = np.roll(polygon, -1, axis=0)
    i, j = np.triu_indices(k, 1)
    adjacent = (j == i + 1) | ((i == 0) & (j == k - 1))
    i, j = i[~adjacent], j[~adjacent]
    hit = segments_intersect(starts[i], ends[i], starts[j], ends[j])
    # Adjacent edges may only share their common vertex: a zero-length edge or a fold-back
    # (collinear overlap) is also invalid.
    lengths = np.linalg.norm(ends - starts, axis=1)
    if np.any(lengths <= 1e-12):
        e = int(np.argmax(lengths <= 1e-12))
        return (e, (e + 1) % k)
    prev = np.roll(np.arange(k), 1)
    t_prev = starts - starts[prev]
    t_next = ends - starts
    cross = t_prev[:, 0] * t_next[:, 1] - t_prev[:, 1] * t_next[:, 0]
    dot = np.einsum("ij,ij->i", t_prev, t_next)
    folded = (np.abs(cross) <= 1e-12 * lengths * lengths[prev]) & (dot < 0)
    if np.any(folded):
        v = int(np.argmax(folded))
        return (int(prev[v]), v)
    if np.any(hit):
        idx = int(np.argmax(hit))
        return (int(i[idx]), int(j[idx]))
    return None


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd test: which of (N, 2) points lie strictly inside a simple polygon. Returns (N,)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    px, py = points[:, 0:1], points[:, 1:2]
    straddle = (a[None, :, 1] > py) != (b[None, :, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[None, :, 0] + (py - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
            b[None, :, 1] - a[None, :, 1]
        )
    crossings = straddle & (px < x_cross)
    return (np.count_nonzero(crossings, axis=1) % 2) == 1


def polygons_overlap(first: np.ndarray, second: np.ndarray, clearance: float = 0.0) -> bool:
    """Whether two simple polygons overlap or come closer than ``clearance`` metres.

    Touching boundaries count as overlap when ``clearance`` is 0.
    """
    if clearance > 0.0 and polygon_distance(first, second) < clearance:
        return True
    a1, a2 = first, np.roll(first, -1, axis=0)
    b1, b2 = second, np.roll(second, -1, axis=0)
    if np.any(segments_intersect(a1[:, None], a2[:, None], b1[None, :], b2[None, :])):
        return True
    return bool(points_in_polygon(first[:1], second)[0] or points_in_polygon(second[:1], first)[0])


def point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from (N, 2) points to each of (S, 2)-(S, 2) segments: returns (N, S), metres."""
    ab = b - a
    ap = points[:, None, :] - a[None, :, :]
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), _EPS)
    t = np.clip(np.einsum("nsj,sj->ns", ap, ab) / denom, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


def polygon_distance(first: np.ndarray, second: np.ndarray) -> float:
    """Smallest boundary-to-boundary distance of two polygons, metres (0 if they overlap)."""
    if polygons_overlap(first, second):
        return 0.0
    d1 = point_segment_distance(first, second, np.roll(second, -1, axis=0)).min()
    d2 = point_segment_distance(second, first, np.roll(first, -1, axis=0)).min()
    return float(min(d1, d2))


def box(x_min: float, y_min: float, x_max: float, y_max: float) -> np.ndarray:
    """Axis-aligned rectangle as a (4, 2) counter-clockwise polygon."""
    return np.array([[x_min, y_min], [x_max, y_min], [x_max, y_max], [x_min, y_max]], dtype=float)


def regular_polygon(centre: tuple[float, float], radius: float, sides: int, phase: float = 0.0):
    """Regular polygon with ``sides`` vertices on a circle of ``radius`` metres, CCW, (sides, 2)."""
    angles = phase + 2.0 * np.pi * np.arange(sides) / sides
    return np.column_stack(
        [centre[0] + radius * np.cos(angles), centre[1] + radius * np.sin(angles)]
    )

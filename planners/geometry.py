"""Polygons to panels: validation, orientation, inflation, splitting and union boundaries.

All coordinates are world frame, metres. A polygon is a (k, 2) array of vertices, implicitly
closed, in either orientation on input and counter-clockwise (CCW) on output, so that the
panel normal ``n = (t_y, -t_x)`` of every edge points out of the body (spec §1).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.spatial

GEOMETRY_TOLERANCE_M = 1e-9
"""Distance below which two points or a point and a line count as coincident, metres."""

COVER_PROBE_OFFSET_M = 1e-8
"""How far off an edge piece its covering test is probed, metres (see :func:`boundary_pieces`)."""

MIN_PIECE_LENGTH_M = 1e-6
"""Edge pieces shorter than this are dropped from union boundaries, metres."""

_AREA_TOLERANCE_M2 = 1e-14


# ---------------------------------------------------------------------------------------------
# Validation and orientation
# ---------------------------------------------------------------------------------------------


def float_array(value: object, name: str) -> np.ndarray:
    """``value`` as a float array; a value that is not numeric or is ragged raises a
    ValueError that names ``name``."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be numeric coordinates, got {value!r} ({error})") from None


def as_points(points: object, name: str = "points") -> np.ndarray:
    """Validate and return points as a float (N, 2) array.

    Args:
        points: (N, 2) or (2,) coordinates, metres.
        name: argument name used in error messages.

    Raises:
        ValueError: wrong shape or non-finite values.
    """
    array = float_array(points, name)
    if array.ndim == 1 and array.shape == (2,):
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2) or (2,), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array[~np.isfinite(array).all(axis=1)]}")
    return array


def as_point(point: object, name: str = "point") -> np.ndarray:
    """Validate and return one point as a float (2,) array, metres."""
    array = float_array(point, name)
    if array.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got shape {array.shape}: {point!r}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {point!r}")
    return array


def signed_area(vertices: np.ndarray) -> float:
    """Shoelace area of a closed polygon, m²; positive for counter-clockwise vertices."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def normalise_polygon(vertices: object, name: str = "polygon") -> np.ndarray:
    """Validate a polygon and return it counter-clockwise, without repeated vertices.

    Consecutive duplicate vertices (including a closing vertex equal to the first) are dropped.

    Args:
        vertices: (k, 2) vertices in either orientation, metres.
        name: argument name used in error messages.

    Returns:
        (k', 2) float array, counter-clockwise, k' >= 3.

    Raises:
        ValueError: wrong shape, non-finite values, fewer than 3 distinct vertices, (near) zero
            area, or edges that cross or touch (not a simple polygon).
    """
    array = float_array(vertices, name)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"{name} must have shape (k, 2), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    step = np.linalg.norm(array - np.roll(array, 1, axis=0), axis=1)
    array = array[step > GEOMETRY_TOLERANCE_M] if len(array) > 1 else array
    if len(array) < 3:
        raise ValueError(
            f"{name} needs at least 3 distinct vertices, got {np.asarray(vertices).tolist()}"
        )
    area = signed_area(array)
    if abs(area) <= _AREA_TOLERANCE_M2:
        raise ValueError(f"{name} is degenerate (area {area:.3g} m²): {array.tolist()}")
    crossing = np.flatnonzero(_crossing_edge_pairs(array[None])[0])
    if len(crossing):
        first, second = _non_adjacent_edges(len(array))
        i, j = int(first[crossing[0]]), int(second[crossing[0]])
        raise ValueError(
            f"{name} is not a simple polygon: its edges {i} and {j} cross or touch: "
            f"{array.tolist()}"
        )
    return array.copy() if area > 0 else array[::-1].copy()


def normalise_polygons(polygons: Sequence[object], name: str = "polygons") -> list[np.ndarray]:
    """:func:`normalise_polygon` applied to each polygon (batched); errors name ``name[i]``.

    ``polygons`` may also be one (g, k, 2) array of g polygons of k vertices.
    """
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        raise ValueError(f"{name} must be a sequence of (k, 2) polygons, got one (k, 2) array")
    if isinstance(polygons, np.ndarray) and polygons.ndim == 3 and polygons.shape[2] == 2:
        whole = polygons.astype(float)
        arrays: list[np.ndarray] = list(whole)
        groups = {whole.shape[1]: np.arange(len(arrays))} if whole.shape[1] >= 3 else {}
        stacks = {whole.shape[1]: whole}
    else:
        arrays = [float_array(p, f"{name}[{i}]") for i, p in enumerate(polygons)]
        members: dict[int, list[int]] = {}
        for i, array in enumerate(arrays):
            if array.ndim == 2 and array.shape[1] == 2 and len(array) >= 3:
                members.setdefault(len(array), []).append(i)
        groups = {k: np.array(v) for k, v in members.items()}
        stacks = {k: np.stack([arrays[i] for i in v]) for k, v in members.items()}
    result: list[np.ndarray | None] = [None] * len(arrays)
    for size, rows in groups.items():
        stack = stacks[size]  # (g, k, 2)
        previous = np.roll(stack, 1, axis=1)
        step_ok = np.all(np.hypot(*(stack - previous).transpose(2, 0, 1)) > GEOMETRY_TOLERANCE_M, 1)
        x, y = stack[..., 0], stack[..., 1]
        area = 0.5 * np.einsum("gk,gk->g", x, np.roll(y, -1, axis=1)) - 0.5 * np.einsum(
            "gk,gk->g", np.roll(x, -1, axis=1), y
        )
        good = (
            step_ok & np.all(np.isfinite(stack), axis=(1, 2)) & (np.abs(area) > _AREA_TOLERANCE_M2)
        )
        if np.any(good) and size > 3:
            # A strictly convex polygon that winds once is simple: only the others are
            # searched for crossing edges.
            check = good & ~_strictly_convex_once(stack)
            if np.any(check):
                good[check] = ~_crossing_edge_pairs(stack[check]).any(axis=1)
        oriented = np.where((area > 0)[:, None, None], stack, stack[:, ::-1])
        for i, polygon in zip(rows[good].tolist(), oriented[good], strict=True):
            result[i] = polygon
    return [
        r if r is not None else normalise_polygon(arrays[i], f"{name}[{i}]")
        for i, r in enumerate(result)
    ]


def _strictly_convex_once(stack: np.ndarray) -> np.ndarray:
    """(g,) whether each polygon of ``stack`` (g, k, 2) turns the same way at every vertex,
    by a non-zero angle, and winds once round (exterior angles summing to ±2π): then no two
    of its edges cross or touch."""
    incoming = stack - np.roll(stack, 1, axis=1)
    outgoing = np.roll(stack, -1, axis=1) - stack
    cross = _cross2(incoming, outgoing)
    dot = np.einsum("gki,gki->gk", incoming, outgoing)
    same_sign = np.all(cross > 0.0, axis=1) | np.all(cross < 0.0, axis=1)
    winding = np.abs(np.arctan2(cross, dot).sum(axis=1))
    return same_sign & (np.abs(winding - 2.0 * math.pi) < 1e-6)


def edge_turns(vertices: np.ndarray) -> np.ndarray:
    """(k,) cross products of consecutive edges at each vertex (positive: left turn), m²."""
    incoming = vertices - np.roll(vertices, 1, axis=0)
    outgoing = np.roll(vertices, -1, axis=0) - vertices
    return incoming[:, 0] * outgoing[:, 1] - incoming[:, 1] * outgoing[:, 0]


def is_convex(vertices: np.ndarray) -> bool:
    """Whether a counter-clockwise polygon is convex (collinear vertices allowed)."""
    scale = float(np.max(np.ptp(vertices, axis=0))) ** 2
    return bool(np.all(edge_turns(vertices) >= -1e-12 * scale))


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def is_simple(vertices: np.ndarray) -> bool:
    """Whether a polygon has no two non-adjacent edges that cross or touch."""
    return not bool(_crossing_edge_pairs(np.asarray(vertices, dtype=float)[None])[0].any())


def segments_touch(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Whether segments p1-p2 and q1-q2 cross or touch; arrays (..., 2), result (...).

    A zero-length segment is a point, which touches a segment it lies on."""
    d = p2 - p1
    e = q2 - q1
    o1 = _cross2(d, q1 - p1)
    o2 = _cross2(d, q2 - p1)
    o3 = _cross2(e, p1 - q1)
    o4 = _cross2(e, p2 - q1)
    proper = (o1 * o2 < 0) & (o3 * o4 < 0)

    def within(a: np.ndarray, b: np.ndarray, c: np.ndarray, orientation: np.ndarray) -> np.ndarray:
        length = np.linalg.norm(b - a, axis=-1)
        # A zero-length segment is the point a.
        distance = np.where(
            length > 0.0,
            np.abs(orientation) / np.maximum(length, 1e-300),
            np.linalg.norm(c - a, axis=-1),
        )
        s = np.einsum("...i,...i->...", c - a, b - a) / np.maximum(length**2, 1e-300)
        slack = GEOMETRY_TOLERANCE_M / np.maximum(length, 1e-300)
        return (distance <= GEOMETRY_TOLERANCE_M) & (s >= -slack) & (s <= 1 + slack)

    touching = (
        within(p1, p2, q1, o1)
        | within(p1, p2, q2, o2)
        | within(q1, q2, p1, o3)
        | within(q1, q2, p2, o4)
    )
    return proper | touching


def _crossing_edge_pairs(stack: np.ndarray) -> np.ndarray:
    """(g, P) whether each pair of non-adjacent edges of polygons ``stack`` (g, k, 2) crosses or
    touches; the P pairs are those of :func:`_non_adjacent_edges`. A simple polygon has none."""
    first, second = _non_adjacent_edges(stack.shape[1])
    ends = np.roll(stack, -1, axis=1)
    return segments_touch(stack[:, first], ends[:, first], stack[:, second], ends[:, second])


def _non_adjacent_edges(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Edge index pairs (i, j), i < j, of a closed k-gon that share no vertex."""
    first, second = np.triu_indices(k, 2)
    keep = ~((first == 0) & (second == k - 1))
    return first[keep], second[keep]


# ---------------------------------------------------------------------------------------------
# Panels
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PanelArrays:
    """Straight panels with their geometry, world frame, metres.

    ``m`` is the number of panels. Panel ``j`` runs from ``starts[j]`` to ``ends[j]``; its
    normal ``normals[j] = (t_y, -t_x)`` points out of the body when bodies are CCW.
    """

    starts: np.ndarray
    """(m, 2) panel start points A, metres."""
    ends: np.ndarray
    """(m, 2) panel end points B, metres."""
    midpoints: np.ndarray
    """(m, 2) control points c = (A + B) / 2, metres."""
    tangents: np.ndarray
    """(m, 2) unit tangents t = (B - A) / L."""
    normals: np.ndarray
    """(m, 2) unit normals n = (t_y, -t_x), outward for CCW bodies."""
    lengths: np.ndarray
    """(m,) panel lengths L, metres."""
    body_index: np.ndarray
    """(m,) index of the body (input polygon) each panel lies on."""

    @property
    def count(self) -> int:
        """Number of panels m."""
        return len(self.lengths)

    def subset(self, index: np.ndarray) -> PanelArrays:
        """The panels selected by an integer or boolean index, in that order."""
        return PanelArrays(
            self.starts[index],
            self.ends[index],
            self.midpoints[index],
            self.tangents[index],
            self.normals[index],
            self.lengths[index],
            self.body_index[index],
        )


def panel_arrays(
    starts: np.ndarray, ends: np.ndarray, body_index: np.ndarray | None = None
) -> PanelArrays:
    """Panel geometry from start and end points.

    Args:
        starts: (m, 2) panel start points, metres.
        ends: (m, 2) panel end points, metres.
        body_index: (m,) body of each panel; zeros if omitted.

    Raises:
        ValueError: shapes differ, values are not finite, or a panel has zero length.
    """
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    ends = np.asarray(ends, dtype=float).reshape(-1, 2)
    if starts.shape != ends.shape:
        raise ValueError(f"starts {starts.shape} and ends {ends.shape} must have the same shape")
    if not (np.all(np.isfinite(starts)) and np.all(np.isfinite(ends))):
        raise ValueError("panel starts and ends must be finite")
    delta = ends - starts
    lengths = np.hypot(delta[:, 0], delta[:, 1])
    if np.any(lengths <= 0.0):
        bad = np.flatnonzero(lengths <= 0.0)
        raise ValueError(f"panels {bad.tolist()} have zero length")
    tangents = delta / lengths[:, None] if len(lengths) else delta
    normals = np.stack([tangents[:, 1], -tangents[:, 0]], axis=1)
    if body_index is None:
        body_index = np.zeros(len(lengths), dtype=int)
    body_index = np.asarray(body_index, dtype=int).reshape(-1)
    if body_index.shape != lengths.shape:
        raise ValueError(f"body_index must have shape {lengths.shape}, got {body_index.shape}")
    return PanelArrays(starts, ends, 0.5 * (starts + ends), tangents, normals, lengths, body_index)


def empty_panels() -> PanelArrays:
    """A panel set with no panels."""
    return panel_arrays(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=int))


def split_segments(
    starts: np.ndarray, ends: np.ndarray, max_panel_length: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut segments into equal panels no longer than ``max_panel_length``.

    Args:
        starts: (s, 2) segment starts, metres.
        ends: (s, 2) segment ends, metres.
        max_panel_length: longest panel allowed, metres; None keeps every segment whole.

    Returns:
        ``(panel_starts, panel_ends, parent)``: (m, 2), (m, 2) and the (m,) index of the
        segment each panel came from. Panels of one segment are consecutive, start to end.

    Raises:
        ValueError: ``max_panel_length`` is not a positive finite number.
    """
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    ends = np.asarray(ends, dtype=float).reshape(-1, 2)
    if max_panel_length is None:
        return starts, ends, np.arange(len(starts))
    max_panel_length = check_positive(max_panel_length, "max_panel_length")
    lengths = np.linalg.norm(ends - starts, axis=1)
    pieces = np.maximum(1, np.ceil(lengths / max_panel_length - 1e-12)).astype(int)
    parent = np.repeat(np.arange(len(starts)), pieces)
    first = np.cumsum(pieces) - pieces
    rank = np.arange(len(parent)) - first[parent]
    f0 = (rank / pieces[parent])[:, None]
    f1 = ((rank + 1) / pieces[parent])[:, None]
    delta = ends[parent] - starts[parent]
    return starts[parent] + f0 * delta, starts[parent] + f1 * delta, parent


def _float_number(value: object, name: str, expected: str) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {expected}, got {value!r}") from None


def check_positive(value: float, name: str) -> float:
    """``value`` as a float if it is finite and > 0, else ValueError naming ``name``."""
    number = _float_number(value, name, "a positive finite number")
    if not math.isfinite(number) or number <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return number


def check_non_negative(value: float, name: str) -> float:
    """``value`` as a float if it is finite and >= 0, else ValueError naming ``name``."""
    number = _float_number(value, name, "a non-negative finite number")
    if not math.isfinite(number) or number < 0.0:
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    return number


def segments_clear_of_bodies(
    starts: np.ndarray,
    ends: np.ndarray,
    polygons: Sequence[np.ndarray],
    ignore: np.ndarray,
    clearance: float | np.ndarray = 0.0,
) -> np.ndarray:
    """Whether each segment keeps farther than ``clearance`` from every body but one.

    Only bodies whose bounding box comes within the clearance of the segment's are measured,
    so the cost grows with the close pairs, not with segments times bodies.

    Args:
        starts, ends: (c, 2) segment end points, metres.
        polygons: CCW bodies (see :func:`normalise_polygon`), metres.
        ignore: (c,) body each segment may come close to or cross (-1 for none).
        clearance: distance to keep, metres, one for all or (c,); 0: the segment must not
            touch an edge of another body nor lie inside one.

    Returns:
        (c,) bool.
    """
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    ends = np.asarray(ends, dtype=float).reshape(-1, 2)
    ignore = np.asarray(ignore, dtype=int).reshape(-1)
    needed = np.broadcast_to(np.asarray(clearance, dtype=float), (len(starts),))
    clear = np.ones(len(starts), dtype=bool)
    if not polygons or len(starts) == 0:
        return clear
    n_bodies = len(polygons)
    boxes = np.concatenate(
        [
            bounding_boxes(polygons),
            np.concatenate([np.minimum(starts, ends), np.maximum(starts, ends)], axis=1),
        ]
    )
    pairs = overlapping_box_pairs(boxes, margin=0.5 * float(needed.max()))
    pairs = pairs[(pairs[:, 0] < n_bodies) & (pairs[:, 1] >= n_bodies)]
    segment, body = pairs[:, 1] - n_bodies, pairs[:, 0]
    keep = body != ignore[segment]
    segment, body = segment[keep], body[keep]
    distance = segment_body_distances(starts, ends, polygons, np.stack([segment, body], axis=1))
    close = distance <= needed[segment]
    clear[segment[close]] = False
    return clear


def segment_body_distances(
    starts: np.ndarray, ends: np.ndarray, polygons: Sequence[np.ndarray], pairs: np.ndarray
) -> np.ndarray:
    """Euclidean distance from segments to bodies for (segment, body) index pairs, metres.

    Args:
        starts, ends: (c, 2) segment end points, metres.
        polygons: CCW bodies (see :func:`normalise_polygon`), metres.
        pairs: (P, 2) ``(segment, body)`` indices.

    Returns:
        (P,) distances: 0 when the segment touches the body's edge or lies inside it.
    """
    pairs = np.asarray(pairs, dtype=int).reshape(-1, 2)
    if len(pairs) == 0:
        return np.zeros(0)
    # A segment is the two-vertex polygon start -> end -> start (its edges coincide, so it
    # contains no point), and the polygon distance measures it as it is.
    segments = [np.array([a, b]) for a, b in zip(starts, ends, strict=True)]
    return polygon_pair_distances(
        [*polygons, *segments], np.stack([pairs[:, 1], len(polygons) + pairs[:, 0]], axis=1)
    )


def _stack_polygons(polygons: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edges of CCW polygons: (E, 2) starts, (E, 2) ends, (E,) body index."""
    if not polygons:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=int)
    starts = np.concatenate(polygons)
    counts = np.array([len(p) for p in polygons])
    offsets = np.cumsum(counts) - counts
    body = np.repeat(np.arange(len(polygons)), counts)
    local = np.arange(len(starts)) - offsets[body]
    ends = starts[offsets[body] + (local + 1) % counts[body]]
    return starts, ends, body


def polygon_panels(
    polygons: Sequence[object], max_panel_length: float | None = None
) -> PanelArrays:
    """Panels on every edge of every polygon, with no clipping between bodies.

    Args:
        polygons: sequence of (k, 2) polygons, either orientation, metres.
        max_panel_length: longest panel, metres; None gives one panel per edge.

    Returns:
        Panels in polygon order, edges counter-clockwise; ``body_index`` is the polygon index.
    """
    polys = normalise_polygons(polygons)
    starts, ends, body = _stack_polygons(polys)
    starts, ends, parent = split_segments(starts, ends, max_panel_length)
    return panel_arrays(starts, ends, body[parent])


# ---------------------------------------------------------------------------------------------
# Inflation
# ---------------------------------------------------------------------------------------------


def inflate_polygon(
    vertices: object, radius: float, max_corner_angle: float = 0.5 * math.pi
) -> np.ndarray:
    """Grow a polygon by ``radius``: a polygonal superset of its Minkowski sum with a disc.

    Every edge moves out by ``radius`` along its normal. At a convex vertex the round arc of
    the exact Minkowski sum is replaced by ``s = ceil(turn / max_corner_angle)`` segments
    tangent to it (with one segment this is the mitred corner), so the result contains the
    exact offset and overshoots it by at most ``radius * (1 / cos(turn / (2 s)) - 1)`` at the
    corners. A rectangle stays a rectangle (4 panels) with the default corner angle.

    At a reflex vertex of a non-convex polygon the two offset edges are joined at their
    intersection, which is exact while ``radius`` is smaller than the local feature size
    (edge lengths and notch widths). If the offset polygon self-intersects, the radius is too
    large for this shape and a ValueError is raised; split the polygon into convex parts.

    Args:
        vertices: (k, 2) polygon, either orientation, metres.
        radius: offset distance >= 0, metres.
        max_corner_angle: largest turn covered by one corner segment, radians, in (0, π/2].

    Returns:
        (k', 2) counter-clockwise polygon, metres.
    """
    polygon = normalise_polygon(vertices, "vertices")
    radius = check_non_negative(radius, "radius")
    max_corner_angle = float(max_corner_angle)
    if not (0.0 < max_corner_angle <= 0.5 * math.pi):
        raise ValueError(f"max_corner_angle must be in (0, pi/2], got {max_corner_angle!r}")
    if radius == 0.0:
        return polygon
    # Collinear vertices would only add zero-turn corners; drop them first.
    scale = float(np.max(np.ptp(polygon, axis=0))) ** 2
    turns = edge_turns(polygon)
    polygon = polygon[np.abs(turns) > 1e-12 * scale]
    if len(polygon) < 3:
        raise ValueError(f"vertices are collinear: {np.asarray(vertices).tolist()}")
    convex = is_convex(polygon)
    edges = np.roll(polygon, -1, axis=0) - polygon
    tangents = edges / np.linalg.norm(edges, axis=1)[:, None]
    normals = np.stack([tangents[:, 1], -tangents[:, 0]], axis=1)
    n_in = np.roll(normals, 1, axis=0)  # normal of the edge arriving at vertex i
    n_out = normals
    turn = np.arctan2(_cross2(n_in, n_out), np.einsum("ij,ij->i", n_in, n_out))
    phi_in = np.arctan2(n_in[:, 1], n_in[:, 0])
    out: list[np.ndarray] = []
    for vertex, angle, start_angle, a, b in zip(polygon, turn, phi_in, n_in, n_out, strict=True):
        if angle > 1e-12:
            segments = max(1, math.ceil(angle / max_corner_angle - 1e-9))
            step = angle / segments
            directions = start_angle + (np.arange(segments) + 0.5) * step
            reach = radius / math.cos(0.5 * step)
            out.append(vertex + reach * np.stack([np.cos(directions), np.sin(directions)], 1))
        else:
            out.append((vertex + radius * (a + b) / (1.0 + float(a @ b)))[None, :])
    result = np.concatenate(out)
    if not convex and (signed_area(result) <= 0 or not is_simple(result)):
        raise ValueError(
            f"radius {radius} is too large for this non-convex polygon (the offset "
            "self-intersects); split it into convex parts"
        )
    return result


def inflate_polygons(
    polygons: Sequence[object],
    radius: float,
    max_corner_angle: float = 0.5 * math.pi,
    *,
    assume_normalised: bool = False,
) -> list[np.ndarray]:
    """:func:`inflate_polygon` for many polygons; convex ones with one segment per corner
    (every turn at most ``max_corner_angle``, e.g. rectangles) are done in one batch.

    ``assume_normalised``: the polygons are already valid and counter-clockwise (as
    :func:`normalise_polygons` returns them); skips validation. ``polygons`` may also be one
    (g, k, 2) array.
    """
    stacked = isinstance(polygons, np.ndarray) and polygons.ndim == 3
    polys = list(polygons) if assume_normalised else normalise_polygons(polygons)
    radius = check_non_negative(radius, "radius")
    if radius == 0.0:
        return polys
    result: list[np.ndarray | None] = [None] * len(polys)
    groups: dict[int, list[int]] = {}
    if stacked and assume_normalised and len(polys):
        groups[len(polys[0])] = list(range(len(polys)))
    else:
        for i, polygon in enumerate(polys):
            groups.setdefault(len(polygon), []).append(i)
    for members in groups.values():
        if stacked and assume_normalised:
            stack = np.asarray(polygons, dtype=float)
        else:
            stack = np.stack([polys[i] for i in members])  # (g, k, 2)
        edges = np.roll(stack, -1, axis=1) - stack
        tangents = edges / np.linalg.norm(edges, axis=2, keepdims=True)
        normals = np.stack([tangents[..., 1], -tangents[..., 0]], axis=2)
        n_in = np.roll(normals, 1, axis=1)
        turn = np.arctan2(_cross2(n_in, normals), np.einsum("gki,gki->gk", n_in, normals))
        simple = np.all((turn > 1e-9) & (turn <= max_corner_angle + 1e-12), axis=1)
        denominator = 1.0 + np.einsum("gki,gki->gk", n_in, normals)
        grown = stack + radius * (n_in + normals) / denominator[..., None]
        for i, polygon in zip(np.array(members)[simple].tolist(), grown[simple], strict=True):
            result[i] = polygon
    return [
        r if r is not None else inflate_polygon(polys[i], radius, max_corner_angle)
        for i, r in enumerate(result)
    ]


# ---------------------------------------------------------------------------------------------
# Point in polygon, bounding boxes, distances
# ---------------------------------------------------------------------------------------------


def _crossings(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Whether a rightward ray from each point crosses each edge; arrays broadcast, (...)."""
    x, y = points[..., 0], points[..., 1]
    x1, y1 = starts[..., 0], starts[..., 1]
    x2, y2 = ends[..., 0], ends[..., 1]
    straddles = (y1 > y) != (y2 > y)
    dy = np.where(straddles, y2 - y1, 1.0)
    x_cross = x1 + (y - y1) * (x2 - x1) / dy
    return straddles & (x < x_cross)


def points_in_polygon(points: object, vertices: object) -> np.ndarray:
    """Whether points lie inside a simple polygon (convex or not), by ray crossing parity.

    Args:
        points: (N, 2) query points, metres.
        vertices: (k, 2) simple polygon, either orientation, metres.

    Returns:
        (N,) bool. Points on the boundary may be reported either way.
    """
    pts = as_points(points, "points")
    polygon = normalise_polygon(vertices, "vertices")
    ends = np.roll(polygon, -1, axis=0)
    crossings = _crossings(pts[:, None, :], polygon[None, :, :], ends[None, :, :])
    return (np.count_nonzero(crossings, axis=1) % 2) == 1


def points_in_any_polygon(points: object, polygons: Sequence[object]) -> np.ndarray:
    """(N,) bool: whether each point lies inside at least one of the polygons."""
    pts = as_points(points, "points")
    inside = np.zeros(len(pts), dtype=bool)
    for polygon in polygons:
        inside |= points_in_polygon(pts, polygon)
    return inside


def vertex_means(polygons: Sequence[np.ndarray]) -> np.ndarray:
    """(B, 2) mean vertex of each polygon, metres."""
    if not len(polygons):
        return np.zeros((0, 2))
    counts = np.array([len(p) for p in polygons])
    sums = np.add.reduceat(np.concatenate(polygons), np.cumsum(counts) - counts, axis=0)
    return sums / counts[:, None]


def bounding_boxes(polygons: Sequence[np.ndarray]) -> np.ndarray:
    """(B, 4) boxes ``(x_min, y_min, x_max, y_max)`` of polygons, metres."""
    if not polygons:
        return np.zeros((0, 4))
    vertices = np.concatenate(polygons)
    counts = np.array([len(p) for p in polygons])
    offsets = np.cumsum(counts) - counts
    return np.concatenate(
        [
            np.minimum.reduceat(vertices, offsets, axis=0),
            np.maximum.reduceat(vertices, offsets, axis=0),
        ],
        axis=1,
    )


def overlapping_box_pairs(boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(P, 2) index pairs ``i < j`` of boxes that overlap after growing each by ``margin``.

    Sweep over x, so the cost grows with the number of boxes plus the pairs found.

    Args:
        boxes: (B, 4) boxes ``(x_min, y_min, x_max, y_max)``, metres.
        margin: growth of every box, metres.
    """
    n = len(boxes)
    if n < 2:
        return np.zeros((0, 2), dtype=int)
    lo = boxes[:, :2] - margin
    hi = boxes[:, 2:] + margin
    order = np.argsort(lo[:, 0], kind="stable")
    sorted_lo = lo[order, 0]
    stop = np.searchsorted(sorted_lo, hi[order, 0] + GEOMETRY_TOLERANCE_M, side="right")
    count = np.maximum(stop - np.arange(n) - 1, 0)
    first = np.repeat(np.arange(n), count)
    second = first + 1 + np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    i, j = order[first], order[second]
    keep = (lo[i, 1] <= hi[j, 1] + GEOMETRY_TOLERANCE_M) & (
        lo[j, 1] <= hi[i, 1] + GEOMETRY_TOLERANCE_M
    )
    pairs = np.sort(np.stack([i[keep], j[keep]], axis=1), axis=1)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def _edge_pair_table(
    counts: np.ndarray, offsets: np.ndarray, pairs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """All (edge of body a, edge of body b) index pairs for body pairs ``(a, b)``."""
    if len(pairs) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    a, b = pairs[:, 0], pairs[:, 1]
    sizes = counts[a] * counts[b]
    owner = np.repeat(np.arange(len(pairs)), sizes)
    local = np.arange(int(sizes.sum())) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    edge_a = offsets[a][owner] + local // counts[b][owner]
    edge_b = offsets[b][owner] + local % counts[b][owner]
    return edge_a, edge_b


def closest_points_on_segments(
    points: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distance from points to segments and the closest points on them (arrays broadcast).

    Args:
        points: (..., 2) points, metres.
        starts, ends: (..., 2) segment end points, metres (a zero-length segment is a point).

    Returns:
        ``(distance (...), closest (..., 2))``, metres.
    """
    delta = ends - starts
    length_sq = np.maximum(np.einsum("...i,...i->...", delta, delta), 1e-300)
    s = np.clip(np.einsum("...i,...i->...", points - starts, delta) / length_sq, 0.0, 1.0)
    closest = starts + s[..., None] * delta
    return np.linalg.norm(points - closest, axis=-1), closest


def _points_in_listed_polygons(
    points: np.ndarray,
    body: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    counts: np.ndarray,
    offsets: np.ndarray,
) -> np.ndarray:
    """(P,) whether ``points[i]`` lies inside polygon ``body[i]`` (edges stacked as in
    :func:`_stack_polygons`)."""
    per_pair = counts[body]
    owner = np.repeat(np.arange(len(points)), per_pair)
    local = np.arange(int(per_pair.sum())) - np.repeat(np.cumsum(per_pair) - per_pair, per_pair)
    edge = offsets[body][owner] + local
    crossings = _crossings(points[owner], starts[edge], ends[edge])
    return np.bincount(owner, weights=crossings, minlength=len(points)) % 2 == 1


def polygon_pair_distances(polygons: Sequence[np.ndarray], pairs: np.ndarray) -> np.ndarray:
    """Distance between polygons for index pairs; 0 where they touch or overlap.

    Args:
        polygons: CCW polygons (see :func:`normalise_polygon`), metres.
        pairs: (P, 2) polygon index pairs.

    Returns:
        (P,) distances, metres.
    """
    pairs = np.asarray(pairs, dtype=int).reshape(-1, 2)
    if len(pairs) == 0:
        return np.zeros(0)
    starts, ends, _ = _stack_polygons(polygons)
    counts = np.array([len(p) for p in polygons])
    offsets = np.cumsum(counts) - counts
    edge_a, edge_b = _edge_pair_table(counts, offsets, pairs)
    owner = np.repeat(np.arange(len(pairs)), counts[pairs[:, 0]] * counts[pairs[:, 1]])
    distance = np.minimum(
        closest_points_on_segments(starts[edge_a], starts[edge_b], ends[edge_b])[0],
        closest_points_on_segments(starts[edge_b], starts[edge_a], ends[edge_a])[0],
    )
    touching = segments_touch(starts[edge_a], ends[edge_a], starts[edge_b], ends[edge_b])
    distance = np.where(touching, 0.0, distance)
    result = np.full(len(pairs), np.inf)
    np.minimum.at(result, owner, distance)
    # One polygon entirely inside the other: no edges meet, but the distance is zero.
    apart = np.flatnonzero(result > 0)
    if len(apart):
        a, b = pairs[apart, 0], pairs[apart, 1]
        first_a = np.array([polygons[i][0] for i in a])
        first_b = np.array([polygons[i][0] for i in b])
        inside = _points_in_listed_polygons(first_a, b, starts, ends, counts, offsets)
        inside |= _points_in_listed_polygons(first_b, a, starts, ends, counts, offsets)
        result[apart[inside]] = 0.0
    return result


def grow_close_bodies(
    polygons: Sequence[object],
    gap: float,
    growth: float | None = None,
    *,
    assume_normalised: bool = False,
) -> tuple[list[np.ndarray], np.ndarray]:
    """Grow bodies that are closer than ``gap`` to another body so that the pair overlaps.

    Nearly touching facing panels make the panel system near-singular (condition ~ 1/gap,
    spec §3 fix 3). Every body whose distance to some other body is in ``(0, gap)`` is
    inflated by ``growth`` (default ``gap``, so the pair then overlaps by at least ``gap``).
    Bodies that already touch or overlap are left alone: the union boundary removes their
    shared parts. This is one pass; growth can bring a third body within ``gap`` of a grown one,
    and that new pair is not grown again.

    Args:
        polygons: bodies, (k, 2) each, either orientation, metres.
        gap: distance threshold, metres (>= 0; 0 grows nothing).
        growth: inflation radius for the grown bodies, metres; default ``gap``.
        assume_normalised: the polygons are already valid and counter-clockwise (as
            :func:`normalise_polygons` returns them); skips validation.

    Returns:
        ``(bodies, grown)``: the CCW polygons (grown where needed) and a (B,) bool mask.
    """
    polys = list(polygons) if assume_normalised else normalise_polygons(polygons)
    gap = check_non_negative(gap, "gap")
    growth = gap if growth is None else check_non_negative(growth, "growth")
    grown = np.zeros(len(polys), dtype=bool)
    if gap == 0.0 or growth == 0.0 or len(polys) < 2:
        return polys, grown
    pairs = overlapping_box_pairs(bounding_boxes(polys), margin=0.5 * gap)
    distances = polygon_pair_distances(polys, pairs)
    close = pairs[(distances > 0.0) & (distances < gap)]
    grown[close.ravel()] = True
    inflated = inflate_polygons(
        [p for p, g in zip(polys, grown, strict=True) if g], growth, assume_normalised=True
    )
    result = list(polys)
    for i, body in zip(np.flatnonzero(grown), inflated, strict=True):
        result[i] = body
    return result, grown


# ---------------------------------------------------------------------------------------------
# Union boundary
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BoundaryPieces:
    """Every edge of a set of bodies cut where other bodies' boundaries cross it.

    A piece is covered by a body when it lies inside that body; the pieces covered by no
    body form the boundary of the union. ``p`` pieces, ``q`` (piece, covering body) pairs.
    Arrays are world frame, metres.
    """

    starts: np.ndarray
    """(p, 2) piece start points, in the edge's direction (CCW round its body)."""
    ends: np.ndarray
    """(p, 2) piece end points."""
    body_index: np.ndarray
    """(p,) body the piece's edge belongs to."""
    edge_index: np.ndarray
    """(p,) edge (over all bodies, in polygon order) the piece lies on."""
    cover_piece: np.ndarray
    """(q,) piece of each covering pair, sorted."""
    cover_body: np.ndarray
    """(q,) covering body of each pair."""

    @property
    def count(self) -> int:
        """Number of pieces p."""
        return len(self.body_index)

    @property
    def cover_count(self) -> np.ndarray:
        """(p,) number of bodies covering each piece."""
        return np.bincount(self.cover_piece, minlength=self.count)

    @property
    def sole_cover(self) -> np.ndarray:
        """(p,) the one body covering each piece, -1 where zero or several bodies cover it."""
        result = np.full(self.count, -1)
        single = self.cover_count == 1
        mask = single[self.cover_piece]
        result[self.cover_piece[mask]] = self.cover_body[mask]
        return result

    def of_bodies(self, keep: np.ndarray, edge_counts: np.ndarray) -> BoundaryPieces:
        """The pieces of the bodies ``keep`` (sorted indices) as if the others were absent,
        bodies renumbered in order: the other bodies' pieces and coverings go, the cuts they made
        in the kept bodies' edges stay (a finer partition of the same boundary).

        Args:
            keep: (K,) sorted indices of the bodies kept.
            edge_counts: (B,) edge count of every body (for the edge numbering).
        """
        count = len(edge_counts)
        remap = np.full(count, -1)
        remap[keep] = np.arange(len(keep))
        kept = np.flatnonzero(remap[self.body_index] >= 0)
        piece_remap = np.full(self.count, -1)
        piece_remap[kept] = np.arange(len(kept))
        dropped = np.where(remap >= 0, 0, np.asarray(edge_counts, dtype=int))
        dropped_before = np.cumsum(dropped) - dropped  # edges of left-out bodies before each
        body = self.body_index[kept]
        pairs = (piece_remap[self.cover_piece] >= 0) & (remap[self.cover_body] >= 0)
        return BoundaryPieces(
            starts=self.starts[kept],
            ends=self.ends[kept],
            body_index=remap[body],
            edge_index=self.edge_index[kept] - dropped_before[body],
            cover_piece=piece_remap[self.cover_piece[pairs]],
            cover_body=remap[self.cover_body[pairs]],
        )

    def panels(self, index: np.ndarray, max_panel_length: float | None = None) -> PanelArrays:
        """Panels on the selected pieces (integer or bool index), split to bounded length."""
        starts, ends, parent = split_segments(
            self.starts[index], self.ends[index], max_panel_length
        )
        return panel_arrays(starts, ends, self.body_index[index][parent])


def boundary_pieces(
    polygons: Sequence[object],
    min_piece_length: float = MIN_PIECE_LENGTH_M,
    *,
    assume_normalised: bool = False,
) -> BoundaryPieces:
    """Cut every edge where other bodies' boundaries cross or touch it and find its coverers.

    Breakpoints are proper crossings with other bodies' edges plus other bodies' vertices lying
    on the edge (this handles collinear overlaps and T-junctions). Pieces shorter than
    ``min_piece_length`` are dropped.

    A piece with midpoint ``q`` and outward normal ``n`` on body ``b`` is covered by body
    ``c`` when ``q + ε n`` is inside ``c``, or ``c < b`` and ``q - ε n`` is inside ``c``
    (``ε`` = :data:`COVER_PROBE_OFFSET_M`). So pieces strictly inside ``c`` are covered, faces
    pressed together are both covered (the contact is not on the union boundary), and of two
    coincident faces on the same side only the one of the lower-numbered body survives.

    Args:
        polygons: bodies, (k, 2) each, either orientation, simple, metres.
        min_piece_length: shortest piece kept, metres.
        assume_normalised: the polygons are already valid and counter-clockwise (as
            :func:`normalise_polygons` returns them); skips validation.

    Returns:
        The pieces, edge by edge in polygon order, each edge from start to end.
    """
    polys = list(polygons) if assume_normalised else normalise_polygons(polygons)
    min_piece_length = check_non_negative(min_piece_length, "min_piece_length")
    starts, ends, edge_body = _stack_polygons(polys)
    n_edges = len(starts)
    counts = np.array([len(p) for p in polys], dtype=int)
    offsets = np.cumsum(counts) - counts
    boxes = bounding_boxes(polys)
    body_pairs = overlapping_box_pairs(boxes)

    # Breakpoints (edge, t) from every pair of edges of overlapping bodies.
    edge_a, edge_b = _edge_pair_table(counts, offsets, body_pairs)
    cut_edges, cut_params = _edge_cuts(starts, ends, edge_a, edge_b)
    all_edges = np.concatenate([np.arange(n_edges), np.arange(n_edges), cut_edges])
    all_params = np.concatenate([np.zeros(n_edges), np.ones(n_edges), cut_params])
    order = np.lexsort((all_params, all_edges))
    all_edges, all_params = all_edges[order], all_params[order]
    same = all_edges[1:] == all_edges[:-1]
    piece_edge = all_edges[:-1][same]
    t0 = all_params[:-1][same]
    t1 = all_params[1:][same]
    delta = ends - starts
    edge_length = np.linalg.norm(delta, axis=1)
    keep = (t1 - t0) * edge_length[piece_edge] > min_piece_length
    piece_edge, t0, t1 = piece_edge[keep], t0[keep], t1[keep]
    piece_start = starts[piece_edge] + t0[:, None] * delta[piece_edge]
    piece_end = starts[piece_edge] + t1[:, None] * delta[piece_edge]
    piece_body = edge_body[piece_edge]

    # Covering test against every other body whose box overlaps the piece's body.
    cover_piece, cover_body = _covering_pairs(
        polys, starts, ends, counts, offsets, body_pairs, piece_start, piece_end, piece_body
    )
    return BoundaryPieces(piece_start, piece_end, piece_body, piece_edge, cover_piece, cover_body)


def _edge_cuts(
    starts: np.ndarray, ends: np.ndarray, edge_a: np.ndarray, edge_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Breakpoints (edge, parameter in (0, 1)) where edges of ``edge_b`` cross ``edge_a``
    and vice versa."""
    if len(edge_a) == 0:
        return np.zeros(0, dtype=int), np.zeros(0)
    p, q = starts[edge_a], ends[edge_a]
    r, s = starts[edge_b], ends[edge_b]
    d1, d2 = q - p, s - r
    len1 = np.linalg.norm(d1, axis=1)
    len2 = np.linalg.norm(d2, axis=1)
    denom = _cross2(d1, d2)
    w = r - p
    proper = np.abs(denom) > 1e-12 * len1 * len2
    safe = np.where(proper, denom, 1.0)
    t = _cross2(w, d2) / safe
    u = _cross2(w, d1) / safe
    slack1 = GEOMETRY_TOLERANCE_M / len1
    slack2 = GEOMETRY_TOLERANCE_M / len2
    hit = proper & (t >= -slack1) & (t <= 1 + slack1) & (u >= -slack2) & (u <= 1 + slack2)
    edges = [edge_a[hit], edge_b[hit]]
    params = [t[hit], u[hit]]
    # Vertices of one edge lying on the other (collinear overlaps, T-junctions).
    for base, direction, other_pt, length, idx in (
        (p, d1, r, len1, edge_a),
        (p, d1, s, len1, edge_a),
        (r, d2, p, len2, edge_b),
        (r, d2, q, len2, edge_b),
    ):
        offset = other_pt - base
        along = np.einsum("ij,ij->i", offset, direction) / length**2
        off_line = np.abs(_cross2(direction, offset)) / length
        on = (off_line <= GEOMETRY_TOLERANCE_M) & (along > 0.0) & (along < 1.0)
        edges.append(idx[on])
        params.append(along[on])
    cut_edges = np.concatenate(edges)
    cut_params = np.clip(np.concatenate(params), 0.0, 1.0)
    return cut_edges, cut_params


def _covering_pairs(
    polys: Sequence[np.ndarray],
    starts: np.ndarray,
    ends: np.ndarray,
    counts: np.ndarray,
    offsets: np.ndarray,
    body_pairs: np.ndarray,
    piece_start: np.ndarray,
    piece_end: np.ndarray,
    piece_body: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(piece, body) pairs where the body covers the piece (rule in :func:`boundary_pieces`)."""
    n_bodies = len(polys)
    if len(body_pairs) == 0 or len(piece_body) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    # Candidate bodies per body, as CSR over ordered pairs.
    ordered = np.concatenate([body_pairs, body_pairs[:, ::-1]])
    ordered = ordered[np.lexsort((ordered[:, 1], ordered[:, 0]))]
    cand_count = np.bincount(ordered[:, 0], minlength=n_bodies)
    cand_offset = np.cumsum(cand_count) - cand_count
    # (piece, candidate) pairs.
    per_piece = cand_count[piece_body]
    pair_piece = np.repeat(np.arange(len(piece_body)), per_piece)
    rank = np.arange(int(per_piece.sum())) - np.repeat(np.cumsum(per_piece) - per_piece, per_piece)
    pair_body = ordered[cand_offset[piece_body][pair_piece] + rank, 1]
    if len(pair_piece) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    delta = piece_end - piece_start
    tangent = delta / np.linalg.norm(delta, axis=1)[:, None]
    normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
    mid = 0.5 * (piece_start + piece_end)
    probe_out = mid + COVER_PROBE_OFFSET_M * normal
    probe_in = mid - COVER_PROBE_OFFSET_M * normal
    # (pair, edge of candidate body) expansion for the crossing-parity test.
    per_pair = counts[pair_body]
    owner = np.repeat(np.arange(len(pair_piece)), per_pair)
    local = np.arange(int(per_pair.sum())) - np.repeat(np.cumsum(per_pair) - per_pair, per_pair)
    edge = offsets[pair_body][owner] + local
    piece_of = pair_piece[owner]
    out_cross = _crossings(probe_out[piece_of], starts[edge], ends[edge])
    in_cross = _crossings(probe_in[piece_of], starts[edge], ends[edge])
    inside_out = np.bincount(owner, weights=out_cross, minlength=len(pair_piece)) % 2 == 1
    inside_in = np.bincount(owner, weights=in_cross, minlength=len(pair_piece)) % 2 == 1
    covered = inside_out | ((pair_body < piece_body[pair_piece]) & inside_in)
    return pair_piece[covered], pair_body[covered]


def union_boundary_panels(
    polygons: Sequence[object], max_panel_length: float | None = None
) -> PanelArrays:
    """Panels on the boundary of the union of (possibly overlapping) bodies.

    Each edge is clipped against the other bodies and only its parts outside all of them are
    kept (spec §3 fix 3); see :func:`boundary_pieces` for touching and coincident faces. An edge
    that no other body touches stays one panel (before ``max_panel_length`` splitting).

    Args:
        polygons: bodies, (k, 2) each, either orientation, simple, metres.
        max_panel_length: longest panel, metres; None keeps pieces whole.

    Returns:
        Panels with outward normals (pointing out of the union); ``body_index`` is the body.
    """
    pieces = boundary_pieces(polygons)
    return pieces.panels(pieces.cover_count == 0, max_panel_length)


_DENSE_BOX_TEST_PAIRS = 65536
"""Below this many point-box pairs, :func:`_points_in_boxes` tests all pairs at once."""


def _points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(point, box)`` with the point inside the (closed) box.

    Few pairs are tested densely; otherwise boxes no larger than twice the median size go into
    a k-d tree over their centres (a ball query with their largest half-diagonal finds every
    candidate) and the few larger ones are tested densely.
    """

    def dense(rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p, b = points[rows], boxes[cols]
        hit = (
            (p[:, None, 0] >= b[None, :, 0])
            & (p[:, None, 0] <= b[None, :, 2])
            & (p[:, None, 1] >= b[None, :, 1])
            & (p[:, None, 1] <= b[None, :, 3])
        )
        i, j = np.nonzero(hit)
        return rows[i], cols[j]

    all_points = np.arange(len(points))
    if len(points) * len(boxes) <= _DENSE_BOX_TEST_PAIRS:
        return dense(all_points, np.arange(len(boxes)))
    half = 0.5 * np.hypot(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    small = half <= 2.0 * np.median(half)
    large_points, large_boxes = dense(all_points, np.flatnonzero(~small))
    small_index = np.flatnonzero(small)
    centres = 0.5 * (boxes[small_index, :2] + boxes[small_index, 2:])
    tree = scipy.spatial.cKDTree(centres)
    reach = float(half[small_index].max()) + 1e-12
    # The k nearest centres within reach, k doubled until no point has more (fixed-size
    # arrays, cheaper than the ball query's lists).
    k = min(8, len(centres))
    while True:
        distance, found = tree.query(points, k=k, distance_upper_bound=reach)
        distance, found = distance.reshape(len(points), k), found.reshape(len(points), k)
        if k == len(centres) or not np.isfinite(distance[:, -1]).any():
            break
        k = min(2 * k, len(centres))
    rows, slot = np.nonzero(np.isfinite(distance))
    cols = small_index[found[rows, slot]]
    b = boxes[cols]
    p = points[rows]
    hit = (p[:, 0] >= b[:, 0]) & (p[:, 0] <= b[:, 2]) & (p[:, 1] >= b[:, 1]) & (p[:, 1] <= b[:, 3])
    point = np.concatenate([large_points, rows[hit]])
    box = np.concatenate([large_boxes, cols[hit]])
    order = np.lexsort((box, point))
    return point[order], box[order]


def containing_bodies(points: object, polygons: Sequence[np.ndarray]) -> np.ndarray:
    """(P, 2) pairs ``(point, body)`` such that the point lies inside the body.

    Bodies are tested only where their bounding box contains the point, so this scales with
    the number of close pairs. Points on a boundary may be reported either way.

    Args:
        points: (N, 2) points, metres.
        polygons: CCW polygons (see :func:`normalise_polygon`), metres.
    """
    pts = as_points(points, "points")
    if not polygons or len(pts) == 0:
        return np.zeros((0, 2), dtype=int)
    point, body = _points_in_boxes(pts, bounding_boxes(polygons))
    starts, ends, _ = _stack_polygons(polygons)
    counts = np.array([len(p) for p in polygons])
    offsets = np.cumsum(counts) - counts
    inside = _points_in_listed_polygons(pts[point], body, starts, ends, counts, offsets)
    return np.stack([point[inside], body[inside]], axis=1)


def nearest_points_on_panels(points: object, panels: PanelArrays) -> np.ndarray:
    """(N, 2) closest point on any of the panels to each point, metres (NaN without panels)."""
    pts = as_points(points, "points")
    if panels.count == 0:
        return np.full_like(pts, np.nan)
    distance, closest = closest_points_on_segments(pts[:, None, :], panels.starts, panels.ends)
    best = np.argmin(distance, axis=1)
    return closest[np.arange(len(pts)), best]


def region_gaps(
    positions: np.ndarray, regions: Sequence[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Distance from points to regions and the unit direction away from each.

    Args:
        positions: (c, 2) points, metres.
        regions: R CCW polygons, metres.

    Returns:
        ``(gap (c, R), away (c, R, 2))``: the distance to each region's boundary (0 inside it)
        and the unit vector from its nearest boundary point to the point (0 inside it).
    """
    c, r = len(positions), len(regions)
    point = np.repeat(np.arange(c), r)
    region = np.tile(np.arange(r), c)
    gap, away = _pair_gaps(positions, regions, point, region)
    return gap.reshape(c, r), away.reshape(c, r, 2)


def near_region_gaps(
    positions: np.ndarray, regions: Sequence[np.ndarray], reach: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The (point, region) pairs closer than ``reach``, with :func:`region_gaps`' distance and
    direction for each; only the pairs whose bounding boxes come that close are measured, so
    the cost grows with the number of close pairs.

    Args:
        positions: (c, 2) points, metres.
        regions: R CCW polygons, metres.
        reach: distance from a region's boundary within which a point is paired, metres.

    Returns:
        ``(point (P,), region (P,), gap (P,), away (P, 2))``: indices of the pairs (by point,
        then region), the distance from the point to the region's boundary (0 inside it) and
        the unit vector from the nearest boundary point to the point (0 inside it).
    """
    empty = np.zeros(0, dtype=int)
    if not regions or len(positions) == 0:
        return empty, empty, np.zeros(0), np.zeros((0, 2))
    boxes = bounding_boxes(regions)
    grown = np.concatenate([boxes[:, :2] - reach, boxes[:, 2:] + reach], axis=1)
    point, region = _points_in_boxes(positions, grown)
    if len(point) == 0:
        return empty, empty, np.zeros(0), np.zeros((0, 2))
    gap, away = _pair_gaps(positions, regions, point, region)
    keep = gap < reach
    point, region, gap, away = point[keep], region[keep], gap[keep], away[keep]
    order = np.lexsort((region, point))
    return point[order], region[order], gap[order], away[order]


def _pair_gaps(
    positions: np.ndarray, regions: Sequence[np.ndarray], point: np.ndarray, region: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`region_gaps`' ``(gap (P,), away (P, 2))`` of the pairs ``(point, region)`` (P,)
    alone; only the regions named are stacked."""
    if len(point) == 0:
        return np.zeros(0), np.zeros((0, 2))
    near, region = np.unique(region, return_inverse=True)  # region: index among ``near``
    starts, ends, _ = _stack_polygons([regions[r] for r in near])
    counts = np.array([len(regions[r]) for r in near])
    offsets = np.cumsum(counts) - counts
    # One row per (pair, edge of its region).
    sizes = counts[region]
    first = np.cumsum(sizes) - sizes
    pair = np.repeat(np.arange(len(point)), sizes)
    edge = offsets[region][pair] + np.arange(int(sizes.sum())) - np.repeat(first, sizes)
    distance, closest = closest_points_on_segments(positions[point][pair], starts[edge], ends[edge])
    gap = np.minimum.reduceat(distance, first)
    # The first edge of each pair at its minimum distance gives the nearest boundary point.
    at_min = np.flatnonzero(distance == gap[pair])
    nearest = at_min[np.r_[True, pair[at_min][1:] != pair[at_min][:-1]]]
    away = (positions[point] - closest[nearest]) / np.maximum(gap, 1e-300)[:, None]
    inside = _points_in_listed_polygons(positions[point], region, starts, ends, counts, offsets)
    gap[inside] = 0.0
    away[inside] = 0.0
    return gap, away


def concatenate_panels(parts: Sequence[PanelArrays]) -> PanelArrays:
    """Panels of several sets, in order."""
    if not parts:
        return empty_panels()
    return PanelArrays(
        *(
            np.concatenate([getattr(p, f.name) for p in parts])
            for f in dataclasses.fields(PanelArrays)
        )
    )


def whole_edge_pieces(
    polygons: Sequence[object], *, assume_normalised: bool = False
) -> BoundaryPieces:
    """Every edge as one uncovered piece (panels on all edges, no clipping between bodies);
    ``assume_normalised`` skips validation of already CCW polygons."""
    polys = list(polygons) if assume_normalised else normalise_polygons(polygons)
    starts, ends, body = _stack_polygons(polys)
    empty = np.zeros(0, dtype=int)
    return BoundaryPieces(starts, ends, body, np.arange(len(starts)), empty, empty)

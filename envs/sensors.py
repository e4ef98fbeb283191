"""Lidar and neighbour observations computed from world state with vectorised numpy.

Geometry only: rays are cast against line segments taken from the same polygons the physics
uses (obstacles, walls, robot bodies), so what a robot sees is what it can collide with.
World frame, metres, radians, unless a docstring says robot frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np

_MAX_PAIRS_PER_CHUNK = 20000
"""Ray-segment pairs tested at once (a block's buffers take 32 bytes per pair). Ten robots with
32 rays in a walled room fit in one block; bigger problems are cast in blocks, so that the
buffers stay within the caches."""

_ANGLE_TOL = 1e-9
"""Angular slack, radians: a ray this close to a segment's end still hits it, so a ray through
a vertex shared by two edges never slips between them."""

_DEGENERATE_SIN = 1e-12
"""|sin| of the angle a segment subtends at the origin below which it is seen edge-on."""

_NEVER_SEEN_SIN = 2.0
"""A |sin| no computed angle reaches: as the edge-on threshold, it leaves a pair unseen."""

_HIT_SCALE = 1e6 / _ANGLE_TOL
"""Scale of the wedge tests, 1/metres: large enough that a hit's own range wins the minimum
of the tests (see ``_RayCaster``) for any range above a micrometre."""

_AT_VERTEX_M = 1e-12
"""An origin this close to a segment end is on the segment, metres (range 0)."""


def segments_from_polygons(
    polygons: Sequence[np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """Edges of closed polygons as line segments.

    Polygon ``p`` with ``k`` vertices contributes ``k`` consecutive segments, vertex ``i`` to
    vertex ``i + 1`` and the last back to the first, so an owner array for ``cast_rays`` is
    ``np.repeat(owner_ids, [len(p) for p in polygons])``.

    Args:
        polygons: sequence of (k, 2) vertex arrays (k >= 2), any orientation, metres.

    Returns:
        ``(starts, ends)``, each (S, 2) with ``S`` the total vertex count; (0, 2) if empty.

    Raises:
        ValueError: a polygon is not a finite (k, 2) array with k >= 2.
    """
    starts: list[np.ndarray] = []
    ends: list[np.ndarray] = []
    for index, polygon in enumerate(polygons):
        vertices = np.asarray(polygon, dtype=float)
        if vertices.ndim != 2 or vertices.shape[1] != 2 or vertices.shape[0] < 2:
            raise ValueError(
                f"polygons[{index}] must be a (k, 2) array with k >= 2, got shape {vertices.shape}"
            )
        if not np.all(np.isfinite(vertices)):
            raise ValueError(f"polygons[{index}] has non-finite vertices: {vertices.tolist()}")
        starts.append(vertices)
        ends.append(np.roll(vertices, -1, axis=0))
    if not starts:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(starts), np.concatenate(ends)


_WEDGE_OFFSET = _HIT_SCALE * _ANGLE_TOL
"""Constant term of the scaled wedge tests (see ``_RayCaster``)."""

_TABLE_ROWS = np.array([1, 3, 0, 2])
_TABLE_SIGNS = np.array([[-1.0], [1.0], [1.0], [-1.0]])
"""Rows of ``[starts | ends].T`` (start y, end y, start x, end x) and their signs in the order
of ``_segment_table``."""

_ORIGIN_TABLE = np.array([[0.0, 0.0, 1.0, -1.0], [-1.0, 1.0, 0.0, 0.0]])
"""``origin @ _ORIGIN_TABLE`` is a ray origin ``(x, y)`` in table form, ``-y, y, x, -x``."""


def _segment_table(seg_starts: np.ndarray, seg_ends: np.ndarray) -> np.ndarray:
    """(2, 2, S) segments as ``_RayCaster`` reads them, ``[[-start_y, end_y], [start_x,
    -end_x]]`` per segment, world frame, metres.

    A ray origin in the same form (``[[-y, y], [x, -x]]``) taken from it gives, per segment,
    ``[[-A_y, B_y], [A_x, -B_x]]`` with ``A``, ``B`` the segment's ends relative to the origin:
    row 0 holds the terms of the ray direction's x component in the wedge tests at ``A`` and at
    ``B`` (see ``_RayCaster``), row 1 those of its y component, and each row's sum is that
    component's term of ``1 / t``.
    """
    table = np.concatenate((seg_starts, seg_ends), axis=1).T[_TABLE_ROWS] * _TABLE_SIGNS
    return table.reshape(2, 2, -1)


def _rotate_rays(cos_sin: np.ndarray, ray_cos_sin: np.ndarray, ray_dirs: np.ndarray) -> None:
    """Write world-frame unit ray directions into rows 0 (dx) and 1 (dy) of the (3, n, R)
    ``ray_dirs``, by angle addition.

    Args:
        cos_sin: (2, n) cosine (row 0) and sine (row 1) of every robot's heading.
        ray_cos_sin: (2, R) cosine and sine of every ray's angle in the robot frame.
        ray_dirs: (3, n, R) output.
    """
    # products[i, j] = (cos h, sin h)[i] * (cos r, sin r)[j]
    products = cos_sin[:, None, :, None] * ray_cos_sin[None, :, None, :]
    np.subtract(products[0, 0], products[1, 1], out=ray_dirs[0])
    np.add(products[1, 0], products[0, 1], out=ray_dirs[1])


class _RayCaster:
    """Casts R rays from each of n origins against S segments, as often as asked.

    With ``A``, ``B`` a segment's ends relative to the ray origin and ``σ = sign(cross(A, B))``,
    the ray with unit direction ``d`` hits the segment iff ``d`` lies in the wedge from ``A`` to
    ``B``: ``cross(σ A/|A|, d) >= 0`` and ``cross(d, σ B/|B|) >= 0``; it then hits at
    ``t = cross(A, B) / cross(d, B - A)``. All three are linear in ``d``, so all rays cost one
    batch of small matrix products. The wedge tests come scaled by ``_HIT_SCALE`` and offset by
    the angular tolerance (through the constant third component of ``ray_dirs``), so taking the
    minimum with ``1 / t`` drops misses below zero and leaves hits unchanged. Pairs seen
    edge-on (the segment on a line through the origin, or the origin at one of its ends) go to
    an exact slow path.

    The caster holds every buffer a cast works in, and the views of them it reads and writes,
    so that a cast is a fixed sequence of numpy calls on whole arrays: at these sizes, making
    and slicing arrays costs more than the arithmetic. Callers write ``table`` and rows 0-1 of
    ``ray_dirs``, then call :meth:`cast`. A copy (``copy``, ``pickle``) is rebuilt with its own
    buffers.

    Args:
        n, n_rays, n_segments: number of origins, rays per origin and segments.
        max_range: the sensor's range, metres.
        keep: (n, S) bool, the (origin, segment) pairs to cast against, or None for all.
    """

    def __init__(
        self, n: int, n_rays: int, n_segments: int, max_range: float, keep: np.ndarray | None
    ) -> None:
        pairs = (n, n_segments)
        self._args = (n, n_rays, n_segments, max_range, keep)
        self.max_range = max_range
        self.keep = keep
        self.count = n * n_segments if keep is None else int(np.count_nonzero(keep))
        self.table = np.zeros((2, 2, n_segments))
        """(2, 2, S) segments, world frame, metres (see ``_segment_table``)."""
        self.ray_dirs = np.ones((3, n, n_rays))
        """(3, n, R) world-frame unit ray directions: rows dx, dy and 1."""
        self._empty = n == 0 or n_rays == 0 or n_segments == 0
        if self._empty:
            return
        # Constants in the shape of the pairs: numpy's per-call cost is lower for whole arrays
        # than for Python scalars. A pair not cast against is never seen (edge-on threshold).
        self._sin_tol = (
            np.full(pairs, _DEGENERATE_SIN)
            if keep is None
            else np.where(keep, _DEGENERATE_SIN, _NEVER_SEEN_SIN)
        )
        self._at_vertex = np.full(pairs, _AT_VERTEX_M)
        self._at_vertex_ends = np.full((2, *pairs), _AT_VERTEX_M)
        self._inf = np.full(pairs, np.inf)
        self._ones = np.ones(pairs)
        self._hit_scale = np.full(pairs, _HIT_SCALE)
        # Work buffers (each its own array: numpy checks outputs that share memory with an
        # input at some cost) and their views.
        self._origin = np.empty((n, 4))
        self._origin_table = self._origin.T.reshape(2, 2, n, 1)
        self._table_by_pair = self.table.reshape(2, 2, 1, n_segments)
        self._rel = np.empty((2, 2, *pairs))  # [[-Ay, By], [Ax, -Bx]] per pair
        self._rel_rows = tuple(self._rel.reshape(4, *pairs))
        self._squares = np.empty((2, 2, *pairs))
        self._square_rows = tuple(self._squares)
        self._lengths = np.empty((2, *pairs))  # |A|, |B|
        self._length_rows = tuple(self._lengths)
        self._clamped = np.empty((2, *pairs))
        self._clamped_rows = tuple(self._clamped)
        self._side_scale = np.empty((2, *pairs))  # σ H / |A|, σ H / |B|
        self._side_scale_rows = tuple(self._side_scale)
        self._subtended = np.empty(pairs)
        self._product = np.empty(pairs)
        self._magnitude = np.empty(pairs)
        self._shorter = np.empty(pairs)
        self._threshold = np.empty(pairs)
        self._inverse_area = np.empty(pairs)
        self._scale = np.empty(pairs)
        self._seen = np.empty(pairs, dtype=bool)
        self._off_vertex = np.empty(pairs, dtype=bool)
        # Coefficients of dx, dy and 1 (axis 0) in 1 / t (zero for pairs to skip) and in the
        # wedge tests at A and at B (axis 1).
        self._coefficients = np.empty((3, 3, *pairs))
        self._coefficients[2, 0] = 0.0
        self._coefficients[2, 1:] = _WEDGE_OFFSET
        self._x_inverse = self._coefficients[0, 0]
        self._y_inverse = self._coefficients[1, 0]
        self._wedges = self._coefficients[0:2, 1:3]
        self._inverse = np.empty((n, n_rays))  # best 1 / t per ray, then the range
        rays_per_block = min(n_rays, max(1, _MAX_PAIRS_PER_CHUNK // n_segments))
        robots_per_block = max(1, _MAX_PAIRS_PER_CHUNK // (rays_per_block * n_segments))
        self._blocks = [
            self._block(slice(r0, r0 + robots_per_block), slice(k0, k0 + rays_per_block))
            for r0 in range(0, n, robots_per_block)
            for k0 in range(0, n_rays, rays_per_block)
        ]

    def __reduce__(self) -> tuple:
        # Views do not survive pickling: rebuild the buffers, then restore the inputs.
        return (_restored_caster, (self._args, self.table, self.ray_dirs))

    def _block(self, robots: slice, rays: slice) -> tuple[np.ndarray, ...]:
        """Operands of one block of the ray tests (see ``_best_inverse_ranges``)."""
        coefficients = self._coefficients[:, :, robots].transpose(1, 2, 3, 0)
        ray_dirs = self.ray_dirs[:, robots, rays].transpose(1, 0, 2)
        c, n_segments, r = coefficients.shape[1], coefficients.shape[2], ray_dirs.shape[2]
        # tests[k, s, i, j]: test k of segment s for ray j of origin i.
        tests = np.empty((3, n_segments, c, r))
        # Per segment, 1 / t where hit; then a last row at 1 / max_range, the floor of the
        # result (ranges beyond max_range, and misses, read max_range).
        candidates = np.empty((n_segments + 1, c, r))
        candidates[-1] = 1.0 / self.max_range
        return (
            coefficients,
            ray_dirs,
            tests.transpose(0, 2, 1, 3),
            *tests,
            candidates[:-1],
            candidates,
            self._inverse[robots, rays],
        )

    def cast(self, origins: np.ndarray) -> np.ndarray:
        """(n, R) ranges in [0, max_range], metres, from (n, 2) world-frame ``origins``,
        metres, along ``ray_dirs`` against ``table``. The result is a buffer of the caster,
        overwritten by the next cast."""
        if self._empty:
            return np.full(self.ray_dirs.shape[1:], self.max_range)
        # Output arrays go as positional arguments where numpy allows: keywords cost more.
        subtended, product, threshold, seen = (
            self._subtended,
            self._product,
            self._threshold,
            self._seen,
        )
        lengths, inverse_area, scale = self._lengths, self._inverse_area, self._scale
        neg_ay, by, ax, neg_bx = self._rel_rows
        len_a, len_b = self._length_rows
        clamped_a, clamped_b = self._clamped_rows
        scale_a, scale_b = self._side_scale_rows
        np.matmul(origins, _ORIGIN_TABLE, self._origin)
        np.subtract(self._table_by_pair, self._origin_table, self._rel)
        np.multiply(self._rel, self._rel, self._squares)
        np.add(*self._square_rows, lengths)
        np.sqrt(lengths, lengths)
        np.multiply(ax, by, subtended)
        np.multiply(neg_ay, neg_bx, product)
        np.subtract(subtended, product, subtended)  # cross(A, B)
        # Seen unless edge-on; pairs not cast against are never seen.
        np.multiply(len_a, self._sin_tol, threshold)
        np.multiply(threshold, len_b, threshold)
        np.greater(np.abs(subtended, self._magnitude), threshold, seen)
        np.minimum(len_a, len_b, out=self._shorter)
        np.greater(self._shorter, self._at_vertex, self._off_vertex)
        np.logical_and(seen, self._off_vertex, seen)
        np.divide(self._ones, np.where(seen, subtended, self._inf), inverse_area)
        # σ H (any sign for pairs not seen: their 1 / t terms are zero, so they can never be
        # the best hit whatever their wedge tests, finite, give).
        np.copysign(self._hit_scale, subtended, scale)
        np.maximum(lengths, self._at_vertex_ends, out=self._clamped)
        np.divide(scale, clamped_a, scale_a)
        np.divide(scale, clamped_b, scale_b)
        # With d = (dx, dy, 1) and H = _HIT_SCALE:
        #   1 / t = cross(d, B - A) / cross(A, B) = ((By - Ay) dx - (Bx - Ax) dy) / cross(A, B)
        #   H (cross(σA/|A|, d) + tol) = (-H σ Ay/|A|,  H σ Ax/|A|, H tol) . d
        #   H (cross(d, σB/|B|) + tol) = ( H σ By/|B|, -H σ Bx/|B|, H tol) . d
        x_inverse, y_inverse = self._x_inverse, self._y_inverse
        np.add(neg_ay, by, x_inverse)
        np.multiply(x_inverse, inverse_area, x_inverse)
        np.add(ax, neg_bx, y_inverse)
        np.multiply(y_inverse, inverse_area, y_inverse)
        np.multiply(self._rel, self._side_scale, self._wedges)
        for block in self._blocks:
            _best_inverse_ranges(*block)
        inverse = self._inverse
        if np.count_nonzero(seen) != self.count:
            self._add_edge_on(inverse)
        return np.reciprocal(inverse, inverse)

    def _add_edge_on(self, inverse: np.ndarray) -> None:
        """Fold the exact ``1 / range`` of the pairs seen edge-on into ``inverse``."""
        edge_on = ~self._seen if self.keep is None else self.keep & ~self._seen
        robot_idx, seg_idx = np.nonzero(edge_on)
        pair = self._rel[:, :, robot_idx, seg_idx].reshape(4, -1)  # -Ay, By, Ax, -Bx
        edge_inverse = _edge_on_inverse_ranges(
            np.stack([pair[2], -pair[0]], axis=-1),
            np.stack([-pair[3], pair[1]], axis=-1),
            self.ray_dirs[:2, robot_idx].transpose(1, 2, 0),
        )
        np.maximum.at(inverse, robot_idx, edge_inverse)


def _restored_caster(args: tuple, table: np.ndarray, ray_dirs: np.ndarray) -> _RayCaster:
    """A ``_RayCaster`` built with ``args``, holding ``table`` and ``ray_dirs``."""
    caster = _RayCaster(*args)
    caster.table[...] = table
    caster.ray_dirs[...] = ray_dirs
    return caster


def _best_inverse_ranges(
    coefficients: np.ndarray,
    ray_dirs: np.ndarray,
    tests: np.ndarray,
    inverse_tests: np.ndarray,
    start_tests: np.ndarray,
    end_tests: np.ndarray,
    hits: np.ndarray,
    candidates: np.ndarray,
    out: np.ndarray,
) -> None:
    """Write into ``out`` the ``1 / range`` of the nearest segment hit along each ray of a
    block of c origins and r rays, at least ``1 / max_range``, 1/metres.

    Args:
        coefficients: (c, S, 3) per pair, the coefficients of ``(dx, dy, 1)`` in the three
            tests (see ``_RayCaster``) stacked on a leading axis: (3, c, S, 3).
        ray_dirs: (c, 3, r) unit ray directions, rows dx, dy and 1.
        tests: (3, c, S, r) buffer for the three tests; ``inverse_tests``, ``start_tests`` and
            ``end_tests`` are its (S, c, r) parts.
        hits: (S, c, r) the first rows of ``candidates``.
        candidates: (S + 1, c, r) buffer whose last row is ``1 / max_range``.
        out: (c, r) output.
    """
    np.matmul(coefficients, ray_dirs, tests)
    np.minimum(inverse_tests, start_tests, out=hits)
    np.minimum(hits, end_tests, out=hits)
    np.maximum.reduce(candidates, 0, None, out)


def _edge_on_inverse_ranges(
    rel_start: np.ndarray, rel_end: np.ndarray, ray_dirs: np.ndarray
) -> np.ndarray:
    """``1 / range`` to P segments that lie on a line through their ray origin.

    Args:
        rel_start, rel_end: (P, 2) segment ends relative to the origin, metres.
        ray_dirs: (P, R, 2) unit ray directions from that origin.

    Returns:
        (P, R): inf for every ray if the origin is on the segment (range 0); else one over the
        distance to the nearer end for rays pointing along the segment, 0 for the others.
    """
    len_start = np.hypot(rel_start[:, 0], rel_start[:, 1])
    len_end = np.hypot(rel_end[:, 0], rel_end[:, 1])
    contains_origin = (np.einsum("pi,pi->p", rel_start, rel_end) <= 0.0) | (
        np.minimum(len_start, len_end) <= _AT_VERTEX_M
    )
    # Away from the origin the whole segment lies in the direction of its nearer end.
    nearer = np.where((len_start <= len_end)[:, None], rel_start, rel_end)
    near_len = np.minimum(len_start, len_end)
    unit = np.divide(
        nearer, near_len[:, None], out=np.zeros_like(nearer), where=~contains_origin[:, None]
    )
    sin = unit[:, None, 0] * ray_dirs[..., 1] - unit[:, None, 1] * ray_dirs[..., 0]
    cos = unit[:, None, 0] * ray_dirs[..., 0] + unit[:, None, 1] * ray_dirs[..., 1]
    aligned = (np.abs(sin) <= _ANGLE_TOL) & (cos > 0.0)
    inverse = np.divide(1.0, near_len, out=np.full_like(near_len, np.inf), where=~contains_origin)
    return np.where(aligned | contains_origin[:, None], inverse[:, None], 0.0)


def _check_finite(**arrays: np.ndarray) -> None:
    if math.isfinite(sum(float(a.sum()) for a in arrays.values())):
        return
    for name, arr in arrays.items():
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite, got {arr.tolist()}")


def _validated_segments(
    n: int,
    seg_starts: np.ndarray,
    seg_ends: np.ndarray,
    max_range: float,
    seg_owner: np.ndarray | None,
    exclude_owner: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Check the segment and owner arguments; returns the segment table (see
    ``_segment_table``) and the (n, S) mask of pairs a robot casts against (or None: all)."""
    seg_starts = np.asarray(seg_starts, dtype=float)
    seg_ends = np.asarray(seg_ends, dtype=float)
    if seg_starts.ndim != 2 or seg_starts.shape[1] != 2:
        raise ValueError(f"seg_starts must have shape (S, 2), got {seg_starts.shape}")
    if seg_ends.shape != seg_starts.shape:
        raise ValueError(
            f"seg_ends must have the shape of seg_starts {seg_starts.shape}, got {seg_ends.shape}"
        )
    if not (
        isinstance(max_range, (int, float, np.floating, np.integer))
        and not isinstance(max_range, bool)
        and math.isfinite(max_range)
        and max_range > 0.0
    ):
        raise ValueError(f"max_range must be a positive finite number of metres, got {max_range}")
    _check_finite(seg_starts=seg_starts, seg_ends=seg_ends)
    n_segments = seg_starts.shape[0]
    if exclude_owner is not None and seg_owner is None:
        raise ValueError("exclude_owner needs seg_owner")
    if seg_owner is not None:
        seg_owner = np.asarray(seg_owner)
        if seg_owner.shape != (n_segments,) or not np.issubdtype(seg_owner.dtype, np.integer):
            raise ValueError(
                f"seg_owner must be an integer array of shape ({n_segments},), got "
                f"{seg_owner.dtype} {seg_owner.shape}"
            )
    keep = None
    if exclude_owner is not None:
        exclude_owner = np.asarray(exclude_owner)
        if exclude_owner.shape != (n,) or not np.issubdtype(exclude_owner.dtype, np.integer):
            raise ValueError(
                f"exclude_owner must be an integer array of shape ({n},), got "
                f"{exclude_owner.dtype} {exclude_owner.shape}"
            )
        keep = exclude_owner[:, None] != seg_owner[None, :]
    return _segment_table(seg_starts, seg_ends), keep


def cast_rays(
    origins: np.ndarray,
    angles: np.ndarray,
    seg_starts: np.ndarray,
    seg_ends: np.ndarray,
    max_range: float,
    seg_owner: np.ndarray | None = None,
    exclude_owner: np.ndarray | None = None,
) -> np.ndarray:
    """Range to the nearest segment along each ray.

    Args:
        origins: (n, 2) ray origins (one per robot), world frame, metres.
        angles: (n, R) ray directions, world frame, radians CCW from +x.
        seg_starts: (S, 2) segment start points, world frame, metres.
        seg_ends: (S, 2) segment end points, world frame, metres.
        max_range: the sensor's range, metres (> 0); returned where nothing is hit.
        seg_owner: (S,) integer id of the body each segment belongs to, or None.
        exclude_owner: (n,) integer id each robot ignores (its own body), or None. Needs
            ``seg_owner``; use an id no segment has (e.g. -1) to exclude nothing.

    Returns:
        (n, R) ranges in [0, max_range], metres. An origin on a segment (to about 1e-12 of
        its length) gives 0 on every ray; a ray through a vertex (to 1e-9 rad) hits it; a
        ray along a segment hits its nearer end. Ranges under a micrometre may read a
        micrometre.

    Raises:
        ValueError: a shape, ``max_range`` or owner argument is invalid, or an input is not
            finite.
    """
    origins = np.asarray(origins, dtype=float)
    angles = np.asarray(angles, dtype=float)
    if origins.ndim != 2 or origins.shape[1] != 2:
        raise ValueError(f"origins must have shape (n, 2), got {origins.shape}")
    n = origins.shape[0]
    if angles.ndim != 2 or angles.shape[0] != n:
        raise ValueError(f"angles must have shape ({n}, R), got {angles.shape}")
    _check_finite(origins=origins, angles=angles)
    table, keep = _validated_segments(n, seg_starts, seg_ends, max_range, seg_owner, exclude_owner)
    caster = _RayCaster(n, angles.shape[1], table.shape[2], float(max_range), keep)
    caster.table[...] = table
    caster.ray_dirs[0] = np.cos(angles)
    caster.ray_dirs[1] = np.sin(angles)
    return caster.cast(origins)


@dataclass(frozen=True)
class Lidar:
    """A planar lidar mounted at the robot centre.

    Ray angles are in the robot frame, CCW from the heading. With the full field of view ray
    ``k`` points at ``angle_offset_rad + 2π k / n_rays`` (ray 0 along the heading when the
    offset is 0); with a narrower one the rays are spread evenly from ``offset - fov/2`` to
    ``offset + fov/2``, both edges included.
    """

    n_rays: int
    """Number of rays, >= 1."""
    max_range_m: float
    """Maximum range, metres; reported when a ray hits nothing."""
    fov_rad: float = 2.0 * math.pi
    """Field of view, radians, in (0, 2π]."""
    angle_offset_rad: float = 0.0
    """Direction of the centre of the field of view (of ray 0 for a full circle), robot frame,
    radians CCW from the heading."""

    def __post_init__(self) -> None:
        if isinstance(self.n_rays, bool) or not isinstance(self.n_rays, (int, np.integer)):
            raise ValueError(f"n_rays must be an int, got {self.n_rays!r}")
        if self.n_rays < 1:
            raise ValueError(f"n_rays must be >= 1, got {self.n_rays}")
        if not (math.isfinite(self.max_range_m) and self.max_range_m > 0.0):
            raise ValueError(f"max_range_m must be positive and finite, got {self.max_range_m}")
        if not (0.0 < self.fov_rad <= 2.0 * math.pi + 1e-12):
            raise ValueError(f"fov_rad must be in (0, 2π], got {self.fov_rad}")
        if not math.isfinite(self.angle_offset_rad):
            raise ValueError(f"angle_offset_rad must be finite, got {self.angle_offset_rad}")

    @property
    def full_circle(self) -> bool:
        """Whether the rays cover the whole circle."""
        return self.fov_rad >= 2.0 * math.pi - 1e-12

    @property
    def ray_angles_rad(self) -> np.ndarray:
        """(n_rays,) ray directions in the robot frame, radians CCW from the heading."""
        if self.full_circle:
            return self.angle_offset_rad + 2.0 * math.pi * np.arange(self.n_rays) / self.n_rays
        if self.n_rays == 1:
            return np.array([self.angle_offset_rad])
        half = 0.5 * self.fov_rad
        return np.linspace(self.angle_offset_rad - half, self.angle_offset_rad + half, self.n_rays)

    @cached_property
    def _ray_cos_sin(self) -> np.ndarray:
        """(2, n_rays) cosines (row 0) and sines (row 1) of ``ray_angles_rad`` (read-only)."""
        angles = self.ray_angles_rad
        cos_sin = np.stack([np.cos(angles), np.sin(angles)])
        cos_sin.flags.writeable = False
        return cos_sin

    def scan(
        self,
        origins: np.ndarray,
        headings: np.ndarray,
        seg_starts: np.ndarray,
        seg_ends: np.ndarray,
        seg_owner: np.ndarray | None = None,
        exclude_owner: np.ndarray | None = None,
    ) -> np.ndarray:
        """Scan from every robot.

        Args:
            origins: (n, 2) sensor positions, world frame, metres.
            headings: (n,) robot headings, world frame, radians CCW from +x.
            seg_starts, seg_ends: (S, 2) segments, world frame, metres.
            seg_owner, exclude_owner: see ``cast_rays``.

        Returns:
            (n, n_rays) ranges, metres, in ray order (see the class docstring).
        """
        headings = np.asarray(headings, dtype=float)
        origins = np.asarray(origins, dtype=float)
        if origins.ndim != 2 or origins.shape[1] != 2:
            raise ValueError(f"origins must have shape (n, 2), got {origins.shape}")
        n = origins.shape[0]
        if headings.shape != (n,):
            raise ValueError(f"headings must have shape ({n},), got {headings.shape}")
        _check_finite(origins=origins, headings=headings)
        table, keep = _validated_segments(
            n, seg_starts, seg_ends, self.max_range_m, seg_owner, exclude_owner
        )
        caster = _RayCaster(n, self.n_rays, table.shape[2], self.max_range_m, keep)
        caster.table[...] = table
        _rotate_rays(
            np.stack([np.cos(headings), np.sin(headings)]), self._ray_cos_sin, caster.ray_dirs
        )
        return caster.cast(origins)


_FEW_ROBOTS = 10
"""Up to this many robots, neighbours are listed with plain Python floats (numpy's per-call
cost dominates there); the arithmetic is the same either way."""


def nearest_neighbours(
    positions: np.ndarray,
    velocities: np.ndarray,
    headings: np.ndarray,
    present: np.ndarray,
    k: int,
    max_distance: float = math.inf,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``k`` nearest other robots of every robot, in the observer's frame.

    A robot never lists itself; only robots with ``present`` set are listed, and only within
    ``max_distance`` (centre to centre, inclusive). Rows are computed for every observer,
    present or not. Neighbours are sorted by distance, ties by index.

    Args:
        positions: (n, 2) robot centres, world frame, metres.
        velocities: (n, 2) robot velocities, world frame, m/s.
        headings: (n,) robot headings, radians CCW from +x; robot frame x is the heading.
        present: (n,) bool, which robots can be observed.
        k: number of neighbour slots, >= 0.
        max_distance: listing radius, metres (> 0, may be inf).

    Returns:
        ``(rel_pos, rel_vel, mask)``: (n, k, 2) neighbour position minus own position and
        (n, k, 2) neighbour velocity minus own velocity, both rotated into the observer's
        frame (by -heading), and (n, k) bool marking filled slots. Empty slots are zero.

    Raises:
        ValueError: a shape, ``k`` or ``max_distance`` is invalid.
    """
    positions = np.asarray(positions, dtype=float)
    velocities = np.asarray(velocities, dtype=float)
    headings = np.asarray(headings, dtype=float)
    present = np.asarray(present)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions must have shape (n, 2), got {positions.shape}")
    n = positions.shape[0]
    if velocities.shape != (n, 2):
        raise ValueError(f"velocities must have shape ({n}, 2), got {velocities.shape}")
    if headings.shape != (n,):
        raise ValueError(f"headings must have shape ({n},), got {headings.shape}")
    if present.shape != (n,) or present.dtype != bool:
        raise ValueError(
            f"present must be a bool array of shape ({n},), got {present.dtype} {present.shape}"
        )
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise ValueError(f"k must be a non-negative int, got {k!r}")
    if not (max_distance > 0.0):
        raise ValueError(f"max_distance must be > 0 metres, got {max_distance}")
    cos_sin = np.stack([np.cos(headings), np.sin(headings)])
    slots = _neighbour_slots(positions, velocities, cos_sin, present, int(k), max_distance)
    return (
        np.ascontiguousarray(slots[..., 0:2]),
        np.ascontiguousarray(slots[..., 2:4]),
        slots[..., 4] != 0.0,
    )


def _neighbour_slots(
    positions: np.ndarray,
    velocities: np.ndarray,
    cos_sin: np.ndarray,
    present: np.ndarray,
    k: int,
    max_distance: float,
) -> np.ndarray:
    """``nearest_neighbours`` on validated input, as one (n, k, 5) array: per slot the
    relative position (2, robot frame, metres), relative velocity (2, robot frame, m/s) and 1.0
    if filled (all zero if not). ``cos_sin`` is (2, n): cosine and sine of every heading."""
    n = positions.shape[0]
    if n == 0 or k == 0:
        return np.zeros((n, k, 5))
    if n <= _FEW_ROBOTS:
        return _few_neighbour_slots(positions, velocities, cos_sin, present, k, max_distance)
    offsets = positions[None, :, :] - positions[:, None, :]  # (n, n, 2): j relative to i
    distances = np.hypot(offsets[..., 0], offsets[..., 1])
    eligible = present[None, :] & ~np.eye(n, dtype=bool) & (distances <= max_distance)
    keyed = np.where(eligible, distances, np.inf)
    order = np.argsort(keyed, axis=1, kind="stable")[:, :k]  # (n, min(k, n))
    rows = np.arange(n)[:, None]
    filled = np.isfinite(keyed[rows, order])
    cos, sin = cos_sin[0][:, None], cos_sin[1][:, None]

    def to_robot_frame(world: np.ndarray) -> np.ndarray:
        x, y = world[..., 0], world[..., 1]
        return np.stack([cos * x + sin * y, -sin * x + cos * y], axis=-1)

    slots = np.zeros((n, k, 5))
    listed = slots[:, : order.shape[1]]
    listed[..., 0:2] = np.where(filled[..., None], to_robot_frame(offsets[rows, order]), 0.0)
    relative_velocities = velocities[order] - velocities[:, None, :]
    listed[..., 2:4] = np.where(filled[..., None], to_robot_frame(relative_velocities), 0.0)
    listed[..., 4] = filled
    return slots


@cache
def _index_pairs(n: int) -> tuple[tuple[int, int], ...]:
    """Every ``(i, j)`` with ``0 <= i < j < n``, in order."""
    return tuple((i, j) for i in range(n) for j in range(i + 1, n))


def _few_neighbour_slots(
    positions: np.ndarray,
    velocities: np.ndarray,
    cos_sin: np.ndarray,
    present: np.ndarray,
    k: int,
    max_distance: float,
) -> np.ndarray:
    """``_neighbour_slots`` with Python floats (the same arithmetic, so the same result)."""
    n = len(positions)
    points, velocity_rows, is_present = positions.tolist(), velocities.tolist(), present.tolist()
    # Distances from i to j for i < j: that from j to i, of the negated offset, is the same.
    pairs = _index_pairs(n)
    dx = [points[j][0] - points[i][0] for i, j in pairs]
    dy = [points[j][1] - points[i][1] for i, j in pairs]
    distances = np.hypot(dx, dy).tolist()
    candidates: list[list[tuple[float, int]]] = [[] for _ in range(n)]
    for (i, j), distance in zip(pairs, distances, strict=True):
        if distance <= max_distance and distance != math.inf:
            if is_present[j]:
                candidates[i].append((distance, j))
            if is_present[i]:
                candidates[j].append((distance, i))
    if not any(candidates):  # nobody sees anybody (a sparse scene): every slot is empty
        return np.zeros((n, k, 5))
    values: list[float] = []
    for i, (listed, cos, sin) in enumerate(zip(candidates, *cos_sin.tolist(), strict=True)):
        listed.sort()  # by distance, ties by index
        x_i, y_i = points[i]
        vx_i, vy_i = velocity_rows[i]
        for _, j in listed[:k]:
            x_j, y_j = points[j]
            vx_j, vy_j = velocity_rows[j]
            x, y, vx, vy = x_j - x_i, y_j - y_i, vx_j - vx_i, vy_j - vy_i
            values += (
                cos * x + sin * y,
                -sin * x + cos * y,
                cos * vx + sin * vy,
                -sin * vx + cos * vy,
                1.0,
            )
        if len(listed) < k:
            values += [0.0] * (5 * (k - len(listed)))
    return np.fromiter(values, float, count=len(values)).reshape(n, k, 5)

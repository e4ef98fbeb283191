"""Lidar and neighbour observations computed from world state with vectorised numpy.

Geometry only: rays are cast against line segments taken from the same polygons the physics
uses (obstacles, walls, robot bodies), so what a robot sees is what it can collide with.
World frame, metres, radians, unless a docstring says robot frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

_MAX_PAIRS_PER_CHUNK = 8192
"""Ray-segment pairs evaluated at once. Small blocks keep every temporary (64 kB) in cache and
in the allocator's pool; one big block is several times slower per pair."""

_ANGLE_TOL = 1e-9
"""Angular slack, radians: a ray this close to a segment's end still hits it, so a ray through
a vertex shared by two edges never slips between them."""

_DEGENERATE_SIN = 1e-12
"""|sin| of the angle a segment subtends at the origin below which it is seen edge-on."""

_HIT_SCALE = 1e6 / _ANGLE_TOL
"""Scale of the wedge tests, 1/metres: large enough that a hit's own range wins the minimum
in ``_best_inverse_ranges`` for any range above a micrometre."""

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


def _best_inverse_ranges(
    ray_dirs: np.ndarray,
    start_side: np.ndarray,
    end_side: np.ndarray,
    inverse_range: np.ndarray,
) -> np.ndarray:
    """``1 / range`` of the nearest segment hit along each ray of a block (0 if none).

    With ``A``, ``B`` a segment's ends relative to the ray origin and ``σ = sign(cross(A, B))``,
    the ray with unit direction ``d`` hits the segment iff ``d`` lies in the wedge from ``A`` to
    ``B``: ``cross(σ A/|A|, d) >= 0`` and ``cross(d, σ B/|B|) >= 0``; it then hits at
    ``t = cross(A, B) / cross(d, B - A)``. All three are linear in ``d``, so a block costs three
    small matrix products. The wedge tests come scaled by ``_HIT_SCALE`` and offset by the
    angular tolerance (through the constant third component of ``ray_dirs``), so taking the
    minimum with ``1 / t`` drops misses below zero and leaves hits unchanged.

    Args:
        ray_dirs: (c, r, 3) unit ray directions for c origins, third component 1.
        start_side, end_side: (c, 3, S) scaled, offset wedge tests.
        inverse_range: (c, 2, S) matrix of ``1 / t`` (zero for pairs to skip).

    Returns:
        (c, r) largest ``1 / t`` over the segments hit (<= 0 if none), 1/metres.
    """
    inverse = ray_dirs[..., :2] @ inverse_range  # (c, r, S)
    np.minimum(inverse, ray_dirs @ start_side, out=inverse)
    np.minimum(inverse, ray_dirs @ end_side, out=inverse)
    return inverse.max(axis=-1)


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
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Check the segment and owner arguments; returns float segments and the (n, S) mask of
    pairs a robot ignores (or None)."""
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
    ignored = None
    if exclude_owner is not None:
        exclude_owner = np.asarray(exclude_owner)
        if exclude_owner.shape != (n,) or not np.issubdtype(exclude_owner.dtype, np.integer):
            raise ValueError(
                f"exclude_owner must be an integer array of shape ({n},), got "
                f"{exclude_owner.dtype} {exclude_owner.shape}"
            )
        ignored = exclude_owner[:, None] == seg_owner[None, :]
    return seg_starts, seg_ends, ignored


def _cast(
    origins: np.ndarray,
    ray_x: np.ndarray,
    ray_y: np.ndarray,
    seg_starts: np.ndarray,
    seg_ends: np.ndarray,
    max_range: float,
    ignored: np.ndarray | None,
) -> np.ndarray:
    """``cast_rays`` on validated input, with (n, R) unit ray direction components."""
    n, n_rays = ray_x.shape
    n_segments = seg_starts.shape[0]
    if n_segments == 0 or n == 0 or n_rays == 0:
        return np.full((n, n_rays), float(max_range))

    # Per (origin, segment) pair, all (n, S): ends A, B relative to the origin.
    ox, oy = origins[:, 0:1], origins[:, 1:2]
    ax = np.ascontiguousarray(seg_starts[:, 0]) - ox
    ay = np.ascontiguousarray(seg_starts[:, 1]) - oy
    bx = np.ascontiguousarray(seg_ends[:, 0]) - ox
    by = np.ascontiguousarray(seg_ends[:, 1]) - oy
    len_a = np.sqrt(ax * ax + ay * ay)
    len_b = np.sqrt(bx * bx + by * by)
    subtended = ax * by
    subtended -= ay * bx  # cross(A, B)
    # Pairs seen edge-on (the segment on a line through the origin, or the origin at one of
    # its ends) go to an exact slow path.
    seen = np.abs(subtended) > _DEGENERATE_SIN * len_a * len_b
    seen &= np.minimum(len_a, len_b) > _AT_VERTEX_M
    visible = seen if ignored is None else seen & ~ignored
    inverse_area = np.divide(1.0, subtended, out=np.zeros_like(subtended), where=visible)
    scale_a = np.sign(inverse_area)  # σ, zero for pairs to skip
    scale_a *= _HIT_SCALE
    scale_b = scale_a / np.maximum(len_b, _AT_VERTEX_M)
    scale_a /= np.maximum(len_a, _AT_VERTEX_M)

    # With d = (dx, dy, 1) and H = _HIT_SCALE:
    #   H (cross(σA/|A|, d) + tol) = (-H σ Ay/|A|,  H σ Ax/|A|, H tol) . d
    #   H (cross(d, σB/|B|) + tol) = ( H σ By/|B|, -H σ Bx/|B|, H tol) . d
    #   1 / t = cross(d, B - A) / cross(A, B) = ((By - Ay) dx - (Bx - Ax) dy) / cross(A, B)
    start_side = np.empty((n, 3, n_segments))
    np.multiply(ay, scale_a, out=start_side[:, 0])
    np.negative(start_side[:, 0], out=start_side[:, 0])
    np.multiply(ax, scale_a, out=start_side[:, 1])
    start_side[:, 2] = _HIT_SCALE * _ANGLE_TOL
    end_side = np.empty((n, 3, n_segments))
    np.multiply(by, scale_b, out=end_side[:, 0])
    np.multiply(bx, scale_b, out=end_side[:, 1])
    np.negative(end_side[:, 1], out=end_side[:, 1])
    end_side[:, 2] = _HIT_SCALE * _ANGLE_TOL
    inverse_range = np.empty((n, 2, n_segments))
    np.multiply(by - ay, inverse_area, out=inverse_range[:, 0])
    np.multiply(ax - bx, inverse_area, out=inverse_range[:, 1])
    ray_dirs = np.empty((n, n_rays, 3))
    ray_dirs[..., 0] = ray_x
    ray_dirs[..., 1] = ray_y
    ray_dirs[..., 2] = 1.0

    rays_per_block = min(n_rays, max(1, _MAX_PAIRS_PER_CHUNK // n_segments))
    robots_per_block = max(1, _MAX_PAIRS_PER_CHUNK // (rays_per_block * n_segments))
    if robots_per_block >= n and rays_per_block == n_rays:
        inverse = _best_inverse_ranges(ray_dirs, start_side, end_side, inverse_range)
    else:
        inverse = np.empty((n, n_rays))
        for r0 in range(0, n, robots_per_block):
            robots = slice(r0, r0 + robots_per_block)
            for k0 in range(0, n_rays, rays_per_block):
                rays = slice(k0, k0 + rays_per_block)
                inverse[robots, rays] = _best_inverse_ranges(
                    ray_dirs[robots, rays],
                    start_side[robots],
                    end_side[robots],
                    inverse_range[robots],
                )

    edge_on = ~seen if ignored is None else ~seen & ~ignored
    if edge_on.any():
        robot_idx, seg_idx = np.nonzero(edge_on)
        pair = (robot_idx, seg_idx)
        edge_inverse = _edge_on_inverse_ranges(
            np.stack([ax[pair], ay[pair]], axis=-1),
            np.stack([bx[pair], by[pair]], axis=-1),
            ray_dirs[robot_idx, :, :2],
        )
        np.maximum.at(inverse, robot_idx, edge_inverse)
    # Ranges beyond max_range (and misses, inverse <= 0) read max_range.
    return np.reciprocal(np.maximum(inverse, 1.0 / max_range, out=inverse), out=inverse)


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
    seg_starts, seg_ends, ignored = _validated_segments(
        n, seg_starts, seg_ends, max_range, seg_owner, exclude_owner
    )
    return _cast(origins, np.cos(angles), np.sin(angles), seg_starts, seg_ends, max_range, ignored)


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
    def _ray_cos_sin(self) -> tuple[np.ndarray, np.ndarray]:
        """(1, n_rays) cosines and sines of ``ray_angles_rad`` (read-only)."""
        angles = self.ray_angles_rad[None, :]
        cos, sin = np.cos(angles), np.sin(angles)
        cos.flags.writeable = False
        sin.flags.writeable = False
        return cos, sin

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
        seg_starts, seg_ends, ignored = _validated_segments(
            n, seg_starts, seg_ends, self.max_range_m, seg_owner, exclude_owner
        )
        # Rotate the robot-frame ray directions by each heading (angle addition).
        cos_h, sin_h = np.cos(headings)[:, None], np.sin(headings)[:, None]
        cos_r, sin_r = self._ray_cos_sin
        ray_x = cos_h * cos_r - sin_h * sin_r
        ray_y = sin_h * cos_r + cos_h * sin_r
        return _cast(origins, ray_x, ray_y, seg_starts, seg_ends, self.max_range_m, ignored)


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

    rel_pos = np.zeros((n, k, 2))
    rel_vel = np.zeros((n, k, 2))
    mask = np.zeros((n, k), dtype=bool)
    if n == 0 or k == 0:
        return rel_pos, rel_vel, mask

    offsets = positions[None, :, :] - positions[:, None, :]  # (n, n, 2): j relative to i
    distances = np.hypot(offsets[..., 0], offsets[..., 1])
    eligible = present[None, :] & ~np.eye(n, dtype=bool) & (distances <= max_distance)
    keyed = np.where(eligible, distances, np.inf)
    order = np.argsort(keyed, axis=1, kind="stable")[:, :k]  # (n, min(k, n))
    slots = order.shape[1]
    rows = np.arange(n)[:, None]
    filled = np.isfinite(keyed[rows, order])

    cos, sin = np.cos(headings)[:, None], np.sin(headings)[:, None]

    def to_robot_frame(world: np.ndarray) -> np.ndarray:
        x, y = world[..., 0], world[..., 1]
        return np.stack([cos * x + sin * y, -sin * x + cos * y], axis=-1)

    pos = to_robot_frame(offsets[rows, order])
    vel = to_robot_frame(velocities[order] - velocities[:, None, :])
    mask[:, :slots] = filled
    rel_pos[:, :slots] = np.where(filled[..., None], pos, 0.0)
    rel_vel[:, :slots] = np.where(filled[..., None], vel, 0.0)
    return rel_pos, rel_vel, mask

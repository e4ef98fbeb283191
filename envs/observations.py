"""Per-robot observation vectors, built from world state with the same geometry as the physics.

Layout of one robot's flat ``float32`` observation (robot frame: x along the heading):

==========================  =====  =============================================================
slice                       size   content
==========================  =====  =============================================================
``goal``                    2      goal position relative to the robot, robot frame, metres
``velocity``                2      own linear velocity, robot frame, m/s
``heading``                 2      cos and sin of own heading, world frame
``lidar``                   R      ranges, metres, ray k at 2πk/R CCW from the heading
``neighbours``              5k     per slot: relative position (2, robot frame, m), relative
                                   velocity (2, robot frame, m/s), present flag (1 or 0)
==========================  =====  =============================================================

Values are clipped to the observation space's bounds (goal to ±2 arena diagonals, velocities
to ±4 max speeds); a clip can only happen when a robot leaves an open arena or is shoved.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from panelnav.envs.sensors import (
    _TABLE_SIGNS,
    Lidar,
    _neighbour_slots,
    _RayCaster,
    _segment_table,
    segments_from_polygons,
)
from panelnav.envs.snapshot import rectangle_corners


@dataclass(frozen=True)
class _SegmentLayout:
    """Where every lidar segment comes from, for one count of moving-obstacle vertices."""

    caster: _RayCaster
    """The lidar's ray caster, its static segments filled in: each robot's lidar sees every
    segment but its own body's."""
    dynamic: np.ndarray
    """(4, S_dynamic) view of the caster's segment table: moving obstacles and robot bodies,
    rewritten at every build."""
    dynamic_source: np.ndarray
    """(4, S_dynamic) index of each dynamic entry in the flattened (S_dynamic, 2) vertex list
    (moving polygons, then robot corners)."""
    dynamic_values: np.ndarray
    """(4, S_dynamic) buffer for the dynamic entries before their signs."""
    ray_terms: tuple[np.ndarray, ...]
    """Views of the (2, 2, n, R) products ``(cos h, sin h)[i] * (cos r, sin r)[j]`` (the
    workspace's ``ray_products``) and of the caster's ray directions, in the order
    ``(cos cos, sin sin, dx, sin cos, cos sin, dy)``."""


class _Workspace:
    """Buffers of ``ObservationBuilder.build`` for n robots and R rays, with the views of them
    it reads and writes (at these sizes, making and slicing arrays costs more than the
    arithmetic). Everything in it is rewritten at every build."""

    def __init__(self, n: int, lidar: Lidar) -> None:
        # to_robot[i] = [[cos, -sin], [sin, cos]] of robot i's heading maps a world-frame row
        # vector into its frame (v @ to_robot[i]); its transpose maps the body frame back.
        self.to_robot = np.empty((n, 2, 2))
        self.to_world = self.to_robot.transpose(0, 2, 1)
        rotation = self.to_robot.reshape(n, 4)
        self.cos, self.minus_sin, self.sin, self.cos_again = rotation.T
        self.cos_sin = rotation[:, 0::2]  # (n, 2)
        self.cos_sin_rows = self.cos_sin.T  # (2, n)
        self.heading_factors = self.cos_sin_rows[:, None, :, None]
        self.ray_factors = lidar._ray_cos_sin[None, :, None, :]
        self.ray_products = np.empty((2, 2, n, lidar.n_rays))
        self.corners = np.empty((n, 4, 2))
        self.own = np.empty((n, 2, 2))  # goal offset and velocity, world frame
        self.goal_offset, self.velocity = self.own[:, 0], self.own[:, 1]
        self.own_robot = np.empty((n, 2, 2))  # the same in the robot frame
        self.own_flat = self.own_robot.reshape(n, 4)


@dataclass(frozen=True)
class ObservationLayout:
    """Where each part sits in the flat vector (slices into a robot's observation)."""

    n_rays: int
    n_neighbours: int

    @property
    def slices(self) -> dict[str, slice]:
        """Part name -> slice."""
        r, k = self.n_rays, self.n_neighbours
        return {
            "goal": slice(0, 2),
            "velocity": slice(2, 4),
            "heading": slice(4, 6),
            "lidar": slice(6, 6 + r),
            "neighbours": slice(6 + r, 6 + r + 5 * k),
        }

    @property
    def size(self) -> int:
        """Length of the flat vector."""
        return 6 + self.n_rays + 5 * self.n_neighbours


class ObservationBuilder:
    """Computes every robot's observation from world arrays.

    Args:
        static_polygons: static obstacles and walls (fixed for the episode), each (k, 2).
        sizes: (n, 2) robot length and width, metres.
        max_speeds: (n,) robot speed limits, m/s.
        arena_diagonal: length of the arena's diagonal, metres.
        lidar: the lidar model.
        n_neighbours: neighbour slots.
        neighbour_range: neighbours farther than this are not observed, metres.
    """

    def __init__(
        self,
        static_polygons: tuple[np.ndarray, ...],
        sizes: np.ndarray,
        max_speeds: np.ndarray,
        arena_diagonal: float,
        lidar: Lidar,
        n_neighbours: int,
        neighbour_range: float,
    ) -> None:
        self.lidar = lidar
        self.n_neighbours = n_neighbours
        self.neighbour_range = neighbour_range
        self.sizes = sizes
        self.layout = ObservationLayout(lidar.n_rays, n_neighbours)
        self._static_table = _segment_table(*segments_from_polygons(static_polygons))
        n = len(sizes)
        # (n, 4, 2) robot corners relative to the centre in the body frame, counter-clockwise
        # (the order of ``rectangle_corners``).
        self._body_corners = rectangle_corners(np.zeros((n, 2)), np.zeros(n), sizes)
        self._segment_layouts: dict[tuple[int, ...], _SegmentLayout] = {}
        self._work = _Workspace(n, lidar)
        self._slices = self.layout.slices
        self._neighbour_present = np.ones(n, dtype=bool)
        goal_bound = 2.0 * arena_diagonal
        speed_bound = 4.0 * float(np.max(max_speeds))
        low, high = self._bounds(goal_bound, speed_bound)
        self.low, self.high = low, high
        self.space = spaces.Box(low=low, high=high, dtype=np.float32)

    def __getstate__(self) -> dict:
        # Buffers and their views: views do not survive pickling, so rebuild them on loading.
        state = self.__dict__.copy()
        del state["_work"], state["_segment_layouts"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._segment_layouts = {}
        self._work = _Workspace(len(self.sizes), self.lidar)

    def _bounds(self, goal_bound: float, speed_bound: float) -> tuple[np.ndarray, np.ndarray]:
        layout = self.layout
        low = np.zeros(layout.size, dtype=np.float32)
        high = np.zeros(layout.size, dtype=np.float32)
        s = layout.slices
        low[s["goal"]], high[s["goal"]] = -goal_bound, goal_bound
        low[s["velocity"]], high[s["velocity"]] = -speed_bound, speed_bound
        low[s["heading"]], high[s["heading"]] = -1.0, 1.0
        low[s["lidar"]], high[s["lidar"]] = 0.0, self.lidar.max_range_m
        per_slot_low = [-self.neighbour_range] * 2 + [-2 * speed_bound] * 2 + [0.0]
        per_slot_high = [self.neighbour_range] * 2 + [2 * speed_bound] * 2 + [1.0]
        low[s["neighbours"]] = np.tile(per_slot_low, self.n_neighbours)
        high[s["neighbours"]] = np.tile(per_slot_high, self.n_neighbours)
        return low, high

    def _segment_layout(self, moving_sizes: tuple[int, ...]) -> _SegmentLayout:
        """The segment layout for moving polygons of these vertex counts (built once)."""
        layout = self._segment_layouts.get(moving_sizes)
        if layout is not None:
            return layout
        n = len(self.sizes)
        n_static = self._static_table.shape[2]
        ring_sizes = (*moving_sizes, *([4] * n))
        n_dynamic = sum(ring_sizes)
        # Segment s of the dynamic part runs from vertex s to the next vertex of its ring.
        starts = np.arange(n_dynamic)
        ring_starts = np.repeat(np.cumsum((0, *ring_sizes[:-1])), ring_sizes)
        ring_lengths = np.repeat(ring_sizes, ring_sizes)
        ends = ring_starts + (starts - ring_starts + 1) % ring_lengths
        # Table rows (before their signs): start y, end y, start x, end x (x at even, y at odd
        # flat indices).
        dynamic_source = np.stack([2 * starts + 1, 2 * ends + 1, 2 * starts, 2 * ends])
        n_segments = n_static + n_dynamic
        # Owners: robot i owns its 4 body edges, the last 4 n segments; nothing else is owned.
        owners = np.concatenate([np.full(n_segments - 4 * n, -1), np.repeat(range(n), 4)])
        keep = np.arange(n)[:, None] != owners[None, :]
        caster = _RayCaster(n, self.lidar.n_rays, n_segments, self.lidar.max_range_m, keep)
        caster.table[..., :n_static] = self._static_table
        products, ray_dirs = self._work.ray_products, caster.ray_dirs
        layout = _SegmentLayout(
            caster=caster,
            dynamic=caster.table.reshape(4, n_segments)[:, n_static:],
            dynamic_source=dynamic_source,
            dynamic_values=np.empty(dynamic_source.shape),
            ray_terms=(
                products[0, 0],
                products[1, 1],
                ray_dirs[0],
                products[1, 0],
                products[0, 1],
                ray_dirs[1],
            ),
        )
        self._segment_layouts[moving_sizes] = layout
        return layout

    def _ranges(self, positions: np.ndarray, moving_polygons: tuple[np.ndarray, ...]) -> np.ndarray:
        """(n, R) lidar ranges, metres, against static obstacles and walls, moving obstacles
        and the other robots' bodies (the workspace's corners), from the workspace's
        headings. The result is a buffer, overwritten by the next build."""
        work = self._work
        if moving_polygons:
            layout = self._segment_layout(tuple(len(p) for p in moving_polygons))
            vertices = np.concatenate([*moving_polygons, work.corners.reshape(-1, 2)])
        else:
            layout = self._segment_layouts.get(()) or self._segment_layout(())
            vertices = work.corners
        vertices.take(layout.dynamic_source, out=layout.dynamic_values, mode="clip")
        np.multiply(layout.dynamic_values, _TABLE_SIGNS, layout.dynamic)
        # Rotate the robot-frame rays by each heading (angle addition).
        np.multiply(work.heading_factors, work.ray_factors, work.ray_products)
        cos_cos, sin_sin, dx, sin_cos, cos_sin, dy = layout.ray_terms
        np.subtract(cos_cos, sin_sin, dx)
        np.add(sin_cos, cos_sin, dy)
        return layout.caster.cast(positions)

    def build(
        self,
        positions: np.ndarray,
        headings: np.ndarray,
        velocities: np.ndarray,
        goals: np.ndarray,
        moving_polygons: tuple[np.ndarray, ...],
    ) -> np.ndarray:
        """(n, size) observations of every robot (rows of inactive robots are valid too).

        Args:
            positions: (n, 2) robot centres, world frame, metres.
            headings: (n,) robot headings, world frame, radians CCW from +x.
            velocities: (n, 2) robot velocities, world frame, m/s.
            goals: (n, 2) goal positions, world frame, metres.
            moving_polygons: every moving obstacle's current (k, 2) polygon, world frame,
                metres.
        """
        n = len(positions)
        work = self._work
        np.cos(headings, work.cos)
        np.sin(headings, work.sin)
        work.cos_again[...] = work.cos
        np.negative(work.sin, work.minus_sin)
        np.matmul(self._body_corners, work.to_world, work.corners)
        np.add(work.corners, positions[:, None, :], work.corners)
        ranges = self._ranges(positions, moving_polygons)
        neighbours = _neighbour_slots(
            positions,
            velocities,
            work.cos_sin_rows,
            self._neighbour_present,
            self.n_neighbours,
            self.neighbour_range,
        )
        np.subtract(goals, positions, work.goal_offset)
        work.velocity[...] = velocities
        np.matmul(work.own, work.to_robot, work.own_robot)
        observation = np.concatenate(
            [work.own_flat, work.cos_sin, ranges, neighbours.reshape(n, -1)],
            axis=1,
            dtype=np.float32,
        )
        # Rounding to float32 before clipping to float32 bounds gives the same result as after.
        # The maximum then the minimum is ``np.clip`` here: they differ only for a zero of the
        # other sign than a zero bound, and the only zero bounds (range, presence flag) never
        # meet a -0.0.
        np.maximum(observation, self.low, out=observation)
        return np.minimum(observation, self.high, out=observation)

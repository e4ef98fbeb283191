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

from panelnav.envs.sensors import Lidar, nearest_neighbours, segments_from_polygons
from panelnav.envs.snapshot import rectangle_corners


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
        self._static_starts, self._static_ends = segments_from_polygons(static_polygons)
        n = len(sizes)
        # Owners: robots are 0..n-1; everything else -1, which no robot excludes.
        self._static_owner = np.full(len(self._static_starts), -1)
        self._robot_owner = np.repeat(np.arange(n), 4)
        self._self_ids = np.arange(n)
        # (n, 4, 2) robot corners relative to the centre in the body frame, counter-clockwise
        # (the order of ``rectangle_corners``).
        self._body_corners = rectangle_corners(np.zeros((n, 2)), np.zeros(n), sizes)
        self._segment_layout: tuple[int, ...] | None = None
        self._slices = self.layout.slices
        self._neighbour_present = np.ones(n, dtype=bool)
        goal_bound = 2.0 * arena_diagonal
        speed_bound = 4.0 * float(np.max(max_speeds))
        low, high = self._bounds(goal_bound, speed_bound)
        self.low, self.high = low, high
        self.space = spaces.Box(low=low, high=high, dtype=np.float32)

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

    def _segments(
        self, robot_corners: np.ndarray, moving_polygons: tuple[np.ndarray, ...]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every segment the lidar sees, (S, 2) starts and ends, and (S,) owners: static
        obstacles and walls, moving obstacles, then the robots' bodies (4 edges each)."""
        layout = tuple(len(p) for p in moving_polygons)
        if layout != self._segment_layout:
            # The vertex buffer's structure is fixed for an episode: build it once.
            n_static = len(self._static_starts)
            n_moving = sum(layout)
            n_robot = robot_corners.size // 2
            total = n_static + n_moving + n_robot
            vertices = np.empty((total, 2))
            vertices[:n_static] = self._static_starts
            next_index = np.empty(total, dtype=np.intp)
            offset = n_static
            for count in (*layout, *([4] * (n_robot // 4))):
                ring = np.arange(offset, offset + count)
                next_index[offset : offset + count] = np.roll(ring, -1)
                offset += count
            ends = np.empty((total, 2))
            ends[:n_static] = self._static_ends
            self._vertices, self._ends, self._next_index = vertices, ends, next_index
            self._moving_rows = slice(n_static, n_static + n_moving)
            self._robot_rows = slice(n_static + n_moving, total)
            self._owners = np.concatenate(
                [self._static_owner, np.full(n_moving, -1), self._robot_owner]
            )
            self._segment_layout = layout
        vertices, ends = self._vertices, self._ends
        if moving_polygons:
            vertices[self._moving_rows] = np.concatenate(moving_polygons)
        vertices[self._robot_rows] = robot_corners.reshape(-1, 2)
        dynamic = slice(self._moving_rows.start, None)
        ends[dynamic] = vertices[self._next_index[dynamic]]
        return vertices, ends, self._owners

    def build(
        self,
        positions: np.ndarray,
        headings: np.ndarray,
        velocities: np.ndarray,
        goals: np.ndarray,
        moving_polygons: tuple[np.ndarray, ...],
    ) -> np.ndarray:
        """(n, size) observations of every robot (rows of inactive robots are valid too)."""
        n = len(positions)
        cos, sin = np.cos(headings), np.sin(headings)
        # to_robot[i] maps a world-frame row vector into robot i's frame (v @ to_robot[i]); its
        # transpose maps the body frame back to the world.
        to_robot = np.empty((n, 2, 2))
        to_robot[:, 0, 0] = cos
        to_robot[:, 1, 1] = cos
        to_robot[:, 1, 0] = sin
        np.negative(sin, out=to_robot[:, 0, 1])
        corners = self._body_corners @ to_robot.transpose(0, 2, 1)
        corners += positions[:, None, :]
        starts, ends, owners = self._segments(corners, moving_polygons)
        ranges = self.lidar.scan(positions, headings, starts, ends, owners, self._self_ids)
        rel_pos, rel_vel, mask = nearest_neighbours(
            positions,
            velocities,
            headings,
            self._neighbour_present,
            self.n_neighbours,
            self.neighbour_range,
        )
        s = self._slices
        observation = np.empty((n, self.layout.size), dtype=np.float32)
        own = np.empty((n, 2, 2))
        np.subtract(goals, positions, out=own[:, 0])
        own[:, 1] = velocities
        observation[:, 0:4] = (own @ to_robot).reshape(n, 4)
        observation[:, 4] = cos
        observation[:, 5] = sin
        observation[:, s["lidar"]] = ranges
        neighbours = observation[:, s["neighbours"]].reshape(n, self.n_neighbours, 5)
        neighbours[..., 0:2] = rel_pos
        neighbours[..., 2:4] = rel_vel
        neighbours[..., 4] = mask
        # Rounding to float32 before clipping to float32 bounds gives the same result as after.
        return np.clip(observation, self.low, self.high, out=observation)

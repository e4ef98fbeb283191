"""Read-only world state as plain numpy arrays.

The snapshot is the one contract between the simulator and everything that reads it
(observations, scripted planners, metrics, rendering). All quantities are in the world frame,
in metres, seconds and radians, unless a field says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WorldSnapshot:
    """The full state of a world at one instant. Arrays are read-only copies.

    ``n`` is the number of robots, ``m`` the number of moving obstacles. Robot ``i`` is the
    agent ``agent_ids[i]`` in every array.
    """

    time_s: float
    """Simulated time since reset, seconds."""
    control_dt_s: float
    """Control period: time between two env steps, seconds."""
    agent_ids: tuple[str, ...]
    """Agent names, index-aligned with every per-robot array."""
    positions: np.ndarray
    """(n, 2) robot centres, world frame, metres."""
    headings: np.ndarray
    """(n,) robot headings (direction of the body's length axis), radians, CCW from +x."""
    velocities: np.ndarray
    """(n, 2) robot linear velocities, world frame, m/s."""
    angular_velocities: np.ndarray
    """(n,) robot angular velocities, rad/s, CCW positive."""
    sizes: np.ndarray
    """(n, 2) body length (along the heading) and width, metres."""
    goals: np.ndarray
    """(n, 2) goal positions, world frame, metres."""
    max_speeds: np.ndarray
    """(n,) speed limits, m/s."""
    max_turn_rates: np.ndarray
    """(n,) turn-rate limits, rad/s."""
    active: np.ndarray
    """(n,) bool: the robot is still driven by actions (not arrived, not removed)."""
    arrived: np.ndarray
    """(n,) bool: the robot reached its goal and is parked there as an obstacle."""
    robot_polygons: np.ndarray
    """(n, 4, 2) corners of every robot's body, counter-clockwise, world frame, metres."""
    static_polygons: tuple[np.ndarray, ...]
    """Static obstacles as given by the scenario: each (k, 2), counter-clockwise, may be
    non-convex (simple). World frame, metres."""
    moving_polygons: tuple[np.ndarray, ...]
    """Moving obstacles now: each (k, 2), counter-clockwise, world frame, metres."""
    moving_velocities: np.ndarray
    """(m, 2) current velocities of the moving obstacles, world frame, m/s."""
    wall_polygons: tuple[np.ndarray, ...]
    """Arena walls as the physics has them (boxes just outside the arena), each (4, 2),
    counter-clockwise. Empty for an open arena."""
    arena: tuple[float, float, float, float]
    """Arena bounds (x_min, y_min, x_max, y_max), metres."""
    walled: bool
    """Whether the arena is enclosed by walls."""
    goal_tolerance_m: float
    """A robot whose centre is within this distance of its goal has arrived, metres."""

    @property
    def n_robots(self) -> int:
        """Number of robots (active or not)."""
        return len(self.agent_ids)

    def obstacle_polygons(self) -> tuple[np.ndarray, ...]:
        """Static, moving and wall polygons together (everything that is not a robot)."""
        return (*self.static_polygons, *self.moving_polygons, *self.wall_polygons)


def rectangle_corners(centres: np.ndarray, headings: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Corners of oriented rectangles, counter-clockwise.

    Args:
        centres: (n, 2) rectangle centres, metres.
        headings: (n,) orientation of the length axis, radians.
        sizes: (n, 2) length (along the heading) and width, metres.

    Returns:
        (n, 4, 2) corners in the frame of ``centres``.
    """
    centres = np.asarray(centres, dtype=float).reshape(-1, 2)
    headings = np.asarray(headings, dtype=float).reshape(-1)
    sizes = np.asarray(sizes, dtype=float).reshape(-1, 2)
    half = 0.5 * sizes
    local = np.array([[1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]])  # CCW
    corners_local = local[None, :, :] * half[:, None, :]
    cos, sin = np.cos(headings)[:, None], np.sin(headings)[:, None]
    x = cos * corners_local[..., 0] - sin * corners_local[..., 1]
    y = sin * corners_local[..., 0] + cos * corners_local[..., 1]
    return np.stack([x, y], axis=-1) + centres[:, None, :]

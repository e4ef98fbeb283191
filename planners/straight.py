"""Straight to the goal at full speed, ignoring everything: the lower-bound baseline.

Also the goal-seeking velocity other planners use as their preferred velocity.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from panelnav.planners.base import PlanResult


def goal_seeking_velocities(
    positions: np.ndarray, goals: np.ndarray, max_speeds: np.ndarray, control_dt_s: float
) -> np.ndarray:
    """Velocity straight at the goal: full speed, or exactly what lands on it within one period.

    Args:
        positions: (n, 2) robot centres, world frame, metres.
        goals: (n, 2) goal positions, world frame, metres.
        max_speeds: (n,) speed limits, m/s.
        control_dt_s: control period, seconds (> 0).

    Returns:
        (n, 2) velocities, world frame, m/s: ``min(max_speed, distance / dt)`` along the
        direction to the goal (zero at the goal), so ``position + v dt`` is the goal as soon
        as the goal is within one period's travel.

    Raises:
        ValueError: ``control_dt_s`` is not positive and finite.
    """
    if not (np.isfinite(control_dt_s) and control_dt_s > 0.0):
        raise ValueError(f"control_dt_s must be positive and finite, got {control_dt_s}")
    offsets = np.asarray(goals, dtype=float) - np.asarray(positions, dtype=float)
    distances = np.hypot(offsets[:, 0], offsets[:, 1])
    speeds = np.minimum(np.asarray(max_speeds, dtype=float), distances / control_dt_s)
    scale = np.divide(speeds, distances, out=np.zeros_like(distances), where=distances > 0.0)
    return offsets * scale[:, None]


class StraightToGoalPlanner:
    """Drives every active robot straight at its goal at its speed limit, slowing only to land
    on the goal within one control period. Sees no obstacles and no other robots."""

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode; the planner is deterministic and keeps no state."""

    def plan(self, snapshot: Any) -> PlanResult:
        """Velocities for one control cycle.

        Args:
            snapshot: a ``WorldSnapshot`` (positions, goals, max_speeds, active,
                control_dt_s are read).

        Returns:
            ``PlanResult`` with (n, 2) world-frame velocities, m/s (zero rows for robots that
            are not active) and diagnostic ``distance_to_goal_m`` (n,).
        """
        positions = np.asarray(snapshot.positions, dtype=float)
        goals = np.asarray(snapshot.goals, dtype=float)
        velocities = goal_seeking_velocities(
            positions, goals, snapshot.max_speeds, snapshot.control_dt_s
        )
        velocities[~np.asarray(snapshot.active, dtype=bool)] = 0.0
        distances = np.hypot(*(goals - positions).T)
        return PlanResult(velocities=velocities, diagnostics={"distance_to_goal_m": distances})

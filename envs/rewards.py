"""Reward terms. Each term is computed here, once, and reported separately in ``infos``.

The reward of a robot for one step is the sum of its terms:

- ``progress``: ``weights.progress`` x (distance to goal before the step - after), per metre;
- ``arrival``: ``weights.arrival`` on the step the robot arrives;
- ``collision_robot`` / ``collision_static`` / ``collision_moving`` / ``collision_wall``: the
  kind's weight on every step the robot is in contact with a body of that kind (at any physics
  substep of the step);
- ``time``: ``weights.time_per_s`` x control period, every step the robot is active.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

TERMS = (
    "progress",
    "arrival",
    "collision_robot",
    "collision_static",
    "collision_moving",
    "collision_wall",
    "time",
)
"""Names of the reward terms, in the order they are reported."""

CONTACT_KINDS = ("robot", "static", "moving", "wall")
"""Contact kinds, matching :data:`panelnav.envs.world.CONTACT_KINDS`."""


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (see the module docstring)."""

    progress: float = 1.0
    """Reward per metre of progress towards the goal (negative when moving away)."""
    arrival: float = 10.0
    """Bonus on arrival."""
    collision_robot: float = -1.0
    """Per step in contact with another robot."""
    collision_static: float = -1.0
    """Per step in contact with a static obstacle."""
    collision_moving: float = -1.0
    """Per step in contact with a moving obstacle."""
    collision_wall: float = -1.0
    """Per step in contact with an arena wall."""
    time_per_s: float = -0.1
    """Per second while active (so -0.01 per step at a 0.1 s control period)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"reward_weights.{f.name}: expected a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"reward_weights.{f.name}: must be finite, got {value!r}")


def reward_matrix(
    weights: RewardWeights,
    distance_before: np.ndarray,
    distance_after: np.ndarray,
    arrived_now: np.ndarray,
    in_contact: np.ndarray,
    active: np.ndarray,
    control_dt_s: float,
) -> np.ndarray:
    """Every term for every robot for one step, as one array.

    Args:
        weights: the term weights.
        distance_before: (n,) distance to goal at the start of the step, metres.
        distance_after: (n,) distance to goal at the end of the step, metres.
        arrived_now: (n,) bool, robots that arrived during this step.
        in_contact: (4, n) bool, robots touching each kind of :data:`CONTACT_KINDS` (in that
            order) during the step.
        active: (n,) bool, robots that were active during the step; others get 0 everywhere.
        control_dt_s: the step's duration, seconds.

    Returns:
        (len(TERMS), n) float array, rows in :data:`TERMS` order.
    """
    terms = np.empty((len(TERMS), len(active)))
    mask = active.astype(float)
    np.subtract(distance_before, distance_after, out=terms[0])
    terms[0] *= weights.progress
    terms[0] *= mask
    np.multiply(weights.arrival, arrived_now & active, out=terms[1])
    collision_weights = np.array([getattr(weights, f"collision_{kind}") for kind in CONTACT_KINDS])
    # ``+ 0.0`` turns the -0.0 of a negative weight times "no contact" into 0.0.
    np.multiply(collision_weights[:, None], in_contact & active, out=terms[2:6])
    terms[2:6] += 0.0
    np.multiply(weights.time_per_s * control_dt_s, mask, out=terms[6])
    return terms


def reward_rows(
    weights: RewardWeights,
    distance_before: list[float],
    distance_after: list[float],
    arrived_now: list[bool],
    in_contact: list[tuple[bool, bool, bool, bool]],
    active: list[bool],
    control_dt_s: float,
) -> list[tuple[float, ...]]:
    """:func:`reward_matrix` on Python floats, one tuple of terms per robot (in :data:`TERMS`
    order): the same arithmetic, so the same values, without numpy's per-call cost.

    Args:
        weights: the term weights.
        distance_before, distance_after: per robot, distance to goal at the start and at the
            end of the step, metres.
        arrived_now: per robot, whether it arrived during this step.
        in_contact: per robot, whether it touched each kind of :data:`CONTACT_KINDS` (in that
            order) during the step.
        active: per robot, whether it was active during the step; others get 0 everywhere.
        control_dt_s: the step's duration, seconds.
    """
    progress = weights.progress
    arrival = float(weights.arrival)
    # numpy multiplies an int weight by the arrival flags as integers: 0, never -0.0.
    arrival_zero = 0.0 * arrival if isinstance(weights.arrival, float) else 0.0
    w_robot, w_static, w_moving, w_wall = (
        weights.collision_robot,
        weights.collision_static,
        weights.collision_moving,
        weights.collision_wall,
    )
    time_term = weights.time_per_s * control_dt_s
    rows = []
    for before, after, arrived, (robot, static, moving, wall), is_active in zip(
        distance_before, distance_after, arrived_now, in_contact, active, strict=True
    ):
        mask = float(is_active)
        # ``+ 0.0`` turns the -0.0 of a negative weight times "no contact" into 0.0.
        rows.append(
            (
                (before - after) * progress * mask,
                arrival if arrived and is_active else arrival_zero,
                w_robot * float(robot and is_active) + 0.0,
                w_static * float(static and is_active) + 0.0,
                w_moving * float(moving and is_active) + 0.0,
                w_wall * float(wall and is_active) + 0.0,
                time_term * mask,
            )
        )
    return rows


def reward_terms(
    weights: RewardWeights,
    distance_before: np.ndarray,
    distance_after: np.ndarray,
    arrived_now: np.ndarray,
    in_contact: np.ndarray,
    active: np.ndarray,
    control_dt_s: float,
) -> dict[str, np.ndarray]:
    """:func:`reward_matrix` as term name -> (n,) float array."""
    matrix = reward_matrix(
        weights, distance_before, distance_after, arrived_now, in_contact, active, control_dt_s
    )
    return dict(zip(TERMS, matrix, strict=True))

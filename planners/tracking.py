"""Trajectory tracking for differential-drive (unicycle) robots.

A planner gives each robot a desired world-frame velocity. A unicycle cannot follow it directly,
so the velocity is integrated into a reference trajectory (the desired position
``P(t + dt) = P(t) + v dt`` of the paper, §4) and tracked with the Kanayama controller:

    Y. Kanayama, Y. Kimura, F. Miyazaki, T. Noguchi, "A stable tracking control method for an
    autonomous mobile robot", ICRA 1990.

With the tracking error ``(e_x, e_y, e_θ)`` expressed in the robot frame and the reference
speed and turn rate ``(v_r, ω_r)``:

    v = v_r cos e_θ + k_x e_x
    ω = ω_r + v_r (k_y e_y + k_θ sin e_θ)

which is asymptotically stable for positive gains and ``v_r > 0`` (Lyapunov). When the
reference stops (``v_r = 0``) the robot turns on the spot towards the next planned direction,
as it does when the planned direction is more than 90° off its heading; a robot allowed to
reverse (an evasive move that cannot wait for the turn) instead tracks it backwards, as the
same controller on the robot turned by π, whose forward speed is the robot's backward speed.

A unicycle moves along its heading, not along the planned direction, so a limit the planner
put on its velocities (say, no approach to a wall faster than allowed near it) can be broken by
a robot still turning: given the plan's ``motion_limit``, the forward speed is scaled down until
the motion along the heading passes it, and the reference of a robot so slowed restarts from
the robot (it must not lunge after a reference that ran on without it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-π, π), radians."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class TrackerConfig:
    """Gains and limits of the Kanayama tracker."""

    k_x: float = 2.0
    """Along-track gain, 1/s."""
    k_y: float = 60.0
    """Cross-track gain, 1/m²."""
    k_theta: float = 6.0
    """Heading gain, 1/m."""
    turn_in_place_gain: float = 3.0
    """Turn-rate gain towards the planned direction while the reference is (nearly) still, 1/s."""
    resync_distance: float = 0.15
    """A reference farther than this from the robot is moved back onto it, metres."""
    min_speed_fraction: float = 0.05
    """Planned speeds below this fraction of the robot's limit count as stopped."""
    limit_slack_deg: float = 2.0
    """A motion whose heading leans at most this many degrees more towards a limited zone than
    the limit allows passes it. The tracker aligns a heading only asymptotically, so a robot at
    the edge of the zone (a wall's buffer) leaning a hair towards it would creep along it
    instead of driving on; with the slack it drifts in by at most about ``v sin(slack) / (v_r
    k_θ)`` before it is parallel (millimetres)."""
    urgent_turn_first_deg: float = 60.0
    """An urgent move (a reversible robot's: a dodge) more than this many degrees off the
    robot's heading, forwards or backwards, turns on the spot before it drives, degrees in
    (0, 90]. Driving on while turning moves the robot along its heading, and one facing the
    obstacle it dodges drove into it (random clutter seed 103, unicycle: the dodge pointed 70°
    off a heading aimed at the obstacle)."""

    def __post_init__(self) -> None:
        for name in ("k_x", "k_y", "k_theta", "turn_in_place_gain", "resync_distance"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")
        if not 0.0 <= self.min_speed_fraction < 1.0:
            raise ValueError(
                f"min_speed_fraction: expected a number in [0, 1), got {self.min_speed_fraction!r}"
            )
        if not (isinstance(self.limit_slack_deg, int | float) and 0 <= self.limit_slack_deg < 90):
            raise ValueError(
                f"limit_slack_deg: expected a number in [0, 90), got {self.limit_slack_deg!r}"
            )
        turn = self.urgent_turn_first_deg
        if not (isinstance(turn, int | float) and 0 < turn <= 90):
            raise ValueError(f"urgent_turn_first_deg: expected a number in (0, 90], got {turn!r}")


class UnicycleTracker:
    """Tracks planned velocities with unicycles, one reference trajectory per robot.

    Args:
        config: gains and limits.
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.reference: np.ndarray | None = None
        """(n, 3) reference poses (x, y, θ), world frame, metres and radians."""

    def reset(self) -> None:
        """Forget the reference trajectories (new episode)."""
        self.reference = None

    def commands(
        self,
        positions: np.ndarray,
        headings: np.ndarray,
        planned_velocities: np.ndarray,
        max_speeds: np.ndarray,
        max_turn_rates: np.ndarray,
        dt: float,
        reversible: np.ndarray | None = None,
        motion_limit: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> np.ndarray:
        """Forward speed and turn rate for every robot to track its planned velocity.

        Args:
            positions: (n, 2) robot positions, world frame, metres.
            headings: (n,) robot headings, radians.
            planned_velocities: (n, 2) desired velocities, world frame, m/s.
            max_speeds: (n,) speed limits, m/s.
            max_turn_rates: (n,) turn-rate limits, rad/s.
            dt: control period, seconds.
            reversible: (n,) bool, robots that drive backwards when the planned direction is
                more than 90° off their heading instead of turning on the spot first (None:
                none).
            motion_limit: the planner's limit on world-frame velocities (see
                :class:`~panelnav.planners.base.PlanResult`); each robot's forward speed is
                scaled down until the motion along its heading passes it, and the reference of
                a robot so slowed restarts from the robot (None: no limit).

        Returns:
            (n, 2) commands ``(v, ω)`` in m/s and rad/s, within the limits.
        """
        cfg = self.config
        n = len(positions)
        if self.reference is None or len(self.reference) != n:
            self.reference = np.column_stack([positions, headings])
        speeds = np.linalg.norm(planned_velocities, axis=1)
        moving = speeds > cfg.min_speed_fraction * max_speeds
        planned_heading = np.where(
            moving,
            np.arctan2(planned_velocities[:, 1], planned_velocities[:, 0]),
            self.reference[:, 2],
        )
        # Keep the reference near the robot: a blocked robot must not chase a runaway point.
        drift = np.linalg.norm(self.reference[:, :2] - positions, axis=1) > cfg.resync_distance
        self.reference[drift, :2] = positions[drift]
        previous_heading = self.reference[:, 2].copy()
        self.reference[:, :2] += np.where(moving[:, None], planned_velocities, 0.0) * dt
        self.reference[:, 2] = planned_heading
        v_ref = np.where(moving, speeds, 0.0)
        w_ref = wrap_angle(planned_heading - previous_heading) / dt

        # A reversing robot is tracked as the robot turned by π, driving forwards.
        urgent = np.zeros(n, dtype=bool) if reversible is None else np.asarray(reversible, bool)
        reverse = np.abs(wrap_angle(planned_heading - headings)) > 0.5 * np.pi
        reverse &= moving & urgent
        # The direction the robot moves in at v > 0, before a reversal turns its tracked heading.
        facing = np.column_stack([np.cos(headings), np.sin(headings)])
        headings = np.where(reverse, headings + np.pi, headings)
        delta = self.reference[:, :2] - positions
        cos, sin = np.cos(headings), np.sin(headings)
        e_x = cos * delta[:, 0] + sin * delta[:, 1]
        e_y = -sin * delta[:, 0] + cos * delta[:, 1]
        e_theta = wrap_angle(planned_heading - headings)
        v = v_ref * np.cos(e_theta) + cfg.k_x * e_x
        w = w_ref + v_ref * (cfg.k_y * e_y + cfg.k_theta * np.sin(e_theta))
        # Facing far from the planned direction: turn first, do not drive off sideways (an
        # urgent move sooner: driving along the heading may lead into what it evades).
        limit = np.where(urgent, math.radians(cfg.urgent_turn_first_deg), 0.5 * np.pi)
        misaligned = np.abs(e_theta) > limit
        v = np.where(moving & ~misaligned, v, 0.0)
        w = np.where(moving & ~misaligned, w, cfg.turn_in_place_gain * e_theta)
        v = np.clip(np.where(reverse, -v, v), -max_speeds, max_speeds)
        if motion_limit is not None:
            slack = np.abs(v) * math.sin(math.radians(cfg.limit_slack_deg))
            factors = _limit_factors(v[:, None] * facing, motion_limit, slack)
            # A slowed robot must not chase a reference that ran on without it.
            slowed = factors < 1.0
            self.reference[slowed, :2] = positions[slowed]
            v = v * factors
        return np.column_stack([v, np.clip(w, -max_turn_rates, max_turn_rates)])


def _limit_factors(
    motion: np.ndarray, motion_limit: Callable[[np.ndarray], np.ndarray], slack: np.ndarray
) -> np.ndarray:
    """(n,) largest factors in [0, 1] by which the (n, 2) world-frame ``motion`` (m/s) passes
    ``motion_limit``, which reduces components towards something (a motion along a heading
    cannot change direction, only speed). A component within ``slack`` (n,) m/s of its limit
    passes whole."""
    limited = motion_limit(motion)
    over = np.abs(motion) > np.abs(limited) + slack[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(over, np.abs(limited) / np.abs(motion), 1.0)
    return np.clip(ratios.min(axis=1), 0.0, 1.0)

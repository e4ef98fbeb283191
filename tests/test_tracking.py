"""The Kanayama tracker that lets unicycles follow planned world-frame velocities."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panelnav.planners.tracking import TrackerConfig, UnicycleTracker, wrap_angle

DT = 0.1


def drive(
    tracker: UnicycleTracker,
    pose: np.ndarray,
    velocity: np.ndarray,
    steps: int,
    reversible: bool = False,
    max_speed: float = 0.2,
    max_turn_rate: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle kinematics under the tracker's commands; returns the final pose and commands."""
    pose = np.array(pose, dtype=float)
    commands = []
    for _ in range(steps):
        command = tracker.commands(
            pose[None, :2],
            pose[None, 2],
            np.asarray(velocity, float)[None],
            np.array([max_speed]),
            np.array([max_turn_rate]),
            DT,
            reversible=np.array([reversible]),
        )[0]
        commands.append(command)
        v, w = command
        pose[:2] += DT * v * np.array([math.cos(pose[2]), math.sin(pose[2])])
        pose[2] += DT * w
    return pose, np.array(commands)


def test_a_straight_reference_is_tracked_and_the_limits_hold() -> None:
    # The reference starts at the robot and runs along +x; the robot starts 0.4 rad off it,
    # swings out and comes back onto the line y = 0.05 it started on.
    pose, commands = drive(UnicycleTracker(), [0.0, 0.05, 0.4], [0.2, 0.0], steps=150)
    assert abs(pose[1] - 0.05) < 0.005
    assert abs(wrap_angle(pose[2])) < 0.05
    assert pose[0] == pytest.approx(150 * DT * 0.2, abs=0.1)
    assert np.all(np.abs(commands[:, 0]) <= 0.2 + 1e-12)
    assert np.all(np.abs(commands[:, 1]) <= 1.0 + 1e-12)
    assert np.all(commands[:, 0] >= 0.0)


def test_a_direction_behind_turns_on_the_spot_first() -> None:
    tracker = UnicycleTracker()
    _, commands = drive(tracker, [0.0, 0.0, 0.0], [-0.2, 0.0], steps=1)
    assert commands[0, 0] == 0.0 and abs(commands[0, 1]) == pytest.approx(1.0)


def test_a_reversible_robot_backs_along_a_direction_behind_it() -> None:
    # An evasive move straight behind a robot: it backs away at once instead of turning.
    start = np.array([0.0, 0.0, 0.3])
    pose, commands = drive(UnicycleTracker(), start, [-0.2, 0.0], steps=10, reversible=True)
    assert np.all(commands[:, 0] < 0.0)
    assert pose[0] < -0.15  # nearly 10 steps of 2 cm along -x
    turned, _ = drive(UnicycleTracker(), start, [-0.2, 0.0], steps=10)
    assert turned[0] > -0.05
    # A direction ahead is still driven forwards.
    _, ahead = drive(UnicycleTracker(), start, [0.2, 0.0], steps=3, reversible=True)
    assert np.all(ahead[:, 0] > 0.0)


def test_bad_tracker_settings_are_rejected() -> None:
    with pytest.raises(ValueError, match="k_y"):
        TrackerConfig(k_y=0.0)
    with pytest.raises(ValueError, match="min_speed_fraction"):
        TrackerConfig(min_speed_fraction=1.0)

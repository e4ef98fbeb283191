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
    motion_limit=None,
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
            motion_limit=motion_limit,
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


def test_an_urgent_move_far_off_the_heading_turns_first() -> None:
    # A dodge 70° off the heading, forwards or backwards: a robot aimed at the obstacle it
    # dodges would drive into it while turning, so it turns on the spot first; an ordinary
    # move drives on, and an urgent one within 60° of the heading drives at once.
    off = math.radians(70.0)
    start = [0.0, 0.0, 0.0]
    for direction in (off, math.pi - off):
        planned = 0.2 * np.array([math.cos(direction), math.sin(direction)])
        _, urgent = drive(UnicycleTracker(), start, planned, steps=1, reversible=True)
        assert urgent[0, 0] == 0.0 and urgent[0, 1] != 0.0
    planned = 0.2 * np.array([math.cos(off), math.sin(off)])
    _, ordinary = drive(UnicycleTracker(), start, planned, steps=1)
    assert ordinary[0, 0] > 0.0
    near = 0.2 * np.array([math.cos(0.5), math.sin(0.5)])
    _, urgent = drive(UnicycleTracker(), start, near, steps=1, reversible=True)
    assert urgent[0, 0] > 0.0
    # Turned to within 60° it drives; the turn takes it there within about a second.
    _, commands = drive(UnicycleTracker(), start, planned, steps=12, reversible=True)
    assert np.any(commands[:, 0] > 0.0)
    unlimited = UnicycleTracker(TrackerConfig(urgent_turn_first_deg=90.0))
    _, drives = drive(unlimited, start, planned, steps=1, reversible=True)
    assert drives[0, 0] > 0.0


def test_bad_tracker_settings_are_rejected() -> None:
    with pytest.raises(ValueError, match="k_y"):
        TrackerConfig(k_y=0.0)
    with pytest.raises(ValueError, match="min_speed_fraction"):
        TrackerConfig(min_speed_fraction=1.0)
    for bad in (-1.0, 90.0, float("nan"), "2"):
        with pytest.raises(ValueError, match="limit_slack_deg"):
            TrackerConfig(limit_slack_deg=bad)
    for bad in (0.0, 91.0, float("nan")):
        with pytest.raises(ValueError, match="urgent_turn_first_deg"):
            TrackerConfig(urgent_turn_first_deg=bad)


def _wall_at(y_wall: float, buffer: float, taper: float, radius: float = 0.125):
    """The panel planner's wall limit for one wall along ``y = y_wall`` above the robot."""
    from panelnav.planners.multi import wall_limited_velocities

    def limit(velocities: np.ndarray, positions: np.ndarray) -> np.ndarray:
        return wall_limited_velocities(
            velocities,
            positions,
            np.full(len(positions), radius),
            (-100.0, -100.0, 100.0, y_wall),
            np.full(len(positions), 0.2),
            buffer,
            taper,
        )

    return limit


def test_the_motion_along_the_heading_obeys_the_planners_wall_limit() -> None:
    """A unicycle 35° off a planned direction along a wall, heading into it: without the limit
    its enclosing disc drifts into the wall while it turns; with it, it approaches no faster
    than the planner allows (at the buffer: not at all), turns, and then slides along."""
    y_wall, buffer, taper, radius = 0.5, 0.03, 0.15, 0.125
    wall = _wall_at(y_wall, buffer, taper, radius)
    start = [0.0, y_wall - radius - buffer - 0.005, math.radians(35.0)]
    for limited in (False, True):
        tracker = UnicycleTracker()
        pose = np.array(start)
        closest = math.inf
        for _ in range(80):
            here = pose[None, :2].copy()
            limit = (lambda v, here=here: wall(v, here)) if limited else None
            pose, _ = drive(tracker, pose, [0.2, 0.0], steps=1, motion_limit=limit)
            closest = min(closest, y_wall - radius - pose[1])
        if limited:
            # The slack lets it lean in by at most v sin(slack) / (v_r k_θ) (5.8 mm here).
            cfg = TrackerConfig()
            lean = 0.2 * math.sin(math.radians(cfg.limit_slack_deg)) / (0.2 * cfg.k_theta)
            assert closest >= buffer - lean
            assert abs(wrap_angle(pose[2])) < 0.1 and pose[0] > 0.5
        else:
            assert closest < 0.0  # the disc crossed the wall: the graze the limit prevents


def test_a_reversing_robot_is_limited_along_its_backward_motion() -> None:
    """Driving backwards towards the wall counts as approaching it."""
    y_wall, buffer = 0.5, 0.03
    wall = _wall_at(y_wall, buffer, 0.15)
    pose = np.array([0.0, y_wall - 0.125 - buffer, -math.pi / 2])  # facing away, at the buffer
    free, _ = drive(UnicycleTracker(), pose, [0.0, 0.2], steps=1, reversible=True)
    held, commands = drive(
        UnicycleTracker(),
        pose,
        [0.0, 0.2],
        steps=1,
        reversible=True,
        motion_limit=lambda v: wall(v, pose[None, :2]),
    )
    assert free[1] > pose[1]
    assert abs(commands[0, 0]) < 1e-12 and held[1] == pytest.approx(pose[1], abs=1e-12)

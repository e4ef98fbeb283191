"""How a command becomes motion: holonomic velocity or differential drive (unicycle).

A dynamics model turns a physical command per robot into the velocity of the robot's kinematic
control body, which drags the robot through force-bounded joints (see ``world.py``). Commands
beyond a robot's limits are clipped, as documented on each model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np


@dataclass(frozen=True)
class Holonomic:
    """Command ``(vx, vy)``: velocity in the world frame, m/s. Rotation is locked.

    A command faster than the robot's ``max_speed`` is scaled down to ``max_speed`` (direction
    kept).
    """

    name: ClassVar[str] = "holonomic"
    locks_rotation: ClassVar[bool] = True
    steers_per_substep: ClassVar[bool] = False

    def command_bounds(self, max_speeds: np.ndarray, max_turn_rates: np.ndarray) -> np.ndarray:
        """(n, 2) per-component magnitude of a full-scale command (action 1.0)."""
        return np.column_stack([max_speeds, max_speeds])

    def clip(
        self, commands: np.ndarray, max_speeds: np.ndarray, max_turn_rates: np.ndarray
    ) -> np.ndarray:
        """Commands limited to the robots' speed: (n, 2) world-frame m/s."""
        speed = np.sqrt((commands * commands).sum(axis=1))
        if not (speed > max_speeds).any():
            return commands.copy()
        scale = np.where(speed > max_speeds, max_speeds / np.maximum(speed, 1e-12), 1.0)
        return commands * scale[:, None]

    def clip_rows(
        self, commands: list[list[float]], max_speeds: list[float], max_turn_rates: list[float]
    ) -> list[list[float]]:
        """``clip`` on Python floats, row by row (the same arithmetic, so the same result)."""
        clipped = []
        for (vx, vy), max_speed in zip(commands, max_speeds, strict=True):
            speed = math.sqrt(vx * vx + vy * vy)
            if speed > max_speed:
                scale = max_speed / max(speed, 1e-12)
                clipped.append([vx * scale, vy * scale])
            else:
                clipped.append([vx, vy])
        return clipped

    def control_velocities(
        self, commands: np.ndarray, headings: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Control-body linear (n, 2) world m/s and angular (n,) rad/s velocities."""
        return commands, np.zeros(len(commands))

    def control_velocity_rows(
        self, commands: list[list[float]], headings: list[float]
    ) -> tuple[list[tuple[float, float]], list[float]]:
        """``control_velocities`` on Python floats: per robot, linear and angular velocity."""
        return [(vx, vy) for vx, vy in commands], [0.0] * len(commands)


@dataclass(frozen=True)
class Unicycle:
    """Command ``(v, omega)``: forward speed along the heading, m/s, and turn rate, rad/s.

    ``v`` is clipped to ``[-max_speed, max_speed]`` and ``omega`` to ``[-max_turn_rate,
    max_turn_rate]``. The drive direction follows the body's heading at every physics substep, so
    the robot does not slip sideways (the joint force that holds it is bounded, like tyre
    friction; a collision can still shove it).
    """

    name: ClassVar[str] = "unicycle"
    locks_rotation: ClassVar[bool] = False
    steers_per_substep: ClassVar[bool] = True

    def command_bounds(self, max_speeds: np.ndarray, max_turn_rates: np.ndarray) -> np.ndarray:
        """(n, 2) magnitude of a full-scale command (action 1.0): (max_speed, max_turn_rate)."""
        return np.column_stack([max_speeds, max_turn_rates])

    def clip(
        self, commands: np.ndarray, max_speeds: np.ndarray, max_turn_rates: np.ndarray
    ) -> np.ndarray:
        """Commands limited to the robots' speed and turn rate: (n, 2) (m/s, rad/s)."""
        limits = np.stack([max_speeds, max_turn_rates], axis=1)
        return np.clip(commands, -limits, limits)

    def clip_rows(
        self, commands: list[list[float]], max_speeds: list[float], max_turn_rates: list[float]
    ) -> list[list[float]]:
        """``clip`` on Python floats, row by row (the same arithmetic, so the same result)."""
        clipped = []
        for (v, omega), max_speed, max_turn in zip(
            commands, max_speeds, max_turn_rates, strict=True
        ):
            if not -max_speed <= v <= max_speed:
                v = max_speed if v > max_speed else -max_speed
            if not -max_turn <= omega <= max_turn:
                omega = max_turn if omega > max_turn else -max_turn
            clipped.append([v, omega])
        return clipped

    def control_velocities(
        self, commands: np.ndarray, headings: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Control-body linear (n, 2) world m/s and angular (n,) rad/s velocities."""
        forward = np.column_stack([np.cos(headings), np.sin(headings)])
        return commands[:, :1] * forward, commands[:, 1].copy()

    def control_velocity_rows(
        self, commands: list[list[float]], headings: list[float]
    ) -> tuple[list[tuple[float, float]], list[float]]:
        """``control_velocities`` on Python floats: per robot, linear and angular velocity."""
        cos, sin = np.cos(headings).tolist(), np.sin(headings).tolist()
        linear = [(v * c, v * s) for (v, _), c, s in zip(commands, cos, sin, strict=True)]
        return linear, [omega for _, omega in commands]


DYNAMICS = {"holonomic": Holonomic, "unicycle": Unicycle}
"""Dynamics models by name."""

Dynamics = Holonomic | Unicycle


def make_dynamics(name: str | Dynamics) -> Dynamics:
    """A dynamics model from its name (``holonomic`` or ``unicycle``) or an instance."""
    if isinstance(name, Holonomic | Unicycle):
        return name
    if name not in DYNAMICS:
        raise ValueError(f"dynamics: expected one of {sorted(DYNAMICS)}, got {name!r}")
    return DYNAMICS[name]()

"""The environment's options: a frozen dataclass, every field validated at construction."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from panelnav.envs.dynamics import DYNAMICS
from panelnav.envs.rewards import RewardWeights
from panelnav.envs.scenario import Scenario

COLLISION_MODES = ("continue", "terminate")
RENDER_MODES = ("human", "rgb_array")


@dataclass(frozen=True)
class NavConfig:
    """Options of the navigation environment (all keyword arguments of ``nav_v0.parallel_env``)."""

    scenario: str | Path | Scenario = "paper_example_1"
    """A built-in name, a path to a TOML scenario file, or a Scenario."""
    scenario_params: dict[str, Any] = field(default_factory=dict)
    """Keyword overrides for a built-in scenario, e.g. ``{"n": 16}`` for ``circle_swap``."""
    randomize_scenario: bool = False
    """Draw a new ``seed`` for a seeded built-in (``random_clutter``) from the env RNG on every
    reset, so each episode is a new layout (the number of robots stays the same)."""
    dynamics: str = "holonomic"
    """``holonomic`` (action = world-frame velocity) or ``unicycle`` (forward speed, turn rate)."""
    lidar_rays: int = 32
    """Lidar rays per robot, evenly spaced over 360 degrees, ray 0 along the heading."""
    lidar_range: float = 3.0
    """Lidar range, metres; a ray that hits nothing reads this value."""
    n_neighbours: int = 4
    """Nearest other robots observed (fewer present: masked slots)."""
    neighbour_range: float = 3.0
    """Robots farther than this (centre to centre, metres) are not observed as neighbours."""
    reward_weights: RewardWeights = field(default_factory=RewardWeights)
    """Weights of the reward terms."""
    collision: str = "continue"
    """What a contact does: ``continue`` (penalty only) or ``terminate`` the robot (it then
    stays in place as an obstacle)."""
    time_limit: float | None = None
    """Episode length override, seconds (default: the scenario's)."""
    render_mode: str | None = None
    """``None``, ``rgb_array`` or ``human``."""
    render_size: int = 640
    """Width of rendered frames, pixels (height follows the arena's aspect ratio)."""
    render_lidar: bool = False
    """Draw every robot's lidar rays."""

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, str | Path | Scenario):
            raise ValueError(
                f"scenario: expected a name, a path or a Scenario, got {self.scenario!r}"
            )
        if not isinstance(self.scenario_params, dict):
            raise ValueError(f"scenario_params: expected a dict, got {self.scenario_params!r}")
        if self.dynamics not in DYNAMICS:
            raise ValueError(f"dynamics: expected one of {sorted(DYNAMICS)}, got {self.dynamics!r}")
        for name in ("randomize_scenario", "render_lidar"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: expected True or False, got {getattr(self, name)!r}")
        for name, low in (("lidar_rays", 1), ("n_neighbours", 0), ("render_size", 64)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
        for name in ("lidar_range", "neighbour_range"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")
        if not isinstance(self.reward_weights, RewardWeights):
            raise ValueError(
                f"reward_weights: expected a RewardWeights, got {self.reward_weights!r}"
            )
        if self.collision not in COLLISION_MODES:
            raise ValueError(
                f"collision: expected one of {COLLISION_MODES}, got {self.collision!r}"
            )
        if self.time_limit is not None and (
            not isinstance(self.time_limit, int | float)
            or not math.isfinite(self.time_limit)
            or self.time_limit <= 0
        ):
            raise ValueError(f"time_limit: expected None or a number > 0, got {self.time_limit!r}")
        if self.render_mode is not None and self.render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode: expected None or one of {RENDER_MODES}, got {self.render_mode!r}"
            )

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> NavConfig:
        """Build from keyword arguments; an unknown option is an error naming it."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise TypeError(f"unknown option(s) {unknown}; known options: {sorted(known)}")
        weights = kwargs.get("reward_weights")
        if isinstance(weights, dict):
            try:
                kwargs["reward_weights"] = RewardWeights(**weights)
            except TypeError as error:
                raise ValueError(f"reward_weights: {error}") from None
        return cls(**kwargs)

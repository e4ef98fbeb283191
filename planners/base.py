"""The interface every scripted planner implements: world snapshot in, velocities out.

A planner reads the same world snapshot a ground station would (robot poses, goals, obstacle
polygons; see ``panelnav.envs.snapshot.WorldSnapshot``, duck-typed here) and returns one desired
velocity per robot in the world frame. Policies (``panelnav.planners.policy``) turn these into
env actions.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class PlanResult:
    """One control cycle's plan.

    ``velocities`` is (n, 2), world frame, m/s, one row per robot in snapshot order; rows of
    robots that are not active are zero. ``diagnostics`` maps a name to an (n,) array of
    per-robot values (planner specific, e.g. ``a_max`` for the panel method). ``urgent``
    (n,) bool marks evasive velocities that must be followed at once: a unicycle tracking one
    drives backwards rather than turning on the spot first (None: none are).
    ``motion_limit`` is the limit the planner applied to its velocities, as a function of (n, 2)
    world-frame velocities (m/s) returning them limited (e.g. no approach to a wall faster than
    allowed near it); a robot that cannot follow its planned velocity exactly (a unicycle moves
    along its heading) has its own motion limited by it (None: no limit).
    """

    velocities: np.ndarray
    diagnostics: Mapping[str, np.ndarray] = field(default_factory=dict)
    urgent: np.ndarray | None = None
    motion_limit: Callable[[np.ndarray], np.ndarray] | None = None


@runtime_checkable
class Planner(Protocol):
    """A scripted multi-robot planner."""

    def reset(self, rng: np.random.Generator) -> None:
        """Start a new episode; ``rng`` is the only randomness the planner may use."""

    def plan(self, snapshot: Any) -> PlanResult:
        """Plan one control cycle from a world snapshot."""

"""Policies: the one interface through which the benchmark drives an environment.

A policy maps the current env (and its latest observations) to one action per live agent:

    policy.reset(seed)                       # new episode; the policy's only randomness
    actions = policy.act(env, observations)  # {agent: action in the env's action space}

Scripted planners read ``env.unwrapped.snapshot()`` (the world as a ground station sees it)
and ignore ``observations``; learned agents read ``observations`` only. :class:`PlannerPolicy`
turns any :class:`~panelnav.planners.base.Planner` into a policy: holonomic robots get the
planned velocity as their command; unicycles track it with the Kanayama tracker.
"""

from __future__ import annotations

import time
from typing import Any, Protocol, runtime_checkable

import numpy as np

from panelnav.planners.base import Planner, PlanResult
from panelnav.planners.tracking import TrackerConfig, UnicycleTracker


@runtime_checkable
class Policy(Protocol):
    """Anything the benchmark harness can drive an env with."""

    name: str

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode; ``seed`` seeds the policy's own randomness, if any."""

    def act(
        self, env: Any, observations: dict[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """One action per agent in ``env.agents``."""


class PlannerPolicy:
    """Drives the env's robots with a scripted planner.

    Args:
        planner: the planner (reads world snapshots, returns world-frame velocities).
        name: label for tables and plots.
        tracker: tracker settings for unicycle robots.
    """

    def __init__(
        self, planner: Planner, name: str | None = None, tracker: TrackerConfig | None = None
    ) -> None:
        self.planner = planner
        self.name = name or type(planner).__name__
        self.tracker = UnicycleTracker(tracker)
        self.last_plan: PlanResult | None = None
        self.last_planning_time_s = 0.0
        """Wall-clock time of the last ``plan`` call, seconds."""
        self._seeded = False
        self._episode_world: Any = None

    def reset(self, seed: int | None = None) -> None:
        """New episode: reseed the planner and forget tracking references."""
        self._seeded = True
        self.planner.reset(np.random.default_rng(seed))
        self.tracker.reset()
        self.last_plan = None

    def plan(self, env: Any) -> PlanResult:
        """The planner's result for the env's current state."""
        base = env.unwrapped
        if base.world is not self._episode_world:
            if not self._seeded:
                # A new episode began without reset(seed): draw the planner's RNG from the env's.
                self.planner.reset(base.np_random.spawn(1)[0])
                self.tracker.reset()
            self._episode_world = base.world
            self._seeded = False
        snapshot = base.snapshot()
        start = time.perf_counter()
        result = self.planner.plan(snapshot)
        self.last_planning_time_s = time.perf_counter() - start
        self.last_plan = result
        return result

    def act(
        self, env: Any, observations: dict[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """Actions in [-1, 1]² for every live agent."""
        base = env.unwrapped
        result = self.plan(env)
        world = base.world
        velocities = np.asarray(result.velocities, dtype=float)
        if world.dynamics.name == "holonomic":
            actions = velocities / world.max_speeds[:, None]
        else:
            positions, headings, _, _ = world.robot_state()
            commands = self.tracker.commands(
                positions,
                headings,
                velocities,
                world.max_speeds,
                world.max_turn_rates,
                world.scenario.control_dt,
                reversible=result.urgent,
                motion_limit=result.motion_limit,
            )
            actions = commands / np.column_stack([world.max_speeds, world.max_turn_rates])
        actions = np.clip(actions, -1.0, 1.0).astype(np.float32)
        index = {agent: i for i, agent in enumerate(base.possible_agents)}
        return {agent: actions[index[agent]] for agent in env.agents}


def panel_policy(mode: str = "robust", **config: Any) -> PlannerPolicy:
    """The panel-method planner as a policy (``mode`` ``robust`` or ``paper``)."""
    from panelnav.planners.multi import PanelConfig, PanelMethodPlanner

    base = PanelConfig.paper() if mode == "paper" else PanelConfig.robust()
    if mode not in ("paper", "robust"):
        raise ValueError(f"mode: expected 'paper' or 'robust', got {mode!r}")
    if config:
        from dataclasses import replace

        base = replace(base, **config)
    return PlannerPolicy(PanelMethodPlanner(base), name=f"panel-{mode}")


class PanelPolicy(PlannerPolicy):
    """The panel method as the env's reference policy (robust mode by default).

    Args:
        mode: ``robust`` (default) or ``paper`` (the literal algorithm).
        tracker: tracker settings for unicycle robots.
        **config: overrides of :class:`~panelnav.planners.multi.PanelConfig` fields.
    """

    def __init__(
        self, mode: str = "robust", tracker: TrackerConfig | None = None, **config: Any
    ) -> None:
        built = panel_policy(mode, **config)
        super().__init__(built.planner, name=built.name, tracker=tracker)

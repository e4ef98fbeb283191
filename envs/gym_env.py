"""Gymnasium single-robot view of the navigation environment (``panelnav/Nav-v0``).

One robot (``agent``) is controlled through the Gymnasium API; the scenario's other robots, if
any, are driven by ``others_policy`` (default: they hold still, as obstacles).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from panelnav.envs.nav_env import NavParallelEnv

OthersPolicy = Callable[[NavParallelEnv, list[str]], dict[str, np.ndarray]]
"""Called as ``others_policy(parallel_env, agents)``; returns an action for each of ``agents``."""


def hold_still(env: NavParallelEnv, agents: list[str]) -> dict[str, np.ndarray]:
    """Zero action for every other robot."""
    return {agent: np.zeros(2, dtype=np.float32) for agent in agents}


class SingleRobotNavEnv(gym.Env):
    """One robot of a navigation scenario as a Gymnasium env.

    Args:
        agent: index of the controlled robot.
        others_policy: drives the other robots (see :data:`OthersPolicy`).
        **options: :class:`~panelnav.envs.config.NavConfig` options of the underlying env.

    The episode terminates when the controlled robot terminates (arrives, or collides with
    ``collision="terminate"``) and truncates at the time limit. ``info`` is the controlled
    robot's info from the parallel env.
    """

    metadata: ClassVar[dict] = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self, agent: int = 0, others_policy: OthersPolicy | None = None, **options: Any
    ) -> None:
        self.parallel = NavParallelEnv(**options)
        if isinstance(agent, bool) or not isinstance(agent, int):
            raise ValueError(f"agent: expected a robot index, got {agent!r}")
        if not 0 <= agent < len(self.parallel.possible_agents):
            raise ValueError(
                f"agent: index {agent} out of range for {len(self.parallel.possible_agents)} robots"
            )
        self.agent = self.parallel.possible_agents[agent]
        self.others_policy = others_policy or hold_still
        self.observation_space = self.parallel.observation_space(self.agent)
        self.action_space = self.parallel.action_space(self.agent)
        self.render_mode = self.parallel.render_mode
        self.metadata = {**self.metadata, "render_fps": self.parallel.metadata["render_fps"]}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        """Start an episode; ``seed`` seeds the underlying env's RNG."""
        super().reset(seed=seed)
        observations, infos = self.parallel.reset(seed=seed, options=options)
        return observations[self.agent], infos[self.agent]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Act for the controlled robot; the others act through ``others_policy``."""
        others = [a for a in self.parallel.agents if a != self.agent]
        actions = dict(self.others_policy(self.parallel, others)) if others else {}
        actions[self.agent] = action
        observations, rewards, terminations, truncations, infos = self.parallel.step(actions)
        return (
            observations[self.agent],
            rewards[self.agent],
            terminations[self.agent],
            truncations[self.agent],
            infos[self.agent],
        )

    def render(self) -> np.ndarray | None:
        """See :meth:`NavParallelEnv.render`."""
        return self.parallel.render()

    def close(self) -> None:
        """Close the underlying env."""
        self.parallel.close()

"""Gymnasium registration of ``panelnav/Nav-v0`` (also run through the entry point)."""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "panelnav/Nav-v0"


def register_envs() -> None:
    """Register the single-robot env with Gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="panelnav.envs.gym_env:SingleRobotNavEnv")

"""Versioned entry point of the navigation environment (PettingZoo style).

``parallel_env(**options)`` is the ParallelEnv, ``env(**options)`` its AEC view, and
``raw_env`` the unwrapped class. Behaviour that changes published results gets a new version.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec

from panelnav.envs.nav_env import NavParallelEnv

raw_env = NavParallelEnv


def parallel_env(**options: Any) -> NavParallelEnv:
    """The multi-robot navigation ParallelEnv; options are ``NavConfig`` fields."""
    return NavParallelEnv(**options)


def env(**options: Any):
    """The AEC (turn-based) view of :func:`parallel_env`, via PettingZoo's converter."""
    return parallel_to_aec(NavParallelEnv(**options))


__all__ = ["env", "parallel_env", "raw_env"]

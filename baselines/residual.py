"""Residual policy: the reference planner's command plus a bounded, learned correction.

The applied action of robot ``i`` is ``clip(a_ref_i + scale * clip(c_i, -1, 1), -1, 1)``, where
``a_ref_i`` is the reference policy's action (the panel method, robust mode, by default) and
``c_i`` the network's output. A network that outputs zero reproduces the planner exactly, so
training starts from the planner's behaviour and only learns what it misses.

- :class:`ResidualParallelEnv` wraps the ParallelEnv for training: each robot's observation is
  the env's observation followed by its reference action (2 values in [-1, 1]); the action is
  the correction ``c``. Infos gain ``reference_action`` and ``applied_action``.
- :class:`ResidualPolicy` is the same composition as a benchmark policy, built from a saved
  model file (the correction scale and reference are read from the model's metadata).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import BaseParallelWrapper

from panelnav.planners.policy import Policy

METADATA_ATTRIBUTE = "panelnav_metadata"
"""Attribute of a saved SB3 model holding panelnav's training metadata (a JSON-ready dict:
``variant``, ``env_options``, and for residual models ``correction_scale`` and ``reference``)."""


def model_metadata(path: str | Path) -> dict[str, Any]:
    """The ``panelnav_metadata`` of a saved SB3 model file, read from the zip without loading
    the network ({} if the model has none)."""
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    metadata = data.get(METADATA_ATTRIBUTE)
    return dict(metadata) if isinstance(metadata, dict) else {}


def is_residual_model(path: str | Path) -> bool:
    """Whether the model file at ``path`` was trained as a residual policy (it then needs
    :class:`ResidualPolicy`, not a plain SB3 adapter)."""
    try:
        return model_metadata(path).get("variant") == "residual"
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return False


def make_reference(name: str) -> Policy:
    """A reference policy by name: ``panel`` (robust), ``panel-paper`` or ``straight``."""
    if name in ("panel", "panel-robust"):
        from panelnav.planners.policy import PanelPolicy

        return PanelPolicy(mode="robust")
    if name == "panel-paper":
        from panelnav.planners.policy import PanelPolicy

        return PanelPolicy(mode="paper")
    if name == "straight":
        from panelnav.planners.policy import PlannerPolicy
        from panelnav.planners.straight import StraightToGoalPlanner

        return PlannerPolicy(StraightToGoalPlanner(), name="straight")
    raise ValueError(f"reference: expected 'panel', 'panel-paper' or 'straight', got {name!r}")


def compose_action(
    reference_action: np.ndarray, correction: np.ndarray, correction_scale: float
) -> np.ndarray:
    """``clip(reference + scale * clip(correction, -1, 1), -1, 1)`` as float32, shape (..., 2)."""
    correction = np.clip(np.asarray(correction, dtype=np.float64), -1.0, 1.0)
    applied = np.asarray(reference_action, dtype=np.float64) + correction_scale * correction
    return np.clip(applied, -1.0, 1.0).astype(np.float32)


def augmented_space(space: spaces.Box) -> spaces.Box:
    """``space`` with two more components in [-1, 1] (the reference action) appended."""
    low = np.concatenate([space.low, -np.ones(2, dtype=space.dtype)])
    high = np.concatenate([space.high, np.ones(2, dtype=space.dtype)])
    return spaces.Box(low=low, high=high, dtype=np.float32)


class ResidualParallelEnv(BaseParallelWrapper):
    """A ParallelEnv whose actions are corrections to a reference policy (module docstring).

    Args:
        env: a ``nav_v0`` ParallelEnv.
        reference: the reference policy (reset with the env's seed on every ``reset``).
        correction_scale: largest change of each action component the correction can make
            (in action units, where 1 is the robot's speed or turn-rate limit).
    """

    def __init__(self, env: ParallelEnv, reference: Policy, correction_scale: float) -> None:
        super().__init__(env)
        if not 0.0 < float(correction_scale) <= 2.0:
            raise ValueError(
                f"correction_scale: expected a number in (0, 2], got {correction_scale}"
            )
        self.reference = reference
        self.correction_scale = float(correction_scale)
        first = env.possible_agents[0]
        self._observation_space = augmented_space(env.observation_space(first))
        self._reference_actions: dict[str, np.ndarray] = {}

    def observation_space(self, agent: str) -> spaces.Box:
        """The env's observation space plus the 2 reference-action components."""
        self.env.observation_space(agent)  # validates the name
        return self._observation_space

    def _augment(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        zero = np.zeros(2, dtype=np.float32)
        return {
            agent: np.concatenate([obs, self._reference_actions.get(agent, zero)]).astype(
                np.float32
            )
            for agent, obs in observations.items()
        }

    def _plan(self, observations: dict[str, np.ndarray]) -> None:
        if self.env.agents:
            self._reference_actions = {
                a: np.asarray(v, dtype=np.float32)
                for a, v in self.reference.act(self.env, observations).items()
            }
        else:
            self._reference_actions = {}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Reset the env and the reference policy (with the same seed)."""
        observations, infos = self.env.reset(seed=seed, options=options)
        self.reference.reset(seed)
        self._plan(observations)
        return self._augment(observations), infos

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        """Apply ``reference + scale * correction`` for every live robot, then plan the next
        reference actions."""
        applied = {}
        for agent, correction in actions.items():
            if agent not in self._reference_actions:
                raise ValueError(f"actions: agent {agent!r} is not active")
            applied[agent] = compose_action(
                self._reference_actions[agent], correction, self.correction_scale
            )
        used = self._reference_actions
        observations, rewards, terminations, truncations, infos = self.env.step(applied)
        for agent in infos:
            infos[agent] = {
                **infos[agent],
                "reference_action": used[agent],
                "applied_action": applied[agent],
            }
        self._plan(observations)
        return self._augment(observations), rewards, terminations, truncations, infos


class ResidualPolicy:
    """A trained residual model as a benchmark policy (``reset(seed)``, ``act(env, obs)``).

    Args:
        model: path of the saved ``.zip`` (loaded with ``PPO.load``) or a loaded model.
        reference: the reference policy; default: the one named in the model's metadata.
        correction_scale: default: the one in the model's metadata.
        deterministic: act with the mean correction (the default, as in evaluation).
        name: label for tables.
    """

    def __init__(
        self,
        model: str | Path | Any,
        reference: Policy | None = None,
        correction_scale: float | None = None,
        deterministic: bool = True,
        name: str = "residual",
    ) -> None:
        if isinstance(model, str | Path):
            from stable_baselines3 import PPO

            model = PPO.load(str(model), device="cpu")
        self.model = model
        metadata = dict(getattr(model, METADATA_ATTRIBUTE, None) or {})
        if correction_scale is None:
            if "correction_scale" not in metadata:
                raise ValueError(
                    "ResidualPolicy: the model has no correction_scale in its metadata; "
                    "pass correction_scale="
                )
            correction_scale = float(metadata["correction_scale"])
        self.correction_scale = float(correction_scale)
        self.reference = reference or make_reference(str(metadata.get("reference", "panel")))
        self.deterministic = deterministic
        self.name = name

    def reset(self, seed: int | None = None) -> None:
        """New episode: reset the reference policy with ``seed``."""
        self.reference.reset(seed)

    def act(
        self, env: Any, observations: dict[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """Reference action plus the model's correction for every live robot."""
        if observations is None:
            raise ValueError(f"{self.name}: a learned policy needs the env's observations")
        agents = list(env.agents)
        if not agents:
            return {}
        reference = self.reference.act(env, observations)
        batch = np.stack(
            [
                np.concatenate([observations[a], np.asarray(reference[a], dtype=np.float32)])
                for a in agents
            ]
        ).astype(np.float32)
        corrections, _ = self.model.predict(batch, deterministic=self.deterministic)
        corrections = np.asarray(corrections).reshape(len(agents), -1)
        return {
            a: compose_action(reference[a], corrections[k], self.correction_scale)
            for k, a in enumerate(agents)
        }

"""Policy-network parts shared by the learned baselines.

:class:`BoundsScaledExtractor` maps every observation component from its ``Box`` bounds to
[-1, 1] inside the network, so a saved model needs nothing but raw env observations: no
``VecNormalize`` statistics to carry around, and ``PPO.load(path).predict(obs)`` just works.
The bounds of the goal offset are loose (two arena diagonals), so the extractor can also append
the goal's direction and a squashed distance, which stay informative at every range.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor


class BoundsScaledExtractor(BaseFeaturesExtractor):
    """Affine map of a flat ``Box`` observation from ``[low, high]`` to ``[-1, 1]``.

    Components with an infinite or empty range pass through unchanged. The scale and offset
    are buffers computed from the observation space alone, so they are rebuilt identically
    when a model is loaded.

    Args:
        observation_space: a 1-D ``Box``.
        goal_slice: ``(start, stop)`` of the 2-D goal offset in the observation (``nav_v0``:
            ``(0, 2)``, robot frame, metres) to append its unit direction and
            ``tanh(distance / goal_scale_m)``; ``None`` appends nothing.
        goal_scale_m: distance scale of the squashed goal distance, metres.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        goal_slice: tuple[int, int] | None = None,
        goal_scale_m: float = 2.0,
    ) -> None:
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(f"observation_space: expected a 1-D Box, got {observation_space}")
        size = int(observation_space.shape[0])
        if goal_slice is not None:
            start, stop = (int(v) for v in goal_slice)
            if stop - start != 2 or not 0 <= start < stop <= size:
                raise ValueError(f"goal_slice: expected 2 components in {size}, got {goal_slice}")
            goal_slice = (start, stop)
        if not goal_scale_m > 0:
            raise ValueError(f"goal_scale_m: expected > 0, got {goal_scale_m}")
        super().__init__(observation_space, features_dim=size + (3 if goal_slice else 0))
        self.goal_slice = goal_slice
        self.goal_scale_m = float(goal_scale_m)
        low = np.asarray(observation_space.low, dtype=np.float64)
        high = np.asarray(observation_space.high, dtype=np.float64)
        finite = np.isfinite(low) & np.isfinite(high) & (high > low)
        centre = np.where(finite, 0.5 * (low + high), 0.0)
        half_range = np.where(finite, 0.5 * (high - low), 1.0)
        self.register_buffer("centre", torch.as_tensor(centre, dtype=torch.float32))
        self.register_buffer("inverse_half_range", torch.as_tensor(1.0 / half_range).float())

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """(batch, d) raw observations -> (batch, features_dim) features."""
        scaled = (observations - self.centre) * self.inverse_half_range
        if self.goal_slice is None:
            return scaled
        goal = observations[:, self.goal_slice[0] : self.goal_slice[1]]
        distance = torch.linalg.vector_norm(goal, dim=1, keepdim=True)
        direction = goal / torch.clamp(distance, min=1e-6)
        return torch.cat([scaled, direction, torch.tanh(distance / self.goal_scale_m)], dim=1)

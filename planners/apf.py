"""Artificial potential fields (Khatib 1986): attraction to the goal, repulsion from obstacles.

A classical baseline with the classical flaw kept on purpose: the field has local minima (a
robot in front of a concave obstacle stops there), and nothing random helps it out.
World frame, metres, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from panelnav.planners.base import PlanResult


@dataclass(frozen=True)
class PotentialFieldConfig:
    """Gains and distances of the potential field. The commanded velocity is the negative
    gradient of the potential, capped at each robot's speed limit."""

    attractive_gain_per_s: float = 1.0
    """k: within ``quadratic_radius_m`` of the goal the attraction is ``k * d`` m/s towards
    the goal (quadratic potential), 1/s."""
    quadratic_radius_m: float = 1.0
    """d*: beyond it the attraction has constant magnitude ``k * d*`` m/s (conic potential),
    metres."""
    repulsive_gain_m3_per_s: float = 0.05
    """η: an obstacle at clearance ρ < ρ0 pushes with ``η (1/ρ - 1/ρ0) / ρ²`` m/s, m³/s."""
    influence_distance_m: float = 1.0
    """ρ0: obstacles farther than this (clearance) exert no force, metres."""
    min_clearance_m: float = 1e-3
    """Clearances below this (touching or overlapping) are clamped to it, keeping the
    repulsion finite, metres."""

    def __post_init__(self) -> None:
        for name in (
            "attractive_gain_per_s",
            "quadratic_radius_m",
            "repulsive_gain_m3_per_s",
            "influence_distance_m",
            "min_clearance_m",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if self.min_clearance_m >= self.influence_distance_m:
            raise ValueError(
                f"min_clearance_m ({self.min_clearance_m}) must be below "
                f"influence_distance_m ({self.influence_distance_m})"
            )


def _closest_points_on_polygons(
    points: np.ndarray, polygons: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Closest boundary point of every polygon to every point, and whether the point is inside.

    Args:
        points: (n, 2) query points, metres.
        polygons: P closed polygons, each (k, 2), metres.

    Returns:
        ``(closest, inside)``: (n, P, 2) closest boundary points and (n, P) bool (even-odd).
    """
    n, n_polygons = points.shape[0], len(polygons)
    sizes = np.array([len(p) for p in polygons])
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    starts = np.concatenate(polygons)  # (S, 2)
    following = np.arange(1, len(starts) + 1)
    following[first + sizes - 1] = first  # each polygon closes on its first vertex
    ends = starts[following]
    edges = ends - starts
    rel = points[:, None, :] - starts[None, :, :]  # (n, S, 2)
    edge_len_sq = np.einsum("sj,sj->s", edges, edges)
    along = np.einsum("nsj,sj->ns", rel, edges)
    along = np.clip(
        np.divide(along, edge_len_sq, out=np.zeros_like(along), where=edge_len_sq > 0.0),
        0.0,
        1.0,
    )
    foot = starts[None, :, :] + along[..., None] * edges[None, :, :]  # (n, S, 2)
    dist_sq = np.sum((points[:, None, :] - foot) ** 2, axis=-1)

    # Per polygon, the edge with the smallest distance: pad the groups to equal length.
    width = int(sizes.max())
    slot = np.arange(width)
    index = first[:, None] + np.minimum(slot[None, :], sizes[:, None] - 1)  # (P, width)
    padded = np.where(slot[None, :] < sizes[:, None], 0.0, np.inf)[None] + dist_sq[:, index]
    best = index[np.arange(n_polygons)[None, :], np.argmin(padded, axis=-1)]  # (n, P)
    closest = foot[np.arange(n)[:, None], best]

    # Even-odd crossing count of a ray towards +x.
    py = points[:, 1:2]
    straddle = (starts[None, :, 1] > py) != (ends[None, :, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = (
            starts[None, :, 0] + (py - starts[None, :, 1]) * edges[None, :, 0] / edges[None, :, 1]
        )
    crossings = (straddle & (points[:, 0:1] < x_cross)).astype(np.int64)
    inside = (np.add.reduceat(crossings, first, axis=1) % 2) == 1
    return closest, inside


class PotentialFieldPlanner:
    """Khatib-style potential field planner.

    Attraction: quadratic near the goal, conic beyond ``quadratic_radius_m``. Repulsion: from
    the closest point of every obstacle polygon (static, moving, walls) and of every other
    robot's body, with clearance measured from the robot's bounding circle (half the diagonal
    of its rectangle). Every other robot counts, active or not. The sum is the velocity,
    capped at the robot's speed limit; rows of robots that are not active are zero.
    """

    def __init__(self, config: PotentialFieldConfig | None = None) -> None:
        self.config = PotentialFieldConfig() if config is None else config
        if not isinstance(self.config, PotentialFieldConfig):
            raise ValueError(f"config must be a PotentialFieldConfig, got {self.config!r}")

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode; the planner is deterministic and keeps no state."""

    def attraction(
        self, positions: np.ndarray, goals: np.ndarray, control_dt_s: float
    ) -> np.ndarray:
        """(n, 2) attractive velocity, world frame, m/s, for (n, 2) positions and goals.

        Never more than what reaches the goal in one control period of ``control_dt_s``
        seconds, so a large gain cannot overshoot.
        """
        cfg = self.config
        offsets = goals - positions
        dist = np.hypot(offsets[:, 0], offsets[:, 1])
        # Quadratic: k * offset; conic: k * d* * offset / |offset| (same value at d = d*).
        scale = (
            cfg.attractive_gain_per_s
            * cfg.quadratic_radius_m
            / np.maximum(dist, cfg.quadratic_radius_m)
        )
        scale = np.minimum(scale, 1.0 / control_dt_s)
        return offsets * scale[:, None]

    def repulsion(
        self,
        positions: np.ndarray,
        radii: np.ndarray,
        polygons: list[np.ndarray],
        owners: np.ndarray,
    ) -> np.ndarray:
        """(n, 2) repulsive velocity, world frame, m/s.

        Args:
            positions: (n, 2) robot centres, metres.
            radii: (n,) bounding-circle radii, metres.
            polygons: P obstacle polygons, each (k, 2), metres.
            owners: (P,) index of the robot each polygon is the body of, -1 for obstacles; a
                robot is not repelled by its own body.
        """
        n = positions.shape[0]
        if not polygons or n == 0:
            return np.zeros((n, 2))
        cfg = self.config
        closest, inside = _closest_points_on_polygons(positions, polygons)
        away = positions[:, None, :] - closest  # (n, P, 2)
        centre_dist = np.hypot(away[..., 0], away[..., 1])
        # Inside an obstacle the way out is towards the boundary, not away from it.
        away = np.where(inside[..., None], -away, away)
        unit = np.divide(
            away,
            centre_dist[..., None],
            out=np.zeros_like(away),
            where=centre_dist[..., None] > 0.0,
        )
        clearance = np.where(inside, 0.0, centre_dist) - radii[:, None]
        rho = np.maximum(clearance, cfg.min_clearance_m)
        magnitude = cfg.repulsive_gain_m3_per_s * (1.0 / rho - 1.0 / cfg.influence_distance_m)
        magnitude /= rho * rho
        active = (clearance < cfg.influence_distance_m) & (owners[None, :] != np.arange(n)[:, None])
        magnitude = np.where(active, magnitude, 0.0)
        return np.einsum("np,npj->nj", magnitude, unit)

    def plan(self, snapshot: Any) -> PlanResult:
        """Velocities for one control cycle.

        Args:
            snapshot: a ``WorldSnapshot``.

        Returns:
            ``PlanResult`` with (n, 2) world-frame velocities, m/s, zero for robots that are
            not active, and diagnostics ``attraction_mps`` and ``repulsion_mps`` (n,), the
            magnitudes of the two terms before the speed cap.
        """
        positions = np.asarray(snapshot.positions, dtype=float).reshape(-1, 2)
        n = positions.shape[0]
        goals = np.asarray(snapshot.goals, dtype=float).reshape(-1, 2)
        sizes = np.asarray(snapshot.sizes, dtype=float).reshape(-1, 2)
        max_speeds = np.asarray(snapshot.max_speeds, dtype=float).reshape(-1)
        active = np.asarray(snapshot.active, dtype=bool).reshape(-1)
        robot_polygons = np.asarray(snapshot.robot_polygons, dtype=float).reshape(-1, 4, 2)
        radii = 0.5 * np.hypot(sizes[:, 0], sizes[:, 1])

        polygons = [np.asarray(p, dtype=float) for p in snapshot.obstacle_polygons()]
        polygons = [p for p in polygons if len(p) >= 2 and np.isfinite(p).all()]
        owners = [-1] * len(polygons)
        for i in range(n):
            if np.isfinite(robot_polygons[i]).all():
                polygons.append(robot_polygons[i])
                owners.append(i)

        dt = float(snapshot.control_dt_s)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"snapshot.control_dt_s must be positive and finite, got {dt}")
        attract = self.attraction(positions, goals, dt)
        repel = self.repulsion(positions, radii, polygons, np.array(owners, dtype=int))
        velocities = attract + repel
        speed = np.hypot(velocities[:, 0], velocities[:, 1])
        cap = np.divide(max_speeds, speed, out=np.ones_like(speed), where=speed > max_speeds)
        velocities *= np.minimum(cap, 1.0)[:, None]
        velocities[~active] = 0.0
        return PlanResult(
            velocities=velocities,
            diagnostics={
                "attraction_mps": np.hypot(attract[:, 0], attract[:, 1]),
                "repulsion_mps": np.hypot(repel[:, 0], repel[:, 1]),
            },
        )

"""Optimal Reciprocal Collision Avoidance (van den Berg et al. 2011) through ``pyrvo`` (RVO2).

Every control cycle loads the snapshot into an RVO2 simulation: static polygons and walls as
RVO2 obstacles, active robots as ORCA agents (discs of the rectangle's circumradius plus a
margin), robots that are not active and moving obstacles as agents that do not react; then
it takes one ORCA step of ``control_dt_s``. World frame, metres, seconds.
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from panelnav.planners.base import PlanResult
from panelnav.planners.geometry import signed_area
from panelnav.planners.straight import goal_seeking_velocities


@dataclass(frozen=True)
class OrcaConfig:
    """ORCA parameters, passed to RVO2 for every active robot."""

    neighbour_dist_m: float = 5.0
    """Other agents farther than this (centre to centre) are ignored, metres."""
    max_neighbours: int = 10
    """At most this many nearest agents are considered."""
    time_horizon_s: float = 2.0
    """Velocities must be collision-free with other agents for this long, seconds."""
    obstacle_time_horizon_s: float = 1.0
    """Velocities must be collision-free with obstacles for this long, seconds."""
    radius_margin_m: float = 0.02
    """Added to every disc (robots and moving obstacles) beyond the shape it covers, metres."""
    symmetry_nudge_mps: float = 0.01
    """Radius of the uniform random disc added to each preferred velocity, m/s, breaking
    symmetric deadlocks between agents (head-on pairs, rings). 0 makes the planner
    deterministic without a generator. It does not free a robot aimed squarely at a flat
    obstacle face: ORCA has no global guidance."""

    def __post_init__(self) -> None:
        positive = ("neighbour_dist_m", "time_horizon_s", "obstacle_time_horizon_s")
        non_negative = ("radius_margin_m", "symmetry_nudge_mps")
        for name in (*positive, *non_negative):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0.0 or (name in positive and value == 0.0):
                bound = "positive" if name in positive else "non-negative"
                raise ValueError(f"{name} must be {bound} and finite, got {value}")
        if (
            isinstance(self.max_neighbours, bool)
            or not isinstance(self.max_neighbours, (int, np.integer))
            or self.max_neighbours < 1
        ):
            raise ValueError(f"max_neighbours must be an int >= 1, got {self.max_neighbours!r}")


def _rvo_vertices(polygon: np.ndarray) -> list[tuple[float, float]]:
    """Vertices in the counter-clockwise order RVO2 needs for a solid obstacle (clockwise
    would make it a hole that agents stay inside)."""
    ordered = polygon if signed_area(polygon) >= 0.0 else polygon[::-1]
    return [(float(x), float(y)) for x, y in ordered]


def _bounding_disc(polygon: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (the bounding box centre) and radius of a disc covering the polygon."""
    centre = 0.5 * (polygon.min(axis=0) + polygon.max(axis=0))
    return centre, float(np.max(np.hypot(*(polygon - centre).T)))


class OrcaPlanner:
    """ORCA for every active robot, via RVO2.

    * Static polygons and walls are RVO2 obstacles, given counter-clockwise (RVO2 treats a
      clockwise polygon as a hole to stay inside).
    * Robots that are not active (arrived, or otherwise no longer driven) and moving
      obstacles are agents that do not react: discs (circumradius of the rectangle, or
      around the polygon's bounding-box centre, plus the margin) with their measured
      velocity, no neighbours (``max_neighbours = 0``) and that velocity as preferred
      velocity, so they never give way; their own RVO2 output is discarded. RVO2 has no
      per-agent weight and hard-codes half the responsibility per pair, so against them an
      active robot does only half the avoidance in one cycle; re-planning every cycle from
      the measured velocity makes up the rest. Discs (rather than exact polygons) also let
      ORCA slide around a parked robot instead of stalling in front of a flat face.
    * Active robots are discs of their rectangle's circumradius plus ``radius_margin_m``,
      with their measured velocity and a preferred velocity straight at the goal
      (``goal_seeking_velocities``) plus a small random nudge from the generator given to
      ``reset``. The result is RVO2's new velocity for each, after one step of
      ``control_dt_s``.

    Every robot that is not active counts as an obstacle, whether it arrived or not; robots
    and moving obstacles with non-finite state are left out. The RVO2 simulation is kept
    while the static polygons and walls and the number of agents stay the same (RVO2's
    obstacle preprocessing is the costly part); every agent's state is overwritten from the
    snapshot each cycle, so nothing carries over between cycles.
    """

    def __init__(self, config: OrcaConfig | None = None) -> None:
        self.config = OrcaConfig() if config is None else config
        if not isinstance(self.config, OrcaConfig):
            raise ValueError(f"config must be an OrcaConfig, got {self.config!r}")
        if importlib.util.find_spec("pyrvo") is None:
            raise ImportError("OrcaPlanner needs pyrvo: pip install 'panelnav[orca]'")
        self._rng: np.random.Generator | None = None
        self._sim: Any = None
        self._sim_key: tuple[Any, ...] | None = None

    def __getstate__(self) -> dict[str, Any]:
        # The RVO2 simulation is a cache and cannot be pickled; it is rebuilt on demand.
        return {**self.__dict__, "_sim": None, "_sim_key": None}

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` draws the symmetry-breaking nudges."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy Generator, got {rng!r}")
        self._rng = rng
        self._sim = None
        self._sim_key = None

    def _nudges(self, n: int) -> np.ndarray:
        """(n, 2) uniform samples of the disc of radius ``symmetry_nudge_mps``."""
        radius = self.config.symmetry_nudge_mps
        if radius == 0.0:
            return np.zeros((n, 2))
        if self._rng is None:
            raise RuntimeError("OrcaPlanner.reset(rng) must be called before plan()")
        angle = self._rng.uniform(0.0, 2.0 * math.pi, n)
        length = radius * np.sqrt(self._rng.uniform(0.0, 1.0, n))
        return np.column_stack([length * np.cos(angle), length * np.sin(angle)])

    def _simulator(self, obstacles: list[np.ndarray], n_agents: int) -> Any:
        """An RVO2 simulation with these obstacles and ``n_agents`` agents (state unset)."""
        import pyrvo  # optional dependency (extra "orca"), checked in __init__

        key = (n_agents, *((p.shape, p.tobytes()) for p in obstacles))
        if self._sim is not None and key == self._sim_key:
            return self._sim
        cfg = self.config
        sim = pyrvo.RVOSimulator(
            1.0,
            cfg.neighbour_dist_m,
            int(cfg.max_neighbours),
            cfg.time_horizon_s,
            cfg.obstacle_time_horizon_s,
            0.1,
            1.0,
        )
        for polygon in obstacles:
            sim.add_obstacle(_rvo_vertices(polygon))
        sim.process_obstacles()
        for _ in range(n_agents):
            sim.add_agent((0.0, 0.0))
        # Agents are never removed: RVO2's clear_agents leaves stale pointers in its k-d tree.
        self._sim, self._sim_key = sim, key
        return sim

    def plan(self, snapshot: Any) -> PlanResult:
        """Velocities for one control cycle.

        Args:
            snapshot: a ``WorldSnapshot``.

        Returns:
            ``PlanResult`` with (n, 2) world-frame velocities, m/s, zero for robots that are
            not active, and diagnostic ``preferred_speed_mps`` (n,), the speed of the
            preferred velocity ORCA started from (zero for robots that are not active).
        """
        cfg = self.config
        dt = float(snapshot.control_dt_s)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"snapshot.control_dt_s must be positive and finite, got {dt}")
        positions = np.asarray(snapshot.positions, dtype=float).reshape(-1, 2)
        n = positions.shape[0]
        velocities = np.asarray(snapshot.velocities, dtype=float).reshape(-1, 2)
        sizes = np.asarray(snapshot.sizes, dtype=float).reshape(-1, 2)
        max_speeds = np.asarray(snapshot.max_speeds, dtype=float).reshape(-1)
        active = np.asarray(snapshot.active, dtype=bool).reshape(-1)
        radii = 0.5 * np.hypot(sizes[:, 0], sizes[:, 1]) + cfg.radius_margin_m

        preferred = goal_seeking_velocities(positions, snapshot.goals, max_speeds, dt)
        preferred += self._nudges(n)
        preferred[~active] = 0.0

        finite = (
            np.isfinite(positions).all(axis=1)
            & np.isfinite(velocities).all(axis=1)
            & np.isfinite(radii)
            & np.isfinite(max_speeds)
        )
        reactive = [int(i) for i in np.flatnonzero(active & finite)]
        # Non-reactive discs: (centre, radius, velocity).
        passive = [
            (positions[i], float(radii[i]), velocities[i]) for i in np.flatnonzero(~active & finite)
        ]
        moving_velocities = np.asarray(snapshot.moving_velocities, dtype=float).reshape(-1, 2)
        for polygon, velocity in zip(snapshot.moving_polygons, moving_velocities, strict=True):
            polygon = np.asarray(polygon, dtype=float)
            if len(polygon) and np.isfinite(polygon).all() and np.isfinite(velocity).all():
                centre, radius = _bounding_disc(polygon)
                passive.append((centre, radius + cfg.radius_margin_m, velocity))
        obstacles = [
            polygon
            for polygon in (
                np.asarray(p, dtype=float)
                for p in (*snapshot.static_polygons, *snapshot.wall_polygons)
            )
            if len(polygon) >= 2 and np.isfinite(polygon).all()
        ]

        planned = np.zeros((n, 2))
        if reactive:
            sim = self._simulator(obstacles, len(reactive) + len(passive))
            sim.set_time_step(dt)
            for agent, i in enumerate(reactive):
                sim.set_agent_position(agent, tuple(positions[i]))
                sim.set_agent_velocity(agent, tuple(velocities[i]))
                sim.set_agent_pref_velocity(agent, tuple(preferred[i]))
                sim.set_agent_radius(agent, float(radii[i]))
                sim.set_agent_max_speed(agent, float(max_speeds[i]))
                sim.set_agent_neighbor_dist(agent, cfg.neighbour_dist_m)
                sim.set_agent_max_neighbors(agent, int(cfg.max_neighbours))
                sim.set_agent_time_horizon(agent, cfg.time_horizon_s)
                sim.set_agent_time_horizon_obst(agent, cfg.obstacle_time_horizon_s)
            for agent, (centre, radius, velocity) in enumerate(passive, start=len(reactive)):
                # Sees no agents, so it never gives way; its own output is discarded.
                sim.set_agent_position(agent, tuple(centre))
                sim.set_agent_velocity(agent, tuple(velocity))
                sim.set_agent_pref_velocity(agent, tuple(velocity))
                sim.set_agent_radius(agent, radius)
                sim.set_agent_max_speed(agent, float(np.hypot(*velocity)) + 1e-6)
                sim.set_agent_neighbor_dist(agent, 0.0)
                sim.set_agent_max_neighbors(agent, 0)
                sim.set_agent_time_horizon(agent, cfg.time_horizon_s)
                sim.set_agent_time_horizon_obst(agent, cfg.obstacle_time_horizon_s)
            sim.do_step()
            for agent, i in enumerate(reactive):
                planned[i] = sim.get_agent_velocity(agent).to_tuple()
            # RVO2 computes in single precision; keep the speed limit exact.
            speed = np.hypot(planned[:, 0], planned[:, 1])
            over = speed > max_speeds
            planned[over] *= (max_speeds[over] / speed[over])[:, None]
        return PlanResult(
            velocities=planned,
            diagnostics={"preferred_speed_mps": np.hypot(preferred[:, 0], preferred[:, 1])},
        )

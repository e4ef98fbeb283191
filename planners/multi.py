"""The multi-robot panel-method coordinator (paper §3-4).

Each robot gets its own field: all obstacle panels, the other robots as inflated bodies, its
own goal sink and flow direction. The fields are solved together (``field_solvers``: one
inverse and a block removal per robot, spec §4; ``local_fields``: the approximation for very
many robots), then coordinated: symmetry step, ``u_max`` normalisation, stagnation escape, and
the robust fixes of spec §3 (configured in ``panel_config``). World frame, metres, seconds,
radians.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.linalg
import scipy.spatial

from panelnav.planners import kernels
from panelnav.planners.base import PlanResult
from panelnav.planners.field_solvers import (
    BlockCycle,
    solve_fields_block,
    solve_fields_block_cycle,
    solve_fields_naive,
)
from panelnav.planners.field_updates import solve_fields_reduced
from panelnav.planners.fields import (
    FieldBatch,
    FieldProblem,
    RobotPanelSets,
    batch_velocity_direction_error_deg,
    field_coverage,
    field_problem,
    problem_on_bodies,
    robot_panel_sets,
)
from panelnav.planners.geometry import (
    bounding_boxes,
    check_positive,
    closest_points_on_segments,
    containing_bodies,
    empty_panels,
    float_array,
    grow_close_bodies,
    inflate_polygons,
    near_region_gaps,
    nearest_points_on_panels,
    normalise_polygons,
    polygon_pair_distances,
    region_gaps,
    segments_clear_of_bodies,
    signed_area,
    vertex_means,
)
from panelnav.planners.local_fields import (
    exact_sets,
    local_setup,
    solve_fields_local,
    within_reach,
)
from panelnav.planners.panel_config import PanelConfig
from panelnav.planners.panel_factor import PanelFactor
from panelnav.planners.wall_images import (
    blended_velocity,
    mirrored_field,
    probe_point,
    wall_mirrors,
)

# ---------------------------------------------------------------------------------------------
# The coordinator
# ---------------------------------------------------------------------------------------------


class PanelPlanResult(PlanResult):
    """A :class:`~panelnav.planners.base.PlanResult` whose diagnostics are also attributes.

    ``velocities`` (n, 2) world frame, m/s. Diagnostics, each (n,) in snapshot order (NaN or
    False for robots whose field was not solved):

    - ``a_max`` (1/s), ``omega_ratio`` (``-Ω/g``), ``condition`` (1-norm estimate of J),
      ``field_speed`` (``|u|``, m/s of the artificial flow), ``n_panels``;
    - ``converged``: ``a_max > 0`` and ``0 < -Ω < g``;
    - ``held``: told to stand still (``a_max <= 0``, goal covered, or planned too slow);
    - ``symmetry_slowed``: slowed by the symmetry step;
    - ``escaped_stagnation``: given the stagnation push away from the nearest obstacle;
    - ``escaped_inside``: inside another body and moved towards the nearest free point;
    - ``snapped``: within the arrival radius, moved onto the goal;
    - ``goal_covered``: the goal lies inside another body;
    - ``goal_proxied``: the goal was moved outside a covering robot for the cycle;
    - ``yielded``: waiting because a passage on its way is blocked for now;
    - ``dodged``: stepping out of a moving obstacle's path;
    - ``straight``: its field failed but the way to the goal is clear, so it drives straight;
    - ``final_approach``: near its goal, held or inside by the inflation only, it drives
      straight to the goal because the way is physically clear;
    - ``wall_slide``: its field points mostly into an arena wall, so it slides along the wall
      (see :attr:`PanelConfig.wall_slide_fraction`);
    - ``body_limited``: its approach to a body that stands still was slowed next to it (see
      :attr:`PanelConfig.body_approach_taper_m`);
    - ``wall_image_weight``: the weight, in [0, 1], of the fields solved with the nearby arena
      walls as mirrors in the velocity it follows (see :attr:`PanelConfig.wall_image_range_m`).
    """

    def __getattr__(self, name: str) -> np.ndarray:
        diagnostics = object.__getattribute__(self, "diagnostics")
        if name in diagnostics:
            return diagnostics[name]
        raise AttributeError(name)


@dataclass(frozen=True)
class _Snapshot:
    positions: np.ndarray
    sizes: np.ndarray
    goals: np.ndarray
    max_speeds: np.ndarray
    active: np.ndarray
    arrived: np.ndarray
    robot_polygons: np.ndarray
    obstacles: tuple[np.ndarray, ...]
    dt: float
    arena: tuple[float, float, float, float] | None
    """Arena bounds when the arena is walled, else None."""
    n_static: int
    """The first ``n_static`` obstacles are static, the rest moving."""
    mover_centres: np.ndarray
    """(m, 2) mean vertex of each moving obstacle's current polygon, metres."""
    mover_velocities: np.ndarray
    """(m, 2) moving obstacles' velocities, m/s (zero when the snapshot has none)."""
    robot_velocities: np.ndarray
    """(n, 2) robots' current velocities, m/s (zero when the snapshot has none)."""
    robot_corners: tuple[np.ndarray, ...]
    """Each robot's body, validated and counter-clockwise (:func:`normalise_polygons`)."""

    @property
    def circumradii(self) -> np.ndarray:
        """(n,) radius of each robot's enclosing disc, metres."""
        return 0.5 * np.hypot(self.sizes[:, 0], self.sizes[:, 1])

    @property
    def movers_travelling(self) -> np.ndarray:
        """(m,) bool: which moving obstacles are moving now (the others stand still)."""
        return np.hypot(self.mover_velocities[:, 0], self.mover_velocities[:, 1]) > 0.0


def _static_obstacles(
    raw: list[Any], arena: tuple[float, ...] | None, wall_extension_m: float
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The snapshot's static obstacles validated (CCW) and, in a walled arena, their
    extensions beyond the walls (:func:`wall_extensions`), metres."""
    statics = normalise_polygons(raw, "snapshot.static_polygons")
    extensions = [] if arena is None else wall_extensions(statics, arena, wall_extension_m)
    return statics, extensions


class _StaticCache:
    """:func:`_static_obstacles` of the last snapshot: static obstacles rarely change between
    cycles, and validating them is a sizeable part of a small cycle. The input is compared by
    value on every call; the results are read-only."""

    def __init__(self) -> None:
        self.raw: list[np.ndarray] | None = None
        self.key: tuple[Any, ...] = ()
        self.result: tuple[list[np.ndarray], list[np.ndarray]] = ([], [])

    def get(
        self, raw: list[Any], arena: tuple[float, ...] | None, wall_extension_m: float
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        key = (arena, wall_extension_m)
        same = (
            self.raw is not None
            and key == self.key
            and len(raw) == len(self.raw)
            and all(
                np.shape(r) == c.shape and np.array_equal(r, c)
                for r, c in zip(raw, self.raw, strict=True)
            )
        )
        if not same:
            statics, extensions = _static_obstacles(raw, arena, wall_extension_m)
            for polygon in (*statics, *extensions):
                polygon.setflags(write=False)
            self.raw = [np.array(p, dtype=float) for p in raw]
            self.key, self.result = key, (statics, extensions)
        return self.result


def _read_snapshot(
    snapshot: Any,
    wall_extension_m: float = 3.0,
    lookahead_s: float = 0.0,
    cache: _StaticCache | None = None,
) -> _Snapshot:
    """Validate the attributes the planner reads from a world snapshot; ``cache`` keeps the
    validated static obstacles (and their wall extensions) for the next call."""
    positions = _array(snapshot, "positions", (-1, 2))
    n = len(positions)
    sizes = _array(snapshot, "sizes", (n, 2))
    goals = _array(snapshot, "goals", (n, 2))
    max_speeds = _array(snapshot, "max_speeds", (n,))
    if np.any(sizes <= 0):
        raise ValueError(f"snapshot.sizes must be positive, got {sizes.tolist()}")
    if np.any(max_speeds < 0):
        raise ValueError(f"snapshot.max_speeds must be >= 0, got {max_speeds.tolist()}")
    active = np.asarray(snapshot.active, dtype=bool).reshape(-1)
    arrived = np.asarray(snapshot.arrived, dtype=bool).reshape(-1)
    for name, value in (("active", active), ("arrived", arrived)):
        if value.shape != (n,):
            raise ValueError(f"snapshot.{name} must have shape ({n},), got {value.shape}")
    polygons = _array(snapshot, "robot_polygons", (n, -1, 2))
    raw_statics = list(snapshot.static_polygons)
    walled = bool(getattr(snapshot, "walled", False))
    arena = tuple(float(b) for b in _array(snapshot, "arena", (4,))) if walled else None
    if cache is not None:
        statics, extensions = cache.get(raw_statics, arena, wall_extension_m)
    else:
        statics, extensions = _static_obstacles(raw_statics, arena, wall_extension_m)
    movers = normalise_polygons(list(snapshot.moving_polygons), "snapshot.moving_polygons")
    mover_centres = np.array([p.mean(axis=0) for p in movers]).reshape(-1, 2)
    velocities = np.zeros((len(movers), 2))
    if movers and (lookahead_s > 0 or getattr(snapshot, "moving_velocities", None) is not None):
        velocities = _array(snapshot, "moving_velocities", (len(movers), 2))
    if lookahead_s > 0 and movers:
        movers = [
            swept_polygon(p, v * lookahead_s) for p, v in zip(movers, velocities, strict=True)
        ]
    robot_velocities = np.zeros((n, 2))
    if getattr(snapshot, "velocities", None) is not None:
        robot_velocities = _array(snapshot, "velocities", (n, 2))
    dt = check_positive(snapshot.control_dt_s, "snapshot.control_dt_s")
    n_static = len(statics) + len(extensions)
    obstacles = (*statics, *extensions, *movers)
    return _Snapshot(
        positions,
        sizes,
        goals,
        max_speeds,
        active,
        arrived,
        polygons,
        obstacles,
        dt,
        arena,
        n_static,
        mover_centres,
        velocities,
        robot_velocities,
        tuple(normalise_polygons(polygons, "snapshot.robot_polygons")),
    )


def swept_polygon(polygon: np.ndarray, displacement: np.ndarray) -> np.ndarray:
    """Convex hull (CCW) of a polygon and its copy moved by ``displacement`` (metres): the
    region a translating obstacle covers over the look-ahead."""
    if float(np.hypot(*displacement)) < 1e-9:
        return polygon
    points = np.vstack([polygon, polygon + displacement])
    hull = scipy.spatial.ConvexHull(points)
    return points[hull.vertices]  # scipy orders 2-D hull vertices counter-clockwise


def wall_extensions(
    polygons: tuple[np.ndarray, ...],
    arena: tuple[float, float, float, float],
    depth_m: float = 3.0,
    tolerance_m: float = 1e-6,
) -> list[np.ndarray]:
    """Boxes that continue obstacles touching an arena wall ``depth_m`` beyond it (CCW).

    Walls are not panels (see :func:`wall_limited_velocities`), so without them the field
    would route robots round an obstacle that closes off part of the arena (a corridor's side,
    a door's wall) through the wall. Continuing every face that lies on a wall outwards makes
    that route long and the open passage the one the flow takes.

    Args:
        polygons: static obstacles, CCW, metres.
        arena: (x_min, y_min, x_max, y_max), metres.
        depth_m: how far beyond the wall the extension reaches, metres.
        tolerance_m: a vertex this close to a wall lies on it, metres.
    """
    x_min, y_min, x_max, y_max = arena
    boxes = []
    for polygon in polygons:
        for axis, wall, outward in ((0, x_min, -1), (0, x_max, 1), (1, y_min, -1), (1, y_max, 1)):
            on_wall = np.abs(polygon[:, axis] - wall) <= tolerance_m
            if np.count_nonzero(on_wall) < 2:
                continue
            along = polygon[on_wall, 1 - axis]
            low, high = float(along.min()), float(along.max())
            if high - low <= tolerance_m:
                continue
            inner, outer = (
                (wall - tolerance_m, wall + depth_m)
                if outward > 0
                else (wall - depth_m, wall + tolerance_m)
            )
            if axis == 0:
                corners = [(inner, low), (outer, low), (outer, high), (inner, high)]
            else:
                corners = [(low, inner), (high, inner), (high, outer), (low, outer)]
            box_ = np.array(corners, dtype=float)
            if signed_area(box_) < 0:
                box_ = box_[::-1]
            boxes.append(box_)
    return boxes


_WALL_FACES = ((0, -1.0), (0, 1.0), (1, -1.0), (1, 1.0))
"""The arena's walls as (axis, sign of the outward direction): x_min, x_max, y_min, y_max."""

_WALL_OUTWARD = np.array([[sign * (axis == 0), sign * (axis == 1)] for axis, sign in _WALL_FACES])
"""(4, 2) unit directions from the arena into each wall of :data:`_WALL_FACES`."""


def wall_gaps(
    positions: np.ndarray, radii: np.ndarray, arena: tuple[float, float, float, float]
) -> np.ndarray:
    """(n, 4) gap from each robot's enclosing disc to the walls x_min, x_max, y_min, y_max.

    Args:
        positions: (n, 2) robot centres, metres.
        radii: (n,) radii of the robots' enclosing discs, metres.
        arena: (x_min, y_min, x_max, y_max) wall faces, metres.

    Returns:
        (n, 4) gaps, metres (negative for a disc through a wall).
    """
    x_min, y_min, x_max, y_max = arena
    x, y = positions[:, 0], positions[:, 1]
    return np.stack([x - x_min, x_max - x, y - y_min, y_max - y], axis=1) - radii[:, None]


def wall_limited_velocities(
    velocities: np.ndarray,
    positions: np.ndarray,
    radii: np.ndarray,
    arena: tuple[float, float, float, float],
    max_speeds: np.ndarray,
    buffer_m: float,
    taper_m: float,
) -> np.ndarray:
    """Velocities whose component towards each arena wall is limited near it.

    The arena's walls enclose every field, which breaks the flux argument behind ``a_max``
    (all flow leaving the obstacles would have to end in the goal, but an enclosure's outer face
    sends flow to infinity), so walls are not panels. Instead the speed towards a wall is
    limited to ``max_speed * clip((gap - buffer) / taper, 0, 1)``, where ``gap`` is the distance
    from the robot's enclosing disc to the wall: robots slide along walls, never into them.

    Args:
        velocities: (n, 2) planned velocities, world frame, m/s.
        positions: (n, 2) robot centres, metres.
        radii: (n,) radii of the robots' enclosing discs, metres.
        arena: (x_min, y_min, x_max, y_max) wall faces, metres.
        max_speeds: (n,) speed limits, m/s.
        buffer_m: gap kept free, metres.
        taper_m: distance over which the allowed approach speed falls to 0, metres.

    Returns:
        (n, 2) limited velocities.
    """
    out = velocities.copy()
    gaps = wall_gaps(positions, radii, arena)
    for face, (axis, sign) in enumerate(_WALL_FACES):
        allowed = max_speeds * np.clip((gaps[:, face] - buffer_m) / taper_m, 0.0, 1.0)
        towards = sign * out[:, axis]
        out[:, axis] = np.where(towards > allowed, sign * allowed, out[:, axis])
    return out


_APPROACH_PASSES = 3
"""Passes over the (robot, body) pairs of the approach limit to still bodies."""


def body_approach_limited_velocities(
    velocities: np.ndarray,
    positions: np.ndarray,
    bodies: list[np.ndarray],
    max_speeds: np.ndarray,
    taper_m: float,
    dt: float,
    keep_direction: bool = False,
) -> np.ndarray:
    """Velocities whose approach to bodies that stand still is limited near each of them.

    Within ``taper_m`` of a body (robot centre to its inflated polygon) the speed towards it
    is at most ``max_speed * gap / max(taper_m, max_speed * dt)``: the gap shrinks by at most
    that fraction of itself per control period, so no step crosses into the body, and the
    motion along it is kept. A robot near several bodies meets every limit (the excess
    towards each is removed in turn, a few passes over; what still exceeds a limit is scaled
    down). Robots inside a body are left unchanged. With ``keep_direction`` every velocity
    is only scaled down, by the largest factor that meets its limits: the limit on a motion
    that cannot turn (a unicycle's, along its heading).

    Args:
        velocities: (c, 2) planned velocities, world frame, m/s.
        positions: (c, 2) robot centres, metres.
        bodies: CCW polygons (inflated bodies), metres.
        max_speeds: (c,) speed limits, m/s.
        taper_m: distance within which the approach is limited, metres (> 0).
        dt: control period, seconds.
        keep_direction: scale the velocities instead of removing their excess towards bodies.

    Returns:
        (c, 2) limited velocities.
    """
    out = np.array(velocities, dtype=float)
    point, _, gap, away = near_region_gaps(positions, bodies, taper_m)
    inside = gap == 0.0
    point, gap, away = point[~inside], gap[~inside], away[~inside]
    if len(point) == 0:
        return out
    v_max = max_speeds[point]
    allowed = v_max * gap / np.maximum(taper_m, v_max * dt)
    if keep_direction:
        return _scaled_to_limits(out, point, away, allowed)
    # Pairs come by robot: each pass limits every robot by each of its bodies in turn.
    rank = np.arange(len(point)) - np.searchsorted(point, point)
    for _ in range(_APPROACH_PASSES):
        for round_ in range(int(rank.max()) + 1):
            pairs = np.flatnonzero(rank == round_)
            rows = point[pairs]
            towards = -np.einsum("ij,ij->i", out[rows], away[pairs])
            excess = np.maximum(towards - allowed[pairs], 0.0)
            out[rows] += excess[:, None] * away[pairs]
    return _scaled_to_limits(out, point, away, allowed)


def _scaled_to_limits(
    velocities: np.ndarray, point: np.ndarray, away: np.ndarray, allowed: np.ndarray
) -> np.ndarray:
    """``velocities`` (c, 2) scaled down where a pair ``(point, away, allowed)`` says a robot
    moves towards a body faster than allowed, by the largest factor that meets all its pairs
    (in place)."""
    towards = -np.einsum("ij,ij->i", velocities[point], away)
    over = towards > allowed * (1.0 + 1e-9)
    if np.any(over):
        factor = np.ones(len(velocities))
        np.minimum.at(factor, point[over], allowed[over] / towards[over])
        velocities *= factor[:, None]
    return velocities


def _motion_limit(
    *limits: Callable[[np.ndarray], np.ndarray] | None,
) -> Callable[[np.ndarray], np.ndarray] | None:
    """The limits (functions of (n, 2) world-frame velocities) applied in turn, or None."""
    active = [limit for limit in limits if limit is not None]
    if not active:
        return None

    def limit(velocities: np.ndarray) -> np.ndarray:
        for each in active:
            velocities = each(velocities)
        return velocities

    return limit


def approach_limited_velocities(
    velocities: np.ndarray,
    positions: np.ndarray,
    regions: list[np.ndarray],
    max_speeds: np.ndarray,
    taper_m: float,
) -> np.ndarray:
    """Velocities whose component towards each of some regions is limited near it.

    A robot just outside a moving obstacle's inflated swept region, whose field leads along
    or across the obstacle's path, would step back in as soon as it has dodged out. The speed
    towards the region is limited to ``max_speed * gap / taper`` within ``taper`` of it,
    ``gap`` being the distance from the robot's centre to the region: robots slide along the
    edge of the path and cross it behind the obstacle. Robots inside a region are left
    unchanged.

    Args:
        velocities: (c, 2) planned velocities, world frame, m/s.
        positions: (c, 2) robot centres, metres.
        regions: CCW polygons (inflated swept regions), metres.
        max_speeds: (c,) speed limits, m/s.
        taper_m: distance over which the allowed approach speed falls to 0, metres.

    Returns:
        (c, 2) limited velocities.
    """
    out = np.array(velocities, dtype=float)
    if not regions or len(out) == 0:
        return out
    gap, away = region_gaps(positions, regions)
    for index in range(len(regions)):
        towards = -np.einsum("ij,ij->i", out, away[:, index])
        allowed = max_speeds * gap[:, index] / taper_m
        excess = np.where(gap[:, index] < taper_m, np.maximum(towards - allowed, 0.0), 0.0)
        out += excess[:, None] * away[:, index]
    return out


def _array(snapshot: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``snapshot.name`` as a finite float array of ``shape`` (-1: any length)."""
    if not hasattr(snapshot, name):
        raise ValueError(f"snapshot has no field {name!r} (got a {type(snapshot).__name__})")
    value = float_array(getattr(snapshot, name), f"snapshot.{name}")
    if value.size == 0 and shape[0] in (-1, 0):
        return np.zeros((0, *(s if s >= 0 else 4 for s in shape[1:])))
    wrong = value.ndim != len(shape) or any(
        s >= 0 and s != v for s, v in zip(shape, value.shape, strict=False)
    )
    if wrong:
        raise ValueError(f"snapshot.{name} must have shape {shape}, got {value.shape}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"snapshot.{name} must be finite, got {value.tolist()}")
    return value


class PanelMethodPlanner:
    """Multi-robot panel-method planner (Fahimi, Nataraj & Ashrafiuon 2009, §4).

    Per control cycle: build every robot's field (obstacles inflated, other robots as
    rectangles, its own goal sink and α from its position to its goal), solve all fields
    together, then apply the symmetry step, ``u_max`` normalisation (the fastest-seeing robot
    moves at its v_max), the stagnation escape and, in robust mode, the fixes of spec §3.
    Robots that are not active get zero velocity.

    Construction loads the compiled influence kernels when numba is installed
    (:func:`~panelnav.planners.kernels.warm_up`), so that no planning cycle pays for it.
    """

    def __init__(self, config: PanelConfig | None = None) -> None:
        self.config = PanelConfig() if config is None else config
        if not isinstance(self.config, PanelConfig):
            raise ValueError(f"config must be a PanelConfig, got {type(self.config).__name__}")
        self._rng = np.random.default_rng(0)
        kernels.warm_up()
        self._static_cache = _StaticCache()
        self._cycle_factor: PanelFactor | None = None
        self._cycle: BlockCycle | None = None
        self.last_factor: PanelFactor | None = None
        self.last_cycle: BlockCycle | None = None

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` breaks ties of escape directions (the only randomness)."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self._rng = rng

    # -- geometry ----------------------------------------------------------------------------

    def inflation_radius(self, sizes: np.ndarray) -> float:
        """Obstacle inflation radius for robots of (n, 2) sizes (length, width), metres."""
        if len(sizes) == 0:
            return 0.0
        if self.config.inflation == "circumradius":
            return float(0.5 * np.max(np.hypot(sizes[:, 0], sizes[:, 1])))
        return float(0.5 * np.max(sizes))

    def build_problem(self, snapshot: Any) -> tuple[FieldProblem, np.ndarray]:
        """The fields to solve this cycle and the (n_p,) snapshot index of each solved robot."""
        return self._build(_read_snapshot(snapshot))

    def _build(self, snap: _Snapshot, proxies: bool = False) -> tuple[FieldProblem, np.ndarray]:
        cfg = self.config
        radius = self.inflation_radius(snap.sizes)
        bodies = inflate_polygons(snap.obstacles, radius, assume_normalised=True)
        body_robot = [-1] * len(bodies)
        is_body = np.flatnonzero(snap.active | (snap.arrived & cfg.arrived_as_obstacles))
        robot_body = np.full(len(snap.positions), -1)
        corners = [snap.robot_corners[i] for i in is_body]
        # One (r, k, 2) array: every robot polygon has the same vertex count k.
        k = snap.robot_polygons.shape[1]
        stacked = np.array(corners, dtype=float).reshape(len(corners), k, 2)
        if cfg.robot_obstacle == "doubled":
            centres = stacked.mean(axis=1, keepdims=True)
            robots = list(centres + 2.0 * (stacked - centres))
        else:
            robots = inflate_polygons(stacked, radius, assume_normalised=True)
        robot_body[is_body] = len(bodies) + np.arange(len(is_body))
        bodies.extend(robots)
        body_robot.extend(int(j) for j in is_body)
        if cfg.merge_gap_m > 0:
            bodies, _ = grow_close_bodies(bodies, cfg.merge_gap_m, assume_normalised=True)
        solved = np.flatnonzero(snap.active | (snap.arrived & ~cfg.arrived_leave_u_max))
        goals = snap.goals[solved]
        self._goal_proxied = np.zeros(len(snap.positions), dtype=bool)
        if proxies and cfg.goal_proxy_margin_m > 0:
            goals, proxied = goal_proxies(
                goals,
                robot_body[solved],
                bodies,
                np.array(body_robot, dtype=int),
                snap.active,
                cfg.goal_proxy_margin_m,
            )
            self._goal_proxied[solved] = proxied
        self._last_build = (bodies, np.array(body_robot, dtype=int), robot_body, solved, goals)
        problem = field_problem(
            bodies,
            np.array(body_robot, dtype=int),
            robot_body[solved],
            snap.positions[solved],
            goals,
            cfg.uniform_speed,
            cfg.goal_strength,
            cfg.ratio,
            union=cfg.union_panels,
            max_panel_length=cfg.max_panel_length_m,
            assume_normalised=True,
        )
        return problem, solved

    def solve(self, problem: FieldProblem, prior: PanelFactor | None = None) -> FieldBatch:
        """Solve the fields with the configured solver.

        ``prior``: for the block solver, the all-panel factor of an earlier solve in this
        cycle, updated instead of refactorised where the panels agree. The factor used is kept
        in :attr:`last_factor` and the solve's products in :attr:`last_cycle`
        (:class:`~panelnav.planners.field_solvers.BlockCycle`); for the local solver, the
        problem, its :func:`~panelnav.planners.local_fields.local_setup` and its
        :func:`~panelnav.planners.local_fields.exact_sets` in :attr:`last_local`.
        """
        self.last_factor: PanelFactor | None = None
        self.last_cycle: BlockCycle | None = None
        if self.config.solver == "naive":
            return solve_fields_naive(problem)
        if self.config.solver == "local":
            k, k_goal = self.config.local_neighbours, self.config.local_goal_neighbours
            setup = local_setup(problem)
            exact = exact_sets(problem, k, k_goal, setup)
            self.last_local = (problem, setup, exact)
            return solve_fields_local(problem, k, k_goal, setup=setup, exact=exact)
        batch, self.last_factor, self.last_cycle = solve_fields_block_cycle(
            problem, self.config.condition_estimate, prior
        )
        return batch

    # -- one cycle ---------------------------------------------------------------------------

    def plan(self, snapshot: Any) -> PanelPlanResult:
        """Plan one control cycle.

        Args:
            snapshot: world state with the attributes of ``panelnav.envs.snapshot.WorldSnapshot``
                (positions, sizes, goals, max_speeds, active, arrived, robot_polygons, static,
                moving and wall polygons, moving velocities, control_dt_s). A moving
                obstacle enters as the region it sweeps over ``moving_lookahead_s`` (its
                current polygon when that is 0); its velocity also sets the dodge direction.

        Returns:
            Velocities (n, 2), world frame, m/s, and per-robot diagnostics.
        """
        snap = _read_snapshot(
            snapshot,
            self.config.wall_extension_m,
            self.config.moving_lookahead_s,
            self._static_cache,
        )
        self._cycle_factor: PanelFactor | None = None
        self._cycle = None
        result = self._plan(snap, proxies=False)
        if self.config.goal_proxy_margin_m > 0 and np.any(result.goal_covered & snap.active):
            stuck = not np.any(np.hypot(*result.velocities.T)[snap.active] > 0)
            if stuck:
                result = self._plan(snap, proxies=True)
        return result

    def _plan(self, snap: _Snapshot, proxies: bool) -> PanelPlanResult:
        """One cycle's plan; ``proxies``: move goals covered by active robots (see
        :func:`goal_proxies`), done only when otherwise no robot would move."""
        cfg = self.config
        n = len(snap.positions)
        problem, solved = self._build(snap, proxies)
        batch = self.solve(problem, self._cycle_factor)
        self._cycle_factor = self.last_factor
        self._cycle = self.last_cycle
        u = np.full((n, 2), np.nan)
        a_max = np.full(n, np.nan)
        omega_ratio = np.full(n, np.nan)
        condition = np.full(n, np.nan)
        n_panels = np.zeros(n, dtype=int)
        converged = np.zeros(n, dtype=bool)
        u[solved] = batch.velocity
        a_max[solved] = batch.a_max
        omega_ratio[solved] = -batch.total_source_strength / cfg.goal_strength
        condition[solved] = batch.condition
        n_panels[solved] = batch.n_panels
        converged[solved] = batch.converged(cfg.goal_strength)
        inside, goal_covered = self._covered(problem, solved, n)
        speed = np.hypot(u[:, 0], u[:, 1])
        v_max = snap.max_speeds

        moving = snap.active.copy()
        to_goal = snap.goals - snap.positions
        distance = np.hypot(to_goal[:, 0], to_goal[:, 1])
        snapped = moving & (distance <= cfg.arrival_radius_m) & (cfg.arrival_radius_m > 0)
        field_ok = np.isfinite(speed)
        held = np.zeros(n, dtype=bool)
        straight = np.zeros(n, dtype=bool)
        if cfg.hold_on_nonpositive_a_max:
            failed = moving & ~snapped & (~(a_max > 0) | ~field_ok | ~converged)
            held = failed | (moving & ~snapped & goal_covered)
            if cfg.straight_when_field_fails and np.any(failed & ~goal_covered & ~inside):
                straight = self._clear_straight_lines(snap, failed & ~goal_covered & ~inside)
                held &= ~straight
        final = np.zeros(n, dtype=bool)
        if cfg.final_approach_m > 0:
            blocked = moving & ~snapped & ~straight & (held | inside)
            blocked &= distance <= cfg.final_approach_m
            if np.any(blocked):
                final = self._final_approaches(snap, blocked)
                held &= ~final
        u_free = u
        image_weight = np.zeros(n)
        mirrored = moving & ~snapped & ~held & ~final & ~inside & field_ok
        if cfg.wall_image_range_m > 0 and snap.arena is not None and np.any(mirrored):
            u, image_weight = self._wall_mirrored_fields(snap, problem, solved, u, mirrored)
            speed = np.hypot(u[:, 0], u[:, 1])
        escaped_inside = moving & ~snapped & ~held & ~final & inside & cfg.escape_from_inside
        stagnant = moving & ~snapped & ~held & ~final & ~escaped_inside & field_ok
        stagnant &= speed < cfg.stagnation_speed_ratio * cfg.uniform_speed
        normal = moving & ~snapped & ~held & ~final & ~escaped_inside & ~stagnant & field_ok
        drive, drive_speed = u, speed
        wall_slide = np.zeros(n, dtype=bool)
        if cfg.walls_limit_u_max and snap.arena is not None and np.any(normal):
            drive, drive_speed, wall_slide = self._wall_limited_field(u, speed, normal, snap)
        yielded = np.zeros(n, dtype=bool)
        if cfg.yield_angle_deg is not None and np.any(normal):
            yielded = self._passage_yield(snap, problem, u_free, normal, drive_speed)
            normal &= ~yielded
            held |= yielded
        scale, symmetry_slowed = _symmetry_factors(drive_speed, normal, cfg.symmetry_rel_tol)

        in_u_max = normal.copy()
        if not cfg.arrived_leave_u_max:
            in_u_max |= snap.arrived & np.isfinite(speed)
        velocities = np.zeros((n, 2))
        if np.any(in_u_max):
            u_max = float(np.max(drive_speed[in_u_max]))
            if u_max > 0:
                factor = v_max[normal] * scale[normal] / u_max
                velocities[normal] = factor[:, None] * drive[normal]
        if cfg.low_speed_hold_fraction > 0:
            slow = normal & (
                np.hypot(velocities[:, 0], velocities[:, 1]) < cfg.low_speed_hold_fraction * v_max
            )
            velocities[slow] = 0.0
            held |= slow
        if np.any(straight):
            heading = to_goal[straight] / np.maximum(distance[straight], 1e-12)[:, None]
            velocities[straight] = v_max[straight, None] * heading
        if np.any(final):
            step = to_goal[final] / snap.dt
            step_speed = np.hypot(step[:, 0], step[:, 1])
            cap = np.minimum(1.0, v_max[final] / np.maximum(step_speed, 1e-300))
            velocities[final] = step * cap[:, None]
        # Arrival snap: the step that lands on the goal, bounded by v_max * dt.
        if np.any(snapped):
            step = to_goal[snapped] / snap.dt
            step_speed = np.hypot(step[:, 0], step[:, 1])
            cap = np.minimum(1.0, v_max[snapped] / np.maximum(step_speed, 1e-300))
            velocities[snapped] = step * cap[:, None]
        # Escapes: away from the nearest panel (stagnation) or towards it (inside a body).
        escaping = stagnant | escaped_inside
        if np.any(escaping):
            velocities[escaping] = self._escape_velocities(
                problem, solved, np.flatnonzero(escaping), escaped_inside, snap
            )
        dodged = np.zeros(n, dtype=bool)
        if cfg.dodge_moving_obstacles:
            dodged, directions = self._mover_dodges(snap)
            velocities[dodged] = v_max[dodged, None] * directions[dodged]
            held &= ~dodged
            final &= ~dodged
            others = snap.active & ~dodged & ~snapped
            travelling = snap.movers_travelling
            if np.any(others) and np.any(travelling):
                regions = self._mover_regions(snap)
                velocities[others] = approach_limited_velocities(
                    velocities[others],
                    snap.positions[others],
                    [region for region, on in zip(regions, travelling, strict=True) if on],
                    v_max[others],
                    cfg.mover_taper_m,
                )
        body_limited = np.zeros(n, dtype=bool)
        body_limit = None
        following = normal & ~held
        if cfg.body_approach_taper_m > 0 and np.any(following):
            rows = np.flatnonzero(following)
            still = self._still_bodies(snap, velocities, following)

            def body_limit(motion: np.ndarray, keep_direction: bool = False) -> np.ndarray:
                out = np.array(motion, dtype=float)
                out[rows] = body_approach_limited_velocities(
                    out[rows],
                    snap.positions[rows],
                    still,
                    v_max[rows],
                    cfg.body_approach_taper_m,
                    snap.dt,
                    keep_direction,
                )
                return out

            limited = body_limit(velocities)
            body_limited = np.any(limited != velocities, axis=1)
            velocities = limited
        wall_limit = None
        if snap.arena is not None:
            wall_limit = functools.partial(
                wall_limited_velocities,
                positions=snap.positions,
                radii=snap.circumradii,
                arena=snap.arena,
                max_speeds=v_max,
                buffer_m=cfg.wall_buffer_m,
                taper_m=cfg.wall_taper_m,
            )
            velocities = wall_limit(velocities)
        # A unicycle moves along its heading: its motion can only be scaled to meet the body
        # limit (the wall limit acts per axis, so it serves both).
        heading_limit = None
        if body_limit is not None:
            heading_limit = functools.partial(body_limit, keep_direction=True)
        motion_limit = _motion_limit(heading_limit, wall_limit)
        velocities[~snap.active] = 0.0
        diagnostics = {
            "a_max": a_max,
            "omega_ratio": omega_ratio,
            "condition": condition,
            "field_speed": speed,
            "n_panels": n_panels,
            "converged": converged,
            "held": held,
            "symmetry_slowed": symmetry_slowed,
            "escaped_stagnation": stagnant,
            "escaped_inside": escaped_inside,
            "snapped": snapped,
            "goal_covered": goal_covered,
            "goal_proxied": self._goal_proxied.copy(),
            "yielded": yielded,
            "dodged": dodged,
            "straight": straight,
            "final_approach": final,
            "wall_slide": wall_slide & ~held & ~dodged,
            "body_limited": body_limited,
            "wall_image_weight": image_weight,
        }
        return PanelPlanResult(
            velocities=velocities,
            diagnostics=diagnostics,
            urgent=dodged,
            motion_limit=motion_limit,
        )

    def _passage_yield(
        self,
        snap: _Snapshot,
        cycle_problem: FieldProblem,
        u: np.ndarray,
        candidates: np.ndarray,
        drive_speed: np.ndarray,
    ) -> np.ndarray:
        """Robots that should wait because a passage on their way is blocked for now.

        A driving robot or a moving obstacle whose inflated body touches a static obstacle's
        closes the passage it is in, and every other field then routes round the obstacle, often
        far away (paper Example 1: the second robot of the pair leaves for the end of the wall
        while the first is in the gap). Each candidate's field is solved again without these
        blocking bodies (block solver: from the cycle's inverse,
        :func:`~panelnav.planners.field_updates.solve_fields_reduced`; local solver: on the
        cycle's setup); where the two directions differ by more than ``yield_angle_deg`` the
        robot yields (holds this cycle) instead of taking the detour. Blocking robots never
        yield, so the passage always clears. The fields without the blockers keep the cycle's
        edge pieces (:func:`~panelnav.planners.fields.problem_on_bodies`): the cuts the
        blockers made in the walls stay, as in the local solver's re-solve.

        Only robots that could drive are tested, fastest first (``drive_speed`` (n,), the
        field speed the normalisation sees): with the low-speed hold, a robot slower than
        ``low_speed_hold_fraction * (1 - symmetry_rel_tol)`` times the fastest robot that does
        not yield is held whatever its test says, and so is every robot of a symmetry group it
        could join. The plan is the same as with every candidate tested; only such robots'
        ``yielded`` diagnostic reads False (they are ``held``).
        """
        cfg = self.config
        bodies, body_robot = self._last_build[:2]
        n_obstacles = len(snap.obstacles)
        static = np.arange(min(snap.n_static, n_obstacles))
        movers = [b for b in range(snap.n_static, n_obstacles)]
        drivers = [b for b in range(n_obstacles, len(bodies)) if snap.active[body_robot[b]]]
        transient = np.array(movers + drivers, dtype=int)
        if len(transient) == 0 or len(static) == 0:
            return np.zeros(len(u), dtype=bool)
        boxes = bounding_boxes(bodies)
        lower, upper = boxes[:, :2], boxes[:, 2:]
        # Only pairs whose bounding boxes meet can touch.
        meet = np.all(
            (lower[transient, None, :] <= upper[None, static, :])
            & (lower[None, static, :] <= upper[transient, None, :]),
            axis=-1,
        )
        rows, cols = np.nonzero(meet)
        pairs = np.column_stack([transient[rows], static[cols]])
        touching = polygon_pair_distances(bodies, pairs) <= 0.0
        blocking = np.unique(pairs[touching, 0])
        if len(blocking) == 0:
            return np.zeros(len(u), dtype=bool)
        blocking_robots = body_robot[blocking]
        blockers = candidates & np.isin(np.arange(len(u)), blocking_robots)
        candidates = candidates & ~blockers
        local = self.last_local if cfg.solver == "local" else None
        hold = cfg.low_speed_hold_fraction * (1.0 - cfg.symmetry_rel_tol)
        yielded = np.zeros(len(u), dtype=bool)
        tested = np.zeros(len(u), dtype=bool)
        while True:
            # u_max is at least the speed of the fastest robot known to keep driving
            # (blockers never yield): slower robots than ``hold`` times that are held anyway.
            kept = blockers | (tested & ~yielded)
            bound = drive_speed[kept].max() if np.any(kept) else 0.0
            need = candidates & ~tested & (drive_speed >= hold * bound)
            if not np.any(need):
                return yielded
            # The fastest first: if one of them keeps driving, the rest need no test.
            ask = need & (drive_speed >= hold * drive_speed[need].max())
            yielded |= self._yields_among(snap, cycle_problem, u, ask, blocking, local)
            tested |= ask

    def _yields_among(
        self,
        snap: _Snapshot,
        cycle_problem: FieldProblem,
        u: np.ndarray,
        candidates: np.ndarray,
        blocking: np.ndarray,
        local: tuple[FieldProblem, Any, Any] | None,
    ) -> np.ndarray:
        """(n,) which ``candidates`` (none of them blocking) yield to the ``blocking``
        bodies; ``local``: the local solver's cycle (problem, setup, exact sets)."""
        cfg = self.config
        bodies, body_robot, robot_body, solved, goals = self._last_build
        blocking_robots = body_robot[blocking]
        asked = candidates[solved].copy()
        if cfg.solver == "local" and np.any(asked) and np.all(blocking_robots >= 0):
            # Blocking bodies are in every local field's obstacle block; the fields whose
            # exact part reaches as far as one of them are solved again without them.
            problem, setup, exact = local
            asked &= within_reach(problem, setup, exact, blocking)
            if not np.any(asked):
                return np.zeros(len(u), dtype=bool)
            return self._detours(u, solved, asked, self._local_without(asked, blocking, local))
        keep = np.setdiff1d(np.arange(len(bodies)), blocking)
        if cfg.solver == "local" and np.any(asked):
            near, radii = self._near_exactly(snap, solved, [bodies[b] for b in blocking])
            asked &= near
            if np.any(asked):
                keep = np.intersect1d(
                    keep, self._bodies_near(bodies, body_robot, snap, solved, asked, radii)
                )
        if not np.any(asked):
            return np.zeros(len(u), dtype=bool)
        remap = np.full(len(bodies), -1)
        remap[keep] = np.arange(len(keep))
        own = robot_body[solved[asked]]
        own = np.where(own >= 0, remap[np.maximum(own, 0)], -1)
        problem = problem_on_bodies(
            cycle_problem, keep, own, snap.positions[solved[asked]], goals[asked]
        )
        reduced = None
        if cfg.solver == "block" and self._cycle is not None:
            reduced = solve_fields_reduced(self._cycle, problem, np.flatnonzero(asked))
        if reduced is None:
            reduced = self.solve(problem, self._cycle_factor)
        return self._detours(u, solved, asked, reduced.velocity)

    def _local_without(
        self, asked: np.ndarray, blocking: np.ndarray, local: tuple[FieldProblem, Any, Any]
    ) -> np.ndarray:
        """(c, 2) the local solver's fields of the ``asked`` solved robots with the robot
        bodies ``blocking`` left out, on this cycle's problem, setup and exact sets ``local``
        (no rebuild)."""
        problem, setup, (near, goal) = local
        subset = replace(
            problem,
            robot_body=problem.robot_body[asked],
            positions=problem.positions[asked],
            goals=problem.goals[asked],
        )
        cfg = self.config
        return solve_fields_local(
            subset,
            cfg.local_neighbours,
            cfg.local_goal_neighbours,
            dropped=blocking,
            setup=setup,
            exact=(near[asked], goal[asked]) if setup.anchored[blocking].all() else None,
        ).velocity

    def _detours(
        self, u: np.ndarray, solved: np.ndarray, asked: np.ndarray, free: np.ndarray
    ) -> np.ndarray:
        """(n,) robots whose field ``u`` turns by more than ``yield_angle_deg`` from the
        field ``free`` (c, 2) of the ``asked`` solved robots without the blocking bodies."""
        mine = u[solved[asked]]
        cos = np.einsum("ij,ij->i", mine, free) / np.maximum(
            np.hypot(*mine.T) * np.hypot(*free.T), 1e-300
        )
        detour = cos < math.cos(math.radians(self.config.yield_angle_deg))
        result = np.zeros(len(u), dtype=bool)
        result[solved[asked][detour]] = True
        return result

    def _clear_straight_lines(self, snap: _Snapshot, robots: np.ndarray) -> np.ndarray:
        """(n,) bool: selected robots whose straight segment to the goal keeps out of every
        other inflated body (obstacles, moving obstacles' swept regions, other robots)."""
        bodies, _, robot_body, _, _ = self._last_build
        rows = np.flatnonzero(robots)
        clear = np.zeros(len(snap.positions), dtype=bool)
        clear[rows] = segments_clear_of_bodies(
            snap.positions[rows], snap.goals[rows], bodies, robot_body[rows]
        )
        return clear

    def _final_approaches(self, snap: _Snapshot, robots: np.ndarray) -> np.ndarray:
        """(n,) bool: selected robots whose straight way to the goal is physically clear.

        Clear means every other robot's body and every obstacle (moving ones as the region
        they sweep over the look-ahead) stays farther from the segment than the robot's
        circumradius plus the margin plus what it and the fastest robot cover in one control
        period.
        """
        rows = np.flatnonzero(robots)
        radius = snap.circumradii[rows]
        travel = (snap.max_speeds[rows] + snap.max_speeds.max()) * snap.dt
        clear = np.zeros(len(snap.positions), dtype=bool)
        clear[rows] = segments_clear_of_bodies(
            snap.positions[rows],
            snap.goals[rows],
            [*snap.obstacles, *snap.robot_corners],
            len(snap.obstacles) + rows,
            radius + self.config.final_approach_margin_m + travel,
        )
        return clear

    def _wall_mirrored_fields(
        self,
        snap: _Snapshot,
        problem: FieldProblem,
        solved: np.ndarray,
        u: np.ndarray,
        robots: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The selected robots' fields with the arena walls nearest to them as mirrors.

        A selected robot whose free-space field leads into a wall within
        ``wall_image_range_m`` of its mirror line
        (:func:`~panelnav.planners.wall_images.wall_mirrors`) follows its field blended with
        the field solved on the half-plane of that wall's line, which turns into the
        quarter-plane of both nearest walls towards a corner
        (:func:`~panelnav.planners.wall_images.blended_velocity`), on the cycle's panels; a
        mirrored field that does not converge is not used. Fields with more than
        ``wall_image_max_panels`` panels are left as they are.

        Returns:
            ``(u (n, 2) m/s, weight (n,))``: the velocities, and the weight of the mirrored
            field in each.
        """
        cfg = self.config
        out, weight = u.copy(), np.zeros(len(u))
        field_of = np.full(len(u), -1)
        field_of[solved] = np.arange(len(solved))
        rows = np.flatnonzero(robots & (field_of >= 0))
        fields = field_of[rows]
        mirrors = wall_mirrors(
            problem.positions[fields],
            problem.goals[fields],
            snap.circumradii[rows],
            snap.arena,
            cfg.wall_image_full_m,
            cfg.wall_image_range_m,
            u[rows],
        )
        near = np.flatnonzero(mirrors.weights > 0.0)
        if len(near) == 0:
            return out, weight
        cycle = self._cycle
        sets = cycle.sets if cycle is not None and cycle.problem is problem else None
        sets = robot_panel_sets(problem) if sets is None else sets
        alphas = problem.alphas
        for r in near:
            robot, k = rows[r], fields[r]
            panels = sets.panels_of(k)
            if panels.count > cfg.wall_image_max_panels:
                continue
            lines, inside = mirrors.lines[r], mirrors.inside[r]
            corner = float(mirrors.corner[r])
            half = (int(mirrors.primary[r]),)
            mirrored = []
            for axes, share in ((half, 1.0 - corner), ((0, 1), corner)):
                if share <= 0.0:
                    continue
                field = mirrored_field(
                    panels,
                    problem.goals[k],
                    alphas[k],
                    cfg.uniform_speed,
                    cfg.goal_strength,
                    cfg.ratio,
                    axes,
                    lines,
                    inside,
                    cfg.condition_limit,
                )
                point = self._mirror_probe(problem, k, axes, lines, inside)
                mirrored.append((field, point, share))
            out[robot], weight[robot] = blended_velocity(
                u[robot], mirrored, float(mirrors.weights[r])
            )
        return out, weight

    @staticmethod
    def _mirror_probe(
        problem: FieldProblem,
        k: int,
        axes: tuple[int, ...],
        lines: np.ndarray,
        inside: np.ndarray,
    ) -> np.ndarray:
        """(2,) where field ``k`` mirrored across ``axes`` is read
        (:func:`~panelnav.planners.wall_images.probe_point`): the robot's position when that
        point lies inside another body of the field (a robot in a slot by the wall)."""
        position = problem.positions[k]
        point = probe_point(position, axes, lines, inside)
        if np.array_equal(point, position):
            return position
        pairs = containing_bodies(point[None], problem.bodies)
        return position if np.any(pairs[:, 1] != problem.robot_body[k]) else point

    def _wall_limited_field(
        self, u: np.ndarray, speed: np.ndarray, robots: np.ndarray, snap: _Snapshot
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The field of the selected robots as the arena walls let them follow it.

        A full-speed step along ``u`` is wall-limited (:func:`wall_limited_velocities`) and
        scaled back to ``|u|``: the component into a wall within the buffer is removed, the
        part along it kept. Where that leaves less than ``wall_slide_fraction`` of ``|u|``,
        the robot slides along the wall at ``|u|`` instead (:meth:`_wall_slides`), when a way
        along it serves (with the walls as mirrors, that is where the field runs into a
        stagnation point on a wall or in a corner). Other rows are returned unchanged.

        Returns:
            ``(u, |u|, sliding)``: (n, 2) m/s, (n,) and (n,) bool.
        """
        cfg = self.config
        drive, drive_speed = u.copy(), speed.copy()
        sliding = np.zeros(len(u), dtype=bool)
        rows = np.flatnonzero(robots & (snap.max_speeds > 0) & (speed > 0))
        if len(rows) == 0:
            return drive, drive_speed, sliding
        v_max = snap.max_speeds[rows]
        full = (v_max / speed[rows])[:, None] * u[rows]
        radii = snap.circumradii[rows]
        limited = wall_limited_velocities(
            full,
            snap.positions[rows],
            radii,
            snap.arena,
            v_max,
            cfg.wall_buffer_m,
            cfg.wall_taper_m,
        )
        drive[rows] = (speed[rows] / v_max)[:, None] * limited
        drive_speed[rows] = np.hypot(drive[rows, 0], drive[rows, 1])
        blocked = rows[drive_speed[rows] < cfg.wall_slide_fraction * speed[rows]]
        if len(blocked):
            directions = self._wall_slides(snap, blocked)
            found = np.isfinite(directions[:, 0])
            chosen = blocked[found]
            drive[chosen] = speed[chosen, None] * directions[found]
            drive_speed[chosen] = speed[chosen]
            sliding[chosen] = True
        return drive, drive_speed, sliding

    def _wall_slides(self, snap: _Snapshot, rows: np.ndarray) -> np.ndarray:
        """(c, 2) unit direction along a wall for each selected robot, NaN where none serves.

        Candidates are the two directions along every wall whose taper zone the robot is in
        (:func:`wall_limited_velocities`) that lead into none of those walls; the one with the
        largest component towards the goal is taken if that component is positive and the
        stretch of ``wall_slide_lookahead_m`` along it keeps out of every other inflated body.
        """
        cfg = self.config
        positions = snap.positions[rows]
        radii = snap.circumradii[rows]
        near = wall_gaps(positions, radii, snap.arena) < cfg.wall_buffer_m + cfg.wall_taper_m
        # The four axis directions; candidate k runs along wall w when it is perpendicular to
        # the wall's outward direction, and leads into it when it equals that direction.
        candidates = _WALL_OUTWARD
        cosines = _WALL_OUTWARD @ candidates.T  # (w, k)
        along_near = (near @ (cosines == 0.0)) > 0  # (c, k)
        into_near = (near @ (cosines > 0.0)) > 0
        usable = along_near & ~into_near
        to_goal = snap.goals[rows] - positions
        to_goal /= np.maximum(np.hypot(to_goal[:, 0], to_goal[:, 1]), 1e-12)[:, None]
        score = np.where(usable, to_goal @ candidates.T, -np.inf)
        best = np.argmax(score, axis=1)
        directions = np.full((len(rows), 2), np.nan)
        ok = score[np.arange(len(rows)), best] > 0
        if np.any(ok):
            bodies, _, robot_body, _, _ = self._last_build
            pick = np.flatnonzero(ok)
            ends = positions[pick] + cfg.wall_slide_lookahead_m * candidates[best[pick]]
            clear = segments_clear_of_bodies(positions[pick], ends, bodies, robot_body[rows[pick]])
            directions[pick[clear]] = candidates[best[pick[clear]]]
        return directions

    def _still_bodies(
        self, snap: _Snapshot, velocities: np.ndarray, following: np.ndarray
    ) -> list[np.ndarray]:
        """The inflated bodies of this cycle's fields that stand still this cycle: the static
        obstacles', the moving obstacles' that are not travelling, and those of robots that
        are parked or do not move (velocity 0), other than the ``following`` robots (CCW,
        metres). The approach to them is limited (``body_approach_taper_m``,
        :func:`body_approach_limited_velocities`)."""
        bodies, body_robot = self._last_build[:2]
        still_robot = snap.arrived | (snap.active & ~np.any(velocities != 0.0, axis=1))
        still_robot &= ~following
        keep = np.zeros(len(bodies), dtype=bool)
        keep[: snap.n_static] = True
        keep[snap.n_static : len(snap.obstacles)] = ~snap.movers_travelling
        robot_bodies = body_robot >= 0
        keep[robot_bodies] = still_robot[body_robot[robot_bodies]]
        return [bodies[b] for b in np.flatnonzero(keep)]

    def _mover_regions(self, snap: _Snapshot) -> list[np.ndarray]:
        """The moving obstacles' bodies of this cycle's fields: the regions they sweep over the
        look-ahead, inflated (CCW, metres)."""
        end = len(snap.obstacles)
        return list(self._last_build[0][end - len(snap.mover_centres) : end])

    def _mover_dodges(self, snap: _Snapshot) -> tuple[np.ndarray, np.ndarray]:
        """Active robots in the path of a moving obstacle, and the unit direction each steps.

        A robot is in the path when its centre lies inside the inflated region a moving
        obstacle sweeps over the look-ahead, or lies within ``mover_taper_m`` of it, the
        obstacle travelling, while its current velocity takes it towards the region faster
        than the approach limit there
        (:func:`approach_limited_velocities`): a unicycle moves along its heading, not its
        planned direction, and would otherwise chatter in and out of the region's edge. It
        steps across the obstacle's line of travel, to the side of that line it is already on
        (away from the obstacle's centre when the obstacle is not moving). With several
        obstacles the nearest one decides.

        Returns:
            ``(dodged (n,) bool, directions (n, 2))``, world frame.
        """
        n = len(snap.positions)
        dodged = np.zeros(n, dtype=bool)
        directions = np.zeros((n, 2))
        n_movers = len(snap.mover_centres)
        if n_movers == 0 or not np.any(snap.active):
            return dodged, directions
        movers = self._mover_regions(snap)
        robots = np.flatnonzero(snap.active)
        gap, away = region_gaps(snap.positions[robots], movers)
        approach = -np.einsum("ij,imj->im", snap.robot_velocities[robots], away)
        allowed = snap.max_speeds[robots, None] * gap / self.config.mover_taper_m
        entering = (gap < self.config.mover_taper_m) & (approach > allowed + 1e-9)
        entering &= snap.movers_travelling[None, :]
        pairs = np.argwhere((gap == 0.0) | entering)
        if len(pairs) == 0:
            return dodged, directions
        robot = robots[pairs[:, 0]]
        offset = snap.positions[robot] - snap.mover_centres[pairs[:, 1]]
        distance = np.hypot(offset[:, 0], offset[:, 1])
        # The nearest threatening obstacle of each robot decides its direction.
        order = np.lexsort((distance, robot))
        first = np.r_[True, robot[order][1:] != robot[order][:-1]]
        chosen = order[first]
        robot, offset, distance = robot[chosen], offset[chosen], distance[chosen]
        velocity = snap.mover_velocities[pairs[chosen, 1]]
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        left = (
            np.column_stack([-velocity[:, 1], velocity[:, 0]]) / np.maximum(speed, 1e-12)[:, None]
        )
        side = np.where(np.einsum("ij,ij->i", offset, left) >= 0.0, 1.0, -1.0)
        across = side[:, None] * left
        away = offset / np.maximum(distance, 1e-12)[:, None]
        still = speed < 1e-9
        direction = np.where(still[:, None], away, across)
        degenerate = still & (distance < 1e-12)
        if np.any(degenerate):
            angle = self._rng.uniform(0.0, 2.0 * math.pi, size=int(degenerate.sum()))
            direction[degenerate] = np.column_stack([np.cos(angle), np.sin(angle)])
        dodged[robot] = True
        directions[robot] = direction
        return dodged, directions

    def _near_exactly(
        self, snap: _Snapshot, solved: np.ndarray, blocking: list[np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Solved robots with a blocking body in their exact neighbourhood (the ``local``
        solver's view), and the neighbourhood radii.

        The local approximation keeps a robot's ``local_neighbours`` nearest robots and its
        goal's ``local_goal_neighbours`` nearest exactly and sees the rest as multipoles, which
        cannot express a passage closed by a body touching an obstacle. So only robots whose
        position (goal) lies within the distance of its k-th nearest robot of a blocking body's
        centre are tested for yielding.

        Returns:
            ``(near (n_p,) bool, radii (2, n_p))``: radii round positions and goals, metres.
        """
        cfg = self.config
        centres = vertex_means(blocking)
        robot_centres = snap.positions[snap.active | snap.arrived]
        near = np.zeros(len(solved), dtype=bool)
        radii = np.zeros((2, len(solved)))
        if len(robot_centres) == 0 or len(centres) == 0:
            return near, radii
        tree = scipy.spatial.cKDTree(robot_centres)
        blockers = scipy.spatial.cKDTree(centres)
        points = (snap.positions[solved], snap.goals[solved])
        counts = (cfg.local_neighbours, cfg.local_goal_neighbours)
        for row, (where, count) in enumerate(zip(points, counts, strict=True)):
            if count <= 0:
                continue
            # k + 1: a robot's own centre is among the nearest to its position.
            k = min(count + 1, len(robot_centres))
            radius, _ = tree.query(where, k=k)
            radii[row] = np.asarray(radius).reshape(len(solved), -1)[:, -1]
            gap, _ = blockers.query(where, k=1)
            near |= np.asarray(gap) <= radii[row]
        return near, radii

    @staticmethod
    def _bodies_near(
        bodies: list[np.ndarray],
        body_robot: np.ndarray,
        snap: _Snapshot,
        solved: np.ndarray,
        asked: np.ndarray,
        radii: np.ndarray,
    ) -> np.ndarray:
        """Obstacle bodies and the robot bodies within twice the neighbourhood radius of an
        asked robot or its goal: all the yield test's local solve needs to see."""
        robot_bodies = np.flatnonzero(body_robot >= 0)
        relevant = np.flatnonzero(body_robot < 0)
        if len(robot_bodies) == 0:
            return relevant
        centres = vertex_means([bodies[b] for b in robot_bodies])
        points = np.concatenate([snap.positions[solved[asked]], snap.goals[solved[asked]]])
        reach = 2.0 * np.concatenate([radii[0, asked], radii[1, asked]])
        found = scipy.spatial.cKDTree(centres).query_ball_point(points, reach)
        hits = np.unique(np.concatenate([np.asarray(f, dtype=int) for f in found]))
        return np.union1d(relevant, robot_bodies[hits])

    def _covered(
        self, problem: FieldProblem, solved: np.ndarray, n: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """(n,) bools in snapshot order: robot inside another body; goal inside another body."""
        inside = np.zeros(n, dtype=bool)
        covered = np.zeros(n, dtype=bool)
        inside[solved], covered[solved] = field_coverage(problem)
        return inside, covered

    def _escape_velocities(
        self,
        problem: FieldProblem,
        solved: np.ndarray,
        robots: np.ndarray,
        towards: np.ndarray,
        snap: _Snapshot,
    ) -> np.ndarray:
        sets = robot_panel_sets(problem)
        slot = np.full(len(snap.positions), -1)
        slot[solved] = np.arange(len(solved))
        result = np.zeros((len(robots), 2))
        speed = self.config.escape_speed_fraction * snap.max_speeds[robots]
        for row, j in enumerate(robots):
            k = slot[j]
            panels = sets.panels_of(k) if k >= 0 else empty_panels()
            position = snap.positions[j]
            direction = np.zeros(2)
            if panels.count:
                nearest = nearest_points_on_panels(position, panels)[0]
                direction = (nearest - position) if towards[j] else (position - nearest)
            norm = float(np.hypot(*direction))
            if norm <= 1e-12:
                angle = self._rng.uniform(0.0, 2.0 * math.pi)
                direction, norm = np.array([math.cos(angle), math.sin(angle)]), 1.0
            result[row] = speed[row] * direction / norm
        return result


def goal_proxies(
    goals: np.ndarray,
    own_body: np.ndarray,
    bodies: list[np.ndarray],
    body_robot: np.ndarray,
    active: np.ndarray,
    margin_m: float,
    max_moves: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Move goals out of the bodies of active robots that stand on them (for this cycle).

    A goal inside another robot's inflated body makes ``a_max <= 0`` (spec §3 fix 4); when that
    robot is still driving (it will leave: circle swaps, corridor swaps), holding would
    deadlock every robot whose goal is another's start. The sink is placed instead at the
    nearest point of the covering body's boundary, ``margin_m`` outside it, until the body
    leaves. Goals covered by obstacles or parked robots are left alone (the robot holds).

    Args:
        goals: (n_p, 2) goals of the solved fields, metres.
        own_body: (n_p,) body index of each field's own robot (-1: none).
        bodies: all inflated CCW bodies, metres.
        body_robot: (B,) snapshot index of the robot each body represents, -1 for obstacles.
        active: (n,) bool, which robots are still driving (snapshot order).
        margin_m: distance outside the covering body, metres.
        max_moves: moves tried when a proxy lands in a further body.

    Returns:
        (n_p, 2) goals to use and (n_p,) bool, which were moved.
    """
    goals = np.array(goals, dtype=float)
    moved = np.zeros(len(goals), dtype=bool)
    if not bodies or len(goals) == 0:
        return goals, moved
    for _ in range(max_moves):
        pairs = containing_bodies(goals, bodies)
        pairs = pairs[pairs[:, 1] != own_body[pairs[:, 0]]]
        if len(pairs) == 0:
            return goals, moved
        covered = np.unique(pairs[:, 0])
        movable = []
        for k in covered:
            covering = pairs[pairs[:, 0] == k, 1]
            robots = body_robot[covering]
            if np.all(robots >= 0) and np.all(active[robots]):
                movable.append((k, int(covering[0])))
        if not movable:
            return goals, moved
        all_starts = np.concatenate(bodies)
        all_ends = np.concatenate([np.roll(b, -1, axis=0) for b in bodies])
        for k, b in movable:
            proxy = _proxy_point(goals[k], bodies[b], all_starts, all_ends, bodies, margin_m)
            if not np.array_equal(proxy, goals[k]):
                goals[k] = proxy
                moved[k] = True
    return goals, moved


def _proxy_point(
    goal: np.ndarray,
    polygon: np.ndarray,
    all_starts: np.ndarray,
    all_ends: np.ndarray,
    bodies: list[np.ndarray],
    margin_m: float,
) -> np.ndarray:
    """The point ``margin_m`` outside the nearest usable edge of ``polygon``: outside every body
    and at least ``margin_m / 2`` from every panel (a sink on a panel makes the system blow up).
    Returns ``goal`` unchanged when no edge gives such a point."""
    starts, ends = polygon, np.roll(polygon, -1, axis=0)
    distance, closest = closest_points_on_segments(goal, starts, ends)
    for j in np.argsort(distance):
        edge = ends[j] - starts[j]
        outward = np.array([edge[1], -edge[0]]) / np.hypot(edge[0], edge[1])
        candidate = closest[j] + margin_m * outward
        if len(containing_bodies(candidate[None], bodies)):
            continue
        if np.min(closest_points_on_segments(candidate, all_starts, all_ends)[0]) < 0.5 * margin_m:
            continue
        return candidate
    return goal


def _symmetry_factors(
    speed: np.ndarray, candidates: np.ndarray, rel_tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """Speed factors of the symmetry step (paper §4 step 5) and who was slowed.

    Robots whose ``|u|`` agree (exactly for ``rel_tol = 0``, else within ``rel_tol`` of the
    fastest member) form a subgroup; the lowest-numbered keeps its speed, the highest gets 0,
    the others are interpolated linearly by rank. Groups are formed greedily from the fastest
    down and do not chain.
    """
    n = len(speed)
    scale = np.ones(n)
    slowed = np.zeros(n, dtype=bool)
    members = np.flatnonzero(candidates)
    order = members[np.argsort(-speed[members], kind="stable")]
    start = 0
    while start < len(order):
        anchor = speed[order[start]]
        stop = start + 1
        while stop < len(order) and (
            speed[order[stop]] == anchor or speed[order[stop]] >= anchor * (1.0 - rel_tol) > 0
        ):
            stop += 1
        group = np.sort(order[start:stop])
        if len(group) > 1:
            factors = 1.0 - np.arange(len(group)) / (len(group) - 1)
            scale[group] = factors
            slowed[group[1:]] = True
        start = stop
    return scale, slowed


__all__ = [
    "FieldBatch",
    "FieldProblem",
    "PanelConfig",
    "PanelMethodPlanner",
    "PanelPlanResult",
    "RobotPanelSets",
    "batch_velocity_direction_error_deg",
    "field_coverage",
    "field_problem",
    "robot_panel_sets",
    "solve_fields_block",
    "solve_fields_local",
    "solve_fields_naive",
]

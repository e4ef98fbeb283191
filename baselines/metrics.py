"""Every benchmark metric, defined once: per episode from an :class:`EpisodeLog`, then aggregated.

An episode is summarised by the raw per-step data the harness logs (:class:`EpisodeLog`); each
metric is a function of that log whose docstring is its exact definition, registered in
:data:`METRICS`. :func:`aggregate` turns many episodes into means with 95 % confidence
intervals: Wilson score intervals for proportions, Student-t intervals for everything else,
clipped to the metric's possible range. Undefined values are NaN (e.g. the makespan of an
episode in which not every robot arrived) and are left out of aggregates, which report how
many episodes each mean is over.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from panelnav.planners.geometry import closest_points_on_segments

CONTACT_KINDS = ("robot", "static", "moving", "wall")
"""Contact kinds as the env reports them (``infos[agent]["new_contacts"]``)."""

OUTCOMES = ("arrived", "timeout", "removed")
"""How a robot's episode ended: it reached its goal; the time limit came first; it was
terminated without arriving (``collision="terminate"``)."""

CONFIDENCE = 0.95
"""Confidence level of every interval :func:`aggregate` reports."""


@dataclass(frozen=True)
class ContactEvent:
    """A contact that began at one step (a ``new_contacts`` entry of the env's infos).

    Robot–robot events are stored once per pair with ``robot < other``.
    """

    step: int
    """Index of the env step (0-based) in which the contact began."""
    kind: str
    """One of :data:`CONTACT_KINDS`."""
    robot: int
    """Robot index."""
    other: int
    """The other robot's index (``kind == "robot"``), or the obstacle / wall index."""


@dataclass
class EpisodeLog:
    """What happened in one episode, step by step: the input of every metric.

    ``n`` robots, ``T`` env steps; index ``k`` of the ``(T + 1, ...)`` arrays is the state
    after ``k`` steps (``k = 0``: after reset).
    """

    control_dt_s: float
    """Duration of one env step, seconds."""
    times_s: np.ndarray
    """(T + 1,) simulated time of each logged state, seconds."""
    positions: np.ndarray
    """(T + 1, n, 2) robot centres, world frame, metres."""
    headings: np.ndarray
    """(T + 1, n) robot headings, radians."""
    goals: np.ndarray
    """(n, 2) goal positions, metres."""
    actions: np.ndarray
    """(T, n, 2) actions each robot was given at each step, clipped to [-1, 1] as the env
    applies them; NaN where the robot was no longer active."""
    outcomes: tuple[str, ...]
    """Per robot, one of :data:`OUTCOMES`."""
    arrival_times_s: np.ndarray
    """(n,) time each robot arrived, seconds; NaN if it did not."""
    arrival_steps: np.ndarray
    """(n,) index into ``times_s`` of each robot's arrival; -1 if it did not arrive."""
    contact_events: tuple[ContactEvent, ...]
    """Every contact that began during the episode."""
    planning_times_s: np.ndarray
    """(T,) wall-clock time the policy took to produce each step's actions, seconds."""
    robot_gap_m: np.ndarray
    """(T + 1,) smallest distance between the bodies of two robots at each logged state,
    metres (0 when touching); NaN with one robot."""
    obstacle_clearance_m: np.ndarray
    """(T + 1,) smallest distance from a robot body to a static or moving obstacle, metres
    (0 when touching); NaN without obstacles."""
    wall_clearance_m: np.ndarray
    """(T + 1,) smallest distance from a robot body to the arena walls, metres; NaN in an open
    arena."""
    time_limit_s: float = math.inf
    """The episode's time limit, seconds."""
    agent_ids: tuple[str, ...] = field(default=())
    """Agent names, index-aligned with the robot axis."""

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return int(self.positions.shape[1])

    @property
    def n_steps(self) -> int:
        """Number of env steps taken."""
        return int(self.actions.shape[0])

    @property
    def arrived(self) -> np.ndarray:
        """(n,) bool: which robots reached their goal."""
        return np.array([o == "arrived" for o in self.outcomes], dtype=bool)


# -- per-robot quantities ---------------------------------------------------------------------


def path_lengths_m(log: EpisodeLog) -> np.ndarray:
    """(n,) length of each robot's path, metres: the sum of ``|p_{k+1} - p_k|`` over the logged
    centres, up to its arrival (a parked robot pushed afterwards does not add to its path), or
    over the whole episode if it did not arrive."""
    steps = np.linalg.norm(np.diff(log.positions, axis=0), axis=-1)  # (T, n)
    lengths = np.empty(log.n_robots)
    for i in range(log.n_robots):
        end = log.arrival_steps[i] if log.arrival_steps[i] >= 0 else steps.shape[0]
        lengths[i] = float(steps[:end, i].sum())
    return lengths


def straight_line_m(log: EpisodeLog) -> np.ndarray:
    """(n,) straight-line distance ``|goal_i - start_i|`` of each robot, metres. This ignores
    obstacles, so it is a lower bound on the shortest feasible path."""
    return np.linalg.norm(log.goals - log.positions[0], axis=-1)


# -- the metrics ------------------------------------------------------------------------------


def success(log: EpisodeLog) -> float:
    """1 if every robot reached its goal before the time limit, else 0."""
    return float(np.all(log.arrived))


def success_rate(log: EpisodeLog) -> float:
    """Fraction of the episode's robots that reached their goal."""
    return float(np.mean(log.arrived))


def _contact_count(log: EpisodeLog, kind: str | None) -> float:
    return float(sum(1 for e in log.contact_events if kind is None or e.kind == kind))


def contacts_robot(log: EpisodeLog) -> float:
    """Robot–robot contact events: the number of times two robots began touching (a pair that
    stays in contact over several steps counts once; each pair once, never a robot with
    itself). Contacts with parked robots count."""
    return _contact_count(log, "robot")


def contacts_static(log: EpisodeLog) -> float:
    """Robot–static-obstacle contact events: times a robot began touching a static obstacle."""
    return _contact_count(log, "static")


def contacts_moving(log: EpisodeLog) -> float:
    """Robot–moving-obstacle contact events: times a robot began touching a moving obstacle."""
    return _contact_count(log, "moving")


def contacts_wall(log: EpisodeLog) -> float:
    """Robot–wall contact events: times a robot began touching one of the arena's walls."""
    return _contact_count(log, "wall")


def contacts_total(log: EpisodeLog) -> float:
    """All contact events: robot–robot (per pair) + static + moving + wall."""
    return _contact_count(log, None)


def collision_free(log: EpisodeLog) -> float:
    """1 if no contact of any kind began during the episode, else 0."""
    return float(len(log.contact_events) == 0)


def clean_success(log: EpisodeLog) -> float:
    """1 if every robot arrived and no contact of any kind happened (success and collision
    free), else 0."""
    return float(success(log) == 1.0 and collision_free(log) == 1.0)


def timeout(log: EpisodeLog) -> float:
    """1 if the episode ended at the time limit with at least one robot still driving, else 0."""
    return float(any(o == "timeout" for o in log.outcomes))


def timeouts(log: EpisodeLog) -> float:
    """Number of robots still driving (not arrived, not removed) at the time limit."""
    return float(sum(o == "timeout" for o in log.outcomes))


def removed(log: EpisodeLog) -> float:
    """Number of robots terminated without arriving (only with ``collision="terminate"``)."""
    return float(sum(o == "removed" for o in log.outcomes))


def makespan_s(log: EpisodeLog) -> float:
    """Time the last robot arrives, seconds. Undefined (NaN) unless every robot arrived."""
    if not np.all(log.arrived):
        return math.nan
    return float(np.max(log.arrival_times_s))


def mean_time_to_goal_s(log: EpisodeLog) -> float:
    """Mean arrival time over the robots that arrived, seconds; NaN if none did."""
    times = log.arrival_times_s[log.arrived]
    return float(np.mean(times)) if times.size else math.nan


def path_length_ratio(log: EpisodeLog) -> float:
    """Mean over arrived robots of path length / straight-line distance (``p_i / l_i``, see
    :func:`path_lengths_m` and :func:`straight_line_m`); 1 is a straight path. Robots with
    ``l_i`` below 1 mm are left out. It can dip just under 1, since a robot arrives within the
    goal tolerance. NaN if no robot arrived."""
    arrived = log.arrived
    lengths, straight = path_lengths_m(log), straight_line_m(log)
    keep = arrived & (straight > 1e-3)
    return float(np.mean(lengths[keep] / straight[keep])) if np.any(keep) else math.nan


def spl(log: EpisodeLog) -> float:
    """Success weighted by path length (Anderson et al., 2018), per robot and averaged over all
    the episode's robots: ``mean_i S_i * l_i / max(p_i, l_i)`` with ``S_i`` 1 if robot ``i``
    arrived, ``l_i`` its straight-line distance and ``p_i`` its path length. (Anderson et al.
    use the shortest feasible path for ``l_i``; the straight line is a lower bound, so obstacle
    scenes cap SPL below 1.) Robots with ``l_i`` below 1 mm score ``S_i``."""
    arrived = log.arrived.astype(float)
    lengths, straight = path_lengths_m(log), straight_line_m(log)
    with np.errstate(invalid="ignore", divide="ignore"):
        weight = np.where(straight > 1e-3, straight / np.maximum(lengths, straight), 1.0)
    return float(np.mean(arrived * weight))


def _nanmin(values: np.ndarray) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.nanmin(values)) if np.any(np.isfinite(values)) else math.nan


def min_robot_separation_m(log: EpisodeLog) -> float:
    """Smallest centre-to-centre distance between two robots at any logged state (after every
    step, parked robots included), metres; NaN with one robot."""
    positions = log.positions
    n = positions.shape[1]
    if n < 2:
        return math.nan
    upper = np.triu_indices(n, k=1)
    best = math.inf
    for frame in positions:  # one (n, n) matrix at a time keeps memory flat for long episodes
        d = np.linalg.norm(frame[:, None, :] - frame[None, :, :], axis=-1)[upper]
        best = min(best, float(d.min()))
    return best


def min_robot_gap_m(log: EpisodeLog) -> float:
    """Smallest distance between two robots' bodies (rectangles) at any logged state, metres
    (0 when touching); NaN with one robot. See :func:`polygon_clearance`."""
    return _nanmin(log.robot_gap_m)


def min_obstacle_clearance_m(log: EpisodeLog) -> float:
    """Smallest distance from any robot body to any static or moving obstacle at any logged
    state, metres (0 when touching); NaN without obstacles. Walls are not obstacles here."""
    return _nanmin(log.obstacle_clearance_m)


def min_wall_clearance_m(log: EpisodeLog) -> float:
    """Smallest distance from any robot body to the arena walls at any logged state, metres;
    NaN in an open arena."""
    return _nanmin(log.wall_clearance_m)


def planning_time_mean_s(log: EpisodeLog) -> float:
    """Mean wall-clock time per control cycle the policy spent producing all robots' actions
    (``policy.act``: reading the snapshot or observations, planning, tracking), seconds.
    Machine dependent, so excluded from reproducibility comparisons (:data:`TIMING_METRICS`)."""
    times = log.planning_times_s
    return float(np.mean(times)) if times.size else math.nan


def planning_time_max_s(log: EpisodeLog) -> float:
    """Largest wall-clock time of one control cycle's ``policy.act``, seconds (see
    :func:`planning_time_mean_s`)."""
    times = log.planning_times_s
    return float(np.max(times)) if times.size else math.nan


def control_smoothness(log: EpisodeLog) -> float:
    """Mean action change per step: ``|a_{i,k} - a_{i,k-1}|`` (Euclidean norm, in the env's
    normalised action units, range [0, 2√2]), averaged over every robot ``i`` and step ``k``
    at which the robot acted at both ``k - 1`` and ``k``. 0 is perfectly steady; lower is
    smoother. NaN if no robot acted twice."""
    actions = log.actions
    if actions.shape[0] < 2:
        return math.nan
    change = np.linalg.norm(np.diff(actions, axis=0), axis=-1)  # NaN where either is missing
    return float(np.nanmean(change)) if np.any(np.isfinite(change)) else math.nan


def episode_time_s(log: EpisodeLog) -> float:
    """Simulated duration of the episode, seconds."""
    return float(log.times_s[-1])


def steps(log: EpisodeLog) -> float:
    """Number of env steps (control cycles) in the episode."""
    return float(log.n_steps)


# -- registry ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Metric:
    """A registered episode metric."""

    name: str
    """Column name in tables and files."""
    function: Callable[[EpisodeLog], float]
    """Computes the value from an episode log; its docstring is the definition."""
    unit: str
    """Unit of the value ("" if dimensionless)."""
    proportion: bool
    """Whether the value is 0 or 1 per episode (aggregated with a Wilson interval)."""
    higher_is_better: bool | None
    """Direction of improvement, None where neither is (e.g. elapsed time)."""
    bounds: tuple[float, float] = (-math.inf, math.inf)
    """The range of possible values; confidence intervals are clipped to it."""

    @property
    def definition(self) -> str:
        """The metric's definition: its function's docstring, on one line."""
        return " ".join((self.function.__doc__ or "").split())


def _metric(
    function: Callable[[EpisodeLog], float],
    unit: str = "",
    proportion: bool = False,
    higher: bool | None = None,
    bounds: tuple[float, float] = (0.0, math.inf),
) -> Metric:
    return Metric(function.__name__, function, unit, proportion, higher, bounds)


_UNIT = (0.0, 1.0)


METRICS: dict[str, Metric] = {
    m.name: m
    for m in (
        _metric(success, proportion=True, higher=True),
        _metric(clean_success, proportion=True, higher=True),
        _metric(success_rate, higher=True, bounds=_UNIT),
        _metric(collision_free, proportion=True, higher=True),
        _metric(contacts_total, "events", higher=False),
        _metric(contacts_robot, "events", higher=False),
        _metric(contacts_static, "events", higher=False),
        _metric(contacts_moving, "events", higher=False),
        _metric(contacts_wall, "events", higher=False),
        _metric(timeout, proportion=True, higher=False),
        _metric(timeouts, "robots", higher=False),
        _metric(removed, "robots", higher=False),
        _metric(makespan_s, "s", higher=False),
        _metric(mean_time_to_goal_s, "s", higher=False),
        _metric(path_length_ratio, higher=False),
        _metric(spl, higher=True, bounds=_UNIT),
        _metric(min_robot_separation_m, "m", higher=True),
        _metric(min_robot_gap_m, "m", higher=True),
        _metric(min_obstacle_clearance_m, "m", higher=True),
        _metric(min_wall_clearance_m, "m", higher=True),
        _metric(planning_time_mean_s, "s", higher=False),
        _metric(planning_time_max_s, "s", higher=False),
        _metric(control_smoothness, higher=False, bounds=(0.0, 2.0 * math.sqrt(2.0))),
        _metric(episode_time_s, "s"),
        _metric(steps, "steps"),
    )
}
"""Every episode metric by name, in table order."""

TIMING_METRICS = ("planning_time_mean_s", "planning_time_max_s")
"""Metrics measured in wall-clock time: they vary between runs and machines; everything else is
a deterministic function of (policy, scenario, dynamics, seed)."""

HEADLINE_METRICS = (
    "success",
    "clean_success",
    "success_rate",
    "contacts_total",
    "makespan_s",
    "mean_time_to_goal_s",
    "spl",
    "path_length_ratio",
    "min_robot_gap_m",
    "min_obstacle_clearance_m",
    "planning_time_mean_s",
    "control_smoothness",
)
"""The metrics shown in summary tables and bar plots."""


def episode_metrics(log: EpisodeLog) -> dict[str, float]:
    """Every metric of :data:`METRICS` for one episode (NaN where undefined)."""
    return {name: metric.function(log) for name, metric in METRICS.items()}


def per_robot(log: EpisodeLog) -> dict[str, list[Any]]:
    """Per-robot results: agent id, outcome, arrival time (s, NaN if none), path length (m),
    straight-line distance (m)."""
    ids = log.agent_ids or tuple(f"robot_{i}" for i in range(log.n_robots))
    return {
        "agent": list(ids),
        "outcome": list(log.outcomes),
        "arrival_time_s": [float(t) for t in log.arrival_times_s],
        "path_length_m": [float(v) for v in path_lengths_m(log)],
        "straight_line_m": [float(v) for v in straight_line_m(log)],
    }


# -- geometry for the clearance logs ----------------------------------------------------------


def _point_segment_distances(
    points: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> np.ndarray:
    """(P, S) distances from (P, 2) points to the (S, 2)-(S, 2) segments, metres."""
    return closest_points_on_segments(points[:, None, :], starts, ends)[0]


def polygon_clearance(bodies: np.ndarray, polygons: Sequence[np.ndarray]) -> np.ndarray:
    """Distance from each body to the nearest of ``polygons``, metres.

    The distance between two disjoint polygons is the smallest vertex-to-edge distance either
    way; it is 0 when they overlap (a body corner inside a polygon, or a polygon vertex inside a
    body).

    Args:
        bodies: (n, 4, 2) convex counter-clockwise quadrilaterals (robot rectangles).
        polygons: simple polygons (convex or not), each (k, 2).

    Returns:
        (n,) clearances; ``inf`` when ``polygons`` is empty.
    """
    bodies = np.asarray(bodies, dtype=float)
    n = bodies.shape[0]
    if not len(polygons) or n == 0:
        return np.full(n, math.inf)
    polys = [np.asarray(p, dtype=float) for p in polygons]
    sizes = np.array([len(p) for p in polys])
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    vertices = np.concatenate(polys)  # (V, 2)
    following = np.arange(len(vertices)) + 1
    following[offsets + sizes - 1] = offsets  # each polygon's last vertex closes on its first
    ends = vertices[following]
    corners = bodies.reshape(-1, 2)  # (4n, 2)
    body_ends = bodies[:, [1, 2, 3, 0]].reshape(-1, 2)
    # body corners to polygon edges, and polygon vertices to body edges
    d1 = _point_segment_distances(corners, vertices, ends).min(axis=1)
    d2 = _point_segment_distances(vertices, corners, body_ends).min(axis=0)
    clearance = np.minimum(d1, d2).reshape(n, 4).min(axis=1)
    # a body corner inside a polygon: crossing number, counted per polygon
    px, py = corners[:, 0:1], corners[:, 1:2]
    ay, by = vertices[None, :, 1], ends[None, :, 1]
    straddle = (ay > py) != (by > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = vertices[None, :, 0] + (py - ay) * (ends[None, :, 0] - vertices[None, :, 0]) / (
            by - ay
        )
    crossings = (straddle & (px < x_cross)).astype(np.int64)
    per_polygon = np.add.reduceat(crossings, offsets, axis=1) % 2 == 1  # (4n, P)
    corner_inside = per_polygon.any(axis=1).reshape(n, 4).any(axis=1)
    # a polygon vertex inside a (convex, CCW) body: left of all four of its edges
    edge = (body_ends - corners).reshape(n, 4, 1, 2)
    rel = vertices[None, None, :, :] - bodies[:, :, None, :]  # (n, 4, V, 2)
    cross = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]
    vertex_inside = np.all(cross >= 0.0, axis=1).any(axis=1)
    clearance[corner_inside | vertex_inside] = 0.0
    return clearance


def robot_gap(bodies: np.ndarray, positions: np.ndarray, sizes: np.ndarray) -> float:
    """Smallest body-to-body distance between two robots, metres (0 when touching, NaN with one
    robot). Only pairs that can be the closest by their bounding circles are measured.

    Args:
        bodies: (n, 4, 2) robot rectangles.
        positions: (n, 2) robot centres.
        sizes: (n, 2) body length and width.
    """
    n = len(positions)
    if n < 2:
        return math.nan
    outer = 0.5 * np.hypot(sizes[:, 0], sizes[:, 1])  # circumradius
    inner = 0.5 * np.min(sizes, axis=1)  # inradius
    i, j = np.triu_indices(n, k=1)
    centre = np.linalg.norm(positions[i] - positions[j], axis=1)
    lower = centre - outer[i] - outer[j]  # gap >= this
    upper = centre - inner[i] - inner[j]  # gap <= this
    candidates = np.flatnonzero(lower <= upper.min() + 1e-12)
    best = math.inf
    for c in candidates:
        gap = float(polygon_clearance(bodies[i[c]][None], [bodies[j[c]]])[0])
        best = min(best, gap)
    return max(best, 0.0)


def wall_clearance(bodies: np.ndarray, arena: tuple[float, float, float, float]) -> float:
    """Smallest distance from any body corner to the arena's bounds, metres (0 if outside)."""
    x0, y0, x1, y1 = arena
    corners = np.asarray(bodies, dtype=float).reshape(-1, 2)
    d = np.minimum.reduce(
        [corners[:, 0] - x0, x1 - corners[:, 0], corners[:, 1] - y0, y1 - corners[:, 1]]
    )
    return max(float(d.min()), 0.0)


# -- aggregation ------------------------------------------------------------------------------


def wilson_interval(
    successes: float, n: int, confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion ``successes / n``; (NaN, NaN) if n = 0."""
    if n == 0:
        return (math.nan, math.nan)
    from scipy.stats import norm

    z = float(norm.ppf(0.5 + 0.5 * confidence))
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    low = 0.0 if successes <= 0 else max(0.0, centre - half)  # exact ends, not rounding noise
    high = 1.0 if successes >= n else min(1.0, centre + half)
    return (low, high)


def t_interval(values: np.ndarray, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Student-t interval for the mean of ``values``; (NaN, NaN) with fewer than two values,
    the mean twice when they are all equal."""
    values = np.asarray(values, dtype=float)
    n = values.size
    if n < 2:
        return (math.nan, math.nan)
    from scipy.stats import t

    mean = float(values.mean())
    sem = float(values.std(ddof=1)) / math.sqrt(n)
    half = float(t.ppf(0.5 + 0.5 * confidence, n - 1)) * sem
    return (mean - half, mean + half)


@dataclass(frozen=True)
class Estimate:
    """A metric aggregated over episodes."""

    mean: float
    """Mean over the episodes where the metric is defined (NaN if none)."""
    low: float
    """Lower end of the 95 % confidence interval (NaN when it cannot be computed)."""
    high: float
    """Upper end of the 95 % confidence interval."""
    n: int
    """Number of episodes the mean is over (those where the metric is defined)."""

    def format(self, digits: int = 3, scale: float = 1.0) -> str:
        """``mean [low, high]`` with ``digits`` significant digits; ``–`` if undefined."""
        if self.n == 0 or not math.isfinite(self.mean):
            return "–"

        def fmt(x: float) -> str:
            return f"{x * scale:.{digits}g}"

        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            return fmt(self.mean)
        return f"{fmt(self.mean)} [{fmt(self.low)}, {fmt(self.high)}]"


def estimate(
    values: Iterable[float],
    proportion: bool = False,
    bounds: tuple[float, float] = (-math.inf, math.inf),
) -> Estimate:
    """Mean and 95 % interval of ``values`` (NaNs dropped): Wilson for a proportion (0/1
    values), Student-t otherwise, clipped to ``bounds`` (the metric's possible range)."""
    array = np.asarray([v for v in values if v is not None], dtype=float)
    array = array[np.isfinite(array)]
    n = int(array.size)
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    mean = float(array.mean())
    low, high = wilson_interval(float(array.sum()), n) if proportion else t_interval(array)
    if math.isfinite(low) and math.isfinite(high):
        low, high = max(low, bounds[0]), min(high, bounds[1])
    return Estimate(mean, low, high, n)


def aggregate(
    rows: Sequence[Mapping[str, Any]],
    by: Sequence[str] = ("policy", "scenario", "dynamics"),
    metrics: Sequence[str] | None = None,
) -> list[tuple[dict[str, Any], dict[str, Estimate]]]:
    """Group episode rows by the ``by`` columns and estimate each metric per group.

    Args:
        rows: one mapping per episode holding the ``by`` columns and the metric values.
        by: columns that identify a group, e.g. ``("policy",)`` for one line per policy.
        metrics: metric names (default: every metric of :data:`METRICS`).

    Returns:
        ``(group key columns, {metric: Estimate})`` per group, in order of first appearance.
    """
    names = list(metrics or METRICS)
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in by), []).append(row)
    out = []
    for key, members in groups.items():
        estimates = {}
        for name in names:
            metric = METRICS.get(name)
            estimates[name] = estimate(
                (m.get(name, math.nan) for m in members),
                proportion=metric.proportion if metric else False,
                bounds=metric.bounds if metric else (-math.inf, math.inf),
            )
        out.append((dict(zip(by, key, strict=True)), estimates))
    return out


def definitions_markdown() -> str:
    """Markdown list of every metric with its unit and definition (for docs and summaries)."""
    lines = []
    for metric in METRICS.values():
        unit = f" ({metric.unit})" if metric.unit else ""
        lines.append(f"- `{metric.name}`{unit}: {metric.definition}")
    lines.append(
        f"\nIntervals are {CONFIDENCE:.0%} confidence intervals of the mean over episodes: "
        "Wilson score intervals for 0/1 metrics, Student-t intervals otherwise (clipped to "
        "the metric's possible range, e.g. [0, 1] for rates). Undefined values (NaN) are left "
        "out of a mean; `n` counts the episodes it is over."
    )
    return "\n".join(lines)


__all__ = [
    "CONFIDENCE",
    "CONTACT_KINDS",
    "HEADLINE_METRICS",
    "METRICS",
    "OUTCOMES",
    "TIMING_METRICS",
    "ContactEvent",
    "EpisodeLog",
    "Estimate",
    "Metric",
    "aggregate",
    "definitions_markdown",
    "episode_metrics",
    "estimate",
    "path_lengths_m",
    "per_robot",
    "polygon_clearance",
    "robot_gap",
    "straight_line_m",
    "t_interval",
    "wall_clearance",
    "wilson_interval",
]

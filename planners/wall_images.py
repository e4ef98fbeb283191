"""Arena walls in a robot's field by the method of images.

The arena's walls cannot be panels of the fields: they would enclose every field, and the flux
budget behind ``a_max`` holds only for exterior problems (see
:func:`~panelnav.planners.multi.wall_limited_velocities`). Without them a field near a wall
can point into it, and the robot slides along the wall, sometimes the long way round.

Reflecting a field across a straight line makes the line a streamline: the bodies, the goal
sink and their mirror images together induce no velocity across it, by symmetry. Near a wall
a robot's field is solved on the half-plane of the wall's mirror line (the bodies cut at the
line and their reflections), and near a corner on the quarter-plane of two lines (four
copies: the bodies, their two reflections and the half-turn; one wall per axis, since an
arena's two parallel walls would need infinitely many images); the other wall's images fade
in between :data:`CORNER_RANGE_M` and :data:`CORNER_FULL_M` of its line. That is still an
exterior problem (the copies together are bodies in the open plane, round which every
streamline of the real quarter ends at the real goal), so the budget holds: every copy
carries the real panels' strengths, and the system needs only the real control points, with
the mirrored panels' influence added to the matrix (m unknowns, not 4m). The uniform stream
keeps its component along the walls only (a stream across a line would cross it).

A mirror line is a wall of the robot's configuration space: the wall face moved in by the
robot's enclosing radius (the bodies are inflated by the same radius), or less where the
robot or its goal is closer to the wall than that, so both stay inside the mirrored domain.

World frame, metres, seconds.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from panelnav.planners.geometry import PanelArrays, empty_panels, panel_arrays
from panelnav.planners.panel import (
    ILL_CONDITIONED,
    cross_influence_matrix,
    field_converges,
    free_velocity,
    influence_matrix,
    solve_strengths,
    unit_velocity_influence,
)

INSIDE_MARGIN_M = 1e-3
"""The robot and its goal stay at least this far inside a mirror line, metres."""

INTO_FULL_COSINE = 0.5
"""A field leading into a wall at this cosine (30° off the wall) or more gives the wall its
full weight; along the wall or away from it, none."""

CORNER_FULL_M = 1.0
"""Within this distance of the other wall's mirror line the field is mirrored across both
walls (a corner's quarter-plane), metres."""

CORNER_RANGE_M = 2.0
"""Beyond this distance of the other wall's mirror line the field is mirrored across the
primary wall alone (a half-plane); in between, the two fields' directions are blended,
metres. Where the two lead opposite ways along the wall there, a robot can step to and fro
where the blend crosses over (the reason the option is off by default; see the README)."""

PROBE_DEPTH_M = 0.1
"""A mirrored field is read at least this far inside its mirror lines, metres (see
:func:`probe_point`)."""

MIN_PIECE_M = 1e-3
"""Pieces of panels cut at a mirror line shorter than this are dropped, metres: such a piece
ends at the line, against its own image, where its control point's condition is all but
singular, and leaves out at most a millimetre of the boundary."""


@dataclass(frozen=True)
class WallMirrors:
    """The mirror lines each robot's field is solved between, with its blend weight."""

    lines: np.ndarray
    """(n, 2) x and y coordinates of the nearer wall's mirror line on each axis, metres (NaN
    where the robot or its goal is within :data:`INSIDE_MARGIN_M` of the wall face)."""
    inside: np.ndarray
    """(n, 2) +1 where the arena side of the line has larger coordinates, -1 where smaller,
    0 where there is no line."""
    weights: np.ndarray
    """(n,) weight of the mirrored field in the robot's velocity, in [0, 1]."""
    primary: np.ndarray
    """(n,) the axis (0: x, 1: y) of the wall that gives the weight."""
    corner: np.ndarray
    """(n,) weight, in [0, 1], of the field mirrored across both walls against the field
    mirrored across the primary wall alone (:data:`CORNER_FULL_M`, :data:`CORNER_RANGE_M`)."""


def wall_mirrors(
    positions: np.ndarray,
    goals: np.ndarray,
    radii: np.ndarray,
    arena: tuple[float, float, float, float],
    full_m: float,
    range_m: float,
    velocities: np.ndarray | None = None,
) -> WallMirrors:
    """The mirror lines of the walls nearest to each robot and the weight of the mirrored field.

    The mirrored field is followed only while the robot's free-space field leads into a
    nearby wall whose side its goal is not by: where the field leads away, the walls lie
    behind the robot's way, and where the goal lies by the wall the field leads there for the
    goal's sake; in both cases the free-space field is kept. Each wall's weight is the
    robot's distance ramp (1 within ``full_m`` of its line, 0 beyond ``range_m``) times one
    minus the goal's (which runs from ``range_m`` to ``2 range_m``: a goal within ``range_m``
    of the line is by the wall), times ``clip(cos θ / INTO_FULL_COSINE, 0, 1)``, θ being the
    angle between the field and the direction into the wall; the robot's weight is the
    largest of its two walls'.

    Args:
        positions: (n, 2) robot centres, metres.
        goals: (n, 2) the robots' goals, metres.
        radii: (n,) the robots' enclosing radii (the bodies' inflation), metres.
        arena: (x_min, y_min, x_max, y_max) wall faces, metres.
        full_m: within this distance of a line the wall counts fully, metres.
        range_m: beyond this distance from a line the wall does not count, metres.
        velocities: (n, 2) the free-space fields at the robots, world frame; None: the
            direction factor is left out.

    Returns:
        The lines, sides and weights.
    """
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    goals = np.asarray(goals, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    n = len(positions)
    lines = np.full((n, 2), np.nan)
    inside = np.zeros((n, 2))
    wall_weights = np.zeros((n, 2))
    if velocities is not None:
        velocity = np.asarray(velocities, dtype=float).reshape(-1, 2)
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        direction = velocity / np.where(speed > 0.0, speed, 1.0)[:, None]
    for axis in (0, 1):
        low, high = arena[axis], arena[axis + 2]
        nearer_low = positions[:, axis] - low <= high - positions[:, axis]
        sign = np.where(nearer_low, 1.0, -1.0)
        face = np.where(nearer_low, low, high)
        robot_gap = sign * (positions[:, axis] - face)
        goal_gap = sign * (goals[:, axis] - face)
        offset = np.minimum(radii, np.minimum(robot_gap, goal_gap) - INSIDE_MARGIN_M)
        ok = offset > 0.0
        lines[ok, axis] = face[ok] + sign[ok] * offset[ok]
        inside[ok, axis] = sign[ok]
        weight = _ramp(robot_gap - offset, full_m, range_m)
        weight *= 1.0 - _ramp(goal_gap - offset, range_m, 2.0 * range_m)
        if velocities is not None:
            weight *= np.clip(-sign * direction[:, axis] / INTO_FULL_COSINE, 0.0, 1.0)
        wall_weights[:, axis] = np.where(ok, weight, 0.0)
    primary = np.argmax(wall_weights, axis=1)
    other = 1 - primary
    rows = np.arange(n)
    to_other = inside[rows, other] * (positions[rows, other] - lines[rows, other])
    corner = np.where(np.isfinite(to_other), _ramp(to_other, CORNER_FULL_M, CORNER_RANGE_M), 0.0)
    return WallMirrors(lines, inside, wall_weights.max(axis=1), primary, corner)


def _ramp(distance: np.ndarray, full_m: float, range_m: float) -> np.ndarray:
    """1 up to ``full_m``, falling linearly to 0 at ``range_m`` (a step there if equal)."""
    if range_m > full_m:
        return np.clip((range_m - distance) / (range_m - full_m), 0.0, 1.0)
    return (distance <= range_m).astype(float)


def clip_panels(
    panels: PanelArrays, axes: tuple[int, ...], lines: np.ndarray, inside: np.ndarray
) -> PanelArrays:
    """The parts of ``panels`` on the arena side of every mirror line of ``axes``.

    Args:
        panels: the field's panels.
        axes: the mirrored axes (0: x, 1: y).
        lines: (2,) line coordinate per axis, metres.
        inside: (2,) +1 or -1 per axis (see :class:`WallMirrors`).

    Returns:
        The cut panels (cut pieces shorter than :data:`MIN_PIECE_M` dropped), on the same
        bodies.
    """
    starts, ends = panels.starts.copy(), panels.ends.copy()
    keep = np.ones(panels.count, dtype=bool)
    was_cut = np.zeros(panels.count, dtype=bool)
    for axis in axes:
        side_a = inside[axis] * (starts[:, axis] - lines[axis])
        side_b = inside[axis] * (ends[:, axis] - lines[axis])
        keep &= (side_a > 0.0) | (side_b > 0.0)
        cut = (side_a > 0.0) != (side_b > 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(cut, side_a / (side_a - side_b), 0.0)
        point = starts + t[:, None] * (ends - starts)
        point[:, axis] = lines[axis]
        starts = np.where((cut & (side_a <= 0.0))[:, None], point, starts)
        ends = np.where((cut & (side_b <= 0.0))[:, None], point, ends)
        was_cut |= cut
    length = np.hypot(*(ends - starts).T)
    keep &= (length > 0.0) & ~(was_cut & (length < MIN_PIECE_M))
    if not np.any(keep):
        return empty_panels()
    return panel_arrays(starts[keep], ends[keep], panels.body_index[keep])


def _reflect(points: np.ndarray, axes: tuple[int, ...], lines: np.ndarray) -> np.ndarray:
    out = np.array(points, dtype=float)
    for axis in axes:
        out[..., axis] = 2.0 * lines[axis] - out[..., axis]
    return out


def _free_velocity(
    points: np.ndarray, stream: np.ndarray, goals: np.ndarray, goal_strength: float
) -> np.ndarray:
    """(N, 2) uniform ``stream`` plus sinks of ``goal_strength`` at ``goals`` (c, 2), m/s."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    out = np.repeat(stream[None, :], len(points), axis=0)
    for goal in goals:
        out += free_velocity(points, goal, 0.0, 0.0, goal_strength)  # the sink alone
    return out


@dataclass(frozen=True)
class MirroredField:
    """A robot's field on the half- or quarter-plane of its mirror lines (world frame)."""

    panels: PanelArrays
    """The real panels (cut at the lines)."""
    copies: tuple[tuple[np.ndarray, np.ndarray], ...]
    """``(starts, ends)`` of the real panels and of each reflection of them, metres."""
    goals: np.ndarray
    """(c, 2) the goal and its reflections, metres."""
    stream: np.ndarray
    """(2,) the uniform stream, m/s (its components across the lines removed)."""
    goal_strength: float
    """g, m²/s."""
    strengths: np.ndarray
    """(m,) source strength per unit length of each real panel (and of its images), m/s."""
    a_max: float
    """a_max of the system, 1/s (paper Eq. 15)."""
    a: float
    """a = ratio · a_max, 1/s."""
    total_source_strength: float
    """Ω of the real panels, m²/s (each copy carries the same)."""
    condition: float
    """1-norm condition number of the mirrored system's matrix."""
    converged: bool
    """Solved, well conditioned, ``a_max > 0`` and ``0 < -Ω < g``."""

    def free_velocity(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) the stream plus the goal's and its images' sinks at points (N, 2), m/s."""
        return _free_velocity(points, self.stream, self.goals, self.goal_strength)

    def velocity(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) field velocity ``u = -∇φ`` at points (N, 2) on the arena side, m/s."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        out = self.free_velocity(points)
        for starts, ends in self.copies:
            if len(starts):
                influence = unit_velocity_influence(points, starts, ends)
                out += np.einsum("nmi,m->ni", influence, self.strengths)
        return out


def mirrored_field(
    panels: PanelArrays,
    goal: np.ndarray,
    alpha: float,
    uniform_speed: float,
    goal_strength: float,
    ratio: float,
    axes: tuple[int, ...],
    lines: np.ndarray,
    inside: np.ndarray,
    condition_limit: float = ILL_CONDITIONED,
) -> MirroredField:
    """A field solved with the mirror lines of ``axes`` as walls.

    Args:
        panels: the field's panels (any part beyond a line is cut off).
        goal: (2,) the goal, on the arena side of the lines, metres.
        alpha: direction of the uniform stream, radians (world frame).
        uniform_speed: U, m/s.
        goal_strength: g, m²/s.
        ratio: a / a_max.
        axes: the mirrored axes, one or two of 0 (x) and 1 (y).
        lines: (2,) line coordinate per axis, metres.
        inside: (2,) +1 or -1 per axis (see :class:`WallMirrors`).
        condition_limit: condition number above which the field does not count as converged.
    """
    real = clip_panels(panels, axes, lines, inside)
    reflections = [s for k in range(1, len(axes) + 1) for s in itertools.combinations(axes, k)]
    copies = [(real.starts, real.ends)]
    for subset in reflections:
        starts, ends = _reflect(real.starts, subset, lines), _reflect(real.ends, subset, lines)
        # An odd number of reflections reverses a body's winding; swapping the ends keeps
        # each image counter-clockwise (a source panel's field does not depend on it).
        copies.append((ends, starts) if len(subset) % 2 else (starts, ends))
    goals = np.array([goal] + [_reflect(goal, s, lines) for s in reflections], dtype=float)
    stream = uniform_speed * np.array([np.cos(alpha), np.sin(alpha)])
    stream[list(axes)] = 0.0
    field = dict(
        panels=real,
        copies=tuple(copies),
        goals=goals,
        stream=stream,
        goal_strength=float(goal_strength),
    )
    if real.count == 0:
        return MirroredField(
            **field, strengths=np.zeros(0), a_max=np.inf, a=0.0, total_source_strength=0.0,
            condition=1.0, converged=True,
        )  # fmt: skip
    matrix = influence_matrix(real)
    for starts, ends in copies[1:]:
        matrix += cross_influence_matrix(real, panel_arrays(starts, ends))
    free = _free_velocity(real.midpoints, stream, goals, goal_strength)
    normal_free = np.einsum("ij,ij->i", free, real.normals)
    solution = solve_strengths(
        matrix, normal_free, real.lengths, goal_strength, ratio, condition_limit
    )
    converged = solution.status == "ok" and field_converges(
        solution.a_max, solution.total_source_strength, goal_strength, real.count
    )
    return MirroredField(
        **field,
        strengths=solution.strengths,
        a_max=solution.a_max,
        a=solution.a,
        total_source_strength=solution.total_source_strength,
        condition=solution.condition_number,
        converged=bool(converged),
    )


def probe_point(
    position: np.ndarray,
    axes: tuple[int, ...],
    lines: np.ndarray,
    inside: np.ndarray,
    depth_m: float = PROBE_DEPTH_M,
) -> np.ndarray:
    """(2,) ``position`` moved to at least ``depth_m`` inside each mirror line of ``axes``.

    A mirror line is a streamline, and a robot pressed against it (where the wall limit keeps
    it) rides it: into the stagnation point where the flows along a wall, or along the two
    walls of a corner, meet and turn away from the wall. Read a little inside, the field
    shows the turn, and the robot leaves the wall there instead of stepping to and fro across
    the stagnation point.
    """
    point = np.array(position, dtype=float)
    for axis in axes:
        point[axis] = lines[axis] + inside[axis] * max(
            inside[axis] * (point[axis] - lines[axis]), depth_m
        )
    return point


def blended_velocity(
    base: np.ndarray,
    fields: list[tuple[MirroredField, np.ndarray, float]],
    weight: float,
) -> tuple[np.ndarray, float]:
    """A robot's velocity blended between its free-space field and its mirrored fields.

    The mirrored fields give the direction only: their unit directions are blended by their
    shares, and the result enters at the speed ``|base|``. The ``u_max`` normalisation
    compares field speeds across robots, and a mirror changes them where it matters least for
    the way: the image of a goal near a wall doubles the sink's pull there, and between a wall
    and the goal the flow of a half-plane is slow (the wall under the goal is a stagnation
    point), which would hold a robot that only has to drive away from the wall.

    Args:
        base: (2,) the free-space field's velocity at the robot, m/s.
        fields: ``(field, point, share)`` of each mirrored field: where it is read (see
            :func:`probe_point`, metres) and its share of the direction (shares sum to 1).
        weight: the mirrored fields' weight against ``base`` (see :class:`WallMirrors`).

    Returns:
        ``(velocity (2,) m/s, weight used)``: ``base`` and 0 when a mirrored field with a
        share does not converge or vanishes at its point.
    """
    base = np.array(base, dtype=float)
    if weight <= 0.0:
        return base, 0.0
    direction = np.zeros(2)
    for field, point, share in fields:
        if share <= 0.0:
            continue
        if not field.converged:
            return base, 0.0
        mirrored = field.velocity(np.asarray(point, dtype=float)[None])[0]
        speed = float(np.hypot(*mirrored))
        if not (speed > 0.0 and np.isfinite(speed)):
            return base, 0.0
        direction += share * mirrored / speed
    length = float(np.hypot(*direction))
    if length == 0.0:
        return base, 0.0
    return (1.0 - weight) * base + weight * (np.hypot(*base) / length) * direction, weight

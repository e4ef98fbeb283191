"""The shared description of every robot's field, and checks on solved batches.

A :class:`FieldProblem` describes all robots' fields on one set of bodies and union-boundary
pieces; :class:`RobotPanelSets` splits those into panels shared by all fields and per-robot
changes; a :class:`FieldBatch` holds the solved fields. World frame, metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from panelnav.planners.geometry import (
    BoundaryPieces,
    PanelArrays,
    boundary_pieces,
    concatenate_panels,
    containing_bodies,
    normalise_polygons,
    panel_arrays,
    split_segments,
    whole_edge_pieces,
)
from panelnav.planners.panel import (
    TWO_PI,
    check_field_parameters,
)

# ---------------------------------------------------------------------------------------------
# The shared description of every robot's field
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FieldProblem:
    """Every solved robot's field, described on one set of bodies and edge pieces.

    ``B`` bodies (obstacles first, then robots), ``n_p`` robots whose fields are solved. Robot
    ``k``'s field has the panels of every body except its own: the pieces of the union of all
    bodies, minus its own pieces, plus the pieces that only its own body covered.
    """

    bodies: tuple[np.ndarray, ...]
    """B CCW polygons (inflated), metres."""
    body_robot: np.ndarray
    """(B,) snapshot index of the robot each body represents, -1 for obstacles."""
    pieces: BoundaryPieces
    """Edge pieces of all bodies and who covers them (no covering without union panels)."""
    robot_body: np.ndarray
    """(n_p,) body of each solved robot, -1 if it has none."""
    positions: np.ndarray
    """(n_p, 2) robot positions, metres."""
    goals: np.ndarray
    """(n_p, 2) goal positions, metres."""
    uniform_speed: float
    """U, m/s."""
    goal_strength: float
    """g, m²/s."""
    ratio: float
    """a / a_max."""
    max_panel_length: float | None = None
    """Longest panel, metres; None keeps pieces whole."""

    @property
    def n_fields(self) -> int:
        """Number of solved robots n_p."""
        return len(self.robot_body)

    @property
    def alphas(self) -> np.ndarray:
        """(n_p,) uniform-flow directions from position to goal, radians (0 at the goal)."""
        heading = self.goals - self.positions
        return np.arctan2(heading[:, 1], heading[:, 0])

    def free_velocity(self, points: np.ndarray) -> np.ndarray:
        """Uniform flow plus goal sink of each field at its points, world frame, m/s.

        Args:
            points: (n_p, ..., 2) points of each field, metres.

        Returns:
            (n_p, ..., 2) velocities.
        """
        return _free_velocity_batch(
            points, self.goals, self.alphas, self.uniform_speed, self.goal_strength
        )


def field_problem(
    bodies: list[np.ndarray],
    body_robot: np.ndarray,
    robot_body: np.ndarray,
    positions: np.ndarray,
    goals: np.ndarray,
    uniform_speed: float = 1.0,
    goal_strength: float = 30.0,
    ratio: float = 0.99,
    union: bool = True,
    max_panel_length: float | None = None,
    *,
    assume_normalised: bool = False,
) -> FieldProblem:
    """Assemble a :class:`FieldProblem` from bodies and robots.

    Args:
        bodies: B polygons, (k, 2) each, either orientation, metres (already inflated).
        body_robot: (B,) robot index of each body, -1 for obstacles.
        robot_body: (n_p,) body of each solved robot, -1 if none.
        positions: (n_p, 2) robot positions, metres.
        goals: (n_p, 2) goals, metres.
        uniform_speed: U, m/s.
        goal_strength: g, m²/s.
        ratio: a / a_max.
        union: clip pieces against the other bodies (union boundary); False keeps every edge.
        max_panel_length: longest panel, metres.
        assume_normalised: the bodies are already valid and counter-clockwise.
    """
    check_field_parameters(uniform_speed, goal_strength, ratio)
    polys = list(bodies) if assume_normalised else normalise_polygons(bodies, "bodies")
    if union:
        pieces = boundary_pieces(polys, assume_normalised=True)
    else:
        pieces = whole_edge_pieces(polys, assume_normalised=True)
    return FieldProblem(
        bodies=tuple(polys),
        body_robot=np.asarray(body_robot, dtype=int).reshape(-1),
        pieces=pieces,
        robot_body=np.asarray(robot_body, dtype=int).reshape(-1),
        positions=np.asarray(positions, dtype=float).reshape(-1, 2),
        goals=np.asarray(goals, dtype=float).reshape(-1, 2),
        uniform_speed=float(uniform_speed),
        goal_strength=float(goal_strength),
        ratio=float(ratio),
        max_panel_length=max_panel_length,
    )


def problem_on_bodies(
    problem: FieldProblem,
    keep: np.ndarray,
    robot_body: np.ndarray,
    positions: np.ndarray,
    goals: np.ndarray,
) -> FieldProblem:
    """``problem``'s bodies ``keep`` alone, for other fields, without rebuilding the pieces.

    The left-out bodies' pieces and coverings go; the cuts they made in the kept bodies' edges
    stay (:meth:`BoundaryPieces.of_bodies`), so the boundary is that of the kept bodies' union,
    partitioned a little more finely than :func:`field_problem` would.

    Args:
        problem: the problem on all bodies.
        keep: (K,) sorted indices of the bodies kept.
        robot_body: (n,) body of each field's robot, as an index into ``keep``, -1 for none.
        positions: (n, 2) robot positions, metres.
        goals: (n, 2) goals, metres.
    """
    keep = np.asarray(keep, dtype=int).reshape(-1)
    edge_counts = np.array([len(b) for b in problem.bodies], dtype=int)
    return FieldProblem(
        bodies=tuple(problem.bodies[b] for b in keep),
        body_robot=problem.body_robot[keep],
        pieces=problem.pieces.of_bodies(keep, edge_counts),
        robot_body=np.asarray(robot_body, dtype=int).reshape(-1),
        positions=np.asarray(positions, dtype=float).reshape(-1, 2),
        goals=np.asarray(goals, dtype=float).reshape(-1, 2),
        uniform_speed=problem.uniform_speed,
        goal_strength=problem.goal_strength,
        ratio=problem.ratio,
        max_panel_length=problem.max_panel_length,
    )


@dataclass(frozen=True)
class RobotPanelSets:
    """The panels of every robot's field as one shared set plus per-robot changes."""

    base: PanelArrays
    """m panels on the boundary of the union of all bodies."""
    base_owner: np.ndarray
    """(m,) solved robot whose own body a base panel lies on, -1 for none."""
    exposed: PanelArrays
    """e panels covered only by one solved robot's body: present in that robot's field only."""
    exposed_owner: np.ndarray
    """(e,) solved robot whose field contains each exposed panel."""

    def panels_of(self, k: int) -> PanelArrays:
        """Robot ``k``'s panels: base panels not on its body, then its exposed panels."""
        return concatenate_panels(
            [self.base.subset(self.base_owner != k), self.exposed.subset(self.exposed_owner == k)]
        )


def robot_panel_sets(problem: FieldProblem) -> RobotPanelSets:
    """Split the pieces of ``problem`` into the shared base panels and per-robot exposures.

    An exposed piece is kept as its own panel(s) rather than merged with the neighbouring base
    panel of the same edge, so robot ``k``'s boundary is exactly the union of the other bodies
    but an edge may be cut at more points than a union built without robot ``k`` would cut it.
    """
    pieces = problem.pieces
    robot_of_body = np.full(len(problem.bodies), -1)
    has_body = problem.robot_body >= 0
    robot_of_body[problem.robot_body[has_body]] = np.flatnonzero(has_body)
    base_pieces = pieces.cover_count == 0
    base = pieces.panels(base_pieces, problem.max_panel_length)
    base_owner = robot_of_body[base.body_index]
    sole = pieces.sole_cover
    exposed_pieces = np.flatnonzero((sole >= 0) & (robot_of_body[np.maximum(sole, 0)] >= 0))
    starts, ends, parent = split_segments(
        pieces.starts[exposed_pieces], pieces.ends[exposed_pieces], problem.max_panel_length
    )
    exposed = panel_arrays(starts, ends, pieces.body_index[exposed_pieces][parent])
    exposed_owner = robot_of_body[sole[exposed_pieces][parent]]
    return RobotPanelSets(base, base_owner, exposed, exposed_owner)


@dataclass(frozen=True)
class FieldBatch:
    """The solved fields of n_p robots, each evaluated at its robot's position."""

    velocity: np.ndarray
    """(n_p, 2) field velocity u at each robot, m/s."""
    a_max: np.ndarray
    """(n_p,) a_max, 1/s."""
    a: np.ndarray
    """(n_p,) a = ratio * a_max, 1/s."""
    total_source_strength: np.ndarray
    """(n_p,) Ω, m²/s."""
    condition: np.ndarray
    """(n_p,) 1-norm condition number estimate of each robot's J (NaN if not estimated)."""
    n_panels: np.ndarray
    """(n_p,) number of panels in each robot's field."""

    def converged(self, goal_strength: float) -> np.ndarray:
        """(n_p,) bool: ``a_max > 0`` and ``0 < -Ω < g`` (True without panels)."""
        ok = (self.a_max > 0) & (-self.total_source_strength > 0)
        ok &= -self.total_source_strength < goal_strength
        return ok | (self.n_panels == 0)


def _free_velocity_batch(
    points: np.ndarray, goals: np.ndarray, alphas: np.ndarray, uniform: float, strength: float
) -> np.ndarray:
    """Uniform flow plus sink of robot k at points (n_p, ..., 2); goals/alphas per robot."""
    extra = points.ndim - 2
    shape = (len(goals),) + (1,) * extra
    rel = points - goals.reshape((*shape, 2))
    dist_sq = np.einsum("...i,...i->...", rel, rel)
    with np.errstate(divide="ignore", invalid="ignore"):
        sink = -(strength / TWO_PI) * rel / dist_sq[..., None]
    direction = np.stack([np.cos(alphas), np.sin(alphas)], axis=-1).reshape((*shape, 2))
    return uniform * direction + sink


def _no_panel_batch(problem: FieldProblem) -> FieldBatch:
    n = problem.n_fields
    velocity = problem.free_velocity(problem.positions)
    return FieldBatch(
        velocity, np.full(n, np.inf), np.zeros(n), np.zeros(n), np.ones(n), np.zeros(n, int)
    )


def field_coverage(problem: FieldProblem) -> tuple[np.ndarray, np.ndarray]:
    """(n_p,) bools per solved field: the robot lies inside another body (its field is
    meaningless there); the goal lies inside another body (``a_max`` need not show it)."""
    n = problem.n_fields
    pairs = containing_bodies(np.concatenate([problem.positions, problem.goals]), problem.bodies)
    field = pairs[:, 0] % n if n else pairs[:, 0]
    other = pairs[pairs[:, 1] != problem.robot_body[field]]
    flags = np.zeros(2 * n, dtype=bool)
    flags[other[:, 0]] = True
    return flags[:n], flags[n:]


def batch_velocity_direction_error_deg(reference: FieldBatch, other: FieldBatch) -> np.ndarray:
    """(n_p,) angle between the field velocities of two batches, degrees."""
    a, b = reference.velocity, other.velocity
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = np.einsum("ij,ij->i", a, b)
    return np.degrees(np.abs(np.arctan2(cross, dot)))

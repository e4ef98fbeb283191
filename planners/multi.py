"""The multi-robot panel-method coordinator (paper §3-4) and its batched field solvers.

Each robot gets its own field: all obstacle panels, the other robots as rectangles, its own
goal sink and flow direction. The fields are solved together with one factorisation of the
matrix of all panels and a block removal per robot (spec §4), then coordinated: symmetry step,
``u_max`` normalisation, stagnation escape, and the robust fixes of spec §3. World frame,
metres, seconds, radians.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.linalg
import scipy.spatial

from panelnav.planners.base import PlanResult
from panelnav.planners.geometry import (
    BoundaryPieces,
    PanelArrays,
    boundary_pieces,
    check_non_negative,
    check_positive,
    concatenate_panels,
    containing_bodies,
    empty_panels,
    grow_close_bodies,
    inflate_polygons,
    nearest_points_on_panels,
    normalise_polygons,
    panel_arrays,
    polygon_pair_distances,
    polygon_panels,
    split_segments,
    whole_edge_pieces,
)
from panelnav.planners.panel import (
    ILL_CONDITIONED,
    TWO_PI,
    budget_terms,
    check_field_parameters,
    cross_influence_matrix,
    influence_matrices,
    influence_matrix,
    paired_velocity_influence,
    solve_strengths,
    unit_velocity_influence,
)

Mode = Literal["paper", "robust"]
Inflation = Literal["circumradius", "half_largest_dimension"]
RobotObstacle = Literal["inflated", "doubled"]
Solver = Literal["block", "naive", "local"]
ConditionEstimate = Literal["global", "per_robot", "off"]


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------

_MODE_DEFAULTS: dict[str, dict[str, Any]] = {
    "robust": {
        "inflation": "circumradius",
        "robot_obstacle": "inflated",
        "union_panels": True,
        "merge_gap_m": 0.03,
        "arrival_radius_m": 0.01,
        "arrived_as_obstacles": True,
        "arrived_leave_u_max": True,
        "hold_on_nonpositive_a_max": True,
        "symmetry_rel_tol": 0.03,
        "low_speed_hold_fraction": 0.25,
        "escape_from_inside": True,
        "goal_proxy_margin_m": 0.05,
        "yield_angle_deg": 60.0,
        "moving_lookahead_s": 1.0,
    },
    "paper": {
        "inflation": "half_largest_dimension",
        "robot_obstacle": "doubled",
        "union_panels": False,
        "merge_gap_m": 0.0,
        "arrival_radius_m": 0.0,
        "arrived_as_obstacles": True,
        "arrived_leave_u_max": False,
        "hold_on_nonpositive_a_max": False,
        "symmetry_rel_tol": 0.0,
        "low_speed_hold_fraction": 0.0,
        "escape_from_inside": False,
        "goal_proxy_margin_m": 0.0,
        "moving_lookahead_s": 0.0,
    },
}


@dataclass(frozen=True)
class PanelConfig:
    """Settings of :class:`PanelMethodPlanner`, validated at construction.

    Fields left as None take the default of ``mode``: ``"paper"`` is the literal algorithm of
    the paper's §4 (spec §4), ``"robust"`` switches on the fixes of spec §3. Any fix can be
    set explicitly in either mode.
    """

    mode: Mode = "robust"
    """``"paper"`` or ``"robust"``: which defaults the None fields take."""
    uniform_speed: float = 1.0
    """U, speed of the uniform flow, m/s (paper: 1)."""
    goal_strength: float = 30.0
    """g, strength of the goal sink, m²/s (paper: 30)."""
    ratio: float = 0.99
    """a / a_max, in [0, 1) for convergence (paper: 0.99)."""
    inflation: Inflation | None = None
    """Obstacle inflation radius: ``"half_largest_dimension"`` of the largest robot (paper) or
    the largest robot ``"circumradius"`` (robust; covers a rotated robot, spec §3 fix 8)."""
    robot_obstacle: RobotObstacle | None = None
    """Other robots as rectangles ``"doubled"`` in size (paper) or their body ``"inflated"`` by
    the inflation radius (robust; contains the doubled rectangle)."""
    union_panels: bool | None = None
    """Panels on the boundary of the union of all bodies (robust, spec §3 fix 3) instead of on
    every edge (paper)."""
    merge_gap_m: float | None = None
    """Bodies closer than this are grown by it so they overlap, metres (robust 0.03, paper 0:
    off)."""
    max_panel_length_m: float | None = None
    """Split edges into panels no longer than this, metres; None keeps one panel per edge
    (spec §3 fix 7)."""
    arrival_radius_m: float | None = None
    """A robot this close to its goal is snapped onto it and leaves ``u_max``, metres (robust
    0.01, paper 0: off; spec §3 fix 1)."""
    arrived_as_obstacles: bool | None = None
    """Robots the environment marks arrived stay obstacles for the others (both modes; spec §3
    fix 2)."""
    arrived_leave_u_max: bool | None = None
    """Robots marked arrived do not count in ``u_max`` (robust); in paper mode they do, as the
    paper keeps every robot in the group."""
    hold_on_nonpositive_a_max: bool | None = None
    """A robot whose field has ``a_max <= 0``, fails the convergence condition (also: a singular
    system) or whose goal is covered by another body holds still for the cycle (robust; spec §3
    fix 4)."""
    symmetry_rel_tol: float | None = None
    """Relative tolerance on ``|u|`` for the symmetry step (robust 0.03; paper 0: exact
    equality; spec §3 fix 5)."""
    low_speed_hold_fraction: float | None = None
    """A robot planned slower than this fraction of its v_max holds still (robust 0.25, paper 0:
    off; spec §3 fix 6)."""
    escape_from_inside: bool | None = None
    """A robot whose position lies inside another body moves towards the nearest point of its
    field's boundary (robust), where the field is meaningless."""
    goal_proxy_margin_m: float | None = None
    """When every driving robot would hold and some goals are covered by active robots' bodies
    (swaps: each goal is another robot's start), those goals are moved this far outside the
    covering body for the cycle, metres (robust 0.05; paper 0: off). See :func:`goal_proxies`."""
    yield_angle_deg: float | None = None
    """A robot whose field turns by more than this because a passage is blocked for now (by a
    driving robot or a moving obstacle touching a static obstacle) waits instead, degrees
    (robust 60; paper None: off). See ``PanelMethodPlanner._passage_yield``."""
    moving_lookahead_s: float | None = None
    """A moving obstacle is the region it sweeps over this many seconds at its current
    velocity (robust 1.0; paper 0: its current polygon). A robot inside that region escapes
    from it, so a waiting robot steps aside."""
    wall_extension_m: float = 3.0
    """Static obstacles touching an arena wall are continued this far beyond it, metres (see
    :func:`wall_extensions`)."""
    wall_buffer_m: float = 0.03
    """Arena walls are not panels (they would enclose the field); a robot's enclosing disc keeps
    this gap to them, metres (see :func:`wall_limited_velocities`)."""
    wall_taper_m: float = 0.15
    """Within this distance of the buffer the speed towards a wall falls to 0, metres."""
    stagnation_speed_ratio: float = 1e-3
    """``|u| < stagnation_speed_ratio * U`` marks a stagnation point (paper §5)."""
    escape_speed_fraction: float = 0.2
    """Speed of stagnation and inside escapes as a fraction of v_max."""
    solver: Solver = "block"
    """``"block"``: one factorisation and block removal (exact); ``"naive"``: a dense solve per
    robot (exact, slow reference); ``"local"``: nearest robots exactly, far robots as multipoles
    (approximate, for very many robots)."""
    condition_estimate: ConditionEstimate = "global"
    """How the ``condition`` diagnostic is computed by the block solver: ``"global"`` (the
    all-panel matrix, same for every robot), ``"per_robot"`` (Hager estimate of each J_k) or
    ``"off"``."""
    local_neighbours: int = 8
    """Number of nearest robots whose panels the ``"local"`` solver treats exactly."""
    local_goal_neighbours: int = 4
    """Number of robots nearest to each goal that the ``"local"`` solver treats exactly."""
    condition_limit: float = ILL_CONDITIONED
    """Condition number above which a field counts as ill-conditioned (diagnostic only)."""

    def __post_init__(self) -> None:
        if self.mode not in _MODE_DEFAULTS:
            raise ValueError(f"mode must be 'paper' or 'robust', got {self.mode!r}")
        for name, value in _MODE_DEFAULTS[self.mode].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        check_field_parameters(self.uniform_speed, self.goal_strength, self.ratio)
        _check_choice(self.inflation, ("circumradius", "half_largest_dimension"), "inflation")
        _check_choice(self.robot_obstacle, ("inflated", "doubled"), "robot_obstacle")
        _check_choice(self.solver, ("block", "naive", "local"), "solver")
        _check_choice(self.condition_estimate, ("global", "per_robot", "off"), "condition_estimate")
        for name in (
            "union_panels",
            "arrived_as_obstacles",
            "arrived_leave_u_max",
            "hold_on_nonpositive_a_max",
            "escape_from_inside",
        ):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        for name in (
            "merge_gap_m",
            "arrival_radius_m",
            "symmetry_rel_tol",
            "goal_proxy_margin_m",
            "moving_lookahead_s",
        ):
            check_non_negative(getattr(self, name), name)
        for name in ("low_speed_hold_fraction", "escape_speed_fraction"):
            value = check_non_negative(getattr(self, name), name)
            if value > 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        check_non_negative(self.stagnation_speed_ratio, "stagnation_speed_ratio")
        check_non_negative(self.wall_buffer_m, "wall_buffer_m")
        check_positive(self.wall_taper_m, "wall_taper_m")
        check_positive(self.wall_extension_m, "wall_extension_m")
        if self.yield_angle_deg is not None and not 0.0 < self.yield_angle_deg < 180.0:
            raise ValueError(
                f"yield_angle_deg must be in (0, 180) or None, got {self.yield_angle_deg!r}"
            )
        if self.max_panel_length_m is not None:
            check_positive(self.max_panel_length_m, "max_panel_length_m")
        for name in ("local_neighbours", "local_goal_neighbours"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
        check_positive(self.condition_limit, "condition_limit")

    @classmethod
    def paper(cls, **overrides: Any) -> PanelConfig:
        """The literal algorithm of the paper's §4 (for reproduction); fields can be overridden."""
        return cls(mode="paper", **overrides)

    @classmethod
    def robust(cls, **overrides: Any) -> PanelConfig:
        """The default: the paper's algorithm with the fixes of spec §3."""
        return cls(mode="robust", **overrides)

    def replace(self, **changes: Any) -> PanelConfig:
        """A copy with some fields changed (validated again). Fields already resolved from a
        mode keep their values, so use :meth:`paper` or :meth:`robust` to switch mode."""
        return dataclasses.replace(self, **changes)


def _check_choice(value: object, choices: tuple[str, ...], name: str) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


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
    velocity = _free_velocity_batch(
        problem.positions,
        problem.goals,
        problem.alphas,
        problem.uniform_speed,
        problem.goal_strength,
    )
    return FieldBatch(
        velocity, np.full(n, np.inf), np.zeros(n), np.zeros(n), np.ones(n), np.zeros(n, int)
    )


# ---------------------------------------------------------------------------------------------
# Reference: a dense solve per robot
# ---------------------------------------------------------------------------------------------


def solve_fields_naive(problem: FieldProblem) -> FieldBatch:
    """Every robot's field built and solved on its own (dense LU per robot).

    The reference for :func:`solve_fields_block`: same panels, O(n m³) work.
    """
    sets = robot_panel_sets(problem)
    n = problem.n_fields
    velocity = np.zeros((n, 2))
    a_max, a, omega, condition = (np.zeros(n) for _ in range(4))
    n_panels = np.zeros(n, dtype=int)
    alphas = problem.alphas
    for k in range(n):
        panels = sets.panels_of(k)
        goal = problem.goals[k]
        free_at_panels = _free_velocity_batch(
            panels.midpoints[None],
            goal[None],
            alphas[k : k + 1],
            problem.uniform_speed,
            problem.goal_strength,
        )[0]
        normal_free = np.einsum("ij,ij->i", free_at_panels, panels.normals)
        matrix = influence_matrix(panels) if panels.count else np.zeros((0, 0))
        solution = solve_strengths(
            matrix, normal_free, panels.lengths, problem.goal_strength, problem.ratio
        )
        point = problem.positions[k : k + 1]
        u = _free_velocity_batch(
            point, goal[None], alphas[k : k + 1], problem.uniform_speed, problem.goal_strength
        )[0]
        if panels.count:
            influence = unit_velocity_influence(point, panels.starts, panels.ends)[0]
            u = u + influence.T @ solution.strengths
        velocity[k] = u
        a_max[k], a[k] = solution.a_max, solution.a
        omega[k] = solution.total_source_strength
        condition[k] = solution.condition_number
        n_panels[k] = panels.count
    return FieldBatch(velocity, a_max, a, omega, condition, n_panels)


# ---------------------------------------------------------------------------------------------
# Exact and fast: one factorisation, block removal, bordering
# ---------------------------------------------------------------------------------------------


def _padded_groups(owner: np.ndarray, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the items of each group, padded: ``(index (G, w), mask (G, w))``."""
    valid = np.flatnonzero(owner >= 0)
    order = valid[np.argsort(owner[valid], kind="stable")]
    counts = np.bincount(owner[valid], minlength=n_groups)
    width = max(int(counts.max()) if len(counts) else 0, 1)
    rank = np.arange(len(order)) - np.repeat(np.cumsum(counts) - counts, counts)
    index = np.zeros((n_groups, width), dtype=int)
    mask = np.zeros((n_groups, width), dtype=bool)
    index[owner[order], rank] = order
    mask[owner[order], rank] = True
    return index, mask


def _padded_inverse(blocks: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Inverses of (G, w, w) blocks whose rows/columns outside ``mask`` are replaced by identity."""
    pair = mask[:, :, None] & mask[:, None, :]
    eye = np.eye(blocks.shape[-1], dtype=bool)[None]
    filled = np.where(pair, blocks, np.where(eye, 1.0, 0.0))
    return np.linalg.inv(filled)


class _RemovedBlockSolver:
    """Solves ``J_k x = f`` for every robot k, where ``J_k`` is the full matrix ``M`` with robot
    k's own rows and columns removed and its exposed panels bordered on.

    With ``M⁻¹`` partitioned into kept/removed blocks ``[[P, Q], [R, S]]`` the kept block's
    inverse is ``P - Q S⁻¹ R`` (spec §4); exposed panels are added by a Schur complement.
    """

    def __init__(
        self,
        inverse: np.ndarray,
        own_index: np.ndarray,
        own_mask: np.ndarray,
        border_cols: np.ndarray,
        border_rows: np.ndarray,
        border_diag: np.ndarray,
        exposed_index: np.ndarray,
        exposed_mask: np.ndarray,
        exposed_owner: np.ndarray,
    ) -> None:
        self.inverse = inverse
        self.inverse_t = np.ascontiguousarray(inverse.T)
        self.own_index = own_index
        self.own_mask = own_mask
        own_block = inverse[own_index[:, :, None], own_index[:, None, :]]
        self.own_block_inverse = _padded_inverse(own_block, own_mask)
        self.exposed_index = exposed_index
        self.exposed_mask = exposed_mask
        self.has_border = border_cols.shape[1] > 0
        if not self.has_border:
            return
        # Z = A_k^{-1} B_k for every exposed column, then T_k = D_k - C_k Z_k.
        self.border_rows = border_rows
        z = self.kept_inverse(border_cols.T, exposed_owner)  # (e, m)
        self.border_z = z
        rows = border_rows[exposed_index]  # (n, w, m)
        z_k = z[exposed_index]  # (n, w, m)
        diag = border_diag[exposed_index[:, :, None], exposed_index[:, None, :]]
        schur = diag - np.einsum("kim,kjm->kij", rows, z_k)
        self.schur_inverse = _padded_inverse(schur, exposed_mask)
        self.rows_k = np.where(exposed_mask[:, :, None], rows, 0.0)
        self.z_k = np.where(exposed_mask[:, :, None], z_k, 0.0)

    def kept_inverse(self, vectors: np.ndarray, robot: np.ndarray) -> np.ndarray:
        """``A_k⁻¹ x`` for rows x of ``vectors`` (c, m), row j for robot ``robot[j]``.

        Entries of x on robot k's own panels are ignored; the result is zero there.
        """
        index, mask, rows = self._own(robot)
        x = vectors.copy()
        x[rows[mask], index[mask]] = 0.0
        return self._remove_block(x @ self.inverse_t, robot)

    def kept_inverse_shared(self, vector: np.ndarray, robot: np.ndarray) -> np.ndarray:
        """``A_k⁻¹ x`` for one (m,) vector x shared by all ``robot`` (own entries ignored)."""
        index, mask, _ = self._own(robot)
        full = self.inverse @ vector
        own_values = np.where(mask, vector[index], 0.0)
        y = full[None, :] - np.einsum("cr,crm->cm", own_values, self.inverse_t[index])
        return self._remove_block(y, robot)

    def _own(self, robot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        index = self.own_index[robot]
        mask = self.own_mask[robot]
        rows = np.broadcast_to(np.arange(len(robot))[:, None], index.shape)
        return index, mask, rows

    def _remove_block(self, y: np.ndarray, robot: np.ndarray) -> np.ndarray:
        """From ``y = M⁻¹ x̃`` to ``(P - Q S⁻¹ R) x`` (spec §4), zero on the own panels."""
        index, mask, rows = self._own(robot)
        removed = np.where(mask, y[rows, index], 0.0)
        coefficient = np.einsum("crs,cs->cr", self.own_block_inverse[robot], removed)
        y -= np.einsum("cr,crm->cm", coefficient, self.inverse_t[index])
        y[rows[mask], index[mask]] = 0.0
        return y

    def border(
        self, x0: np.ndarray, exposed_rhs: np.ndarray, robot: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Add the exposed panels to kept-block solutions ``x0 = A_k⁻¹ f`` (rows per robot).

        Args:
            x0: (c, m) kept-block solutions.
            exposed_rhs: (c, w) right-hand sides on the robot's exposed panels (padded).
            robot: (c,) robot of each row.

        Returns:
            ``(x, y)``: (c, m) base-panel part (zero on own panels) and (c, w) exposed part.
        """
        if not self.has_border:
            return x0, np.zeros_like(exposed_rhs)
        mask = self.exposed_mask[robot]
        residual = np.where(mask, exposed_rhs, 0.0)
        residual = residual - np.einsum("kim,km->ki", self.rows_k[robot], x0)
        y = np.einsum("kij,kj->ki", self.schur_inverse[robot], residual)
        x = x0 - np.einsum("kim,ki->km", self.z_k[robot], y)
        return x, y

    def solve(
        self, base_rhs: np.ndarray, exposed_rhs: np.ndarray, robot: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Solve bordered systems, one right-hand side per row.

        Args:
            base_rhs: (c, m) right-hand side on the base panels (own entries ignored).
            exposed_rhs: (c, w) right-hand side on the robot's exposed panels (padded).
            robot: (c,) robot of each row; default row k is robot k.

        Returns:
            ``(x, y)``: (c, m) solution on base panels (zero on own panels) and (c, w) on the
            exposed panels (zero on padding).
        """
        robot = np.arange(len(base_rhs)) if robot is None else robot
        return self.border(self.kept_inverse(base_rhs, robot), exposed_rhs, robot)


def solve_fields_block(
    problem: FieldProblem, condition_estimate: ConditionEstimate = "global"
) -> FieldBatch:
    """Every robot's field from one inverse of the all-panel matrix (spec §4), exact.

    Robot k's system is the all-panel matrix with its own rows and columns removed (block
    removal, O(m²) per robot after one O(m³) inverse) and its exposed panels bordered on (a
    small Schur complement). Agrees with :func:`solve_fields_naive` to rounding, as long as the
    all-panel matrix is well conditioned (it degrades at exact contact; see spec §3 fix 3).

    Args:
        problem: the fields to solve.
        condition_estimate: ``"global"``: the exact 1-norm condition number of the all-panel
            matrix, reported for every robot (cheap; it bounds the accuracy of this solver and
            flags any near-singular robot system); ``"per_robot"``: Hager's estimate of each
            robot's own ``J_k`` (three more batched solves); ``"off"``: NaN.
    """
    sets = robot_panel_sets(problem)
    base, exposed = sets.base, sets.exposed
    n, m, e = problem.n_fields, base.count, exposed.count
    if n == 0:
        empty = np.zeros(0)
        return FieldBatch(np.zeros((0, 2)), empty, empty, empty, empty, np.zeros(0, int))
    if m + e == 0:
        return _no_panel_batch(problem)
    uniform, strength, ratio = problem.uniform_speed, problem.goal_strength, problem.ratio
    alphas = problem.alphas
    matrix = influence_matrix(base)
    inverse = _inverse(matrix)
    if inverse is None:
        return _nan_batch(sets, n)
    own_index, own_mask = _padded_groups(sets.base_owner, n)
    exposed_index, exposed_mask = _padded_groups(sets.exposed_owner, n)
    if e:
        border_cols = cross_influence_matrix(base, exposed)  # (m, e)
        border_rows = cross_influence_matrix(exposed, base)  # (e, m)
        border_diag = influence_matrix(exposed)  # (e, e)
    else:
        border_cols, border_rows, border_diag = np.zeros((m, 0)), np.zeros((0, m)), np.zeros((0, 0))
    solver = _RemovedBlockSolver(
        inverse,
        own_index,
        own_mask,
        border_cols,
        border_rows,
        border_diag,
        exposed_index,
        exposed_mask,
        sets.exposed_owner,
    )
    # Right-hand sides: W per robot on base and exposed panels, and L.
    free_base = _free_velocity_batch(
        np.broadcast_to(base.midpoints, (n, m, 2)), problem.goals, alphas, uniform, strength
    )
    w_base = np.einsum("kmi,mi->km", free_base, base.normals)
    exposed_k = exposed.subset(exposed_index.ravel()) if e else _dummy_panels(n)
    free_exposed = _free_velocity_batch(
        exposed_k.midpoints.reshape(n, -1, 2), problem.goals, alphas, uniform, strength
    )
    w_exposed = np.einsum("kwi,kwi->kw", free_exposed, exposed_k.normals.reshape(n, -1, 2))
    w_exposed = np.where(exposed_mask, w_exposed, 0.0)
    l_exposed = np.where(exposed_mask, exposed_k.lengths.reshape(n, -1), 0.0)
    robots = np.arange(n)
    x_w, y_w = solver.solve(w_base, w_exposed)
    x_l, y_l = solver.border(solver.kept_inverse_shared(base.lengths, robots), l_exposed, robots)
    lkw = np.einsum("km,m->k", x_w, base.lengths) + np.einsum("kw,kw->k", y_w, l_exposed)
    lkl = np.einsum("km,m->k", x_l, base.lengths) + np.einsum("kw,kw->k", y_l, l_exposed)
    n_panels = m - own_mask.sum(axis=1) + exposed_mask.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        a_max, a = budget_terms(lkw, lkl, strength, ratio)
    a_max = np.where(n_panels > 0, a_max, np.inf)
    a = np.where(n_panels > 0, a, 0.0)
    strength_base = x_w - a[:, None] * x_l
    strength_exposed = y_w - a[:, None] * y_l
    omega = np.einsum("km,m->k", strength_base, base.lengths) + np.einsum(
        "kw,kw->k", strength_exposed, l_exposed
    )
    # Velocity at each robot.
    points = problem.positions
    velocity = _free_velocity_batch(points, problem.goals, alphas, uniform, strength)
    influence = unit_velocity_influence(points, base.starts, base.ends)  # (n, m, 2)
    velocity = velocity + np.einsum("kmi,km->ki", influence, strength_base)
    if e:
        exposed_influence = paired_velocity_influence(
            points[:, None, :],
            exposed_k.starts.reshape(n, -1, 2),
            exposed_k.ends.reshape(n, -1, 2),
        )
        exposed_influence = np.where(exposed_mask[..., None], exposed_influence, 0.0)
        velocity = velocity + np.einsum("kwi,kw->ki", exposed_influence, strength_exposed)
    if condition_estimate == "per_robot":
        condition = _condition_estimates(
            matrix, solver, border_cols, border_rows, border_diag, sets, own_mask, n_panels
        )
    elif condition_estimate == "global":
        norm = np.abs(matrix).sum(axis=0).max() * np.abs(inverse).sum(axis=0).max()
        condition = np.full(n, float(norm))
    else:
        condition = np.full(n, np.nan)
    return FieldBatch(velocity, a_max, a, omega, condition, n_panels)


def _inverse(matrix: np.ndarray) -> np.ndarray | None:
    """Explicit inverse by LU (LAPACK getrf + getri), or None if the matrix is singular."""
    if not np.all(np.isfinite(matrix)):
        return None
    lu, piv, info = scipy.linalg.lapack.dgetrf(matrix)
    if info != 0:
        return None
    inverse, info = scipy.linalg.lapack.dgetri(lu, piv)
    return inverse if info == 0 else None


def _dummy_panels(count: int) -> PanelArrays:
    """``count`` unit panels far away, used only as masked padding."""
    starts = np.zeros((count, 2))
    return panel_arrays(starts, starts + np.array([1.0, 0.0]), np.zeros(count, dtype=int))


def _nan_batch(sets: RobotPanelSets, n: int) -> FieldBatch:
    """NaN results (with the right panel counts) for an all-panel matrix that cannot be inverted."""
    nan = np.full(n, np.nan)
    n_panels = np.array(
        [
            np.count_nonzero(sets.base_owner != k) + np.count_nonzero(sets.exposed_owner == k)
            for k in range(n)
        ]
    )
    return FieldBatch(np.full((n, 2), np.nan), nan, nan, nan, np.full(n, np.inf), n_panels)


def _condition_estimates(
    matrix: np.ndarray,
    solver: _RemovedBlockSolver,
    border_cols: np.ndarray,
    border_rows: np.ndarray,
    border_diag: np.ndarray,
    sets: RobotPanelSets,
    own_mask: np.ndarray,
    n_panels: np.ndarray,
) -> np.ndarray:
    """``||J_k||_1 · est(||J_k⁻¹||_1)`` per robot, with one step of Hager's estimator."""
    n, m = own_mask.shape[0], matrix.shape[0]
    own_index, exposed_index, exposed_mask = (
        solver.own_index,
        solver.exposed_index,
        solver.exposed_mask,
    )
    keep_base = np.ones((n, m), dtype=bool)
    rows = np.broadcast_to(np.arange(n)[:, None], own_index.shape)
    keep_base[rows[own_mask], own_index[own_mask]] = False
    # ||J_k||_1: largest column sum of |J_k| over its rows.
    absolute = np.abs(matrix)
    column_sums = absolute.sum(axis=0)[None, :] - np.einsum(
        "kr,krm->km", own_mask.astype(float), absolute[own_index]
    )
    if solver.has_border:
        abs_rows = np.abs(border_rows)[exposed_index] * exposed_mask[:, :, None]
        column_sums = column_sums + abs_rows.sum(axis=1)
        abs_cols = np.abs(border_cols).T[exposed_index]  # (n, w, m)
        exposed_sums = np.einsum("kwm,km->kw", abs_cols, keep_base.astype(float))
        diag = np.abs(border_diag)[exposed_index[:, :, None], exposed_index[:, None, :]]
        diag = diag * (exposed_mask[:, :, None] & exposed_mask[:, None, :])
        exposed_sums = np.where(exposed_mask, exposed_sums + diag.sum(axis=1), 0.0)
        norm = np.maximum(np.where(keep_base, column_sums, 0.0).max(axis=1), exposed_sums.max(1))
    else:
        norm = np.where(keep_base, column_sums, 0.0).max(axis=1)
    # Hager: x = 1/m_k, y = K x, xi = sign(y), z = K^T xi, then K e_j for j = argmax |z|.
    size = np.maximum(n_panels, 1).astype(float)[:, None]
    x_base = keep_base / size
    x_exp = exposed_mask / size
    y_base, y_exp = solver.solve(x_base, x_exp)
    estimate = np.abs(y_base).sum(axis=1) + np.abs(y_exp).sum(axis=1)
    transposed = _RemovedBlockSolver(
        solver.inverse_t,
        own_index,
        own_mask,
        border_rows.T,
        border_cols.T,
        border_diag.T,
        exposed_index,
        exposed_mask,
        sets.exposed_owner,
    )
    sign_base = np.where(keep_base, np.where(y_base >= 0, 1.0, -1.0), 0.0)
    sign_exp = np.where(exposed_mask, np.where(y_exp >= 0, 1.0, -1.0), 0.0)
    z_base, z_exp = transposed.solve(sign_base, sign_exp)
    z_all = np.concatenate([np.where(keep_base, np.abs(z_base), -1.0), np.abs(z_exp)], axis=1)
    z_all = np.where(np.concatenate([keep_base, exposed_mask], axis=1), z_all, -1.0)
    best = np.argmax(z_all, axis=1)
    unit = np.zeros_like(z_all)
    unit[np.arange(n), best] = 1.0
    y2_base, y2_exp = solver.solve(unit[:, :m], unit[:, m:])
    estimate = np.maximum(estimate, np.abs(y2_base).sum(axis=1) + np.abs(y2_exp).sum(axis=1))
    return norm * estimate


# ---------------------------------------------------------------------------------------------
# Approximate: nearest robots exactly, far robots as multipoles, a from the global budget
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _IsolatedResponse:
    """Far-field response of each body on its own: per unit a and per unit uniform stream."""

    centres: np.ndarray  # (B, 2) body centroids (of their control points)
    kappa: np.ndarray  # (B,) L^T K L: Ω = -a κ + μ·w
    mu: np.ndarray  # (B, 2) L^T K N
    dipole_w: np.ndarray  # (B, 2, 2) first moment of λ per unit stream w
    dipole_l: np.ndarray  # (B, 2) first moment of K L (per unit a, negated)


def _isolated_responses(
    bodies: tuple[np.ndarray, ...], which: np.ndarray, max_panel_length: float | None
) -> _IsolatedResponse:
    """Solve each selected body alone for a unit push and a unit uniform stream."""
    count = len(which)
    centres = np.zeros((count, 2))
    kappa = np.zeros(count)
    mu = np.zeros((count, 2))
    dipole_w = np.zeros((count, 2, 2))
    dipole_l = np.zeros((count, 2))
    groups: dict[int, list[int]] = {}
    panel_sets: dict[int, PanelArrays] = {}
    for i, b in enumerate(which):
        if max_panel_length is None:
            groups.setdefault(len(bodies[b]), []).append(i)
        else:
            panel_sets[i] = polygon_panels([bodies[b]], max_panel_length)
            groups.setdefault(-panel_sets[i].count, []).append(i)
    for key, members in groups.items():
        idx = np.array(members)
        if key > 0:
            starts = np.stack([bodies[which[i]] for i in members])  # (g, size, 2)
            ends = np.roll(starts, -1, axis=1)
        else:
            starts = np.stack([panel_sets[i].starts for i in members])
            ends = np.stack([panel_sets[i].ends for i in members])
        delta = ends - starts
        lengths = np.hypot(delta[..., 0], delta[..., 1])
        normals = np.stack([delta[..., 1], -delta[..., 0]], axis=-1) / lengths[..., None]
        mids = 0.5 * (starts + ends)
        matrix = influence_matrices(starts, ends)
        rhs = np.concatenate([lengths[..., None], normals], axis=2)  # (g, size, 3)
        solved = np.linalg.solve(matrix, rhs)
        centre = (lengths[..., None] * mids).sum(axis=1) / lengths.sum(axis=1)[:, None]
        arm = (mids - centre[:, None, :]) * lengths[..., None]  # (g, size, 2)
        centres[idx] = centre
        kappa[idx] = np.einsum("gs,gs->g", lengths, solved[..., 0])
        mu[idx] = np.einsum("gs,gsj->gj", lengths, solved[..., 1:])
        dipole_l[idx] = np.einsum("gsi,gs->gi", arm, solved[..., 0])
        dipole_w[idx] = np.einsum("gsi,gsj->gij", arm, solved[..., 1:])
    return _IsolatedResponse(centres, kappa, mu, dipole_w, dipole_l)


def _vertex_means(polygons: tuple[np.ndarray, ...]) -> np.ndarray:
    """(B, 2) mean vertex of each polygon, metres."""
    if not polygons:
        return np.zeros((0, 2))
    counts = np.array([len(p) for p in polygons])
    sums = np.add.reduceat(np.concatenate(polygons), np.cumsum(counts) - counts, axis=0)
    return sums / counts[:, None]


def _nearest_other_bodies(
    centres: np.ndarray,
    candidates: np.ndarray,
    points: np.ndarray,
    own: np.ndarray,
    count: int,
) -> np.ndarray:
    """(n, count) the ``count`` candidate bodies nearest to each point, excluding ``own[k]``;
    -1 where there are fewer."""
    count = min(count, max(len(candidates) - 1, 0))
    if count <= 0:
        return np.full((len(points), 1), -1)
    tree = scipy.spatial.cKDTree(centres[candidates])
    _, found = tree.query(points, k=min(count + 1, len(candidates)))
    found = candidates[np.asarray(found).reshape(len(points), -1)]
    order = np.argsort(found == own[:, None], axis=1, kind="stable")
    return np.take_along_axis(found, order, axis=1)[:, :count]


def solve_fields_local(
    problem: FieldProblem, neighbours: int = 8, goal_neighbours: int = 4
) -> FieldBatch:
    """Approximate fields for very many robots (spec §4: neighbours exactly, far field, a
    from the global budget).

    Robot k's field keeps every obstacle body, its ``neighbours`` nearest robots and the
    ``goal_neighbours`` robots nearest to its goal exactly (their union-boundary pieces not
    covered by another exactly-kept body); bodies near the goal sit in the sink's strongly
    varying field, where a multipole in a uniform stream is a poor model. Every other robot
    body b is replaced by the far field of its isolated solution (one small solve per body):
    a source ``Ω_b = μ_b·w - a κ_b`` and the dipole of its strengths, where the stream ``w`` at
    b is robot k's free stream plus the outflow of all other bodies (each a source ``-a κ``).
    The exact panels see the far field at the robot as a uniform stream. The push ``a`` comes
    from the global budget: ``a_max = (g + Lᵀ K W + Σ_far μ_b·w) / (Lᵀ K L' + Σ_far κ_b)``, so
    the total flux obeys the convergence condition of the whole field. Local systems and pair
    sums run in single precision.

    Measured against :func:`solve_fields_block` on the benchmark layouts (200 robots, 8 + 4
    neighbours, fields the coordinator follows): median direction error below 1°, max a few
    degrees. Cost O(n (k m_k² + n)), dominated by the n batched local systems.

    Args:
        problem: the fields to solve.
        neighbours: number of robot bodies nearest to the robot kept exactly.
        goal_neighbours: number of robot bodies nearest to the robot's goal kept exactly.

    Returns:
        The approximate batch; ``condition`` is NaN (not estimated).
    """
    n = problem.n_fields
    if n == 0:
        empty = np.zeros(0)
        return FieldBatch(np.zeros((0, 2)), empty, empty, empty, empty, np.zeros(0, int))
    pieces = problem.pieces
    uniform, strength, ratio = problem.uniform_speed, problem.goal_strength, problem.ratio
    alphas = problem.alphas
    n_bodies = len(problem.bodies)
    is_robot_body = problem.body_robot >= 0
    robot_bodies = np.flatnonzero(is_robot_body)
    # Nearest robot bodies of every solved robot and of its goal (its own body excluded).
    centres = _vertex_means(problem.bodies)
    exact_body = np.zeros((n, n_bodies), dtype=bool)
    exact_body[:, ~is_robot_body] = True
    for points, count in ((problem.positions, neighbours), (problem.goals, goal_neighbours)):
        near = _nearest_other_bodies(centres, robot_bodies, points, problem.robot_body, count)
        rows = np.repeat(np.arange(n), near.shape[1])
        valid = near.ravel() >= 0
        exact_body[rows[valid], near.ravel()[valid]] = True
    own = problem.robot_body
    has_own = own >= 0
    exact_body[np.flatnonzero(has_own), own[has_own]] = False
    # Pieces of robot k's exact bodies that no exact body of robot k covers.
    robot_of_pair, piece_of_pair = np.nonzero(exact_body[:, pieces.body_index])
    counts = np.bincount(robot_of_pair, minlength=n)
    width = max(int(counts.max()) if len(counts) else 0, 1)
    slot_of_pair = np.arange(len(robot_of_pair)) - np.repeat(np.cumsum(counts) - counts, counts)
    piece_table = np.zeros((n, width), dtype=int)
    piece_mask = np.zeros((n, width), dtype=bool)
    piece_table[robot_of_pair, slot_of_pair] = piece_of_pair
    piece_mask[robot_of_pair, slot_of_pair] = True
    if len(pieces.cover_piece):
        cover_count = pieces.cover_count
        cover_offset = np.cumsum(cover_count) - cover_count
        flat_robot, flat_slot = np.nonzero(piece_mask & (cover_count[piece_table] > 0))
        flat_piece = piece_table[flat_robot, flat_slot]
        per = cover_count[flat_piece]
        owner = np.repeat(np.arange(len(flat_piece)), per)
        local = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per)
        coverer = pieces.cover_body[cover_offset[flat_piece][owner] + local]
        hidden = exact_body[flat_robot[owner], coverer]
        covered = np.bincount(owner, weights=hidden, minlength=len(flat_piece)) > 0
        piece_mask[flat_robot[covered], flat_slot[covered]] = False
    # Local panels, padded per robot: kept pieces first, then as little padding as possible.
    order = np.argsort(~piece_mask, axis=1, kind="stable")
    width = max(int(piece_mask.sum(axis=1).max()), 1)
    piece_table = np.take_along_axis(piece_table, order, axis=1)[:, :width]
    piece_mask = np.take_along_axis(piece_mask, order, axis=1)[:, :width]
    starts = pieces.starts[piece_table]
    ends = pieces.ends[piece_table]
    if problem.max_panel_length is not None:
        starts, ends, piece_mask = _split_padded(starts, ends, piece_mask, problem.max_panel_length)
    ends = np.where(piece_mask[..., None], ends, starts + np.array([1.0, 0.0]))
    delta = ends - starts
    lengths = np.hypot(delta[..., 0], delta[..., 1])
    tangents = delta / lengths[..., None]
    normals = np.stack([tangents[..., 1], -tangents[..., 0]], axis=-1)
    mids = 0.5 * (starts + ends)
    # Single precision: the local systems are small and well conditioned, and the model is an
    # approximation already.
    f32 = np.float32
    matrix = influence_matrices(starts.astype(f32), ends.astype(f32))
    pair = piece_mask[:, :, None] & piece_mask[:, None, :]
    eye = np.eye(matrix.shape[-1], dtype=bool)[None]
    matrix = np.where(pair, matrix, np.where(eye, f32(1.0), f32(0.0)))
    # Far robots: isolated multipoles in each robot's free stream.
    far_bodies = np.zeros((n, n_bodies), dtype=bool)
    far_bodies[:, robot_bodies] = True
    far_bodies &= ~exact_body
    far_bodies[np.flatnonzero(has_own), own[has_own]] = False
    zero = np.zeros(n, dtype=complex)
    far = _FarField(np.zeros(n), np.zeros(n), zero, zero, zero, zero)
    if len(robot_bodies):
        everything = np.arange(n_bodies)
        response = _isolated_responses(problem.bodies, everything, problem.max_panel_length)
        collective = _collective_stream(response)[robot_bodies]
        robots_only = _IsolatedResponse(
            *(getattr(response, f.name)[robot_bodies] for f in dataclasses.fields(response))
        )
        far = _far_field(
            problem, alphas, robots_only, far_bodies[:, robot_bodies], uniform, strength, collective
        )
    far_lkw, far_lkl = far.lkw, far.lkl
    # Exact panels see the free stream plus the far field, linearised about the robot:
    # J λ = W + n·u0 - a (L + n·u1).
    panel_u0, panel_u1 = far.at(mids - problem.positions[:, None, :])
    free_local = _free_velocity_batch(mids, problem.goals, alphas, uniform, strength) + panel_u0
    w_local = np.where(piece_mask, np.einsum("kmi,kmi->km", free_local, normals), 0.0)
    l_local = np.where(piece_mask, lengths, 0.0)
    l_shifted = l_local + np.where(piece_mask, np.einsum("kmi,kmi->km", normals, panel_u1), 0.0)
    rhs = np.stack([w_local, l_shifted], axis=-1).astype(f32)
    solved = np.linalg.solve(matrix, rhs).astype(float)
    lkw = np.einsum("km,km->k", l_local, solved[..., 0])
    lkl = np.einsum("km,km->k", l_local, solved[..., 1])
    velocity = _free_velocity_batch(problem.positions, problem.goals, alphas, uniform, strength)
    with np.errstate(divide="ignore", invalid="ignore"):
        a_max, a = budget_terms(lkw + far_lkw, lkl + far_lkl, strength, ratio)
    has_panels = lkl + far_lkl != 0
    a_max = np.where(has_panels, a_max, np.inf)
    a = np.where(has_panels, a, 0.0)
    strengths = solved[..., 0] - a[:, None] * solved[..., 1]
    omega = np.einsum("km,km->k", l_local, strengths) + far_lkw - a * far_lkl
    influence = paired_velocity_influence(problem.positions[:, None, :], starts, ends)
    influence = np.where(piece_mask[..., None], influence, 0.0)
    velocity = velocity + np.einsum("kmi,km->ki", influence, strengths)
    far_u0, far_u1 = far.at(np.zeros((n, 2)))
    velocity = velocity + far_u0 - a[:, None] * far_u1
    n_panels = piece_mask.sum(axis=1)
    return FieldBatch(velocity, a_max, a, omega, np.full(n, np.nan), n_panels)


def _split_padded(
    starts: np.ndarray, ends: np.ndarray, mask: np.ndarray, max_length: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`split_segments` applied to every row of padded (n, w, 2) piece tables."""
    rows = []
    for k in range(len(starts)):
        s, e, _ = split_segments(starts[k][mask[k]], ends[k][mask[k]], max_length)
        rows.append((s, e))
    width = max(max(len(s) for s, _ in rows), 1)
    out_s = np.zeros((len(starts), width, 2))
    out_e = np.zeros((len(starts), width, 2))
    out_m = np.zeros((len(starts), width), dtype=bool)
    for k, (s, e) in enumerate(rows):
        out_s[k, : len(s)], out_e[k, : len(e)], out_m[k, : len(s)] = s, e, True
    return out_s, out_e, out_m


@dataclass(frozen=True)
class _FarField:
    """Far-field terms of every robot's field. Velocities are complex ``u_x - i u_y`` (so
    the field is analytic and its gradient is one complex number); the far velocity at a
    point ``p`` near the robot ``p_k`` is ``(w0 + dw0 (p - p_k)) - a (w1 + dw1 (p - p_k))``."""

    lkw: np.ndarray  # (n,) Σ_far μ_b·w, m²/s
    lkl: np.ndarray  # (n,) Σ_far κ_b, m
    w0: np.ndarray  # (n,) complex velocity independent of a at the robot
    dw0: np.ndarray  # (n,) its derivative d/dz
    w1: np.ndarray  # (n,) complex velocity per unit a
    dw1: np.ndarray  # (n,) its derivative

    def at(self, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Real velocity parts ``(u0, u1)`` at robot-relative (n, ..., 2) offsets."""
        dz = offsets[..., 0] + 1j * offsets[..., 1]
        shape = (len(self.w0),) + (1,) * (dz.ndim - 1)
        w0 = self.w0.reshape(shape) + self.dw0.reshape(shape) * dz
        w1 = self.w1.reshape(shape) + self.dw1.reshape(shape) * dz
        return (
            np.stack([w0.real, -w0.imag], axis=-1),
            np.stack([w1.real, -w1.imag], axis=-1),
        )


def _far_field(
    problem: FieldProblem,
    alphas: np.ndarray,
    response: _IsolatedResponse,
    mask: np.ndarray,
    uniform: float,
    strength: float,
    collective: np.ndarray,
) -> _FarField:
    """Far field at each robot from its far bodies (``mask`` (n, F)).

    Body b is a source ``Ω_b = μ_b·w - a κ_b`` (complex velocity ``-Ω_b / (2π z)``) plus a
    dipole ``δ_b = D_b (w + a F_b)`` (complex velocity ``-δ_b / (2π z²)``), with ``z = p - c_b``,
    ``w`` robot k's free stream at ``c_b`` and ``a F_b`` the outflow of all other bodies there
    (``collective`` (F, 2)). Pair terms run in single precision.
    """
    c64 = np.complex64
    weight = mask.astype(np.float32)
    far_lkl = (weight @ response.kappa.astype(np.float32)).astype(float)
    points = (problem.positions[:, 0] + 1j * problem.positions[:, 1]).astype(c64)
    centres = (response.centres[:, 0] + 1j * response.centres[:, 1]).astype(c64)
    inv = np.zeros(mask.shape, dtype=c64)
    np.divide(1.0, points[:, None] - centres[None, :], out=inv, where=mask)
    inv2 = inv * inv
    inv3 = inv2 * inv
    two_pi = np.float32(TWO_PI)
    # Dipole tensors as complex pairs: D v = A v + B conj(v).
    d = response.dipole_w
    dip_a = (0.5 * ((d[:, 0, 0] + d[:, 1, 1]) + 1j * (d[:, 1, 0] - d[:, 0, 1]))).astype(c64)
    dip_b = (0.5 * ((d[:, 0, 0] - d[:, 1, 1]) + 1j * (d[:, 1, 0] + d[:, 0, 1]))).astype(c64)
    # Per unit a: sources -a κ and the collective dipoles a D F_b.
    kappa = response.kappa.astype(c64)
    f_c = (collective[:, 0] + 1j * collective[:, 1]).astype(c64)
    delta_c = dip_a * f_c + dip_b * np.conj(f_c)
    w1 = -(inv @ kappa) / two_pi + (inv2 @ delta_c) / two_pi
    dw1 = (inv2 @ kappa) / two_pi - 2 * (inv3 @ delta_c) / two_pi
    # Independent of a: dipoles of the free stream (uniform part and sink part).
    stream_u = (uniform * np.exp(1j * alphas)).astype(c64)  # (n,) as complex vectors
    w0 = -(stream_u * (inv2 @ dip_a) + np.conj(stream_u) * (inv2 @ dip_b)) / two_pi
    dw0 = 2 * (stream_u * (inv3 @ dip_a) + np.conj(stream_u) * (inv3 @ dip_b)) / two_pi
    goals = (problem.goals[:, 0] + 1j * problem.goals[:, 1]).astype(c64)
    # Sink velocity at c_b as a complex vector: -(g/2π) r/|r|² = -(g/2π) / conj(r).
    sink = np.float32(-strength / TWO_PI) / np.conj(centres[None, :] - goals[:, None])
    sink_delta = dip_a[None, :] * sink + dip_b[None, :] * np.conj(sink)
    w0 -= np.einsum("kf,kf->k", sink_delta, inv2) / two_pi
    dw0 += 2 * np.einsum("kf,kf->k", sink_delta, inv3) / two_pi
    far_lkw = np.zeros(len(points))
    if np.any(np.abs(response.mu) > 1e-12):
        mu = (response.mu[:, 0] + 1j * response.mu[:, 1]).astype(c64)
        stream = stream_u[:, None] + sink  # complex vectors (n, F)
        omega_w = (stream * np.conj(mu)[None, :]).real * weight  # μ·w
        far_lkw = omega_w.sum(axis=1).astype(float)
        w0 -= np.einsum("kf,kf->k", omega_w, inv) / two_pi
        dw0 += np.einsum("kf,kf->k", omega_w, inv2) / two_pi
    if np.any(np.abs(response.dipole_l) > 1e-12):
        delta_l = (response.dipole_l[:, 0] + 1j * response.dipole_l[:, 1]).astype(c64)
        w1 -= (inv2 @ delta_l) / two_pi
        dw1 += 2 * (inv3 @ delta_l) / two_pi
    return _FarField(
        far_lkw,
        far_lkl,
        w0.astype(complex),
        dw0.astype(complex),
        w1.astype(complex),
        dw1.astype(complex),
    )


def _collective_stream(response: _IsolatedResponse) -> np.ndarray:
    """(B, 2) outflow velocity per unit a at each body centre from every other body's source
    ``-a κ``: ``Σ κ_b' r / (2π |r|²)`` (single precision)."""
    centres = (response.centres[:, 0] + 1j * response.centres[:, 1]).astype(np.complex64)
    rel = centres[:, None] - centres[None, :]
    np.fill_diagonal(rel, np.inf)
    # r / |r|² as a complex vector is 1 / conj(r).
    total = (1.0 / np.conj(rel)) @ response.kappa.astype(np.complex64) / np.float32(TWO_PI)
    return np.stack([total.real, total.imag], axis=1).astype(float)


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
    - ``goal_covered``: the goal lies inside another body.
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


def _read_snapshot(
    snapshot: Any, wall_extension_m: float = 3.0, lookahead_s: float = 0.0
) -> _Snapshot:
    """Validate the attributes the planner reads from a world snapshot."""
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
    statics = normalise_polygons(list(snapshot.static_polygons), "snapshot.static_polygons")
    movers = normalise_polygons(list(snapshot.moving_polygons), "snapshot.moving_polygons")
    if lookahead_s > 0 and movers:
        velocities = _array(snapshot, "moving_velocities", (len(movers), 2))
        movers = [
            swept_polygon(p, v * lookahead_s) for p, v in zip(movers, velocities, strict=True)
        ]
    obstacles = (*statics, *movers)
    dt = check_positive(snapshot.control_dt_s, "snapshot.control_dt_s")
    arena = None
    n_static = len(snapshot.static_polygons)
    if getattr(snapshot, "walled", False):
        arena = tuple(float(b) for b in _array(snapshot, "arena", (4,)))
        extensions = wall_extensions(obstacles[:n_static], arena, wall_extension_m)
        obstacles = (*obstacles[:n_static], *extensions, *obstacles[n_static:])
        n_static += len(extensions)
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
            if signed_area_ccw(box_) < 0:
                box_ = box_[::-1]
            boxes.append(box_)
    return boxes


def signed_area_ccw(polygon: np.ndarray) -> float:
    """Shoelace area, m², positive for counter-clockwise vertices."""
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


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
    x_min, y_min, x_max, y_max = arena
    out = velocities.copy()
    faces = (
        (0, -1.0, positions[:, 0] - x_min),
        (0, 1.0, x_max - positions[:, 0]),
        (1, -1.0, positions[:, 1] - y_min),
        (1, 1.0, y_max - positions[:, 1]),
    )
    for axis, sign, distance in faces:
        gap = distance - radii
        allowed = max_speeds * np.clip((gap - buffer_m) / taper_m, 0.0, 1.0)
        towards = sign * out[:, axis]
        out[:, axis] = np.where(towards > allowed, sign * allowed, out[:, axis])
    return out


def _array(snapshot: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``snapshot.name`` as a finite float array of ``shape`` (-1: any length)."""
    value = np.asarray(getattr(snapshot, name), dtype=float)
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
    """

    def __init__(self, config: PanelConfig | None = None) -> None:
        self.config = PanelConfig() if config is None else config
        if not isinstance(self.config, PanelConfig):
            raise ValueError(f"config must be a PanelConfig, got {type(self.config).__name__}")
        self._rng = np.random.default_rng(0)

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
        corners = normalise_polygons(list(snap.robot_polygons[is_body]), "snapshot.robot_polygons")
        if cfg.robot_obstacle == "doubled":
            robots = [c.mean(axis=0) + 2.0 * (c - c.mean(axis=0)) for c in corners]
        else:
            robots = inflate_polygons(corners, radius, assume_normalised=True)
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

    def solve(self, problem: FieldProblem) -> FieldBatch:
        """Solve the fields with the configured solver."""
        if self.config.solver == "naive":
            return solve_fields_naive(problem)
        if self.config.solver == "local":
            return solve_fields_local(
                problem, self.config.local_neighbours, self.config.local_goal_neighbours
            )
        return solve_fields_block(problem, self.config.condition_estimate)

    # -- one cycle ---------------------------------------------------------------------------

    def plan(self, snapshot: Any) -> PanelPlanResult:
        """Plan one control cycle.

        Args:
            snapshot: world state with the attributes of ``panelnav.envs.snapshot.WorldSnapshot``
                (positions, sizes, goals, max_speeds, active, arrived, robot_polygons, static,
                moving and wall polygons, control_dt_s). Moving obstacles enter with their
                current polygon; their velocities are not used.

        Returns:
            Velocities (n, 2), world frame, m/s, and per-robot diagnostics.
        """
        snap = _read_snapshot(
            snapshot, self.config.wall_extension_m, self.config.moving_lookahead_s
        )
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
        batch = self.solve(problem)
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
        if cfg.hold_on_nonpositive_a_max:
            held = moving & ~snapped & (~(a_max > 0) | goal_covered | ~field_ok | ~converged)
        escaped_inside = moving & ~snapped & ~held & inside & cfg.escape_from_inside
        stagnant = moving & ~snapped & ~held & ~escaped_inside & field_ok
        stagnant &= speed < cfg.stagnation_speed_ratio * cfg.uniform_speed
        normal = moving & ~snapped & ~held & ~escaped_inside & ~stagnant & field_ok
        yielded = np.zeros(n, dtype=bool)
        if cfg.yield_angle_deg is not None and np.any(normal):
            yielded = self._passage_yield(snap, u, normal)
            normal &= ~yielded
            held |= yielded
        scale, symmetry_slowed = _symmetry_factors(speed, normal, cfg.symmetry_rel_tol)

        in_u_max = normal.copy()
        if not cfg.arrived_leave_u_max:
            in_u_max |= snap.arrived & np.isfinite(speed)
        velocities = np.zeros((n, 2))
        if np.any(in_u_max):
            u_max = float(np.max(speed[in_u_max]))
            if u_max > 0:
                velocities[normal] = (v_max[normal] * scale[normal] / u_max)[:, None] * u[normal]
        if cfg.low_speed_hold_fraction > 0:
            slow = normal & (
                np.hypot(velocities[:, 0], velocities[:, 1]) < cfg.low_speed_hold_fraction * v_max
            )
            velocities[slow] = 0.0
            held |= slow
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
        if snap.arena is not None:
            radii = 0.5 * np.hypot(snap.sizes[:, 0], snap.sizes[:, 1])
            velocities = wall_limited_velocities(
                velocities,
                snap.positions,
                radii,
                snap.arena,
                v_max,
                cfg.wall_buffer_m,
                cfg.wall_taper_m,
            )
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
        }
        return PanelPlanResult(velocities=velocities, diagnostics=diagnostics)

    def _passage_yield(self, snap: _Snapshot, u: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Robots that should wait because a passage on their way is blocked for now.

        A driving robot or a moving obstacle whose inflated body touches a static obstacle's
        closes the passage it is in, and every other field then routes round the obstacle, often
        far away (paper Example 1: the second robot of the pair leaves for the end of the wall
        while the first is in the gap). Each candidate's field is solved again without these
        blocking bodies; where the two directions differ by more than ``yield_angle_deg`` the
        robot yields (holds this cycle) instead of taking the detour. Blocking robots never
        yield, so the passage always clears.
        """
        cfg = self.config
        bodies, body_robot, robot_body, solved, goals = self._last_build
        n_obstacles = len(snap.obstacles)
        static = np.arange(min(snap.n_static, n_obstacles))
        movers = [b for b in range(snap.n_static, n_obstacles)]
        drivers = [b for b in range(n_obstacles, len(bodies)) if snap.active[body_robot[b]]]
        transient = np.array(movers + drivers, dtype=int)
        if len(transient) == 0 or len(static) == 0:
            return np.zeros(len(u), dtype=bool)
        pairs = np.array([(t, k) for t in transient for k in static], dtype=int)
        touching = polygon_pair_distances(bodies, pairs) <= 0.0
        blocking = np.unique(pairs[touching, 0])
        if len(blocking) == 0:
            return np.zeros(len(u), dtype=bool)
        blocking_robots = body_robot[blocking]
        keep = np.setdiff1d(np.arange(len(bodies)), blocking)
        remap = np.full(len(bodies), -1)
        remap[keep] = np.arange(len(keep))
        asked = candidates[solved].copy()
        asked &= ~np.isin(solved, blocking_robots[blocking_robots >= 0])
        if not np.any(asked):
            return np.zeros(len(u), dtype=bool)
        own = robot_body[solved[asked]]
        own = np.where(own >= 0, remap[np.maximum(own, 0)], -1)
        problem = field_problem(
            [bodies[b] for b in keep],
            body_robot[keep],
            own,
            snap.positions[solved[asked]],
            goals[asked],
            cfg.uniform_speed,
            cfg.goal_strength,
            cfg.ratio,
            union=cfg.union_panels,
            max_panel_length=cfg.max_panel_length_m,
            assume_normalised=True,
        )
        free = self.solve(problem).velocity
        mine = u[solved[asked]]
        cos = np.einsum("ij,ij->i", mine, free) / np.maximum(
            np.hypot(*mine.T) * np.hypot(*free.T), 1e-300
        )
        detour = cos < math.cos(math.radians(cfg.yield_angle_deg))
        result = np.zeros(len(u), dtype=bool)
        result[solved[asked][detour]] = True
        return result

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


def _segment_distances(point: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Distances from ``point`` to each segment and the closest points: ((S,), (S, 2))."""
    ab = ends - starts
    t = np.clip(np.einsum("ij,ij->i", point - starts, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    closest = starts + t[:, None] * ab
    return np.hypot(*(closest - point).T), closest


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
    distance, closest = _segment_distances(goal, starts, ends)
    for j in np.argsort(distance):
        edge = ends[j] - starts[j]
        outward = np.array([edge[1], -edge[0]]) / np.hypot(edge[0], edge[1])
        candidate = closest[j] + margin_m * outward
        if len(containing_bodies(candidate[None], bodies)):
            continue
        if np.min(_segment_distances(candidate, all_starts, all_ends)[0]) < 0.5 * margin_m:
            continue
        return candidate
    return goal


def field_coverage(problem: FieldProblem) -> tuple[np.ndarray, np.ndarray]:
    """(n_p,) bools per solved field: the robot lies inside another body (its field is
    meaningless there); the goal lies inside another body (``a_max`` need not show it)."""
    bodies = list(problem.bodies)
    result = []
    for points in (problem.positions, problem.goals):
        flags = np.zeros(problem.n_fields, dtype=bool)
        pairs = containing_bodies(points, bodies)
        other = pairs[pairs[:, 1] != problem.robot_body[pairs[:, 0]]]
        flags[np.unique(other[:, 0])] = True
        result.append(flags)
    return result[0], result[1]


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


def batch_velocity_direction_error_deg(reference: FieldBatch, other: FieldBatch) -> np.ndarray:
    """(n_p,) angle between the field velocities of two batches, degrees."""
    a, b = reference.velocity, other.velocity
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = np.einsum("ij,ij->i", a, b)
    return np.degrees(np.abs(np.arctan2(cross, dot)))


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

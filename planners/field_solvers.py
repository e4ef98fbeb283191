"""Exact batched field solvers: a dense solve per robot, and one inverse with block removal.

Robot k's system is the all-panel matrix with its own rows and columns removed and the panels
only its body covered bordered on (spec §4). World frame, metres, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from panelnav.planners import kernels
from panelnav.planners.fields import (
    FieldBatch,
    FieldProblem,
    RobotPanelSets,
    _free_velocity_batch,
    _no_panel_batch,
    robot_panel_sets,
)
from panelnav.planners.geometry import (
    PanelArrays,
    panel_arrays,
)
from panelnav.planners.panel import (
    _INFLUENCE_CHUNK,
    TWO_PI,
    budget_terms,
    cross_influence_matrix,
    influence_matrix,
    paired_velocity_influence,
    solve_strengths,
    unit_velocity_influence,
)
from panelnav.planners.panel_config import ConditionEstimate
from panelnav.planners.panel_factor import PanelFactor, panel_factor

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


def _identity_padded(blocks: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(G, w, w) blocks with their rows/columns outside ``mask`` (G, w) replaced by identity."""
    pair = mask[:, :, None] & mask[:, None, :]
    eye = np.eye(blocks.shape[-1], dtype=bool)[None]
    return np.where(pair, blocks, np.where(eye, 1.0, 0.0))


def _padded_inverse(blocks: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Inverses of (G, w, w) blocks whose rows/columns outside ``mask`` are replaced by identity."""
    return np.linalg.inv(_identity_padded(blocks, mask))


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
        # Rows of M⁻ᵀ on every robot's own panels, (n, w, m): the Q blocks of the removal.
        self.own_rows = self.inverse_t[own_index]
        own_block = np.take_along_axis(self.own_rows, own_index[:, None, :], axis=2)
        own_block = own_block.transpose(0, 2, 1)  # M⁻¹ on (own row, own column)
        self.own_block_inverse = _padded_inverse(own_block, own_mask)
        self.exposed_index = exposed_index
        self.exposed_mask = exposed_mask
        self.has_border = border_cols.shape[1] > 0
        if not self.has_border:
            return
        # Z = A_k^{-1} B_k for every exposed column, then T_k = D_k - C_k Z_k, kept only for
        # the robots that have exposed panels (slot -1 for the others).
        z = self.kept_inverse(border_cols.T, exposed_owner)  # (e, m)
        bordered = np.flatnonzero(exposed_mask.any(axis=1))
        self.border_slot = np.full(len(exposed_mask), -1)
        self.border_slot[bordered] = np.arange(len(bordered))
        index, mask = exposed_index[bordered], exposed_mask[bordered]
        # Padding slots point at an appended zero row, so the gathered rows are zero there.
        padded = np.where(mask, index, len(z))
        zero = np.zeros((1, z.shape[1]))
        self.rows_k = np.concatenate([border_rows, zero])[padded]  # (b, w, m)
        self.z_k = np.concatenate([z, zero])[padded]  # (b, w, m)
        diag = border_diag[index[:, :, None], index[:, None, :]]
        schur = diag - self.rows_k @ self.z_k.transpose(0, 2, 1)
        self.schur_inverse = _padded_inverse(schur, mask)

    def kept_inverse(self, vectors: np.ndarray, robot: np.ndarray) -> np.ndarray:
        """``A_k⁻¹ x`` for rows x of ``vectors`` (c, m), row j for robot ``robot[j]``.

        Entries of x on robot k's own panels are ignored; the result is zero there.
        """
        return self.remove_block(self.products(vectors), robot)

    def products(self, vectors: np.ndarray) -> np.ndarray:
        """``M⁻¹ x`` for rows x of ``vectors`` (c, m). :meth:`remove_block` turns it into
        ``A_k⁻¹ x``: the kept block's solution does not depend on x's own entries."""
        return vectors @ self.inverse_t

    def kept_inverse_shared(
        self, vector: np.ndarray, robot: np.ndarray, product: np.ndarray | None = None
    ) -> np.ndarray:
        """``A_k⁻¹ x`` for one (m,) vector x shared by all ``robot`` (own entries ignored);
        ``product``: ``M⁻¹ x`` if known."""
        full = self.inverse @ vector if product is None else product
        return self.remove_block(np.repeat(full[None, :], len(robot), axis=0), robot)

    def _own_rows_of(self, robot: np.ndarray) -> np.ndarray:
        """:attr:`own_rows` of ``robot`` (no copy when ``robot`` is every robot in order)."""
        if len(robot) == len(self.own_rows) and np.array_equal(robot, np.arange(len(robot))):
            return self.own_rows
        return self.own_rows[robot]

    def _own(self, robot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        index = self.own_index[robot]
        mask = self.own_mask[robot]
        rows = np.broadcast_to(np.arange(len(robot))[:, None], index.shape)
        return index, mask, rows

    def remove_block(self, y: np.ndarray, robot: np.ndarray) -> np.ndarray:
        """From ``y = M⁻¹ x`` to ``(P - Q S⁻¹ R) x`` (spec §4), zero on the own panels; x's own
        entries do not matter (in place)."""
        index, mask, rows = self._own(robot)
        removed = np.where(mask, y[rows, index], 0.0)
        coefficient = np.einsum("crs,cs->cr", self.own_block_inverse[robot], removed)
        y -= np.einsum("cr,crm->cm", coefficient, self._own_rows_of(robot))
        y[rows[mask], index[mask]] = 0.0
        return y

    def border(
        self, x0: np.ndarray, exposed_rhs: np.ndarray, robot: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Add the exposed panels to kept-block solutions ``x0 = A_k⁻¹ f`` (rows per robot;
        ``x0`` is updated in place).

        Args:
            x0: (c, m) kept-block solutions.
            exposed_rhs: (c, w) right-hand sides on the robot's exposed panels (padded).
            robot: (c,) robot of each row.

        Returns:
            ``(x, y)``: (c, m) base-panel part (zero on own panels) and (c, w) exposed part.
        """
        y = np.zeros_like(exposed_rhs)
        if not self.has_border:
            return x0, y
        slot = self.border_slot[robot]
        rows = np.flatnonzero(slot >= 0)
        slot = slot[rows]
        residual = np.where(self.exposed_mask[robot[rows]], exposed_rhs[rows], 0.0)
        residual -= np.einsum("kim,km->ki", self.rows_k[slot], x0[rows])
        y[rows] = np.einsum("kij,kj->ki", self.schur_inverse[slot], residual)
        x0[rows] -= np.einsum("kim,ki->km", self.z_k[slot], y[rows])
        return x0, y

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
    problem: FieldProblem,
    condition_estimate: ConditionEstimate = "global",
    prior: PanelFactor | None = None,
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
        prior: the factor of an earlier solve in the same cycle (see
            :func:`solve_fields_block_factored`); reused where the panels agree.
    """
    return solve_fields_block_factored(problem, condition_estimate, prior)[0]


def solve_fields_block_factored(
    problem: FieldProblem,
    condition_estimate: ConditionEstimate = "global",
    prior: PanelFactor | None = None,
) -> tuple[FieldBatch, PanelFactor | None]:
    """:func:`solve_fields_block`, also returning the all-panel factor it used (None without
    panels), so a later solve on nearly the same panels can update it instead of
    refactorising (:func:`~panelnav.planners.panel_factor.panel_factor`)."""
    batch, factor, _ = solve_fields_block_cycle(problem, condition_estimate, prior)
    return batch, factor


@dataclass(frozen=True)
class BlockCycle:
    """What a block solve leaves for later solves of the same fields on nearly the same panels
    (:func:`~panelnav.planners.field_updates.solve_fields_reduced`).

    ``G = J⁻¹`` is the inverse of the all-panel matrix of :attr:`sets`' base panels (m).
    """

    problem: FieldProblem
    sets: RobotPanelSets
    factor: PanelFactor
    """The all-panel factor; its inverse is not None."""
    inverse_t: np.ndarray
    """(m, m) ``Gᵀ``, C-contiguous (row j is column j of ``G``)."""
    w_products: np.ndarray
    """(n, m) ``G W_k``, ``W_k`` being field k's ``W`` on the base panels, m/s."""
    l_product: np.ndarray
    """(m,) ``G L``, metres."""
    log_ratio: np.ndarray
    """(n, m) ``ln(r1/r2)`` of each base panel at robot k's position."""
    beta: np.ndarray
    """(n, m) angle each base panel subtends at robot k's position, radians."""


def solve_fields_block_cycle(
    problem: FieldProblem,
    condition_estimate: ConditionEstimate = "global",
    prior: PanelFactor | None = None,
) -> tuple[FieldBatch, PanelFactor | None, BlockCycle | None]:
    """:func:`solve_fields_block_factored`, also returning the :class:`BlockCycle` of the
    solve (None when there are no fields, no base panels or no inverse)."""
    sets = robot_panel_sets(problem)
    base, exposed = sets.base, sets.exposed
    n, m, e = problem.n_fields, base.count, exposed.count
    if n == 0:
        empty = np.zeros(0)
        batch = FieldBatch(np.zeros((0, 2)), empty, empty, empty, empty, np.zeros(0, int))
        return batch, prior, None
    if m + e == 0:
        return _no_panel_batch(problem), prior, None
    uniform, strength = problem.uniform_speed, problem.goal_strength
    alphas = problem.alphas
    factor = panel_factor(base, prior)
    matrix, inverse = factor.matrix, factor.inverse
    if inverse is None:
        return _nan_batch(sets, n), factor, None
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
    w_base = _normal_free_velocity(base, problem.goals, alphas, uniform, strength)
    exposed_k = exposed.subset(exposed_index.ravel()) if e else _dummy_panels(n)
    free_exposed = problem.free_velocity(exposed_k.midpoints.reshape(n, -1, 2))
    w_exposed = np.einsum("kwi,kwi->kw", free_exposed, exposed_k.normals.reshape(n, -1, 2))
    w_exposed = np.where(exposed_mask, w_exposed, 0.0)
    l_exposed = np.where(exposed_mask, exposed_k.lengths.reshape(n, -1), 0.0)
    robots = np.arange(n)
    w_products = solver.products(w_base)
    x_w, y_w = solver.border(solver.remove_block(w_products.copy(), robots), w_exposed, robots)
    l_product = inverse @ base.lengths
    x_l, y_l = solver.border(
        solver.kept_inverse_shared(base.lengths, robots, l_product), l_exposed, robots
    )
    n_panels = m - own_mask.sum(axis=1) + exposed_mask.sum(axis=1)
    log_ratio, beta = _log_ratio_and_angle(problem.positions, base)
    border = None
    if e:
        border = (exposed_k.starts.reshape(n, -1, 2), exposed_k.ends.reshape(n, -1, 2))
    velocity, a_max, a, omega = assemble_fields(
        problem, base, log_ratio, beta, (x_w, x_l), (y_w, y_l), l_exposed, exposed_mask,
        border, n_panels,
    )  # fmt: skip
    if condition_estimate == "per_robot":
        condition = _condition_estimates(
            matrix, solver, border_cols, border_rows, border_diag, sets, own_mask, n_panels
        )
    elif condition_estimate == "global":
        condition = np.full(n, _one_norm(matrix) * _one_norm(inverse))
    else:
        condition = np.full(n, np.nan)
    batch = FieldBatch(velocity, a_max, a, omega, condition, n_panels)
    cycle = BlockCycle(
        problem, sets, factor, solver.inverse_t, w_products, l_product, log_ratio, beta
    )
    return batch, factor, cycle


def field_budgets(
    problem: FieldProblem, lkw: np.ndarray, lkl: np.ndarray, n_panels: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(a_max, a)`` of every field from its ``Lᵀ K W`` and ``Lᵀ K L`` (paper Eq. 15); a field
    without panels (``n_panels == 0``) gets ``a_max = inf`` and ``a = 0``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a_max, a = budget_terms(lkw, lkl, problem.goal_strength, problem.ratio)
    return np.where(n_panels > 0, a_max, np.inf), np.where(n_panels > 0, a, 0.0)


def assemble_fields(
    problem: FieldProblem,
    base: PanelArrays,
    log_ratio: np.ndarray,
    beta: np.ndarray,
    kept: tuple[np.ndarray, np.ndarray],
    bordered: tuple[np.ndarray, np.ndarray],
    border_lengths: np.ndarray,
    border_mask: np.ndarray,
    border_panels: tuple[np.ndarray, np.ndarray] | None,
    n_panels: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every field's budget, total strength and velocity at its robot from its solved strengths.

    Args:
        problem: the fields (n of them).
        base: the m base panels.
        log_ratio, beta: (n, m) ``ln(r1/r2)`` and ``β`` of every base panel at each robot.
        kept: ``(x_w, x_l)`` (n, m): ``J_k⁻¹ W_k`` and ``J_k⁻¹ L`` on the base panels (zero on
            those not in field k).
        bordered: ``(y_w, y_l)`` (n, w): the same on each field's bordered panels (padded).
        border_lengths: (n, w) lengths of the bordered panels, metres (0 on padding).
        border_mask: (n, w) real bordered panels.
        border_panels: ``(starts, ends)`` (n, w, 2) of the bordered panels, metres; None when
            there are none.
        n_panels: (n,) panel count of each field (a field without panels has ``a_max = inf``).

    Returns:
        ``(velocity (n, 2) m/s, a_max (n,), a (n,), omega (n,) m²/s)``.
    """
    (x_w, x_l), (y_w, y_l) = kept, bordered
    lengths = base.lengths
    lkw = np.einsum("km,m->k", x_w, lengths) + np.einsum("kw,kw->k", y_w, border_lengths)
    lkl = np.einsum("km,m->k", x_l, lengths) + np.einsum("kw,kw->k", y_l, border_lengths)
    a_max, a = field_budgets(problem, lkw, lkl, n_panels)
    strength_base = x_w - a[:, None] * x_l
    strength_border = y_w - a[:, None] * y_l
    omega = np.einsum("km,m->k", strength_base, lengths) + np.einsum(
        "kw,kw->k", strength_border, border_lengths
    )
    points = problem.positions
    velocity = problem.free_velocity(points)
    velocity = velocity + _induced_velocity(log_ratio, beta, base, strength_base)
    if border_panels is not None:
        influence = paired_velocity_influence(points[:, None, :], *border_panels)
        influence = np.where(border_mask[..., None], influence, 0.0)
        velocity = velocity + np.einsum("kwi,kw->ki", influence, strength_border)
    return velocity, a_max, a, omega


_NORM_CHUNK = 1 << 16
"""Entries :func:`_one_norm` reads at once (512 kB): one elementwise pass per run, so longer
runs than the influence kernels' cost fewer calls (0.11 against 0.18 ms for 417 panels)."""


def _one_norm(matrix: np.ndarray) -> float:
    """``max_j Σ_i |a_ij|``, read in cache-sized runs of rows (no temporary of the matrix's
    size)."""
    if matrix.size == 0:
        return 0.0
    by_rows = matrix.T if matrix.flags.f_contiguous else matrix  # column sums of matrix
    transposed = by_rows is not matrix
    step = max(1, _NORM_CHUNK // by_rows.shape[1])
    buffer = np.empty((step, by_rows.shape[1]))
    sums = np.zeros(by_rows.shape[1]) if not transposed else np.zeros(len(by_rows))
    for first in range(0, len(by_rows), step):
        rows = slice(first, min(first + step, len(by_rows)))
        block = np.abs(by_rows[rows], out=buffer[: rows.stop - first])
        if transposed:
            sums[rows] = block.sum(axis=1)
        else:
            sums += block.sum(axis=0)
    return float(sums.max())


def _normal_free_velocity(
    panels: PanelArrays, goals: np.ndarray, alphas: np.ndarray, uniform: float, strength: float
) -> np.ndarray:
    """(n, m) ``W``: robot k's free flow (uniform stream along ``alphas[k]`` plus the sink at
    ``goals[k]``) at every control point, normal component, m/s. Computed on runs of robots
    whose work arrays stay in cache."""
    n, m = len(goals), panels.count
    stream = np.column_stack([np.cos(alphas), np.sin(alphas)]) * uniform
    out = stream @ panels.normals.T
    nx, ny = panels.normals[:, 0], panels.normals[:, 1]
    step = max(1, _INFLUENCE_CHUNK // max(m, 1))
    for first in range(0, n, step):
        rows = slice(first, min(first + step, n))
        dx = panels.midpoints[None, :, 0] - goals[rows, 0:1]
        dy = panels.midpoints[None, :, 1] - goals[rows, 1:2]
        across = dx * nx
        across += dy * ny
        dx *= dx
        dy *= dy
        dx += dy
        with np.errstate(divide="ignore", invalid="ignore"):
            across /= dx
        across *= -strength / TWO_PI
        out[rows] += across
    return out


def _log_ratio_and_angle(points: np.ndarray, panels: PanelArrays) -> tuple[np.ndarray, np.ndarray]:
    """(n, m) ``ln(r1/r2)`` and subtended angle β (radians) of every panel at every point.

    The closed forms of :func:`~panelnav.planners.panel.log_distance_ratio` and
    :func:`~panelnav.planners.panel.subtended_angle` (points on a panel get ``β = +π``),
    evaluated in place on runs of points whose work arrays stay in cache.
    """
    if kernels.ENABLED:
        return kernels.log_ratio_and_angle(points, panels.starts, panels.ends)
    n, m = len(points), panels.count
    log_ratio, beta = np.empty((n, m)), np.empty((n, m))
    step = max(1, _INFLUENCE_CHUNK // max(m, 1))
    for first in range(0, n, step):
        rows = slice(first, min(first + step, n))
        _log_ratio_and_angle_rows(points[rows], panels, log_ratio[rows], beta[rows])
    return log_ratio, beta


def _log_ratio_and_angle_rows(
    points: np.ndarray, panels: PanelArrays, log_ratio: np.ndarray, beta: np.ndarray
) -> None:
    """:func:`_log_ratio_and_angle` of a run of points, into ``log_ratio`` and ``beta``."""
    tx, ty = panels.tangents[:, 0], panels.tangents[:, 1]
    length = panels.lengths
    rx = points[:, 0:1] - panels.starts[None, :, 0]
    ry = points[:, 1:2] - panels.starts[None, :, 1]
    xi = rx * tx
    xi += ry * ty
    eta = rx * ty
    ry *= tx
    eta -= ry
    eta_sq = np.multiply(eta, eta, out=rx)
    np.multiply(xi, xi, out=log_ratio)
    log_ratio += eta_sq
    shifted = xi - length
    denominator = np.multiply(xi, shifted, out=xi)
    denominator += eta_sq
    shifted *= shifted
    shifted += eta_sq
    log_ratio /= shifted
    np.log(log_ratio, out=log_ratio)
    log_ratio *= 0.5
    on_panel = (eta == 0.0) & (denominator < 0.0)
    eta *= length
    np.arctan2(eta, denominator, out=beta)
    beta[on_panel] = math.pi


def _induced_velocity(
    log_ratio: np.ndarray, beta: np.ndarray, panels: PanelArrays, strengths: np.ndarray
) -> np.ndarray:
    """(n, 2) velocity at point k of the panels carrying ``strengths[k]`` (n, m), m/s, from
    :func:`_log_ratio_and_angle` of the points.

    ``Σ_j λ_kj u_unit,j(p_k)`` with ``u_unit = -(1/2π) [ln(r1/r2) t + β n]`` (spec §1).
    """
    return (
        -((log_ratio * strengths) @ panels.tangents + (beta * strengths) @ panels.normals) / TWO_PI
    )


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

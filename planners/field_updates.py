"""Exact fields of a problem close to one already solved in this cycle, from its inverse.

The passage-yield test solves most fields a second time with a few blocking bodies left out.
Field k of that problem keeps most of the cycle's base panels ``P`` (kept set ``K``), loses a
few (``R``: the left-out bodies' panels and its own) and gains a few (``N``: obstacle pieces the
left-out bodies covered, and its own exposed pieces). With ``G = J_P⁻¹`` and ``S = G_RR``:

- for any vector h on ``P``, ``J_KK⁻¹ h_K = (G h)_K - G_KR S⁻¹ (G h)_R``, whatever ``h_R`` is,
  so the cycle's products ``G W_k`` and ``G L`` serve again (O(m |R|) per field instead of
  O(m²));
- the gained panels are bordered on by a Schur complement (``T = D - C J_KK⁻¹ B``), their
  columns' products ``G B`` formed once for all fields;
- the velocity at the robot reuses the cycle's ``ln(r1/r2)`` and ``β`` of every base panel.

The result agrees with a fresh :func:`~panelnav.planners.field_solvers.solve_fields_block` of
the problem to rounding. World frame, metres, seconds.
"""

from __future__ import annotations

import numpy as np

from panelnav.planners.field_solvers import (
    BlockCycle,
    _identity_padded,
    _padded_groups,
    assemble_fields,
)
from panelnav.planners.fields import (
    FieldBatch,
    FieldProblem,
    _free_velocity_batch,
    robot_panel_sets,
)
from panelnav.planners.geometry import PanelArrays, concatenate_panels
from panelnav.planners.panel import (
    cross_influence_matrix,
    influence_matrix,
)
from panelnav.planners.panel_factor import (
    MAX_UPDATE_FRACTION,
    MAX_UPDATE_GROWTH,
    _panel_keys,
    match_keys,
)


def solve_fields_reduced(
    cycle: BlockCycle, problem: FieldProblem, fields: np.ndarray
) -> FieldBatch | None:
    """The fields of ``problem`` from the cycle's inverse, exact.

    Args:
        cycle: the block solve of this cycle
            (:func:`~panelnav.planners.field_solvers.solve_fields_block_cycle`).
        problem: the cycle's problem with some bodies left out (same goals, stream and
            parameters; e.g. :func:`~panelnav.planners.fields.problem_on_bodies`).
        fields: (c,) for each field of ``problem``, the field of ``cycle.problem`` with the
            same robot position and goal.

    Returns:
        The fields (``condition`` not estimated: NaN), or None when the update does not apply:
        more than :data:`~panelnav.planners.panel_factor.MAX_UPDATE_FRACTION` of the panels
        change, a Schur block is singular or amplifies by more than
        :data:`~panelnav.planners.panel_factor.MAX_UPDATE_GROWTH`, or a result is not finite.
        The caller then solves ``problem`` afresh.
    """
    fields = np.asarray(fields, dtype=int).reshape(-1)
    c = problem.n_fields
    _check_fields(cycle, problem, fields)
    old = cycle.sets
    m = old.base.count
    if c == 0:
        return None
    sets = robot_panel_sets(problem)
    in_base = match_keys(cycle.factor.keys, _panel_keys(sets.base))  # (m',) old index or -1
    if np.any(match_keys(cycle.factor.keys, _panel_keys(sets.exposed)) >= 0):
        return None  # a panel exposed only now lies on the old base: not this case
    lost = np.ones(m, dtype=bool)
    lost[in_base[in_base >= 0]] = False
    gained = np.flatnonzero(in_base < 0)
    if len(gained) + np.count_nonzero(lost) > MAX_UPDATE_FRACTION * max(m, 1):
        return None
    # Removed: the lost panels (all fields), then each field's own panels still on the base.
    own_new = sets.base_owner
    kept_own = np.flatnonzero((own_new >= 0) & (in_base >= 0))
    o_index, o_mask = _padded_groups(own_new[kept_own], c)
    o_index = _padded_values(in_base[kept_own], o_index, o_mask)
    removed = np.broadcast_to(lost, (c, m)).copy()
    rows = np.broadcast_to(np.arange(c)[:, None], o_index.shape)
    removed[rows[o_mask], o_index[o_mask]] = True
    # Bordered per field: gained base panels not on its body, and its exposed panels.
    added = concatenate_panels([sets.base.subset(gained), sets.exposed])
    n_gained = len(gained)
    border_field = np.concatenate([np.repeat(np.arange(c), n_gained), sets.exposed_owner])
    border_panel = np.concatenate(
        [np.tile(np.arange(n_gained), c), n_gained + np.arange(sets.exposed.count)]
    )
    on_own_body = np.repeat(np.arange(c), n_gained) == np.tile(own_new[gained], c)
    border_field[: c * n_gained][on_own_body] = -1
    b_index, b_mask = _padded_groups(border_field, c)
    b_index = _padded_values(border_panel, b_index, b_mask)

    solver = _ReducedSolver(cycle, np.flatnonzero(lost), o_index, o_mask, removed)
    if not solver.ok:
        return None
    g_w = cycle.w_products[fields]
    x_w = solver.kept(g_w)
    x_l = solver.kept(np.broadcast_to(cycle.l_product, (c, m)))
    w_border = np.zeros((c, b_index.shape[1]))
    l_border = np.zeros_like(w_border)
    if added.count:
        free = _free_velocity_batch(
            added.midpoints[b_index],
            problem.goals,
            problem.alphas,
            problem.uniform_speed,
            problem.goal_strength,
        )
        w_border = np.where(b_mask, np.einsum("kwi,kwi->kw", free, added.normals[b_index]), 0.0)
        l_border = np.where(b_mask, added.lengths[b_index], 0.0)
        if not solver.border(added, b_index, b_mask):
            return None
    x_w, y_w = solver.bordered(x_w, w_border)
    x_l, y_l = solver.bordered(x_l, l_border)
    n_panels = m - removed.sum(axis=1) + b_mask.sum(axis=1)
    border = (added.starts[b_index], added.ends[b_index]) if added.count else None
    velocity, a_max, a, omega = assemble_fields(
        problem, old.base, cycle.log_ratio[fields], cycle.beta[fields], (x_w, x_l), (y_w, y_l),
        l_border, b_mask, border, n_panels,
    )  # fmt: skip
    if not (np.all(np.isfinite(velocity)) and np.all(np.isfinite(a_max))):
        return None
    condition = np.full(c, np.nan)
    return FieldBatch(velocity, a_max, a, omega, condition, n_panels)


def _check_fields(cycle: BlockCycle, problem: FieldProblem, fields: np.ndarray) -> None:
    """Raise unless ``fields`` maps ``problem``'s fields onto the cycle's with the same robot
    positions, goals and field parameters (the cycle's products depend on them)."""
    c, n = problem.n_fields, cycle.problem.n_fields
    if len(fields) != c:
        raise ValueError(f"fields: {len(fields)} entries for {c} fields of the problem")
    if c and (fields.min() < 0 or fields.max() >= n):
        raise ValueError(
            f"fields: indices must lie in [0, {n}), got {fields.min()}..{fields.max()}"
        )
    old = cycle.problem
    same = np.array_equal(problem.positions, old.positions[fields]) and np.array_equal(
        problem.goals, old.goals[fields]
    )
    if not same:
        raise ValueError("fields: the problem's positions and goals differ from the cycle's fields")
    parameters = ("uniform_speed", "goal_strength", "ratio")
    for name in parameters:
        if getattr(problem, name) != getattr(old, name):
            raise ValueError(
                f"problem.{name} = {getattr(problem, name)} differs from the cycle's "
                f"{getattr(old, name)}"
            )


def _padded_values(values: np.ndarray, index: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``values[index]`` where ``mask``, 0 on padding (``values`` may be empty)."""
    if len(values) == 0:
        return np.zeros(index.shape, dtype=int)
    return np.where(mask, values[index], 0)


def _padded_inverse_checked(blocks: np.ndarray, mask: np.ndarray) -> np.ndarray | None:
    """Inverses of (c, w, w) blocks with identity outside ``mask``; None if one is singular or
    amplifies by more than ``MAX_UPDATE_GROWTH`` (1-norm condition)."""
    if blocks.shape[-1] == 0:
        return blocks.copy()
    filled = _identity_padded(blocks, mask)
    try:
        inverse = np.linalg.inv(filled)
    except np.linalg.LinAlgError:
        return None
    condition = np.abs(filled).sum(axis=1).max(axis=1) * np.abs(inverse).sum(axis=1).max(axis=1)
    if not np.all(np.isfinite(condition)) or np.any(condition > MAX_UPDATE_GROWTH):
        return None
    return inverse


class _ReducedSolver:
    """``J_KK⁻¹`` of every field from the cycle's ``G``, in two block removals: the lost panels
    ``B`` shared by all fields (``G' = G - G_:B G_BB⁻¹ G_B:``, applied to vectors, never
    formed), then each field's own panels ``O`` from ``G'``; plus the bordering of the gained
    panels."""

    def __init__(
        self,
        cycle: BlockCycle,
        lost: np.ndarray,
        o_index: np.ndarray,
        o_mask: np.ndarray,
        removed: np.ndarray,
    ) -> None:
        self.cycle = cycle
        self.lost = lost
        self.o_index, self.o_mask = o_index, o_mask
        self.rows = np.broadcast_to(np.arange(len(o_index))[:, None], o_index.shape)
        self.keep = ~removed
        self.ok = False
        inverse_t = cycle.inverse_t
        # Columns of G on the lost panels, (b, m), and (G_BB⁻¹)ᵀ.
        self.lost_columns = inverse_t[lost]
        lost_block = self.lost_columns[:, lost]  # [j, i] = G[B_i, B_j]
        lost_inverse = _padded_inverse_checked(lost_block.T[None], np.ones((1, len(lost)), bool))
        if lost_inverse is None:
            return
        self.lost_inverse_t = lost_inverse[0].T
        # Columns of G' on each field's own panels, (c, w, m), and S = G'_OO.
        own = self._without_lost(inverse_t[o_index])
        self.own_columns = np.where(o_mask[..., None], own, 0.0)
        block = np.take_along_axis(self.own_columns, o_index[:, None, :], axis=2)
        inverse = _padded_inverse_checked(block.transpose(0, 2, 1), o_mask)
        if inverse is None:
            return
        self.own_inverse = inverse
        self.has_border = False
        self.ok = True

    def _without_lost(self, y: np.ndarray) -> np.ndarray:
        """``G' h`` from ``y = G h`` (..., m), a new array."""
        if len(self.lost) == 0:
            return y.copy()
        return y - (y[..., self.lost] @ self.lost_inverse_t) @ self.lost_columns

    def kept(self, y: np.ndarray) -> np.ndarray:
        """From ``y = G h`` (c, m) to ``J_KK⁻¹ h_K``, zero on the removed panels."""
        return self._without_own(self._without_lost(y))

    def _without_own(self, y: np.ndarray) -> np.ndarray:
        """From ``y = G' h`` (c, m) to ``J_KK⁻¹ h_K``, zero on the removed panels (in place)."""
        removed = np.where(self.o_mask, y[self.rows, self.o_index], 0.0)
        coefficient = np.einsum("crs,cs->cr", self.own_inverse, removed)
        y -= np.einsum("cr,crm->cm", coefficient, self.own_columns)
        y *= self.keep
        return y

    def border(self, added: PanelArrays, b_index: np.ndarray, b_mask: np.ndarray) -> bool:
        """Prepare the bordering of the ``added`` panels, ``b_index`` (c, w) per field (padded
        by ``b_mask``); False if a Schur complement cannot be inverted.

        With ``P = G' B`` for the added columns ``B`` and the rows ``C``, field k's
        ``C J_KK⁻¹ B = C P - (C G'_:O) S⁻¹ P_O``: only (c, a, o) and (c, a, a) arrays per field.
        """
        base = self.cycle.sets.base
        columns = cross_influence_matrix(base, added)  # (m, a): base targets, added sources
        rows = cross_influence_matrix(added, base)  # (a, m)
        diag = influence_matrix(added)  # (a, a)
        products = self._without_lost((self.cycle.factor.inverse @ columns).T)  # (a, m)
        own_products = np.where(self.o_mask[:, :, None], products.T[self.o_index], 0.0)  # (c, o, a)
        rows_own = np.matmul(rows, self.own_columns.transpose(0, 2, 1))  # (c, a, o)
        schur = diag - rows @ products.T + rows_own @ (self.own_inverse @ own_products)
        field_rows = np.arange(len(b_index))[:, None, None]
        schur = schur[field_rows, b_index[:, :, None], b_index[:, None, :]]  # (c, w, w)
        inverse = _padded_inverse_checked(schur, b_mask)
        if inverse is None:
            return False
        self.schur_inverse = inverse
        self.border_rows, self.products = rows, products
        self.b_index, self.b_mask = b_index, b_mask
        self.has_border = True
        return True

    def bordered(self, x0: np.ndarray, border_rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add the bordered panels to kept solutions ``x0`` (c, m): ``(x, y)`` with y (c, w)."""
        if not self.has_border:
            return x0, np.zeros_like(border_rhs)
        c = len(x0)
        field_rows = np.broadcast_to(np.arange(c)[:, None], self.b_index.shape)
        rows_x = (x0 @ self.border_rows.T)[field_rows, self.b_index]  # (c, w)
        residual = np.where(self.b_mask, border_rhs - rows_x, 0.0)
        y = np.einsum("kij,kj->ki", self.schur_inverse, residual)
        y = np.where(self.b_mask, y, 0.0)
        spread = np.zeros((c, len(self.products)))
        spread[field_rows[self.b_mask], self.b_index[self.b_mask]] = y[self.b_mask]
        return x0 - self._without_own(spread @ self.products), y

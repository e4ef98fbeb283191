"""Exact fields of a problem close to one already solved in this cycle, from its inverse.

The passage-yield test solves most fields a second time with a few blocking bodies left out.
Field k of that problem keeps most of the cycle's base panels ``P`` (kept set ``K``), loses a
few (``R``: the left-out bodies' panels and its own) and gains a few (``N``: obstacle pieces the
left-out bodies covered, and its own exposed pieces). With ``G = J_P⁻¹`` and ``S = G_RR``:

- for any row f and column h on ``P``, ``f J_KK⁻¹ h = f G h - (f G_:R) S⁻¹ (G h)_R``, whatever
  f and h are on R. The planner needs only a few such rows and columns per field: rows the
  velocity at the robot per unit strength (x and y, from the cycle's ``ln(r1/r2)`` and ``β``),
  the lengths ``L`` and the added panels' rows of ``J``; columns ``W_k``, ``L`` and the added
  panels' columns. The cycle's ``G W_k`` and ``G L`` serve again, so each field costs
  O(m |R|), not O(m²), and its strengths are never formed;
- the left-out bodies' panels are removed first (one block shared by all fields), then each
  field's own, both on these small products;
- the gained panels are bordered on by a Schur complement (``T = D - C J_KK⁻¹ B``).

The result agrees with a fresh :func:`~panelnav.planners.field_solvers.solve_fields_block` of
the problem to rounding. World frame, metres, seconds.
"""

from __future__ import annotations

import numpy as np

from panelnav.planners.field_solvers import (
    BlockCycle,
    _identity_padded,
    _padded_groups,
    field_budgets,
)
from panelnav.planners.fields import (
    FieldBatch,
    FieldProblem,
    robot_panel_sets,
)
from panelnav.planners.geometry import PanelArrays, concatenate_panels
from panelnav.planners.panel import (
    TWO_PI,
    cross_influence_matrix,
    influence_matrix,
    paired_velocity_influence,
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
    # Bordered per field: gained base panels not on its body, and its exposed panels.
    added = concatenate_panels([sets.base.subset(gained), sets.exposed])
    n_gained = len(gained)
    border = np.zeros((c, added.count), dtype=bool)
    border[:, :n_gained] = own_new[gained][None, :] != np.arange(c)[:, None]
    border[sets.exposed_owner, n_gained + np.arange(sets.exposed.count)] = True
    lost_index = np.flatnonzero(lost)
    products = _reduced_products(cycle, fields, lost_index, o_index, o_mask, added)
    if products is None:
        return None
    n_panels = m - len(lost_index) - o_mask.sum(axis=1) + border.sum(axis=1)
    result = _bordered_fields(problem, products, added, border, n_panels)
    if result is None:
        return None
    velocity, a_max, a, omega = result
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


def _reduced_products(
    cycle: BlockCycle,
    fields: np.ndarray,
    lost: np.ndarray,
    o_index: np.ndarray,
    o_mask: np.ndarray,
    added: PanelArrays,
) -> np.ndarray | None:
    """``F_k J_KK⁻¹ V_k`` for every field k, (c, 3 + a, 2 + a), from the cycle's ``G``.

    The functionals ``F_k`` (rows) are the velocity at robot k per unit strength on each base
    panel (x and y), the lengths ``L`` and the rows of ``J`` at the a added panels' control
    points; the vectors ``V_k`` (columns) are ``W_k``, ``L`` and the columns of ``J`` of the
    added panels. ``K`` is the base less the ``lost`` panels and field k's own (``o_index``,
    padded by ``o_mask``). Both removals act on these small products only: with
    ``f G v``, ``f G_:R``, ``(G v)_R`` and ``G_RR`` for a removed set R,
    ``f J⁻¹ v = f G v - (f G_:R) G_RR⁻¹ (G v)_R`` (whatever f and v are on R), first for the
    lost panels, shared by all fields, then for each field's own. None if a removed block is
    singular or amplifies by more than ``MAX_UPDATE_GROWTH``.
    """
    g, g_t = cycle.factor.inverse, cycle.inverse_t
    base = cycle.sets.base
    c, w_own = o_index.shape
    # Velocity at robot k per unit strength on each base panel: u = -(ln(r1/r2) t + β n) / 2π.
    log_ratio, beta = cycle.log_ratio[fields], cycle.beta[fields]
    velocity_rows = np.stack(
        [log_ratio * base.tangents[:, 0] + beta * base.normals[:, 0],
         log_ratio * base.tangents[:, 1] + beta * base.normals[:, 1]],
        axis=1,
    )  # fmt: skip
    velocity_rows *= -1.0 / TWO_PI  # (c, 2, m)
    w_products = cycle.w_products[fields]  # (c, m): G W_k
    shared_rows = np.vstack([base.lengths, cross_influence_matrix(added, base)])  # (1 + a, m)
    shared_columns = np.column_stack([base.lengths, cross_influence_matrix(base, added)])
    g_columns = np.column_stack([cycle.l_product, g @ shared_columns[:, 1:]])  # G V, (m, 1 + a)
    rows_g = shared_rows @ g  # F G, (1 + a, m)
    n_f, n_v = 3 + added.count, 2 + added.count
    # Every product over [F, E_O] x [V, E_O], E_O the unit vectors on the field's own panels.
    own_columns = g_t[o_index]  # (c, w, m): G_:o
    products = np.empty((c, n_f + w_own, n_v + w_own))
    products[:, :2, 0] = np.einsum("cdm,cm->cd", velocity_rows, w_products)
    products[:, :2, 1:n_v] = velocity_rows @ g_columns
    products[:, :2, n_v:] = np.einsum("cdm,cwm->cdw", velocity_rows, own_columns)
    products[:, 2:n_f, 0] = w_products @ shared_rows.T
    products[:, 2:n_f, 1:n_v] = shared_rows @ g_columns
    products[:, 2:n_f, n_v:] = rows_g[:, o_index].transpose(1, 0, 2)
    products[:, n_f:, 0] = np.take_along_axis(w_products, o_index, axis=1)
    products[:, n_f:, 1:n_v] = g_columns[o_index]
    own_block = np.take_along_axis(
        own_columns, o_index[:, None, :], axis=2
    )  # [k, r, s] G[o_s, o_r]
    products[:, n_f:, n_v:] = own_block.transpose(0, 2, 1)
    if len(lost):
        everything = np.ones((1, len(lost)), dtype=bool)
        lost_inverse = _padded_inverse_checked(g[np.ix_(lost, lost)][None], everything)
        if lost_inverse is None:
            return None
        # f G_:B G_BB⁻¹ for the rows that differ per field (the velocity, the own panels) and
        # for the shared ones; (G v)_B for the columns that differ per field (W_k, the own
        # panels) and for the shared ones. The shared x shared block is corrected once.
        field_left = (
            np.concatenate(
                [velocity_rows @ g[:, lost], g[o_index[:, :, None], lost[None, None, :]]], axis=1
            )
            @ lost_inverse[0]
        )  # (c, 2 + w, b)
        shared_left = rows_g[:, lost] @ lost_inverse[0]  # (1 + a, b)
        field_right = np.concatenate(
            [w_products[:, lost][:, :, None], g[lost[None, :, None], o_index[:, None, :]]], axis=2
        )  # (c, b, 1 + w)
        shared_right = g_columns[lost]  # (b, 1 + a)
        field_rows = np.r_[0:2, n_f : n_f + w_own][:, None]
        field_cols = np.r_[0:1, n_v : n_v + w_own][None, :]
        products[:, field_rows, field_cols] -= field_left @ field_right
        products[:, field_rows, np.arange(1, n_v)[None, :]] -= field_left @ shared_right
        products[:, np.arange(2, n_f)[:, None], field_cols] -= shared_left @ field_right
        products[:, 2:n_f, 1:n_v] -= shared_left @ shared_right
    # Each field's own panels; padding slots carry nothing.
    products[:, :n_f, n_v:] *= o_mask[:, None, :]
    products[:, n_f:, :n_v] *= o_mask[:, :, None]
    own_inverse = _padded_inverse_checked(products[:, n_f:, n_v:], o_mask)
    if own_inverse is None:
        return None
    return products[:, :n_f, :n_v] - products[:, :n_f, n_v:] @ (
        own_inverse @ products[:, n_f:, :n_v]
    )


def _bordered_fields(
    problem: FieldProblem,
    products: np.ndarray,
    added: PanelArrays,
    border: np.ndarray,
    n_panels: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """``(velocity (c, 2) m/s, a_max, a, omega m²/s)`` of every field, its ``border`` (c, a)
    added panels bordered on by a Schur complement, from :func:`_reduced_products`; None if a
    Schur complement cannot be inverted."""
    c, a = border.shape
    rhs_w = products[:, :3, 0]  # (velocity x, velocity y, L) · J_KK⁻¹ W
    rhs_l = products[:, :3, 1]  # the same of J_KK⁻¹ L
    y_w = np.zeros((c, a))
    y_l = np.zeros((c, a))
    l_border = np.where(border, added.lengths[None, :], 0.0)
    if a:
        schur = influence_matrix(added)[None] - products[:, 3:, 2:]
        schur_inverse = _padded_inverse_checked(schur, border)
        if schur_inverse is None:
            return None
        free = problem.free_velocity(np.broadcast_to(added.midpoints, (c, a, 2)))
        w_border = np.einsum("kai,ai->ka", free, added.normals)
        residual_w = np.where(border, w_border - products[:, 3:, 0], 0.0)
        residual_l = np.where(border, l_border - products[:, 3:, 1], 0.0)
        y_w = np.where(border, np.einsum("kij,kj->ki", schur_inverse, residual_w), 0.0)
        y_l = np.where(border, np.einsum("kij,kj->ki", schur_inverse, residual_l), 0.0)
        rhs_w = rhs_w - np.einsum("kfa,ka->kf", products[:, :3, 2:], y_w)
        rhs_l = rhs_l - np.einsum("kfa,ka->kf", products[:, :3, 2:], y_l)
    lkw = rhs_w[:, 2] + np.einsum("ka,ka->k", l_border, y_w)
    lkl = rhs_l[:, 2] + np.einsum("ka,ka->k", l_border, y_l)
    a_max, push = field_budgets(problem, lkw, lkl, n_panels)
    omega = lkw - push * lkl
    points = problem.positions
    velocity = problem.free_velocity(points)
    velocity = velocity + rhs_w[:, :2] - push[:, None] * rhs_l[:, :2]
    if a:
        influence = paired_velocity_influence(points[:, None, :], added.starts, added.ends)
        influence = np.where(border[..., None], influence, 0.0)
        velocity = velocity + np.einsum("kai,ka->ki", influence, y_w - push[:, None] * y_l)
    return velocity, a_max, push, omega

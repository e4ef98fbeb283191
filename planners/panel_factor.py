"""The all-panel system matrix and its explicit inverse, updated rather than refactorised when a
later system in the same control cycle shares most of its panels.

Within one planning cycle the coordinator may solve the fields more than once on nearly the
same panels (goal proxies move only goals; the passage-yield test drops the few bodies that
block a passage, and takes those fields from the cycle's inverse directly,
:mod:`panelnav.planners.field_updates`, with this update as its fallback). Refactorising costs
O(m³); removing ``r`` panels from a known inverse and bordering ``e`` new ones on costs
O(m² (r + e)):

- removal: with ``M⁻¹ = [[P, Q], [R, S]]`` (kept/removed), the kept block's inverse is
  ``P - Q S⁻¹ R``;
- bordering: for ``N = [[A, B], [C, D]]`` with ``A⁻¹`` known and ``T = D - C A⁻¹ B``,
  ``N⁻¹ = [[A⁻¹ + A⁻¹ B T⁻¹ C A⁻¹, -A⁻¹ B T⁻¹], [-T⁻¹ C A⁻¹, T⁻¹]]``.

Panels are matched by their exact end points, so shared panels keep their matrix entries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from panelnav.planners.geometry import PanelArrays
from panelnav.planners.panel import cross_influence_matrix, influence_matrix

MAX_UPDATE_FRACTION = 0.25
"""Above this fraction of panels removed plus added, an update costs about as much as a new
factorisation (and loses more accuracy), so the matrix is factorised afresh."""

MAX_UPDATE_GROWTH = 1e6
"""Largest 1-norm condition number of a Schur block an update or a partitioned inverse may
invert; beyond it the matrix is factorised afresh with pivoting."""


@dataclass(frozen=True)
class PanelFactor:
    """``J`` of a panel set (spec §1) and its explicit inverse (None if ``J`` is singular)."""

    keys: np.ndarray
    """(m, 4) panel start and end points, metres; identifies each panel."""
    matrix: np.ndarray
    """(m, m) ``J``, dimensionless."""
    inverse: np.ndarray | None
    """(m, m) ``J⁻¹``, or None when ``J`` is singular or not finite."""
    updated: bool = False
    """Whether this factor was derived from an earlier one rather than factorised."""


def _panel_keys(panels: PanelArrays) -> np.ndarray:
    return np.ascontiguousarray(np.concatenate([panels.starts, panels.ends], axis=1))


def match_keys(known: np.ndarray, query: np.ndarray) -> np.ndarray:
    """(q,) row of ``known`` (m, 4) equal to each row of ``query`` (q, 4), or -1.

    Panel keys (start and end points) are compared as raw bytes, by a sorted search.
    """
    row = np.dtype((np.void, known.dtype.itemsize * known.shape[1]))
    known_rows = np.ascontiguousarray(known).view(row).ravel()
    query_rows = np.ascontiguousarray(query, dtype=known.dtype).view(row).ravel()
    if len(known_rows) == 0 or len(query_rows) == 0:
        return np.full(len(query_rows), -1)
    order = np.argsort(known_rows, kind="stable")
    position = np.minimum(np.searchsorted(known_rows[order], query_rows), len(known_rows) - 1)
    return np.where(known_rows[order][position] == query_rows, order[position], -1)


RECURSION_MIN_SIZE = 64
"""Below this size :func:`explicit_inverse` hands the matrix to LAPACK directly. LAPACK is slow
on small matrices too (a 104 × 104 inverse takes 0.28 ms, two 52 × 52 ones and their products
less than half that): 64 makes a 417-panel inverse 4.6 ms instead of 5.1 ms with 160."""


def explicit_inverse(matrix: np.ndarray) -> np.ndarray | None:
    """Explicit inverse of a square matrix, or None if it is singular or not finite.

    Large matrices are inverted by 2 × 2 block partitioning (the inverse of the leading block
    and of its Schur complement, recursively, joined by matrix products), which runs at matrix
    product speed, about three times as fast as LAPACK's getrf + getri (4.6 against 13 ms for
    417 panels). Without pivoting across the blocks it is only used while both blocks are well
    conditioned (1-norm condition at most :data:`MAX_UPDATE_GROWTH`); otherwise LAPACK's
    pivoted LU (getrf + getri) is used.
    """
    if not np.all(np.isfinite(matrix)):
        return None
    inverse = _partitioned_inverse(matrix)
    return inverse if inverse is not None else _lapack_inverse(matrix)


def _lapack_inverse(matrix: np.ndarray) -> np.ndarray | None:
    lu, piv, info = scipy.linalg.lapack.dgetrf(matrix)
    if info != 0:
        return None
    inverse, info = scipy.linalg.lapack.dgetri(lu, piv)
    return inverse if info == 0 else None


def _well_conditioned(block: np.ndarray, inverse: np.ndarray | None) -> bool:
    if inverse is None:
        return False
    condition = np.abs(inverse).sum(axis=0).max() * np.abs(block).sum(axis=0).max()
    return bool(np.isfinite(condition) and condition <= MAX_UPDATE_GROWTH)


def _partitioned_inverse(matrix: np.ndarray) -> np.ndarray | None:
    """Block-partitioned inverse; None when a block is singular or ill conditioned."""
    size = len(matrix)
    if size < RECURSION_MIN_SIZE:
        inverse = _lapack_inverse(matrix)
        return inverse if _well_conditioned(matrix, inverse) else None
    half = size // 2
    a, b = matrix[:half, :half], matrix[:half, half:]
    c, d = matrix[half:, :half], matrix[half:, half:]
    a_inverse = _partitioned_inverse(a)
    if a_inverse is None:
        return None
    a_inverse_b = a_inverse @ b
    c_a_inverse = c @ a_inverse
    schur = c @ a_inverse_b
    np.subtract(d, schur, out=schur)
    s_inverse = _partitioned_inverse(schur)
    if s_inverse is None:
        return None
    # The four blocks written in place (no temporaries of the block size).
    inverse = np.empty(matrix.shape, dtype=matrix.dtype)
    top_right, bottom_left = inverse[:half, half:], inverse[half:, :half]
    np.matmul(a_inverse_b, s_inverse, out=top_right)  # X = A⁻¹ B S⁻¹
    np.matmul(top_right, c_a_inverse, out=inverse[:half, :half])
    inverse[:half, :half] += a_inverse
    np.negative(top_right, out=top_right)
    np.matmul(s_inverse, c_a_inverse, out=bottom_left)
    np.negative(bottom_left, out=bottom_left)
    inverse[half:, half:] = s_inverse
    return inverse


def factorise(panels: PanelArrays) -> PanelFactor:
    """``J`` of ``panels`` and its inverse, from scratch (O(m³)).

    The inverse is that of ``Jᵀ``, transposed (a view): solvers use ``J⁻ᵀ`` row by row and
    find it C-contiguous without a copy.
    """
    matrix = influence_matrix(panels)
    inverse_t = explicit_inverse(matrix.T)
    return PanelFactor(_panel_keys(panels), matrix, None if inverse_t is None else inverse_t.T)


def _small_inverse(block: np.ndarray) -> np.ndarray | None:
    """Inverse of a small Schur block, or None if it is singular or amplifies too much."""
    if block.size == 0:
        return block.copy()
    inverse = _lapack_inverse(block) if np.all(np.isfinite(block)) else None
    return inverse if _well_conditioned(block, inverse) else None


def panel_factor(panels: PanelArrays, prior: PanelFactor | None = None) -> PanelFactor:
    """``J`` and ``J⁻¹`` of ``panels``, derived from ``prior`` when the two share most panels.

    Args:
        panels: the m panels of the new system.
        prior: the factor of an earlier panel set, or None.

    Returns:
        The factor of ``panels``. It is updated from ``prior`` (O(m² (r + e)) for r panels
        removed and e added) when ``prior`` has an inverse, at most
        :data:`MAX_UPDATE_FRACTION` of the panels changed and every Schur block involved is
        well conditioned; otherwise ``J`` is built and inverted afresh. Both agree to
        rounding (relative ~1e-12 for well-conditioned systems).
    """
    keys = _panel_keys(panels)
    if prior is None or prior.inverse is None or len(keys) == 0:
        return factorise(panels)
    if keys.shape == prior.keys.shape and np.array_equal(keys, prior.keys):
        return prior
    found = match_keys(prior.keys, keys)
    common_new = np.flatnonzero(found >= 0)
    added_new = np.flatnonzero(found < 0)
    common_old = found[common_new]
    removed_old = np.setdiff1d(np.arange(len(prior.keys)), common_old)
    changed = len(added_new) + len(removed_old)
    if len(common_new) == 0 or changed > MAX_UPDATE_FRACTION * max(len(keys), 1):
        return factorise(panels)
    inverse = prior.inverse
    # Removal: the inverse of the shared panels' block.
    kept = _block(inverse, common_old, common_old)
    if len(removed_old):
        s_inverse = _small_inverse(_block(inverse, removed_old, removed_old))
        if s_inverse is None:
            return factorise(panels)
        q = _block(inverse, common_old, removed_old)
        r = _block(inverse, removed_old, common_old)
        kept -= q @ (s_inverse @ r)
    shared_matrix = _block(prior.matrix, common_old, common_old)
    if len(added_new) == 0:
        return PanelFactor(keys, shared_matrix, kept, updated=True)
    # Bordering: the added panels' rows and columns.
    shared, added = panels.subset(common_new), panels.subset(added_new)
    b = cross_influence_matrix(shared, added)  # (c, e): shared targets, added sources
    c = cross_influence_matrix(added, shared)  # (e, c)
    d = influence_matrix(added)
    x = kept @ b  # A⁻¹ B
    y = c @ kept  # C A⁻¹
    t_inverse = _small_inverse(d - c @ x)
    if t_inverse is None:
        return factorise(panels)
    x_t = x @ t_inverse
    kept += x_t @ y
    # Scattered straight into the new panels' order.
    matrix = _assemble(common_new, added_new, shared_matrix, b, c, d)
    new_inverse = _assemble(common_new, added_new, kept, -x_t, -t_inverse @ y, t_inverse)
    return PanelFactor(keys, matrix, new_inverse, updated=True)


def _assemble(
    shared: np.ndarray,
    added: np.ndarray,
    top_left: np.ndarray,
    top_right: np.ndarray,
    bottom_left: np.ndarray,
    bottom_right: np.ndarray,
) -> np.ndarray:
    """The matrix whose (shared, added) blocks are given, in the order of the positions
    ``shared`` and ``added`` (which together list every row once)."""
    size = len(shared) + len(added)
    out = np.empty((size, size), dtype=top_left.dtype)
    out[np.ix_(shared, shared)] = top_left
    out[np.ix_(shared, added)] = top_right
    out[np.ix_(added, shared)] = bottom_left
    out[np.ix_(added, added)] = bottom_right
    return out


def _block(matrix: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``matrix[rows][:, cols]`` as a new array (two takes: faster than ``np.ix_``)."""
    return np.take(np.take(matrix, rows, axis=0), cols, axis=1)

"""Approximate batched fields for very many robots: nearest robots exactly, far ones as multipoles.

The push ``a`` comes from the global flux budget, so the convergence condition of the whole
field holds (spec §4). World frame, metres, seconds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.spatial

from panelnav.planners.fields import FieldBatch, FieldProblem, _free_velocity_batch
from panelnav.planners.geometry import (
    PanelArrays,
    polygon_panels,
    split_segments,
)
from panelnav.planners.panel import (
    TWO_PI,
    budget_terms,
    influence_matrices,
    paired_velocity_influence,
)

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

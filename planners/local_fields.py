"""Approximate batched fields for very many robots: nearest robots exactly, far ones as multipoles.

Robot k's field keeps the obstacles, the robots stuck to them and its nearest robots as one
panel system (the obstacle block eliminated once for all fields, panel blocks shared between
fields), the robots nearest its goal as panels each solved on its own, and every other robot
body as the far field of its isolated solution, summed over square cells (one-level
multipoles, :mod:`panelnav.planners.far_field`). The push ``a`` comes from the global flux
budget, so the convergence condition of the whole field holds (spec §4). World frame, metres,
seconds; matrices in single precision, solves in double.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import scipy.spatial

from panelnav.planners import kernels
from panelnav.planners.far_field import (
    KERNEL_CHUNK,
    _block_far,
    _block_terms,
    _BlockTerms,
    _far,
    _far_bodies,
    _far_excluded,
    _FarBodies,
    _FarField,
    _IsolatedResponse,
    _row_chunks,
    _without_push_of,
)
from panelnav.planners.fields import (
    FieldBatch,
    FieldProblem,
    _no_panel_batch,
)
from panelnav.planners.geometry import (
    bounding_boxes,
    polygon_pair_distances,
    polygon_panels,
    split_segments,
    vertex_means,
)
from panelnav.planners.panel import (
    TWO_PI,
    budget_terms,
    influence_matrices,
)

ANCHOR_GAP = 0.2
"""Gap below which a robot body joins the obstacle block, in units of its bounding-box
diagonal (:func:`_anchored_bodies`)."""

# ---------------------------------------------------------------------------------------------
# Isolated responses: every body alone, per unit push and per unit uniform stream
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Shapes:
    """Every body as a rotated and translated copy of a canonical polygon, with the panels and
    the inverse panel matrix ``K`` of each canonical polygon on its own."""

    shape: np.ndarray  # (B,) canonical polygon of each body
    rotation: np.ndarray  # (B, 2, 2) body frame = mean + rotation @ canonical
    mean: np.ndarray  # (B, 2) mean vertex, metres
    starts: np.ndarray  # (S, w, 2) canonical panel starts, metres (padded)
    ends: np.ndarray  # (S, w, 2) canonical panel ends, metres
    mask: np.ndarray  # (S, w) real panels
    inverse: np.ndarray  # (S, w, w) K of each canonical polygon, zero off its panels

    def panels(self, bodies: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World-frame ``(starts, ends, mask)`` (..., w, 2) of the panels of ``bodies``."""
        shape = self.shape[bodies]
        rotation = self.rotation[bodies][..., None, :, :]
        mean = self.mean[bodies][..., None, :]

        def place(points: np.ndarray) -> np.ndarray:
            x, y = points[..., 0], points[..., 1]
            px = mean[..., 0] + rotation[..., 0, 0] * x + rotation[..., 0, 1] * y
            py = mean[..., 1] + rotation[..., 1, 0] * x + rotation[..., 1, 1] * y
            return np.stack([px, py], axis=-1)

        return place(self.starts[shape]), place(self.ends[shape]), self.mask[shape]


def _canonical_panels(
    polygons: list[np.ndarray], max_panel_length: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Padded ``(starts (S, w, 2), ends, mask (S, w))`` of the edges of each polygon, split to
    ``max_panel_length``."""
    sets = []
    for polygon in polygons:
        if max_panel_length is None:
            sets.append((polygon, np.roll(polygon, -1, axis=0)))
        else:
            panels = polygon_panels([polygon], max_panel_length)
            sets.append((panels.starts, panels.ends))
    width = max(len(a) for a, _ in sets)
    starts = np.zeros((len(sets), width, 2))
    ends = np.zeros((len(sets), width, 2))
    mask = np.zeros((len(sets), width), dtype=bool)
    for i, (a, b) in enumerate(sets):
        starts[i, : len(a)], ends[i, : len(b)], mask[i, : len(a)] = a, b, True
    return starts, ends, mask


def _isolated_responses(
    bodies: tuple[np.ndarray, ...], max_panel_length: float | None
) -> tuple[_IsolatedResponse, _Shapes]:
    """Every body alone, solved once per shape: bodies equal up to a translation and a rotation
    share the solution of a canonical copy (first edge along +x, mean vertex at the origin),
    rotated back."""
    count = len(bodies)
    sizes = np.array([len(b) for b in bodies])
    shape = np.zeros(count, dtype=int)
    rotation = np.zeros((count, 2, 2))
    mean = np.zeros((count, 2))
    canonical_polygons: list[np.ndarray] = []
    for size in np.unique(sizes):
        members = np.flatnonzero(sizes == size)
        poly = np.stack([bodies[i] for i in members])
        mean[members] = poly.mean(axis=1)
        edge = poly[:, 1] - poly[:, 0]
        angle = np.arctan2(edge[:, 1], edge[:, 0])
        cos, sin = np.cos(angle), np.sin(angle)
        rotation[members] = np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2)
        canonical = (poly - mean[members][:, None]) @ rotation[members]
        key = np.round(canonical.reshape(len(members), -1) * 1e9).astype(np.int64)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        shape[members] = len(canonical_polygons) + inverse.reshape(-1)
        canonical_polygons.extend(canonical[first])
    starts, ends, mask = _canonical_panels(canonical_polygons, max_panel_length)
    ends = np.where(mask[..., None], ends, starts + np.array([1.0, 0.0]))
    delta = ends - starts
    lengths = np.where(mask, np.hypot(delta[..., 0], delta[..., 1]), 0.0)
    normals = (
        np.stack([delta[..., 1], -delta[..., 0]], axis=-1)
        / np.hypot(delta[..., 0], delta[..., 1])[..., None]
    )
    mids = 0.5 * (starts + ends)
    pair = mask[:, :, None] & mask[:, None, :]
    eye = np.eye(mask.shape[1], dtype=bool)[None]
    matrix = np.where(pair, influence_matrices(starts, ends), np.where(eye, 1.0, 0.0))
    inverse = np.where(pair, np.linalg.inv(matrix), 0.0)
    rhs = np.concatenate([lengths[..., None], normals * mask[..., None]], axis=2)
    solved = inverse @ rhs  # (S, w, 3)
    centre = (lengths[..., None] * mids).sum(axis=1) / lengths.sum(axis=1)[:, None]
    arm = (mids - centre[:, None, :]) * lengths[..., None]
    kappa = np.einsum("gs,gs->g", lengths, solved[..., 0])
    mu = np.einsum("gs,gsj->gj", lengths, solved[..., 1:])
    dipole_l = np.einsum("gsi,gs->gi", arm, solved[..., 0])
    dipole_w = np.einsum("gsi,gsj->gij", arm, solved[..., 1:])
    response = _IsolatedResponse(
        centres=mean + (rotation @ centre[shape][..., None])[..., 0],
        kappa=kappa[shape],
        mu=(rotation @ mu[shape][..., None])[..., 0],
        dipole_w=rotation @ dipole_w[shape] @ rotation.transpose(0, 2, 1),
        dipole_l=(rotation @ dipole_l[shape][..., None])[..., 0],
    )
    return response, _Shapes(shape, rotation, mean, starts, ends, mask, inverse)


# ---------------------------------------------------------------------------------------------
# Exact bodies and their panels
# ---------------------------------------------------------------------------------------------


def _nearest_other_bodies(
    tree: scipy.spatial.cKDTree | None,
    candidates: np.ndarray,
    points: np.ndarray,
    own: np.ndarray,
    count: int,
    dropped: np.ndarray,
) -> np.ndarray:
    """(n, count) the ``count`` candidate bodies nearest to each point, excluding ``own[k]``
    and the ``dropped`` bodies; -1 where there are fewer. ``tree`` holds the candidates'
    centres."""
    available = len(candidates) - int(np.isin(candidates, dropped).sum())
    available -= int(np.isin(own, candidates).all())
    count = min(count, max(available, 0))
    if count <= 0 or tree is None:
        return np.full((len(points), 1), -1)
    _, found = tree.query(points, k=min(count + 1 + len(dropped), len(candidates)))
    found = candidates[np.asarray(found).reshape(len(points), -1)]
    skip = found == own[:, None]
    if len(dropped):
        skip |= np.isin(found, dropped)
    order = np.argsort(skip, axis=1, kind="stable")
    chosen = np.take_along_axis(found, order, axis=1)[:, :count]
    return np.where(np.take_along_axis(skip, order, axis=1)[:, :count], -1, chosen)


def _anchored_bodies(problem: FieldProblem) -> np.ndarray:
    """(B,) robot bodies that overlap an obstacle or come within :data:`ANCHOR_GAP` of their
    bounding-box diagonal of one, and the robot bodies joined to those by chains of overlaps.

    The local solver keeps them in the obstacle block of every field: a multipole cannot
    stand for a body whose neighbour's panels lie inside it or right next to it."""
    pieces = problem.pieces
    count = len(problem.bodies)
    robot = problem.body_robot >= 0
    if robot.all() or not robot.any():
        return np.zeros(count, dtype=bool)
    first = [pieces.body_index[pieces.cover_piece]]
    second = [pieces.cover_body]
    boxes = bounding_boxes(problem.bodies)
    size = np.hypot(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    margin = ANCHOR_GAP * size
    robots, obstacles = np.flatnonzero(robot), np.flatnonzero(~robot)
    lower = boxes[robots, None, :2] - margin[robots, None, None]
    upper = boxes[robots, None, 2:] + margin[robots, None, None]
    meet = np.all(
        (lower <= boxes[None, obstacles, 2:]) & (boxes[None, obstacles, :2] <= upper), axis=-1
    )
    rows, cols = np.nonzero(meet)
    pairs = np.column_stack([robots[rows], obstacles[cols]])
    close = polygon_pair_distances(problem.bodies, pairs) < margin[pairs[:, 0]]
    first.append(pairs[close, 0])
    second.append(pairs[close, 1])
    graph = scipy.sparse.coo_matrix(
        (np.ones(sum(len(x) for x in first)), (np.concatenate(first), np.concatenate(second))),
        shape=(count, count),
    )
    _, label = scipy.sparse.csgraph.connected_components(graph, directed=False)
    return robot & np.isin(label, label[~robot])


def _robot_body_tree(
    problem: FieldProblem, anchored: np.ndarray
) -> tuple[np.ndarray, scipy.spatial.cKDTree | None]:
    """The robot bodies not ``anchored`` (:func:`_anchored_bodies`) and a k-d tree of their
    mean vertices (None without such bodies)."""
    robot_bodies = np.flatnonzero((problem.body_robot >= 0) & ~anchored)
    centres = vertex_means([problem.bodies[b] for b in robot_bodies])
    return robot_bodies, scipy.spatial.cKDTree(centres) if len(robot_bodies) else None


def _exact_sets(
    problem: FieldProblem,
    neighbours: int,
    goal_neighbours: int,
    dropped: np.ndarray,
    robot_tree: tuple[np.ndarray, scipy.spatial.cKDTree | None],
) -> tuple[np.ndarray, np.ndarray]:
    """Robot bodies kept exactly: ``(near (n, k1), goal (n, k2))`` body indices, -1 padded.

    ``near``: the ``neighbours`` robot bodies nearest each robot; ``goal``: the
    ``goal_neighbours`` nearest its goal, less those already in ``near`` (own body and
    ``dropped`` bodies excluded). ``robot_tree``: :func:`_robot_body_tree`.
    """
    robot_bodies, tree = robot_tree
    own = problem.robot_body
    near = _nearest_other_bodies(tree, robot_bodies, problem.positions, own, neighbours, dropped)
    goal = _nearest_other_bodies(tree, robot_bodies, problem.goals, own, goal_neighbours, dropped)
    duplicate = (goal[:, :, None] == near[:, None, :]).any(axis=2)
    return near, np.where(duplicate, -1, goal)


@dataclass(frozen=True)
class _PanelTable:
    """Every panel of every union piece (split to ``max_panel_length``), body by body."""

    starts: np.ndarray  # (p, 2) metres
    ends: np.ndarray  # (p, 2) metres
    mids: np.ndarray  # (p, 2) control points, metres
    normals: np.ndarray  # (p, 2) outward unit normals
    lengths: np.ndarray  # (p,) metres
    piece: np.ndarray  # (p,) piece each panel lies on
    body: np.ndarray  # (p,) body each panel belongs to
    hidden: np.ndarray  # (p,) covered by an obstacle body: in no field
    slots: np.ndarray  # (B, w) panels of each body, -1 past its last
    obstacle: np.ndarray  # (m_o,) block panels (obstacle and anchored bodies) not hidden
    cover_offset: np.ndarray  # (pieces + 1,) CSR offsets of each piece's robot coverers
    cover_robot: np.ndarray  # robot bodies covering each piece (CSR values)


def _panel_table(problem: FieldProblem, anchored: np.ndarray) -> _PanelTable:
    """Split every piece into panels and index them per body and per covering robot body;
    the obstacle block takes the panels of the obstacles and of the ``anchored`` bodies."""
    pieces = problem.pieces
    starts, ends, parent = split_segments(pieces.starts, pieces.ends, problem.max_panel_length)
    delta = ends - starts
    lengths = np.hypot(delta[:, 0], delta[:, 1])
    normals = np.stack([delta[:, 1], -delta[:, 0]], axis=1) / lengths[:, None]
    body = pieces.body_index[parent]
    n_bodies = len(problem.bodies)
    is_obstacle = problem.body_robot < 0
    by_obstacle = is_obstacle[pieces.cover_body]
    static = np.zeros(pieces.count, dtype=bool)
    static[pieces.cover_piece[by_obstacle]] = True
    by_robot = ~by_obstacle
    counts = np.bincount(pieces.cover_piece[by_robot], minlength=pieces.count)
    offset = np.concatenate([[0], np.cumsum(counts)])
    per_body = np.bincount(body, minlength=n_bodies)
    width = max(int(per_body.max()) if len(per_body) else 0, 1)
    rank = np.arange(len(body)) - (np.cumsum(per_body) - per_body)[body]
    slots = np.full((n_bodies, width), -1)
    slots[body, rank] = np.arange(len(body))
    hidden = static[parent]
    return _PanelTable(
        starts=starts,
        ends=ends,
        mids=0.5 * (starts + ends),
        normals=normals,
        lengths=lengths,
        piece=parent,
        body=body,
        hidden=hidden,
        slots=slots,
        obstacle=np.flatnonzero((is_obstacle | anchored)[body] & ~hidden),
        cover_offset=offset,
        cover_robot=pieces.cover_body[by_robot],
    )


def _covered_by(
    table: _PanelTable, panels: np.ndarray, rows: np.ndarray, exact: np.ndarray
) -> np.ndarray:
    """(c,) whether panel ``panels[j]`` is covered by an exact body ``exact[rows[j]]``."""
    piece = table.piece[panels]
    count = table.cover_offset[piece + 1] - table.cover_offset[piece]
    owner = np.repeat(np.arange(len(panels)), count)
    local = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    coverer = table.cover_robot[table.cover_offset[piece][owner] + local]
    inside = (exact[rows[owner]] == coverer[:, None]).any(axis=1)
    return np.bincount(owner, weights=inside, minlength=len(panels)) > 0


@dataclass(frozen=True)
class _Group:
    """One group of exact panels per field, packed to the front of each row."""

    index: np.ndarray  # (n, W) panel ids (0 where masked)
    mask: np.ndarray  # (n, W)


def _group(table: _PanelTable, bodies: np.ndarray, exact: np.ndarray) -> _Group:
    """The panels of bodies ``bodies`` (n, k) in each field, less those covered by an obstacle
    or by an exact body ``exact`` (n, e) of that field."""
    n, k = bodies.shape
    index = np.where(bodies[:, :, None] >= 0, table.slots[np.maximum(bodies, 0)], -1)
    index = index.reshape(n, k * table.slots.shape[1])
    mask = index >= 0
    index = np.maximum(index, 0)
    mask &= ~table.hidden[index]
    piece = table.piece[index]
    rows, cols = np.nonzero(mask & (table.cover_offset[piece + 1] > table.cover_offset[piece]))
    if len(rows):
        covered = _covered_by(table, index[rows, cols], rows, exact)
        mask[rows[covered], cols[covered]] = False
    order = np.argsort(~mask, axis=1, kind="stable")
    width = int(mask.sum(axis=1).max())
    index = np.take_along_axis(index, order, axis=1)[:, :width]
    mask = np.take_along_axis(mask, order, axis=1)[:, :width]
    return _Group(np.where(mask, index, 0), mask)


def _buckets(counts: np.ndarray) -> list[tuple[np.ndarray, int]]:
    """Fields grouped by panel count for batched solves: ``[(rows, width), ...]``; most fields
    share the common width, the few with more panels get a second batch."""
    rows = np.flatnonzero(counts > 0)
    if len(rows) == 0:
        return []
    common = int(np.quantile(counts[rows], 0.9, method="higher"))
    small = rows[counts[rows] <= common]
    large = rows[counts[rows] > common]
    result = [(small, common)]
    if len(large):
        result.append((large, int(counts[large].max())))
    return result


# ---------------------------------------------------------------------------------------------
# Panel influences
# ---------------------------------------------------------------------------------------------


def _entries(
    target: tuple[np.ndarray, ...], source: tuple[np.ndarray, ...], out: np.ndarray
) -> None:
    """Entries ``J_ij = (1/2π) [ln(r1/r2) t_j·n_i + β n_j·n_i]`` (spec §1) into ``out``.

    ``target = (p_x, p_y, n_x, n_y)``: control points and unit normals; ``source = (A_x, A_y,
    B_x, B_y, t_x, t_y)``: panel ends and unit tangents. All are single-precision arrays that
    broadcast to ``out.shape``. A control point on a panel gets the outside limit β = +π.
    """
    px, py, nx, ny = target
    ax, ay, bx, by, tx, ty = source
    f32 = np.float32
    ux = px - ax  # p - A
    uy = py - ay
    vx = px - bx  # p - B
    vy = py - by
    dot = ux * vx  # (p - A)·(p - B)
    dot += uy * vy
    cross = uy * vx  # η L
    cross -= ux * vy
    cross += f32(0.0)  # -0 -> +0: atan2 gives +π on the panel
    ratio = ux * ux
    ratio += uy * uy
    vx *= vx
    vy *= vy
    vx += vy
    ratio /= vx
    log_ratio = np.log(ratio, out=ratio)
    beta = kernels.angle32(cross, dot, out=vx)  # vx is free; an output aliasing an input is slow
    scale = f32(1.0 / TWO_PI)
    tn = (tx * (0.5 * scale)) * nx  # t_j·n_i / 4π
    tn += (ty * (0.5 * scale)) * ny
    nn = (ty * scale) * nx  # n_j·n_i / 2π
    nn -= (tx * scale) * ny
    log_ratio *= tn
    beta *= nn
    np.add(beta, log_ratio, out=out)


def _single(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


def _panel_terms(
    mids: np.ndarray, normals: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Single-precision target and source components of :func:`_entries`, arrays (..., 2)."""
    mids, normals, starts, ends = (_single(x) for x in (mids, normals, starts, ends))
    delta = ends - starts
    length = np.hypot(delta[..., 0], delta[..., 1])
    tx, ty = delta[..., 0] / length, delta[..., 1] / length
    target = (mids[..., 0], mids[..., 1], normals[..., 0], normals[..., 1])
    source = (starts[..., 0], starts[..., 1], ends[..., 0], ends[..., 1], tx, ty)
    return target, source


def _normal_influence(
    mids: np.ndarray, normals: np.ndarray, starts: np.ndarray, ends: np.ndarray, diagonal: bool
) -> np.ndarray:
    """(c, m_t, m_s) single-precision entries of ``J`` (:func:`_entries`) of target control
    points against source panels, computed in cache-sized passes.

    Args:
        mids: (c, m_t, 2) control points, metres.
        normals: (c, m_t, 2) their unit normals.
        starts: (c, m_s, 2) panel starts, metres.
        ends: (c, m_s, 2) panel ends, metres (no zero-length panels).
        diagonal: targets and sources are the same panels; the diagonal is 1/2.
    """
    target, source = _panel_terms(mids, normals, starts, ends)
    count, m_t = target[0].shape
    m_s = source[0].shape[1]
    out = np.empty((count, m_t, m_s), dtype=np.float32)
    step = max(1, KERNEL_CHUNK // max(m_t * m_s, 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo in range(0, count, step):
            k = slice(lo, lo + step)
            _entries(
                tuple(x[k, :, None] for x in target), tuple(x[k, None, :] for x in source), out[k]
            )
    if diagonal:
        idx = np.arange(m_t)
        out[:, idx, idx] = np.float32(0.5)
    return out


def _cross_influence(
    mids: np.ndarray, normals: np.ndarray, starts: np.ndarray, ends: np.ndarray, by_target: bool
) -> np.ndarray:
    """(m_t, m_s) single-precision entries of ``J`` (:func:`_entries`) of control points
    (m_t, 2) against panels (m_s, 2), with the longer of the two axes innermost
    (``by_target``: the targets), in cache-sized runs of the outer axis."""
    target, source = _panel_terms(mids, normals, starts, ends)
    inner, outer = (target, source) if by_target else (source, target)
    out = np.empty((len(outer[0]), len(inner[0])), dtype=np.float32)
    step = max(1, KERNEL_CHUNK // max(len(inner[0]), 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo in range(0, len(out), step):
            k = slice(lo, lo + step)
            rows = tuple(x[k, None] for x in outer)
            cols = tuple(x[None, :] for x in inner)
            if by_target:
                _entries(cols, rows, out[k])
            else:
                _entries(rows, cols, out[k])
    return out.T if by_target else out


def _block_influence(target: np.ndarray, source: np.ndarray) -> np.ndarray:
    """(w, w, U) entries of ``J`` for U small blocks, the block index last so that every pass
    runs over long rows.

    Args:
        target: (4, w, U) components ``(p_x, p_y, n_x, n_y)`` of the blocks' control points.
        source: (6, w, U) components ``(A_x, A_y, B_x, B_y, t_x, t_y)`` of their panels.
    """
    w, count = target.shape[1], target.shape[2]
    out = np.empty((w, w, count), dtype=np.float32)
    step = max(1, KERNEL_CHUNK // max(w * w, 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo in range(0, count, step):
            k = slice(lo, lo + step)
            _entries(tuple(target[:, :, None, k]), tuple(source[:, None, :, k]), out[..., k])
    return out


def _body_components(
    table: _PanelTable, bodies: np.ndarray, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """Single-precision ``(target (4, w, B), source (6, w, B))`` components of
    :func:`_entries` for the first ``width`` panel slots of every body (-1 slots: panel 0)."""
    slots = np.maximum(table.slots[:, :width], 0).T  # (w, B)
    target, source = _panel_terms(
        table.mids[slots], table.normals[slots], table.starts[slots], table.ends[slots]
    )
    return np.stack(target), np.stack(source)


def _panel_velocity(
    starts: np.ndarray,
    ends: np.ndarray,
    mask: np.ndarray,
    strengths: np.ndarray,
    points: np.ndarray,
    derivative: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Complex velocity ``u_x - i u_y`` of panels and its derivative d/dz at one point per row.

    A panel from A to B with strength λ gives ``-(λ/2π) e^{-iθ} log((z - A)/(z - B))``.

    Args:
        starts: (n, m, 2) panel starts, metres.
        ends: (n, m, 2) panel ends, metres.
        mask: (n, m) real panels (the others are ignored).
        strengths: (n, m, c) strength columns, m/s.
        points: (n, 2) evaluation points, metres (not on a panel).
        derivative: also compute d/dz (else it is returned as zeros).

    Returns:
        ``(w, dw)``, each (n, c) complex: m/s and 1/s.
    """
    n, m = mask.shape
    columns = strengths.shape[-1]
    w = np.zeros((n, columns), dtype=complex)
    dw = np.zeros((n, columns), dtype=complex)
    if m == 0:
        return w, dw
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in _row_chunks(n, m):
            w[k], dw[k] = _panel_velocity_rows(
                starts[k], ends[k], mask[k], strengths[k], points[k], derivative
            )
    return w, dw


def _panel_velocity_rows(
    starts: np.ndarray,
    ends: np.ndarray,
    mask: np.ndarray,
    strengths: np.ndarray,
    points: np.ndarray,
    derivative: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_panel_velocity` on one chunk of rows, by real single-precision arithmetic on
    the offsets from the point."""
    f32 = np.float32
    px, py = points[:, 0:1], points[:, 1:2]
    ax, ay = (px - starts[..., 0]).astype(f32), (py - starts[..., 1]).astype(f32)  # z - A
    bx, by = (px - ends[..., 0]).astype(f32), (py - ends[..., 1]).astype(f32)  # z - B
    dx, dy = ax - bx, ay - by  # B - A
    scale = np.where(mask, f32(-1.0 / TWO_PI) / np.hypot(dx, dy), f32(0.0))
    ra = ax * ax
    ra += ay * ay
    rb = bx * bx
    rb += by * by
    log_ratio = f32(0.5) * np.log(np.where(mask, ra / rb, f32(1.0)))
    angle = kernels.angle32(ay * bx - ax * by, ax * bx + ay * by)
    # coefficient -(λ/2π) e^{-iθ} = scale λ (dx - i dy); log((z-A)/(z-B)) = log_ratio + i angle
    cr, ci = scale * dx, -scale * dy
    gr = cr * log_ratio - ci * angle
    gi = cr * angle + ci * log_ratio
    single = strengths.astype(f32)
    w = np.einsum("km,kmc->kc", gr, single) + 1j * np.einsum("km,kmc->kc", gi, single)
    if not derivative:
        return w, np.zeros_like(w)
    # d/dz log((z-A)/(z-B)) = 1/(z-A) - 1/(z-B)
    ra = np.where(mask, ra, f32(1.0))
    rb = np.where(mask, rb, f32(1.0))
    hr = ax / ra - bx / rb
    hi = by / rb - ay / ra
    dr = cr * hr - ci * hi
    di = cr * hi + ci * hr
    dw = np.einsum("km,kmc->kc", dr, single) + 1j * np.einsum("km,kmc->kc", di, single)
    return w, dw


# ---------------------------------------------------------------------------------------------
# Obstacles, eliminated by a Schur complement; the robot groups
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Obstacles:
    """The obstacle panels of every field, eliminated from its robot-panel systems.

    Fields whose block panels differ from the shared ones (``special``: an anchored robot's
    own field, or exact bodies covering block panels) get the shared inverse plus a low-rank
    correction, ``O_k⁻¹ = O⁻¹ + U_k C_k V_k`` (:func:`_low_rank_inverses`). Panel tables have
    one extra zero entry at panel index ``p`` (the number of panels) for padding.
    """

    index: np.ndarray  # (m_o,) panel ids
    visible: np.ndarray  # (n, m_o) obstacle panels in each field
    inverse: np.ndarray  # (m_o, m_o) inverse of the shared block panels, zero elsewhere
    special: np.ndarray  # (n,) position in the special factors, -1 for the shared inverse
    special_u: np.ndarray  # (s, m_o, q)
    special_c: np.ndarray  # (s, q, q)
    special_v: np.ndarray  # (s, q, m_o)
    rows: np.ndarray  # (p + 1, m_o) J entries of each panel's control point on obstacle panels
    cols: np.ndarray  # (m_o, p + 1) J entries of obstacle control points on each panel
    reduced: np.ndarray | None  # (p + 1, m_o) rows @ inverse; None: formed when asked
    body_cols: np.ndarray  # (B, w, m_o) J of obstacle control points on each body's own panels
    # (the four tables in single precision)

    @property
    def count(self) -> int:
        """Number of obstacle panels m_o."""
        return len(self.index)

    def reduced_rows(self, robots: np.ndarray, index: np.ndarray) -> np.ndarray:
        """(c, W, m_o) ``J_{group, obstacles} · O_k⁻¹`` for fields ``robots``, panels ``index``."""
        if self.reduced is None:
            out = self.rows[index] @ self.inverse.astype(np.float32)
        else:
            out = self.reduced[index]
        special = self.special[robots]
        which = np.flatnonzero(special >= 0)
        if len(which):
            k = special[which]
            rows = self.rows[index[which]].astype(float)  # (s, W, m_o)
            correction = ((rows @ self.special_u[k]) @ self.special_c[k]) @ self.special_v[k]
            out[which] += correction.astype(np.float32)
        return out

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """``O_k⁻¹ rhs_k`` for (n, m_o, c) right-hand sides."""
        out = self.inverse @ rhs
        which = np.flatnonzero(self.special >= 0)
        if len(which):
            k = self.special[which]
            out[which] += self.special_u[k] @ (self.special_c[k] @ (self.special_v[k] @ rhs[which]))
        return np.where(self.visible[..., None], out, 0.0)


@dataclass(frozen=True)
class _ObstacleBlock:
    """The obstacle block and its couplings, the same in every field (single-precision
    tables with one zero entry at panel index ``p`` for padding)."""

    index: np.ndarray  # (m_o,) panel ids
    matrix: np.ndarray  # (m_o, m_o) J of the obstacle panels
    base: np.ndarray  # (m_o,) panels on the union boundary with every anchored body present
    inverse: np.ndarray  # (m_o, m_o) inverse of the ``base`` panels' block, zero elsewhere
    rows: np.ndarray  # (p + 1, m_o) J entries of each panel's control point on obstacle panels
    cols: np.ndarray  # (m_o, p + 1) J entries of obstacle control points on each panel
    reduced: np.ndarray  # (p + 1, m_o) rows @ inverse
    body_cols: np.ndarray  # (B, w, m_o) J of obstacle control points on each body's own panels


def _masked_inverse(matrix: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """(..., m, m) inverse of the block of ``matrix`` (m, m) on the panels ``keep`` (..., m),
    zero on the other rows and columns."""
    pair = keep[..., :, None] & keep[..., None, :]
    eye = np.eye(len(matrix), dtype=bool)
    return np.where(pair, np.linalg.inv(np.where(pair, matrix, eye)), 0.0)


def _visible_block_panels(
    table: _PanelTable,
    index: np.ndarray,
    anchored: np.ndarray,
    own: np.ndarray,
    exact: np.ndarray,
    dropped: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Block panels ``index`` on the union boundary: ``(base (m_o,), visible (n, m_o))``.

    ``base``: with every anchored body present but the ``dropped`` ones. ``visible``: in each
    field, whose own body ``own`` (n,) is absent and whose exact bodies ``exact`` (n, e) are
    present; a panel is hidden there when it belongs to an absent body or lies inside a
    present one.
    """
    owner = table.body[index]
    base = ~np.isin(owner, dropped)
    own_panel = np.where(anchored[owner], owner, -2)
    visible = base[None, :] & (own[:, None] != own_panel[None, :])
    piece = table.piece[index]
    offset = table.cover_offset
    for j in np.flatnonzero(offset[piece + 1] > offset[piece]):
        coverers = table.cover_robot[offset[piece[j]] : offset[piece[j] + 1]]
        coverers = coverers[~np.isin(coverers, dropped)]
        fixed = coverers[anchored[coverers]]
        loose = coverers[~anchored[coverers]]
        if len(fixed):
            base[j] = False
            visible[:, j] &= (own == fixed[0]) & (len(fixed) == 1)
        if len(loose):
            visible[:, j] &= ~np.isin(exact, loose).any(axis=1)
    return base, visible


def _obstacle_block(
    table: _PanelTable, shapes: _Shapes, plain: tuple[np.ndarray, int], anchored: np.ndarray
) -> _ObstacleBlock:
    """The obstacle block (the obstacles and the ``anchored`` robot bodies), its inverse with
    every anchored body present and its couplings to every panel and to every body's own
    panels (``plain``: :func:`_plain_bodies`)."""
    index = table.obstacle
    m_o = len(index)
    p = len(table.lengths)
    n_bodies, width = shapes.shape.shape[0], shapes.mask.shape[1]
    f32 = np.float32
    if m_o == 0:
        empty = np.zeros((p + 1, 0), dtype=f32)
        square = np.zeros((0, 0))
        return _ObstacleBlock(
            index,
            square,
            np.zeros(0, dtype=bool),
            square,
            empty,
            empty,
            empty,
            np.zeros((n_bodies, width, 0), dtype=f32),
        )
    matrix = influence_matrices(table.starts[index][None], table.ends[index][None])[0]
    none = np.zeros(0, dtype=int)
    base, _ = _visible_block_panels(table, index, anchored, none, none[:, None], none)
    inverse = _masked_inverse(matrix, base)
    o_mids, o_normals = table.mids[index], table.normals[index]
    rows = np.zeros((p + 1, m_o))
    o_starts, o_ends = table.starts[index], table.ends[index]
    rows[:p] = _cross_influence(table.mids, table.normals, o_starts, o_ends, True)
    cols = np.zeros((m_o, p + 1))  # one column per panel, so fields gather whole columns
    cols[:, :p] = _cross_influence(o_mids, o_normals, table.starts, table.ends, False)
    # Each body's own (polygon) panels: the union panels already computed for plain bodies.
    is_plain, plain_width = plain
    body_cols = np.zeros((n_bodies, width, m_o))
    if plain_width and plain_width <= width:
        slots = table.slots[is_plain, :plain_width]
        body_cols[is_plain, :plain_width] = cols.T[slots]
    others = np.flatnonzero(~is_plain | (plain_width > width) | (plain_width == 0))
    if len(others):
        starts, ends, mask = shapes.panels(others)
        ends = np.where(mask[..., None], ends, starts + np.array([1.0, 0.0]))
        flat = _cross_influence(
            o_mids, o_normals, starts.reshape(-1, 2), ends.reshape(-1, 2), False
        )
        body_cols[others] = np.where(mask[..., None], flat.T.reshape(len(others), width, m_o), 0)
    return _ObstacleBlock(
        index,
        matrix,
        base,
        inverse,
        rows.astype(f32),
        cols.astype(f32),
        (rows @ inverse).astype(f32),
        body_cols.astype(f32),
    )


def _low_rank_inverses(
    matrix: np.ndarray, inverse: np.ndarray, base: np.ndarray, masks: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverses of the blocks of ``matrix`` (m, m) on the panels ``masks`` (s, m) as low-rank
    corrections of ``inverse``, the inverse on the ``base`` panels (zero elsewhere):
    ``inv_k = inverse + U_k C_k V_k``, returned as ``(U (s, m, q), C (s, q, q), V (s, q, m))``.

    Panels of ``base`` missing from mask k are removed (``A⁻¹ = G - G[:, R] G[R, R]⁻¹ G[R,
    :]``) and the extra ones bordered on (Schur complement ``T = D - M[E, :] A⁻¹ M[:, E]``),
    at O(m² (r + e)) per mask instead of O(m³); q is the largest r + e (zero padded).
    """
    count, m = masks.shape
    removed = [np.flatnonzero(base & ~keep) for keep in masks]
    added = [np.flatnonzero(keep & ~base) for keep in masks]
    width = max([len(r) + len(e) for r, e in zip(removed, added, strict=True)], default=0)
    u = np.zeros((count, m, width))
    c = np.zeros((count, width, width))
    v = np.zeros((count, width, m))
    for k, (gone, extra) in enumerate(zip(removed, added, strict=True)):
        r, e = len(gone), len(extra)
        if r:
            u[k, :, :r] = -inverse[:, gone]
            c[k, :r, :r] = np.linalg.inv(inverse[np.ix_(gone, gone)])
            v[k, :r] = inverse[gone, :]
        if e:
            # X = A⁻¹ M[:, E] and Y = M[E, :] A⁻¹ with A⁻¹ = inverse + U C V so far.
            x = inverse @ matrix[:, extra] + u[k, :, :r] @ (
                c[k, :r, :r] @ (v[k, :r] @ matrix[:, extra])
            )
            y = (
                matrix[extra, :] @ inverse
                + ((matrix[extra, :] @ u[k, :, :r]) @ c[k, :r, :r]) @ v[k, :r]
            )
            schur = matrix[np.ix_(extra, extra)] - matrix[extra, :] @ x
            x[extra, np.arange(e)] -= 1.0
            y[np.arange(e), extra] -= 1.0
            u[k, :, r : r + e] = x
            c[k, r : r + e, r : r + e] = np.linalg.inv(schur)
            v[k, r : r + e] = y
    return u, c, v


def _obstacles(
    block: _ObstacleBlock,
    table: _PanelTable,
    anchored: np.ndarray,
    own: np.ndarray,
    exact: np.ndarray,
    dropped: np.ndarray,
) -> _Obstacles:
    """The block panels of every field (:func:`_visible_block_panels`: own body ``own``
    (n,), exact bodies ``exact`` (n, e), ``dropped`` bodies absent), with one inverse of the
    block shared by the fields that see the common panels and an inverse of their own for
    the others."""
    n = len(exact)
    index = block.index
    base, visible = _visible_block_panels(table, index, anchored, own, exact, dropped)
    inverse, reduced = block.inverse, block.reduced
    if not np.array_equal(base, block.base):
        # Formed only for the panels the fields use (few fields are solved this way).
        inverse, reduced = _masked_inverse(block.matrix, base), None
    special_rows = np.flatnonzero((visible != base).any(axis=1))
    special = np.full(n, -1)
    special[special_rows] = np.arange(len(special_rows))
    factors = _low_rank_inverses(block.matrix, inverse, base, visible[special_rows])
    return _Obstacles(
        index,
        visible,
        inverse,
        special,
        *factors,
        block.rows,
        block.cols,
        reduced,
        block.body_cols,
    )


def _plain_bodies(problem: FieldProblem, table: _PanelTable) -> tuple[np.ndarray, int]:
    """``(plain (B,), width)``: robot bodies whose panels are exactly their ``width`` edge
    panels (the most common count), none covered by another body, so that their panel
    blocks are the same in every field."""
    robot = problem.body_robot >= 0
    valid = table.slots >= 0
    counts = valid.sum(axis=1)
    if not robot.any():
        return np.zeros(len(counts), dtype=bool), 0
    width = int(np.bincount(counts[robot]).argmax())
    safe = np.maximum(table.slots, 0)
    piece = table.piece[safe]
    covered = table.cover_offset[piece + 1] > table.cover_offset[piece]
    bad = (valid & (table.hidden[safe] | covered)).any(axis=1)
    return robot & (counts == width) & ~bad, width


def _pair_matrices(table: _PanelTable, bodies: np.ndarray, width: int) -> np.ndarray:
    """(c, k w, k w) panel matrices of the plain bodies ``bodies`` (c, k), assembled from the
    single-precision blocks of each distinct ordered body pair (computed once, shared by all
    fields), as double-precision arrays."""
    count, k = bodies.shape
    n_bodies = len(table.slots)
    keys = (bodies[:, :, None] * n_bodies + bodies[:, None, :]).ravel()
    order = np.argsort(keys)
    ordered = keys[order]
    first = np.ones(len(keys), dtype=bool)
    first[1:] = ordered[1:] != ordered[:-1]
    inverse = np.empty(len(keys), dtype=int)
    inverse[order] = np.cumsum(first) - 1
    unique = ordered[first]
    row_body, col_body = unique // n_bodies, unique % n_bodies
    target, source = _body_components(table, bodies, width)
    blocks = _block_influence(np.take(target, row_body, axis=2), np.take(source, col_body, axis=2))
    diagonal = np.arange(width)
    same = np.flatnonzero(row_body == col_body)
    blocks[diagonal[:, None], diagonal[:, None], same[None, :]] = np.float32(0.5)
    blocks = np.ascontiguousarray(blocks.transpose(2, 0, 1))  # (U, w, w)
    # One gather in single precision, then one transposing copy into double precision (the
    # dtype the solve works in).
    gathered = np.take(blocks, inverse, axis=0).reshape(count, k, k, width, width)
    matrix = np.ascontiguousarray(gathered.transpose(0, 1, 3, 2, 4), dtype=np.float64)
    return matrix.reshape(count, k * width, k * width)


def _direct_matrices(table: _PanelTable, index: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(c, W, W) panel matrices of padded panel tables; identity on the padding."""
    starts = table.starts[index]
    ends = np.where(mask[..., None], table.ends[index], starts + np.array([1.0, 0.0]))
    matrix = _normal_influence(0.5 * (starts + ends), table.normals[index], starts, ends, True)
    pair = mask[:, :, None] & mask[:, None, :]
    eye = np.eye(index.shape[1], dtype=bool)[None]
    return np.where(pair, matrix, np.where(eye, np.float32(1.0), np.float32(0.0)))


def _solve_near(
    table: _PanelTable,
    obstacles: _Obstacles,
    near: np.ndarray,
    group: _Group,
    plain: tuple[np.ndarray, int],
    rhs: np.ndarray,
    obstacle_rhs: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Strengths of the near group with the obstacles eliminated (Schur complement).

    Fields whose near bodies are all plain share body-pair blocks; the others get their
    matrices panel by panel, batched by panel count.

    Args:
        table: all panels.
        obstacles: the obstacle block.
        near: (n, k) near bodies of each field.
        group: the near group's panels per field (plain fields: the bodies' slots in order).
        plain: plain bodies and their panel count (:func:`_plain_bodies`).
        rhs: (n, W, c) right-hand sides on the group's panels.
        obstacle_rhs: (n, m_o, c) right-hand sides on the obstacle panels.

    Returns:
        ``(strengths (n, W, c), coupled (n, m_o, c))``: the group's strengths and their
        normal influence on the obstacle control points, ``J_{obstacles, group} λ``.
    """
    is_plain, width = plain
    shared = np.flatnonzero((near >= 0).all(axis=1) & is_plain[np.maximum(near, 0)].all(axis=1))
    batches = []
    if len(shared) and width:
        size = near.shape[1] * width
        batches.append((shared, size, _pair_matrices(table, near[shared], width)))
    rest = np.ones(len(near), dtype=bool)
    rest[shared] = False
    counts = np.where(rest, group.mask.sum(axis=1), 0)
    for robots, size in _buckets(counts):
        index, mask = group.index[robots, :size], group.mask[robots, :size]
        batches.append((robots, size, _direct_matrices(table, index, mask)))
    result = np.zeros(rhs.shape)
    coupled = np.zeros(obstacle_rhs.shape)
    dummy = len(table.lengths)
    for robots, size, matrix in batches:
        index, mask = group.index[robots, :size], group.mask[robots, :size]
        right = np.where(mask[..., None], rhs[robots, :size], 0.0)
        if obstacles.count:
            padded = np.where(mask, index, dummy)
            reduced = obstacles.reduced_rows(robots, padded)  # (c, W, m_o), single precision
            columns = np.moveaxis(np.take(obstacles.cols, padded, axis=1), 0, 1)  # (c, m_o, W)
            matrix -= reduced @ columns
            right -= reduced @ obstacle_rhs[robots].astype(np.float32)
        solved = np.linalg.solve(np.asarray(matrix, dtype=float), right)
        result[robots, :size] = solved
        if obstacles.count:
            coupled[robots] = columns @ solved.astype(np.float32)
    return result, coupled


# ---------------------------------------------------------------------------------------------
# The solver
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LocalSetup:
    """What :func:`solve_fields_local` computes from the bodies alone, whatever the fields:
    reused by a second solve on the same bodies (e.g. the coordinator's passage test)."""

    bodies: tuple[np.ndarray, ...]
    """The bodies it was computed for (the problem's, by identity)."""
    anchored: np.ndarray
    """(B,) robot bodies kept in the obstacle block (:func:`_anchored_bodies`)."""
    loose: np.ndarray
    """(B,) the other robot bodies: exact or far field, field by field."""
    table: _PanelTable
    response: _IsolatedResponse
    shapes: _Shapes
    far_bodies: _FarBodies
    plain: tuple[np.ndarray, int]
    obstacle_block: _ObstacleBlock
    robot_tree: tuple[np.ndarray, scipy.spatial.cKDTree | None]
    block_terms: _BlockTerms


def local_setup(problem: FieldProblem) -> LocalSetup:
    """The field-independent part of :func:`solve_fields_local` for ``problem``'s bodies."""
    anchored = _anchored_bodies(problem)
    loose = (problem.body_robot >= 0) & ~anchored
    table = _panel_table(problem, anchored)
    response, shapes = _isolated_responses(problem.bodies, problem.max_panel_length)
    plain = _plain_bodies(problem, table)
    block = _obstacle_block(table, shapes, plain, anchored)
    far_bodies = _far_bodies(response, loose)
    return LocalSetup(
        problem.bodies,
        anchored,
        loose,
        table,
        response,
        shapes,
        far_bodies,
        plain,
        block,
        _robot_body_tree(problem, anchored),
        _block_terms(far_bodies, table.mids[block.index]),
    )


def _check_setup(problem: FieldProblem, setup: LocalSetup) -> None:
    """Raise unless ``setup`` was computed for ``problem``'s bodies."""
    if setup.bodies is not problem.bodies:
        raise ValueError("setup: computed for other bodies than the problem's")


def exact_sets(
    problem: FieldProblem, neighbours: int, goal_neighbours: int, setup: LocalSetup
) -> tuple[np.ndarray, np.ndarray]:
    """``(near (n, k1), goal (n, k2))``: the loose robot bodies :func:`solve_fields_local`
    keeps as panels in each field, -1 padded: the ``neighbours`` nearest the robot, solved
    together with the obstacle block, and the ``goal_neighbours`` nearest its goal (less those
    in ``near``), each solved on its own. Anchored bodies (``setup.anchored``) are in every
    field's obstacle block instead. ``setup``: :func:`local_setup` of the problem's bodies."""
    _check_setup(problem, setup)
    none = np.zeros(0, dtype=int)
    return _exact_sets(problem, neighbours, goal_neighbours, none, setup.robot_tree)


def within_reach(
    problem: FieldProblem,
    setup: LocalSetup,
    exact: tuple[np.ndarray, np.ndarray],
    bodies: np.ndarray,
) -> np.ndarray:
    """(n,) fields in which one of ``bodies`` lies no farther from the robot than its
    farthest near body, or from the goal than its farthest goal body, and the fields that
    keep every loose body exactly (their whole field is exact): the fields whose exact part
    reaches that far (``exact``: :func:`exact_sets`; ``setup``: :func:`local_setup`)."""
    _check_setup(problem, setup)
    centres = setup.response.centres
    targets = centres[np.asarray(bodies, dtype=int)]

    def reaches(points: np.ndarray, sets: np.ndarray) -> np.ndarray:
        offset = centres[np.maximum(sets, 0)] - points[:, None, :]
        radius = np.where(sets >= 0, np.hypot(offset[..., 0], offset[..., 1]), 0.0).max(
            axis=1, initial=0.0
        )
        away = targets[None, :, :] - points[:, None, :]
        inside = np.hypot(away[..., 0], away[..., 1]) <= radius[:, None]
        return inside.any(axis=1) & (radius > 0)

    near, goal = exact
    own = problem.robot_body
    others = int(setup.loose.sum()) - np.where(own >= 0, setup.loose[np.maximum(own, 0)], False)
    kept = (near >= 0).sum(axis=1) + (goal >= 0).sum(axis=1)
    return (kept >= others) | reaches(problem.positions, near) | reaches(problem.goals, goal)


def solve_fields_local(
    problem: FieldProblem,
    neighbours: int = 7,
    goal_neighbours: int = 4,
    *,
    dropped: np.ndarray | None = None,
    setup: LocalSetup | None = None,
    exact: tuple[np.ndarray, np.ndarray] | None = None,
) -> FieldBatch:
    """Approximate fields for very many robots (spec §4: neighbours exactly, far field, ``a``
    from the global budget).

    What it approximates. Robot k's exact field (:func:`solve_fields_block`) has every other
    body as panels. Here:

    - the obstacles, with the robot bodies anchored to them (overlapping or within
      :data:`ANCHOR_GAP` of one, directly or through other such bodies), are panels in every
      field but their own robot's;
    - the ``neighbours`` loose robot bodies nearest robot k stay panels, solved together with
      the obstacle block (their union-boundary pieces not covered by another exactly kept
      body; the obstacle block is eliminated by a Schur complement with one shared inverse);
    - the ``goal_neighbours`` loose robot bodies nearest its goal stay panels but are solved
      each on its own, in the field's stream evaluated at their control points (the sink's
      strongly varying stream there is what matters); the near group and the obstacles see
      their field (the near group linearised about the robot), they do not see the near
      group;
    - every other robot body is the far field of its isolated solution: a source
      ``μ_b·w - a κ_b`` and a dipole ``D_b (w + a f_b)``, with ``w`` robot k's free stream at
      the body and ``f_b`` the outflow of all other bodies there. In ``w`` the goal bodies'
      net strength joins the goal sink (``far_field._FarField.with_goal_sink``): a goal
      against one of them gives it strengths of several times ``g``. The sums run over square
      cells (``far_field._far_field``). The near and goal groups see the far field
      linearised about the robot; the obstacle block, which reaches farther, sees its
      goal-free part body by body (``far_field._block_far``) and its goal sink's part
      linearised;
    - the push comes from the global budget, ``a_max = (g + Lᵀ K W + Σ_far μ_b·w) / (Lᵀ K L'
      + Σ_far κ_b)``, so ``0 < -Ω < g`` keeps its meaning when ``a_max > 0``.

    With ``neighbours`` at least the number of other robots and ``goal_neighbours = 0`` it is
    the exact field (to single-precision rounding of the matrices).

    Cost. O(n (k² w² + k³ w³ + e m_o) + n N_c) for n robots, k near bodies of w panels, e
    exact bodies, m_o block panels and N_c ≈ n / ``far_field.BODIES_PER_CELL`` far-field
    cells: one batched k w × k w solve per robot, panel blocks computed once per distinct
    body pair, far cells summed per robot only for the goal sink's part. At 1000 robots about
    half of the time is the near group (the batched 28 × 28 solves and the body-pair blocks), a
    quarter the far field; ``baselines.bench_planner`` times whole planning cycles.

    Measured error against :func:`solve_fields_block` (the benchmark's error layouts for seeds
    0-11, ``baselines.bench_planner --error-seeds 0,1,...,11``: 200 robots, 120 layouts, 20817
    fields the coordinator follows), with 7 + 4 neighbours (the defaults): median direction
    error 0.71°, p90 2.1°, p99 3.9°, 16 fields above 7° and 5 above 10°; before the far bodies
    saw the goal bodies' net strength, 0.71°, 2.1°, 4.0°, 21 and 9. The largest, 56°, is one
    field whose goal is against another robot's body and whose velocity nearly cancels at the
    robot (|u| = 0.19 U; 1 % more ``a`` turns it by 13°). Over the fields whose goal is not
    against a body (``baselines.bench_planner.goal_against_body``) the maximum is 11.9°; over the
    1481 that set their robot's velocity in the exact planner's cycle
    (``baselines.bench_planner.driving_fields``; the others are mostly held by the low-speed
    rule under the ``u_max`` normalisation) it is 5.5°, median 0.46°. Before
    robots stuck to obstacles joined the block and the block saw the far field body by body, 8 +
    4 gave median 0.93°, max 19.5° on the bench's 10 layouts.

    Args:
        problem: the fields to solve.
        neighbours: number of robot bodies nearest to the robot kept exactly.
        goal_neighbours: number of robot bodies nearest to the robot's goal kept as panels.
        dropped: robot bodies left out of every field (neither exact nor far): the fields
            as if those bodies were absent, on the union pieces of all bodies (so pieces they
            covered are split where they crossed them). None: none.
        setup: :func:`local_setup` of these bodies, from an earlier solve; None computes it.
        exact: :func:`exact_sets` of these fields and settings, already computed (with
            ``dropped`` only if they are all anchored: the exact sets hold loose bodies only);
            None computes them.

    Returns:
        The approximate batch; ``condition`` is NaN (not estimated).
    """
    n = problem.n_fields
    if n == 0:
        empty = np.zeros(0)
        return FieldBatch(np.zeros((0, 2)), empty, empty, empty, empty, np.zeros(0, int))
    if not problem.bodies:
        batch = _no_panel_batch(problem)
        return dataclasses.replace(batch, condition=np.full(n, np.nan))
    dropped = _dropped_bodies(problem, dropped)
    if setup is None:
        setup = local_setup(problem)
    else:
        _check_setup(problem, setup)
    table, shapes, plain = setup.table, setup.shapes, setup.plain
    if exact is None:
        near, goal = _exact_sets(problem, neighbours, goal_neighbours, dropped, setup.robot_tree)
    elif not setup.anchored[dropped].all():
        raise ValueError("exact: the exact sets are chosen afresh when loose bodies are dropped")
    elif len(exact) != 2 or any(np.shape(x)[:1] != (n,) for x in exact):
        raise ValueError(f"exact: expected (near, goal) arrays with {n} rows")
    else:
        near, goal = (np.asarray(x, dtype=int) for x in exact)
    exact = np.concatenate([near, goal], axis=1)
    far_bodies = _without_push_of(setup.far_bodies, setup.response, setup.loose, dropped)
    excluded = _far_excluded(problem, setup.loose, exact, dropped)
    far = _far(problem, far_bodies, excluded)
    obstacles = _obstacles(
        setup.obstacle_block, table, setup.anchored, problem.robot_body, exact, dropped
    )
    # Bodies near the goal, each on its own; their field joins the far field of the near group,
    # and their net strength (push part aside: every far body's push stream has it) joins the
    # goal sink that the far bodies see.
    g_starts, g_ends, g_mask, g_lengths, g_solved = _goal_bodies(problem, shapes, goal, far)
    gw, gdw = _panel_velocity(g_starts, g_ends, g_mask, g_solved, problem.positions)
    far = far.with_goal_sink(
        np.einsum("km,km->k", g_lengths, g_solved[..., 0]), problem.goal_strength
    )
    near_far = far.plus(gw[:, 0], gdw[:, 0], gw[:, 1], gdw[:, 1])
    # Obstacles: free stream, far field and the goal bodies' panels.
    o_index = obstacles.index
    o_mids = np.broadcast_to(table.mids[o_index], (n, len(o_index), 2))
    o_normals = np.broadcast_to(table.normals[o_index], (n, len(o_index), 2))
    o_lengths = np.where(obstacles.visible, table.lengths[o_index][None, :], 0.0)
    # The block spreads far from the robot: the goal-free far field there body by body, the
    # goal sink's part linearised about the robot.
    obstacle_rhs = _stream_rhs(problem, o_mids, o_normals, o_lengths, far.sink_only())
    terms = setup.block_terms
    if len(dropped):
        terms = _block_terms(far_bodies, table.mids[o_index], terms)
    block_far = _block_far(problem, terms, excluded)
    normals = table.normals[o_index][None, :, None, :]
    obstacle_rhs += normals[..., 0] * block_far.real - normals[..., 1] * block_far.imag
    obstacle_rhs = np.where(obstacles.visible[..., None], obstacle_rhs, 0.0)
    if obstacles.count:
        g_cols = obstacles.body_cols[np.maximum(goal, 0)].reshape(n, -1, obstacles.count)
        obstacle_rhs = obstacle_rhs - g_cols.transpose(0, 2, 1) @ g_solved
    # The near group with the obstacles.
    group = _group(table, near, exact)
    n_lengths = np.where(group.mask, table.lengths[group.index], 0.0)
    near_rhs = _stream_rhs(
        problem, table.mids[group.index], table.normals[group.index], n_lengths, near_far
    )
    n_solved, coupled = _solve_near(table, obstacles, near, group, plain, near_rhs, obstacle_rhs)
    o_solved = obstacles.solve(obstacle_rhs - coupled)
    # Budget, total strength and the velocity at the robot.
    lengths = [n_lengths, g_lengths, o_lengths]
    solved = [n_solved, g_solved, o_solved]
    lk = sum(np.einsum("km,kmc->kc", ln, x) for ln, x in zip(lengths, solved, strict=True))
    with np.errstate(divide="ignore", invalid="ignore"):
        a_max, a = budget_terms(
            lk[:, 0] + far.lkw, lk[:, 1] + far.lkl, problem.goal_strength, problem.ratio
        )
    has_panels = lk[:, 1] + far.lkl != 0
    a_max = np.where(has_panels, a_max, np.inf)
    a = np.where(has_panels, a, 0.0)
    omega = far.lkw - a * far.lkl + lk[:, 0] - a * lk[:, 1]
    nw, _ = _panel_velocity(
        table.starts[group.index],
        table.ends[group.index],
        group.mask,
        n_solved,
        problem.positions,
        derivative=False,
    )
    ow, _ = _panel_velocity(
        np.broadcast_to(table.starts[o_index], (n, len(o_index), 2)),
        np.broadcast_to(table.ends[o_index], (n, len(o_index), 2)),
        obstacles.visible,
        o_solved,
        problem.positions,
        derivative=False,
    )
    w = near_far.w0 + nw[:, 0] + ow[:, 0] - a * (near_far.w1 + nw[:, 1] + ow[:, 1])
    velocity = problem.free_velocity(problem.positions)
    velocity = velocity + np.stack([w.real, -w.imag], axis=1)
    n_panels = group.mask.sum(axis=1) + g_mask.sum(axis=1) + obstacles.visible.sum(axis=1)
    return FieldBatch(velocity, a_max, a, omega, np.full(n, np.nan), n_panels)


def _dropped_bodies(problem: FieldProblem, dropped: np.ndarray | None) -> np.ndarray:
    """``dropped`` as a sorted array of distinct robot body indices (checked)."""
    if dropped is None:
        return np.zeros(0, dtype=int)
    index = np.unique(np.asarray(dropped, dtype=int).reshape(-1))
    bad = index[(index < 0) | (index >= len(problem.bodies))]
    if len(bad) == 0:
        bad = index[problem.body_robot[index] < 0]
    if len(bad):
        raise ValueError(f"dropped: {bad.tolist()} are not robot bodies of the problem")
    return index


def _goal_bodies(
    problem: FieldProblem, shapes: _Shapes, goal: np.ndarray, far: _FarField
) -> tuple[np.ndarray, ...]:
    """The bodies ``goal`` (n, k) near each goal, each solved on its own (its isolated ``K``)
    in the field's stream at its control points: free stream plus the far field linearised
    about the robot.

    Returns:
        ``(starts, ends, mask, lengths, strengths)``: (n, k w, 2) panels, (n, k w) flags and
        lengths (metres), and (n, k w, 2) strength columns ``(K W, K L')``.
    """
    n = problem.n_fields
    safe = np.maximum(goal, 0)
    starts, ends, mask = shapes.panels(safe)
    mask = mask & (goal >= 0)[..., None]
    starts, ends, mask = (x.reshape(n, -1, *x.shape[3:]) for x in (starts, ends, mask))
    delta = ends - starts
    length = np.hypot(delta[..., 0], delta[..., 1])
    lengths = np.where(mask, length, 0.0)
    normals = (
        np.stack([delta[..., 1], -delta[..., 0]], axis=-1)
        / np.where(length > 0, length, 1.0)[..., None]
    )
    rhs = _stream_rhs(problem, 0.5 * (starts + ends), normals, lengths, far)
    rhs = np.where(mask[..., None], rhs, 0.0)
    inverse = shapes.inverse[shapes.shape[safe]]  # (n, k, w, w)
    width = inverse.shape[-1]
    strengths = (inverse @ rhs.reshape(n, -1, width, 2)).reshape(n, -1, 2)
    return starts, ends, mask, lengths, strengths


def _stream_rhs(
    problem: FieldProblem,
    mids: np.ndarray,
    normals: np.ndarray,
    lengths: np.ndarray,
    field: _FarField,
) -> np.ndarray:
    """(n, m, 2) right-hand-side columns on panels of each field: ``n·(u_free + u0)`` and
    ``L + n·u1``, with the far field ``field`` linearised about the robot.

    Args:
        problem: the fields.
        mids: (n, m, 2) control points, metres.
        normals: (n, m, 2) unit normals.
        lengths: (n, m) panel lengths (0 on padding), metres.
        field: the far field of each robot.
    """
    px, py = mids[..., 0], mids[..., 1]
    nx, ny = normals[..., 0], normals[..., 1]
    column = (slice(None), None)
    ox = px - problem.positions[:, 0:1]
    oy = py - problem.positions[:, 1:2]
    rx = px - problem.goals[:, 0:1]
    ry = py - problem.goals[:, 1:2]
    alphas = problem.alphas
    with np.errstate(divide="ignore", invalid="ignore"):
        sink = (-problem.goal_strength / TWO_PI) * (nx * rx + ny * ry) / (rx * rx + ry * ry)
    uniform = problem.uniform_speed * (nx * np.cos(alphas)[column] + ny * np.sin(alphas)[column])

    def normal(w: np.ndarray, dw: np.ndarray) -> np.ndarray:
        # n·u for the complex velocity u_x - i u_y = w + dw (p - p_k)
        a, b, c, d = w.real[column], w.imag[column], dw.real[column], dw.imag[column]
        return nx * (a + c * ox - d * oy) - ny * (b + c * oy + d * ox)

    out = np.empty((*lengths.shape, 2))
    out[..., 0] = uniform + sink + normal(field.w0, field.dw0)
    out[..., 1] = lengths + normal(field.w1, field.dw1)
    return out

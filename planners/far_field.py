"""The far field of the local approximation: far robot bodies as isolated multipoles.

Each far robot body is the far field of its isolated solution (a source and a dipole per unit
uniform stream and per unit push, :class:`_IsolatedResponse`); every robot's far field sums them
over square cells of about :data:`BODIES_PER_CELL` bodies, pair by pair round the robot and its
goal and as cell multipoles elsewhere (:func:`_far_field`), and body by body at the obstacle
block's control points (:func:`_block_far`). Used by :mod:`panelnav.planners.local_fields`.
Velocities are complex ``u_x - i u_y``, positions complex ``x + i y``; world frame, metres,
seconds.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from panelnav.planners.fields import FieldProblem
from panelnav.planners.panel import TWO_PI

KERNEL_CHUNK = 1 << 16
"""Elements computed per pass of the single-precision kernels (fits in cache)."""

MULTIPOLE_ORDER = 3
"""Terms of each far-field cell's multipole expansion."""

BODIES_PER_CELL = 4.0
"""Mean number of robot bodies per far-field cell."""


@dataclass(frozen=True)
class _IsolatedResponse:
    """Far-field response of each body on its own: per unit a and per unit uniform stream."""

    centres: np.ndarray  # (B, 2) body centroids (of their control points), metres
    kappa: np.ndarray  # (B,) Lᵀ K L, metres: Ω = -a κ + μ·w
    mu: np.ndarray  # (B, 2) Lᵀ K N, metres
    dipole_w: np.ndarray  # (B, 2, 2) first moment of λ per unit stream w, m²
    dipole_l: np.ndarray  # (B, 2) first moment of K L (per unit a, negated), m²


@dataclass(frozen=True)
class _FarField:
    """Far-field terms of every robot's field. Velocities are complex ``u_x - i u_y`` (so
    the field is analytic and its gradient is one complex number); the far velocity at a
    point ``p`` near the robot ``p_k`` is ``(w0 + dw0 (p - p_k)) - a (w1 + dw1 (p - p_k))``."""

    lkw: np.ndarray  # (n,) Σ_far μ_b·w, m²/s
    lkl: np.ndarray  # (n,) Σ_far κ_b, m
    w0: np.ndarray  # (n,) complex velocity independent of a at the robot, m/s
    dw0: np.ndarray  # (n,) its derivative d/dz, 1/s
    w1: np.ndarray  # (n,) complex velocity per unit a, m
    dw1: np.ndarray  # (n,) its derivative, dimensionless
    sink_w0: np.ndarray  # (n,) the goal sink's part of w0 (the dipoles in its stream), m/s
    sink_dw0: np.ndarray  # (n,) its derivative, 1/s
    sink_lkw: np.ndarray  # (n,) the goal sink's part of lkw, m²/s

    def plus(self, w0: np.ndarray, dw0: np.ndarray, w1: np.ndarray, dw1: np.ndarray) -> _FarField:
        """The far field with more terms added to the velocities (budget sums unchanged)."""
        return dataclasses.replace(
            self, w0=self.w0 + w0, dw0=self.dw0 + dw0, w1=self.w1 + w1, dw1=self.dw1 + dw1
        )

    def with_goal_sink(self, extra: np.ndarray, strength: float) -> _FarField:
        """The far field when the far bodies see a sink of ``strength + extra`` (n,) at the goal
        instead of the goal's own ``strength`` (m²/s): the goal sink's parts scale with it.

        The bodies right at the goal (the local solver's goal group) take strengths of several
        times ``g`` when the goal lies against one of them (the panels nearest the sink see its
        singular stream); their net strength is a second sink at the goal for every far body.
        """
        scale = np.asarray(extra, dtype=float) / strength
        return dataclasses.replace(
            self,
            lkw=self.lkw + scale * self.sink_lkw,
            w0=self.w0 + scale * self.sink_w0,
            dw0=self.dw0 + scale * self.sink_dw0,
            sink_w0=(1.0 + scale) * self.sink_w0,
            sink_dw0=(1.0 + scale) * self.sink_dw0,
            sink_lkw=(1.0 + scale) * self.sink_lkw,
        )

    def sink_only(self) -> _FarField:
        """The goal sink's part alone (budget sums unchanged)."""
        zero = np.zeros_like(self.w1)
        return dataclasses.replace(self, w0=self.sink_w0, dw0=self.sink_dw0, w1=zero, dw1=zero)


@dataclass(frozen=True)
class _Grid:
    """Square cells over the plane with bodies binned by centre (world frame, metres)."""

    origin: complex  # lower-left corner
    size: float  # cell side
    nx: int
    ny: int
    body_cell: np.ndarray  # (F,) flat cell of each body
    order: np.ndarray  # (F,) bodies sorted by cell
    start: np.ndarray  # (nx*ny + 1,) offsets of each cell's bodies in ``order``
    active: np.ndarray  # (N_a,) cells holding a body
    active_of: np.ndarray  # (nx*ny,) position of each cell in ``active``, -1 if empty
    centres: np.ndarray  # (N_a,) complex centres of the active cells

    def cell(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integer cell coordinates ``(ix, iy)`` of complex points, clipped to the grid."""
        rel = (points - self.origin) / self.size
        ix = np.clip(np.floor(rel.real).astype(int), 0, self.nx - 1)
        iy = np.clip(np.floor(rel.imag).astype(int), 0, self.ny - 1)
        return ix, iy

    def block(self, points: np.ndarray) -> np.ndarray:
        """(T, 9) flat cells of the 3 × 3 block round each point's cell, -1 off the grid."""
        ix, iy = self.cell(points)
        step = np.array([-1, 0, 1])
        cx = (ix[:, None] + step[None, :])[:, None, :]
        cy = (iy[:, None] + step[None, :])[:, :, None]
        inside = (cx >= 0) & (cx < self.nx) & (cy >= 0) & (cy < self.ny)
        return np.where(inside, cy * self.nx + cx, -1).reshape(len(points), 9)


def _grid(centres: np.ndarray, points: np.ndarray) -> _Grid:
    """Cells of about :data:`BODIES_PER_CELL` bodies covering the bodies and the points."""
    both = np.concatenate([centres, points])
    lo = complex(both.real.min(), both.imag.min())
    span_x = float(both.real.max() - lo.real)
    span_y = float(both.imag.max() - lo.imag)
    extent = max(span_x, span_y, 1e-6)
    area = max(span_x, 1e-3 * extent) * max(span_y, 1e-3 * extent)
    size = max(math.sqrt(area * BODIES_PER_CELL / max(len(centres), 1)), 1e-6 * extent)
    nx, ny = int(span_x // size) + 1, int(span_y // size) + 1
    empty = np.zeros(0, dtype=int)
    grid = _Grid(lo, size, nx, ny, empty, empty, empty, empty, empty, np.zeros(0, complex))
    ix, iy = grid.cell(centres)
    body_cell = iy * nx + ix
    counts = np.bincount(body_cell, minlength=nx * ny)
    active = np.flatnonzero(counts)
    active_of = np.full(nx * ny, -1)
    active_of[active] = np.arange(len(active))
    cell_centres = lo + size * ((active % nx + 0.5) + 1j * (active // nx + 0.5))
    return _Grid(
        lo,
        size,
        nx,
        ny,
        body_cell,
        np.argsort(body_cell, kind="stable"),
        np.concatenate([[0], np.cumsum(counts)]),
        active,
        active_of,
        cell_centres,
    )


def _zone_bodies(grid: _Grid, cells: np.ndarray) -> np.ndarray:
    """(T, M) bodies in the cells ``cells`` (T, Z) of each target, -1 padded."""
    safe = np.maximum(cells, 0)
    count = np.where(cells >= 0, grid.start[safe + 1] - grid.start[safe], 0)
    per_row = count.sum(axis=1)
    width = max(int(per_row.max()) if len(per_row) else 0, 1)
    flat = count.ravel()
    total = int(flat.sum())
    segment = np.repeat(np.arange(flat.size), flat)
    rank = np.arange(total) - np.repeat(np.cumsum(flat) - flat, flat)
    bodies = grid.order[grid.start[safe.ravel()[segment]] + rank]
    column = np.arange(total) - np.repeat(np.cumsum(per_row) - per_row, per_row)
    table = np.full((len(cells), width), -1)
    table[segment // cells.shape[1], column] = bodies
    return table


def _moments(grid: _Grid, centres: np.ndarray, q: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(p, N_a, S) multipole coefficients of the active cells: ``Σ_b q_b/(z - c_b) +
    d_b/(z - c_b)² = Σ_j M_j/(z - c_C)^j`` (j = 1..p) for each column of ``q``, ``d`` (F, S)."""
    p = MULTIPOLE_ORDER
    delta = centres - grid.centres[grid.active_of[grid.body_cell]]
    powers = delta[None, :] ** np.arange(p)[:, None]  # (p, F): δ^0 .. δ^(p-1)
    terms = q[None, :, :] * powers[:, :, None]
    terms[1:] += np.arange(1, p)[:, None, None] * d[None, :, :] * powers[:-1, :, None]
    moments = np.zeros((p, len(grid.active), q.shape[1]), dtype=complex)
    cell = grid.active_of[grid.body_cell]
    for j in range(p):
        for s in range(q.shape[1]):
            moments[j, :, s] = np.bincount(
                cell, weights=terms[j, :, s].real, minlength=len(grid.active)
            ) + 1j * np.bincount(cell, weights=terms[j, :, s].imag, minlength=len(grid.active))
    return moments


def _reciprocal(x: np.ndarray, y: np.ndarray, dtype: type = np.complex128) -> np.ndarray:
    """``1 / (x + i y)`` from real parts, by real arithmetic, as ``dtype``."""
    real = np.float32 if dtype == np.complex64 else np.float64
    x = np.asarray(x, dtype=real)
    y = np.asarray(y, dtype=real)
    scale = x * x
    scale += y * y
    out = np.empty(x.shape, dtype=dtype)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(x, scale, out=out.real)
        np.divide(y, scale, out=out.imag)
    np.negative(out.imag, out=out.imag)
    return out


def _cell_inverse(grid: _Grid, targets: np.ndarray, skip: np.ndarray) -> np.ndarray:
    """(T, N_a) single-precision ``1 / (z - c_C)`` from each target to each active cell centre,
    zero for the cells flagged in ``skip`` (T, N_a)."""
    f32 = np.float32
    dx = targets.real.astype(f32)[:, None] - grid.centres.real.astype(f32)[None, :]
    dy = targets.imag.astype(f32)[:, None] - grid.centres.imag.astype(f32)[None, :]
    inverse = _reciprocal(dx, dy, np.complex64)
    inverse[skip] = 0.0
    return inverse


def _cell_table(grid: _Grid, cells: np.ndarray) -> np.ndarray:
    """(T, N_a) flags of the active cells listed in ``cells`` (T, Z) (-1 entries ignored)."""
    table = np.zeros((len(cells), len(grid.active)), dtype=bool)
    active = grid.active_of[np.maximum(cells, 0)]
    rows = np.broadcast_to(np.arange(len(cells))[:, None], cells.shape)
    used = (cells >= 0) & (active >= 0)
    table[rows[used], active[used]] = True
    return table


def _local_expansions(
    grid: _Grid, moments: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sums of the cell multipoles ``moments`` (p, N_a, S) over the cells outside the 3 × 3
    block round each point's cell, at complex ``points`` (T,): ``(value, d/dz)`` (T, S).

    The sums are taken at the centre of each point's cell with their first two derivatives
    and carried to the point by a second-order Taylor step (exact up to ``(|ζ|/2h)³`` with
    ``ζ`` the offset from the cell centre and ``h`` the cell size).
    """
    p, _, columns = moments.shape
    ix, iy = grid.cell(points)
    cells, which = np.unique(iy * grid.nx + ix, return_inverse=True)
    centres = grid.origin + grid.size * ((cells % grid.nx + 0.5) + 1j * (cells // grid.nx + 0.5))
    skip = _cell_table(grid, grid.block(centres))
    inverse = _cell_inverse(grid, centres, skip)
    powers = np.empty((len(cells), p + 2, len(grid.active)), dtype=np.complex64)
    powers[:, 0] = inverse
    for j in range(1, p + 2):
        np.multiply(powers[:, j - 1], inverse, out=powers[:, j])
    order = np.arange(1, p + 1)[:, None, None]
    weights = np.zeros((p + 2, len(grid.active), 3 * columns), dtype=np.complex64)
    weights[:p, :, :columns] = moments  # f = Σ M_j T^j
    weights[1 : p + 1, :, columns : 2 * columns] = -order * moments  # f'
    weights[2:, :, 2 * columns :] = order * (order + 1) * moments  # f''
    sums = (powers.reshape(len(cells), -1) @ weights.reshape(-1, 3 * columns)).astype(complex)
    value, first, second = (sums[:, i * columns : (i + 1) * columns][which] for i in range(3))
    offset = (points - centres[which])[:, None]
    return value + offset * (first + 0.5 * offset * second), first + offset * second


@dataclass(frozen=True)
class _FarBodies:
    """Isolated far-field response of each robot body, as complex numbers ``x + i y``."""

    centres: np.ndarray  # (F,) metres
    kappa: np.ndarray  # (F,) Lᵀ K L, metres
    mu: np.ndarray  # (F,) Lᵀ K N as a complex vector, metres
    dip_a: np.ndarray  # (F,) dipole per unit stream w: δ = A w + B conj(w), m²
    dip_b: np.ndarray  # (F,)
    dip_push: np.ndarray  # (F,) dipole per unit a: A f + B conj(f) - first moment of K L, m³

    @property
    def has_mu(self) -> bool:
        """Whether any body's total strength responds to a uniform stream (it does not for
        centrally symmetric bodies such as rectangles)."""
        scale = max(float(np.max(np.abs(self.kappa))), 1e-300)
        return bool(np.any(np.abs(self.mu) > 1e-12 * scale))


def _far_bodies(response: _IsolatedResponse, robot: np.ndarray) -> _FarBodies:
    """Complex far-field coefficients of the bodies ``robot`` (B,) (the loose robot bodies),
    with the collective push stream ``f`` at each: the outflow per unit a of every other
    body's source ``-a κ``."""
    centres = response.centres[:, 0] + 1j * response.centres[:, 1]
    d = response.dipole_w
    dip_a = 0.5 * ((d[:, 0, 0] + d[:, 1, 1]) + 1j * (d[:, 1, 0] - d[:, 0, 1]))
    dip_b = 0.5 * ((d[:, 0, 0] - d[:, 1, 1]) + 1j * (d[:, 1, 0] + d[:, 0, 1]))
    kappa = response.kappa
    far = centres[robot]
    if len(far) == 0:
        none = np.zeros(0, dtype=complex)
        return _FarBodies(none, np.zeros(0), none, none, none, none)
    grid = _grid(far, far[:0])
    moments = _moments(grid, far, kappa[robot][:, None] + 0j, np.zeros((len(far), 1)))
    conj_f = _local_expansions(grid, moments, far)[0][:, 0]
    near = _zone_bodies(grid, grid.block(far))
    valid = (near >= 0) & (near != np.arange(len(far))[:, None])
    safe = np.maximum(near, 0)
    offset = np.where(valid, far[:, None] - far[safe], 1.0)
    inverse = _reciprocal(offset.real, offset.imag)
    conj_f += np.einsum("km,km->k", np.where(valid, kappa[robot][safe], 0.0), inverse)
    if not robot.all():
        offset = far[:, None] - centres[~robot][None, :]
        conj_f += _reciprocal(offset.real, offset.imag) @ kappa[~robot]
    f = np.conj(conj_f) / TWO_PI  # Σ κ r / (2π |r|²) as a complex vector
    first_moment = response.dipole_l[robot, 0] + 1j * response.dipole_l[robot, 1]
    push = dip_a[robot] * f + dip_b[robot] * np.conj(f) - first_moment
    mu = response.mu[robot, 0] + 1j * response.mu[robot, 1]
    return _FarBodies(far, kappa[robot], mu, dip_a[robot], dip_b[robot], push)


def _without_push_of(
    bodies: _FarBodies, response: _IsolatedResponse, robot: np.ndarray, dropped: np.ndarray
) -> _FarBodies:
    """``bodies`` (:func:`_far_bodies` of the bodies ``robot``) with the sources of the
    ``dropped`` bodies taken out of every other body's push stream ``f``."""
    if len(dropped) == 0 or len(bodies.centres) == 0:
        return bodies
    gone = response.centres[dropped, 0] + 1j * response.centres[dropped, 1]
    own = np.where(robot[dropped], np.cumsum(robot)[dropped] - 1, -1)
    offset = bodies.centres[:, None] - gone[None, :]
    itself = np.arange(len(bodies.centres))[:, None] == own[None, :]
    offset[itself] = 1.0  # a body's own source does not push it
    inverse = np.where(itself, 0.0, _reciprocal(offset.real, offset.imag))
    conj_df = -inverse @ response.kappa[dropped]
    df = np.conj(conj_df) / TWO_PI
    push = bodies.dip_push + bodies.dip_a * df + bodies.dip_b * np.conj(df)
    return dataclasses.replace(bodies, dip_push=push)


def _row_chunks(rows: int, per_row: int) -> list[slice]:
    """Slices of about :data:`KERNEL_CHUNK` elements over ``rows`` rows of ``per_row``."""
    step = max(1, KERNEL_CHUNK // max(per_row, 1))
    return [slice(lo, lo + step) for lo in range(0, max(rows, 1), step)]


@dataclass(frozen=True)
class _Targets:
    """The robots at which far fields are summed: complex positions, goals, uniform streams."""

    points: np.ndarray  # (T,) metres
    goals: np.ndarray  # (T,) metres
    stream: np.ndarray  # (T,) U e^{iα}, m/s
    sink_scale: float  # -g / 2π, m²/s

    def rows(self, k: slice) -> _Targets:
        """The targets of rows ``k``."""
        return _Targets(self.points[k], self.goals[k], self.stream[k], self.sink_scale)


def _pair_sums(
    bodies: _FarBodies,
    index: np.ndarray,
    fixed: np.ndarray | None,
    sink: np.ndarray,
    targets: _Targets,
) -> tuple[np.ndarray, ...]:
    """Far-field terms of bodies ``index`` (T, M) summed pair by pair at the targets, with
    weights ``fixed`` (T, M) on the parts that do not depend on the goal (uniform stream and
    push; None: leave them out) and ``sink`` (T, M) on the goal sink's part: complex ``(w0,
    dw0, w1, dw1)``, the real sink part of ``Σ μ·w`` and the sink's part of ``(w0, dw0)``.
    Single precision, in row chunks."""
    parts = [
        _pair_sums_rows(
            bodies, index[k], None if fixed is None else fixed[k], sink[k], targets.rows(k)
        )
        for k in _row_chunks(len(index), index.shape[1])
    ]
    return tuple(np.concatenate(x) for x in zip(*parts, strict=True))


def _pair_sums_rows(
    bodies: _FarBodies,
    index: np.ndarray,
    fixed: np.ndarray | None,
    sink_weight: np.ndarray,
    targets: _Targets,
) -> tuple[np.ndarray, ...]:
    """:func:`_pair_sums` on one chunk of rows."""
    f32, c64 = np.float32, np.complex64
    used = sink_weight != 0 if fixed is None else (fixed != 0) | (sink_weight != 0)
    dx = (targets.points.real[:, None] - bodies.centres.real[index]).astype(f32)
    dy = (targets.points.imag[:, None] - bodies.centres.imag[index]).astype(f32)
    dx[~used] = 1.0  # unused pairs: a safe dummy
    t = _reciprocal(dx, dy, c64)
    t2 = t * t
    gx = (bodies.centres.real[index] - targets.goals.real[:, None]).astype(f32)
    gy = (bodies.centres.imag[index] - targets.goals.imag[:, None]).astype(f32)
    at_goal = gx * gx + gy * gy < f32(1e-18)  # a body centred on the goal: no sink stream
    gx[at_goal] = 1.0
    sink = np.conj(_reciprocal(gx, gy, c64))
    sink *= (f32(targets.sink_scale) * sink_weight * ~at_goal).astype(f32)
    sink_w0, sink_dw0 = _stream_response(bodies, index, sink, t, t2)
    mu_sink = np.zeros(len(index))
    if bodies.has_mu:
        mu_sink = (np.conj(bodies.mu[index].astype(c64)) * sink).real.sum(axis=1).astype(float)
    if fixed is None:
        zero = np.zeros(len(index), dtype=complex)
        return sink_w0, sink_dw0, zero, zero, mu_sink, sink_w0, sink_dw0
    fixed_w0, fixed_dw0 = _stream_response(
        bodies, index, (targets.stream[:, None] * fixed).astype(c64), t, t2
    )
    kappa = (bodies.kappa[index] * fixed).astype(f32)
    push = (bodies.dip_push[index] * fixed).astype(c64) * t
    w1 = np.einsum("km,km->k", push - kappa, t) / TWO_PI
    dw1 = np.einsum("km,km->k", kappa - 2.0 * push, t2) / TWO_PI
    return (
        sink_w0 + fixed_w0,
        sink_dw0 + fixed_dw0,
        w1.astype(complex),
        dw1.astype(complex),
        mu_sink,
        sink_w0,
        sink_dw0,
    )


def _stream_response(
    bodies: _FarBodies, index: np.ndarray, w: np.ndarray, t: np.ndarray, t2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(w0, dw0)`` (T,) complex: velocity and its d/dz at the targets of the bodies ``index``
    (T, M) in the streams ``w`` (T, M) (complex vectors at each body): their dipoles ``A w + B
    conj(w)`` and sources ``μ·w``; ``t = 1 / (z - c_b)``, ``t2 = t²``."""
    c64 = np.complex64
    dipole = bodies.dip_a[index].astype(c64) * w
    dipole += bodies.dip_b[index].astype(c64) * np.conj(w)
    dipole *= t2
    w0 = (-dipole.sum(axis=1) / TWO_PI).astype(complex)
    dw0 = (2.0 * np.einsum("km,km->k", dipole, t) / TWO_PI).astype(complex)
    if bodies.has_mu:
        mu_w = (np.conj(bodies.mu[index].astype(c64)) * w).real
        w0 -= np.einsum("km,km->k", mu_w, t) / TWO_PI
        dw0 += np.einsum("km,km->k", mu_w, t2) / TWO_PI
    return w0, dw0


def _sink_cells(
    grid: _Grid, moments: np.ndarray, targets: _Targets, skip: np.ndarray, has_mu: bool
) -> tuple[np.ndarray, np.ndarray]:
    """The goal sink's part of the far field from the cells not flagged in ``skip`` (T, N_a):
    each cell's dipoles respond to the sink's stream at the cell centre, ``s = scale /
    conj(c_C - G)``, as ``A_C s + B_C conj(s)`` (with the cell's source and dipole moments
    ``moments`` (p, N_a, 3); with ``has_mu`` also their sources ``μ·s``). Returns the complex
    velocity ``w0`` and the real ``Σ μ·s`` (T,); its gradient at the robot is left out (a far,
    slowly varying part)."""
    f32 = np.float32
    t = _cell_inverse(grid, targets.points, skip)
    ux = grid.centres.real.astype(f32)[None, :] - targets.goals.real.astype(f32)[:, None]
    uy = grid.centres.imag.astype(f32)[None, :] - targets.goals.imag.astype(f32)[:, None]
    scale = ux * ux
    scale += uy * uy
    with np.errstate(divide="ignore"):
        np.divide(f32(targets.sink_scale), scale, out=scale)
    scale[skip] = 0.0  # the goal's own cell is in the zone: no infinity leaks from there
    # A s + B conj(s) with s = σ (u_x + i u_y): σ (u_x (A + B) + u_y i (A - B)).
    a_c, b_c = moments[1, :, 0], moments[1, :, 1]
    second = ux * (a_c + b_c).astype(np.complex64)
    second += uy * (1j * (a_c - b_c)).astype(np.complex64)
    second *= scale
    second *= t
    w0 = -np.einsum("kc,kc->k", second, t).astype(complex) / TWO_PI
    lkw_sink = np.zeros(len(t))
    if has_mu:
        sink = (ux + 1j * uy) * scale
        first = sink * moments[0, :, 0] + np.conj(sink) * moments[0, :, 1]
        w0 = w0 - np.einsum("kc,kc->k", first, t) / TWO_PI
        mu_cells = 2.0 * moments[0, :, 1]  # Σ μ per cell
        lkw_sink = np.where(skip, 0.0, (np.conj(mu_cells)[None, :] * sink).real).sum(axis=1)
    return w0, lkw_sink


def _row_sums(rows: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    """(count,) sums of ``values`` by row (real or complex)."""
    if np.iscomplexobj(values):
        real = np.bincount(rows, weights=values.real, minlength=count)
        return real + 1j * np.bincount(rows, weights=values.imag, minlength=count)
    return np.bincount(rows, weights=values, minlength=count)


def _counted_terms(
    grid: _Grid,
    bodies: _FarBodies,
    index: np.ndarray,
    fixed: np.ndarray,
    sink: np.ndarray,
    targets: _Targets,
) -> tuple[np.ndarray, ...]:
    """What the cell sums of :func:`_far_field` counted for bodies ``index`` (T, e): the goal-
    free parts where ``fixed`` (T, e) (:func:`_local_expansions`) and the sink part where
    ``sink`` (:func:`_sink_cells`), each body as the cells see it (its moments about its cell
    centre, the sink's stream at the cell centre). Returns ``(w0, dw0, w1, dw1, lkw_sink,
    sink_w0)`` (T,), so that subtracting them removes the bodies exactly (``sink_w0``: the
    sink's part of ``w0``)."""
    p = MULTIPOLE_ORDER
    centre = grid.centres[grid.active_of[grid.body_cell[index]]]  # (T, e) cell centres
    delta = bodies.centres[index] - centre
    charges = [
        (0.5 * np.conj(bodies.mu[index]), bodies.dip_a[index]),
        (0.5 * bodies.mu[index], bodies.dip_b[index]),
        (-bodies.kappa[index] + 0j, bodies.dip_push[index]),
    ]

    def moment(j: int, column: int) -> np.ndarray:
        """M_j (j = 1..p) of each body about its cell centre."""
        q, d = charges[column]
        if j == 1:
            return q
        return q * delta ** (j - 1) + (j - 1) * d * delta ** (j - 2)

    # Goal-free parts: local expansion at the robot's cell centre, Taylor step to the robot.
    ix, iy = grid.cell(targets.points)
    own = grid.origin + grid.size * ((ix + 0.5) + 1j * (iy + 0.5))
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse = np.where(fixed, 1.0 / (own[:, None] - centre), 0.0)
    zeta = (targets.points - own)[:, None]
    value = np.zeros((len(index), 3), dtype=complex)
    slope = np.zeros((len(index), 3), dtype=complex)
    for j in range(1, p + 1):
        tj = inverse**j
        f0 = tj  # T^j, and its first two derivatives -j T^(j+1), j (j+1) T^(j+2)
        f1 = -j * tj * inverse
        f2 = j * (j + 1) * tj * inverse * inverse
        at_point = f0 + zeta * (f1 + 0.5 * zeta * f2)
        slope_at = f1 + zeta * f2
        for column in range(3):
            m = moment(j, column)
            value[:, column] += np.einsum("ke,ke->k", m, at_point)
            slope[:, column] += np.einsum("ke,ke->k", m, slope_at)
    stream = targets.stream
    w0 = -(stream * value[:, 0] + np.conj(stream) * value[:, 1]) / TWO_PI
    dw0 = -(stream * slope[:, 0] + np.conj(stream) * slope[:, 1]) / TWO_PI
    w1, dw1 = value[:, 2] / TWO_PI, slope[:, 2] / TWO_PI
    # Sink part: the cell's source and dipole moments in the sink's stream at the cell centre.
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(sink, 1.0 / (targets.points[:, None] - centre), 0.0)
        stream_at = np.where(
            sink, targets.sink_scale / np.conj(centre - targets.goals[:, None]), 0.0
        )
    dipole = stream_at * moment(2, 0) + np.conj(stream_at) * moment(2, 1)
    source = stream_at * moment(1, 0) + np.conj(stream_at) * moment(1, 1)
    sink_w0 = -((dipole * t + source) * t).sum(axis=1) / TWO_PI
    lkw_sink = (np.conj(2.0 * moment(1, 1)) * stream_at).real.sum(axis=1)
    return w0 + sink_w0, dw0, w1, dw1, lkw_sink, sink_w0


def _far_field(problem: FieldProblem, bodies: _FarBodies, excluded: np.ndarray) -> _FarField:
    """Far field at every robot from all robot bodies except ``excluded`` (n, e) (indices into
    the robot bodies, -1 padded), on square cells of about :data:`BODIES_PER_CELL` bodies.

    The parts that do not depend on the goal (uniform-stream dipoles, push sources and
    dipoles) come from the bodies of the 3 × 3 cells round the robot pair by pair and from
    every other cell as a multipole of :data:`MULTIPOLE_ORDER` terms (:func:`_local_expansions`).
    The goal sink's part (each body's dipole in the sink's stream) is summed pair by pair over
    the 3 × 3 cells round the robot and round its goal, and elsewhere per cell with the sink's
    stream at the cell centre (:func:`_sink_cells`). Excluded bodies that the cells counted are
    taken out the way the cells counted them (:func:`_counted_terms`), so excluding every body
    leaves no far field at all. Budget sums are exact.

    Against the same far-field model summed body by body (300 robots): the push part within
    1 %, the goal-independent plus sink part within about 5 % (median); the gradients are
    rougher (they move the directions by hundredths of a degree).
    """
    n = problem.n_fields
    points = problem.positions[:, 0] + 1j * problem.positions[:, 1]
    goals = problem.goals[:, 0] + 1j * problem.goals[:, 1]
    stream = problem.uniform_speed * np.exp(1j * problem.alphas)
    targets = _Targets(points, goals, stream, -problem.goal_strength / TWO_PI)
    grid = _grid(bodies.centres, np.concatenate([points, goals]))
    robot_block = grid.block(points)
    goal_block = grid.block(goals)
    goal_only = np.where(
        (goal_block[:, :, None] == robot_block[:, None, :]).any(axis=2), -1, goal_block
    )
    zone = np.concatenate([robot_block, goal_only], axis=1)
    q = np.stack([0.5 * np.conj(bodies.mu), 0.5 * bodies.mu, -bodies.kappa + 0j], axis=1)
    d = np.stack([bodies.dip_a, bodies.dip_b, bodies.dip_push], axis=1)
    moments = _moments(grid, bodies.centres, q, d)
    value, slope = _local_expansions(grid, moments, points)
    w0 = -(stream * value[:, 0] + np.conj(stream) * value[:, 1]) / TWO_PI
    dw0 = -(stream * slope[:, 0] + np.conj(stream) * slope[:, 1]) / TWO_PI
    w1 = value[:, 2] / TWO_PI
    dw1 = slope[:, 2] / TWO_PI
    skip = _cell_table(grid, zone)
    parts = [
        _sink_cells(grid, moments, targets.rows(k), skip[k], bodies.has_mu)
        for k in _row_chunks(n, 3 * len(grid.active))
    ]
    sink_w0, lkw_sink = (np.concatenate(x) for x in zip(*parts, strict=True))
    w0 = w0 + sink_w0
    # Pair by pair: bodies round the robot (all parts) and round the goal (sink part); the
    # excluded bodies are taken back out of the cells that counted them, as they counted them.
    member = np.zeros((n, len(bodies.centres)), dtype=bool)
    rows = np.broadcast_to(np.arange(n)[:, None], excluded.shape)
    member[rows[excluded >= 0], excluded[excluded >= 0]] = True
    around = _zone_bodies(grid, robot_block)
    beyond = _zone_bodies(grid, goal_only)
    in_robot = _cell_table(grid, robot_block)
    cell = grid.active_of[grid.body_cell[np.maximum(excluded, 0)]]
    keep_around = (around >= 0) & ~member[np.arange(n)[:, None], np.maximum(around, 0)]
    keep_beyond = (beyond >= 0) & ~member[np.arange(n)[:, None], np.maximum(beyond, 0)]
    near_terms = _pair_sums(
        bodies, np.maximum(around, 0), keep_around.astype(float), keep_around.astype(float), targets
    )
    goal_terms = _pair_sums(bodies, np.maximum(beyond, 0), None, keep_beyond.astype(float), targets)
    fixed_out = (excluded >= 0) & ~in_robot[rows, cell]
    sink_out = (excluded >= 0) & ~skip[rows, cell]
    pair_row, pair_col = np.nonzero(fixed_out | sink_out)
    flat = _counted_terms(
        grid,
        bodies,
        excluded[pair_row, pair_col][:, None],
        fixed_out[pair_row, pair_col][:, None],
        sink_out[pair_row, pair_col][:, None],
        _Targets(points[pair_row], goals[pair_row], stream[pair_row], targets.sink_scale),
    )
    counted = [_row_sums(pair_row, x, n) for x in flat]
    w0 = w0 + near_terms[0] + goal_terms[0] - counted[0]
    dw0 = dw0 + near_terms[1] + goal_terms[1] - counted[1]
    w1 = w1 + near_terms[2] - counted[2]
    dw1 = dw1 + near_terms[3] - counted[3]
    lkw_sink = lkw_sink + near_terms[4] + goal_terms[4] - counted[4]
    sink_w0 = sink_w0 + near_terms[5] + goal_terms[5] - counted[5]
    sink_dw0 = near_terms[6] + goal_terms[6]
    # Budget sums over the far bodies, exact.
    taken = excluded >= 0  # the near and goal sets are disjoint and leave out the own body
    safe = np.maximum(excluded, 0)
    far_lkl = bodies.kappa.sum() - np.where(taken, bodies.kappa[safe], 0.0).sum(axis=1)
    far_mu = bodies.mu.sum() - np.where(taken, bodies.mu[safe], 0.0).sum(axis=1)
    far_lkw = (np.conj(far_mu) * stream).real + lkw_sink
    return _FarField(far_lkw, far_lkl, w0, dw0, w1, dw1, sink_w0, sink_dw0, lkw_sink)


def _far_excluded(
    problem: FieldProblem, loose: np.ndarray, exact: np.ndarray, dropped: np.ndarray
) -> np.ndarray:
    """(n, e) the far bodies (indices into the ``loose`` bodies, -1 padded) left out of each
    field: its exact ones, its own and the ``dropped`` ones."""
    n = problem.n_fields
    loose_index = np.full(len(problem.bodies), -1)
    loose_index[loose] = np.arange(int(loose.sum()))
    excluded = np.concatenate(
        [exact, problem.robot_body[:, None], np.broadcast_to(dropped, (n, len(dropped)))], axis=1
    )
    return np.where(excluded >= 0, loose_index[np.maximum(excluded, 0)], -1)


def _far(problem: FieldProblem, bodies: _FarBodies, excluded: np.ndarray) -> _FarField:
    """The far field of every robot from the far ``bodies`` but the ``excluded`` ones."""
    if len(bodies.centres) == 0:
        n = problem.n_fields
        return _FarField(np.zeros(n), np.zeros(n), *[np.zeros(n, dtype=complex)] * 6, np.zeros(n))
    return _far_field(problem, bodies, excluded)


@dataclass(frozen=True)
class _BlockTerms:
    """Each far body's goal-free far-field terms at the block's control points (complex
    ``x + i y``): uniform-stream columns ``A``, ``B`` and the push column (:func:`_block_far`)."""

    t: np.ndarray  # (F, m_o) 1 / (z_j - c_b), 1/m
    table: np.ndarray  # (F + 1, m_o, 3) single precision, last row zero (padding)
    total: np.ndarray  # (m_o, 3) sums over all far bodies, double precision


def _block_terms(
    bodies: _FarBodies, points: np.ndarray, previous: _BlockTerms | None = None
) -> _BlockTerms:
    """:class:`_BlockTerms` of the far ``bodies`` at the block's control points ``points``
    (m_o, 2); with ``previous`` (same bodies and points, other push dipoles) only the push
    column is formed again."""
    count, m_o = len(bodies.centres), len(points)
    if previous is not None:
        t = previous.t
        push = (bodies.dip_push[:, None] * t - bodies.kappa[:, None]) * t
        table, total = previous.table.copy(), previous.total.copy()
        table[:count, :, 2] = push
        total[:, 2] = push.sum(axis=0)
        return _BlockTerms(t, table, total)
    z = points[:, 0] + 1j * points[:, 1]
    t = 1.0 / (z[None, :] - bodies.centres[:, None])  # no far body meets the block
    columns = np.empty((count, m_o, 3), dtype=complex)
    columns[..., 0] = (bodies.dip_a[:, None] * t + 0.5 * np.conj(bodies.mu)[:, None]) * t
    columns[..., 1] = (bodies.dip_b[:, None] * t + 0.5 * bodies.mu[:, None]) * t
    columns[..., 2] = (bodies.dip_push[:, None] * t - bodies.kappa[:, None]) * t
    table = np.zeros((count + 1, m_o, 3), dtype=np.complex64)
    table[:count] = columns
    return _BlockTerms(t, table, columns.sum(axis=0))


def _block_far(problem: FieldProblem, terms: _BlockTerms, excluded: np.ndarray) -> np.ndarray:
    """(n, m_o, 2) complex velocity ``u_x - i u_y`` of the goal-free parts of every field's
    far field at the block's control points, body by body (:class:`_BlockTerms`): ``(v0, v1)``
    in the last axis, the velocity being ``v0 - a v1`` (uniform-stream dipoles and sources,
    push sources and dipoles; :func:`_pair_sums_rows`). The goal sink's part is left to the
    linearisation about the robot.

    The sums over all far bodies are formed once and each field's ``excluded`` bodies (n, e)
    taken out, so the cost is O(F m_o + n e m_o) for F far bodies and m_o block panels.
    """
    n = problem.n_fields
    count, m_o = terms.t.shape
    if count == 0 or m_o == 0:
        return np.zeros((n, m_o, 2), dtype=complex)
    valid = excluded >= 0
    offsets = np.concatenate([[0], np.cumsum(valid.sum(axis=1))])
    leave_out = scipy.sparse.csr_matrix(
        (np.ones(int(offsets[-1]), dtype=np.complex64), excluded[valid], offsets),
        shape=(n, count + 1),
    )
    taken = leave_out @ terms.table.reshape(count + 1, -1)
    sums = terms.total[None] - taken.reshape(n, m_o, 3)
    stream = (problem.uniform_speed * np.exp(1j * problem.alphas))[:, None]
    out = np.empty((n, m_o, 2), dtype=complex)
    out[..., 0] = -(stream * sums[..., 0] + np.conj(stream) * sums[..., 1]) / TWO_PI
    out[..., 1] = sums[..., 2] / TWO_PI
    return out

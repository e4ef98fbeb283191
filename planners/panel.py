"""The harmonic field of one robot: uniform flow, a goal sink and constant-strength source panels.

Closed forms, the influence matrix, the ``a_max`` complement of Fahimi, Nataraj & Ashrafiuon
(2009, Eqs. 2-18) and the convergence check. World frame, metres, seconds, radians; velocity
is ``u = -grad(phi)``; ``lambda < 0`` repels (spec §1).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from panelnav.planners import kernels
from panelnav.planners.geometry import (
    PanelArrays,
    as_point,
    as_points,
    check_non_negative,
    check_positive,
    empty_panels,
    points_in_any_polygon,
    polygon_panels,
    union_boundary_panels,
)

TWO_PI = 2.0 * math.pi

ILL_CONDITIONED = 1e8
"""1-norm condition number of ``J`` above which a system is reported as ill-conditioned."""

FIELD_STATUSES = (
    "ok",
    "no_panels",
    "a_max_nonpositive",
    "ill_conditioned",
    "goal_inside",
    "goal_on_panel",
    "singular",
)
"""Values of :attr:`PanelField.status`. ``goal_inside``: the goal lies inside an obstacle but
``a_max`` came out positive (this happens with coarse panels when the goal is within about a
panel length of the boundary: the control points miss the sink's flux); ``goal_on_panel``:
the goal sits on a control point, so ``W`` is infinite; ``singular``: ``J`` could not be
factorised. The last two give NaN strengths."""


# ---------------------------------------------------------------------------------------------
# Closed forms of one panel at unit strength
# ---------------------------------------------------------------------------------------------


def panel_frame(
    points: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Panel-frame coordinates ``(ξ, η, L, t_x, t_y)``; arrays (..., 2) broadcast together."""
    dx = ends[..., 0] - starts[..., 0]
    dy = ends[..., 1] - starts[..., 1]
    length = np.hypot(dx, dy)
    tx, ty = dx / length, dy / length
    rx = points[..., 0] - starts[..., 0]
    ry = points[..., 1] - starts[..., 1]
    xi = rx * tx + ry * ty
    eta = rx * ty - ry * tx  # (p - A) . n with n = (t_y, -t_x)
    return xi, eta, length, tx, ty


def subtended_angle(xi: np.ndarray, eta: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Signed angle the panel subtends at the point, radians; +π on the panel (outside limit)."""
    denominator = xi * (xi - length) + eta * eta
    beta = np.arctan2(eta * length, denominator)
    # On the panel itself (eta = ±0 between the ends) atan2 returns ±π depending on the sign of
    # zero; the outside limit is +π.
    on_panel = (eta == 0.0) & (denominator < 0.0)
    return np.where(on_panel, math.pi, beta)


def log_distance_ratio(xi: np.ndarray, eta: np.ndarray, length: np.ndarray) -> np.ndarray:
    """``ln(r1 / r2)``."""
    return 0.5 * np.log((xi * xi + eta * eta) / ((xi - length) ** 2 + eta * eta))


def paired_velocity_influence(
    points: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> np.ndarray:
    """Unit-strength panel velocity with points and panels paired element by element.

    ``u_unit(p) = -(1/2π) [ln(r1/r2) t + β n]`` (spec §1); points on a panel get the outside
    limit ``β = +π``; at a panel end point the result is infinite.

    Args:
        points: (..., 2) evaluation points, metres.
        starts: (..., 2) panel start points A, metres (broadcast against ``points``).
        ends: (..., 2) panel end points B, metres.

    Returns:
        (..., 2) velocities per unit strength, m/s per (m/s).
    """
    xi, eta, length, tx, ty = panel_frame(points, starts, ends)
    log_ratio = log_distance_ratio(xi, eta, length)
    beta = subtended_angle(xi, eta, length)
    ux = -(log_ratio * tx + beta * ty) / TWO_PI
    uy = -(log_ratio * ty - beta * tx) / TWO_PI
    return np.stack([ux, uy], axis=-1)


def unit_velocity_influence(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Velocity induced by each panel at unit strength at each point (spec §1).

    Args:
        points: (N, 2) evaluation points, metres.
        starts: (m, 2) panel start points A, metres.
        ends: (m, 2) panel end points B, metres.

    Returns:
        (N, m, 2) velocities per unit strength; see :func:`paired_velocity_influence`.
    """
    return paired_velocity_influence(points[:, None, :], starts[None, :, :], ends[None, :, :])


def unit_potential_influence(
    points: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> np.ndarray:
    """Potential of each panel at unit strength at each point: ``(1/2π) ∫ ln|p - s| ds``.

    Closed form in the panel frame (ξ along t from A, η along n):
    ``(1/2π) [ξ ln r1 - (ξ - L) ln r2 - L + η β]`` with ``r1 = |p - A|``, ``r2 = |p - B|``
    and β the subtended angle; its gradient is ``-u_unit``. It is continuous across the panel.

    Args:
        points: (N, 2) evaluation points, metres.
        starts: (m, 2) panel start points, metres.
        ends: (m, 2) panel end points, metres.

    Returns:
        (N, m) potentials per unit strength, m²/s per (m/s).
    """
    xi, eta, length, _, _ = panel_frame(points[:, None, :], starts[None, :, :], ends[None, :, :])
    r1_sq = xi * xi + eta * eta
    r2_sq = (xi - length) ** 2 + eta * eta
    with np.errstate(divide="ignore", invalid="ignore"):
        term1 = np.where(r1_sq > 0.0, 0.5 * xi * np.log(r1_sq), 0.0)
        term2 = np.where(r2_sq > 0.0, 0.5 * (xi - length) * np.log(r2_sq), 0.0)
    beta = subtended_angle(xi, eta, length)
    return (term1 - term2 - length + eta * beta) / TWO_PI


def normal_influence(
    midpoints: np.ndarray,
    normals: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    diagonal: bool = False,
) -> np.ndarray:
    """Entries ``J_ij = -u_unit,j(c_i) · n_i`` for target control points against source panels.

    ``(1/2π) [ln(r1/r2) (t_j · n_i) + β (n_j · n_i)]`` (spec §1; paper Eqs. 4 and 8 with
    ``dl_j``). Targets ``(..., m_t, 1, 2)`` and sources ``(..., 1, m_s, 2)`` broadcast, so a
    leading batch axis builds many matrices at once.

    Args:
        midpoints: (..., m_t, 2) target control points, metres.
        normals: (..., m_t, 2) target unit normals.
        starts: (..., m_s, 2) source panel starts, metres.
        ends: (..., m_s, 2) source panel ends, metres.
        diagonal: targets and sources are the same panels; the diagonal is exactly 1/2.

    Returns:
        (..., m_t, m_s) matrix entries, dimensionless.
    """
    if kernels.ENABLED:
        return _compiled_normal_influence(midpoints, normals, starts, ends, diagonal)
    points = midpoints[..., :, None, :]
    xi, eta, length, tx, ty = panel_frame(points, starts[..., None, :, :], ends[..., None, :, :])
    if diagonal:
        m = eta.shape[-1]
        eta[..., np.arange(m), np.arange(m)] = 0.0
    log_ratio = log_distance_ratio(xi, eta, length)
    beta = subtended_angle(xi, eta, length)
    nix, niy = normals[..., :, None, 0], normals[..., :, None, 1]
    matrix = (log_ratio * (tx * nix + ty * niy) + beta * (ty * nix - tx * niy)) / TWO_PI
    if diagonal:
        m = matrix.shape[-1]
        matrix[..., np.arange(m), np.arange(m)] = 0.5
    return matrix


def _compiled_normal_influence(
    midpoints: np.ndarray,
    normals: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    diagonal: bool,
) -> np.ndarray:
    """:func:`normal_influence` by :func:`~panelnav.planners.kernels.influence_entries`, the
    leading axes broadcast and flattened into one batch axis."""
    batch = np.broadcast_shapes(*(a.shape[:-2] for a in (midpoints, normals, starts, ends)))
    m_t, m_s = midpoints.shape[-2], starts.shape[-2]

    def flat(array: np.ndarray, rows: int) -> np.ndarray:
        return np.broadcast_to(array, (*batch, rows, 2)).reshape(math.prod(batch), rows, 2)

    dtype = np.result_type(midpoints, normals, starts, ends)
    out = np.empty((math.prod(batch), m_t, m_s), dtype if dtype.kind == "f" else np.float64)
    kernels.influence_entries(
        flat(midpoints, m_t), flat(normals, m_t), flat(starts, m_s), flat(ends, m_s), out
    )
    if diagonal:
        out[:, np.arange(m_t), np.arange(m_t)] = 0.5
    return out.reshape(*batch, m_t, m_s)


def influence_matrix(panels: PanelArrays) -> np.ndarray:
    """The panel system matrix ``J`` of spec §1: ``J_ii = 1/2``, ``J_ij = -u_unit,j(c_i)·n_i``.

    ``J λ = W - V`` then states ``u(c_i) · n_i = V_i`` at every control point.

    Args:
        panels: m panels.

    Returns:
        (m, m) matrix, dimensionless.
    """
    return influence_matrices(panels.starts[None], panels.ends[None])[0]


_INFLUENCE_CHUNK = 8192
"""Matrix entries computed at once by :func:`influence_matrices`: the dozen work arrays of a
chunk (64 kB each) stay in the core's cache, which makes the elementwise passes about 1.5x
faster than over a whole 400-panel matrix."""


def influence_matrices(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Many panel system matrices at once: ``J`` of each panel set in a batch.

    Same values as :func:`normal_influence` with ``diagonal=True``, computed in place, in
    chunks of rows or of whole matrices, to save memory traffic; the dtype of the inputs
    (float64 or float32) is kept.

    Args:
        starts: (b, m, 2) panel starts of b panel sets, metres.
        ends: (b, m, 2) panel ends, metres (no zero-length panels).

    Returns:
        (b, m, m) matrices, dimensionless.
    """
    delta = ends - starts
    length = np.hypot(delta[..., 0], delta[..., 1])  # (b, m)
    tangents = delta / length[..., None]
    normals = np.stack([tangents[..., 1], -tangents[..., 0]], axis=-1)
    mid = 0.5 * (starts + ends)
    b, m = length.shape
    if kernels.ENABLED:
        return _compiled_normal_influence(mid, normals, starts, ends, diagonal=True)
    out = np.empty((b, m, m), dtype=length.dtype)
    if b * m == 0:
        return out
    # A chunk is a run of whole matrices when they are small, else a run of rows of one.
    if m * m >= _INFLUENCE_CHUNK:
        rows = max(1, _INFLUENCE_CHUNK // m)
        chunks = [(k, k + 1, r, min(r + rows, m)) for k in range(b) for r in range(0, m, rows)]
    else:
        count = _INFLUENCE_CHUNK // (m * m)
        chunks = [(k, min(k + count, b), 0, m) for k in range(0, b, count)]
    for k0, k1, r0, r1 in chunks:
        batch = slice(k0, k1)
        _influence_rows(
            mid[batch, r0:r1],
            normals[batch, r0:r1],
            starts[batch],
            tangents[batch],
            normals[batch],
            length[batch],
            r0,
            out[batch, r0:r1],
        )
    return out


def _influence_rows(
    mid: np.ndarray,
    normals: np.ndarray,
    starts: np.ndarray,
    tangents: np.ndarray,
    source_normals: np.ndarray,
    length: np.ndarray,
    first_row: int,
    out: np.ndarray,
) -> None:
    """Rows ``first_row ...`` of :func:`influence_matrices` for a run of panel sets.

    Args:
        mid, normals: (c, r, 2) control points and unit normals of the target rows.
        starts, tangents, source_normals: (c, m, 2) source panel starts, unit tangents and
            unit normals.
        length: (c, m) source panel lengths.
        first_row: index of the first target row (row i's own panel is column i).
        out: (c, r, m) output.
    """
    tx, ty = tangents[:, None, :, 0], tangents[:, None, :, 1]
    rx = mid[:, :, None, 0] - starts[:, None, :, 0]
    ry = mid[:, :, None, 1] - starts[:, None, :, 1]
    xi = rx * tx
    xi += ry * ty
    eta = rx * ty
    ry *= tx
    eta -= ry
    r = eta.shape[1]
    own = np.arange(r)
    own_panel = (slice(None), own, own + first_row)
    eta[own_panel] = 0.0
    eta_sq = np.multiply(eta, eta, out=rx)
    ratio = xi * xi
    ratio += eta_sq
    shifted = xi - length[:, None, :]
    denominator = np.multiply(xi, shifted, out=xi)
    denominator += eta_sq
    shifted *= shifted
    shifted += eta_sq
    ratio /= shifted
    log_ratio = np.log(ratio, out=ratio)
    eta *= length[:, None, :]
    # On a panel (eta = ±0 between its ends) the outside limit is +π; adding +0.0 turns -0.0
    # into +0.0, for which atan2 gives +π.
    eta += 0.0
    beta = np.arctan2(eta, denominator, out=out)
    # The factors 1/2 (of the log of the squared ratio) and 1/2π ride on the normals.
    scaled = normals * (1.0 / TWO_PI)
    log_ratio *= np.matmul(0.5 * scaled, np.swapaxes(tangents, 1, 2))  # (t_j . n_i) / 4π
    beta *= np.matmul(scaled, np.swapaxes(source_normals, 1, 2))  # (n_j . n_i) / 2π
    beta += log_ratio
    beta[own_panel] = 0.5


def cross_influence_matrix(targets: PanelArrays, sources: PanelArrays) -> np.ndarray:
    """(m_t, m_s) rows of ``J`` for the control points of ``targets`` against ``sources``.

    The targets must not lie on the source panels (use :func:`influence_matrix` for a set
    against itself).
    """
    return normal_influence(targets.midpoints, targets.normals, sources.starts, sources.ends)


# ---------------------------------------------------------------------------------------------
# Uniform flow and goal sink
# ---------------------------------------------------------------------------------------------


def free_velocity(
    points: np.ndarray,
    goal: np.ndarray,
    alpha: float,
    uniform_speed: float,
    goal_strength: float,
) -> np.ndarray:
    """Uniform flow plus goal sink: ``U (cos α, sin α) - (g/2π) (p - G)/|p - G|²``.

    Args:
        points: (N, 2) points, metres.
        goal: (2,) goal G, metres.
        alpha: uniform-flow direction, radians, CCW from +x.
        uniform_speed: U, m/s.
        goal_strength: g, m²/s.

    Returns:
        (N, 2) velocities, m/s (infinite at the goal).
    """
    rel = points - goal[None, :]
    dist_sq = np.einsum("ij,ij->i", rel, rel)
    with np.errstate(divide="ignore", invalid="ignore"):
        sink = -(goal_strength / TWO_PI) * rel / dist_sq[:, None]
    uniform = uniform_speed * np.array([math.cos(alpha), math.sin(alpha)])
    return uniform[None, :] + sink


def free_potential(
    points: np.ndarray,
    goal: np.ndarray,
    alpha: float,
    uniform_speed: float,
    goal_strength: float,
) -> np.ndarray:
    """``-U (x cos α + y sin α) + (g/2π) ln|p - G|`` at (N, 2) points; (N,), m²/s."""
    rel = points - goal[None, :]
    with np.errstate(divide="ignore"):
        sink = (goal_strength / (2.0 * TWO_PI)) * np.log(np.einsum("ij,ij->i", rel, rel))
    return -uniform_speed * (points[:, 0] * math.cos(alpha) + points[:, 1] * math.sin(alpha)) + sink


def normal_free_velocity(
    panels: PanelArrays, goal: np.ndarray, alpha: float, uniform_speed: float, goal_strength: float
) -> np.ndarray:
    """``W_i = u_free(c_i) · n_i`` (paper Eq. 9 with ``u = -grad(phi)``); (m,), m/s."""
    velocity = free_velocity(panels.midpoints, goal, alpha, uniform_speed, goal_strength)
    return np.einsum("ij,ij->i", velocity, panels.normals)


# ---------------------------------------------------------------------------------------------
# The complement: a_max, a and the strengths
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StrengthSolution:
    """Solution of ``J λ = W - a L`` with ``a = ratio · a_max`` (paper Eqs. 13-16)."""

    strengths: np.ndarray
    """(m,) source strength per unit length λ, m/s (NaN if the system is singular)."""
    a_max: float
    """``(g + Lᵀ K W) / (Lᵀ K L)``, 1/s; the panel push ``V = a L`` must stay below it."""
    a: float
    """``ratio · a_max``, 1/s."""
    total_source_strength: float
    """``Ω = Σ λ_j L_j``, m²/s; ``-Ω`` is the flux leaving the obstacles."""
    lkw: float
    """``Lᵀ K W``, m²/s."""
    lkl: float
    """``Lᵀ K L``, m."""
    condition_number: float
    """1-norm condition number estimate of ``J`` (LAPACK gecon)."""
    status: str
    """One of :data:`FIELD_STATUSES`."""


def budget_terms(lkw: float, lkl: float, goal_strength: float, ratio: float) -> tuple[float, float]:
    """``(a_max, a)`` from ``Lᵀ K W`` and ``Lᵀ K L`` (paper Eq. 15); works on arrays too."""
    a_max = (goal_strength + lkw) / lkl
    return a_max, ratio * a_max


def solve_strengths(
    matrix: np.ndarray,
    normal_free: np.ndarray,
    lengths: np.ndarray,
    goal_strength: float,
    ratio: float,
    condition_limit: float = ILL_CONDITIONED,
) -> StrengthSolution:
    """Solve the panel system for ``a_max``, ``a`` and the strengths (spec §1).

    Args:
        matrix: (m, m) ``J``.
        normal_free: (m,) ``W``, m/s.
        lengths: (m,) panel lengths ``L``, metres.
        goal_strength: g, m²/s.
        ratio: ``a / a_max``.
        condition_limit: condition number above which the status is ``ill_conditioned``.

    Returns:
        The solution; a singular system gives NaN strengths and status ``singular``. Nothing
        is raised or warned for a_max <= 0 or poor conditioning; read ``status``.
    """
    m = len(lengths)
    nan = math.nan
    if m == 0:
        return StrengthSolution(np.zeros(0), math.inf, 0.0, 0.0, 0.0, 0.0, 1.0, "no_panels")
    if not np.all(np.isfinite(normal_free)):
        return StrengthSolution(np.full(m, nan), nan, nan, nan, nan, nan, nan, "goal_on_panel")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
        lu, piv = scipy.linalg.lu_factor(matrix, check_finite=True)
    if np.any(np.diag(lu) == 0.0):
        return StrengthSolution(np.full(m, nan), nan, nan, nan, nan, nan, math.inf, "singular")
    rcond, _ = scipy.linalg.lapack.dgecon(lu, float(np.abs(matrix).sum(axis=0).max()), norm="1")
    condition = math.inf if rcond == 0.0 else 1.0 / float(rcond)
    solved = scipy.linalg.lu_solve((lu, piv), np.stack([normal_free, lengths], axis=1))
    kw, kl = solved[:, 0], solved[:, 1]
    lkw = float(lengths @ kw)
    lkl = float(lengths @ kl)
    a_max, a = budget_terms(lkw, lkl, goal_strength, ratio)
    strengths = kw - a * kl
    omega = float(lengths @ strengths)
    if condition > condition_limit:
        status = "ill_conditioned"
    elif not a_max > 0.0:
        status = "a_max_nonpositive"
    else:
        status = "ok"
    return StrengthSolution(strengths, a_max, a, omega, lkw, lkl, condition, status)


def field_converges(a_max: float, omega: float, goal_strength: float, n_panels: int) -> bool:
    """Convergence condition (paper Eq. 6) checked with ``a_max > 0``: ``0 < -Ω < g``.

    A field without panels is uniform flow plus sink, which converges with α pointing at the
    goal; it counts as converging.
    """
    if n_panels == 0:
        return True
    return bool(a_max > 0.0 and 0.0 < -omega < goal_strength)


# ---------------------------------------------------------------------------------------------
# The field object
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PanelField:
    """A solved single-robot field. World frame, metres, seconds.

    ``m`` panels. Velocities are ``u = -grad(phi)``, in m/s of the artificial flow (not robot
    speeds; the multi-robot coordinator normalises them).
    """

    panels: PanelArrays
    """The m panels, normals pointing out of the obstacles."""
    goal: np.ndarray
    """(2,) goal sink position, metres."""
    alpha: float
    """Uniform-flow direction, radians, CCW from +x."""
    uniform_speed: float
    """U, m/s."""
    goal_strength: float
    """g, m²/s."""
    ratio: float
    """a / a_max."""
    strengths: np.ndarray
    """(m,) source strength per unit length λ, m/s."""
    a_max: float
    """Largest admissible panel push, 1/s (inf without panels)."""
    a: float
    """Panel push used, ``ratio · a_max``, 1/s (0 without panels)."""
    total_source_strength: float
    """Ω = Σ λ_j L_j, m²/s."""
    lkw: float
    """Lᵀ K W, m²/s."""
    lkl: float
    """Lᵀ K L, metres."""
    condition_number: float
    """1-norm condition number estimate of J."""
    status: str
    """One of :data:`FIELD_STATUSES`."""
    goal_inside: bool = False
    """The goal lies inside one of the polygons (point in polygon, independent of a_max)."""

    @property
    def panel_starts(self) -> np.ndarray:
        """(m, 2) panel start points, metres."""
        return self.panels.starts

    @property
    def panel_ends(self) -> np.ndarray:
        """(m, 2) panel end points, metres."""
        return self.panels.ends

    @property
    def panel_lengths(self) -> np.ndarray:
        """(m,) panel lengths, metres."""
        return self.panels.lengths

    @property
    def converges(self) -> bool:
        """``a_max > 0``, ``0 < -Ω < g`` and the goal not inside an obstacle (True without
        panels)."""
        return not self.goal_inside and field_converges(
            self.a_max, self.total_source_strength, self.goal_strength, self.panels.count
        )

    @property
    def omega_ratio(self) -> float:
        """``-Ω / g``: the share of the goal's flux that comes from the obstacles."""
        return -self.total_source_strength / self.goal_strength

    def velocity(self, points: object) -> np.ndarray:
        """Field velocity ``u = -grad(phi)`` at (N, 2) points, closed form; (N, 2) m/s.

        Points on a panel get the outside limit; the goal and panel end points are singular.
        """
        pts = as_points(points, "points")
        u = free_velocity(pts, self.goal, self.alpha, self.uniform_speed, self.goal_strength)
        if self.panels.count:
            influence = unit_velocity_influence(pts, self.panels.starts, self.panels.ends)
            u = u + np.einsum("nmk,m->nk", influence, self.strengths)
        return u

    def potential(self, points: object) -> np.ndarray:
        """Potential φ at (N, 2) points (paper Eq. 2), closed form; (N,) m²/s."""
        pts = as_points(points, "points")
        phi = free_potential(pts, self.goal, self.alpha, self.uniform_speed, self.goal_strength)
        if self.panels.count:
            influence = unit_potential_influence(pts, self.panels.starts, self.panels.ends)
            phi = phi + influence @ self.strengths
        return phi


def check_field_parameters(uniform_speed: float, goal_strength: float, ratio: float) -> None:
    """ValueError unless U >= 0, g > 0 and ratio >= 0 are finite."""
    check_non_negative(uniform_speed, "uniform_speed")
    check_positive(goal_strength, "goal_strength")
    check_non_negative(ratio, "ratio")


def solve_field(
    polygons: Sequence[object],
    goal: object,
    position: object,
    uniform_speed: float = 1.0,
    goal_strength: float = 30.0,
    ratio: float = 0.99,
    max_panel_length: float | None = None,
    union: bool = True,
    condition_limit: float = ILL_CONDITIONED,
) -> PanelField:
    """Build and solve the field of one robot among polygonal obstacles.

    The polygons are used as given (inflate them first for a robot of finite size).

    Args:
        polygons: obstacles, each (k, 2), either orientation, metres. May be empty.
        goal: (2,) goal position, metres.
        position: (2,) robot position, metres; sets α, the direction from it to the goal.
        uniform_speed: U, m/s.
        goal_strength: g, m²/s.
        ratio: a / a_max (paper: 0.99; below 1 for convergence).
        max_panel_length: longest panel, metres; None gives one panel per edge (or edge piece).
        union: put panels on the boundary of the union of the polygons (clip overlapping
            parts); False puts panels on every edge.
        condition_limit: condition number above which the status is ``ill_conditioned``.

    Returns:
        The solved field. ``a_max <= 0`` (goal inside or on an obstacle), a goal inside an
        obstacle, singular and ill-conditioned systems are reported through ``status``,
        ``goal_inside`` and ``converges``, never raised or warned.

    Raises:
        ValueError: invalid polygons, points or parameters, or ``position`` equal to ``goal``.
    """
    check_field_parameters(uniform_speed, goal_strength, ratio)
    goal_point = as_point(goal, "goal")
    start = as_point(position, "position")
    heading = goal_point - start
    if not np.any(heading != 0.0):
        raise ValueError(f"position {start.tolist()} equals goal; the flow direction is undefined")
    alpha = math.atan2(float(heading[1]), float(heading[0]))
    polygons = list(polygons)
    if not polygons:
        panels = empty_panels()
    elif union:
        panels = union_boundary_panels(polygons, max_panel_length)
    else:
        panels = polygon_panels(polygons, max_panel_length)
    matrix = influence_matrix(panels) if panels.count else np.zeros((0, 0))
    normal_free = normal_free_velocity(panels, goal_point, alpha, uniform_speed, goal_strength)
    solution = solve_strengths(
        matrix, normal_free, panels.lengths, goal_strength, ratio, condition_limit
    )
    goal_inside = bool(points_in_any_polygon(goal_point[None], polygons)[0])
    status = solution.status
    if goal_inside and status == "ok":
        status = "goal_inside"
    return PanelField(
        panels=panels,
        goal=goal_point,
        alpha=alpha,
        uniform_speed=float(uniform_speed),
        goal_strength=float(goal_strength),
        ratio=float(ratio),
        strengths=solution.strengths,
        a_max=solution.a_max,
        a=solution.a,
        total_source_strength=solution.total_source_strength,
        lkw=solution.lkw,
        lkl=solution.lkl,
        condition_number=solution.condition_number,
        status=status,
        goal_inside=goal_inside,
    )

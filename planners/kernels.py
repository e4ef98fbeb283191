"""Compiled panel-influence kernels, used when numba is installed (the ``fast`` extra).

The planner's two hottest loops evaluate, for every control point against every panel, the
log distance ratio ``ln(r1/r2)`` and the subtended angle ``β`` of a constant-strength source
panel (spec §1). In numpy that is about twenty elementwise passes plus one ``log`` and one
``atan2`` per entry; compiled, the entry stays in registers, and far panels (which subtend a
small angle and see almost equal end distances) skip ``atan2`` and ``log``:

- ``β = atan(z)`` with ``z = ηL / ((p - A)·(p - B))``; for ``(p - A)·(p - B) > 8 |ηL|`` the
  odd series of ``atan`` to ``z¹⁷`` is used, whose first omitted term is below ``8⁻¹⁸/19`` of
  the value (about a hundredth of a float64 rounding unit);
- ``ln(r1²/r2²) = 2 atanh(y)`` with ``y = (r1² - r2²)/(r1² + r2²) = L (2ξ - L)/(r1² + r2²)``;
  for ``|y| < 1/8`` the series of ``atanh`` to ``y¹⁷``, with the same bound. Writing
  ``r1² - r2²`` as ``L (2ξ - L)`` also avoids the cancellation of the plain difference.

Each row of entries takes two passes: the series for every panel, in a loop without branches
that LLVM vectorises, then the exact forms for the panels too near for the series. Both agree
with the numpy forms to a few rounding units (the tests hold them to 1e-13 of the
largest entry). Everything is computed in float64 and stored in the dtype of ``out``. Points
on a panel (``η = 0`` between its ends) get the outside limit ``β = +π``, as in numpy.

numba compiles them on first use (a few seconds, cached on disk afterwards);
:class:`~panelnav.planners.multi.PanelMethodPlanner` calls :func:`warm_up` when it is built,
so that no planning cycle is timed with it. :data:`ENABLED` says whether callers use these
kernels; it is True when numba imports and the environment variable
``PANELNAV_NUMPY_KERNELS`` is unset or ``0``. Setting it to ``1`` (or assigning
``kernels.ENABLED = False``, or within a block ``with kernels.selected(False):``) selects
the numpy forms, for comparison.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
from collections.abc import Callable, Iterator

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - exercised where numba is not installed
    numba = None

AVAILABLE = numba is not None
"""Whether numba could be imported."""

ENABLED = AVAILABLE and os.environ.get("PANELNAV_NUMPY_KERNELS", "0") in ("", "0")
"""Whether :mod:`panelnav.planners` uses the compiled kernels (process-wide)."""

FAR_ANGLE = 0.125
"""|tan β| below which the angle comes from its series (see the module docstring)."""

FAR_RATIO = 0.125
"""|(r1² - r2²)/(r1² + r2²)| below which ``ln(r1²/r2²)`` comes from its series."""


_ODD_SERIES = tuple(1.0 / k for k in range(17, 0, -2))
"""``1/17, 1/15, ..., 1``: the coefficients of the series in :func:`_odd_series`, by Horner."""


def _odd_series(z: float, sign: float) -> float:
    """``z - z³/3 + z⁵/5 - ...`` (sign -1: atan) or ``z + z³/3 + ...`` (sign +1: atanh), to
    ``z¹⁷``."""
    s = sign * z * z
    total = 0.0
    for coefficient in _ODD_SERIES:
        total = total * s + coefficient
    return z * total


def _log_ratio_angle(
    px: float, py: float, ax: float, ay: float, tx: float, ty: float, length: float
) -> tuple[float, float]:
    """``(ln(r1²/r2²), β)`` of the panel from ``A`` along unit tangent ``t`` of ``length`` at
    point ``p`` (metres)."""
    rx = px - ax
    ry = py - ay
    xi = rx * tx + ry * ty
    eta = rx * ty - ry * tx  # (p - A)·n, n = (t_y, -t_x)
    eta_sq = eta * eta
    shifted = xi - length
    # ηL and (p - A)·(p - B) in the panel frame, whose (t, n) axes are left-handed.
    across = eta * length
    along = xi * shifted + eta_sq
    if along > abs(across) / FAR_ANGLE:
        beta = _odd_series(across / along, -1.0)
    elif across == 0.0 and along < 0.0:
        beta = math.pi
    else:
        beta = math.atan2(across, along)
    start_sq = xi * xi + eta_sq
    end_sq = shifted * shifted + eta_sq
    y = length * (xi + xi - length) / (start_sq + end_sq)
    if abs(y) < FAR_RATIO:
        log_ratio = 2.0 * _odd_series(y, 1.0)
    else:
        log_ratio = math.log(start_sq / end_sq)
    return log_ratio, beta


def _far_log_ratio_angle(
    px: float, py: float, ax: float, ay: float, tx: float, ty: float, length: float
) -> tuple[float, float, bool]:
    """:func:`_log_ratio_angle` by the two series alone, without a branch (so that a loop of
    it vectorises), and whether both series apply (else the values are to be discarded)."""
    rx = px - ax
    ry = py - ay
    xi = rx * tx + ry * ty
    eta = rx * ty - ry * tx
    eta_sq = eta * eta
    shifted = xi - length
    across = eta * length
    along = xi * shifted + eta_sq
    beta = _odd_series(across / along, -1.0)
    y = length * (xi + xi - length) / ((xi * xi + eta_sq) + (shifted * shifted + eta_sq))
    log_ratio = 2.0 * _odd_series(y, 1.0)
    far = (along > abs(across) / FAR_ANGLE) & (abs(y) < FAR_RATIO)
    return log_ratio, beta, far


def _copy_sources(
    ax: np.ndarray,
    ay: np.ndarray,
    tx: np.ndarray,
    ty: np.ndarray,
    length: np.ndarray,
    sources: np.ndarray,
) -> None:
    """The (S,) source components, of any strides, into the rows of a (5, S) array, so that
    the loops over them run on contiguous memory."""
    for j in range(sources.shape[1]):
        sources[0, j] = ax[j]
        sources[1, j] = ay[j]
        sources[2, j] = tx[j]
        sources[3, j] = ty[j]
        sources[4, j] = length[j]


def _influence_batch(
    px: np.ndarray,
    py: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    ax: np.ndarray,
    ay: np.ndarray,
    tx: np.ndarray,
    ty: np.ndarray,
    length: np.ndarray,
    out: np.ndarray,
) -> None:
    """``out[b, i, j] = J_ij`` of batch ``b`` (spec §1: ``(1/2π) [ln(r1/r2) t_j·n_i + β
    n_j·n_i]``): targets ``(p, n)`` (B, T), sources ``(A, t, L)`` (B, S).

    Each row in two passes over contiguous copies of the batch's sources: the series for
    every panel (a loop without branches, which vectorises), then :func:`_log_ratio_angle`
    for the panels too near for them (a tenth of them in the benchmark's layouts); the same
    operations per entry as one branching pass, so the same bits.
    """
    inv_4pi = 1.0 / (4.0 * math.pi)
    inv_2pi = 1.0 / (2.0 * math.pi)
    count = out.shape[2]
    sources = np.empty((5, count))
    sx, sy, stx, sty, sl = sources[0], sources[1], sources[2], sources[3], sources[4]
    row = np.empty(count)
    far = np.empty(count, dtype=np.bool_)
    for b in range(out.shape[0]):
        _copy_sources(ax[b], ay[b], tx[b], ty[b], length[b], sources)
        for i in range(out.shape[1]):
            pxi, pyi, nxi, nyi = px[b, i], py[b, i], nx[b, i], ny[b, i]
            for j in range(count):
                log_ratio, beta, far[j] = _far_log_ratio_angle(
                    pxi, pyi, sx[j], sy[j], stx[j], sty[j], sl[j]
                )
                row[j] = (nxi * stx[j] + nyi * sty[j]) * (log_ratio * inv_4pi) + (
                    nxi * sty[j] - nyi * stx[j]
                ) * (beta * inv_2pi)
            for j in range(count):
                if not far[j]:
                    log_ratio, beta = _log_ratio_angle(
                        pxi, pyi, sx[j], sy[j], stx[j], sty[j], sl[j]
                    )
                    row[j] = (nxi * stx[j] + nyi * sty[j]) * (log_ratio * inv_4pi) + (
                        nxi * sty[j] - nyi * stx[j]
                    ) * (beta * inv_2pi)
                out[b, i, j] = row[j]


def _log_ratio_angle_rows(
    px: np.ndarray,
    py: np.ndarray,
    ax: np.ndarray,
    ay: np.ndarray,
    tx: np.ndarray,
    ty: np.ndarray,
    length: np.ndarray,
    log_ratio: np.ndarray,
    beta: np.ndarray,
) -> None:
    """``ln(r1/r2)`` and ``β`` of every panel (m,) at every point (n,), into (n, m) arrays, in
    the two passes of :func:`_influence_batch`."""
    count = log_ratio.shape[1]
    sources = np.empty((5, count))
    sx, sy, stx, sty, sl = sources[0], sources[1], sources[2], sources[3], sources[4]
    _copy_sources(ax, ay, tx, ty, length, sources)
    row_log, row_beta = np.empty(count), np.empty(count)
    far = np.empty(count, dtype=np.bool_)
    for i in range(log_ratio.shape[0]):
        pxi, pyi = px[i], py[i]
        for j in range(count):
            row_log[j], row_beta[j], far[j] = _far_log_ratio_angle(
                pxi, pyi, sx[j], sy[j], stx[j], sty[j], sl[j]
            )
        for j in range(count):
            if not far[j]:
                row_log[j], row_beta[j] = _log_ratio_angle(
                    pxi, pyi, sx[j], sy[j], stx[j], sty[j], sl[j]
                )
            log_ratio[i, j] = 0.5 * row_log[j]
            beta[i, j] = row_beta[j]


_OPTIONS = {"fastmath": {"contract"}, "error_model": "numpy", "cache": True, "nogil": True}

if AVAILABLE:
    _odd_series = numba.njit(inline="always", **_OPTIONS)(_odd_series)
    _log_ratio_angle = numba.njit(inline="always", **_OPTIONS)(_log_ratio_angle)
    _far_log_ratio_angle = numba.njit(inline="always", **_OPTIONS)(_far_log_ratio_angle)
    _copy_sources = numba.njit(inline="always", **_OPTIONS)(_copy_sources)


@functools.cache
def _loops() -> tuple[Callable[..., None], Callable[..., None]]:
    """``(influence batch, log-ratio rows)`` compiled, or loaded from numba's cache, for float64
    inputs of any memory layout and float64 or float32 output (the plain Python loops when
    numba is missing).

    The signatures are explicit, so no call compiles another specialisation, and declare
    layout ``A`` (any strides): the loops run over contiguous copies of the sources, so the
    inputs' strides do not matter. One loop that branched per entry between the series and
    ``atan2``/``log`` took 2.7 ms for the 417-panel matrix of the benchmark (typed
    C-contiguous, LLVM vectorised it by evaluating both branches in every lane: 4.6 ms); the
    two passes take 1.9 ms, to the same bits.
    """
    if not AVAILABLE:
        return _influence_batch, _log_ratio_angle_rows
    vector, matrix = numba.float64[:], numba.float64[:, :]
    batch = [numba.void(*[matrix] * 9, out[:, :, :]) for out in (numba.float64, numba.float32)]
    rows = [numba.void(*[vector] * 7, matrix, matrix)]
    return (
        numba.njit(batch, **_OPTIONS)(_influence_batch),
        numba.njit(rows, **_OPTIONS)(_log_ratio_angle_rows),
    )


def _components(array: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Writable float64 x and y components of (..., 2) points (the compiled signatures take
    writable arrays; a read-only broadcast view is copied)."""
    array = np.asarray(array, dtype=np.float64)
    return tuple(np.require(array[..., k], np.float64, ["W"]) for k in (0, 1))


def _source_terms(starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, ...]:
    """float64 ``(A_x, A_y, t_x, t_y, L)`` of panels (..., 2)."""
    ax, ay = _components(starts)
    bx, by = _components(ends)
    dx, dy = bx - ax, by - ay
    length = np.hypot(dx, dy)
    return ax, ay, dx / length, dy / length, length


def influence_entries(
    points: np.ndarray, normals: np.ndarray, starts: np.ndarray, ends: np.ndarray, out: np.ndarray
) -> np.ndarray:
    """Entries of ``J`` of control points against panels, batched, into ``out``.

    Args:
        points: (B, T, 2) control points, metres.
        normals: (B, T, 2) their unit normals.
        starts: (B, S, 2) panel starts, metres.
        ends: (B, S, 2) panel ends, metres (no zero-length panels).
        out: (B, T, S) writable float64 or float32 output, any strides; a point on a panel
            gets ``β = +π`` (callers set a set's own diagonal to 1/2).

    Returns:
        ``out``.
    """
    if out.dtype not in (np.float64, np.float32) or not out.flags.writeable:
        raise ValueError(f"out must be a writable float64 or float32 array, got {out.dtype}")
    if out.size == 0:
        return out
    ax, ay, tx, ty, length = _source_terms(starts, ends)
    batch, _ = _loops()
    batch(*_components(points), *_components(normals), ax, ay, tx, ty, length, out)
    return out


def log_ratio_and_angle(
    points: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(n, m) ``ln(r1/r2)`` and ``β`` (radians) of panels (m, 2) at points (n, 2), metres."""
    ax, ay, tx, ty, length = _source_terms(starts, ends)
    log_ratio = np.empty((len(points), len(ax)))
    beta = np.empty_like(log_ratio)
    if log_ratio.size:
        _, rows = _loops()
        rows(*_components(points), ax, ay, tx, ty, length, log_ratio, beta)
    return log_ratio, beta


_ATAN_COEFFICIENTS = (8.05374449538e-2, -1.38776856032e-1, 1.99777106478e-1, -3.33329491539e-1)
"""Cephes' single-precision ``atan`` polynomial on ``[-tan(π/8), tan(π/8)]``, in ``t²``
(highest power first): ``atan t ≈ t + t³ P(t²)``, relative error below 2e-7."""


def _angle32(y: np.float32, x: np.float32) -> np.float32:
    """``atan2(y, x)`` in single precision, with libm's signed zeros and infinities, by one
    polynomial on ``[0, tan(π/8)]`` after folding the plane onto ``0 <= a <= 1``, ``a =
    min(|x|, |y|) / max(|x|, |y|)``; within 3e-7 rad of the exact angle (about one float32
    rounding unit of π)."""
    if x != x or y != y:
        return x + y
    ax, ay = abs(x), abs(y)
    big, small = max(ax, ay), min(ax, ay)
    if big == 0.0:
        a = np.float32(0.0)
    elif ax == ay:
        a = np.float32(1.0)  # also both infinite
    else:
        a = small / big
    folded = a > np.float32(0.41421356)  # tan(π/8): atan a = π/4 + atan((a - 1)/(a + 1))
    t = (a - np.float32(1.0)) / (a + np.float32(1.0)) if folded else a
    z = t * t
    p = np.float32(_ATAN_COEFFICIENTS[0])
    for coefficient in _ATAN_COEFFICIENTS[1:]:
        p = p * z + np.float32(coefficient)
    r = p * z * t + t
    if folded:
        r += np.float32(math.pi / 4)
    if ay > ax:
        r = np.float32(math.pi / 2) - r
    if math.copysign(1.0, x) < 0.0:
        r = np.float32(math.pi) - r
    return np.float32(math.copysign(r, y))


@functools.cache
def _angle32_ufunc() -> Callable[..., np.ndarray]:
    """:func:`_angle32` as a compiled ufunc (float32 in, float32 out), or loaded from numba's
    cache."""
    return numba.vectorize(
        ["float32(float32, float32)"], fastmath=_OPTIONS["fastmath"], cache=True
    )(_angle32)


def angle32(y: np.ndarray, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``atan2(y, x)`` of single-precision arrays, radians, broadcast like ``np.arctan2``.

    numpy's float32 ``arctan2`` is not vectorised on every CPU (about 24 ns an element on
    this project's benchmark machine); the compiled one takes about 1 ns, to within 3e-7 rad
    (numpy's own is within 2.3e-7); signed zeros, infinities and NaN give what ``np.arctan2``
    gives. ``out`` should not be one of the inputs: numpy then runs the compiled loop through
    a buffer, about ten times as slowly. With the kernels disabled it is ``np.arctan2``.
    """
    if ENABLED:
        # atan2 is defined everywhere (NaN in, NaN out), so an "invalid" flag can only come
        # from the compiled loop evaluating both sides of a branch: not numpy's to report.
        with np.errstate(invalid="ignore"):
            if out is None:
                return _angle32_ufunc()(y, x)
            return _angle32_ufunc()(y, x, out=out)
    return np.arctan2(y, x, out=out) if out is not None else np.arctan2(y, x)


@contextlib.contextmanager
def selected(enabled: bool) -> Iterator[None]:
    """Within the block, :mod:`panelnav.planners` uses the compiled kernels (``True``; only
    where numba is installed) or the numpy forms (``False``); the choice before is restored
    after, also on an exception. Process-wide, like :data:`ENABLED`."""
    global ENABLED
    saved = ENABLED
    ENABLED = bool(enabled) and AVAILABLE
    try:
        yield
    finally:
        ENABLED = saved


def warm_up() -> None:
    """Compile the kernels now (or load them from numba's cache), so that the first planning
    cycle is not timed with it: a few seconds once per machine, then a fraction of a second per
    process. Does nothing when the kernels are disabled or already loaded."""
    if ENABLED:
        _loops()
        _angle32_ufunc()

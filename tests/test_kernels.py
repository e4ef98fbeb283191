"""The compiled influence kernels agree with the numpy closed forms (spec §1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panelnav.baselines.bench_planner import random_layout
from panelnav.planners import kernels
from panelnav.planners.field_solvers import _log_ratio_and_angle
from panelnav.planners.geometry import panel_arrays
from panelnav.planners.multi import PanelConfig, PanelMethodPlanner
from panelnav.planners.panel import (
    influence_matrices,
    log_distance_ratio,
    normal_influence,
    panel_frame,
    subtended_angle,
)

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")


def _with_kernels(enabled: bool, function, *args):
    with kernels.selected(enabled):
        return function(*args)


def _random_panels(rng: np.random.Generator, count: int, spread: float) -> tuple[np.ndarray, ...]:
    """(1, count, 2) starts and ends: closed random quadrilaterals scattered over ``spread``
    metres, sizes 0.05-0.5 m (panels near and far, long and short)."""
    bodies = count // 4
    centres = rng.uniform(-spread, spread, (bodies, 1, 2))
    angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, (bodies, 4)), axis=1)
    radii = rng.uniform(0.05, 0.5, (bodies, 1))
    corners = centres + radii[..., None] * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    starts = corners.reshape(-1, 2)
    ends = np.roll(corners, -1, axis=1).reshape(-1, 2)
    return starts[None], ends[None]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), spread=st.sampled_from([0.5, 3.0, 50.0]))
def test_compiled_influence_matrix_matches_numpy(seed: int, spread: float) -> None:
    starts, ends = _random_panels(np.random.default_rng(seed), 48, spread)
    compiled = _with_kernels(True, influence_matrices, starts, ends)
    reference = _with_kernels(False, influence_matrices, starts, ends)
    assert compiled.dtype == reference.dtype == np.float64
    np.testing.assert_allclose(compiled, reference, rtol=0.0, atol=1e-13)
    assert np.all(np.diag(compiled[0]) == 0.5)


def test_compiled_influence_batches_and_single_precision() -> None:
    rng = np.random.default_rng(3)
    pairs = [_random_panels(rng, 12, 1.0) for _ in range(5)]
    starts = np.concatenate([s for s, _ in pairs])
    ends = np.concatenate([e for _, e in pairs])
    compiled = _with_kernels(True, influence_matrices, starts, ends)
    reference = _with_kernels(False, influence_matrices, starts, ends)
    np.testing.assert_allclose(compiled, reference, rtol=0.0, atol=1e-13)
    single = _with_kernels(
        True, influence_matrices, starts.astype(np.float32), ends.astype(np.float32)
    )
    assert single.dtype == np.float32
    np.testing.assert_allclose(single, reference, rtol=0.0, atol=1e-5)


def _closed_forms(points: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    xi, eta, length, _, _ = panel_frame(points[:, None], starts[None], ends[None])
    return log_distance_ratio(xi, eta, length), subtended_angle(xi, eta, length)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([1e-3, 0.1, 1.0, 30.0, 1e3]))
def test_compiled_log_ratio_and_angle_match_closed_forms(seed: int, scale: float) -> None:
    """Points from a thousandth to a thousand panel lengths away, on both sides of the series'
    switch-over (``|tan β| = 1/8`` and ``|y| = 1/8``)."""
    rng = np.random.default_rng(seed)
    starts = rng.uniform(-1.0, 1.0, (20, 2))
    ends = starts + rng.uniform(-0.5, 0.5, (20, 2))
    points = rng.uniform(-1.0, 1.0, (30, 2)) * scale
    panels = panel_arrays(starts, ends, np.zeros(20, dtype=int))
    log_ratio, beta = _with_kernels(True, _log_ratio_and_angle, points, panels)
    ref_log, ref_beta = _closed_forms(points, starts, ends)
    np.testing.assert_allclose(log_ratio, ref_log, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(beta, ref_beta, rtol=1e-12, atol=1e-15)


def test_series_switch_over_is_continuous() -> None:
    """Along a ray from a panel's middle the angle and the log ratio pass from ``atan2`` and
    ``log`` to their series with no step: each agrees with the closed forms to rounding."""
    starts, ends = np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]])
    distances = np.geomspace(0.01, 100.0, 4001)
    for direction in ((0.3, 1.0), (1.0, 0.05), (-1.0, -0.4)):
        unit = np.array(direction) / np.hypot(*direction)
        points = np.array([0.5, 0.0]) + distances[:, None] * unit
        log_ratio, beta = kernels.log_ratio_and_angle(points, starts, ends)
        ref_log, ref_beta = _closed_forms(points, starts, ends)
        np.testing.assert_allclose(log_ratio, ref_log, rtol=1e-13, atol=1e-16)
        np.testing.assert_allclose(beta, ref_beta, rtol=1e-13, atol=1e-16)


def test_points_on_a_panel_get_the_outside_limit() -> None:
    """On a panel (η = ±0 between its ends) β is +π, as the numpy forms give; on its line
    beyond the ends β is 0; at a panel end the log ratio is infinite."""
    starts, ends = np.array([[0.0, 0.0]]), np.array([[2.0, 0.0]])
    points = np.array([[0.5, 0.0], [0.5, -0.0], [1.5, 0.0], [3.0, 0.0], [-1.0, 0.0], [2.0, 0.0]])
    log_ratio, beta = kernels.log_ratio_and_angle(points, starts, ends)
    assert beta[:3, 0].tolist() == [math.pi] * 3
    assert beta[3:5, 0].tolist() == [0.0, 0.0]
    assert np.isinf(log_ratio[5, 0])
    np.testing.assert_allclose(
        log_ratio[:5], _closed_forms(points[:5], starts, ends)[0], rtol=1e-14
    )


def test_numpy_forms_are_used_when_disabled(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*args, **kwargs):
        raise AssertionError("compiled kernel called")

    monkeypatch.setattr(kernels, "ENABLED", False)
    monkeypatch.setattr(kernels, "influence_entries", fail)
    monkeypatch.setattr(kernels, "log_ratio_and_angle", fail)
    starts, ends = _random_panels(np.random.default_rng(0), 8, 1.0)
    matrix = influence_matrices(starts, ends)
    panels = panel_arrays(starts[0], ends[0], np.zeros(8, dtype=int))
    log_ratio, _ = _log_ratio_and_angle(np.zeros((1, 2)) + 5.0, panels)
    assert matrix.shape == (1, 8, 8) and log_ratio.shape == (1, 8)


def test_compiled_normal_influence_broadcasts_like_numpy() -> None:
    """Target and source sets with broadcast leading axes, with and without the diagonal."""
    rng = np.random.default_rng(5)
    normals = rng.standard_normal((3, 1, 6, 2))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    cases = [
        (rng.standard_normal((3, 1, 6, 2)), normals, rng.standard_normal((2, 9, 2)), False),
        (rng.standard_normal((6, 2)), normals[0, 0], rng.standard_normal((9, 2)), False),
    ]
    starts, ends = _random_panels(rng, 8, 1.0)
    own = 0.5 * (starts + ends)
    tangents = (ends - starts) / np.linalg.norm(ends - starts, axis=-1, keepdims=True)
    own_normals = np.stack([tangents[..., 1], -tangents[..., 0]], axis=-1)
    for points, point_normals, sources, diagonal in cases:
        source_ends = sources + 0.3 * rng.standard_normal(sources.shape)
        args = (points, point_normals, sources, source_ends, diagonal)
        compiled = _with_kernels(True, normal_influence, *args)
        reference = _with_kernels(False, normal_influence, *args)
        assert compiled.shape == reference.shape
        np.testing.assert_allclose(compiled, reference, rtol=0.0, atol=1e-13)
    args = (own, own_normals, starts, ends, True)
    compiled = _with_kernels(True, normal_influence, *args)
    np.testing.assert_allclose(compiled, _with_kernels(False, normal_influence, *args), atol=1e-13)
    assert np.all(np.diagonal(compiled, axis1=-2, axis2=-1) == 0.5)


def test_compiled_normal_influence_of_empty_sets() -> None:
    for m_t, m_s in ((0, 3), (3, 0), (0, 0)):
        out = normal_influence(
            np.zeros((2, m_t, 2)), np.ones((2, m_t, 2)), np.zeros((m_s, 2)), np.ones((m_s, 2))
        )
        assert out.shape == (2, m_t, m_s)


@pytest.mark.parametrize("solver", ["block", "naive"])
def test_planner_cycle_is_the_same_with_either_kernels(solver: str) -> None:
    """A whole planning cycle (30 robots among boxes) gives the same velocities and
    diagnostics with the compiled and the numpy kernels."""
    snapshot = random_layout(30, np.random.default_rng(7))
    planner = PanelMethodPlanner(PanelConfig.robust(solver=solver))
    compiled = _with_kernels(True, planner.plan, snapshot)
    reference = _with_kernels(False, planner.plan, snapshot)
    np.testing.assert_allclose(compiled.velocities, reference.velocities, rtol=0.0, atol=1e-10)
    for name in ("a_max", "omega_ratio", "field_speed"):
        np.testing.assert_allclose(
            compiled.diagnostics[name], reference.diagnostics[name], rtol=1e-9
        )
    for name in ("held", "yielded", "converged"):
        np.testing.assert_array_equal(compiled.diagnostics[name], reference.diagnostics[name])


def test_outputs_of_any_layout_and_bad_outputs_rejected() -> None:
    starts, ends = _random_panels(np.random.default_rng(2), 4, 1.0)
    points, normals = 0.5 * (starts + ends), np.ones((1, 4, 2)) / np.sqrt(2.0)
    expected = kernels.influence_entries(points, normals, starts, ends, np.empty((1, 4, 4)))
    transposed = np.empty((1, 4, 4)).transpose(0, 2, 1)
    kernels.influence_entries(points, normals, starts, ends, transposed)
    np.testing.assert_array_equal(transposed, expected)
    with pytest.raises(ValueError, match=r"out must be a writable float64 or float32.*int64"):
        kernels.influence_entries(points, normals, starts, ends, np.empty((1, 4, 4), dtype=int))


def test_compiled_signatures_are_fixed_and_of_any_layout() -> None:
    """The loops are compiled for layout A (any strides; C-typed arrays let LLVM vectorise
    both branches, which is slower) with explicit signatures, so read-only broadcast and
    strided views run without compiling anything new (a compile takes ~1 s)."""
    kernels.warm_up()
    batch, rows = kernels._loops()
    for dispatcher in (batch, rows):
        assert all(arg.layout == "A" for sig in dispatcher.signatures for arg in sig)
    before = (list(batch.signatures), list(rows.signatures))
    starts, ends = _random_panels(np.random.default_rng(4), 8, 1.0)
    points = np.broadcast_to(0.5 * (starts + ends), (3, 8, 2))  # read-only
    normals = np.broadcast_to(np.array([0.0, 1.0]), (3, 8, 2))
    wide = np.zeros((3, 8, 4))
    kernels.influence_entries(
        points, normals, wide[..., ::2], (wide + 1.0)[..., 1::2], np.empty((3, 8, 8))
    )
    kernels.influence_entries(points, normals, starts, ends, np.empty((3, 8, 8), dtype=np.float32))
    kernels.log_ratio_and_angle(points[0], starts[0, ::2], ends[0, ::2])
    assert (batch.signatures, rows.signatures) == before


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_single_precision_angle_matches_arctan2(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # Magnitudes over 14 decades, every quadrant, and pairs close to the folding lines
    # (|x| = |y| and |y| = tan(π/8) |x|).
    x = rng.standard_normal(4000) * np.exp(rng.uniform(-16.0, 16.0, 4000))
    y = rng.standard_normal(4000) * np.exp(rng.uniform(-16.0, 16.0, 4000))
    y[:1000] = x[:1000] * rng.choice([-1.0, 1.0], 1000) * (1.0 + rng.uniform(-1e-6, 1e-6, 1000))
    y[1000:2000] = x[1000:2000] * math.tan(math.pi / 8) * (1.0 + rng.uniform(-1e-6, 1e-6, 1000))
    x32, y32 = x.astype(np.float32), y.astype(np.float32)
    angle = _with_kernels(True, kernels.angle32, y32, x32)
    assert angle.dtype == np.float32
    exact = np.arctan2(y32.astype(np.float64), x32.astype(np.float64))
    assert np.max(np.abs(angle - exact)) <= 3e-7


def test_single_precision_angle_special_values() -> None:
    values = np.array([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan], dtype=np.float32)
    y, x = np.meshgrid(values, values, indexing="ij")
    angle = _with_kernels(True, kernels.angle32, y, x)
    expected = np.arctan2(y, x)
    np.testing.assert_array_equal(angle, expected)  # NaN where numpy gives NaN
    assert np.array_equal(np.signbit(angle), np.signbit(expected))
    # Broadcasting and ``out`` as for a ufunc; disabled, it is numpy's.
    out = np.empty((7, 7), dtype=np.float32)
    result = _with_kernels(True, kernels.angle32, values[:, None], values[None, :], out)
    assert result is out
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(_with_kernels(False, kernels.angle32, y, x), expected)


def test_kernel_choice_is_restored_after_the_block() -> None:
    before = kernels.ENABLED
    with pytest.raises(RuntimeError), kernels.selected(not before):
        assert kernels.ENABLED == (not before)
        raise RuntimeError("inside the block")
    assert kernels.ENABLED == before

"""The planner speed benchmark's command line: its table and error report on tiny sizes."""

from __future__ import annotations

import re

import numpy as np
import pytest

from panelnav.baselines import bench_planner
from panelnav.planners import kernels
from panelnav.planners.field_solvers import solve_fields_block
from panelnav.planners.multi import PanelConfig, PanelMethodPlanner


def test_tiny_run_prints_every_column(capsys: pytest.CaptureFixture[str]) -> None:
    bench_planner.main(
        [
            "--sizes", "2,5",
            "--approx-sizes", "12",
            "--error-size", "12",
            "--error-layouts", "1",
            "--error-seeds", "0,3",
            "--repeats", "1",
            "--clock", "cpu",
            "--default-malloc",
        ]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert "naive plan/plan" in out and "allocator: C library defaults" in out
    assert re.search(r"speed reference after the table: [\d.]+ ms \(before: [\d.]+ ms\)", out)
    rows = {
        int(line.split()[0]): line.split()
        for line in out.splitlines()
        if re.match(r"\s*\d+ ", line)
    }
    assert set(rows) == {2, 5, 12}
    for n in (2, 5):
        # plan, block, naive, naive/block, naive/plan, naive plan, naive plan/plan, local
        cells = rows[n][2:]
        assert len(cells) == 8 and cells[-1] == "-"
        plan, naive_plan, ratio = float(cells[0]), float(cells[5]), float(cells[6].rstrip("x"))
        assert plan > 0 and naive_plan > 0
        # Every cell is printed to 0.1: the ratio of the rounded times, widened by that.
        lowest = (naive_plan - 0.05) / (plan + 0.05) - 0.05
        highest = (naive_plan + 0.05) / max(plan - 0.05, 1e-9) + 0.05
        assert lowest <= ratio <= highest
    assert rows[12][2:9] == ["-", "-", "skipped", "-", "-", "-", "-"]
    # With compiled kernels, the naive solve of spec §4 (numpy kernels) is timed beside them.
    numpy_naive = re.findall(
        r"^  at (\d+) robots: ([\d.]+) ms, ([\d.]+)x the plan, ([\d.]+)x the block solve$",
        out,
        re.MULTILINE,
    )
    if kernels.ENABLED:
        assert [int(row[0]) for row in numpy_naive] == [2, 5]
        for n, ms, ratio, _ in numpy_naive:
            plan = float(rows[int(n)][2])
            assert float(ms) > 0
            assert (float(ms) - 0.05) / (plan + 0.005) - 0.05 <= float(ratio)
            assert float(ratio) <= (float(ms) + 0.05) / max(plan - 0.005, 1e-9) + 0.05
    else:
        assert numpy_naive == []
    assert float(rows[12][-1]) > 0
    # The error report pools one layout of each error seed: up to 24 fields (7 nearest exactly,
    # the 4 nearest the goal each on its own: close to exact, not equal).
    assert "1 layouts x seeds 0,3" in out
    report = re.search(r"all fields\s+n=\s*(\d+)", out)
    assert report is not None and int(report.group(1)) == 24
    report = re.search(r"fields followed .* n=\s*(\d+)\s+median\s+([\d.]+) deg", out)
    assert report is not None and 0 < int(report.group(1)) <= 24 and float(report.group(2)) < 2.0
    assert re.search(r"of which drive their robot\s+n=\s*\d+", out) is not None
    assert re.search(r"per error seed: 0: [\d.]+ deg, 3: [\d.]+ deg", out) is not None


def test_numpy_kernels_are_timed_on_request_and_the_choice_is_undone(
    capsys: pytest.CaptureFixture[str],
) -> None:
    enabled = kernels.ENABLED
    args = ["--sizes", "2", "--approx-sizes", "", "--repeats", "1", "--error-size", "5"]
    bench_planner.main([*args, "--error-layouts", "1", "--numpy-kernels"])
    out = capsys.readouterr().out
    assert "panel influence kernels: numpy (" in out
    assert kernels.ENABLED == enabled
    bench_planner.main([*args, "--error-layouts", "1"])
    expected = "compiled (numba" if kernels.ENABLED else "numpy ("
    assert f"panel influence kernels: {expected}" in capsys.readouterr().out


def test_timed_runs_are_interleaved() -> None:
    calls: list[str] = []

    def record(name: str) -> None:
        calls.append(name)
        sum(range(2000))  # something to time

    functions = {
        "a": (lambda: record("a"), 3),
        "b": (lambda: record("b"), 1),
        "c": (lambda: record("c"), 0),
    }
    times = bench_planner.interleaved_best_ms(functions)
    # One warm-up call each (none for c, which has no runs), then rounds: a and b, then a twice.
    assert calls == ["a", "b", "a", "b", "a", "a"]
    assert times["a"] > 0 and times["b"] > 0 and times["c"] == float("inf")


def test_driving_fields_are_the_ones_followed_as_planned() -> None:
    """A field the planner drives by moves its robot along the field's own direction; the
    other robots are held, snapped or steered otherwise."""
    planner = PanelMethodPlanner(PanelConfig.robust())
    snapshot = bench_planner.random_layout(40, np.random.default_rng([5, 40, 1]))
    problem, solved = planner.build_problem(snapshot)
    driving = bench_planner.driving_fields(planner, snapshot, solved)
    velocities = planner.plan(snapshot).velocities[solved]
    field = solve_fields_block(problem).velocity
    assert 0 < driving.sum() < len(driving)
    moved = velocities[driving]
    cosine = np.einsum("ki,ki->k", moved, field[driving]) / (
        np.hypot(*moved.T) * np.hypot(*field[driving].T)
    )
    np.testing.assert_allclose(cosine, 1.0, atol=1e-9)
    speeds = np.hypot(*velocities.T)
    held = planner.plan(snapshot).diagnostics["held"][solved]
    assert np.all(speeds[held] == 0.0) and not np.any(held & driving)


def test_per_seed_maxima_match_single_seed_reports(capsys: pytest.CaptureFixture[str]) -> None:
    common = ["--sizes", "", "--approx-sizes", "", "--error-size", "12", "--error-layouts", "2"]
    bench_planner.main([*common, "--error-seeds", "0,3"])
    pooled = re.search(r"per error seed: 0: ([\d.]+) deg, 3: ([\d.]+) deg", capsys.readouterr().out)
    assert pooled is not None
    for seed, value in zip((0, 3), pooled.groups(), strict=True):
        bench_planner.main([*common, "--error-seeds", str(seed)])
        alone = re.search(r"fields followed .* max\s+([\d.]+) deg", capsys.readouterr().out)
        assert alone is not None and float(alone.group(1)) == pytest.approx(float(value), abs=0.051)

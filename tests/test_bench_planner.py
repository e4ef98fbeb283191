"""The planner speed benchmark's command line: its table and error report on tiny sizes."""

from __future__ import annotations

import re

import pytest

from panelnav.baselines import bench_planner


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
        assert ratio == pytest.approx(naive_plan / plan, rel=0.06)
    assert rows[12][2:9] == ["-", "-", "skipped", "-", "-", "-", "-"]
    assert float(rows[12][-1]) > 0
    # The error report pools one layout of each error seed: up to 24 fields (7 nearest exactly,
    # the 4 nearest the goal each on its own: close to exact, not equal).
    assert "1 layouts x seeds 0,3" in out
    report = re.search(r"all fields\s+n=\s*(\d+)", out)
    assert report is not None and int(report.group(1)) == 24
    report = re.search(r"fields followed .* n=\s*(\d+)\s+median\s+([\d.]+) deg", out)
    assert report is not None and 0 < int(report.group(1)) <= 24 and float(report.group(2)) < 2.0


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

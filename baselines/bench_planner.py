"""Speed benchmark of the panel-method planner: planning time per control cycle vs robots.

Run ``python -m panelnav.baselines.bench_planner``. Random layouts: robots and goals in a
square (centres at least 0.6 m apart), four static 0.5 m boxes (16 static panels, spec §4),
robots 0.20 × 0.15 m with random headings, robust configuration. For every size it times

- ``plan``: one full :meth:`PanelMethodPlanner.plan` cycle (geometry, union boundary, solve,
  coordination) with the exact block-removal solver;
- ``block``: the block-removal solve alone on the prepared fields;
- ``naive``: a dense LU per robot on the same fields (skipped above ``--naive-max``);
- ``naive plan``: the same full cycle with the naive solver (dense LU per robot, the
  passage-yield test's second solve included), so that ``naive plan / plan`` compares like
  with like;
- ``local``: a full cycle with the neighbour + far-field approximation;
- with compiled kernels, also the naive solve with the numpy kernels (the naive solve of spec
  §4, whose matrices are built by elementwise numpy passes), printed after the table.

It also reports the approximation's direction error against the exact field, over the fields
the planner follows, over those whose goal is not against another body
(:func:`goal_against_body`) and over those that set their robot's velocity in the exact
planner's cycle (:func:`driving_fields`). BLAS runs on one thread, and freed heap memory is
kept for reuse (:func:`~panelnav.planners.memory.retain_freed_memory`; ``--default-malloc``
leaves the C library's settings) for every solver timed, naive included. Times are the minimum
over ``--repeats`` runs (the naive ones: at most 3 runs from 51 to 100 robots, 1 above), the
runs of the solvers compared interleaved (:func:`interleaved_best_ms`); nothing is asserted
(machine dependent).
"""

from __future__ import annotations

import os

# One BLAS thread; these must be set before numpy is imported.
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_variable] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import itertools  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from panelnav.envs.snapshot import WorldSnapshot, rectangle_corners  # noqa: E402
from panelnav.planners import kernels  # noqa: E402
from panelnav.planners.memory import retain_freed_memory  # noqa: E402
from panelnav.planners.multi import (  # noqa: E402
    FieldBatch,
    FieldProblem,
    PanelConfig,
    PanelMethodPlanner,
    batch_velocity_direction_error_deg,
    field_coverage,
    robot_panel_sets,
    solve_fields_block,
    solve_fields_local,
    solve_fields_naive,
)

ROBOT_SIZE_M = (0.20, 0.15)
BOX_HALF_M = 0.25


@dataclass(frozen=True)
class Args:
    """Benchmark settings."""

    sizes: tuple[int, ...] = (2, 5, 10, 20, 50, 100, 200)
    """Robot counts timed with the exact solver."""
    approx_sizes: tuple[int, ...] = (500, 1000)
    """Robot counts timed with the approximation only."""
    naive_max: int = 200
    """Largest robot count for which the naive per-robot solve is run."""
    repeats: int = 15
    """Timed runs per measurement (the minimum is reported). Fifteen, because the first cycles
    after a naive run (seconds of other work) are slow and the machine's speed drifts: with 5
    the 100-robot cycle came out about 30 % slower than in a run of its own."""
    error_size: int = 200
    """Robot count at which the approximation's direction error is measured."""
    error_layouts: int = 10
    """Number of random layouts per error seed the direction error is pooled over."""
    error_seeds: tuple[int, ...] | None = None
    """Seeds of the error layouts (``error_layouts`` each); None: ``seed`` alone."""
    neighbours: int = PanelConfig.local_neighbours
    """Nearest robots treated exactly by the approximation."""
    goal_neighbours: int = PanelConfig.local_goal_neighbours
    """Robots nearest to each goal treated exactly by the approximation."""
    seed: int = 0
    """Seed of the layouts (each drawn from its own generator, seeded with this and the size)."""
    clock: str = "wall"
    """``"wall"``: elapsed time; ``"cpu"``: this process's CPU time (less sensitive to other
    load on the machine, since BLAS runs on one thread)."""
    compiled_kernels: bool = True
    """Use the compiled influence kernels (:mod:`~panelnav.planners.kernels`) when numba is
    installed; ``--numpy-kernels`` times the numpy forms instead."""
    retain_memory: bool = True
    """Keep freed heap memory for reuse (:func:`~panelnav.planners.memory.retain_freed_memory`)
    for every solver timed; ``--default-malloc`` leaves the C library's defaults."""


def parse_args(argv: list[str] | None = None) -> Args:
    defaults = Args()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])

    def sizes(text: str) -> tuple[int, ...]:
        return tuple(int(x) for x in text.split(",") if x)

    parser.add_argument("--sizes", type=sizes, default=defaults.sizes)
    parser.add_argument("--approx-sizes", type=sizes, default=defaults.approx_sizes)
    parser.add_argument("--naive-max", type=int, default=defaults.naive_max)
    parser.add_argument("--repeats", type=int, default=defaults.repeats)
    parser.add_argument("--error-size", type=int, default=defaults.error_size)
    parser.add_argument("--error-layouts", type=int, default=defaults.error_layouts)
    parser.add_argument(
        "--error-seeds",
        type=sizes,
        default=None,
        help="comma-separated seeds of the error layouts, pooled (default: --seed)",
    )
    parser.add_argument("--neighbours", type=int, default=defaults.neighbours)
    parser.add_argument("--goal-neighbours", type=int, default=defaults.goal_neighbours)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--clock", choices=("wall", "cpu"), default=defaults.clock)
    parser.add_argument(
        "--default-malloc",
        action="store_true",
        help="leave glibc's allocator settings (large temporaries then page-fault every cycle)",
    )
    parser.add_argument(
        "--numpy-kernels",
        action="store_true",
        help="evaluate panel influences with numpy even when numba is installed",
    )
    ns = parser.parse_args(argv)
    return Args(
        sizes=ns.sizes,
        approx_sizes=ns.approx_sizes,
        naive_max=ns.naive_max,
        repeats=max(1, ns.repeats),
        error_size=ns.error_size,
        error_layouts=max(1, ns.error_layouts),
        error_seeds=ns.error_seeds or None,
        neighbours=ns.neighbours,
        goal_neighbours=ns.goal_neighbours,
        seed=ns.seed,
        clock=ns.clock,
        compiled_kernels=not ns.numpy_kernels,
        retain_memory=not ns.default_malloc,
    )


def _box(centre: np.ndarray, half: float) -> np.ndarray:
    x, y = centre
    return np.array(
        [[x - half, y - half], [x + half, y - half], [x + half, y + half], [x - half, y + half]]
    )


def _spaced_points(
    count: int, side: float, min_gap: float, avoid: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """``count`` points in the square ``[-side/2, side/2]²``, pairwise and from ``avoid`` at
    least ``min_gap`` apart (rejection sampling in batches)."""
    points = np.zeros((0, 2))
    while len(points) < count:
        for candidate in rng.uniform(-side / 2, side / 2, (4 * count, 2)):
            if len(points) == count:
                break
            others = np.concatenate([points, avoid])
            if len(others) and np.min(np.hypot(*(others - candidate).T)) < min_gap:
                continue
            points = np.concatenate([points, candidate[None]])
    return points


def random_layout(n: int, rng: np.random.Generator) -> WorldSnapshot:
    """A random benchmark world of ``n`` robots (see the module docstring)."""
    side = math.sqrt(n) + 2.0
    centres = rng.uniform(-side / 3, side / 3, (4, 2))
    static = tuple(_box(c, BOX_HALF_M) for c in centres)
    keep_clear = np.repeat(centres, 1, axis=0)
    positions = _spaced_points(n, side, 0.6, keep_clear, rng)
    goals = _spaced_points(n, side, 0.6, keep_clear, rng)
    headings = rng.uniform(-math.pi, math.pi, n)
    sizes = np.tile(ROBOT_SIZE_M, (n, 1))
    return WorldSnapshot(
        time_s=0.0,
        control_dt_s=0.1,
        agent_ids=tuple(f"robot_{i}" for i in range(n)),
        positions=positions,
        headings=headings,
        velocities=np.zeros((n, 2)),
        angular_velocities=np.zeros(n),
        sizes=sizes,
        goals=goals,
        max_speeds=np.full(n, 0.1),
        max_turn_rates=np.ones(n),
        active=np.ones(n, dtype=bool),
        arrived=np.zeros(n, dtype=bool),
        robot_polygons=rectangle_corners(positions, headings, sizes),
        static_polygons=static,
        moving_polygons=(),
        moving_velocities=np.zeros((0, 2)),
        wall_polygons=(),
        arena=(-side / 2, -side / 2, side / 2, side / 2),
        walled=False,
        goal_tolerance_m=0.05,
    )


def interleaved_best_ms(
    functions: dict[str, tuple[Callable[[], Any], int]], clock: str = "wall"
) -> dict[str, float]:
    """Minimum time of each function over its runs, milliseconds, the runs interleaved.

    Round r calls, in turn, every function that has more than r runs (after one warm-up call
    each; a function with no runs is not called and gets ``inf``), so that figures compared
    with one another see the same phases of the machine's speed (it varies over seconds on a
    shared host).

    Args:
        functions: name -> (function, runs).
        clock: ``"wall"`` or ``"cpu"`` (this process's CPU time).
    """
    timer = time.process_time if clock == "cpu" else time.perf_counter
    best = {name: math.inf for name in functions}
    for function, runs in functions.values():
        if runs > 0:
            function()
    for round_ in range(max((runs for _, runs in functions.values()), default=0)):
        for name, (function, runs) in functions.items():
            if round_ < runs:
                start = timer()
                function()
                best[name] = min(best[name], timer() - start)
    return {name: 1e3 * value for name, value in best.items()}


def best_time_ms(function: Callable[[], Any], repeats: int, clock: str = "wall") -> float:
    """Minimum time of ``repeats`` calls after one warm-up call, milliseconds."""
    timer = time.process_time if clock == "cpu" else time.perf_counter
    function()
    best = math.inf
    for _ in range(repeats):
        start = timer()
        function()
        best = min(best, timer() - start)
    return 1e3 * best


REFERENCE_SIZE = 512
"""Order of the matrix product timed as the machine's speed reference."""


def reference_product_ms(clock: str = "wall", repeats: int = 20) -> float:
    """Minimum time of one :data:`REFERENCE_SIZE`² float64 matrix product, milliseconds: a
    yardstick printed before and after the table, so figures from runs on different machines
    (or on one machine whose speed drifts) can be compared as multiples of it."""
    matrix = np.random.default_rng(0).standard_normal((REFERENCE_SIZE, REFERENCE_SIZE))
    return best_time_ms(lambda: matrix @ matrix, repeats, clock)


def usable_fields(problem: FieldProblem, a_max: np.ndarray) -> np.ndarray:
    """(n_p,) fields the coordinator would follow: a_max > 0, goal and robot not covered."""
    inside, covered = field_coverage(problem)
    return (a_max > 0) & ~inside & ~covered


def driving_fields(planner: PanelMethodPlanner, snapshot: Any, solved: np.ndarray) -> np.ndarray:
    """(n_p,) fields that set their robot's velocity in ``planner``'s cycle on ``snapshot``:
    the robot is neither held (``a_max <= 0``, a covered goal, a passage yield, the low-speed
    hold under the ``u_max`` normalisation) nor snapped, escaping, dodging or driving straight.
    ``solved``: the snapshot index of each field (from :meth:`PanelMethodPlanner.build_problem`).
    """
    flags = planner.plan(snapshot).diagnostics
    off = (
        "held",
        "snapped",
        "escaped_stagnation",
        "escaped_inside",
        "dodged",
        "straight",
        "final_approach",
    )
    others = np.logical_or.reduce([np.asarray(flags[name], dtype=bool) for name in off])
    return ~others[solved]


def goal_against_body(problem: FieldProblem, batch: FieldBatch) -> np.ndarray:
    """(n_p,) fields whose bodies' net response to the free flow outweighs the goal sink,
    ``|Lᵀ K W| > g``: the goal lies against another body, whose nearest panels see the sink's
    singular stream, and the discrete field there is dominated by that (net sources of several
    m²/s on bodies a metre or two from the goal). Recovered from the batch's budget terms:
    ``Lᵀ K L' = (Ω + g) / (a_max - a)``, ``Lᵀ K W = a_max Lᵀ K L' - g``."""
    g = problem.goal_strength
    with np.errstate(divide="ignore", invalid="ignore"):
        lkl = (batch.total_source_strength + g) / (batch.a_max - batch.a)
        lkw = batch.a_max * lkl - g
    return np.isfinite(lkw) & (np.abs(lkw) > g)


def _with_numpy_kernels(function: Callable[..., Any], *args: Any) -> Any:
    """``function(*args)`` with the numpy forms of the influence kernels."""
    with kernels.selected(False):
        return function(*args)


def _thread_note() -> str:
    with contextlib.suppress(ImportError):
        import threadpoolctl  # type: ignore[import-not-found]

        info = threadpoolctl.threadpool_info()
        threads = sorted({entry.get("num_threads") for entry in info})
        return f"BLAS threads (threadpoolctl): {threads}"
    return "BLAS threads: OPENBLAS/OMP/MKL_NUM_THREADS=1 set before importing numpy"


def _kernel_note(requested: bool) -> str:
    if kernels.ENABLED:
        return f"compiled (numba {kernels.numba.__version__})"
    if not kernels.AVAILABLE:
        return "numpy (numba is not installed)"
    return f"numpy ({'PANELNAV_NUMPY_KERNELS' if requested else '--numpy-kernels'})"


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    with kernels.selected(kernels.ENABLED and args.compiled_kernels):
        _run(args)


def _run(args: Args) -> None:
    exact = PanelMethodPlanner(PanelConfig.robust(solver="block"))
    naive = PanelMethodPlanner(PanelConfig.robust(solver="naive"))
    local = PanelMethodPlanner(
        PanelConfig.robust(
            solver="local",
            local_neighbours=args.neighbours,
            local_goal_neighbours=args.goal_neighbours,
        )
    )
    print(_thread_note())
    print(f"panel influence kernels: {_kernel_note(args.compiled_kernels)}")
    if args.retain_memory and retain_freed_memory():
        print(
            "allocator: freed memory kept for reuse (glibc mallopt: mmap threshold 32 MiB, "
            "trim threshold 128 MiB; --default-malloc to leave the defaults)"
        )
    else:
        print("allocator: C library defaults")
    with contextlib.suppress(OSError):
        load = os.getloadavg()
        print(f"machine load average (1, 5, 15 min): {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    print(
        f"layouts: robots {ROBOT_SIZE_M[0]}x{ROBOT_SIZE_M[1]} m in a (sqrt(n)+2) m square, "
        f"4 static boxes (16 panels); robust config; min of {args.repeats} runs, {args.clock} clock"
    )
    reference_before = reference_product_ms(args.clock)
    print(
        f"speed reference: a {REFERENCE_SIZE} x {REFERENCE_SIZE} float64 matrix product takes "
        f"{reference_before:.2f} ms"
    )
    header = (
        f"{'robots':>6} {'panels':>6} {'plan ms':>9} {'block ms':>9} {'naive ms':>10} "
        f"{'naive/block':>11} {'naive/plan':>10} {'naive plan ms':>13} {'naive plan/plan':>15} "
        f"{'local plan ms':>13}"
    )
    print(header)
    print("-" * len(header))
    numpy_naive: list[tuple[int, float, float, float]] = []
    for n in sorted(set(args.sizes) | set(args.approx_sizes)):
        # Seeded by size, so that timing a subset of the sizes times the same layouts.
        snapshot = random_layout(n, np.random.default_rng([args.seed, n]))
        problem, _ = exact.build_problem(snapshot)
        panels = robot_panel_sets(problem).base.count
        cells = [f"{n:>6}", f"{panels:>6}"]
        if n in args.sizes:
            timed = {
                "plan": (lambda s=snapshot: exact.plan(s), args.repeats),
                "block": (lambda p=problem: solve_fields_block(p), args.repeats),
            }
            if n <= args.naive_max:
                # The naive solves take seconds: fewer runs above 50 robots, but more than one
                # up to 100 (their minimum, like the others', is the figure compared).
                naive_repeats = args.repeats if n <= 50 else min(args.repeats, 3 if n <= 100 else 1)
                timed["naive"] = (lambda p=problem: solve_fields_naive(p), naive_repeats)
                timed["naive plan"] = (lambda s=snapshot: naive.plan(s), naive_repeats)
                if kernels.ENABLED:
                    timed["numpy naive"] = (
                        lambda p=problem: _with_numpy_kernels(solve_fields_naive, p),
                        naive_repeats,
                    )
            times = interleaved_best_ms(timed, args.clock)
            plan_ms, block_ms = times["plan"], times["block"]
            if "numpy naive" in times:
                numpy_naive.append((n, times["numpy naive"], plan_ms, block_ms))
            cells += [f"{plan_ms:>9.2f}", f"{block_ms:>9.2f}"]
            if n <= args.naive_max:
                naive_ms, naive_plan_ms = times["naive"], times["naive plan"]
                cells += [
                    f"{naive_ms:>10.1f}",
                    f"{naive_ms / block_ms:>10.1f}x",
                    f"{naive_ms / plan_ms:>9.1f}x",
                    f"{naive_plan_ms:>13.1f}",
                    f"{naive_plan_ms / plan_ms:>14.1f}x",
                ]
            else:
                cells += [f"{'skipped':>10}", f"{'-':>11}", f"{'-':>10}"]
                cells += [f"{'-':>13}", f"{'-':>15}"]
        else:
            cells += [f"{'-':>9}", f"{'-':>9}", f"{'skipped':>10}", f"{'-':>11}", f"{'-':>10}"]
            cells += [f"{'-':>13}", f"{'-':>15}"]
        if n in args.approx_sizes or n == args.error_size:
            local_ms = best_time_ms(lambda s=snapshot: local.plan(s), args.repeats, args.clock)
            cells.append(f"{local_ms:>13.1f}")
        else:
            cells.append(f"{'-':>13}")
        print(" ".join(cells))
        sys.stdout.flush()
    if args.naive_max < max(args.sizes, default=0):
        print(
            f"naive solve skipped above {args.naive_max} robots (O(n m^3): it would take too long)"
        )
    print("naive skipped for the approximation-only sizes: the exact solve is not run there")
    if numpy_naive:
        print(
            "naive solve with numpy kernels (the naive solve of spec §4), timed in the rounds "
            "above, against the compiled plan and block solve:"
        )
        for n, ms, plan_ms, block_ms in numpy_naive:
            print(
                f"  at {n} robots: {ms:.1f} ms, {ms / plan_ms:.1f}x the plan, "
                f"{ms / block_ms:.1f}x the block solve"
            )
    print(
        f"speed reference after the table: {reference_product_ms(args.clock):.2f} ms "
        f"(before: {reference_before:.2f} ms)"
    )

    # Direction error of the approximation against the exact field.
    errors, usable, absolute, against, driving = [], [], [], [], []
    error_seeds = (args.seed,) if args.error_seeds is None else args.error_seeds
    for error_seed, layout in itertools.product(error_seeds, range(args.error_layouts)):
        rng = np.random.default_rng([error_seed, args.error_size, layout + 1])
        snapshot = random_layout(args.error_size, rng)
        problem, solved = exact.build_problem(snapshot)
        reference = solve_fields_block(problem)
        approx = solve_fields_local(problem, args.neighbours, args.goal_neighbours)
        errors.append(batch_velocity_direction_error_deg(reference, approx))
        absolute.append(np.hypot(*(approx.velocity - reference.velocity).T))
        usable.append(usable_fields(problem, reference.a_max))
        against.append(goal_against_body(problem, reference))
        driving.append(driving_fields(exact, snapshot, solved))
    error = np.concatenate(errors)
    mask = np.concatenate(usable)
    clear = mask & ~np.concatenate(against)
    speed_error = np.concatenate(absolute)[mask] / exact.config.uniform_speed
    print(
        f"\napproximation direction error at {args.error_size} robots, "
        f"{args.error_layouts} layouts x seeds {','.join(str(x) for x in error_seeds)}, "
        f"k={args.neighbours} nearest + {args.goal_neighbours} nearest the goal:"
    )
    for label, values in (
        ("fields followed (a_max>0, goal free)", error[mask]),
        ("  of which goal not against a body", error[clear]),
        ("  of which drive their robot", error[mask & np.concatenate(driving)]),
        ("all fields", error),
    ):
        if len(values) == 0:
            print(f"  {label:<38} n=   0")
            continue
        print(
            f"  {label:<38} n={len(values):>4}  median {np.median(values):6.2f} deg  "
            f"p90 {np.quantile(values, 0.9):6.2f} deg  p99 {np.quantile(values, 0.99):6.2f} deg  "
            f"max {np.max(values):7.2f} deg  above 7/10 deg: {np.sum(values > 7)}/"
            f"{np.sum(values > 10)}"
        )
    print(
        f"  {'|u_approx - u_exact| / U, fields followed':<38} median {np.median(speed_error):.4f}"
        f"  p90 {np.quantile(speed_error, 0.9):.4f}  max {np.max(speed_error):.4f}"
        " (the largest where the goal is against a body)"
    )
    if len(error_seeds) > 1:
        # Each seed's layouts are consecutive in the pooled arrays.
        seed_of = np.repeat(
            np.repeat(np.arange(len(error_seeds)), args.error_layouts),
            [len(x) for x in errors],
        )
        followed = [error[mask & (seed_of == i)] for i in range(len(error_seeds))]
        print(
            "  max over the fields followed, per error seed: "
            + ", ".join(
                f"{seed}: {np.max(values):.1f} deg" if len(values) else f"{seed}: -"
                for seed, values in zip(error_seeds, followed, strict=True)
            )
        )


if __name__ == "__main__":
    main()

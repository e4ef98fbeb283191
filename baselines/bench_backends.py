"""Speed benchmark of the harness backends: episodes per second, serial vs processes vs Ray.

Run ``python -m panelnav.baselines.bench_backends``. Every backend runs the same episodes
(a suite's scenarios with ``--seeds`` seeds each, for every policy); the time is the harness's
own ``wall_time_s``: it includes starting worker processes (process backend) and Ray workers
importing the project on first use, but not starting the local Ray instance, which is timed
separately. With ``--repeats`` above 1 the best run of each backend is shown (Ray keeps its
workers between runs; a process pool is new every run). The tables of all backends are
compared too. The figures are printed, never asserted: they depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from typing import Any

BACKEND_ORDER = ("serial", "process", "ray")


@dataclass(frozen=True)
class Args:
    """Benchmark settings."""

    suite: str = "smoke"
    """Suite whose scenarios are run."""
    seeds: int = 8
    """Seeds per scenario (0..seeds-1)."""
    policies: tuple[str, ...] = ("straight", "apf")
    """Policies, each run on every episode."""
    workers: int = 2
    """Processes of the process backend and CPUs of the local Ray instance."""
    backends: tuple[str, ...] = BACKEND_ORDER
    """Backends to time."""
    address: str | None = None
    """Ray cluster to use instead of a local instance (``auto`` or ``HOST:PORT``)."""
    batch_size: int | None = None
    """Episodes per Ray task (default: the harness's automatic size)."""
    time_limit_s: float | None = 10.0
    """Episode time limit, simulated seconds (None: the scenarios' own)."""
    repeats: int = 1
    """Runs per backend; the best is reported."""

    def __post_init__(self) -> None:
        for backend in self.backends:
            if backend not in BACKEND_ORDER:
                raise ValueError(f"backends: expected some of {BACKEND_ORDER}, got {backend!r}")
        for name in ("seeds", "workers", "repeats"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")


def _parse_args(argv: list[str] | None = None) -> Args:
    defaults = Args()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default=defaults.suite)
    parser.add_argument("--seeds", type=int, default=defaults.seeds)
    parser.add_argument("--policies", default=",".join(defaults.policies))
    parser.add_argument("--workers", type=int, default=defaults.workers)
    parser.add_argument("--backends", default=",".join(defaults.backends))
    parser.add_argument("--address", default=None)
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument(
        "--time-limit", type=float, default=defaults.time_limit_s, help="0: the scenarios' own"
    )
    parser.add_argument("--repeats", type=int, default=defaults.repeats)
    ns = parser.parse_args(argv)
    return Args(
        suite=ns.suite,
        seeds=ns.seeds,
        policies=tuple(p.strip() for p in ns.policies.split(",") if p.strip()),
        workers=ns.workers,
        backends=tuple(b.strip() for b in ns.backends.split(",") if b.strip()),
        address=ns.address,
        batch_size=ns.batch_size,
        time_limit_s=ns.time_limit or None,
        repeats=ns.repeats,
    )


def run(args: Args) -> dict[str, Any]:
    """Time every backend; returns ``{"episodes", "ray_init_s", "rates": {backend: eps/s},
    "identical": bool}``."""
    from panelnav.baselines.evaluate import _json_ready, evaluate
    from panelnav.baselines.suites import get_suite

    suite = get_suite(args.suite).with_seeds(range(args.seeds))
    options = {"time_limit": args.time_limit_s} if args.time_limit_s else {}
    n_episodes = suite.n_episodes * len(args.policies)
    rates: dict[str, float] = {}
    tables: dict[str, Any] = {}
    ray_init_s = float("nan")

    def timed(**backend: Any) -> float:
        best = float("inf")
        for _ in range(args.repeats):
            result = evaluate(
                list(args.policies),
                suite,
                progress=False,
                env_options=options,
                keep_logs=False,
                **backend,
            )
            best = min(best, result.wall_time_s)
            tables[backend["backend"]] = json.dumps(_json_ready(result.table()))
        return n_episodes / best

    for backend in args.backends:
        if backend == "serial":
            rates[backend] = timed(backend="serial")
        elif backend == "process":
            rates[backend] = timed(backend="process", workers=args.workers)
        else:
            from panelnav.baselines.ray_backend import ray_session

            started = time.perf_counter()
            num_cpus = None if args.address else args.workers
            with ray_session(args.address, num_cpus=num_cpus):
                ray_init_s = time.perf_counter() - started
                rates[backend] = timed(backend="ray", batch_size=args.batch_size)
    identical = len(set(tables.values())) <= 1
    return {
        "episodes": n_episodes,
        "ray_init_s": ray_init_s,
        "rates": rates,
        "identical": identical,
    }


def main(argv: list[str] | None = None) -> None:
    """Print episodes per second of every backend and its ratio to serial."""
    args = _parse_args(argv)
    print(
        f"suite {args.suite} x {args.seeds} seeds x {len(args.policies)} policies "
        f"({', '.join(args.policies)}), {args.workers} workers / Ray CPUs, "
        f"best of {args.repeats}"
    )
    report = run(args)
    serial = report["rates"].get("serial")
    print(f"{report['episodes']} episodes per backend\n")
    print("| backend | episodes/s | vs serial |\n|---|---|---|")
    for backend in BACKEND_ORDER:
        if backend not in report["rates"]:
            continue
        rate = report["rates"][backend]
        ratio = f"{rate / serial:.2f}x" if serial else "–"
        print(f"| {backend} | {rate:.2f} | {ratio} |")
    if "ray" in report["rates"]:
        where = args.address or "a local instance"
        print(f"\nstarting/connecting to Ray ({where}): {report['ray_init_s']:.1f} s (not timed)")
    print(f"tables identical across backends: {'yes' if report['identical'] else 'NO'}")


if __name__ == "__main__":
    main()

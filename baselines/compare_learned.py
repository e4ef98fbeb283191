"""Score the learned baselines against the classical planners on held-out ``random_clutter``
layouts, with the benchmark harness, and write the results file.

Run (after training the variants, see ``baselines/results/random_clutter_4.md``)::

    python -m panelnav.baselines.compare_learned --runs runs --out baselines/results

``--classical`` / ``--learned`` choose what is scored in this call and ``--group`` names its
rows file, so the slow planners and each model can be scored as soon as they are ready; the
tables are rebuilt from every rows file in ``--out``.

Layouts are ``random_clutter(n_robots=4, n_obstacles=6, n_moving=1, seed=s)`` for the held-out
seeds ``s`` of :data:`HELD_OUT_SEEDS`; training drew its layout seeds from the env's generator
(31-bit integers), so a collision with these is possible in principle but has probability
below 1e-4 for the episode counts used. Every episode is scored by
:mod:`panelnav.baselines.metrics` through :func:`panelnav.baselines.evaluate.evaluate`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from panelnav.baselines.evaluate import evaluate, summary_table, write_csv
from panelnav.baselines.metrics import aggregate
from panelnav.baselines.suites import ScenarioEntry, Suite
from panelnav.baselines.train import load_policy

CLUTTER_PARAMS = {"n_robots": 4, "n_obstacles": 6, "n_moving": 1}
"""The task: 4 robots, 6 static obstacles, 1 moving obstacle, a new layout per seed."""

HELD_OUT_SEEDS = tuple(range(100_000, 100_020))
"""Layout and episode seeds of the comparison (never used in training)."""

VARIANT_RUNS = {
    "ppo": ("clutter4_ppo", "model.zip"),
    "bc": ("clutter4_bc_ppo", "bc_model.zip"),
    "bc_ppo": ("clutter4_bc_ppo", "model.zip"),
    "bc_current_panel": ("clutter4_bc_fixed_panel", "model.zip"),
    "residual": ("clutter4_residual", "model.zip"),
}
"""Table label -> (run directory under ``--runs``, model file)."""

COLUMNS = (
    "success",
    "success_rate",
    "clean_success",
    "contacts_total",
    "contacts_robot",
    "contacts_static",
    "contacts_moving",
    "contacts_wall",
    "timeouts",
    "makespan_s",
    "spl",
    "planning_time_mean_s",
)
"""Metrics of the results table."""


class LearnedPolicy:
    """Picklable factory of a trained model's policy (for the harness's worker processes)."""

    def __init__(self, path: str | Path, label: str) -> None:
        self.path = str(path)
        self.__name__ = label

    def __call__(self) -> Any:
        return load_policy(self.path, name=self.__name__)


def held_out_suite(seeds: tuple[int, ...] = HELD_OUT_SEEDS) -> Suite:
    """The comparison suite: one random_clutter entry, a new layout per seed."""
    return Suite(
        name="random_clutter_4_held_out",
        version=1,
        entries=(
            ScenarioEntry(
                "random_clutter",
                params=CLUTTER_PARAMS,
                label="random_clutter_4",
                seed_param="seed",
            ),
        ),
        seeds=seeds,
        description="4 robots, 6 static + 1 moving obstacle, held-out layouts",
    )


def _train_summary(run_dir: Path) -> dict[str, Any]:
    log_path = run_dir / "train_log.json"
    if not log_path.is_file():
        return {}
    log = json.loads(log_path.read_text())
    summary = {"wall_time_s": round(log["wall_time_s"], 1), "args": log["args"]}
    for part in ("demonstrations", "ppo"):
        if part in log:
            summary[part] = log[part]
    return summary


def main(argv: list[str] | None = None) -> None:
    """Evaluate the chosen policies, keep their episode rows in ``rows_<group>.json``, then
    write ``random_clutter_4.{csv,json}`` and ``random_clutter_4_table.md`` from every rows
    file present (so the classical and the learned policies can be scored separately)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="runs", help="directory holding the training runs")
    parser.add_argument("--out", default="baselines/results", help="results directory")
    parser.add_argument("--episodes", type=int, default=len(HELD_OUT_SEEDS))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--classical", default="panel,orca,apf", help="comma-separated registry policies"
    )
    parser.add_argument(
        "--learned",
        default="ppo,bc,bc_ppo,residual",
        help=f"comma-separated variants among {', '.join(VARIANT_RUNS)}",
    )
    parser.add_argument("--group", default="all", help="name of this run's rows file")
    ns = parser.parse_args(argv)
    runs, out = Path(ns.runs), Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    specs: list[Any] = [p for p in ns.classical.split(",") if p]
    trained = {}
    for label in (v for v in ns.learned.split(",") if v):
        run, file = VARIANT_RUNS[label]
        path = runs / run / file
        if not path.is_file():
            raise SystemExit(f"{path}: no such model (train {label} first)")
        specs.append(LearnedPolicy(path, label))
        trained[label] = {"model": str(path), **_train_summary(runs / run)}
    suite = held_out_suite(HELD_OUT_SEEDS[: ns.episodes])
    if specs:
        result = evaluate(specs, suite, workers=ns.workers, progress=True)
        (out / f"rows_{ns.group}.json").write_text(
            json.dumps(
                {
                    "rows": result.table(include_timing=True),
                    "training": trained,
                    "wall_time_s": result.wall_time_s,
                },
                default=str,
            )
        )
    rows: list[dict[str, Any]] = []
    training: dict[str, Any] = {}
    evaluation_s = 0.0
    for rows_file in sorted(out.glob("rows_*.json")):
        data = json.loads(rows_file.read_text())
        rows += data["rows"]
        training |= data["training"]
        evaluation_s += data["wall_time_s"]
    order = {name: k for k, name in enumerate(["panel", "orca", "apf", *VARIANT_RUNS])}
    rows.sort(key=lambda r: (order.get(r["policy"], len(order)), r["seed"]))
    write_csv(rows, out / "random_clutter_4.csv")
    overall = [
        {**key, **{m: vars(est) for m, est in estimates.items()}}
        for key, estimates in aggregate(rows, by=("policy",), metrics=COLUMNS)
    ]
    (out / "random_clutter_4.json").write_text(
        json.dumps(
            {
                "suite": suite.describe(),
                "seeds": sorted({r["seed"] for r in rows}),
                "summary": overall,
                "training": training,
                "evaluation_wall_time_s": evaluation_s,
            },
            indent=2,
            default=str,
        )
    )
    table = summary_table(rows, by=("policy",), metrics=COLUMNS)
    (out / "random_clutter_4_table.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()

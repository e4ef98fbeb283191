"""The ``panelnav sweep`` subcommand: train every scenario x variant x seed, in this process or
on Ray, into ``OUT/<scenario>/<variant>/seed_<k>/``; a rerun skips the finished runs.

    panelnav sweep --variants ppo,bc --scenarios open_single --seeds 0,1,2 --out sweeps/open
    panelnav sweep ... --backend ray --address auto        # on a Ray cluster
    panelnav sweep ... --dry-run                            # list the runs and what is done
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import sys
import textwrap
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_FAILURE = 0, 1


def _names(text: str) -> list[str]:
    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected at least one name")
    return names


def _seeds(text: str) -> list[int]:
    seeds = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        try:
            if "-" in part:  # a range, e.g. 0-4
                low, high = (int(v) for v in part.split("-", 1))
                seeds.extend(range(low, high + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected seeds like 0,1,2 or 0-4, got {text!r}"
            ) from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"expected seeds >= 0, got {text!r}")
    return seeds


def _override(text: str) -> tuple[str, Any]:
    name, sep, raw = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {text!r}")
    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        value = raw
    return name.strip().replace("-", "_"), value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def add_sweep_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``sweep`` subcommand to ``subparsers``; the handler is stored as ``func``."""
    p = subparsers.add_parser(
        "sweep",
        help="training sweeps (seeds x variants x scenarios), locally or on Ray; resumable",
        description=textwrap.fill(
            "Train every scenario x variant x seed into OUT/<scenario>/<variant>/seed_<k>/ "
            "(model.zip, <variant>_<scenario>_seed<k>.zip, logs, and done.json when finished). "
            "Runs whose done.json exists are skipped, so a stopped sweep is resumed by running "
            "the same command again. Scenarios are training presets (their recipe is the "
            "starting point), built-in scenario names or scenario files.",
            width=88,
        ),
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--variants", type=_names, default=["ppo"], help="comma-separated (default: ppo)"
    )
    p.add_argument(
        "--scenarios",
        type=_names,
        default=["open_single"],
        help="comma-separated presets, built-in scenarios or files (default: open_single)",
    )
    p.add_argument("--seeds", type=_seeds, default=[0], help="e.g. 0,1,2 or 0-4 (default: 0)")
    p.add_argument("--out", type=Path, required=True, help="the sweep's output directory")
    p.add_argument(
        "--timesteps",
        type=_non_negative_int,
        default=None,
        metavar="N",
        help="PPO budget of every run, robot-steps (default: the preset's)",
    )
    p.add_argument(
        "--arg",
        dest="overrides",
        type=_override,
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a training option for every run, e.g. --arg n_steps=64 (repeatable; see "
        "'panelnav train --help' for the fields)",
    )
    p.add_argument("--backend", choices=("serial", "ray"), default="serial")
    p.add_argument(
        "--address",
        default=None,
        metavar="auto|HOST:PORT",
        help="ray: connect to this cluster (default: start a local Ray instance)",
    )
    p.add_argument(
        "--cpus-per-run",
        type=float,
        default=1.0,
        metavar="N",
        help="ray: CPUs reserved for each run (default: 1)",
    )
    p.add_argument(
        "--max-retries",
        type=_non_negative_int,
        default=2,
        metavar="N",
        help="ray: restarts of a run whose worker died (default: 2)",
    )
    p.add_argument("--dry-run", action="store_true", help="list the runs and which are done")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.set_defaults(func=run_sweep_command)
    return p


def run_sweep_command(args: argparse.Namespace) -> int:
    """Handler of ``panelnav sweep``; returns the exit status."""
    from panelnav.baselines.sweeps import Sweep, is_done, results_table, run_sweep

    if args.backend != "ray" and args.address is not None:
        raise ValueError("--address needs --backend ray")
    if args.backend == "ray" and importlib.util.find_spec("ray") is None:
        raise ValueError("--backend ray needs Ray: pip install 'panelnav[ray]'")
    if args.cpus_per_run <= 0:
        raise ValueError(f"--cpus-per-run: expected a number > 0, got {args.cpus_per_run}")
    sweep = Sweep(
        out_dir=str(args.out),
        variants=tuple(args.variants),
        scenarios=tuple(args.scenarios),
        seeds=tuple(args.seeds),
        total_timesteps=args.timesteps,
        overrides=dict(args.overrides),
    )
    runs = sweep.runs()
    if args.dry_run:
        for run in runs:
            state = "done" if is_done(run.directory(sweep.out_dir)) else "to do"
            print(f"{run.key:<40} {state}")
        return EXIT_OK
    done = sum(is_done(run.directory(sweep.out_dir)) for run in runs)
    where = f"Ray at {args.address}" if args.address else "local Ray"
    print(
        f"sweep {args.out}: {len(runs)} runs ({done} already done), "
        f"{where if args.backend == 'ray' else 'serial'}",
        file=sys.stderr,
    )
    results = run_sweep(
        sweep,
        backend=args.backend,
        address=args.address,
        progress=args.progress,
        cpus_per_run=args.cpus_per_run,
        max_retries=args.max_retries,
    )
    print(results_table(results))
    finished = [r for r in results if r.status != "failed"]
    if finished:
        specs = ",".join(str(r.model_path) for r in finished)
        print(f"\nbenchmark them with:\n  panelnav bench --policies {specs}")
    failed = [r for r in results if r.status == "failed"]
    if failed:
        print(f"\n{len(failed)} run(s) failed; run the same command again to retry them")
        return EXIT_FAILURE
    return EXIT_OK

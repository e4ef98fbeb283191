"""The ``panelnav`` command: run one episode, benchmark policies, list and check scenarios.

    panelnav run paper_example_1                    # animation, trajectory plot, metrics
    panelnav bench --suite standard --policies panel,orca,apf,straight --workers 4
    panelnav bench --suite standard --backend ray --address auto   # on a Ray cluster
    panelnav scenarios                              # list; ``show NAME``; ``validate FILE``
    panelnav suites | panelnav policies             # what can be benchmarked

Exit codes: 0 success; 1 the command failed (a bad scenario file, a policy that cannot be
built, an error while running); 2 bad command-line arguments.

Each subcommand is one ``add_<name>_parser(subparsers)`` function that adds its parser and
sets ``func`` (called with the parsed namespace, returns the exit code); :data:`SUBCOMMANDS`
lists them. Subcommands living in other modules (``panelnav train``, ``panelnav sweep``) are
registered in :data:`PLUGIN_SUBCOMMANDS` and imported only when run.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


class CommandError(Exception):
    """A command failed for a reason the user can fix; printed without a traceback."""


def _parse_value(text: str) -> Any:
    """``3`` -> 3, ``0.5`` -> 0.5, ``true`` -> True, anything else stays a string."""
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def _key_value(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected key=value, got {text!r}")
    return key.strip(), _parse_value(value)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"seeds must be >= 0, got {value}")
    return value


def _seed_list(text: str) -> list[int]:
    return [_seed(part) for part in text.split(",") if part.strip()]


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def _dynamics_list(text: str) -> list[str]:
    from panelnav.envs.dynamics import DYNAMICS

    names = [part.strip() for part in text.split(",") if part.strip()]
    for name in names:
        if name not in DYNAMICS:
            raise argparse.ArgumentTypeError(
                f"unknown dynamics {name!r} (choose from {', '.join(sorted(DYNAMICS))})"
            )
    if not names:
        raise argparse.ArgumentTypeError("expected at least one dynamics model")
    return names


def _dynamics_choices() -> list[str]:
    from panelnav.envs.dynamics import DYNAMICS

    return sorted(DYNAMICS)


def _env_options(args: argparse.Namespace) -> dict[str, Any]:
    options: dict[str, Any] = {}
    if getattr(args, "time_limit", None) is not None:
        options["time_limit"] = args.time_limit
    if getattr(args, "collision", None):
        options["collision"] = args.collision
    return options


# -- run --------------------------------------------------------------------------------------


def add_run_parser(subparsers: Any) -> None:
    """``panelnav run SCENARIO``: one episode with animation, trajectory plot and metrics."""
    p = subparsers.add_parser(
        "run",
        help="run one episode and write its animation, trajectory plot and metrics",
        description="Run one episode of a policy on a scenario. Writes the animation "
        "(episode.gif), a trajectory plot (trajectory.png) and snapshot panels "
        "(snapshots.png), the metrics (metrics.json, metrics.md) and the trajectory "
        "(trajectory.npz) into --out, and prints a short summary.",
    )
    p.add_argument(
        "scenario", help="built-in scenario name (see 'panelnav scenarios') or a .toml file"
    )
    p.add_argument(
        "--policy", default="panel", help="policy name or model PATH.zip (default: panel)"
    )
    p.add_argument("--dynamics", default="holonomic", choices=_dynamics_choices())
    p.add_argument("--seed", type=_seed, default=0, help="episode seed (default: 0)")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output directory (default: runs/<scenario>_<policy>_<dynamics>_seed<N>)",
    )
    p.add_argument(
        "--param",
        type=_key_value,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="built-in scenario parameter, e.g. --param n=16 (repeatable)",
    )
    p.add_argument("--no-gif", dest="animation", action="store_false", help="skip the animation")
    p.add_argument(
        "--video-format",
        choices=("gif", "mp4"),
        default="gif",
        help="animation format (mp4 needs imageio-ffmpeg)",
    )
    p.add_argument(
        "--time-limit",
        type=_positive_float,
        default=None,
        help="override the scenario's time limit, seconds",
    )
    p.add_argument(
        "--collision",
        choices=("continue", "terminate"),
        default=None,
        help="what a contact does to a robot (default: continue)",
    )
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    """Run one episode and write its files."""
    from panelnav.baselines.evaluate import (
        episode_markdown,
        episode_summary,
        frame_stride_for,
        run_episode,
        write_animation,
        write_json,
        write_trajectories,
    )
    from panelnav.baselines.policies import make_policy
    from panelnav.envs import nav_v0
    from panelnav.envs.scenario_library import load_scenario

    params = dict(args.param)
    scenario = load_scenario(args.scenario, **params)
    policy = make_policy(args.policy)
    options = _env_options(args)
    if args.animation:
        options["render_mode"] = "rgb_array"
    env = nav_v0.parallel_env(scenario=scenario, dynamics=args.dynamics, **options)
    label = Path(args.scenario).stem if args.scenario.endswith(".toml") else args.scenario
    out = args.out or Path("runs") / f"{label}_{_safe(policy.name)}_{args.dynamics}_seed{args.seed}"
    out.mkdir(parents=True, exist_ok=True)
    stride = frame_stride_for(env.unwrapped.time_limit_s, scenario.control_dt)
    try:
        record = run_episode(
            env, policy, args.seed, record_frames=args.animation, frame_stride=stride
        )
    finally:
        env.close()
    record.scenario = label
    written = []
    written.append(write_json(record.to_json(), out / "metrics.json"))
    (out / "metrics.md").write_text(episode_markdown(record))
    written.append(out / "metrics.md")
    written.append(write_trajectories([record], out / "trajectory.npz"))
    from panelnav.baselines.plots import plot_snapshots, plot_trajectory

    written.append(plot_trajectory(record, out / "trajectory.png"))
    written.append(plot_snapshots(record, out / "snapshots.png"))
    if args.animation and record.frames:
        written.append(
            write_animation(record.frames, out / "episode", record.frame_dt_s, args.video_format)
        )
    print(episode_summary(record))
    print(f"wrote {', '.join(str(p) for p in written)}")
    return EXIT_OK


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


# -- bench ------------------------------------------------------------------------------------


def add_bench_parser(subparsers: Any) -> None:
    """``panelnav bench``: policies x suite x seeds x dynamics -> tables and plots."""
    p = subparsers.add_parser(
        "bench",
        help="benchmark policies on a suite of scenarios and seeds",
        description="Score policies on a benchmark suite. Writes episodes.csv, episodes.json, "
        "trajectories.npz, summary.md (means with 95%% confidence intervals) and plots/ into "
        "--out, and prints the summary table.",
    )
    p.add_argument(
        "--suite",
        default="standard",
        help="built-in suite (see 'panelnav suites') or a suite .toml file (default: standard)",
    )
    p.add_argument(
        "--policies",
        default="panel,orca,apf,straight",
        help="comma-separated policy names or model PATH.zip files "
        "(default: panel,orca,apf,straight)",
    )
    p.add_argument(
        "--dynamics",
        type=_dynamics_list,
        default=["holonomic"],
        help="comma-separated: holonomic, unicycle (default: holonomic)",
    )
    p.add_argument("--workers", type=_positive_int, default=1, help="worker processes (default: 1)")
    p.add_argument(
        "--backend",
        choices=("serial", "process", "ray"),
        default=None,
        help="where episodes run: this process, --workers processes, or Ray tasks "
        "(default: serial for one worker, process for more)",
    )
    p.add_argument(
        "--address",
        default=None,
        metavar="auto|HOST:PORT",
        help="ray: connect to this cluster (default: start a local Ray instance)",
    )
    p.add_argument(
        "--batch-size",
        type=_positive_int,
        default=None,
        metavar="N",
        help="ray: episodes per Ray task (default: about four batches per cluster CPU)",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default: bench/<suite>)"
    )
    p.add_argument(
        "--episodes-per-scenario",
        type=_positive_int,
        default=None,
        metavar="K",
        help="run only the first K seeds of every scenario",
    )
    p.add_argument(
        "--seeds",
        type=_seed_list,
        default=None,
        help="replace the suite's seeds, e.g. 0,1,2 (the suite is then reported as NAME+seeds)",
    )
    p.add_argument(
        "--animations",
        action="store_true",
        help="also write an animation of the first seed of every policy, scenario and dynamics",
    )
    p.add_argument("--video-format", choices=("gif", "mp4"), default="gif")
    p.add_argument("--no-plots", dest="plots", action="store_false", help="skip all figures")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument(
        "--time-limit",
        type=_positive_float,
        default=None,
        help="override every scenario's time limit, seconds",
    )
    p.add_argument("--collision", choices=("continue", "terminate"), default=None)
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    """Run a benchmark and write its report."""
    from panelnav.baselines.evaluate import evaluate, summary_table, write_report
    from panelnav.baselines.policies import validate_policy_spec
    from panelnav.baselines.suites import get_suite

    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    if not policies:
        raise CommandError("--policies: give at least one policy")
    for spec in policies:
        validate_policy_spec(spec)
    suite = get_suite(args.suite)
    if args.seeds is not None:
        if not args.seeds:
            raise CommandError("--seeds: give at least one seed")
        suite = suite.with_seeds(args.seeds)
    if args.episodes_per_scenario is not None:
        suite = suite.first_seeds(args.episodes_per_scenario)
    out = args.out or Path("bench") / _safe(suite.name)
    if args.backend != "ray" and (args.address is not None or args.batch_size is not None):
        raise CommandError("--address and --batch-size need --backend ray")
    if args.backend == "ray" and args.workers != 1:
        raise CommandError("--workers: the ray backend uses the cluster's CPUs; drop --workers")
    if args.backend == "ray" and importlib.util.find_spec("ray") is None:
        raise CommandError("--backend ray needs Ray: pip install 'panelnav[ray]'")
    if args.backend == "ray":
        where = f"Ray at {args.address}" if args.address else "a local Ray instance"
    else:
        where = f"{args.workers} worker(s)"
    print(
        f"suite {suite.id}: {suite.n_episodes} episodes x {len(policies)} policies x "
        f"{len(args.dynamics)} dynamics, {where}",
        file=sys.stderr,
    )
    result = evaluate(
        policies,
        suite,
        dynamics=args.dynamics,
        workers=args.workers,
        progress=args.progress,
        env_options=_env_options(args),
        backend=args.backend,
        address=args.address,
        batch_size=args.batch_size,
    )
    write_report(
        result,
        out,
        plots=args.plots,
        animations=args.animations,
        video_format=args.video_format,
        workers=args.workers,
        progress=args.progress,
    )
    print(summary_table(result.rows(), by=("policy", "dynamics")))
    print(
        f"\nwrote {out}/summary.md, episodes.csv, episodes.json"
        + (", plots/" if args.plots else "")
    )
    return EXIT_OK


# -- scenarios, suites, policies --------------------------------------------------------------


def add_scenarios_parser(subparsers: Any) -> None:
    """``panelnav scenarios [list | show NAME | validate FILE]``."""
    p = subparsers.add_parser(
        "scenarios",
        help="list, show or validate scenarios",
        description="Without an action: list the built-in scenarios.",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    actions.add_parser("list", help="list the built-in scenarios with their descriptions")
    show = actions.add_parser(
        "show", help="print a scenario as TOML (a scenario file to start from)"
    )
    show.add_argument("name", help="built-in scenario name or .toml file")
    show.add_argument(
        "--param",
        type=_key_value,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="built-in parameter (repeatable)",
    )
    validate = actions.add_parser(
        "validate", help="check a scenario file: prints OK or the error naming the field"
    )
    validate.add_argument("file", type=Path, help="scenario .toml file")
    p.set_defaults(func=cmd_scenarios)


def cmd_scenarios(args: argparse.Namespace) -> int:
    """List, show or validate scenarios."""
    import inspect

    from panelnav.envs.scenario import ScenarioError
    from panelnav.envs.scenario_io import dumps_scenario, read_scenario_file
    from panelnav.envs.scenario_library import BUILTINS, list_scenarios, load_scenario

    action = args.action or "list"
    if action == "list":
        width = max(len(n) for n in list_scenarios())
        for name in list_scenarios():
            function = BUILTINS[name]
            doc = (function.__doc__ or "").strip().splitlines()[0] if function.__doc__ else ""
            signature = inspect.signature(function)
            params = ", ".join(
                f"{k}={v.default!r}"
                for k, v in signature.parameters.items()
                if v.default is not inspect.Parameter.empty
            )
            print(f"{name:<{width}}  {doc}")
            if params:
                print(f"{'':<{width}}    parameters: {params}")
        return EXIT_OK
    if action == "show":
        scenario = load_scenario(args.name, **dict(args.param))
        sys.stdout.write(dumps_scenario(scenario))
        return EXIT_OK
    try:
        scenario = read_scenario_file(args.file)
    except ScenarioError as error:
        print(f"{args.file}: invalid: {error}", file=sys.stderr)
        return EXIT_FAILURE
    print(
        f"{args.file}: OK ({scenario.name}: {scenario.n_robots} robots, "
        f"{len(scenario.static_obstacles)} static and {len(scenario.moving_obstacles)} moving "
        f"obstacles)"
    )
    return EXIT_OK


def add_suites_parser(subparsers: Any) -> None:
    """``panelnav suites [--check FILE]``."""
    p = subparsers.add_parser(
        "suites",
        help="list the benchmark suites (or check a suite file)",
        description="List the built-in suites with their versions, scenarios and seeds.",
    )
    p.add_argument(
        "--check",
        type=Path,
        default=None,
        metavar="FILE",
        help="validate a suite .toml file instead",
    )
    p.set_defaults(func=cmd_suites)


def cmd_suites(args: argparse.Namespace) -> int:
    """List suites or validate a suite file."""
    from panelnav.baselines.suites import SUITES, read_suite_file

    if args.check is not None:
        suite = read_suite_file(args.check)
        print(
            f"{args.check}: OK ({suite.id}: {len(suite.entries)} scenarios, "
            f"{suite.n_episodes} episodes)"
        )
        return EXIT_OK
    for suite in SUITES.values():
        print(f"{suite.id:<12} {suite.n_episodes:>3} episodes  {suite.description}")
        for entry in suite.entries:
            params = ", ".join(f"{k}={v!r}" for k, v in entry.params)
            seeds = ",".join(map(str, suite.seeds_of(entry)))
            extra = f" ({params})" if params else ""
            layout = "; layout seed = episode seed" if entry.seed_param else ""
            print(f"    {entry.label:<16} {entry.scenario}{extra}; seeds {seeds}{layout}")
    return EXIT_OK


def add_policies_parser(subparsers: Any) -> None:
    """``panelnav policies``."""
    p = subparsers.add_parser(
        "policies",
        help="list the policies and whether each can run here",
        description="List the registered policies. Any stable-baselines3 model file can be "
        "given as PATH.zip or ALGO:PATH (ALGO one of ppo, sac, td3, a2c, ddpg).",
    )
    p.set_defaults(func=cmd_policies)


def cmd_policies(args: argparse.Namespace) -> int:
    """List the policy registry."""
    from panelnav.baselines.policies import POLICIES, policy_available

    for name, entry in POLICIES.items():
        ok, why = policy_available(name)
        status = "" if ok else f"  [unavailable: {why}]"
        print(f"{name:<12} {entry.description}{status}")
    print(
        f"{'PATH.zip':<12} a stable-baselines3 model (PPO/SAC/... read from the file, or ALGO:PATH)"
    )
    return EXIT_OK


# -- the command ------------------------------------------------------------------------------

SUBCOMMANDS: list[Callable[[Any], None]] = [
    add_run_parser,
    add_bench_parser,
    add_scenarios_parser,
    add_suites_parser,
    add_policies_parser,
]
"""Parser builders of the built-in subcommands, in ``--help`` order."""


@dataclass(frozen=True)
class PluginCommand:
    """A subcommand that lives in another module, imported only when it is the one run (so
    ``panelnav run`` never pays for importing torch)."""

    name: str
    """The subcommand, e.g. ``train``."""
    module: str
    """Module holding the parser builder."""
    function: str
    """``add_<name>_parser(subparsers)``: adds the parser and sets ``func``."""
    help: str
    """One line for ``panelnav --help``."""


PLUGIN_SUBCOMMANDS: list[PluginCommand] = [
    PluginCommand(
        "train",
        "panelnav.baselines.train_cli",
        "add_train_parser",
        "train a learned baseline with stable-baselines3 (see 'panelnav train --help')",
    ),
    PluginCommand(
        "sweep",
        "panelnav.baselines.sweep_cli",
        "add_sweep_parser",
        "training sweeps (seeds x variants x scenarios), locally or on Ray; resumable",
    ),
]
"""Subcommands contributed by other modules; one whose module is missing is not offered."""


def _add_plugins(subparsers: Any, command: str | None) -> None:
    for plugin in PLUGIN_SUBCOMMANDS:
        try:
            if importlib.util.find_spec(plugin.module) is None:
                continue
        except ModuleNotFoundError:
            continue
        if command != plugin.name:
            # Listed in --help without importing the module; never run (see build_parser).
            subparsers.add_parser(plugin.name, help=plugin.help, add_help=False)
            continue
        try:
            add = getattr(importlib.import_module(plugin.module), plugin.function)
        except (ImportError, AttributeError) as error:
            _add_broken(subparsers, plugin, error)
            continue
        add(subparsers)


def _add_broken(subparsers: Any, plugin: PluginCommand, error: Exception) -> None:
    """A subcommand whose module fails to import: it reports the import error when used."""

    def fail(args: argparse.Namespace) -> int:
        raise CommandError(
            f"'{plugin.name}' is unavailable: importing {plugin.module} failed: {error}"
        )

    p = subparsers.add_parser(plugin.name, help=f"(unavailable: {error})")
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    p.set_defaults(func=fail)


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (its first argument that is not an option)."""
    for token in argv:
        if not token.startswith("-"):
            return token
    return None


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``panelnav`` argument parser with every subcommand (a plugin's full parser only when
    ``argv`` runs it)."""
    parser = argparse.ArgumentParser(
        prog="panelnav",
        description="Multi-robot navigation: run the panel method and baselines, benchmark "
        "policies, inspect scenarios.",
    )
    parser.add_argument(
        "--traceback", action="store_true", help="show the full traceback when a command fails"
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(subparsers)
    _add_plugins(subparsers, _command_of(argv or []))
    return parser


PLANNING_COMMANDS = ("run", "bench")
"""Subcommands that run planners episode after episode: they keep freed heap memory for reuse
(:func:`panelnav.planners.memory.retain_freed_memory`)."""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``panelnav`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    if args.command in PLANNING_COMMANDS:
        # Planning cycles allocate megabyte temporaries; keep freed memory for reuse.
        from panelnav.planners.memory import retain_freed_memory

        retain_freed_memory()
    from panelnav.baselines.policies import PolicyError
    from panelnav.baselines.suites import SuiteError
    from panelnav.envs.scenario import ScenarioError

    try:
        return int(args.func(args) or EXIT_OK)
    except (CommandError, PolicyError, SuiteError, ScenarioError, ValueError, OSError) as error:
        if args.traceback:
            raise
        print(f"panelnav {args.command}: error: {error}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

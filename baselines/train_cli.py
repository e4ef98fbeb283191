"""The ``panelnav train`` subcommand: every :class:`~panelnav.baselines.train.Args` field is an
option (``--total-timesteps 200000``), and ``--preset NAME`` starts from a named recipe.

Wire into a top-level parser with::

    from panelnav.baselines.train_cli import add_train_parser
    add_train_parser(subparsers)        # sets the handler as ``func`` on the namespace
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import sys
import typing
from typing import Any

from panelnav.baselines.train import PRESETS, VARIANTS, Args, field_docs

EXAMPLES = """examples:
  panelnav train --preset open_single --variant ppo --out-dir runs/open_ppo
  panelnav train --preset random_clutter_4 --variant residual --out-dir runs/clutter_residual
  panelnav train --variant bc --scenario random_clutter --scenario-param n_robots=4 \\
      --randomize-scenario --demo-episodes 16 --out-dir runs/clutter_bc
"""


def _parse_bool(text: str) -> bool:
    value = text.strip().lower()
    if value in ("1", "true", "yes", "on"):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _parse_param(text: str) -> tuple[str, Any]:
    name, sep, raw = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        value = raw
    return name.strip(), value


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one option per :class:`Args` field (defaults unset, so presets can fill them)."""
    docs = field_docs(Args)
    hints = typing.get_type_hints(Args)
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help="start from a named recipe; explicit options override it",
    )
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        help_text = docs.get(f.name, "")
        default = f.default if f.default is not dataclasses.MISSING else None
        if f.name in ("scenario_params", "reward_weights"):
            singular = {"scenario_params": "--scenario-param", "reward_weights": "--reward-weight"}
            parser.add_argument(
                singular[f.name],
                dest=f.name,
                type=_parse_param,
                action="append",
                default=None,
                metavar="NAME=VALUE",
                help=f"{help_text} Repeatable.",
            )
            continue
        hint = hints[f.name]
        kwargs: dict[str, Any] = {"dest": f.name, "default": None}
        if hint is bool:
            kwargs |= {"type": _parse_bool, "nargs": "?", "const": True, "metavar": "BOOL"}
        elif f.name == "net_arch":
            kwargs |= {"type": int, "nargs": "+", "metavar": "WIDTH"}
        elif f.name == "variant":
            kwargs |= {"choices": VARIANTS}
        elif f.name == "target_kl":
            kwargs |= {"type": float}
        elif hint in (int, float, str):
            kwargs |= {"type": hint}
        else:
            kwargs |= {"type": str}
        parser.add_argument(flag, help=f"{help_text} (default: {default!r})", **kwargs)


def args_from_namespace(namespace: argparse.Namespace) -> Args:
    """Build :class:`Args`: preset values, then every option given on the command line."""
    values: dict[str, Any] = dict(PRESETS[namespace.preset]) if namespace.preset else {}
    for f in dataclasses.fields(Args):
        given = getattr(namespace, f.name, None)
        if given is None:
            continue
        if f.name in ("scenario_params", "reward_weights"):
            given = dict(given)
        elif f.name == "net_arch":
            given = tuple(given)
        values[f.name] = given
    return Args(**values)


def run_train(namespace: argparse.Namespace) -> int:
    """Handler of ``panelnav train``; returns the exit status."""
    from panelnav.baselines.train import train

    try:
        args = args_from_namespace(namespace)
    except (TypeError, ValueError) as error:
        print(f"panelnav train: error: {error}", file=sys.stderr)
        return 2
    result = train(args)
    log = result.log
    print(f"saved {result.model_path}")
    print(f"wall time {log['wall_time_s']:.0f} s, robot-steps {result.model.num_timesteps}")
    return 0


def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``train`` subcommand to ``subparsers`` (from ``parser.add_subparsers()``);
    the handler is stored as ``func`` (called with the namespace, returns an exit status)."""
    parser = subparsers.add_parser(
        "train",
        help="train a learned baseline (PPO, BC, BC+PPO, residual) with stable-baselines3",
        description=(
            "Train a policy shared by all robots on a nav_v0 scenario; writes model.zip "
            "(load with PPO.load or bench it with --policies PATH.zip), checkpoints and "
            "TensorBoard logs to --out-dir."
        ),
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_train_arguments(parser)
    parser.set_defaults(func=run_train)
    return parser

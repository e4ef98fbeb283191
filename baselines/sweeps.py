"""Training sweeps: every scenario x variant x seed as one training run, in this process or as
Ray tasks, each written to ``OUT/<scenario>/<variant>/seed_<k>/`` and resumable.

A run's directory holds what :func:`~panelnav.baselines.train.train` writes (``model.zip``,
``train_log.json``, ``args.json``, ``tb/``, ``checkpoints/``), a copy of the model named after
the run (``<variant>_<scenario>_seed<k>.zip``, so that ``panelnav bench --policies`` tells the
runs apart), the run's captured output (``train.out``), and last the marker ``done.json``,
written atomically once everything else is on disk. A restarted sweep skips every run whose
marker exists and starts every other run afresh (a directory without a marker is what an
interrupted run left, and is removed first).

Typical use::

    from panelnav.baselines.sweeps import Sweep, run_sweep
    sweep = Sweep("sweeps/open", variants=("ppo", "bc"), scenarios=("open_single",),
                  seeds=(0, 1, 2))
    results = run_sweep(sweep, backend="ray", address="auto")
    specs = policy_specs("sweeps/open")      # model files for evaluate() / panelnav bench

On a cluster, ``OUT`` must be on a file system every node sees (the runs write there, and the
driver reads the markers).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import json
import os
import re
import shutil
import socket
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DONE_MARKER = "done.json"
"""The file that marks a finished run; written last, atomically."""

SWEEP_BACKENDS = ("serial", "ray")
"""Where :func:`run_sweep` trains: one run after another in this process, or as Ray tasks."""

RESERVED_OVERRIDES = ("variant", "seed", "out_dir")
""":class:`~panelnav.baselines.train.Args` fields a sweep sets itself for every run."""


def _label(scenario: str) -> str:
    """A directory-safe name for a scenario: a preset or built-in name, or a file's stem."""
    stem = Path(scenario).stem if scenario.endswith(".toml") else scenario
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", stem)


@dataclass(frozen=True)
class SweepRun:
    """One training run of a sweep."""

    scenario: str
    """A preset of :data:`~panelnav.baselines.train.PRESETS`, a built-in scenario name or a
    scenario file."""
    variant: str
    """A training variant (:data:`~panelnav.baselines.train.VARIANTS`)."""
    seed: int
    """The run's seed (``Args.seed``)."""

    @property
    def key(self) -> str:
        """``<scenario>/<variant>/seed_<k>``: the run's directory relative to the sweep's."""
        return f"{_label(self.scenario)}/{self.variant}/seed_{self.seed}"

    @property
    def policy_name(self) -> str:
        """``<variant>_<scenario>_seed<k>``: the name the model has in benchmark tables."""
        return f"{self.variant}_{_label(self.scenario)}_seed{self.seed}"

    def directory(self, out_dir: str | Path) -> Path:
        """The run's directory under the sweep's output directory."""
        return Path(out_dir) / self.key


@dataclass(frozen=True)
class Sweep:
    """A grid of training runs: every scenario x variant x seed."""

    out_dir: str
    """Where runs are written (``<out_dir>/<scenario>/<variant>/seed_<k>/``)."""
    variants: tuple[str, ...] = ("ppo",)
    """Training variants, e.g. ``("ppo", "bc")``."""
    scenarios: tuple[str, ...] = ("open_single",)
    """Presets (their recipe is the run's starting point), built-in scenarios or files."""
    seeds: tuple[int, ...] = (0,)
    """Seeds; every scenario and variant is trained once per seed."""
    total_timesteps: int | None = None
    """PPO budget of every run, robot-steps (default: the preset's or ``Args``'s)."""
    overrides: tuple[tuple[str, Any], ...] = ()
    """More :class:`~panelnav.baselines.train.Args` values for every run, as ``(field, value)``
    pairs (a dict is accepted); ``variant``, ``seed`` and ``out_dir`` are the sweep's own."""

    def __post_init__(self) -> None:
        from panelnav.baselines.train import PRESETS, VARIANTS, Args
        from panelnav.envs.scenario_library import BUILTINS

        object.__setattr__(self, "out_dir", str(self.out_dir))
        for name in ("variants", "scenarios", "seeds"):
            value = getattr(self, name)
            if isinstance(value, str) or not hasattr(value, "__iter__"):
                raise ValueError(f"{name}: expected a sequence, got {value!r}")
            value = tuple(value)
            if not value:
                raise ValueError(f"{name}: needs at least one entry")
            if len(set(value)) != len(value):
                raise ValueError(f"{name}: repeated entries in {list(value)}")
            object.__setattr__(self, name, value)
        for variant in self.variants:
            if variant not in VARIANTS:
                raise ValueError(f"variants: expected some of {VARIANTS}, got {variant!r}")
        for seed in self.seeds:
            if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                raise ValueError(f"seeds: expected integers >= 0, got {seed!r}")
        for scenario in self.scenarios:
            known = scenario in PRESETS or scenario in BUILTINS or Path(scenario).is_file()
            if not isinstance(scenario, str) or not known:
                raise ValueError(
                    f"scenarios: {scenario!r} is not a preset ({', '.join(sorted(PRESETS))}), "
                    "a built-in scenario or a scenario file"
                )
        labels = [_label(s) for s in self.scenarios]
        if len(set(labels)) != len(labels):
            raise ValueError(f"scenarios: two scenarios share a directory name: {labels}")
        overrides = self.overrides
        if isinstance(overrides, dict):
            overrides = tuple(sorted(overrides.items()))
        overrides = tuple((str(k), v) for k, v in overrides)
        fields = {f.name for f in dataclasses.fields(Args)}
        for name, _ in overrides:
            if name in RESERVED_OVERRIDES:
                raise ValueError(f"overrides: {name!r} is set by the sweep for every run")
            if name not in fields:
                raise ValueError(f"overrides: Args has no field {name!r}")
        object.__setattr__(self, "overrides", overrides)
        tt = self.total_timesteps
        if tt is not None and (isinstance(tt, bool) or not isinstance(tt, int) or tt < 0):
            raise ValueError(f"total_timesteps: expected an integer >= 0, got {tt!r}")
        for run in self.runs():
            self.args_for(run)  # every run's Args is valid before anything is trained

    def runs(self) -> list[SweepRun]:
        """Every run, in order: scenario, then variant, then seed."""
        return [
            SweepRun(scenario, variant, seed)
            for scenario in self.scenarios
            for variant in self.variants
            for seed in self.seeds
        ]

    def args_for(self, run: SweepRun) -> Any:
        """The :class:`~panelnav.baselines.train.Args` of ``run``: the scenario's preset (if
        it is one), the sweep's overrides and budget, then the run's variant, seed and
        directory (absolute, so workers on any node write to the same place)."""
        from panelnav.baselines.train import PRESETS, Args

        values: dict[str, Any] = dict(PRESETS.get(run.scenario, {"scenario": run.scenario}))
        values.update(self.overrides)
        if self.total_timesteps is not None:
            values["total_timesteps"] = self.total_timesteps
        values.setdefault("progress_bar", False)
        values |= {
            "variant": run.variant,
            "seed": run.seed,
            "out_dir": str(run.directory(Path(self.out_dir).absolute())),
        }
        return Args(**values)


@dataclass(frozen=True)
class RunResult:
    """What happened to one run of a sweep."""

    run: SweepRun
    """The run."""
    status: str
    """``trained``, ``skipped`` (its marker already existed) or ``failed``."""
    directory: str
    """The run's directory."""
    wall_time_s: float = 0.0
    """Training wall time, seconds (0 if skipped)."""
    error: str = ""
    """The error of a failed run."""

    @property
    def model_path(self) -> Path:
        """The run's model, named after the run (a policy spec for the harness)."""
        return Path(self.directory) / f"{self.run.policy_name}.zip"


def is_done(directory: str | Path) -> bool:
    """Whether the run in ``directory`` finished (its marker exists)."""
    return (Path(directory) / DONE_MARKER).is_file()


def _fsync(path: Path) -> None:
    with path.open("rb") as file:
        os.fsync(file.fileno())


def _write_marker(directory: Path, content: dict[str, Any]) -> None:
    """Write ``done.json`` atomically: a temporary file, flushed, then renamed over."""
    temporary = directory / f".{DONE_MARKER}.{os.getpid()}.tmp"
    with temporary.open("w") as file:
        json.dump(content, file, indent=2)
        file.write("\n")
        file.flush()
        os.fsync(file.fileno())
    os.replace(temporary, directory / DONE_MARKER)


def train_run(run: SweepRun, args: Any) -> RunResult:
    """Train one run into ``args.out_dir`` unless its marker exists; the body of one Ray task.

    A directory without a marker (an interrupted or failed earlier attempt) is removed first,
    so the run starts from nothing; the marker is written only after the model, its named copy
    and the logs are on disk."""
    from panelnav.baselines.train import train

    directory = Path(args.out_dir)
    if is_done(directory):
        return RunResult(run, "skipped", str(directory))
    if directory.exists():
        shutil.rmtree(directory)
    directory.mkdir(parents=True)
    started = time.perf_counter()
    try:
        with (
            (directory / "train.out").open("w") as output,
            contextlib.redirect_stdout(output),
            contextlib.redirect_stderr(output),
        ):
            result = train(args)
    except Exception:
        (directory / "error.txt").write_text(traceback.format_exc())
        raise
    named = directory / f"{run.policy_name}.zip"
    shutil.copyfile(result.model_path, named)
    for path in (result.model_path, named, directory / "train_log.json"):
        _fsync(path)
    wall_time_s = time.perf_counter() - started
    _write_marker(
        directory,
        {
            "scenario": run.scenario,
            "variant": run.variant,
            "seed": run.seed,
            "model": result.model_path.name,
            "policy": named.name,
            "robot_steps": int(result.model.num_timesteps),
            "wall_time_s": wall_time_s,
            "finished_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "host": socket.gethostname(),
            "args": dataclasses.asdict(args),
        },
    )
    return RunResult(run, "trained", str(directory), wall_time_s)


def run_sweep(
    sweep: Sweep,
    backend: str = "serial",
    address: str | None = None,
    progress: bool = True,
    cpus_per_run: float = 1.0,
    max_retries: int = 2,
) -> list[RunResult]:
    """Train every run of ``sweep`` that has no marker yet.

    Args:
        sweep: the grid.
        backend: ``serial`` (one run after another, in this process) or ``ray`` (one Ray
            task per run).
        address: ``ray`` only: ``auto``, ``HOST:PORT`` or None for a local instance (an
            already initialised Ray session is used as it is).
        progress: a tqdm bar over runs.
        cpus_per_run: ``ray`` only: CPUs Ray reserves for one run (``Args.torch_threads`` is
            the number torch uses).
        max_retries: ``ray`` only: times a run is started again after its worker died.

    Returns:
        One result per run, in :meth:`Sweep.runs` order. A run that raises is reported as
        ``failed`` and the others go on.
    """
    if backend not in SWEEP_BACKENDS:
        raise ValueError(f"backend: expected one of {', '.join(SWEEP_BACKENDS)}, got {backend!r}")
    if backend != "ray" and address is not None:
        raise ValueError("address: an option of the ray backend")
    from tqdm.auto import tqdm

    runs = sweep.runs()
    results: dict[int, RunResult] = {}
    todo: list[int] = []
    for k, run in enumerate(runs):
        directory = run.directory(Path(sweep.out_dir).absolute())
        if is_done(directory):
            results[k] = RunResult(run, "skipped", str(directory))
        else:
            todo.append(k)
    bar = tqdm(
        total=len(runs), initial=len(results), desc="sweep", unit="run", disable=not progress
    )
    try:
        if backend == "serial":
            for k in todo:
                results[k] = _guarded(runs[k], sweep.args_for(runs[k]))
                bar.update()
        elif todo:
            from panelnav.baselines.ray_backend import ray_session

            with ray_session(address) as ray:
                remote = ray.remote(train_run).options(
                    num_cpus=cpus_per_run, max_retries=max_retries, retry_exceptions=False
                )
                pending = {remote.remote(runs[k], sweep.args_for(runs[k])): k for k in todo}
                while pending:
                    done, _ = ray.wait(list(pending), num_returns=1)
                    for ref in done:
                        k = pending.pop(ref)
                        try:
                            results[k] = ray.get(ref)
                        except Exception as error:
                            results[k] = _failed(runs[k], sweep, error)
                        bar.update()
    finally:
        bar.close()
    return [results[k] for k in range(len(runs))]


def _failed(run: SweepRun, sweep: Sweep, error: BaseException) -> RunResult:
    cause = getattr(error, "cause", None) or error
    directory = run.directory(Path(sweep.out_dir).absolute())
    return RunResult(run, "failed", str(directory), error=f"{type(cause).__name__}: {cause}")


def _guarded(run: SweepRun, args: Any) -> RunResult:
    """:func:`train_run`, with an exception turned into a ``failed`` result."""
    try:
        return train_run(run, args)
    except Exception as error:
        return RunResult(run, "failed", args.out_dir, error=f"{type(error).__name__}: {error}")


def completed_runs(out_dir: str | Path) -> list[dict[str, Any]]:
    """The markers of every finished run under ``out_dir`` (each with its ``directory``),
    sorted by scenario, variant and seed."""
    found = []
    for marker in sorted(Path(out_dir).glob(f"*/*/seed_*/{DONE_MARKER}")):
        content = json.loads(marker.read_text())
        content["directory"] = str(marker.parent)
        found.append(content)
    return sorted(found, key=lambda m: (_label(m["scenario"]), m["variant"], m["seed"]))


def policy_specs(
    out_dir: str | Path, scenario: str | None = None, variant: str | None = None
) -> list[str]:
    """Model files of the finished runs (optionally of one scenario and/or variant), as
    policy specs for :func:`~panelnav.baselines.evaluate.evaluate` or ``panelnav bench``."""
    return [
        str(Path(m["directory"]) / m["policy"])
        for m in completed_runs(out_dir)
        if (scenario is None or m["scenario"] == scenario)
        and (variant is None or m["variant"] == variant)
    ]


def results_table(results: Sequence[RunResult]) -> str:
    """A plain-text table of run results."""
    lines = [f"{'run':<40} {'status':<8} {'time (s)':>9}  model or error"]
    for r in results:
        detail = r.error if r.status == "failed" else str(r.model_path)
        shown = f"{r.wall_time_s:9.1f}" if r.status == "trained" else f"{'–':>9}"
        lines.append(f"{r.run.key:<40} {r.status:<8} {shown}  {detail}")
    return "\n".join(lines)


__all__ = [
    "DONE_MARKER",
    "SWEEP_BACKENDS",
    "RunResult",
    "Sweep",
    "SweepRun",
    "completed_runs",
    "is_done",
    "policy_specs",
    "results_table",
    "run_sweep",
    "train_run",
]

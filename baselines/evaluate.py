"""The benchmark harness: policies x suite x seeds x dynamics -> per-episode records and reports.

Every episode is a pure function of ``(policy spec, scenario entry, seed, dynamics, env
options)``: the env is reset with ``seed``, the policy with ``seed``, and a scenario whose
entry has a ``seed_param`` gets ``seed`` as its layout seed. Nothing comes from global state, so
``workers=N`` (spawned processes) gives exactly the records of ``workers=1``, apart from the
wall-clock timing metrics (:data:`~panelnav.baselines.metrics.TIMING_METRICS`).

Typical use::

    from panelnav.baselines.evaluate import evaluate, write_report
    from panelnav.baselines.suites import SUITES
    result = evaluate(["panel", "orca"], SUITES["standard"], dynamics=["holonomic"], workers=4)
    write_report(result, "bench_out")   # CSV, JSON, Markdown summary, plots

Reports: ``episodes.csv`` and ``episodes.json`` (every episode), ``trajectories.npz``
(positions, headings and actions of every episode), ``summary.md`` (means with 95 %
confidence intervals), ``plots/metrics_<dynamics>.png`` (metric bars per scenario and policy)
and ``plots/trajectories/*.png`` (snapshot figures). Plots use matplotlib's Agg backend;
animations use imageio (GIF; MP4 if ``imageio-ffmpeg`` is installed).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from panelnav.baselines.metrics import (
    CONTACT_KINDS,
    HEADLINE_METRICS,
    METRICS,
    TIMING_METRICS,
    ContactEvent,
    EpisodeLog,
    aggregate,
    definitions_markdown,
    episode_metrics,
    per_robot,
    polygon_clearance,
    robot_gap,
    wall_clearance,
)
from panelnav.baselines.policies import make_policy, policy_label
from panelnav.baselines.suites import ScenarioEntry, Suite
from panelnav.envs.scenario import Scenario
from panelnav.planners.policy import Policy

PolicySpec = str | Callable[[], Policy]
"""A registry name, a model path, or a picklable zero-argument policy factory."""

BACKENDS = ("serial", "process", "ray")
"""Where :func:`evaluate` runs episodes: this process, spawned processes, or Ray tasks."""


@dataclass
class EpisodeRecord:
    """One episode: what was run, its metrics, and its trajectory."""

    policy: str
    """Policy label."""
    scenario: str
    """Scenario label (the suite entry's label, or the scenario's name)."""
    dynamics: str
    """``holonomic`` or ``unicycle``."""
    seed: int
    """Episode seed (env, policy and, with a ``seed_param``, the layout)."""
    metrics: dict[str, float]
    """Every metric of :data:`~panelnav.baselines.metrics.METRICS` (NaN where undefined)."""
    robots: dict[str, list[Any]]
    """Per-robot results (see :func:`~panelnav.baselines.metrics.per_robot`)."""
    log: EpisodeLog
    """The step-by-step log the metrics were computed from (trajectories included)."""
    scenario_spec: Scenario
    """The exact scenario that was run (for plots and replays)."""
    suite: str = ""
    """``name@version`` of the suite the episode belongs to ("" for a single run)."""
    frames: list[np.ndarray] | None = None
    """Rendered (H, W, 3) uint8 frames, if recorded: after reset, then every
    ``frame_dt_s / control_dt`` steps, and after the last step."""
    frame_dt_s: float = 0.0
    """Simulated time between two recorded frames, seconds (the last interval may be shorter)."""
    animation: Path | None = None
    """The animation file written for this episode, if any."""

    @property
    def episode_id(self) -> str:
        """A file-name-safe identifier: ``policy__scenario__dynamics__seedN``."""
        raw = f"{self.policy}__{self.scenario}__{self.dynamics}__seed{self.seed}"
        return re.sub(r"[^A-Za-z0-9_.+-]", "_", raw)

    def row(self) -> dict[str, Any]:
        """The episode as one flat table row (labels then every metric)."""
        return {
            "suite": self.suite,
            "policy": self.policy,
            "scenario": self.scenario,
            "dynamics": self.dynamics,
            "seed": self.seed,
            "n_robots": self.log.n_robots,
            **self.metrics,
        }

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict: the row, per-robot results, contact events (no trajectory)."""
        events = [
            {"step": e.step, "kind": e.kind, "robot": e.robot, "other": e.other}
            for e in self.log.contact_events
        ]
        return _json_ready(
            {**self.row(), "robots": self.robots, "contact_events": events, "id": self.episode_id}
        )


# -- one episode ------------------------------------------------------------------------------


def _clearances(snapshot: Any) -> tuple[float, float, float]:
    """Robot gap, obstacle clearance and wall clearance of one snapshot, metres (NaN if none)."""
    bodies = snapshot.robot_polygons
    gap = robot_gap(bodies, snapshot.positions, snapshot.sizes)
    obstacles = (*snapshot.static_polygons, *snapshot.moving_polygons)
    obstacle = float(polygon_clearance(bodies, obstacles).min()) if obstacles else math.nan
    wall = wall_clearance(bodies, snapshot.arena) if snapshot.walled else math.nan
    return gap, obstacle, wall


def run_episode(
    env: Any,
    policy: Policy,
    seed: int,
    record_frames: bool = False,
    frame_stride: int = 1,
    max_steps: int | None = None,
) -> EpisodeRecord:
    """Run one episode of ``policy`` in ``env`` from ``reset(seed)`` and measure it.

    Args:
        env: a ``nav_v0`` ParallelEnv (with ``render_mode="rgb_array"`` to record frames).
        policy: anything with ``name``, ``reset(seed)`` and ``act(env, observations)``.
        seed: seeds ``env.reset`` and ``policy.reset``.
        record_frames: keep rendered frames (after reset, every ``frame_stride`` steps, and
            after the last step).
        frame_stride: steps between recorded frames (memory: a 640 px frame is ~0.8 MB).
        max_steps: stop after this many steps even if robots are still driving (their outcome
            is then ``timeout``); default: run to the env's own time limit.

    Returns:
        The episode's record; its ``scenario`` label is the scenario's name.
    """
    if record_frames and getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError("record_frames: the env must be made with render_mode='rgb_array'")
    if isinstance(frame_stride, bool) or not isinstance(frame_stride, int) or frame_stride < 1:
        raise ValueError(f"frame_stride: expected an integer >= 1, got {frame_stride!r}")
    base = env.unwrapped
    observations, _ = env.reset(seed=seed)
    policy.reset(seed)
    agents = list(base.possible_agents)
    index = {a: i for i, a in enumerate(agents)}
    n = len(agents)

    snapshot = base.snapshot()
    times = [snapshot.time_s]
    positions = [np.array(snapshot.positions)]
    headings = [np.array(snapshot.headings)]
    gaps, obstacle, wall = ([v] for v in _clearances(snapshot))
    actions_log: list[np.ndarray] = []
    planning: list[float] = []
    events: list[ContactEvent] = []
    outcomes = ["timeout"] * n
    arrival_times = np.full(n, math.nan)
    arrival_steps = np.full(n, -1, dtype=int)
    frames = [env.render()] if record_frames else None

    step = 0
    while env.agents and (max_steps is None or step < max_steps):
        live = list(env.agents)
        start = time.perf_counter()
        actions = policy.act(env, observations)
        planning.append(time.perf_counter() - start)
        applied = np.full((n, 2), math.nan)
        for agent in live:
            applied[index[agent]] = np.clip(np.asarray(actions[agent], dtype=float), -1.0, 1.0)
        observations, _, terminations, _, infos = env.step(actions)
        seen_pairs: set[tuple[int, int]] = set()
        for agent in live:
            i = index[agent]
            info = infos[agent]
            for kind, other in info.get("new_contacts", ()):
                if kind == "robot":
                    pair = (min(i, int(other)), max(i, int(other)))
                    if pair in seen_pairs:
                        continue
                    seen_pairs.add(pair)
                    events.append(ContactEvent(step, kind, pair[0], pair[1]))
                else:
                    events.append(ContactEvent(step, kind, i, int(other)))
            if terminations[agent]:
                if info.get("arrived", False):
                    outcomes[i] = "arrived"
                    arrival_times[i] = float(info["time_s"])
                    arrival_steps[i] = step + 1
                else:
                    outcomes[i] = "removed"
        actions_log.append(applied)
        snapshot = base.snapshot()
        times.append(snapshot.time_s)
        positions.append(np.array(snapshot.positions))
        headings.append(np.array(snapshot.headings))
        for log, value in zip((gaps, obstacle, wall), _clearances(snapshot), strict=True):
            log.append(value)
        step += 1
        if frames is not None and (step % frame_stride == 0 or not env.agents):
            frames.append(env.render())

    log = EpisodeLog(
        control_dt_s=float(snapshot.control_dt_s),
        times_s=np.asarray(times, dtype=float),
        positions=np.stack(positions),
        headings=np.stack(headings),
        goals=np.array(snapshot.goals),
        actions=np.stack(actions_log) if actions_log else np.zeros((0, n, 2)),
        outcomes=tuple(outcomes),
        arrival_times_s=arrival_times,
        arrival_steps=arrival_steps,
        contact_events=tuple(events),
        planning_times_s=np.asarray(planning, dtype=float),
        robot_gap_m=np.asarray(gaps, dtype=float),
        obstacle_clearance_m=np.asarray(obstacle, dtype=float),
        wall_clearance_m=np.asarray(wall, dtype=float),
        time_limit_s=float(base.time_limit_s),
        agent_ids=tuple(agents),
    )
    return EpisodeRecord(
        policy=str(policy.name),
        scenario=base.scenario.name,
        dynamics=str(base.config.dynamics),
        seed=int(seed),
        metrics=episode_metrics(log),
        robots=per_robot(log),
        log=log,
        scenario_spec=base.scenario,
        frames=frames,
        frame_dt_s=frame_stride * float(snapshot.control_dt_s) if record_frames else 0.0,
    )


# -- many episodes ----------------------------------------------------------------------------


@dataclass(frozen=True)
class EpisodeTask:
    """Everything one episode depends on (picklable: sent to worker processes)."""

    policy: PolicySpec
    """The policy spec, built afresh for the episode."""
    entry: ScenarioEntry
    """The scenario entry."""
    seed: int
    """Episode seed."""
    dynamics: str
    """Dynamics model."""
    suite: str = ""
    """``name@version`` of the suite."""
    env_options: tuple[tuple[str, Any], ...] = ()
    """Extra ``nav_v0.parallel_env`` options as ``(name, value)`` pairs."""
    record_frames: bool = False
    """Render and keep frames (at most about :data:`MAX_FRAMES` per episode)."""
    keep_log: bool = True
    """Keep the trajectory log in the record (drop it to save memory in huge runs)."""
    animation_path: str = ""
    """If set, record frames and write the episode's animation here (in the worker, so frames
    never travel between processes); the record then carries no frames."""
    video_format: str = "gif"
    """``gif`` or ``mp4``, for ``animation_path``."""


def run_task(task: EpisodeTask) -> EpisodeRecord:
    """Run one :class:`EpisodeTask` with a freshly built env and policy."""
    from panelnav.envs import nav_v0

    scenario = task.entry.resolve(task.seed)
    options = dict(task.env_options)
    frames = task.record_frames or bool(task.animation_path)
    if frames:
        options.setdefault("render_mode", "rgb_array")
    env = nav_v0.parallel_env(scenario=scenario, dynamics=task.dynamics, **options)
    try:
        policy = make_policy(task.policy)
        record = run_episode(
            env,
            policy,
            task.seed,
            record_frames=frames,
            frame_stride=frame_stride_for(env.unwrapped.time_limit_s, scenario.control_dt),
        )
    finally:
        env.close()
    if task.animation_path:
        record.animation = write_animation(
            record.frames or [], task.animation_path, record.frame_dt_s, task.video_format
        )
        if not task.record_frames:
            record.frames = None
    record.scenario = task.entry.label
    record.suite = task.suite
    record.policy = policy_label(task.policy) if isinstance(task.policy, str) else record.policy
    if not task.keep_log:
        record.log = _drop_trajectory(record.log)
    return record


MAX_FRAMES = 400
"""Animations keep at most about this many frames per episode."""


def frame_stride_for(time_limit_s: float, control_dt_s: float, max_frames: int = MAX_FRAMES) -> int:
    """Steps between recorded frames so that an episode of ``time_limit_s`` seconds gives at
    most ``max_frames`` frames."""
    return max(1, math.ceil(time_limit_s / control_dt_s / max_frames))


def _drop_trajectory(log: EpisodeLog) -> EpisodeLog:
    empty = np.zeros((0,))
    log.positions = log.positions[[0, -1]]
    log.headings = log.headings[[0, -1]]
    log.times_s = log.times_s[[0, -1]]
    log.actions = np.zeros((0, log.positions.shape[1], 2))
    log.robot_gap_m = log.obstacle_clearance_m = log.wall_clearance_m = empty
    return log


@dataclass
class BenchmarkResult:
    """The records of a benchmark run and what produced them."""

    records: list[EpisodeRecord]
    """Every episode, in task order (policy, dynamics, scenario, seed)."""
    suite: Suite
    """The suite that was run."""
    policies: list[str]
    """Policy labels, in the order given."""
    policy_specs: list[PolicySpec]
    """The policy specs, in the order given (to rebuild a policy for a replay)."""
    dynamics: list[str]
    """Dynamics models, in the order given."""
    env_options: dict[str, Any] = field(default_factory=dict)
    """Extra env options used."""
    wall_time_s: float = 0.0
    """Wall-clock duration of the run, seconds."""

    def rows(self) -> list[dict[str, Any]]:
        """One flat row per episode."""
        return [r.row() for r in self.records]

    def table(self, include_timing: bool = False) -> list[dict[str, Any]]:
        """Rows without the wall-clock timing metrics (unless ``include_timing``): exactly
        reproducible for the same suite, seeds and policies."""
        if include_timing:
            return self.rows()
        return [{k: v for k, v in r.items() if k not in TIMING_METRICS} for r in self.rows()]


def make_tasks(
    policies: Sequence[PolicySpec],
    suite: Suite,
    dynamics: Sequence[str] = ("holonomic",),
    env_options: dict[str, Any] | None = None,
    record_frames: bool = False,
    keep_log: bool = True,
) -> list[EpisodeTask]:
    """Every episode of the run, in order: policy, then dynamics, then scenario, then seed."""
    options = tuple(sorted((env_options or {}).items()))
    return [
        EpisodeTask(policy, entry, seed, dyn, suite.id, options, record_frames, keep_log)
        for policy in policies
        for dyn in dynamics
        for entry, seed in suite.episodes()
    ]


def evaluate(
    policies: Sequence[PolicySpec],
    suite: Suite,
    dynamics: Sequence[str] = ("holonomic",),
    workers: int = 1,
    progress: bool = True,
    env_options: dict[str, Any] | None = None,
    keep_logs: bool = True,
    backend: str | None = None,
    address: str | None = None,
    batch_size: int | None = None,
) -> BenchmarkResult:
    """Score every policy on every episode of ``suite`` under every dynamics model.

    Args:
        policies: specs (see :func:`~panelnav.baselines.policies.make_policy`).
        suite: the scenarios and seeds.
        dynamics: ``holonomic`` and/or ``unicycle``.
        workers: processes (``spawn`` start method); 1 runs in this process. The records are
            the same either way, apart from the timing metrics.
        progress: show a tqdm progress bar (on stderr).
        env_options: extra ``nav_v0.parallel_env`` options (e.g. ``{"collision":
            "terminate"}``); ``scenario`` and ``dynamics`` are set by the harness.
        keep_logs: keep every episode's full trajectory in memory.
        backend: ``serial`` (this process), ``process`` (``workers`` spawned processes) or
            ``ray`` (batches of episodes as Ray tasks, see
            :mod:`~panelnav.baselines.ray_backend`); default: ``serial`` for one worker,
            ``process`` for more.
        address: ``ray`` only: the cluster to connect to (``auto`` or ``HOST:PORT``); default:
            a local Ray instance. An already initialised Ray session is used as it is.
        batch_size: ``ray`` only: episodes per Ray task (default: a few batches per CPU).

    Returns:
        The records in task order, whatever the backend and number of workers.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    backend = backend or ("serial" if workers == 1 else "process")
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "serial" and workers != 1:
        raise ValueError(f"workers: the serial backend runs in this process, got {workers}")
    if backend == "ray" and workers != 1:
        raise ValueError("workers: the ray backend uses the Ray cluster's CPUs; leave workers=1")
    if backend != "ray" and (address is not None or batch_size is not None):
        raise ValueError(f"address and batch_size are options of the ray backend, not {backend}")
    for key in ("scenario", "dynamics"):
        if env_options and key in env_options:
            raise ValueError(f"env_options: {key!r} is set by the harness")
    from panelnav.envs.dynamics import DYNAMICS

    for dyn in dynamics:
        if dyn not in DYNAMICS:
            raise ValueError(f"dynamics: expected one of {sorted(DYNAMICS)}, got {dyn!r}")
    tasks = make_tasks(policies, suite, dynamics, env_options, keep_log=keep_logs)
    if backend == "ray":
        from panelnav.baselines.ray_backend import ray_session, run_tasks

        with ray_session(address):
            # timed once connected: starting a local instance is not part of the run
            start = time.perf_counter()
            records = run_tasks(tasks, batch_size, progress=progress, desc=f"{suite.id}")
            wall_time_s = time.perf_counter() - start
    else:
        start = time.perf_counter()
        records = list(_run_all(tasks, workers, progress, desc=f"{suite.id}"))
        wall_time_s = time.perf_counter() - start
    return BenchmarkResult(
        records=records,
        suite=suite,
        policies=[policy_label(p) for p in policies],
        policy_specs=list(policies),
        dynamics=list(dynamics),
        env_options=dict(env_options or {}),
        wall_time_s=wall_time_s,
    )


def _run_all(
    tasks: Sequence[EpisodeTask], workers: int, progress: bool, desc: str
) -> Iterable[EpisodeRecord]:
    from tqdm.auto import tqdm

    bar = tqdm(total=len(tasks), desc=desc, unit="episode", disable=not progress)
    try:
        if workers == 1 or len(tasks) <= 1:
            for task in tasks:
                yield run_task(task)
                bar.update()
            return
        import multiprocessing

        context = multiprocessing.get_context("spawn")
        with context.Pool(processes=min(workers, len(tasks))) as pool:
            # imap keeps task order, so the records come back exactly as in one process.
            for record in pool.imap(run_task, tasks, chunksize=1):
                yield record
                bar.update()
    finally:
        bar.close()


# -- reports ----------------------------------------------------------------------------------


def _json_ready(value: Any) -> Any:
    """Replace NaN/inf by None and numpy scalars/arrays by Python values, recursively."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_ready(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_csv(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Write rows (same keys) as CSV; NaN is written as an empty cell."""
    path = Path(path)
    if not rows:
        path.write_text("")
        return path
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {
                    k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in row.items()
                }
            )
    return path


def write_json(data: Any, path: str | Path) -> Path:
    """Write JSON (NaN as null), indented."""
    path = Path(path)
    path.write_text(json.dumps(_json_ready(data), indent=2) + "\n")
    return path


def write_trajectories(records: Sequence[EpisodeRecord], path: str | Path) -> Path:
    """Compressed ``.npz`` with ``<id>/times_s``, ``/positions``, ``/headings``, ``/actions``
    and ``/goals`` for every episode (shapes as in :class:`EpisodeLog`)."""
    arrays = {}
    for r in records:
        for name in ("times_s", "positions", "headings", "actions", "goals"):
            arrays[f"{r.episode_id}/{name}"] = getattr(r.log, name)
    np.savez_compressed(path, **arrays)
    return Path(path)


def _metric_header(name: str) -> str:
    """Column header: the metric's name (which carries its unit), planning times in ms."""
    if name.startswith("planning_time"):
        return f"{name.removesuffix('_s')}_ms"
    return name


def _scale(name: str) -> float:
    return 1000.0 if name.startswith("planning_time") else 1.0


def summary_table(
    rows: Sequence[dict[str, Any]],
    by: Sequence[str] = ("scenario", "policy", "dynamics"),
    metrics: Sequence[str] = HEADLINE_METRICS,
) -> str:
    """A Markdown table of means with 95 % confidence intervals, one line per group."""
    groups = aggregate(rows, by=by, metrics=metrics)
    header = [*by, "episodes", *(_metric_header(m) for m in metrics)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    counts: dict[tuple, int] = {}
    for row in rows:
        key = tuple(row[k] for k in by)
        counts[key] = counts.get(key, 0) + 1
    for key, estimates in groups:
        cells = [str(key[k]) for k in by]
        cells.append(str(counts[tuple(key[k] for k in by)]))
        cells += [estimates[m].format(scale=_scale(m)) for m in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_markdown(result: BenchmarkResult) -> str:
    """The benchmark's Markdown summary: overall per policy, then per scenario, then the
    metric definitions."""
    rows = result.rows()
    suite = result.suite
    lines = [
        f"# Benchmark: suite `{suite.id}`",
        "",
        f"- policies: {', '.join(result.policies)}",
        f"- dynamics: {', '.join(result.dynamics)}",
        f"- episodes: {len(rows)} ({suite.n_episodes} per policy and dynamics model)",
        f"- suite digest: `{suite.digest()}`",
        f"- env options: {result.env_options or 'defaults'}",
        f"- wall time: {result.wall_time_s:.1f} s",
        "",
        "Cells are `mean [95 % CI]` over episodes; `–` where undefined.",
        "",
        "## Overall",
        "",
        summary_table(rows, by=("policy", "dynamics")),
        "",
        "## Per scenario",
        "",
        summary_table(rows, by=("scenario", "policy", "dynamics")),
        "",
        "## Metric definitions",
        "",
        definitions_markdown(),
        "",
    ]
    return "\n".join(lines)


def episode_markdown(record: EpisodeRecord) -> str:
    """A Markdown report of one episode: its metrics and per-robot results."""
    lines = [
        f"# {record.policy} on {record.scenario} ({record.dynamics}, seed {record.seed})",
        "",
        "| metric | value |",
        "|---|---|",
    ]
    for name, value in record.metrics.items():
        shown = "–" if not math.isfinite(value) else f"{value * _scale(name):.4g}"
        lines.append(f"| {_metric_header(name)} | {shown} |")
    lines += [
        "",
        "| robot | outcome | arrival (s) | path (m) | straight line (m) |",
        "|---|---|---|---|---|",
    ]
    robots = record.robots
    for k, agent in enumerate(robots["agent"]):
        arrival = robots["arrival_time_s"][k]
        lines.append(
            f"| {agent} | {robots['outcome'][k]} | "
            f"{'–' if not math.isfinite(arrival) else f'{arrival:.1f}'} | "
            f"{robots['path_length_m'][k]:.3f} | {robots['straight_line_m'][k]:.3f} |"
        )
    lines += ["", "## Metric definitions", "", definitions_markdown(), ""]
    return "\n".join(lines)


def episode_summary(record: EpisodeRecord) -> str:
    """A few lines for the terminal."""
    m = record.metrics
    n = record.log.n_robots
    arrived = round(m["success_rate"] * n)

    def fmt(value: float, unit: str = "", digits: int = 3) -> str:
        return "–" if not math.isfinite(value) else f"{value:.{digits}g}{unit}"

    contacts = ", ".join(f"{k} {int(m[f'contacts_{k}'])}" for k in CONTACT_KINDS)
    return "\n".join(
        [
            f"{record.policy} on {record.scenario} ({record.dynamics}, seed {record.seed}): "
            f"{arrived}/{n} robots arrived" + (" — success" if m["success"] else ""),
            f"  makespan {fmt(m['makespan_s'], ' s')}, mean time to goal "
            f"{fmt(m['mean_time_to_goal_s'], ' s')}, SPL {fmt(m['spl'])}, path ratio "
            f"{fmt(m['path_length_ratio'])}",
            f"  contacts: {contacts}; min robot gap {fmt(m['min_robot_gap_m'], ' m')}, "
            f"min obstacle clearance {fmt(m['min_obstacle_clearance_m'], ' m')}",
            f"  planning {fmt(1000 * m['planning_time_mean_s'], ' ms')} mean / "
            f"{fmt(1000 * m['planning_time_max_s'], ' ms')} max per cycle; smoothness "
            f"{fmt(m['control_smoothness'])}; {int(m['steps'])} steps, "
            f"{fmt(m['episode_time_s'], ' s')} simulated",
        ]
    )


def write_report(
    result: BenchmarkResult,
    out_dir: str | Path,
    plots: bool = True,
    trajectory_plots: str = "first",
    animations: bool = False,
    video_format: str = "gif",
    workers: int = 1,
    progress: bool = False,
) -> dict[str, Path]:
    """Write every output of a benchmark run into ``out_dir``.

    Args:
        result: the run.
        out_dir: created if needed.
        plots: metric bar charts (one per dynamics model) and trajectory figures.
        trajectory_plots: ``first`` (the first seed of every policy, scenario and dynamics),
            ``all`` or ``none``.
        animations: also re-run the episodes of the trajectory figures with rendering and
            write their animations into ``videos/`` (episodes are deterministic, so these are
            the same episodes).
        video_format: ``gif`` or ``mp4`` (MP4 needs imageio-ffmpeg; GIF otherwise).
        workers: processes for those re-runs.
        progress: show a progress bar for them.

    Returns:
        Output name -> path.
    """
    if trajectory_plots not in ("first", "all", "none"):
        raise ValueError(f"trajectory_plots: expected first, all or none, got {trajectory_plots!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = result.rows()
    paths = {
        "csv": write_csv(rows, out / "episodes.csv"),
        "json": write_json(
            {
                "suite": {**result.suite.describe(), "digest": result.suite.digest()},
                "policies": result.policies,
                "dynamics": result.dynamics,
                "env_options": {k: repr(v) for k, v in result.env_options.items()},
                "wall_time_s": result.wall_time_s,
                "metrics": {
                    name: {"unit": m.unit, "definition": m.definition}
                    for name, m in METRICS.items()
                },
                "episodes": [r.to_json() for r in result.records],
            },
            out / "episodes.json",
        ),
        "summary": out / "summary.md",
    }
    paths["summary"].write_text(summary_markdown(result))
    if any(r.log.actions.shape[0] for r in result.records):
        paths["trajectories"] = write_trajectories(result.records, out / "trajectories.npz")
    if plots:
        from panelnav.baselines import plots as plotting

        plot_dir = out / "plots"
        plot_dir.mkdir(exist_ok=True)
        for dyn in result.dynamics:
            selected = [r for r in rows if r["dynamics"] == dyn]
            if selected:
                paths[f"metrics_{dyn}"] = plotting.plot_metric_bars(
                    selected, plot_dir / f"metrics_{dyn}.png", title=f"{result.suite.id}, {dyn}"
                )
        chosen = _chosen_records(result.records, trajectory_plots)
        if chosen:
            traj_dir = plot_dir / "trajectories"
            traj_dir.mkdir(exist_ok=True)
            for record in chosen:
                if record.log.actions.shape[0]:
                    paths[f"trajectory_{record.episode_id}"] = plotting.plot_snapshots(
                        record, traj_dir / f"{record.episode_id}.png"
                    )
        if animations and chosen:
            video_dir = out / "videos"
            video_dir.mkdir(exist_ok=True)
            tasks = [
                dataclasses.replace(
                    _replay_task(result, record),
                    animation_path=str(video_dir / record.episode_id),
                    video_format=video_format,
                    keep_log=False,
                )
                for record in chosen
            ]
            for replay in _run_all(tasks, workers, progress, desc="animations"):
                if replay.animation is not None:
                    paths[f"video_{replay.episode_id}"] = replay.animation
    return paths


def _chosen_records(records: Sequence[EpisodeRecord], which: str) -> list[EpisodeRecord]:
    if which == "none":
        return []
    if which == "all":
        return list(records)
    seen: set[tuple[str, str, str]] = set()
    chosen = []
    for r in records:
        key = (r.policy, r.scenario, r.dynamics)
        if key not in seen:
            seen.add(key)
            chosen.append(r)
    return chosen


def _replay_task(result: BenchmarkResult, record: EpisodeRecord) -> EpisodeTask:
    """The task that reproduces ``record``, with frames."""
    spec = next(s for s in result.policy_specs if policy_label(s) == record.policy)
    entry = next(e for e in result.suite.entries if e.label == record.scenario)
    options = tuple(sorted(result.env_options.items()))
    return EpisodeTask(spec, entry, record.seed, record.dynamics, result.suite.id, options)


def ffmpeg_available() -> bool:
    """Whether imageio can write MP4 (needs the imageio-ffmpeg package)."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def write_animation(
    frames: Sequence[np.ndarray],
    path: str | Path,
    frame_dt_s: float,
    video_format: str = "gif",
    max_frames: int = 600,
    speedup: float | None = None,
) -> Path:
    """Write frames as an animation with imageio.

    Args:
        frames: (H, W, 3) uint8 frames, evenly spaced in simulated time.
        path: output path; the suffix is set from the format.
        frame_dt_s: simulated time between frames, seconds.
        video_format: ``gif`` or ``mp4``. MP4 needs imageio-ffmpeg; without it a note is
            printed on stderr and a GIF is written instead.
        max_frames: longer frame lists are subsampled to about this many frames.
        speedup: playback speed relative to real time (default: whatever plays the episode in
            about 20 s, at least 1×).

    Returns:
        The path written.
    """
    import imageio.v3 as iio

    if video_format not in ("gif", "mp4"):
        raise ValueError(f"video_format: expected gif or mp4, got {video_format!r}")
    if not frames:
        raise ValueError("write_animation: no frames")
    if video_format == "mp4" and not ffmpeg_available():
        import sys

        print(
            "note: MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg); writing a GIF instead",
            file=sys.stderr,
        )
        video_format = "gif"
    stride = max(1, math.ceil(len(frames) / max_frames))
    picked = list(frames[::stride])
    if (len(frames) - 1) % stride:
        picked.append(frames[-1])
    duration_s = len(frames) * frame_dt_s
    speed = speedup or max(1.0, duration_s / 20.0)
    frame_s = stride * frame_dt_s / speed
    path = Path(path).with_suffix(f".{video_format}")
    stack = np.stack(picked)
    if video_format == "gif":
        # GIF frame durations are whole hundredths of a second; 20 ms is the smallest that
        # viewers honour.
        iio.imwrite(path, stack, duration=max(20, round(1000 * frame_s)), loop=0)
    else:
        iio.imwrite(path, stack, fps=max(1.0, 1.0 / frame_s), codec="libx264")
    return path


__all__ = [
    "BACKENDS",
    "BenchmarkResult",
    "EpisodeRecord",
    "EpisodeTask",
    "episode_markdown",
    "episode_summary",
    "evaluate",
    "ffmpeg_available",
    "make_tasks",
    "run_episode",
    "run_task",
    "summary_markdown",
    "summary_table",
    "write_animation",
    "write_csv",
    "write_json",
    "write_report",
    "write_trajectories",
]

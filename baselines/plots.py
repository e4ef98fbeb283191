"""Benchmark figures with matplotlib (Agg backend: headless): metric bars and trajectory
snapshots in the style of the seed paper's figures. Plotting only reads records."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Polygon as PolygonPatch

from panelnav.baselines.metrics import METRICS, aggregate
from panelnav.envs.render import robot_colour
from panelnav.envs.snapshot import rectangle_corners

BAR_METRICS = (
    "success_rate",
    "clean_success",
    "contacts_total",
    "makespan_s",
    "spl",
    "path_length_ratio",
    "min_robot_gap_m",
    "planning_time_mean_s",
    "control_smoothness",
)
"""Metrics drawn by :func:`plot_metric_bars` by default."""

_STATIC = "#6e737d"
_MOVING = "#eb8c28"
_WALL = "#464b55"


def _colour(index: int) -> tuple[float, float, float]:
    return tuple(c / 255.0 for c in robot_colour(index))


def plot_metric_bars(
    rows: Sequence[dict[str, Any]],
    path: str | Path,
    metrics: Sequence[str] = BAR_METRICS,
    title: str = "",
) -> Path:
    """Grouped bars: one panel per metric, one group per scenario, one bar per policy, with
    95 % confidence intervals as error bars.

    Args:
        rows: episode rows (``policy``, ``scenario`` and metric columns).
        path: PNG to write.
        metrics: metric names, one panel each.
        title: figure title.
    """
    groups = aggregate(rows, by=("scenario", "policy"), metrics=metrics)
    scenarios = list(dict.fromkeys(k["scenario"] for k, _ in groups))
    policies = list(dict.fromkeys(k["policy"] for k, _ in groups))
    table = {(k["scenario"], k["policy"]): e for k, e in groups}
    columns = min(3, len(metrics))
    lines = math.ceil(len(metrics) / columns)
    width = max(4.0, 0.55 * len(scenarios) * max(1, len(policies)) / 2 + 2.5)
    fig, axes = plt.subplots(lines, columns, figsize=(width * columns, 3.2 * lines), squeeze=False)
    bar = 0.8 / max(1, len(policies))
    x = np.arange(len(scenarios))
    cmap = plt.get_cmap("tab10")
    for ax, name in zip(axes.flat, metrics, strict=False):
        scale = 1000.0 if name.startswith("planning_time") else 1.0
        for p, policy in enumerate(policies):
            means, lows, highs = [], [], []
            for scenario in scenarios:
                e = table.get((scenario, policy))
                mean = e[name].mean * scale if e and e[name].n else math.nan
                low = e[name].low * scale if e else math.nan
                high = e[name].high * scale if e else math.nan
                means.append(mean)
                lows.append(mean - low if math.isfinite(low) else 0.0)
                highs.append(high - mean if math.isfinite(high) else 0.0)
            ax.bar(
                x + (p - 0.5 * (len(policies) - 1)) * bar,
                np.nan_to_num(means),
                bar,
                yerr=np.array([lows, highs]),
                capsize=2,
                color=cmap(p % 10),
                label=policy,
            )
        unit = "ms" if scale != 1.0 else METRICS[name].unit if name in METRICS else ""
        label = name.removesuffix("_s").removesuffix("_m") if unit else name
        ax.set_title(f"{label} ({unit})" if unit else label, fontsize=10)
        ax.set_xticks(x, scenarios, rotation=30, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    for ax in list(axes.flat)[len(metrics) :]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", ncols=min(len(policies), 6), fontsize=9)
    if title:
        fig.suptitle(title, x=0.01, ha="left")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _draw_world(ax: Any, scenario: Any, time_s: float, alpha: float = 1.0) -> None:
    """Arena, walls, static obstacles and moving obstacles at ``time_s``."""
    x0, y0, x1, y1 = scenario.arena.bounds
    ax.add_patch(
        PolygonPatch(
            [[x0, y0], [x1, y0], [x1, y1], [x0, y1]],
            closed=True,
            fill=False,
            edgecolor=_WALL if scenario.arena.walled else "#bbbbbb",
            linewidth=2.0 if scenario.arena.walled else 0.8,
            linestyle="-" if scenario.arena.walled else "--",
        )
    )
    for polygon in scenario.static_obstacles:
        ax.add_patch(PolygonPatch(np.asarray(polygon), closed=True, color=_STATIC, alpha=alpha))


def _draw_moving(ax: Any, scenario: Any, times: Sequence[float], labels: bool) -> None:
    for mover in scenario.moving_obstacles:
        for k, t in enumerate(times):
            shade = 0.25 + 0.75 * (k + 1) / len(times)
            polygon = mover.polygon(t)
            ax.add_patch(
                PolygonPatch(
                    polygon,
                    closed=True,
                    facecolor=_MOVING,
                    alpha=shade,
                    edgecolor="k",
                    linewidth=0.4,
                )
            )
            if labels and len(times) > 1:
                cx, cy = polygon.mean(axis=0)
                ax.annotate(f"{t:.0f}s", (cx, cy), fontsize=6, ha="center", va="center")


def _draw_robots(ax: Any, record: Any, step: int, shade: float, label: str | None) -> None:
    log = record.log
    sizes = np.array([[r.length, r.width] for r in record.scenario_spec.robots])
    corners = rectangle_corners(log.positions[step], log.headings[step], sizes)
    for i, body in enumerate(corners):
        ax.add_patch(
            PolygonPatch(
                body, closed=True, facecolor=_colour(i), alpha=shade, edgecolor="k", linewidth=0.5
            )
        )
        front = body[[0, 1]].mean(axis=0)
        centre = log.positions[step, i]
        ax.plot([centre[0], front[0]], [centre[1], front[1]], color="k", linewidth=0.6)
    if label:
        top = corners[:, :, 1].max(axis=1)
        for i in range(len(corners)):
            ax.annotate(
                label,
                (log.positions[step, i, 0], top[i]),
                fontsize=6,
                ha="center",
                va="bottom",
                color=_colour(i),
            )


def _finish_axes(ax: Any, scenario: Any, positions: np.ndarray | None = None) -> None:
    """Equal-aspect axes showing the arena and, in an open arena, wherever the robots went."""
    x0, y0, x1, y1 = scenario.arena.bounds
    if positions is not None and positions.size:
        (px0, py0), (px1, py1) = positions.reshape(-1, 2).min(0), positions.reshape(-1, 2).max(0)
        x0, y0, x1, y1 = min(x0, px0), min(y0, py0), max(x1, px1), max(y1, py1)
    margin = 0.04 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - margin, x1 + margin)
    ax.set_ylim(y0 - margin, y1 + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def snapshot_steps(record: Any, count: int = 4) -> list[int]:
    """``count`` logged steps evenly spaced from the start to the end of the episode."""
    last = len(record.log.times_s) - 1
    return sorted({round(k * last / max(1, count - 1)) for k in range(count)})


def plot_trajectory(record: Any, path: str | Path, count: int = 4) -> Path:
    """One panel: obstacles, every robot's path (in its colour), its goal, its body at
    ``count`` evenly spaced times (fainter earlier) and the moving obstacles at those times."""
    log, scenario = record.log, record.scenario_spec
    steps = snapshot_steps(record, count)
    fig, ax = plt.subplots(figsize=(7, 7 * _aspect(scenario)), layout="constrained")
    _draw_world(ax, scenario, log.times_s[-1])
    _draw_moving(ax, scenario, [log.times_s[s] for s in steps], labels=True)
    for i in range(log.n_robots):
        ax.plot(log.positions[:, i, 0], log.positions[:, i, 1], color=_colour(i), linewidth=1.2)
        ax.plot(*log.goals[i], marker="x", color=_colour(i), markersize=7, mew=2)
    for k, s in enumerate(steps):
        _draw_robots(ax, record, s, 0.3 + 0.7 * (k + 1) / len(steps), f"{log.times_s[s]:.0f}s")
    ax.set_title(_title(record), fontsize=10)
    _finish_axes(ax, scenario, log.positions)
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_snapshots(record: Any, path: str | Path, count: int = 4) -> Path:
    """``count`` panels side by side, as in the paper's snapshot figures: at each time, the
    paths so far, the robots' bodies, the goals and the moving obstacles where they are then."""
    log, scenario = record.log, record.scenario_spec
    steps = snapshot_steps(record, count)
    aspect = _aspect(scenario)
    # wide arenas read better two panels to a row
    columns = len(steps) if aspect >= 0.75 or len(steps) < 4 else 2
    rows = math.ceil(len(steps) / columns)
    panel = 3.6 if columns > 2 else 5.0
    fig, axes = plt.subplots(
        rows,
        columns,
        figsize=(panel * columns, rows * panel * aspect + 0.8),
        squeeze=False,
        layout="constrained",
    )
    for ax in list(axes.flat)[len(steps) :]:
        ax.axis("off")
    for ax, s in zip(axes.flat, steps, strict=False):
        t = float(log.times_s[s])
        _draw_world(ax, scenario, t)
        _draw_moving(ax, scenario, [t], labels=False)
        for i in range(log.n_robots):
            ax.plot(
                log.positions[: s + 1, i, 0],
                log.positions[: s + 1, i, 1],
                color=_colour(i),
                linewidth=1.0,
            )
            ax.plot(*log.goals[i], marker="x", color=_colour(i), markersize=5, mew=1.5)
        _draw_robots(ax, record, s, 1.0, None)
        ax.set_title(f"t = {t:.1f} s", fontsize=9)
        _finish_axes(ax, scenario, log.positions)
    fig.suptitle(_title(record), fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _aspect(scenario: Any) -> float:
    x0, y0, x1, y1 = scenario.arena.bounds
    return min(1.5, max(0.4, (y1 - y0) / (x1 - x0)))


def _title(record: Any) -> str:
    m = record.metrics
    arrived = round(m["success_rate"] * record.log.n_robots)
    return (
        f"{record.policy} · {record.scenario} · {record.dynamics} · seed {record.seed}: "
        f"{arrived}/{record.log.n_robots} arrived, {int(m['contacts_total'])} contacts"
    )


__all__ = ["BAR_METRICS", "plot_metric_bars", "plot_snapshots", "plot_trajectory", "snapshot_steps"]

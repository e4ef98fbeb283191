"""The ``ray`` backend of the benchmark harness: episodes run as Ray tasks, in batches, on a
local Ray instance or an existing cluster, with the same records as the serial backend.

Every episode is a pure function of its :class:`~panelnav.baselines.evaluate.EpisodeTask`, so
where it runs does not matter. Episodes are grouped into batches (one Ray task each, one CPU);
a batch whose worker dies (node lost, process killed, out of memory) is run again as a whole
(``max_retries``), and results are keyed by episode index, so every episode is assembled exactly
once and the records come back in task order whatever the order batches finish in. An
exception raised by an episode itself (a bad policy file, a bug) is not retried: it would fail
again; it cancels the run and is raised in the caller.

Typical use (the harness calls this for ``evaluate(..., backend="ray")``)::

    from panelnav.baselines.ray_backend import ray_session, run_tasks
    with ray_session("auto"):                 # or None: a local instance
        records = run_tasks(tasks, batch_size=8)
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence
from typing import Any

from panelnav.baselines.evaluate import EpisodeRecord, EpisodeTask, run_task

DEFAULT_MAX_RETRIES = 3
"""Times a batch is run again after its worker died."""

BATCHES_PER_CPU = 4
"""Automatic batch size: aim for this many batches per cluster CPU (load balance vs overhead)."""

MAX_AUTO_BATCH = 32
"""Automatic batches hold at most this many episodes."""


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as error:
        raise ImportError(
            "the ray backend needs Ray: pip install 'panelnav[ray]' (or pip install 'ray[default]')"
        ) from error
    return ray


@contextlib.contextmanager
def ray_session(
    address: str | None = None, num_cpus: int | None = None, **init_options: Any
) -> Iterator[Any]:
    """Connect to Ray for the duration of the block; yields the ``ray`` module.

    Args:
        address: ``auto`` (the cluster this node belongs to, started with ``ray start``),
            ``HOST:PORT`` of a head node, or ``ray://HOST:10001`` (Ray Client); None starts a
            local instance.
        num_cpus: CPUs of a local instance (default: all); rejected with an address, since a
            cluster's size is set by ``ray start``.
        init_options: more ``ray.init`` keyword arguments.

    If Ray is already initialised in this process, that session is used as it is (and left
    open); otherwise the session opened here is shut down at the end of the block.
    """
    ray = _import_ray()
    if ray.is_initialized():
        yield ray
        return
    if address is not None and num_cpus is not None:
        raise ValueError("num_cpus: only for a local instance (a cluster's CPUs are its own)")
    options: dict[str, Any] = {"log_to_driver": True, **init_options}
    if address is None:
        options.setdefault("include_dashboard", False)
        if num_cpus is not None:
            options["num_cpus"] = num_cpus
    else:
        options["address"] = address
    ray.init(**options)
    try:
        yield ray
    finally:
        ray.shutdown()


def run_batch(batch: Sequence[tuple[int, EpisodeTask]]) -> list[tuple[int, EpisodeRecord]]:
    """Run a batch of ``(episode index, task)`` pairs; returns ``(index, record)`` pairs.

    This is the body of one Ray task; it is a plain function, so it can be called directly."""
    return [(index, run_task(task)) for index, task in batch]


def auto_batch_size(n_tasks: int, cluster_cpus: float) -> int:
    """Episodes per batch: about :data:`BATCHES_PER_CPU` batches per CPU, at most
    :data:`MAX_AUTO_BATCH` episodes each."""
    cpus = max(1, int(cluster_cpus))
    return max(1, min(MAX_AUTO_BATCH, math.ceil(n_tasks / (BATCHES_PER_CPU * cpus))))


def make_batches(
    tasks: Sequence[EpisodeTask], batch_size: int
) -> list[list[tuple[int, EpisodeTask]]]:
    """Consecutive batches of ``(episode index, task)`` pairs, indices counting from 0."""
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size: expected an integer >= 1, got {batch_size!r}")
    indexed = list(enumerate(tasks))
    return [indexed[k : k + batch_size] for k in range(0, len(indexed), batch_size)]


def assemble(
    n_tasks: int, batch_results: Sequence[Sequence[tuple[int, EpisodeRecord]]]
) -> list[EpisodeRecord]:
    """Records in task order from the batches' ``(index, record)`` pairs; raises
    ``RuntimeError`` unless every index in ``range(n_tasks)`` appears exactly once."""
    by_index: dict[int, EpisodeRecord] = {}
    for pairs in batch_results:
        for index, record in pairs:
            if index in by_index:
                raise RuntimeError(f"episode {index} was returned twice")
            if not 0 <= index < n_tasks:
                raise RuntimeError(f"episode index {index} is out of range (0..{n_tasks - 1})")
            by_index[index] = record
    missing = sorted(set(range(n_tasks)) - set(by_index))
    if missing:
        raise RuntimeError(f"episodes {missing[:10]} were never returned")
    return [by_index[k] for k in range(n_tasks)]


def run_tasks(
    tasks: Sequence[EpisodeTask],
    batch_size: int | None = None,
    max_retries: int = DEFAULT_MAX_RETRIES,
    progress: bool = True,
    desc: str = "ray",
    cpus_per_batch: float = 1.0,
) -> list[EpisodeRecord]:
    """Run every task as part of a Ray task batch on the connected Ray session.

    Args:
        tasks: the episodes (see :func:`~panelnav.baselines.evaluate.make_tasks`).
        batch_size: episodes per Ray task (default: :func:`auto_batch_size` of the cluster's
            CPUs). Larger batches cost less scheduling but lose more work when a worker dies.
        max_retries: times a batch is run again after its worker died.
        progress: a tqdm bar over episodes, advanced as batches complete.
        desc: the bar's label.
        cpus_per_batch: CPUs Ray reserves for one batch (episodes are single-threaded).

    Returns:
        The records in task order, exactly one per task.
    """
    ray = _import_ray()
    from tqdm.auto import tqdm

    if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
        raise ValueError(f"max_retries: expected an integer >= 0, got {max_retries!r}")
    if not ray.is_initialized():
        raise RuntimeError("run_tasks: Ray is not initialised (use ray_session or ray.init)")
    if not tasks:
        return []
    if batch_size is None:
        batch_size = auto_batch_size(len(tasks), ray.cluster_resources().get("CPU", 1))
    batches = make_batches(tasks, batch_size)
    # Worker deaths are retried (the batch is pure, so running it again is safe); exceptions
    # from the episodes themselves are not (retry_exceptions=False): they would fail again.
    remote = ray.remote(run_batch).options(
        num_cpus=cpus_per_batch, max_retries=max_retries, retry_exceptions=False
    )
    pending = {remote.remote(batch): k for k, batch in enumerate(batches)}
    results: list[list[tuple[int, EpisodeRecord]] | None] = [None] * len(batches)
    bar = tqdm(total=len(tasks), desc=desc, unit="episode", disable=not progress)
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                k = pending.pop(ref)
                try:
                    results[k] = ray.get(ref)
                except ray.exceptions.RayTaskError as error:
                    # the episode's own exception, so callers (and the CLI) see what failed;
                    # the remote traceback stays attached as its cause
                    cause = error.cause
                    if not isinstance(cause, Exception):
                        raise
                    first, last = batches[k][0][0], batches[k][-1][0]
                    cause.add_note(f"(in the Ray batch of episodes {first}..{last})")
                    raise cause from error
                bar.update(len(batches[k]))
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        bar.close()
    return assemble(len(tasks), [r for r in results if r is not None])


__all__ = [
    "DEFAULT_MAX_RETRIES",
    "assemble",
    "auto_batch_size",
    "make_batches",
    "ray_session",
    "run_batch",
    "run_tasks",
]

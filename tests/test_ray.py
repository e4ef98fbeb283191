"""The Ray backend and training sweeps on a local 2-CPU Ray instance: identical tables to the
serial backend, a worker that dies is retried without losing or duplicating episodes, and a
restarted sweep trains only what is missing.

One Ray instance serves the module (starting one takes 10-20 s on a loaded machine).
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from panelnav.baselines import evaluate as E
from panelnav.baselines.cli import EXIT_FAILURE, EXIT_OK, main
from panelnav.baselines.policies import PolicyError, make_policy
from panelnav.baselines.ray_backend import assemble, auto_batch_size, make_batches
from panelnav.baselines.suites import SUITES

SHORT = {"time_limit": 10.0}
"""Episodes of at most 10 s keep the tests quick."""

POLICIES = ["straight", "apf"]


def comparable(rows):
    """NaN-safe form of table rows (NaN != NaN, so compare their JSON form)."""
    return json.loads(json.dumps(E._json_ready(rows)))


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray", reason="the ray extra is not installed")
    # Test-module classes reach the workers by value (the workers cannot import this file).
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def smoke_serial() -> E.BenchmarkResult:
    return E.evaluate(POLICIES, SUITES["smoke"], progress=False, env_options=SHORT)


# -- batching and assembly (no Ray needed) -----------------------------------------------------


def test_batches_cover_every_episode_once():
    tasks = E.make_tasks(POLICIES, SUITES["smoke"], ["holonomic"])
    for size in (1, 3, 8, 100):
        batches = make_batches(tasks, size)
        indices = [k for batch in batches for k, _ in batch]
        assert indices == list(range(len(tasks)))
        assert all(len(b) <= size for b in batches)
    with pytest.raises(ValueError, match="batch_size"):
        make_batches(tasks, 0)
    assert auto_batch_size(8, 2) == 1
    assert auto_batch_size(10_000, 2) == 32
    assert auto_batch_size(100, 4) == 7


def test_assembly_is_exactly_once():
    a, b, c = object(), object(), object()
    assert assemble(3, [[(2, c)], [(0, a), (1, b)]]) == [a, b, c]
    with pytest.raises(RuntimeError, match="twice"):
        assemble(2, [[(0, a), (1, b)], [(1, b)]])
    with pytest.raises(RuntimeError, match="never returned"):
        assemble(3, [[(0, a), (2, c)]])
    with pytest.raises(RuntimeError, match="out of range"):
        assemble(1, [[(0, a), (1, b)]])


def test_backend_options_are_checked():
    suite = SUITES["smoke"]
    with pytest.raises(ValueError, match="backend"):
        E.evaluate(["straight"], suite, backend="dask", progress=False)
    with pytest.raises(ValueError, match="workers"):
        E.evaluate(["straight"], suite, backend="ray", workers=2, progress=False)
    with pytest.raises(ValueError, match="ray backend"):
        E.evaluate(["straight"], suite, address="auto", progress=False)
    with pytest.raises(ValueError, match="workers"):
        E.evaluate(["straight"], suite, backend="serial", workers=2, progress=False)


# -- the ray backend ---------------------------------------------------------------------------


def test_ray_and_serial_tables_are_identical(ray_instance, smoke_serial):
    for batch_size in (None, 3):
        result = E.evaluate(
            POLICIES,
            SUITES["smoke"],
            progress=False,
            env_options=SHORT,
            backend="ray",
            batch_size=batch_size,
        )
        assert comparable(result.table()) == comparable(smoke_serial.table())
        for a, b in zip(smoke_serial.records, result.records, strict=True):
            assert a.episode_id == b.episode_id
            assert np.array_equal(a.log.positions, b.log.positions)
            assert np.array_equal(a.log.actions, b.log.actions, equal_nan=True)


@dataclass(frozen=True)
class DiesOnce:
    """A policy factory whose first build (anywhere) kills its worker process outright, as a
    lost node or the out-of-memory killer would; every build is logged to ``calls``."""

    flag: str
    """Exists until the first build removes it (``os.remove`` is atomic: one build wins)."""
    calls: str
    """One line appended per build."""
    policy: str = "apf"
    """The policy built."""

    def __call__(self):
        with open(self.calls, "a") as log:
            log.write(f"{os.getpid()}\n")
        try:
            os.remove(self.flag)
        except FileNotFoundError:
            return make_policy(self.policy)
        os._exit(1)


def test_a_dead_worker_is_retried_without_losing_or_duplicating_episodes(
    ray_instance, smoke_serial, tmp_path
):
    flag, calls = tmp_path / "flag", tmp_path / "calls"
    flag.touch()
    result = E.evaluate(
        ["straight", DiesOnce(str(flag), str(calls))],
        SUITES["smoke"],
        progress=False,
        env_options=SHORT,
        backend="ray",
        batch_size=2,
    )
    assert not flag.exists()  # the failure did happen
    n_dying_policy_episodes = SUITES["smoke"].n_episodes
    builds = calls.read_text().split()
    assert len(builds) > n_dying_policy_episodes  # ... and its batch ran again
    assert len(result.records) == len(smoke_serial.records)
    assert comparable(result.table()) == comparable(smoke_serial.table())


def cannot_be_built():
    raise PolicyError("this policy cannot be built")


def test_an_episode_error_is_raised_as_itself(ray_instance):
    with pytest.raises(PolicyError, match="cannot be built"):
        E.evaluate(
            ["straight", cannot_be_built],
            SUITES["smoke"],
            progress=False,
            env_options=SHORT,
            backend="ray",
        )


def test_bench_command_on_ray(ray_instance, smoke_serial, tmp_path):
    out = tmp_path / "bench"
    code = main(
        [
            "bench",
            "--suite",
            "smoke",
            "--policies",
            ",".join(POLICIES),
            "--backend",
            "ray",
            "--batch-size",
            "2",
            "--time-limit",
            "10",
            "--no-plots",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert code == EXIT_OK
    episodes = json.loads((out / "episodes.json").read_text())["episodes"]
    assert [e["id"] for e in episodes] == [r.episode_id for r in smoke_serial.records]
    usage = ["bench", "--suite", "smoke", "--policies", "straight", "--out", str(out)]
    assert main([*usage, "--address", "auto"]) == EXIT_FAILURE
    assert main([*usage, "--backend", "ray", "--workers", "2"]) == EXIT_FAILURE


# -- sweeps ------------------------------------------------------------------------------------

TINY_TRAINING = {
    "n_slots": 2,
    "n_steps": 32,
    "batch_size": 32,
    "n_epochs": 1,
    "tensorboard": False,
    "checkpoint_freq": 0,
}
"""A training budget of one 64-robot-step rollout: enough to write a model."""


def test_sweep_grid_and_validation(tmp_path):
    pytest.importorskip("stable_baselines3", reason="training needs the rl extra")
    from panelnav.baselines.sweeps import Sweep

    sweep = Sweep(str(tmp_path), variants=("ppo", "bc"), seeds=(0, 1), overrides=TINY_TRAINING)
    keys = [run.key for run in sweep.runs()]
    assert keys == [
        "open_single/ppo/seed_0",
        "open_single/ppo/seed_1",
        "open_single/bc/seed_0",
        "open_single/bc/seed_1",
    ]
    args = sweep.args_for(sweep.runs()[2])
    assert (args.variant, args.seed, args.n_slots) == ("bc", 0, 2)
    assert Path(args.out_dir) == tmp_path.absolute() / "open_single" / "bc" / "seed_0"
    assert args.learning_rate == 1e-3  # from the open_single preset
    with pytest.raises(ValueError, match="variants"):
        Sweep(str(tmp_path), variants=("sac",))
    with pytest.raises(ValueError, match="scenarios"):
        Sweep(str(tmp_path), scenarios=("no_such_scenario",))
    with pytest.raises(ValueError, match="set by the sweep"):
        Sweep(str(tmp_path), overrides={"seed": 3})
    with pytest.raises(ValueError, match="no field"):
        Sweep(str(tmp_path), overrides={"n_slot": 3})
    with pytest.raises(ValueError, match="n_slots"):
        Sweep(str(tmp_path), overrides={"n_slots": 0})


@pytest.mark.slow
def test_a_restarted_sweep_trains_only_what_is_missing(ray_instance, tmp_path):
    pytest.importorskip("stable_baselines3", reason="training needs the rl extra")
    from panelnav.baselines.sweeps import DONE_MARKER, Sweep, policy_specs, run_sweep

    sweep = Sweep(
        str(tmp_path / "sweep"),
        variants=("ppo",),
        scenarios=("open_single",),
        seeds=(0, 1),
        total_timesteps=64,
        overrides=TINY_TRAINING,
    )
    first = run_sweep(sweep, backend="ray", progress=False)
    assert [r.status for r in first] == ["trained", "trained"], [r.error for r in first]
    markers = [Path(r.directory) / DONE_MARKER for r in first]
    for result, marker in zip(first, markers, strict=True):
        content = json.loads(marker.read_text())
        assert (content["variant"], content["seed"]) == ("ppo", result.run.seed)
        assert result.model_path.is_file() and (marker.parent / "model.zip").is_file()
    kept_mtime = markers[1].stat().st_mtime_ns

    # seed 0 interrupted: its marker gone, a leftover from the interrupted attempt
    markers[0].unlink()
    (markers[0].parent / "leftover.tmp").write_text("partial")
    second = run_sweep(sweep, backend="ray", progress=False)
    assert [r.status for r in second] == ["trained", "skipped"]
    assert markers[0].is_file() and not (markers[0].parent / "leftover.tmp").exists()
    assert markers[1].stat().st_mtime_ns == kept_mtime

    third = run_sweep(sweep, backend="serial", progress=False)
    assert [r.status for r in third] == ["skipped", "skipped"]

    # the harness finds the models and tells them apart
    specs = policy_specs(sweep.out_dir)
    assert [Path(s).stem for s in specs] == ["ppo_open_single_seed0", "ppo_open_single_seed1"]
    bench = E.evaluate(
        specs, SUITES["smoke"].first_seeds(1), progress=False, env_options={"time_limit": 2.0}
    )
    assert {r["policy"] for r in bench.table()} == {Path(s).stem for s in specs}


def test_sweep_command_serial(tmp_path, capsys):
    pytest.importorskip("stable_baselines3", reason="training needs the rl extra")
    out = tmp_path / "sweep"
    common = ["sweep", "--variants", "bc", "--seeds", "3", "--out", str(out), "--no-progress"]
    tiny = [f"--arg={k}={v}" for k, v in {**TINY_TRAINING, "demo_episodes": 1}.items()]
    assert main([*common, *tiny, "--arg", "bc_epochs=1"]) == EXIT_OK
    assert (out / "open_single" / "bc" / "seed_3" / "done.json").is_file()
    assert "bc_open_single_seed3.zip" in capsys.readouterr().out
    assert main([*common, "--dry-run"]) == EXIT_OK
    assert "open_single/bc/seed_3" in capsys.readouterr().out
    assert main([*common, "--address", "auto"]) == EXIT_FAILURE


# -- RLlib -------------------------------------------------------------------------------------


@pytest.mark.slow
def test_rllib_multi_agent_ppo_example_trains(ray_instance, tmp_path):
    pytest.importorskip(
        "ray.rllib.algorithms.ppo", reason="needs ray[rllib] (which pins its own gymnasium)"
    )
    from panelnav.baselines.rllib_example import Args, train

    checkpoint = tmp_path / "rllib"
    history = train(
        Args(iterations=2, train_batch_size=200, minibatch_size=50, checkpoint=str(checkpoint))
    )
    assert [h["iteration"] for h in history] == [1, 2]
    assert history[-1]["robot_steps"] >= 400
    assert all(math.isfinite(h["episode_return_mean"]) for h in history)
    assert (checkpoint / "rllib_checkpoint.json").is_file()

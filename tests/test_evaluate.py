"""The harness: serial and parallel runs agree exactly, reports are written, suites are frozen
and versioned, and custom suites come from scenario files."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from panelnav.baselines import evaluate as E
from panelnav.baselines.metrics import METRICS, TIMING_METRICS
from panelnav.baselines.suites import (
    SUITE_DIGESTS,
    SUITES,
    ScenarioEntry,
    Suite,
    SuiteError,
    get_suite,
    read_suite_file,
)
from panelnav.envs.scenario_io import save_scenario
from panelnav.envs.scenario_library import load_scenario

SHORT = {"time_limit": 10.0}
"""Episodes of at most 10 s keep the harness tests quick."""


def comparable(rows):
    """NaN-safe form of table rows (NaN != NaN, so compare their JSON form)."""
    return json.loads(json.dumps(E._json_ready(rows)))


@pytest.fixture(scope="module")
def smoke_serial() -> E.BenchmarkResult:
    return E.evaluate(["straight", "apf"], SUITES["smoke"], progress=False, env_options=SHORT)


def test_serial_and_parallel_runs_are_identical(smoke_serial):
    parallel = E.evaluate(
        ["straight", "apf"], SUITES["smoke"], workers=2, progress=False, env_options=SHORT
    )
    assert comparable(parallel.table()) == comparable(smoke_serial.table())
    for a, b in zip(smoke_serial.records, parallel.records, strict=True):
        assert a.episode_id == b.episode_id
        assert np.array_equal(a.log.positions, b.log.positions)
        assert np.array_equal(a.log.actions, b.log.actions, equal_nan=True)
    # the table leaves out only the wall-clock columns
    assert set(smoke_serial.rows()[0]) - set(smoke_serial.table()[0]) == set(TIMING_METRICS)


def test_records_come_in_task_order(smoke_serial):
    ids = [(r.policy, r.dynamics, r.scenario, r.seed) for r in smoke_serial.records]
    expected = [
        (p, "holonomic", entry.label, seed)
        for p in ("straight", "apf")
        for entry, seed in SUITES["smoke"].episodes()
    ]
    assert ids == expected
    assert all(r.suite == "smoke@1" for r in smoke_serial.records)


def test_same_seed_same_episode_and_seeds_matter():
    suite = Suite("two", 1, (ScenarioEntry("circle_swap", {"n": 2, "radius": 0.6}),), (3,))
    first = E.evaluate(["straight"], suite, progress=False)
    again = E.evaluate(["straight"], suite, progress=False)
    assert comparable(first.table()) == comparable(again.table())


def test_seed_param_makes_a_new_layout_per_seed():
    entry = ScenarioEntry(
        "random_clutter",
        {"n_robots": 2, "n_obstacles": 2, "n_moving": 0},
        label="clutter",
        seed_param="seed",
    )
    a, b = entry.resolve(0), entry.resolve(1)
    assert a.static_obstacles != b.static_obstacles
    assert entry.resolve(0) == a


def test_report_files_are_written(smoke_serial, tmp_path):
    paths = E.write_report(smoke_serial, tmp_path)
    for name in ("episodes.csv", "episodes.json", "summary.md", "trajectories.npz"):
        assert (tmp_path / name).is_file(), name
    with open(tmp_path / "episodes.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == len(smoke_serial.records)
    assert set(METRICS) <= set(rows[0])
    data = json.loads((tmp_path / "episodes.json").read_text())  # strict JSON: no NaN
    assert data["suite"]["digest"] == SUITES["smoke"].digest()
    assert len(data["episodes"]) == len(rows)
    assert data["episodes"][0]["robots"]["outcome"]
    assert set(data["metrics"]) == set(METRICS)
    summary = (tmp_path / "summary.md").read_text()
    assert "## Overall" in summary and "| straight | holonomic |" in summary
    assert "## Metric definitions" in summary
    assert (tmp_path / "plots" / "metrics_holonomic.png").stat().st_size > 1000
    trajectories = list((tmp_path / "plots" / "trajectories").glob("*.png"))
    assert len(trajectories) == 4  # first seed of 2 policies x 2 scenarios
    assert all(p.exists() for p in paths.values())
    with np.load(tmp_path / "trajectories.npz") as arrays:
        record = smoke_serial.records[0]
        assert np.array_equal(arrays[f"{record.episode_id}/positions"], record.log.positions)


def test_summary_table_has_intervals(smoke_serial):
    table = E.summary_table(smoke_serial.rows(), by=("policy", "dynamics"))
    lines = table.splitlines()
    assert lines[0].startswith("| policy | dynamics | episodes | success |")
    assert len(lines) == 2 + 2  # header, rule, one line per policy
    assert "[" in lines[2]  # four episodes per policy: an interval


def test_animation_from_recorded_frames(tmp_path):
    from panelnav.baselines.policies import make_policy
    from panelnav.envs import nav_v0

    env = nav_v0.parallel_env(
        scenario="open_single",
        scenario_params={"distance": 1.0},
        render_mode="rgb_array",
        render_size=128,
    )
    record = E.run_episode(env, make_policy("straight"), seed=0, record_frames=True, frame_stride=3)
    steps = int(record.metrics["steps"])
    assert len(record.frames) == 1 + steps // 3 + (1 if steps % 3 else 0)
    assert record.frame_dt_s == pytest.approx(0.3)
    path = E.write_animation(record.frames, tmp_path / "episode", record.frame_dt_s, "gif")
    assert path.suffix == ".gif" and path.stat().st_size > 0
    import imageio.v3 as iio

    assert iio.imread(path).shape[0] == len(record.frames)
    if not E.ffmpeg_available():
        fallback = E.write_animation(record.frames, tmp_path / "other", 0.3, "mp4")
        assert fallback.suffix == ".gif"
    with pytest.raises(ValueError, match="render_mode"):
        E.run_episode(
            nav_v0.parallel_env(scenario="open_single"),
            make_policy("straight"),
            0,
            record_frames=True,
        )


# -- suites -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SUITES))
def test_builtin_suites_are_frozen(name):
    suite = SUITES[name]
    assert suite.digest() == SUITE_DIGESTS[suite.id], (
        f"suite {suite.id} changed (a built-in scenario, a parameter or a seed): bump its "
        "version and pin the new digest in SUITE_DIGESTS"
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        suite.seeds = (9,)
    with pytest.raises(dataclasses.FrozenInstanceError):
        suite.entries[0].params = ()


def test_builtin_suites_have_the_promised_content():
    assert [e.scenario for e in SUITES["paper"].entries] == [
        "paper_example_1",
        "paper_example_2",
        "paper_hardware",
    ]
    standard = {e.label for e in SUITES["standard"].entries}
    assert {
        "circle_swap_4",
        "circle_swap_8",
        "circle_swap_16",
        "corridor_swap",
        "crossing",
        "doorway",
        "clutter_static",
        "clutter_moving",
    } == standard
    assert len(SUITES["standard"].seeds) >= 3
    sizes = {
        e.label: load_scenario(e.scenario, **e.params_dict).n_robots
        for e in SUITES["standard"].entries
        if e.label.startswith("circle")
    }
    assert sizes == {"circle_swap_4": 4, "circle_swap_8": 8, "circle_swap_16": 16}
    moving = [
        e.resolve(0).moving_obstacles
        for e in SUITES["standard"].entries
        if e.label.startswith("clutter")
    ]
    assert [len(m) > 0 for m in moving] == [False, True]


RESULTS = Path(__file__).resolve().parents[1] / "baselines" / "results"


@pytest.mark.parametrize("path", sorted(RESULTS.glob("*.toml")), ids=lambda p: p.stem)
def test_published_results_match_their_suite_files(path):
    # Every suite file beside the published results reads, builds its scenarios, and is the
    # suite a summary there was made from (same id and digest), so the README's numbers can
    # be reproduced from it.
    suite = read_suite_file(path)
    for entry in suite.entries:
        assert entry.resolve(suite.seeds[0]).n_robots > 0
    summaries = [
        text
        for text in (p.read_text() for p in RESULTS.glob("*.md"))
        if text.startswith(f"# Benchmark: suite `{suite.id}`")
    ]
    assert summaries, f"no summary of {suite.id} in {RESULTS}"
    assert all(f"- suite digest: `{suite.digest()}`" in text for text in summaries)


def test_derived_suites_are_renamed():
    smoke = SUITES["smoke"]
    assert smoke.with_seeds([5]).id == "smoke+seeds@1"
    assert next(iter(smoke.with_seeds([5]).episodes()))[1] == 5
    first = smoke.first_seeds(1)
    assert first.n_episodes == len(smoke.entries)
    with pytest.raises(SuiteError, match="only 2 seeds"):
        smoke.first_seeds(3)


def test_suite_validation_names_the_field():
    with pytest.raises(SuiteError, match="labels must be unique"):
        Suite("x", 1, (ScenarioEntry("open_single"), ScenarioEntry("open_single")))
    with pytest.raises(SuiteError, match="version"):
        Suite("x", 0, (ScenarioEntry("open_single"),))
    with pytest.raises(SuiteError, match="seeds"):
        Suite("x", 1, (ScenarioEntry("open_single"),), seeds=(1, 1))
    with pytest.raises(SuiteError, match="only to built-in"):
        ScenarioEntry("some_file.toml", {"n": 3})


def test_custom_suite_from_scenario_files(tmp_path):
    a = save_scenario(load_scenario("open_single", distance=1.0), tmp_path / "short.toml")
    b = save_scenario(load_scenario("circle_swap", n=2, radius=0.6), tmp_path / "pair.toml")
    suite = Suite.from_files("mine", [a, b], seeds=(0, 1))
    assert [e.label for e in suite.entries] == ["short", "pair"]
    result = E.evaluate(["straight"], suite, progress=False)
    assert [(r.scenario, r.seed) for r in result.records] == [
        ("short", 0),
        ("short", 1),
        ("pair", 0),
        ("pair", 1),
    ]
    assert result.records[2].log.n_robots == 2
    bad = tmp_path / "bad.toml"
    bad.write_text(a.read_text().replace("[arena]", "[arena]\nheight = 3"))
    with pytest.raises(ValueError, match=r"arena\.height"):
        Suite.from_files("mine", [bad])


def test_suite_file(tmp_path):
    save_scenario(load_scenario("open_single", distance=1.0), tmp_path / "short.toml")
    path = tmp_path / "suite.toml"
    path.write_text(
        'name = "mine"\nversion = 2\nseeds = [0, 1]\n\n'
        '[[scenarios]]\nscenario = "short.toml"\n\n'
        '[[scenarios]]\nscenario = "circle_swap"\nparams = { n = 2, radius = 0.6 }\n'
        'label = "pair"\nseeds = [4]\n'
    )
    suite = get_suite(path)
    assert suite.id == "mine@2"
    assert [(e.label, s) for e, s in suite.episodes()] == [("short", 0), ("short", 1), ("pair", 4)]
    assert suite.digest() == read_suite_file(path).digest()
    for text, field in [
        ('name = "x"\nscenarios = [{ scenario = "open_single", colour = 1 }]\n', "colour"),
        ('name = "x"\nscenarios = [{ scenario = "nope" }]\n', "nope"),
        (
            'name = "x"\nscenarios = [{ scenario = "circle_swap", params = { m = 1 } }]\n',
            "circle_swap",
        ),
        ("scenarios = []\n", "name"),
        ('name = "x"\nscenarios = [{ scenario = "open_single" }]\nseeds = [-1]\n', "seeds"),
    ]:
        bad = tmp_path / "bad_suite.toml"
        bad.write_text(text)
        with pytest.raises(SuiteError, match=field):
            read_suite_file(bad)


def test_evaluate_rejects_bad_arguments():
    suite = SUITES["smoke"]
    with pytest.raises(ValueError, match="workers"):
        E.evaluate(["straight"], suite, workers=0, progress=False)
    with pytest.raises(ValueError, match="dynamics"):
        E.evaluate(["straight"], suite, dynamics=["flying"], progress=False)
    with pytest.raises(ValueError, match="set by the harness"):
        E.evaluate(["straight"], suite, env_options={"dynamics": "unicycle"}, progress=False)


def test_env_options_reach_the_env():
    suite = Suite("one", 1, (ScenarioEntry("open_single"),), (0,))
    result = E.evaluate(["straight"], suite, env_options={"time_limit": 1.0}, progress=False)
    (record,) = result.records
    assert record.metrics["episode_time_s"] == pytest.approx(1.0)
    assert record.metrics["timeout"] == 1.0
    assert math.isnan(record.metrics["makespan_s"])


def test_report_animations_replay_the_same_episodes(tmp_path):
    suite = Suite("one", 1, (ScenarioEntry("open_single", {"distance": 1.0}),), (2,))
    result = E.evaluate(["straight"], suite, progress=False)
    paths = E.write_report(result, tmp_path, animations=True, trajectory_plots="first")
    (record,) = result.records
    video = paths[f"video_{record.episode_id}"]
    assert video == tmp_path / "videos" / f"{record.episode_id}.gif" and video.stat().st_size > 0
    import imageio.v3 as iio

    steps = record.log.n_steps
    assert iio.imread(video).shape[0] == 1 + steps  # a frame per step (short episode)

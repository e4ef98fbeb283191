"""The ``panelnav`` command end to end in subprocesses, and its argument errors in-process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib

import pytest

from panelnav.baselines.cli import EXIT_FAILURE, EXIT_USAGE, main
from panelnav.envs.scenario_io import save_scenario
from panelnav.envs.scenario_library import list_scenarios, load_scenario


def panelnav(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "panelnav.baselines.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        env={**os.environ, "MPLBACKEND": "Agg", "SDL_VIDEODRIVER": "dummy"},
    )


def test_run_writes_its_files(tmp_path):
    out = tmp_path / "run"
    done = panelnav(
        "run",
        "open_single",
        "--policy",
        "straight",
        "--param",
        "distance=1.0",
        "--seed",
        "3",
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    assert "straight on open_single (holonomic, seed 3): 1/1 robots arrived" in done.stdout
    for name in (
        "episode.gif",
        "trajectory.png",
        "snapshots.png",
        "metrics.json",
        "metrics.md",
        "trajectory.npz",
    ):
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["success"] == 1.0 and metrics["seed"] == 3
    assert metrics["robots"]["outcome"] == ["arrived"]
    assert "| success | 1 |" in (out / "metrics.md").read_text()


def test_run_without_animation_and_default_out_dir(tmp_path):
    done = panelnav(
        "run",
        "open_single",
        "--policy",
        "straight",
        "--no-gif",
        "--dynamics",
        "unicycle",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    out = tmp_path / "runs" / "open_single_straight_unicycle_seed0"
    assert (out / "trajectory.png").is_file() and (out / "metrics.json").is_file()
    assert not (out / "episode.gif").exists()


def test_bench_writes_its_report(tmp_path):
    out = tmp_path / "bench"
    done = panelnav(
        "bench",
        "--suite",
        "smoke",
        "--policies",
        "straight",
        "--episodes-per-scenario",
        "1",
        "--time-limit",
        "8",
        "--out",
        str(out),
        "--no-progress",
    )
    assert done.returncode == 0, done.stderr
    assert "| straight | holonomic | 2 |" in done.stdout
    for name in (
        "episodes.csv",
        "episodes.json",
        "summary.md",
        "trajectories.npz",
        "plots/metrics_holonomic.png",
    ):
        assert (out / name).is_file(), name
    episodes = json.loads((out / "episodes.json").read_text())["episodes"]
    assert [e["scenario"] for e in episodes] == ["open_single", "circle_swap_2"]
    assert {e["suite"] for e in episodes} == {"smoke[:1]@1"}


def test_scenarios_list_show_validate(tmp_path):
    listing = panelnav("scenarios")
    assert listing.returncode == 0, listing.stderr
    for name in list_scenarios():
        assert name in listing.stdout
    assert "parameters: n=8" in listing.stdout  # circle_swap's parameters are listed

    shown = panelnav("scenarios", "show", "circle_swap", "--param", "n=3")
    assert shown.returncode == 0, shown.stderr
    data = tomllib.loads(shown.stdout)
    assert len(data["robots"]) == 3

    good = save_scenario(load_scenario("doorway"), tmp_path / "door.toml")
    checked = panelnav("scenarios", "validate", str(good))
    assert checked.returncode == 0 and "OK" in checked.stdout

    bad = tmp_path / "bad.toml"
    bad.write_text(good.read_text().replace("max_speed = 0.2", "max_speed = -1.0", 1))
    failed = panelnav("scenarios", "validate", str(bad))
    assert failed.returncode == EXIT_FAILURE
    assert "robots[0].max_speed" in failed.stderr


def test_help_everywhere():
    for args in (
        [],
        ["run"],
        ["bench"],
        ["scenarios"],
        ["scenarios", "validate"],
        ["suites"],
        ["policies"],
    ):
        with pytest.raises(SystemExit) as exit_info:
            main([*args, "--help"])
        assert exit_info.value.code == 0


def test_no_command_prints_help(capsys):
    assert main([]) == EXIT_USAGE
    assert "run" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (
            ["run", "no_such_scenario", "--no-gif"],
            EXIT_FAILURE,
            "unknown scenario 'no_such_scenario'",
        ),
        (
            ["run", "open_single", "--policy", "nope", "--no-gif"],
            EXIT_FAILURE,
            "unknown policy 'nope'",
        ),
        (["run", "open_single", "--policy", "missing.zip"], EXIT_FAILURE, "no such model file"),
        (["run", "open_single", "--param", "distance"], EXIT_USAGE, "expected key=value"),
        (["run", "open_single", "--param", "colour=3", "--no-gif"], EXIT_FAILURE, "bad parameters"),
        (["run", "open_single", "--dynamics", "flying"], EXIT_USAGE, "invalid choice"),
        (["run", "open_single", "--seed", "-1"], EXIT_USAGE, "seeds must be >= 0"),
        (["bench", "--workers", "0"], EXIT_USAGE, "expected an integer >= 1"),
        (["bench", "--dynamics", "holonomic,flying"], EXIT_USAGE, "unknown dynamics 'flying'"),
        (["bench", "--suite", "nope"], EXIT_FAILURE, "unknown suite 'nope'"),
        (["bench", "--policies", "straight,nope"], EXIT_FAILURE, "unknown policy 'nope'"),
        (
            ["bench", "--suite", "smoke", "--policies", "straight", "--episodes-per-scenario", "9"],
            EXIT_FAILURE,
            "has only 2 seeds",
        ),
        (["scenarios", "validate", "missing.toml"], EXIT_FAILURE, "no such scenario file"),
        (["scenarios", "show", "nope"], EXIT_FAILURE, "unknown scenario"),
        (["frobnicate"], EXIT_USAGE, "invalid choice"),
    ],
)
def test_bad_arguments_fail_clearly(args, code, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    try:
        result = main(args)
    except SystemExit as error:  # argparse's usage errors
        result = error.code
    assert result == code
    assert message in capsys.readouterr().err


def test_suites_and_policies_listings(capsys):
    assert main(["suites"]) == 0
    text = capsys.readouterr().out
    assert "standard@1" in text and "paper@1" in text and "circle_swap_16" in text
    assert main(["policies"]) == 0
    text = capsys.readouterr().out
    for name in ("panel", "panel-paper", "orca", "apf", "straight", "PATH.zip"):
        assert name in text

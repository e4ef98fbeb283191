"""Scenarios: validation names the offending field, TOML round trips, the built-in library."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from panelnav.envs import (
    Arena,
    ConstantVelocity,
    MovingObstacle,
    RobotSpec,
    Scenario,
    ScenarioError,
    Waypoints,
    clutter,
    list_scenarios,
    load_scenario,
    read_scenario_file,
    save_scenario,
)
from panelnav.envs.clutter import random_clutter
from panelnav.envs.geometry import polygons_overlap, signed_area
from panelnav.envs.scenario_io import dumps_scenario, loads_scenario, scenario_to_dict
from panelnav.envs.scenario_library import BUILTINS, circle_swap
from panelnav.envs.world import STATIC, World, convex_parts


def _valid_document() -> dict[str, Any]:
    """A small hand-written scenario document with every section present."""
    return {
        "name": "hand_written",
        "description": "two robots, a box, a shuttle",
        "physics_dt": 0.01,
        "control_dt": 0.1,
        "time_limit": 30.0,
        "goal_tolerance": 0.05,
        "arena": {"x_min": -3.0, "y_min": -2.0, "x_max": 3.0, "y_max": 2.0, "walled": True},
        "robots": [
            {"start": [-2.0, -1.0], "goal": [2.0, 1.0], "heading": 0.0},
            {"start": [-2.0, 1.0], "goal": [2.0, -1.0], "length": 0.3, "width": 0.2},
        ],
        "static_obstacles": [{"vertices": [[-0.3, -0.3], [0.3, -0.3], [0.3, 0.3], [-0.3, 0.3]]}],
        "moving_obstacles": [
            {
                "shape": [[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]],
                "motion": {
                    "kind": "waypoints",
                    "times": [0.0, 5.0, 10.0],
                    "points": [[0.0, -1.5], [1.0, -1.5], [0.0, -1.5]],
                    "loop": True,
                },
            },
            {
                "shape": [[-0.1, -0.1], [0.1, -0.1], [0.0, 0.1]],
                "motion": {
                    "kind": "constant_velocity",
                    "start": [-1.0, 1.6],
                    "velocity": [0.05, 0.0],
                    "start_time": 1.0,
                    "stop_time": 20.0,
                },
            },
        ],
    }


def _error_path(document: dict[str, Any]) -> str:
    with pytest.raises(ScenarioError) as caught:
        loads_scenario(_dump(document))
    return caught.value.path


def _dump(document: dict[str, Any]) -> str:
    import tomli_w

    return tomli_w.dumps(document)


def test_the_valid_document_loads() -> None:
    scenario = loads_scenario(_dump(_valid_document()))
    assert scenario.n_robots == 2
    assert scenario.substeps == 10
    assert isinstance(scenario.moving_obstacles[0].motion, Waypoints)
    assert isinstance(scenario.moving_obstacles[1].motion, ConstantVelocity)


def _without(path: tuple, key: str) -> dict[str, Any]:
    document = _valid_document()
    table = document
    for part in path:
        table = table[part]
    del table[key]
    return document


def _with(path: tuple, key: str, value: Any) -> dict[str, Any]:
    document = _valid_document()
    table = document
    for part in path:
        table = table[part]
    table[key] = value
    return document


@pytest.mark.parametrize(
    ("document", "field"),
    [
        (_without((), "name"), "name"),
        (_without((), "arena"), "arena"),
        (_without((), "robots"), "robots"),
        (_without(("arena",), "x_max"), "arena.x_max"),
        (_without(("robots", 1), "goal"), "robots[1].goal"),
        (_without(("robots", 0), "start"), "robots[0].start"),
        (_without(("static_obstacles", 0), "vertices"), "static_obstacles[0].vertices"),
        (_without(("moving_obstacles", 0), "motion"), "moving_obstacles[0].motion"),
        (_without(("moving_obstacles", 0, "motion"), "times"), "moving_obstacles[0].motion.times"),
        (
            _without(("moving_obstacles", 1, "motion"), "velocity"),
            "moving_obstacles[1].motion.velocity",
        ),
    ],
    ids=lambda v: v if isinstance(v, str) else "",
)
def test_a_missing_key_is_named(document: dict[str, Any], field: str) -> None:
    assert _error_path(document) == field


@pytest.mark.parametrize(
    ("document", "field"),
    [
        (_with((), "gravity", 9.81), "gravity"),
        (_with(("arena",), "z_max", 1.0), "arena.z_max"),
        (_with(("robots", 0), "colour", "red"), "robots[0].colour"),
        (_with(("static_obstacles", 0), "height", 1.0), "static_obstacles[0].height"),
        (_with(("moving_obstacles", 0), "rotation", 0.1), "moving_obstacles[0].rotation"),
        (_with(("moving_obstacles", 1, "motion"), "loop", True), "moving_obstacles[1].motion.loop"),
    ],
    ids=lambda v: v if isinstance(v, str) else "",
)
def test_an_unknown_key_is_named(document: dict[str, Any], field: str) -> None:
    assert _error_path(document) == field


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(
    ("path", "key", "field"),
    [
        ((), "physics_dt", "physics_dt"),
        ((), "time_limit", "time_limit"),
        (("arena",), "y_min", "arena.y_min"),
        (("robots", 0), "heading", "robots[0].heading"),
        (("robots", 1), "max_speed", "robots[1].max_speed"),
        (("robots", 1), "length", "robots[1].length"),
    ],
)
def test_non_finite_numbers_are_named(path: tuple, key: str, field: str, bad: float) -> None:
    assert _error_path(_with(path, key, bad)) == field


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_coordinates_are_named(bad: float) -> None:
    document = _valid_document()
    document["robots"][1]["goal"] = [2.0, bad]
    assert _error_path(document) == "robots[1].goal[1]"
    document = _valid_document()
    document["static_obstacles"][0]["vertices"][2] = [bad, 0.3]
    assert _error_path(document) == "static_obstacles[0].vertices[2][0]"
    document = _valid_document()
    document["moving_obstacles"][0]["motion"]["points"][1] = [bad, 0.0]
    assert _error_path(document) == "moving_obstacles[0].motion.points[1][0]"


def test_a_nan_stop_time_is_named() -> None:
    document = _valid_document()
    document["moving_obstacles"][1]["motion"]["stop_time"] = math.nan
    assert _error_path(document) == "moving_obstacles[1].motion.stop_time"


@pytest.mark.parametrize(
    ("vertices", "what"),
    [
        ([[0.0, 0.0], [0.3, 0.0]], "at least 3 vertices"),
        ([[0.0, 0.0]], "at least 3 vertices"),
        ([[0.0, 0.0], [0.3, 0.0], [0.6, 0.0]], "zero area"),
        ([[0.0, 0.0], [0.4, 0.4], [0.4, 0.0], [0.0, 0.8]], "not simple"),  # a bow tie
        ([[0.0, 0.0], [0.4, 0.0], [0.4, 0.4], [0.4, 0.4], [0.0, 0.4]], "not simple"),  # repeat
    ],
)
def test_bad_static_polygons_are_named(vertices: list, what: str) -> None:
    document = _valid_document()
    document["static_obstacles"].append({"vertices": vertices})
    with pytest.raises(ScenarioError, match=what) as caught:
        loads_scenario(_dump(document))
    assert caught.value.path == "static_obstacles[1]"


def test_a_bad_moving_shape_is_named() -> None:
    document = _valid_document()
    document["moving_obstacles"][1]["shape"] = [[0.0, 0.0], [0.1, 0.1], [0.1, 0.0], [0.0, 0.1]]
    assert _error_path(document) == "moving_obstacles[1].shape"


@pytest.mark.parametrize("kind", ["teleport", None, 3])
def test_an_unknown_motion_kind_is_named(kind: Any) -> None:
    document = _valid_document()
    if kind is None:
        del document["moving_obstacles"][0]["motion"]["kind"]
    else:
        document["moving_obstacles"][0]["motion"]["kind"] = kind
    with pytest.raises(ScenarioError, match="constant_velocity") as caught:
        loads_scenario(_dump(document))
    assert caught.value.path == "moving_obstacles[0].motion.kind"


def test_waypoint_schedules_are_checked() -> None:
    document = _valid_document()
    document["moving_obstacles"][0]["motion"]["times"] = [0.0, 5.0, 5.0]
    assert _error_path(document) == "moving_obstacles[0].motion.times"
    document = _valid_document()
    document["moving_obstacles"][0]["motion"]["points"] = [[0.0, -1.5]]
    assert _error_path(document) == "moving_obstacles[0].motion.points"
    document = _valid_document()
    document["moving_obstacles"][1]["motion"]["stop_time"] = 0.5
    assert _error_path(document) == "moving_obstacles[1].motion.stop_time"


@pytest.mark.parametrize(
    ("physics_dt", "control_dt"), [(0.01, 0.105), (0.03, 0.1), (0.2, 0.1), (0.01, -0.1)]
)
def test_control_dt_must_be_a_whole_multiple_of_physics_dt(
    physics_dt: float, control_dt: float
) -> None:
    document = _with((), "physics_dt", physics_dt)
    document["control_dt"] = control_dt
    assert _error_path(document) == "control_dt"


def test_control_dt_multiples_that_round_badly_in_binary_are_accepted() -> None:
    document = _with((), "physics_dt", 0.005)
    document["control_dt"] = 0.035
    assert loads_scenario(_dump(document)).substeps == 7


def test_non_positive_sizes_and_limits_are_named() -> None:
    for key in ("length", "width", "max_speed", "max_turn_rate"):
        assert _error_path(_with(("robots", 0), key, 0.0)) == f"robots[0].{key}"
        assert _error_path(_with(("robots", 0), key, -1.0)) == f"robots[0].{key}"
    assert _error_path(_with((), "goal_tolerance", 0.0)) == "goal_tolerance"


def test_wrong_types_are_named() -> None:
    assert _error_path(_with(("robots", 0), "start", "here")) == "robots[0].start"
    assert _error_path(_with(("robots", 0), "start", [1.0, 2.0, 3.0])) == "robots[0].start"
    assert _error_path(_with(("arena",), "walled", "yes")) == "arena.walled"
    assert _error_path(_with((), "robots", {"start": [0, 0]})) == "robots"
    assert _error_path(_with((), "arena", [1, 2, 3, 4])) == "arena"
    assert _error_path(_with((), "robots", [])) == "robots"
    assert _error_path(_with(("robots", 0), "heading", "north")) == "robots[0].heading"


def test_an_empty_arena_is_named() -> None:
    assert _error_path(_with(("arena",), "x_max", -3.0)) == "arena.x_max"
    assert _error_path(_with(("arena",), "y_max", -2.0)) == "arena.y_max"


@pytest.mark.parametrize(
    ("label", "point"),
    [
        ("start", [0.0, 0.0]),  # centre inside the box
        ("goal", [0.0, 0.0]),
        ("start", [0.38, 0.0]),  # centre outside, body overlapping the box's edge
        ("goal", [-0.39, 0.2]),
    ],
)
def test_a_robot_on_a_static_obstacle_is_named(label: str, point: list) -> None:
    document = _valid_document()
    document["robots"][0][label] = point
    with pytest.raises(ScenarioError, match="static_obstacles\\[0\\]") as caught:
        loads_scenario(_dump(document))
    assert caught.value.path == f"robots[0].{label}"


def test_a_robot_on_a_moving_obstacle_at_t0_is_named() -> None:
    document = _valid_document()
    document["robots"][1]["start"] = [0.05, -1.45]
    with pytest.raises(ScenarioError, match="moving_obstacles\\[0\\]") as caught:
        loads_scenario(_dump(document))
    assert caught.value.path == "robots[1].start"


def test_robots_overlapping_each_other_are_named() -> None:
    document = _valid_document()
    document["robots"][1]["start"] = [-1.9, -0.95]
    with pytest.raises(ScenarioError, match="robots\\[0\\]") as caught:
        loads_scenario(_dump(document))
    assert caught.value.path == "robots[1].start"
    document = _valid_document()
    document["robots"][1]["goal"] = [2.1, 1.05]
    with pytest.raises(ScenarioError, match="robots\\[0\\]") as caught:
        loads_scenario(_dump(document))
    assert caught.value.path == "robots[1].goal"


@pytest.mark.parametrize(
    ("label", "point"),
    [("start", [5.0, 0.0]), ("goal", [0.0, -2.5]), ("start", [2.95, 0.0]), ("goal", [0.0, 1.95])],
)
def test_a_robot_outside_the_arena_is_named(label: str, point: list) -> None:
    document = _valid_document()
    document["robots"][0][label] = point
    with pytest.raises(ScenarioError, match="outside the arena") as caught:
        loads_scenario(_dump(document))
    assert caught.value.path == f"robots[0].{label}"


def test_obstacles_outside_the_arena_are_named() -> None:
    document = _valid_document()
    document["static_obstacles"].append({"vertices": [[2.8, 1.8], [3.2, 1.8], [3.0, 2.2]]})
    assert _error_path(document) == "static_obstacles[1]"
    document = _valid_document()
    # The shuttle's script drives it through the right wall.
    document["moving_obstacles"][0]["motion"]["points"][1] = [4.0, -1.5]
    assert _error_path(document) == "moving_obstacles[0]"
    document = _valid_document()
    # Driving on forever at 0.2 m/s, it reaches the left wall within the 30 s time limit.
    document["moving_obstacles"][1]["motion"]["stop_time"] = math.inf
    document["moving_obstacles"][1]["motion"]["velocity"] = [-0.2, 0.0]
    assert _error_path(document) == "moving_obstacles[1]"


def test_invalid_toml_names_the_source_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("name = 'x'\narena = {x_min = \n")
    with pytest.raises(ScenarioError, match="invalid TOML") as caught:
        read_scenario_file(path)
    assert caught.value.path == str(path)
    with pytest.raises(ScenarioError, match="no such scenario file"):
        read_scenario_file(tmp_path / "missing.toml")


def test_python_construction_validates_too() -> None:
    arena = Arena(-1.0, -1.0, 1.0, 1.0)
    robot = RobotSpec(start=(-0.5, 0.0), goal=(0.5, 0.0))
    with pytest.raises(ScenarioError) as caught:
        Scenario(name="x", arena=arena, robots=(robot, RobotSpec(start=(0, 0), goal=(np.nan, 0))))
    assert caught.value.path == "robots[1].goal[0]"
    with pytest.raises(ScenarioError) as caught:
        Scenario(name="", arena=arena, robots=(robot,))
    assert caught.value.path == "name"
    with pytest.raises(ScenarioError) as caught:
        Scenario(name="x", arena=arena, robots=(robot,), moving_obstacles=("box",))
    assert caught.value.path == "moving_obstacles[0]"
    bad_motion = MovingObstacle(shape=((0, 0), (0.1, 0), (0, 0.1)), motion="spin")  # type: ignore[arg-type]
    with pytest.raises(ScenarioError) as caught:
        Scenario(name="x", arena=arena, robots=(robot,), moving_obstacles=(bad_motion,))
    assert caught.value.path == "moving_obstacles[0].motion"


def test_scenarios_are_immutable() -> None:
    scenario = circle_swap(n=3)
    with pytest.raises(AttributeError):
        scenario.name = "other"  # type: ignore[misc]
    with pytest.raises(AttributeError):
        scenario.robots[0].max_speed = 9.0  # type: ignore[misc]
    assert isinstance(scenario.robots, tuple)


# -- TOML round trip -----------------------------------------------------------------------


@pytest.mark.parametrize("name", list_scenarios())
def test_every_builtin_round_trips_through_a_toml_file(name: str, tmp_path: Path) -> None:
    scenario = load_scenario(name)
    path = save_scenario(scenario, tmp_path / f"{name}.toml")
    again = read_scenario_file(path)
    assert again == scenario
    assert scenario_to_dict(again) == scenario_to_dict(scenario)
    assert load_scenario(path) == scenario
    assert load_scenario(str(path)) == scenario


def test_round_trip_keeps_infinite_stop_times_and_float_bits() -> None:
    scenario = load_scenario("paper_example_2")
    assert math.isinf(scenario.moving_obstacles[0].motion.stop_time)
    again = loads_scenario(dumps_scenario(scenario))
    assert again == scenario
    assert again.moving_obstacles[0].motion.velocity == scenario.moving_obstacles[0].motion.velocity
    third = random_clutter(seed=11)
    assert loads_scenario(dumps_scenario(third)) == third


def test_the_hand_written_document_round_trips() -> None:
    scenario = loads_scenario(_dump(_valid_document()))
    assert loads_scenario(dumps_scenario(scenario)) == scenario


# -- the built-in library ------------------------------------------------------------------


def test_the_library_lists_every_issue_builtin() -> None:
    names = set(list_scenarios())
    assert {
        "paper_example_1",
        "paper_example_2",
        "paper_hardware",
        "circle_swap",
        "corridor_swap",
        "crossing",
        "doorway",
        "random_clutter",
    } <= names
    for name in names:
        assert load_scenario(name) == BUILTINS[name]()


def test_unknown_names_and_bad_parameters_are_errors() -> None:
    with pytest.raises(ScenarioError, match="unknown scenario"):
        load_scenario("circle_swop")
    with pytest.raises(ScenarioError, match="bad parameters"):
        load_scenario("circle_swap", robots=4)
    with pytest.raises(ScenarioError) as caught:
        load_scenario("circle_swap", n=0)
    assert caught.value.path == "n"
    with pytest.raises(ScenarioError):
        load_scenario(circle_swap(), n=4)
    with pytest.raises(ScenarioError):
        load_scenario(42)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("name", "params", "robots"),
    [
        ("circle_swap", {"n": 16}, 16),
        ("circle_swap", {"n": 1}, 1),
        ("circle_swap", {"n": 5, "radius": 1.0, "max_speed": 0.3}, 5),
        ("corridor_swap", {"n_per_side": 4}, 8),
        ("corridor_swap", {"n_per_side": 1, "corridor_width": 0.5}, 2),
        ("crossing", {"n_per_group": 3}, 12),
        ("doorway", {"n": 8, "door_width": 0.4}, 8),
        ("paper_example_1", {"gap": 0.6}, 3),
        ("paper_example_2", {"obstacle_speed_scale": 2.0}, 5),
        ("paper_hardware", {"passage_width": 0.8}, 2),
        ("random_clutter", {"n_robots": 8, "n_obstacles": 5, "n_moving": 2, "seed": 5}, 8),
        ("random_clutter", {"n_robots": 3, "n_obstacles": 0, "n_moving": 0, "seed": 1}, 3),
        ("open_single", {"distance": 3.0}, 1),
    ],
)
def test_builtin_parameters_work(name: str, params: dict, robots: int) -> None:
    scenario = load_scenario(name, **params)
    assert scenario.n_robots == robots
    World(scenario)  # the physics accepts it


def test_circle_swap_geometry() -> None:
    scenario = circle_swap(n=16, radius=3.0)
    starts = np.array([r.start for r in scenario.robots])
    goals = np.array([r.goal for r in scenario.robots])
    np.testing.assert_allclose(np.hypot(*starts.T), 3.0)
    np.testing.assert_allclose(goals, -starts, atol=1e-12)


def test_paper_example_2_moving_obstacle_and_hardware_dummy() -> None:
    mover = load_scenario("paper_example_2").moving_obstacles[0]
    np.testing.assert_allclose(mover.motion.position(10.0), [5.0 - 0.45, -1.5 + 0.30])
    dummy = load_scenario("paper_hardware").moving_obstacles[0]
    np.testing.assert_allclose(dummy.motion.position(27.0), [1.2, 0.0])
    np.testing.assert_allclose(dummy.motion.position(100.0), [1.2, 0.0])


# -- random clutter ------------------------------------------------------------------------


def test_random_clutter_is_reproducible_from_its_seed() -> None:
    assert random_clutter(seed=3) == random_clutter(seed=3)
    assert random_clutter(n_robots=6, n_moving=2, seed=9) == random_clutter(
        n_robots=6, n_moving=2, seed=9
    )
    assert random_clutter(seed=3) != random_clutter(seed=4)


@pytest.mark.parametrize("seed", [0, 1, 6, 7, 10])
def test_dense_clutter_draws_a_new_layout_when_one_runs_out_of_room(seed: int) -> None:
    # For these seeds the first layout of 8 robots, 8 obstacles and 2 lanes leaves no room for
    # a later robot; a layout drawn from a generator derived from the seed fits, the same one
    # every time, and keeps every promise of the generator.
    first = np.random.default_rng(seed)
    with pytest.raises(ScenarioError, match="could not place"):
        clutter._layout(first, 8, 8, 2, seed, 6.0, 0.2, clutter._MAX_TRIES)
    scenario = random_clutter(n_robots=8, n_obstacles=8, n_moving=2, seed=seed)
    assert scenario == random_clutter(n_robots=8, n_obstacles=8, n_moving=2, seed=seed)
    assert len(scenario.robots) == 8 and len(scenario.static_obstacles) == 8
    _check_clutter(scenario)


def test_clutter_that_cannot_fit_fails_quickly_and_names_the_item() -> None:
    with pytest.raises(ScenarioError, match=r"static_obstacles\[\d+\]: could not place"):
        random_clutter(n_robots=2, n_obstacles=40, n_moving=0, seed=0)
    with pytest.raises(ScenarioError, match="seed"):
        random_clutter(seed=-1)


def test_random_clutter_uses_no_global_random_state() -> None:
    np.random.seed(0)  # noqa: NPY002 - the legacy global state is what is being probed
    first = random_clutter(seed=1)
    np.random.seed(123)  # noqa: NPY002
    np.random.random(10)  # noqa: NPY002
    assert random_clutter(seed=1) == first


def _check_clutter(scenario: Scenario) -> None:
    """Independent checks of the feasibility the generator promises."""
    robots = scenario.robots
    goals = [r.footprint(at_goal=True) for r in robots]
    starts = [r.footprint() for r in robots]
    clearance = 2.0 * robots[0].circumradius
    for i, goal in enumerate(goals):
        for polygon in scenario.static_obstacles:
            assert not polygons_overlap(goal, np.asarray(polygon), clearance=clearance)
        for j in range(i):
            assert not polygons_overlap(goal, goals[j], clearance=clearance)
            assert not polygons_overlap(starts[i], starts[j])
        # A parked robot never blocks a moving obstacle's lane.
        for mover in scenario.moving_obstacles:
            for hull in mover.swept_hull(scenario.time_limit):
                assert not polygons_overlap(goal, hull)


def _clutter_for(seed: int) -> Scenario:
    """A mix of sizes: 1-8 robots, 0-6 static and 0-2 moving obstacles."""
    return random_clutter(n_robots=1 + seed % 8, n_obstacles=seed % 7, n_moving=seed % 3, seed=seed)


@pytest.mark.parametrize("seed", range(30))
def test_random_clutter_is_valid(seed: int) -> None:
    _check_clutter(_clutter_for(seed))


@pytest.mark.slow
def test_random_clutter_is_valid_over_hundreds_of_seeds() -> None:
    for seed in range(30, 400):
        _check_clutter(_clutter_for(seed))
    for seed in range(100):
        _check_clutter(random_clutter(seed=seed))


def test_random_clutter_reports_what_does_not_fit() -> None:
    with pytest.raises(ScenarioError) as caught:
        random_clutter(n_robots=2, n_obstacles=40, arena_size=3.0, seed=0)
    assert caught.value.path.startswith("static_obstacles[")
    with pytest.raises(ScenarioError) as caught:
        random_clutter(n_robots=0)
    assert caught.value.path == "n_robots"
    with pytest.raises(ScenarioError) as caught:
        random_clutter(n_moving=1.5)
    assert caught.value.path == "n_moving"


# -- non-convex obstacles ------------------------------------------------------------------


U_SHAPE = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (0.6, 1.0), (0.6, -0.6), (-0.6, -0.6))
U_SHAPE = (*U_SHAPE, (-0.6, 1.0), (-1.0, 1.0))


def _u_scenario(clockwise: bool = False) -> Scenario:
    shape = U_SHAPE[::-1] if clockwise else U_SHAPE
    return Scenario(
        name="u_trap",
        arena=Arena(-3.0, -3.0, 3.0, 3.0),
        # The robot starts inside the U's cavity: legal, it is free space.
        robots=(RobotSpec(start=(0.0, 0.2), goal=(0.0, 2.4)),),
        static_obstacles=(shape,),
    )


@pytest.mark.parametrize("clockwise", [False, True])
def test_a_non_convex_u_obstacle_is_accepted_and_decomposed(clockwise: bool) -> None:
    scenario = _u_scenario(clockwise)
    polygon = np.asarray(scenario.static_obstacles[0])
    assert polygon.shape == (8, 2)
    parts = convex_parts(polygon)
    assert len(parts) >= 3
    area = sum(abs(signed_area(p)) for p in parts)
    assert area == pytest.approx(2.0 * 2.0 - 1.2 * 1.6)
    world = World(scenario)
    statics = [s for s in world.space.shapes if s.collision_type == STATIC]
    assert len(statics) == len(parts)
    for shape in statics:
        vertices = np.array([tuple(v) for v in shape.get_vertices()])
        edges = np.roll(vertices, -1, axis=0) - vertices
        turns = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
        assert np.all(turns >= -1e-9), "each physics piece is convex"
    # The cavity is free: the robot in it is not touching anything, and cannot leave downward.
    world.set_commands(np.array([[0.0, -1.0]]))
    for _ in range(40):
        world.step()
    position = world.robot_state()[0][0]
    assert position[1] > -0.6
    assert world.max_penetration_m < 0.01


def test_a_robot_start_in_the_u_wall_is_rejected() -> None:
    with pytest.raises(ScenarioError) as caught:
        Scenario(
            name="u",
            arena=Arena(-3.0, -3.0, 3.0, 3.0),
            robots=(RobotSpec(start=(0.8, 0.0), goal=(0.0, 2.4)),),
            static_obstacles=(U_SHAPE,),
        )
    assert caught.value.path == "robots[0].start"


def test_deepcopy_of_a_scenario_is_equal() -> None:
    scenario = load_scenario("paper_example_2")
    assert copy.deepcopy(scenario) == scenario

"""Every metric against values computed by hand: on hand-built logs and on tiny scripted episodes
driven through the env and the harness's episode runner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panelnav.baselines import metrics as M
from panelnav.baselines.evaluate import run_episode
from panelnav.envs import nav_v0
from panelnav.envs.scenario import Arena, RobotSpec, Scenario

SQRT2 = math.sqrt(2.0)


def make_log(**overrides) -> M.EpisodeLog:
    """Two robots, two steps of 0.1 s. Robot 0 detours (0,0) -> (1,1) -> (2,0) and arrives at
    its goal (2,0) at t = 0.2 s; robot 1 drives (0,3) -> (0.5,3) -> (1,3) towards (4,3) and
    times out."""
    fields = dict(
        control_dt_s=0.1,
        times_s=np.array([0.0, 0.1, 0.2]),
        positions=np.array(
            [[[0.0, 0.0], [0.0, 3.0]], [[1.0, 1.0], [0.5, 3.0]], [[2.0, 0.0], [1.0, 3.0]]]
        ),
        headings=np.zeros((3, 2)),
        goals=np.array([[2.0, 0.0], [4.0, 3.0]]),
        actions=np.array([[[1.0, 0.0], [0.5, 0.0]], [[0.0, 1.0], [0.5, 0.0]]]),
        outcomes=("arrived", "timeout"),
        arrival_times_s=np.array([0.2, math.nan]),
        arrival_steps=np.array([2, -1]),
        contact_events=(
            M.ContactEvent(0, "robot", 0, 1),
            M.ContactEvent(1, "static", 1, 0),
            M.ContactEvent(1, "static", 1, 2),
            M.ContactEvent(1, "wall", 0, 3),
        ),
        planning_times_s=np.array([0.002, 0.004]),
        robot_gap_m=np.array([2.5, 1.9, 2.8]),
        obstacle_clearance_m=np.array([0.5, 0.3, 0.4]),
        wall_clearance_m=np.array([math.nan, math.nan, math.nan]),
    )
    fields.update(overrides)
    return M.EpisodeLog(**fields)


def test_registry_is_complete_and_documented():
    log = make_log()
    values = M.episode_metrics(log)
    assert list(values) == list(M.METRICS)
    for name, metric in M.METRICS.items():
        assert metric.definition, f"{name} has no definition"
        assert isinstance(values[name], float)
    assert set(M.HEADLINE_METRICS) <= set(M.METRICS)
    assert set(M.TIMING_METRICS) <= set(M.METRICS)
    text = M.definitions_markdown()
    assert all(f"`{name}`" in text for name in M.METRICS)


def test_hand_built_episode():
    m = M.episode_metrics(make_log())
    assert m["success"] == 0.0
    assert m["success_rate"] == 0.5
    assert m["clean_success"] == 0.0
    assert m["collision_free"] == 0.0
    assert m["contacts_robot"] == 1.0
    assert m["contacts_static"] == 2.0
    assert m["contacts_moving"] == 0.0
    assert m["contacts_wall"] == 1.0
    assert m["contacts_total"] == 4.0
    assert m["timeout"] == 1.0
    assert m["timeouts"] == 1.0
    assert m["removed"] == 0.0
    assert math.isnan(m["makespan_s"])  # robot 1 never arrived
    assert m["mean_time_to_goal_s"] == pytest.approx(0.2)
    # robot 0: path 2√2, straight line 2; robot 1 did not arrive (not in the ratio)
    assert m["path_length_ratio"] == pytest.approx(SQRT2)
    assert m["spl"] == pytest.approx((2.0 / (2.0 * SQRT2) + 0.0) / 2.0)
    # centre distances: 3, |(1,1)-(0.5,3)| = sqrt(4.25), |(2,0)-(1,3)| = sqrt(10)
    assert m["min_robot_separation_m"] == pytest.approx(math.sqrt(4.25))
    assert m["min_robot_gap_m"] == pytest.approx(1.9)
    assert m["min_obstacle_clearance_m"] == pytest.approx(0.3)
    assert math.isnan(m["min_wall_clearance_m"])
    assert m["planning_time_mean_s"] == pytest.approx(0.003)
    assert m["planning_time_max_s"] == pytest.approx(0.004)
    # robot 0: |(0,1) - (1,0)| = √2; robot 1: |(0.5,0) - (0.5,0)| = 0
    assert m["control_smoothness"] == pytest.approx(SQRT2 / 2.0)
    assert m["episode_time_s"] == pytest.approx(0.2)
    assert m["steps"] == 2.0
    robots = M.per_robot(make_log())
    assert robots["outcome"] == ["arrived", "timeout"]
    assert robots["path_length_m"] == pytest.approx([2 * SQRT2, 1.0])
    assert robots["straight_line_m"] == pytest.approx([2.0, 4.0])


def test_makespan_is_the_last_arrival_when_all_arrive():
    log = make_log(
        outcomes=("arrived", "arrived"),
        arrival_times_s=np.array([0.2, 0.1]),
        arrival_steps=np.array([2, 1]),
        contact_events=(),
    )
    m = M.episode_metrics(log)
    assert m["success"] == 1.0 and m["clean_success"] == 1.0 and m["collision_free"] == 1.0
    assert m["makespan_s"] == pytest.approx(0.2)
    assert m["mean_time_to_goal_s"] == pytest.approx(0.15)
    assert m["timeout"] == 0.0
    # robot 1's path ends at its arrival step 1: 0.5 m of a 4 m straight line
    assert M.path_lengths_m(log) == pytest.approx([2 * SQRT2, 0.5])
    assert m["spl"] == pytest.approx((1 / SQRT2 + 4.0 / 4.0) / 2.0)


def test_smoothness_skips_steps_without_an_action():
    actions = np.array([[[1.0, 0.0], [0.5, 0.0]], [[0.0, 1.0], [math.nan, math.nan]]])
    m = M.episode_metrics(make_log(actions=actions))
    assert m["control_smoothness"] == pytest.approx(SQRT2)  # only robot 0 acted twice


def test_single_robot_has_no_separation():
    log = make_log(
        positions=np.array([[[0.0, 0.0]], [[1.0, 1.0]], [[2.0, 0.0]]]),
        headings=np.zeros((3, 1)),
        goals=np.array([[2.0, 0.0]]),
        actions=np.array([[[1.0, 0.0]], [[0.0, 1.0]]]),
        outcomes=("arrived",),
        arrival_times_s=np.array([0.2]),
        arrival_steps=np.array([2]),
        contact_events=(),
        robot_gap_m=np.full(3, math.nan),
    )
    m = M.episode_metrics(log)
    assert math.isnan(m["min_robot_separation_m"]) and math.isnan(m["min_robot_gap_m"])
    assert m["success"] == 1.0 and m["makespan_s"] == pytest.approx(0.2)


# -- geometry of the clearance logs -----------------------------------------------------------


def square(cx: float, cy: float, half: float = 0.5) -> np.ndarray:
    return np.array(
        [
            [cx - half, cy - half],
            [cx + half, cy - half],
            [cx + half, cy + half],
            [cx - half, cy + half],
        ]
    )


def test_polygon_clearance_by_hand():
    body = square(0.0, 0.0)[None]
    assert M.polygon_clearance(body, [square(2.0, 0.0)])[0] == pytest.approx(1.0)
    # corner to corner: (0.5,0.5) to (1.5,1.5)
    assert M.polygon_clearance(body, [square(2.0, 2.0)])[0] == pytest.approx(SQRT2)
    assert M.polygon_clearance(body, [square(0.8, 0.0)])[0] == 0.0  # overlapping
    assert M.polygon_clearance(body, [square(0.0, 0.0, 3.0)])[0] == 0.0  # body inside
    assert M.polygon_clearance(body, [square(0.0, 0.0, 0.1)])[0] == 0.0  # obstacle inside body
    triangle = np.array([[3.0, -1.0], [4.0, 0.0], [3.0, 1.0]])
    assert M.polygon_clearance(body, [triangle])[0] == pytest.approx(2.5)
    assert M.polygon_clearance(body, [])[0] == math.inf
    # two bodies against the nearest of two obstacles
    bodies = np.stack([square(0.0, 0.0), square(0.0, 5.0)])
    got = M.polygon_clearance(bodies, [square(2.0, 0.0), square(0.0, 7.5)])
    assert got == pytest.approx([1.0, 1.5])


def test_polygon_clearance_in_the_notch_of_a_non_convex_obstacle():
    # a U opening to -x; the body sits inside the notch: 0.3 m from the inner walls
    cup = np.array(
        [
            [-1.0, -1.0],
            [1.0, -1.0],
            [1.0, 1.0],
            [-1.0, 1.0],
            [-1.0, 0.8],
            [0.8, 0.8],
            [0.8, -0.8],
            [-1.0, -0.8],
        ]
    )
    body = square(0.0, 0.0)[None]
    assert M.polygon_clearance(body, [cup])[0] == pytest.approx(0.3)
    assert M.polygon_clearance(square(0.0, 0.9, 0.05)[None], [cup])[0] == 0.0  # in the wall


def test_robot_gap_and_wall_clearance_by_hand():
    bodies = np.stack([square(0.0, 0.0), square(1.6, 0.0), square(10.0, 0.0)])
    positions = np.array([[0.0, 0.0], [1.6, 0.0], [10.0, 0.0]])
    sizes = np.ones((3, 2))
    assert M.robot_gap(bodies, positions, sizes) == pytest.approx(0.6)
    assert math.isnan(M.robot_gap(bodies[:1], positions[:1], sizes[:1]))
    assert M.wall_clearance(bodies[:2], (-1.0, -2.0, 3.0, 2.0)) == pytest.approx(0.5)


# -- aggregation ------------------------------------------------------------------------------


def test_wilson_interval_known_values():
    low, high = M.wilson_interval(8, 10)
    assert (low, high) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert M.wilson_interval(0, 5)[0] == 0.0 and M.wilson_interval(5, 5)[1] == 1.0
    assert all(math.isnan(v) for v in M.wilson_interval(0, 0))


def test_t_interval_known_values():
    low, high = M.t_interval(np.array([1.0, 2.0, 3.0]))
    half = 4.302652729911275 * 1.0 / math.sqrt(3.0)  # t(0.975, 2) * s / sqrt(n)
    assert (low, high) == pytest.approx((2.0 - half, 2.0 + half))
    assert all(math.isnan(v) for v in M.t_interval(np.array([1.0])))


def test_aggregate_groups_drops_nan_and_picks_the_interval():
    rows = [
        {"policy": "a", "success": 1.0, "makespan_s": 10.0},
        {"policy": "a", "success": 0.0, "makespan_s": math.nan},
        {"policy": "a", "success": 1.0, "makespan_s": 14.0},
        {"policy": "b", "success": 1.0, "makespan_s": 5.0},
    ]
    groups = M.aggregate(rows, by=("policy",), metrics=("success", "makespan_s"))
    assert [key["policy"] for key, _ in groups] == ["a", "b"]
    a = groups[0][1]
    assert a["success"].mean == pytest.approx(2 / 3) and a["success"].n == 3
    assert (a["success"].low, a["success"].high) == pytest.approx(M.wilson_interval(2, 3))
    assert a["makespan_s"].mean == pytest.approx(12.0) and a["makespan_s"].n == 2
    low, high = M.t_interval(np.array([10.0, 14.0]))  # 12 ± 25.4: clipped at 0 s
    assert (a["makespan_s"].low, a["makespan_s"].high) == pytest.approx((max(0.0, low), high))
    b = groups[1][1]
    assert b["makespan_s"].format() == "5"  # one episode: no interval
    assert M.estimate([math.nan]).format() == "–"


# -- scripted episodes in the env --------------------------------------------------------------


class Scripted:
    """Plays fixed world-frame unit-velocity actions from a function of (step, agent index)."""

    name = "scripted"

    def __init__(self, action_of) -> None:
        self.action_of = action_of
        self.step = 0

    def reset(self, seed=None) -> None:
        self.step = 0

    def act(self, env, observations=None):
        base = env.unwrapped
        out = {
            a: np.asarray(self.action_of(self.step, base.possible_agents.index(a)), np.float32)
            for a in env.agents
        }
        self.step += 1
        return out


class Waypoints:
    """Drives one holonomic robot through waypoints at full speed (unit actions)."""

    name = "waypoints"

    def __init__(self, points) -> None:
        self.points = [np.asarray(p, dtype=float) for p in points]

    def reset(self, seed=None) -> None:
        self.target = 0

    def act(self, env, observations=None):
        snapshot = env.unwrapped.snapshot()
        position, speed, dt = snapshot.positions[0], snapshot.max_speeds[0], snapshot.control_dt_s
        while (
            self.target < len(self.points) - 1
            and np.linalg.norm(self.points[self.target] - position) < 0.02
        ):
            self.target += 1
        offset = self.points[self.target] - position
        distance = float(np.linalg.norm(offset))
        step = min(1.0, distance / (speed * dt))
        return {env.agents[0]: (offset / max(distance, 1e-9) * step).astype(np.float32)}


def one_robot_scenario(walled: bool, time_limit: float = 30.0) -> Scenario:
    return Scenario(
        name="one_robot",
        arena=Arena(-2.0, -2.0, 2.0, 2.0, walled=walled),
        robots=(RobotSpec(start=(-1.0, 0.0), goal=(1.0, 0.0), max_speed=0.5),),
        time_limit=time_limit,
    )


def test_robot_driven_into_a_wall_twice_counts_two_wall_events():
    # full speed to -x for 5 s (reaches the wall at x = -2 after ~1.8 s and keeps pushing),
    # back off for 1 s, push again: two contact events, however long each lasts
    def action(step, i):
        return (-1.0, 0.0) if step < 50 or step >= 60 else (1.0, 0.0)

    env = nav_v0.parallel_env(scenario=one_robot_scenario(walled=True, time_limit=9.0))
    record = run_episode(env, Scripted(action), seed=0)
    m = record.metrics
    assert m["contacts_wall"] == 2.0
    assert m["contacts_total"] == 2.0 and m["contacts_static"] == 0.0
    assert m["timeout"] == 1.0 and m["timeouts"] == 1.0 and m["success"] == 0.0
    assert math.isnan(m["makespan_s"]) and math.isnan(m["mean_time_to_goal_s"])
    assert m["min_wall_clearance_m"] == pytest.approx(0.0, abs=0.005)
    assert math.isnan(m["min_obstacle_clearance_m"])  # no obstacles in this arena
    assert m["steps"] == 90 and m["episode_time_s"] == pytest.approx(9.0)
    assert {e.kind for e in record.log.contact_events} == {"wall"}
    assert all(e.other == 3 for e in record.log.contact_events)  # the left wall
    # the action flips from -1 to +1 and back: two changes of 2 in 89 step pairs
    assert m["control_smoothness"] == pytest.approx(4.0 / 89.0)


def test_a_robot_pair_in_contact_counts_once():
    scenario = Scenario(
        name="pair",
        arena=Arena(-2.0, -1.0, 2.0, 1.0, walled=True),
        robots=(
            RobotSpec(start=(-0.5, 0.0), goal=(-1.5, 0.6), max_speed=0.5),
            RobotSpec(start=(0.5, 0.0), goal=(1.5, 0.6), max_speed=0.5),
        ),
        time_limit=4.0,
    )

    def action(step, i):  # robot 0 pushes into robot 1, which holds still
        return (1.0, 0.0) if i == 0 else (0.0, 0.0)

    env = nav_v0.parallel_env(scenario=scenario)
    record = run_episode(env, Scripted(action), seed=0)
    assert record.metrics["contacts_robot"] == 1.0
    (event,) = [e for e in record.log.contact_events if e.kind == "robot"]
    assert (event.robot, event.other) == (0, 1)
    assert record.metrics["min_robot_gap_m"] == pytest.approx(0.0, abs=0.005)
    # both face +x, so touching end to end puts their centres one body length (0.2 m) apart
    assert record.metrics["min_robot_separation_m"] == pytest.approx(0.2, abs=0.01)


def test_known_detour_gives_path_ratio_and_spl():
    # (-1, 0) -> (0, 1) -> (1, 0): a detour of 2√2 m for a 2 m straight line
    env = nav_v0.parallel_env(scenario=one_robot_scenario(walled=False))
    record = run_episode(env, Waypoints([(0.0, 1.0), (1.0, 0.0)]), seed=0)
    m = record.metrics
    assert m["success"] == 1.0 and m["clean_success"] == 1.0
    assert m["path_length_ratio"] == pytest.approx(SQRT2, rel=0.02)
    assert m["spl"] == pytest.approx(1.0 / SQRT2, rel=0.02)
    # makespan is the arrival time the env reported, on the last step of the episode
    assert m["makespan_s"] == pytest.approx(record.log.times_s[-1])
    assert m["makespan_s"] == pytest.approx(2 * SQRT2 / 0.5, abs=0.5)  # 5.66 s at 0.5 m/s
    assert m["mean_time_to_goal_s"] == m["makespan_s"]
    assert record.robots["outcome"] == ["arrived"]


def test_straight_run_has_unit_path_ratio():
    env = nav_v0.parallel_env(scenario=one_robot_scenario(walled=False))
    record = run_episode(env, Waypoints([(1.0, 0.0)]), seed=0)
    m = record.metrics
    # arrival within the 5 cm goal tolerance can make the path slightly shorter than 2 m
    assert m["path_length_ratio"] == pytest.approx(1.0, abs=0.03)
    assert m["spl"] == pytest.approx(1.0, abs=0.03)
    assert m["makespan_s"] == pytest.approx(2.0 / 0.5, abs=0.3)


def test_intervals_are_clipped_to_the_metric_range():
    rows = [
        {"policy": "a", "success_rate": v, "contacts_total": c}
        for v, c in ((1.0, 0.0), (0.2, 9.0), (1.0, 0.0))
    ]
    ((_, estimates),) = M.aggregate(
        rows, by=("policy",), metrics=("success_rate", "contacts_total")
    )
    raw = M.t_interval(np.array([1.0, 0.2, 1.0]))
    assert raw[1] > 1.0 and raw[0] < 0.2
    assert estimates["success_rate"].high == 1.0
    assert estimates["success_rate"].low == max(0.0, raw[0])
    assert estimates["contacts_total"].low == 0.0  # counts cannot be negative

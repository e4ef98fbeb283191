"""The nav_v0 PettingZoo environment: API conformance, determinism, errors, rewards, sensing."""

from __future__ import annotations

import copy
import gc
import math
import pickle
import tracemalloc
import weakref
from typing import Any

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from panelnav.envs import Arena, RobotSpec, Scenario, list_scenarios, nav_v0
from panelnav.envs.nav_env import NavParallelEnv
from panelnav.envs.rewards import CONTACT_KINDS, TERMS, RewardWeights, reward_matrix, reward_rows
from panelnav.envs.sensors import nearest_neighbours, segments_from_polygons
from panelnav.envs.snapshot import rectangle_corners

DYNAMICS = ["holonomic", "unicycle"]


def _box_scenario(
    robots: tuple[RobotSpec, ...],
    size: tuple[float, float] = (4.0, 2.0),
    static: tuple = (),
    **options: Any,
) -> Scenario:
    half_x, half_y = 0.5 * size[0], 0.5 * size[1]
    return Scenario(
        name="box",
        arena=Arena(-half_x, -half_y, half_x, half_y),
        robots=robots,
        static_obstacles=static,
        **options,
    )


def _rollout(env: NavParallelEnv, seed: int, steps: int) -> list:
    """Reset with ``seed``, then ``steps`` steps of actions from the agents' seeded spaces."""
    record: list = [env.reset(seed=seed)]
    for _ in range(steps):
        if not env.agents:
            record.append(env.reset(seed=seed + len(record)))
            continue
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        record.append((actions, env.step(actions), env.state()))
    return record


def _assert_identical(first: Any, second: Any, path: str = "") -> None:
    """Bit-for-bit equality of nested dicts, lists, tuples, arrays and floats."""
    assert type(first) is type(second), path
    if isinstance(first, dict):
        assert list(first) == list(second), path
        for key in first:
            _assert_identical(first[key], second[key], f"{path}.{key}")
    elif isinstance(first, list | tuple):
        assert len(first) == len(second), path
        for i, (a, b) in enumerate(zip(first, second, strict=True)):
            _assert_identical(a, b, f"{path}[{i}]")
    elif isinstance(first, np.ndarray):
        assert first.dtype == second.dtype and first.shape == second.shape, path
        assert first.tobytes() == second.tobytes(), path
    elif isinstance(first, float):
        assert first == second or (math.isnan(first) and math.isnan(second)), path
        assert math.copysign(1.0, first) == math.copysign(1.0, second), path
    else:
        assert first == second, path


# -- PettingZoo conformance -------------------------------------------------------------------


@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("scenario", list_scenarios())
@pytest.mark.filterwarnings("ignore:reset. nav_v0 has no reset options")
def test_parallel_api(scenario: str, dynamics: str) -> None:
    env = nav_v0.parallel_env(scenario=scenario, dynamics=dynamics, time_limit=2.0)
    parallel_api_test(env, num_cycles=25)


@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("scenario", list_scenarios())
def test_parallel_seed(scenario: str, dynamics: str) -> None:
    parallel_seed_test(
        lambda: nav_v0.parallel_env(scenario=scenario, dynamics=dynamics, time_limit=2.0),
        num_cycles=20,
    )


@pytest.mark.filterwarnings("ignore:reset. nav_v0 has no reset options")
@pytest.mark.parametrize("dynamics", DYNAMICS)
def test_aec_api(dynamics: str) -> None:
    api_test(nav_v0.env(scenario="paper_example_1", dynamics=dynamics, time_limit=3.0), 40)


def test_the_versioned_module_exports_the_pettingzoo_trio() -> None:
    assert nav_v0.raw_env is NavParallelEnv
    env = nav_v0.env(scenario="doorway")
    env.reset(seed=0)
    assert env.unwrapped.possible_agents == [f"robot_{i}" for i in range(4)]


# -- determinism --------------------------------------------------------------------------


@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize(
    ("scenario", "params"),
    [
        ("random_clutter", {"n_robots": 5, "n_moving": 2, "seed": 4}),
        ("paper_example_2", {}),
        ("doorway", {}),
    ],
)
def test_two_envs_with_one_seed_roll_out_bit_identically(
    scenario: str, params: dict, dynamics: str
) -> None:
    def make() -> NavParallelEnv:
        return nav_v0.parallel_env(
            scenario=scenario, scenario_params=params, dynamics=dynamics, time_limit=8.0
        )

    first, second = _rollout(make(), 11, 200), _rollout(make(), 11, 200)
    _assert_identical(first, second)
    # The run covered resets (8 s episodes) and contact-rich steps.
    assert sum(len(r) == 2 for r in first) >= 2
    other = _rollout(make(), 12, 20)
    assert any(
        a[1][0]["robot_0"].tobytes() != b[1][0]["robot_0"].tobytes()
        for a, b in zip(first[1:20], other[1:20], strict=True)
        if len(a) == 3 and len(b) == 3
    )


@pytest.mark.parametrize("clone", ["pickle", "deepcopy"])
@pytest.mark.parametrize("dynamics", DYNAMICS)
def test_a_live_env_copies_and_both_continue_identically(clone: str, dynamics: str) -> None:
    env = nav_v0.parallel_env(
        scenario="random_clutter",
        scenario_params={"n_robots": 4, "n_moving": 2, "seed": 2},
        dynamics=dynamics,
    )
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(40):
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    twin = pickle.loads(pickle.dumps(env)) if clone == "pickle" else copy.deepcopy(env)
    assert twin.world is not env.world
    for _ in range(60):
        actions = {a: rng.uniform(-1, 1, 2) for a in env.agents}
        _assert_identical(env.step(actions), twin.step(copy.deepcopy(actions)))
    _assert_identical(env.state(), twin.state())
    # The twin is independent: stepping one does not move the other.
    before = twin.state().copy()
    env.step({a: np.ones(2) for a in env.agents})
    assert np.array_equal(twin.state(), before)


def test_reset_without_a_seed_continues_the_env_rng() -> None:
    env = nav_v0.parallel_env(scenario="random_clutter", randomize_scenario=True)
    env.reset(seed=3)
    layouts = set()
    for _ in range(3):
        env.reset()
        layouts.add(env.scenario.robots[0].start)
    assert len(layouts) == 3


# -- rendering ----------------------------------------------------------------------------


@pytest.mark.parametrize("scenario", ["paper_example_2", "crossing"])
def test_rgb_array_frames_render_headless(scenario: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = nav_v0.parallel_env(
        scenario=scenario, render_mode="rgb_array", render_size=320, render_lidar=True
    )
    env.reset(seed=0)
    first = env.render()
    for _ in range(3):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    frame = env.render()
    assert isinstance(frame, np.ndarray)
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[1:] == (320, 3)
    assert frame.shape == first.shape
    assert frame.std() > 0
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        nav_v0.parallel_env(scenario=scenario).render()


# -- bad input ----------------------------------------------------------------------------


def _live_env(**options: Any) -> NavParallelEnv:
    env = nav_v0.parallel_env(scenario="doorway", **options)
    env.reset(seed=0)
    return env


def _actions(env: NavParallelEnv, **overrides: Any) -> dict:
    actions = {a: np.zeros(2, dtype=np.float32) for a in env.agents}
    actions.update(overrides)
    return actions


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (np.array([np.nan, 0.0]), "robot_2.*finite"),
        (np.array([0.0, np.inf]), "robot_2.*finite"),
        (np.zeros(3), "robot_2.*shape"),
        (np.zeros((1, 2)), "robot_2.*shape"),
        (0.5, "robot_2.*shape"),
        ("fast", "robot_2.*numeric"),
        (None, "robot_2"),
    ],
)
def test_a_bad_action_names_the_agent(bad: Any, message: str) -> None:
    env = _live_env()
    with pytest.raises(ValueError, match=message):
        env.step(_actions(env, robot_2=bad))


def test_action_dict_errors() -> None:
    env = _live_env()
    with pytest.raises(ValueError, match="unknown agent 'robot_9'"):
        env.step(_actions(env, robot_9=np.zeros(2)))
    actions = _actions(env)
    del actions["robot_1"]
    with pytest.raises(ValueError, match=r"missing.*robot_1"):
        env.step(actions)
    with pytest.raises(TypeError, match="dict"):
        env.step([np.zeros(2)] * 4)  # type: ignore[arg-type]
    with pytest.raises(KeyError, match="robot_7"):
        env.observation_space("robot_7")
    with pytest.raises(KeyError, match="robot_7"):
        env.action_space("robot_7")
    with pytest.warns(UserWarning, match="difficulty"):
        env.reset(options={"difficulty": 3})
    with pytest.raises(TypeError, match="options"):
        env.reset(options=3)  # type: ignore[arg-type]


def test_an_action_for_a_finished_agent_is_an_error() -> None:
    env = _arrival_env()
    env.reset(seed=0)
    while "robot_0" in env.agents:
        env.step({a: _toward_goal(env, a) for a in env.agents})
    with pytest.raises(ValueError, match=r"robot_0.*not active"):
        env.step({"robot_0": np.zeros(2), "robot_1": np.zeros(2)})
    while env.agents:
        env.step({a: np.zeros(2) for a in env.agents})
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_out_of_box_actions_are_clipped() -> None:
    first, second = _live_env(), _live_env()
    first.step(_actions(first, robot_0=np.array([7.0, -3.0])))
    second.step(_actions(second, robot_0=np.array([1.0, -1.0])))
    assert np.array_equal(first.state(), second.state())


@pytest.mark.parametrize(
    ("options", "error", "message"),
    [
        ({"lidar_ray": 16}, TypeError, "lidar_ray"),
        ({"dynamics": "tank"}, ValueError, "dynamics"),
        ({"lidar_rays": 0}, ValueError, "lidar_rays"),
        ({"lidar_rays": 8.0}, ValueError, "lidar_rays"),
        ({"lidar_range": -1.0}, ValueError, "lidar_range"),
        ({"lidar_range": math.nan}, ValueError, "lidar_range"),
        ({"n_neighbours": -1}, ValueError, "n_neighbours"),
        ({"neighbour_range": 0}, ValueError, "neighbour_range"),
        ({"collision": "bounce"}, ValueError, "collision"),
        ({"time_limit": 0.0}, ValueError, "time_limit"),
        ({"time_limit": math.inf}, ValueError, "time_limit"),
        ({"render_mode": "ansi"}, ValueError, "render_mode"),
        ({"render_size": 10}, ValueError, "render_size"),
        ({"render_lidar": "yes"}, ValueError, "render_lidar"),
        ({"reward_weights": {"progres": 1.0}}, ValueError, "reward_weights"),
        ({"reward_weights": {"arrival": math.nan}}, ValueError, "reward_weights.arrival"),
        ({"reward_weights": 3}, ValueError, "reward_weights"),
        ({"scenario": 7}, ValueError, "scenario"),
        ({"scenario": "nowhere"}, ValueError, "unknown scenario"),
        ({"scenario_params": [1, 2]}, ValueError, "scenario_params"),
        ({"scenario_params": {"n": 0}, "scenario": "circle_swap"}, ValueError, "n"),
        ({"randomize_scenario": 1}, ValueError, "randomize_scenario"),
    ],
)
def test_every_bad_option_is_an_error_naming_it(
    options: dict, error: type[Exception], message: str
) -> None:
    with pytest.raises(error, match=message):
        nav_v0.parallel_env(**options)


def test_randomize_scenario_misuse_is_an_error() -> None:
    with pytest.raises(ValueError, match=r"randomize_scenario.*seed"):
        nav_v0.parallel_env(scenario="doorway", randomize_scenario=True)
    with pytest.raises(ValueError, match="randomize_scenario"):
        nav_v0.parallel_env(
            scenario=_box_scenario((RobotSpec(start=(0, 0), goal=(1, 0)),)),
            randomize_scenario=True,
        )


# -- soak ---------------------------------------------------------------------------------


def _space_census(env: NavParallelEnv) -> tuple[int, int, int]:
    space = env.world.space
    return len(space.bodies), len(space.shapes), len(space.constraints)


@pytest.mark.parametrize("dynamics", DYNAMICS)
def test_random_action_soak_has_no_nan_and_no_leaks(dynamics: str) -> None:
    env = nav_v0.parallel_env(
        scenario="random_clutter",
        scenario_params={"n_robots": 4, "n_moving": 2},
        dynamics=dynamics,
        time_limit=2.0,
    )
    env.reset(seed=0)
    census = _space_census(env)
    rng = np.random.default_rng(0)

    def episodes(count: int) -> None:
        for episode in range(count):
            observations, _ = env.reset(seed=episode)
            assert _space_census(env) == census
            while env.agents:
                # Full-scale actions, sometimes far outside the box (clipped).
                actions = {a: rng.uniform(-3, 3, 2) for a in env.agents}
                observations, rewards, _, _, infos = env.step(actions)
                for agent, observation in observations.items():
                    assert np.all(np.isfinite(observation))
                    assert env.observation_space(agent).contains(observation)
                    assert math.isfinite(rewards[agent])
                    assert all(math.isfinite(v) for v in infos[agent]["reward_terms"].values())
                assert np.all(np.isfinite(env.state()))

    episodes(20)  # the soak proper; also warms caches and allocator pools
    gc.collect()
    tracemalloc.start()
    episodes(2)
    gc.collect()
    baseline, _ = tracemalloc.get_traced_memory()
    episodes(8)
    gc.collect()
    after, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert after - baseline < 128 * 1024, f"memory grew by {after - baseline} bytes"
    assert env.world.max_penetration_m < 0.01


def test_reset_rebuilds_the_space_and_frees_the_old_one() -> None:
    env = _live_env()
    space = weakref.ref(env.world.space)
    world = weakref.ref(env.world)
    bodies = [weakref.ref(b) for b in env.world.space.bodies]
    env.step(_actions(env))
    env.reset(seed=0)
    assert env.world.space is not space()
    gc.collect()
    assert space() is None and world() is None
    assert all(b() is None for b in bodies)


# -- lidar through the observation --------------------------------------------------------


def _slices(env: NavParallelEnv) -> dict[str, slice]:
    return env._observer.layout.slices


def test_lidar_ranges_to_the_walls_of_a_box() -> None:
    scenario = _box_scenario((RobotSpec(start=(0.5, 0.2), goal=(1.5, 0.6)),))
    env = nav_v0.parallel_env(scenario=scenario, lidar_rays=8, lidar_range=5.0)
    observations, _ = env.reset(seed=0)
    lidar = observations["robot_0"][_slices(env)["lidar"]]
    # Arena [-2, 2] x [-1, 1]; the robot at (0.5, 0.2) faces +x; rays every 45 degrees CCW.
    east, north, west, south = 1.5, 0.8, 2.5, 1.2
    expected = [
        east,
        min(east, north) * math.sqrt(2),
        north,
        min(west, north) * math.sqrt(2),
        west,
        min(west, south) * math.sqrt(2),
        south,
        min(east, south) * math.sqrt(2),
    ]
    np.testing.assert_allclose(lidar, expected, rtol=1e-6)


def test_lidar_turns_with_a_unicycle_and_is_capped_at_its_range() -> None:
    heading = math.radians(30.0)
    scenario = _box_scenario((RobotSpec(start=(0.0, 0.0), goal=(1.5, 0.6), heading=heading),))
    env = nav_v0.parallel_env(scenario=scenario, dynamics="unicycle", lidar_rays=4, lidar_range=1.5)
    observations, _ = env.reset(seed=0)
    lidar = observations["robot_0"][_slices(env)["lidar"]]
    # Ray 0 at 30 degrees hits x = 2 at 2/cos 30 = 2.31 > 1.5 (capped); ray 1 at 120 degrees hits
    # y = 1 at 1/sin 120 = 1.155; ray 2 at 210 degrees is capped; ray 3 at 300 degrees hits y = -1.
    np.testing.assert_allclose(
        lidar,
        [1.5, 1 / math.sin(math.radians(120)), 1.5, 1 / math.sin(math.radians(60))],
        rtol=1e-6,
    )


def test_lidar_sees_robots_and_obstacles_but_not_itself() -> None:
    robots = (
        RobotSpec(start=(-1.0, 0.0), goal=(-1.0, 0.7)),
        RobotSpec(start=(0.0, 0.0), goal=(0.0, 0.7), length=0.2, width=0.2),
    )
    obstacle = ((-1.2, -0.6), (-0.8, -0.6), (-0.8, -0.4), (-1.2, -0.4))
    env = nav_v0.parallel_env(
        scenario=_box_scenario(robots, static=(obstacle,)), lidar_rays=4, lidar_range=5.0
    )
    observations, _ = env.reset(seed=0)
    first = observations["robot_0"][_slices(env)["lidar"]]
    second = observations["robot_1"][_slices(env)["lidar"]]
    # robot_0 at (-1, 0): east to robot_1's west face at x = -0.1; north wall; west wall; the
    # obstacle's top face at y = -0.4.
    np.testing.assert_allclose(first, [0.9, 1.0, 1.0, 0.4], rtol=1e-6)
    # robot_1 at (0, 0): east wall; north wall; robot_0's east face at x = -0.9; south wall.
    np.testing.assert_allclose(second, [2.0, 1.0, 0.9, 1.0], rtol=1e-6)


@pytest.mark.parametrize("dynamics", DYNAMICS)
def test_observations_agree_with_the_public_sensor_functions(dynamics: str) -> None:
    # The env computes lidar and neighbours with the sensors' internal kernels; the public
    # functions on the same world state give the same values.
    env = nav_v0.parallel_env(
        scenario="random_clutter",
        scenario_params={"n_robots": 4, "n_moving": 2, "seed": 1},
        dynamics=dynamics,
        n_neighbours=5,
        neighbour_range=2.0,
    )
    observations, _ = env.reset(seed=3)
    n, k, s = len(env.possible_agents), 5, _slices(env)
    space = env.observation_space("robot_0")
    rng = np.random.default_rng(0)
    for _ in range(25):
        world = env.world
        positions, headings, velocities, _ = world.robot_state()
        moving, _ = world.moving_state()
        bodies = list(rectangle_corners(positions, headings, world.sizes))
        polygons = [*world.static_polygons, *world.wall_polygons, *moving, *bodies]
        owners = [-1] * (len(polygons) - n) + list(range(n))
        owner = np.repeat(owners, [len(p) for p in polygons])
        ranges = env.lidar.scan(
            positions, headings, *segments_from_polygons(polygons), owner, np.arange(n)
        )
        neighbours = nearest_neighbours(
            positions, velocities, headings, np.ones(n, dtype=bool), k, 2.0
        )
        slots = np.concatenate([*neighbours[:2], neighbours[2][..., None]], axis=-1)
        slots = slots.reshape(n, 5 * k).astype(np.float32)
        for i, agent in enumerate(env.possible_agents):
            if agent not in observations:
                continue
            observation = observations[agent]
            np.testing.assert_allclose(observation[s["lidar"]], ranges[i], rtol=1e-6, atol=1e-6)
            expected = np.clip(slots[i], space.low[s["neighbours"]], space.high[s["neighbours"]])
            assert observation[s["neighbours"]].tobytes() == expected.tobytes()
        if not env.agents:
            break
        observations, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})


def test_the_observation_layout() -> None:
    robots = (
        RobotSpec(start=(-1.0, 0.0), goal=(1.0, 0.5), max_speed=0.2),
        RobotSpec(start=(0.5, 0.0), goal=(0.5, 0.7)),
    )
    env = nav_v0.parallel_env(scenario=_box_scenario(robots), lidar_rays=6, n_neighbours=3)
    observations, _ = env.reset(seed=0)
    s = _slices(env)
    first = observations["robot_0"]
    assert first.shape == (6 + 6 + 15,) and first.dtype == np.float32
    np.testing.assert_allclose(first[s["goal"]], [2.0, 0.5])
    np.testing.assert_allclose(first[s["heading"]], [1.0, 0.0])
    neighbours = first[s["neighbours"]].reshape(3, 5)
    np.testing.assert_allclose(neighbours[0], [1.5, 0.0, 0.0, 0.0, 1.0])
    assert np.all(neighbours[1:] == 0.0)
    observations, *_ = env.step({"robot_0": np.array([1.0, 0.0]), "robot_1": np.zeros(2)})
    np.testing.assert_allclose(observations["robot_0"][s["velocity"]], [0.2, 0.0], atol=1e-5)


def test_observation_spaces_are_stable_objects() -> None:
    env = nav_v0.parallel_env(scenario="random_clutter", randomize_scenario=True)
    spaces = {a: env.observation_space(a) for a in env.possible_agents}
    actions = {a: env.action_space(a) for a in env.possible_agents}
    for seed in range(3):
        observations, _ = env.reset(seed=seed)
        for agent in env.possible_agents:
            assert env.observation_space(agent) is spaces[agent]
            assert env.action_space(agent) is actions[agent]
            assert spaces[agent].contains(observations[agent])


def test_state_matches_its_space() -> None:
    for scenario in ("paper_example_2", "doorway"):
        env = nav_v0.parallel_env(scenario=scenario)
        env.reset(seed=0)
        env.step({a: env.action_space(a).sample() for a in env.agents})
        state = env.state()
        assert state.shape == env.state_space.shape
        assert state.dtype == env.state_space.dtype
        assert env.state_space.contains(state)


# -- rewards, arrival, truncation ---------------------------------------------------------


def _arrival_env(**options: Any) -> NavParallelEnv:
    robots = (
        RobotSpec(start=(-1.0, 0.5), goal=(-0.4, 0.5), max_speed=0.2),
        RobotSpec(start=(-1.0, -0.5), goal=(1.5, -0.5), max_speed=0.2),
    )
    return nav_v0.parallel_env(scenario=_box_scenario(robots), **options)


def _toward_goal(env: NavParallelEnv, agent: str) -> np.ndarray:
    snapshot = env.snapshot()
    i = env.possible_agents.index(agent)
    offset = snapshot.goals[i] - snapshot.positions[i]
    distance = float(np.hypot(*offset))
    step = snapshot.max_speeds[i] * snapshot.control_dt_s
    return offset / distance * min(1.0, distance / step)


def test_reward_terms_sum_to_the_reward_and_behave() -> None:
    weights = RewardWeights(progress=2.0, arrival=7.0, time_per_s=-0.5)
    env = _arrival_env(reward_weights=weights)
    env.reset(seed=0)
    arrivals = 0
    for step in range(40):
        actions = {a: _toward_goal(env, a) for a in env.agents}
        if "robot_1" in actions and step < 5:
            actions["robot_1"] = -actions["robot_1"]  # away from its goal first
        _, rewards, terminations, _, infos = env.step(actions)
        for agent, reward in rewards.items():
            terms = infos[agent]["reward_terms"]
            assert list(terms) == list(TERMS)
            assert reward == sum(terms.values())
            assert terms["time"] == pytest.approx(-0.5 * 0.1)
            assert all(
                terms[f"collision_{k}"] == 0.0 for k in ("robot", "static", "moving", "wall")
            )
            # Full speed (after the first step's acceleration) is 0.02 m of progress per step.
            if agent == "robot_1" and 1 <= step < 5:
                assert terms["progress"] == pytest.approx(-2.0 * 0.2 * 0.1, rel=1e-3)
            elif agent == "robot_1" and step > 6:
                assert terms["progress"] == pytest.approx(2.0 * 0.2 * 0.1, rel=1e-3)
            arrivals += terms["arrival"] == 7.0
            assert terms["arrival"] in (0.0, 7.0)
            assert (terms["arrival"] == 7.0) == terminations[agent]
    assert arrivals == 1, "robot_0 arrives once and earns the bonus exactly once"


@pytest.mark.parametrize(
    "weights",
    [
        RewardWeights(),
        RewardWeights(arrival=-5, collision_robot=-1, collision_static=2, collision_wall=-3),
        RewardWeights(progress=-0.5, arrival=-5.0, collision_moving=-1.5, time_per_s=0.0),
        RewardWeights(progress=2, arrival=0, time_per_s=-1),
    ],
)
def test_reward_rows_equal_the_reward_matrix(weights: RewardWeights) -> None:
    # The env's plain-float reward terms are the documented array ones, bit for bit (signed
    # zeros and integer weights included).
    rng = np.random.default_rng(6)
    for n in (1, 3, 10):
        before = rng.uniform(0.0, 5.0, n)
        after = np.where(rng.uniform(size=n) < 0.3, before, before - rng.uniform(-0.1, 0.1, n))
        arrived, active = rng.uniform(size=n) < 0.3, rng.uniform(size=n) < 0.7
        in_contact = rng.uniform(size=(len(CONTACT_KINDS), n)) < 0.3
        matrix = reward_matrix(weights, before, after, arrived, in_contact, active, 0.1)
        rows = reward_rows(
            weights,
            before.tolist(),
            after.tolist(),
            arrived.tolist(),
            [tuple(flags) for flags in in_contact.T.tolist()],
            active.tolist(),
            0.1,
        )
        _assert_identical(rows, [tuple(column) for column in matrix.T.tolist()])


def test_pushing_into_a_wall_costs_the_wall_penalty() -> None:
    robots = (RobotSpec(start=(1.8, 0.0), goal=(-1.0, 0.0), max_speed=0.2),)
    weights = RewardWeights(collision_wall=-3.0)
    env = nav_v0.parallel_env(scenario=_box_scenario(robots), reward_weights=weights)
    env.reset(seed=0)
    touched = 0
    for _ in range(20):
        _, rewards, _, _, infos = env.step({"robot_0": np.array([1.0, 0.0])})
        info = infos["robot_0"]
        if info["contacts"]:
            assert info["contacts"] == [("wall", 1)]
            assert info["reward_terms"]["collision_wall"] == -3.0
            touched += 1
        else:
            assert info["reward_terms"]["collision_wall"] == 0.0
        assert rewards["robot_0"] == sum(info["reward_terms"].values())
    assert touched >= 15
    began = [i for i in range(1) if info["new_contacts"]]
    assert began == []  # the contact began on an earlier step and is still held


def test_robot_contacts_are_listed_for_both_robots() -> None:
    robots = (
        RobotSpec(start=(-0.3, 0.0), goal=(-1.5, 0.0), max_speed=0.2),
        RobotSpec(start=(0.3, 0.0), goal=(1.5, 0.0), max_speed=0.2),
    )
    env = nav_v0.parallel_env(scenario=_box_scenario(robots))
    env.reset(seed=0)
    new = {"robot_0": [], "robot_1": []}
    for _ in range(15):
        _, _, _, _, infos = env.step(
            {"robot_0": np.array([1.0, 0]), "robot_1": np.array([-1.0, 0])}
        )
        for agent in new:
            new[agent] += infos[agent]["new_contacts"]
    assert infos["robot_0"]["contacts"] == [("robot", 1)]
    assert infos["robot_1"]["contacts"] == [("robot", 0)]
    assert infos["robot_0"]["reward_terms"]["collision_robot"] == -1.0
    assert new == {"robot_0": [("robot", 1)], "robot_1": [("robot", 0)]}


def test_arrival_terminates_and_parks_the_robot() -> None:
    env = _arrival_env()
    env.reset(seed=0)
    finished_at = None
    for step in range(40):
        actions = {a: _toward_goal(env, a) for a in env.agents}
        _, _, terminations, truncations, infos = env.step(actions)
        if terminations.get("robot_0"):
            finished_at = step
            assert infos["robot_0"]["arrived"] is True
            assert infos["robot_0"]["distance_to_goal"] <= env.scenario.goal_tolerance
            assert truncations["robot_0"] is False
            assert env.agents == ["robot_1"]
            break
    assert finished_at is not None
    arrived = env.snapshot()
    assert not arrived.active[0] and arrived.arrived[0]
    env.step({"robot_1": np.array([0.0, 1.0])})  # it brakes within a substep
    parked = env.snapshot()
    np.testing.assert_allclose(parked.positions[0], arrived.positions[0], atol=0.005)
    for _ in range(10):
        env.step({"robot_1": np.array([0.0, 1.0])})
    later = env.snapshot()
    np.testing.assert_allclose(later.positions[0], parked.positions[0], atol=1e-9)
    assert env.world.robot_bodies[0] in env.world.space.bodies  # still in the world


@pytest.mark.parametrize("time_limit", [0.5, 2.0])
def test_truncation_at_the_time_limit(time_limit: float) -> None:
    env = nav_v0.parallel_env(scenario="doorway", time_limit=time_limit)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        _, _, terminations, truncations, infos = env.step(_actions(env))
        steps += 1
    assert steps == round(time_limit / 0.1)
    assert all(truncations.values()) and not any(terminations.values())
    assert infos["robot_0"]["time_s"] == pytest.approx(time_limit)


def test_collision_terminate_mode() -> None:
    robots = (
        RobotSpec(start=(1.8, 0.0), goal=(-1.0, 0.0), max_speed=0.2),
        RobotSpec(start=(-1.0, 0.5), goal=(1.0, 0.5), max_speed=0.2),
    )
    env = nav_v0.parallel_env(scenario=_box_scenario(robots), collision="terminate")
    env.reset(seed=0)
    for _ in range(10):
        if "robot_0" not in env.agents:
            break
        _, _, terminations, _, infos = env.step(
            {"robot_0": np.array([1.0, 0.0]), "robot_1": np.zeros(2)}
        )
    assert terminations["robot_0"] is True
    assert infos["robot_0"]["contacts"] == [("wall", 1)]
    assert infos["robot_0"]["arrived"] is False
    assert env.agents == ["robot_1"]
    snapshot = env.snapshot()
    assert not snapshot.active[0] and not snapshot.arrived[0]


def test_infos_carry_every_documented_key() -> None:
    env = _live_env()
    _, infos = env.reset(seed=0)
    assert set(infos["robot_0"]) == {"distance_to_goal", "time_s"}
    *_, infos = env.step(_actions(env))
    assert set(infos["robot_0"]) == {
        "reward_terms",
        "contacts",
        "new_contacts",
        "distance_to_goal",
        "arrived",
        "time_s",
    }


# -- randomized layouts -------------------------------------------------------------------


def test_randomize_scenario_gives_new_layouts_reproducibly() -> None:
    def layouts(seed: int) -> list:
        env = nav_v0.parallel_env(
            scenario="random_clutter", scenario_params={"n_robots": 3}, randomize_scenario=True
        )
        found = []
        for episode in range(3):
            env.reset(seed=seed + episode)
            found.append(env.scenario)
        env.reset(seed=seed)
        found.append(env.scenario)
        return found

    first, second = layouts(0), layouts(0)
    assert first == second
    assert len({s.robots[0].start for s in first[:3]}) == 3
    assert first[3] == first[0]
    assert all(s.n_robots == 3 for s in first)

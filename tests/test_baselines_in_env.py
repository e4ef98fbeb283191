"""The baselines in the environment, through the harness: every policy runs; ORCA swaps two
robots without contact; the potential field is trapped by a concave obstacle that the panel
method gets round; learned (stable-baselines3) models load and act."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panelnav.baselines.evaluate import evaluate
from panelnav.baselines.policies import (
    POLICIES,
    PolicyError,
    SB3Policy,
    detect_sb3_algorithm,
    make_policy,
    policy_available,
)
from panelnav.baselines.suites import SUITES, ScenarioEntry, Suite
from panelnav.envs.scenario import Arena, RobotSpec, Scenario
from panelnav.envs.scenario_io import save_scenario

DYNAMICS = ("holonomic", "unicycle")


def require(name: str) -> None:
    ok, why = policy_available(name)
    if not ok:
        pytest.skip(f"policy {name!r} is not available: {why}")


@pytest.mark.parametrize("name", sorted(POLICIES))
@pytest.mark.parametrize("dynamics", DYNAMICS)
def test_every_policy_runs_through_the_harness(name, dynamics):
    require(name)
    suite = SUITES["smoke"].first_seeds(1)
    result = evaluate(
        [name], suite, dynamics=[dynamics], progress=False, env_options={"time_limit": 6.0}
    )
    assert [r.scenario for r in result.records] == ["open_single", "circle_swap_2"]
    for record in result.records:
        assert record.policy == name and record.dynamics == dynamics
        actions = record.log.actions[np.isfinite(record.log.actions)]
        assert actions.size and np.all(np.abs(actions) <= 1.0)
        assert record.metrics["planning_time_mean_s"] > 0.0
        assert record.log.n_steps > 0


def test_unknown_policy_is_a_clear_error():
    with pytest.raises(PolicyError, match="unknown policy 'teleport'"):
        make_policy("teleport")
    with pytest.raises(PolicyError, match="no such model file"):
        make_policy("ppo:does/not/exist.zip")


# -- ORCA: a head-on swap in open space --------------------------------------------------------


def head_on_swap() -> Scenario:
    return Scenario(
        name="head_on_swap",
        description="two robots exchange places head on, no obstacles, no walls",
        arena=Arena(-2.0, -1.5, 2.0, 1.5, walled=False),
        robots=(
            RobotSpec(start=(-1.2, 0.0), goal=(1.2, 0.0), heading=0.0, max_speed=0.2),
            RobotSpec(start=(1.2, 0.0), goal=(-1.2, 0.0), heading=math.pi, max_speed=0.2),
        ),
        time_limit=40.0,
    )


@pytest.mark.parametrize("dynamics", DYNAMICS)
def test_orca_swaps_two_robots_without_contact(dynamics, tmp_path):
    require("orca")
    path = save_scenario(head_on_swap(), tmp_path / "head_on_swap.toml")
    suite = Suite.from_files("swap", [path], seeds=(0, 1, 2))
    result = evaluate(["orca"], suite, dynamics=[dynamics], progress=False)
    for record in result.records:
        m = record.metrics
        assert m["success"] == 1.0, f"seed {record.seed}: {record.robots['outcome']}"
        assert m["contacts_total"] == 0.0, f"seed {record.seed}: {record.log.contact_events}"
        assert m["min_robot_gap_m"] > 0.0
        # they really passed each other: each ended on the other's side
        assert record.log.positions[-1, 0, 0] > 1.0 > -1.0 > record.log.positions[-1, 1, 0]


# -- APF against the panel method at a concave obstacle ----------------------------------------

CUP = (
    (-0.4, -1.0),
    (0.6, -1.0),
    (0.6, 1.0),
    (-0.4, 1.0),
    (-0.4, 0.8),
    (0.4, 0.8),
    (0.4, -0.8),
    (-0.4, -0.8),
)
"""A U-shaped obstacle on the straight line from start to goal, opening towards the start."""


def concave_trap() -> Scenario:
    return Scenario(
        name="concave_trap",
        description="a U-shaped obstacle between start and goal, opening towards the robot",
        arena=Arena(-3.0, -2.0, 3.0, 2.0, walled=False),
        robots=(RobotSpec(start=(-2.0, 0.0), goal=(2.0, 0.0), max_speed=0.2, max_turn_rate=1.5),),
        static_obstacles=(CUP,),
        time_limit=80.0,
    )


@pytest.mark.parametrize("dynamics", DYNAMICS)
def test_apf_is_trapped_in_a_concave_obstacle_where_the_panel_method_is_not(dynamics, tmp_path):
    require("apf")
    require("panel")
    path = save_scenario(concave_trap(), tmp_path / "concave_trap.toml")
    suite = Suite.from_files("trap", [path], seeds=(0,))
    result = evaluate(["apf", "panel"], suite, dynamics=[dynamics], progress=False)
    apf, panel = result.records
    # The attraction pulls the robot into the cup and the cup's walls push back: a local
    # minimum of the potential inside the cup, where it stays until the time limit.
    assert apf.metrics["success"] == 0.0 and apf.metrics["timeout"] == 1.0
    x, y = apf.log.positions[-1, 0]
    assert -0.4 < x < 0.4 and abs(y) < 0.8, f"APF ended at {(x, y)}, outside the cup"
    speed = np.linalg.norm(apf.log.positions[-1, 0] - apf.log.positions[-51, 0]) / 5.0
    assert speed < 0.01, "APF should be stuck, not still moving"
    # The harmonic field has no local minimum: the panel method goes round the cup.
    assert panel.metrics["success"] == 1.0, panel.robots["outcome"]
    assert panel.metrics["contacts_total"] == 0.0, panel.log.contact_events


# -- learned models ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sb3_models(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO, SAC

    import panelnav.envs  # noqa: F401  (registers panelnav/Nav-v0)

    folder = tmp_path_factory.mktemp("models")
    env = gym.make("panelnav/Nav-v0", scenario="open_single")
    PPO("MlpPolicy", env, n_steps=16, batch_size=16, seed=0, device="cpu").save(folder / "ppo")
    SAC("MlpPolicy", env, buffer_size=100, seed=0, device="cpu").save(folder / "sac_agent")
    env.close()
    return {"ppo": folder / "ppo.zip", "sac": folder / "sac_agent.zip"}


def test_sb3_algorithm_is_read_from_the_file(sb3_models, tmp_path):
    assert detect_sb3_algorithm(sb3_models["ppo"]) == "ppo"
    assert detect_sb3_algorithm(sb3_models["sac"]) == "sac"
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"not a zip")
    with pytest.raises(PolicyError, match="not a stable-baselines3 model"):
        make_policy(str(junk))


def test_sb3_models_act_through_the_harness(sb3_models):
    suite = Suite("learned", 1, (ScenarioEntry("open_single"),), seeds=(0,))
    specs = [str(sb3_models["ppo"]), f"sac:{sb3_models['sac']}"]
    first = evaluate(specs, suite, progress=False, env_options={"time_limit": 3.0})
    again = evaluate(specs, suite, progress=False, env_options={"time_limit": 3.0})
    assert [r.policy for r in first.records] == ["ppo", "sac_agent"]
    for a, b in zip(first.records, again.records, strict=True):
        assert a.log.n_steps == 30
        assert np.array_equal(a.log.actions, b.log.actions)  # deterministic actions
        assert np.all(np.abs(a.log.actions) <= 1.0)


def test_sb3_policy_acts_for_every_live_robot(sb3_models):
    from panelnav.envs import nav_v0

    policy = make_policy(str(sb3_models["ppo"]))
    assert isinstance(policy, SB3Policy) and policy.algo == "ppo"
    env = nav_v0.parallel_env(scenario="circle_swap", scenario_params={"n": 3, "radius": 0.8})
    observations, _ = env.reset(seed=0)
    policy.reset(0)
    actions = policy.act(env, observations)
    assert sorted(actions) == sorted(env.agents)
    batch = np.stack([observations[a] for a in env.agents])
    expected, _ = policy.model.predict(batch, deterministic=True)
    assert np.allclose(np.stack([actions[a] for a in env.agents]), expected)
    with pytest.raises(ValueError, match="needs the env's observations"):
        policy.act(env, None)

"""The single-robot Gymnasium view ``panelnav/Nav-v0``: both env checkers, other robots' policy."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import panelnav.envs  # noqa: F401  (registers panelnav/Nav-v0)
from panelnav.envs.gym_env import SingleRobotNavEnv, hold_still
from panelnav.envs.nav_env import NavParallelEnv

SCENARIOS = [
    ("open_single", {}),
    ("doorway", {}),
    ("random_clutter", {"scenario_params": {"n_robots": 3, "n_moving": 1}}),
]


def _toward_goals(env: NavParallelEnv, agents: list[str]) -> dict[str, np.ndarray]:
    """A scripted policy for the other robots: straight at their goals."""
    snapshot = env.snapshot()
    actions = {}
    for agent in agents:
        i = env.possible_agents.index(agent)
        offset = snapshot.goals[i] - snapshot.positions[i]
        actions[agent] = (offset / max(np.hypot(*offset), 1e-9)).astype(np.float32)
    return actions


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
@pytest.mark.parametrize(("scenario", "options"), SCENARIOS)
def test_gymnasium_check_env(scenario: str, options: dict, dynamics: str) -> None:
    env = gym.make("panelnav/Nav-v0", scenario=scenario, dynamics=dynamics, **options)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker reports problems as warnings
        gym_check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("others", ["hold_still", "toward_goals"])
@pytest.mark.parametrize(("scenario", "options"), SCENARIOS)
def test_stable_baselines3_check_env(scenario: str, options: dict, others: str) -> None:
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    policy = hold_still if others == "hold_still" else _toward_goals
    env = gym.make("panelnav/Nav-v0", scenario=scenario, others_policy=policy, **options)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(env.unwrapped, warn=True)
    env.close()


def test_the_registered_env_is_the_single_robot_view() -> None:
    env = gym.make("panelnav/Nav-v0", scenario="doorway", agent=2)
    inner = env.unwrapped
    assert isinstance(inner, SingleRobotNavEnv)
    assert inner.agent == "robot_2"
    observation, info = env.reset(seed=0)
    assert env.observation_space.contains(observation)
    assert inner.observation_space is inner.parallel.observation_space("robot_2")
    assert set(info) == {"distance_to_goal", "time_s"}


def test_other_robots_hold_still_by_default() -> None:
    env = SingleRobotNavEnv(scenario="doorway")
    env.reset(seed=0)
    start = env.parallel.snapshot().positions.copy()
    for _ in range(10):
        env.step(np.array([1.0, 0.0], dtype=np.float32))
    now = env.parallel.snapshot().positions
    np.testing.assert_allclose(now[1:], start[1:], atol=1e-9)
    assert now[0, 0] > start[0, 0] + 0.1


def test_a_custom_others_policy_drives_the_others() -> None:
    calls = []

    def policy(parallel: NavParallelEnv, agents: list[str]) -> dict[str, np.ndarray]:
        calls.append(list(agents))
        return _toward_goals(parallel, agents)

    env = SingleRobotNavEnv(scenario="doorway", agent=1, others_policy=policy)
    env.reset(seed=0)
    start = env.parallel.snapshot()
    for _ in range(10):
        env.step(np.zeros(2, dtype=np.float32))
    now = env.parallel.snapshot()
    assert calls[0] == ["robot_0", "robot_2", "robot_3"]
    np.testing.assert_allclose(now.positions[1], start.positions[1], atol=1e-9)
    before = np.hypot(*(start.goals - start.positions)[[0, 2, 3]].T)
    after = np.hypot(*(now.goals - now.positions)[[0, 2, 3]].T)
    assert np.all(after < before - 0.1)


def test_an_episode_ends_when_the_controlled_robot_arrives() -> None:
    env = SingleRobotNavEnv(scenario="open_single")
    env.reset(seed=0)
    for _ in range(200):
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["arrived"] is True
    assert reward > 5.0  # the arrival bonus


def test_truncation_comes_from_the_time_limit() -> None:
    env = SingleRobotNavEnv(scenario="open_single", time_limit=1.0)
    env.reset(seed=0)
    ends = []
    for _ in range(10):
        _, _, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        ends.append((terminated, truncated))
    assert ends == [(False, False)] * 9 + [(False, True)]


@pytest.mark.parametrize("agent", [-1, 4, 1.0, "robot_0", True])
def test_a_bad_agent_index_is_an_error(agent: object) -> None:
    with pytest.raises(ValueError, match="agent"):
        SingleRobotNavEnv(scenario="doorway", agent=agent)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="agent"):
        gym.make("panelnav/Nav-v0", scenario="doorway", agent=agent)


def test_options_reach_the_parallel_env() -> None:
    env = SingleRobotNavEnv(scenario="open_single", lidar_rays=12, n_neighbours=0)
    assert env.observation_space.shape == (6 + 12,)
    with pytest.raises(TypeError, match="lidar_ray"):
        SingleRobotNavEnv(scenario="open_single", lidar_ray=12)


def test_rgb_array_rendering(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gym.make("panelnav/Nav-v0", scenario="open_single", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env.close()

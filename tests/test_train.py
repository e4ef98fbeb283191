"""Learned baselines: the parameter-sharing VecEnv, PPO/BC training, residual policies, reloads.

The slow tests really train (about 4 minutes on 2 cores in total); the rest run in seconds.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")

from pettingzoo.utils import BaseParallelWrapper

from panelnav.baselines.evaluate import run_episode
from panelnav.baselines.metrics import TIMING_METRICS
from panelnav.baselines.residual import (
    ResidualParallelEnv,
    ResidualPolicy,
    compose_action,
    is_residual_model,
    make_reference,
    model_metadata,
)
from panelnav.baselines.train import PRESETS, Args, load_policy, train
from panelnav.baselines.train_cli import add_train_parser, args_from_namespace
from panelnav.baselines.vec_env import SharedPolicyVecEnv
from panelnav.envs import nav_v0

OPEN_ARENA_RANDOM = {
    "scenario": "random_clutter",
    "scenario_params": {
        "n_robots": 1,
        "n_obstacles": 0,
        "n_moving": 0,
        "arena_size": 4.0,
        "max_speed": 0.5,
    },
    "randomize_scenario": True,
}
"""One robot, an empty 4 m arena, a new start and goal on every reset (for BC generalisation)."""


def goal_seeking_actions(observations: np.ndarray) -> np.ndarray:
    """Holonomic actions straight at the goal, from (m, obs_dim) observations (the goal is in
    the robot frame, the heading's cos and sin at columns 4 and 5)."""
    goal = observations[:, :2]
    cos, sin = observations[:, 4], observations[:, 5]
    world = np.stack([cos * goal[:, 0] - sin * goal[:, 1], sin * goal[:, 0] + cos * goal[:, 1]], 1)
    norm = np.linalg.norm(world, axis=1, keepdims=True)
    return (world / np.maximum(norm, 1e-9) * np.minimum(1.0, norm / 0.3)).astype(np.float32)


class Recorder(BaseParallelWrapper):
    """Keeps the latest observations the env returned, per agent, and each finished robot's
    last observation."""

    def __init__(self, env: Any, registry: list[Recorder]) -> None:
        super().__init__(env)
        self.index = len(registry)
        self.episode = -1
        self.latest: dict[str, np.ndarray] = {}
        self.last_rewards: dict[str, float] = {}
        self.final: dict[tuple[int, str], np.ndarray] = {}
        """(episode, agent) -> the observation the robot finished with."""
        registry.append(self)

    def reset(self, seed: int | None = None, options: dict | None = None) -> Any:
        observations, infos = self.env.reset(seed=seed, options=options)
        self.episode += 1
        self.latest = {a: np.array(o) for a, o in observations.items()}
        return observations, infos

    def step(self, actions: dict) -> Any:
        result = self.env.step(actions)
        self.latest.update({a: np.array(o) for a, o in result[0].items()})
        self.last_rewards = dict(result[1])
        for agent in result[0]:
            if result[2][agent] or result[3][agent]:
                self.final[(self.episode, agent)] = np.array(result[0][agent])
        return result


# -- the VecEnv adapter ----------------------------------------------------------------------


def test_vec_env_never_returns_a_finished_robot() -> None:
    """Robots finish at different times (speeds differ per slot, some time out); after a robot
    finishes, no later transition of any slot comes from it, every slot's observation is its
    robot's real current observation, and the robot is live."""
    registry: list[Recorder] = []

    def make() -> Any:
        env = nav_v0.parallel_env(
            scenario="random_clutter",
            scenario_params={"n_robots": 3, "n_obstacles": 1, "n_moving": 1},
            randomize_scenario=True,
            time_limit=25.0,
        )
        return Recorder(env, registry)

    n_slots = 5  # not a multiple of the robot count: some robots are always driven
    venv = SharedPolicyVecEnv(make, n_slots=n_slots, seed=3, driver=goal_seeking_actions)
    observations = venv.reset()
    finished: set[tuple[int, int, str]] = set()
    speeds = np.linspace(0.3, 1.0, n_slots)[:, None]  # the slowest ones time out
    n_done = n_truncated = 0
    for _ in range(900):
        robots = [venv.robot_of_slot(i) for i in range(n_slots)]
        assert len(set(robots)) == n_slots, "a robot is bound to two slots"
        for slot, (copy, episode, agent) in enumerate(robots):
            assert (copy, episode, agent) not in finished
            recorder = registry[copy]
            assert recorder.episode == episode and agent in recorder.agents
            np.testing.assert_array_equal(observations[slot], recorder.latest[agent])
        observations, rewards, dones, infos = venv.step(goal_seeking_actions(observations) * speeds)
        for slot, info in enumerate(infos):
            robot = info["slot_robot"]
            assert robot == robots[slot], "a slot changed robots in the middle of a step"
            assert rewards[slot] == pytest.approx(registry[robot[0]].last_rewards[robot[2]])
            assert rewards[slot] == pytest.approx(sum(info["reward_terms"].values()), abs=1e-5)
            if dones[slot]:
                finished.add(robot)
                n_done += 1
                n_truncated += info["TimeLimit.truncated"]
                assert info["TimeLimit.truncated"] != info["arrived"]
                np.testing.assert_array_equal(
                    info["terminal_observation"], registry[robot[0]].final[robot[1:]]
                )
                assert info["episode"]["l"] > 0
    assert n_done > 20 and 0 < n_truncated < n_done
    assert venv.n_copies > 2


def test_vec_env_is_deterministic() -> None:
    def make() -> Any:
        return nav_v0.parallel_env(
            scenario="random_clutter",
            scenario_params={"n_robots": 2, "n_obstacles": 2, "n_moving": 0},
            randomize_scenario=True,
            time_limit=10.0,
        )

    def run() -> np.ndarray:
        venv = SharedPolicyVecEnv(make, n_slots=3, seed=11, driver=goal_seeking_actions)
        obs = venv.reset()
        stream = [obs]
        for _ in range(250):
            obs, *_ = venv.step(goal_seeking_actions(obs))
            stream.append(obs)
        return np.stack(stream)

    np.testing.assert_array_equal(run(), run())


def test_ppo_rollout_buffer_holds_only_live_robots() -> None:
    """Inside SB3: each row PPO adds to its rollout buffer is the observation of a live robot
    (the one bound to that slot), and the rows after a robot's done belong to another robot."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    from panelnav.baselines.vec_env import model_driver

    torch.set_num_threads(1)
    registry: list[Recorder] = []

    def make() -> Any:
        env = nav_v0.parallel_env(
            scenario="random_clutter",
            scenario_params={"n_robots": 2, "n_obstacles": 0, "n_moving": 0, "max_speed": 0.5},
            randomize_scenario=True,
            time_limit=6.0,
        )
        return Recorder(env, registry)

    n_slots, n_steps = 4, 100
    venv = SharedPolicyVecEnv(make, n_slots=n_slots, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=100, n_epochs=1, seed=0)
    venv.set_driver(model_driver(model))

    class Check(BaseCallback):
        """Before each env step: the observation each slot will add is its live robot's."""

        def __init__(self) -> None:
            super().__init__()
            self.finished: set[tuple] = set()
            self.acted_on: list[np.ndarray] = []
            self.dones = 0

        def _on_rollout_start(self) -> None:
            self.acted_on = []

        def _on_step(self) -> bool:
            # Called after env.step; the buffer row of this step holds the previous obs.
            for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
                assert info["slot_robot"] not in self.finished
                if done:
                    self.finished.add(info["slot_robot"])
                    self.dones += 1
            current = []
            for slot in range(n_slots):
                copy, _, agent = venv.robot_of_slot(slot)
                assert agent in registry[copy].agents
                current.append(registry[copy].latest[agent])
            self.acted_on.append(np.stack(current))
            return True

    check = Check()
    first_obs = None

    class First(BaseCallback):
        def _on_rollout_start(self) -> None:
            nonlocal first_obs
            first_obs = np.array(self.model._last_obs)

        def _on_step(self) -> bool:
            return True

    model.learn(total_timesteps=n_slots * n_steps * 2, callback=[First(), check])
    assert check.dones > 4
    buffer = model.rollout_buffer
    expected = np.stack([first_obs, *check.acted_on[:-1]])  # (n_steps, n_slots, obs_dim)
    # After training, SB3 has flattened its buffer slot-major.
    np.testing.assert_array_equal(buffer.observations, expected.swapaxes(0, 1).reshape(-1, 58))


# -- residual ---------------------------------------------------------------------------------


def test_zero_correction_reproduces_the_reference() -> None:
    options = {"scenario": "random_clutter", "scenario_params": {"n_robots": 2, "seed": 4}}
    plain = nav_v0.parallel_env(**options)
    reference = make_reference("straight")
    residual = ResidualParallelEnv(nav_v0.parallel_env(**options), make_reference("straight"), 0.5)
    obs_plain, _ = plain.reset(seed=1)
    reference.reset(1)
    obs_res, _ = residual.reset(seed=1)
    for _ in range(60):
        expected = reference.act(plain, obs_plain)
        for agent in plain.agents:
            np.testing.assert_array_equal(obs_res[agent][:-2], obs_plain[agent])
            np.testing.assert_array_equal(obs_res[agent][-2:], expected[agent])
        obs_plain, *_ = plain.step(expected)
        obs_res, *_ = residual.step({a: np.zeros(2) for a in residual.agents})
    size = plain.observation_space("robot_0").shape[0]
    assert residual.observation_space("robot_0").shape == (size + 2,)
    np.testing.assert_array_equal(
        compose_action(np.array([0.9, -0.2]), np.array([5.0, 0.4]), 0.5), [1.0, 0.0]
    )


def test_residual_policy_matches_training_wrapper(tmp_path: Path) -> None:
    """The evaluation-time ResidualPolicy applies exactly what the training wrapper applied."""
    args = Args(
        variant="residual",
        expert="straight",
        scenario="random_clutter",
        scenario_params={"n_robots": 2, "n_obstacles": 1, "n_moving": 0},
        total_timesteps=256,
        n_slots=2,
        n_steps=128,
        batch_size=128,
        n_epochs=1,
        out_dir=str(tmp_path / "residual"),
        checkpoint_freq=0,
        tensorboard=False,
        progress_bar=False,
    )
    result = train(args)
    policy = load_policy(result.model_path)
    assert isinstance(policy, ResidualPolicy) and policy.correction_scale == 0.5
    assert is_residual_model(result.model_path)
    assert model_metadata(result.model_path)["env_options"] == args.env_options()

    wrapper = ResidualParallelEnv(
        nav_v0.parallel_env(**args.env_options()), make_reference("straight"), 0.5
    )
    observations, _ = wrapper.reset(seed=5)
    applied_training = []
    while wrapper.agents:
        batch = np.stack([observations[a] for a in wrapper.agents])
        corrections, _ = result.model.predict(batch, deterministic=True)
        actions = dict(zip(wrapper.agents, corrections, strict=True))
        observations, _, _, _, infos = wrapper.step(actions)
        applied_training.append({a: infos[a]["applied_action"] for a in infos})
        if len(applied_training) == 150:
            break

    env = nav_v0.parallel_env(**args.env_options())
    observations, _ = env.reset(seed=5)
    policy.reset(5)
    for step_actions in applied_training:
        actions = policy.act(env, observations)
        for agent, action in step_actions.items():
            np.testing.assert_array_equal(actions[agent], action)
        observations, *_ = env.step(actions)


# -- command line -----------------------------------------------------------------------------


def test_train_subcommand_writes_model_checkpoints_and_logs(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser(prog="panelnav")
    add_train_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "cli"
    namespace = parser.parse_args(
        [
            "train",
            "--preset",
            "open_single",
            "--total-timesteps",
            "512",
            "--n-slots",
            "2",
            "--checkpoint-freq",
            "256",
            "--progress-bar",
            "false",
            "--scenario-param",
            "distance=1.5",
            "--net-arch",
            "32",
            "32",
            "--out-dir",
            str(out),
        ]
    )
    args = args_from_namespace(namespace)
    assert args.learning_rate == PRESETS["open_single"]["learning_rate"]
    assert args.scenario_params == {"distance": 1.5} and args.net_arch == (32, 32)
    assert namespace.func(namespace) == 0
    assert not is_residual_model(out / "model.zip")
    assert model_metadata(out / "model.zip")["variant"] == "ppo"
    assert (out / "model.zip").is_file() and (out / "train_log.json").is_file()
    checkpoints = sorted((out / "checkpoints").iterdir())
    assert checkpoints and model_metadata(checkpoints[0])["variant"] == "ppo"
    assert any((out / "tb").rglob("events.out.tfevents.*"))
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "--variant", "dqn"])


# -- learning (slow) --------------------------------------------------------------------------


def _evaluate(policy: Any, options: dict[str, Any], seeds: range) -> list[dict[str, float]]:
    """The harness's metrics of one episode per seed, plus ``final_distance_m`` (mean over
    robots of the distance from the last position to the goal)."""
    env = nav_v0.parallel_env(**options)
    metrics = []
    for seed in seeds:
        record = run_episode(env, policy, seed)
        final = np.linalg.norm(record.log.positions[-1] - record.log.goals, axis=1)
        metrics.append({**record.metrics, "final_distance_m": float(final.mean())})
    return metrics


def _mean(metrics: list[dict[str, float]], name: str) -> float:
    return float(np.mean([m[name] for m in metrics]))


@pytest.fixture(scope="module")
def open_single_ppo(tmp_path_factory: pytest.TempPathFactory) -> Any:
    args = Args(
        **PRESETS["open_single"],
        seed=0,
        out_dir=str(tmp_path_factory.mktemp("ppo")),
        progress_bar=False,
        tensorboard=False,
        checkpoint_freq=0,
    )
    return train(args)


@pytest.mark.slow
def test_ppo_from_scratch_learns_open_single(open_single_ppo: Any) -> None:
    policy = load_policy(open_single_ppo.model_path)
    metrics = _evaluate(policy, {"scenario": "open_single"}, range(10))
    assert _mean(metrics, "success") >= 0.9
    assert open_single_ppo.log["ppo"]["robot_steps"] <= 50_000


@pytest.mark.slow
def test_saved_model_reproduces_actions_and_evaluation(open_single_ppo: Any) -> None:
    from stable_baselines3 import PPO

    from panelnav.baselines.policies import make_policy

    loaded = PPO.load(str(open_single_ppo.model_path), device="cpu")
    env = nav_v0.parallel_env(scenario="open_single")
    low, high = env.observation_space("robot_0").low, env.observation_space("robot_0").high
    batch = np.random.default_rng(0).uniform(np.maximum(low, -5), np.minimum(high, 5), (64, 58))
    batch = batch.astype(np.float32)
    np.testing.assert_array_equal(
        loaded.predict(batch, deterministic=True)[0],
        open_single_ppo.model.predict(batch, deterministic=True)[0],
    )
    # The harness's own loader and ours, on the same seeds: identical episodes.
    options = {"scenario": "open_single", "time_limit": 8.0}
    in_memory = _evaluate(_InMemory(open_single_ppo.model), options, range(3))
    by_harness = _evaluate(make_policy(str(open_single_ppo.model_path)), options, range(3))
    by_loader = _evaluate(load_policy(open_single_ppo.model_path), options, range(3))
    for other in (by_harness, by_loader):
        for a, b in zip(in_memory, other, strict=True):
            for name in a.keys() - set(TIMING_METRICS):
                assert (math.isnan(a[name]) and math.isnan(b[name])) or a[name] == b[name], name


class _InMemory:
    """The trained model as a policy, without a round trip through the file."""

    name = "in-memory"

    def __init__(self, model: Any) -> None:
        self.model = model

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, env: Any, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        batch = np.stack([observations[a] for a in env.agents])
        actions, _ = self.model.predict(batch, deterministic=True)
        return dict(zip(env.agents, actions, strict=True))


def _bc_and_untrained(
    tmp_path: Path, expert: str, options: dict, net_arch: tuple[int, ...] = (64, 64), **bc: Any
) -> tuple[Any, Any]:
    base = dict(
        **options,
        expert=expert,
        net_arch=net_arch,
        n_slots=1,
        batch_size=128,
        progress_bar=False,
        tensorboard=False,
        checkpoint_freq=0,
    )
    cloned = train(Args(variant="bc", out_dir=str(tmp_path / "bc"), **base, **bc))
    untrained = train(Args(variant="ppo", total_timesteps=0, out_dir=str(tmp_path / "u"), **base))
    return load_policy(cloned.model_path), load_policy(untrained.model_path)


@pytest.mark.slow
def test_behaviour_cloning_from_panel_demonstrations_beats_untrained(tmp_path: Path) -> None:
    """Panel-method demonstrations on ``open_single``; judged by success and final distance."""
    options = {"scenario": "open_single"}
    cloned, untrained = _bc_and_untrained(
        tmp_path, "panel", options, demo_episodes=4, bc_epochs=200, bc_batch_size=64
    )
    cloned_metrics = _evaluate(cloned, options, range(3))
    untrained_metrics = _evaluate(untrained, options, range(3))
    assert _mean(cloned_metrics, "success") == 1.0 and _mean(untrained_metrics, "success") == 0.0
    distance = _mean(cloned_metrics, "final_distance_m")
    assert distance < 0.1 * _mean(untrained_metrics, "final_distance_m")


@pytest.mark.slow
def test_behaviour_cloning_generalises_to_held_out_layouts(tmp_path: Path) -> None:
    """Scripted straight-to-goal demonstrations on random single-robot layouts; the clone is
    judged on layouts it never saw, against the same network untrained."""
    cloned, untrained = _bc_and_untrained(
        tmp_path, "straight", OPEN_ARENA_RANDOM, demo_episodes=80, bc_epochs=60, net_arch=(128, 128)
    )
    held_out = range(10_000, 10_020)
    cloned_metrics = _evaluate(cloned, OPEN_ARENA_RANDOM, held_out)
    untrained_metrics = _evaluate(untrained, OPEN_ARENA_RANDOM, held_out)
    assert _mean(cloned_metrics, "success") >= 0.8
    assert _mean(cloned_metrics, "success") - _mean(untrained_metrics, "success") >= 0.6
    distance = _mean(cloned_metrics, "final_distance_m")
    assert distance < 0.3 * _mean(untrained_metrics, "final_distance_m")


def test_args_reject_bad_values() -> None:
    with pytest.raises(ValueError, match="variant"):
        Args(variant="sac2")
    with pytest.raises(ValueError, match="n_slots"):
        Args(n_slots=0)
    with pytest.raises(ValueError, match="correction_scale"):
        Args(correction_scale=0.0)
    assert dataclasses.asdict(Args())["net_arch"] == (64, 64)
    assert torch.get_num_threads() >= 1

"""Imitation of a reference planner: record demonstrations, then behaviour-clone them.

:func:`record_demonstrations` drives a ParallelEnv with an expert policy (the panel method by
default) and keeps every live robot's ``(observation, action)`` pair of every step, plus its
discounted return-to-go. :func:`behaviour_clone` pre-trains a stable-baselines3
``ActorCriticPolicy`` on them: it maximises the log-likelihood of the expert's actions under the
policy's Gaussian (mean and log standard deviation) and regresses the value head on the
returns-to-go, so that a PPO fine-tune starts from a policy *and* a critic that agree with it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from pettingzoo import ParallelEnv
from tqdm.auto import tqdm

from panelnav.planners.policy import Policy


@dataclass
class Demonstrations:
    """Expert data, one row per robot-step (``N`` rows)."""

    observations: np.ndarray
    """(N, obs_dim) float32 observations, exactly as the env returned them."""
    actions: np.ndarray
    """(N, 2) float32 expert actions, clipped to [-1, 1] as the env applies them."""
    returns_to_go: np.ndarray
    """(N,) discounted sum of the robot's rewards from this step to the end of its episode."""
    episode_success_rates: np.ndarray
    """(episodes,) fraction of the robots that arrived, per episode."""
    wall_time_s: float
    """Time spent recording, seconds."""

    def __len__(self) -> int:
        return len(self.actions)

    def save(self, path: str) -> None:
        """Write the arrays to an ``.npz`` file."""
        np.savez_compressed(
            path,
            observations=self.observations,
            actions=self.actions,
            returns_to_go=self.returns_to_go,
            episode_success_rates=self.episode_success_rates,
            wall_time_s=self.wall_time_s,
        )

    @classmethod
    def load(cls, path: str) -> Demonstrations:
        """Read what :meth:`save` wrote."""
        with np.load(path) as data:
            return cls(
                observations=data["observations"],
                actions=data["actions"],
                returns_to_go=data["returns_to_go"],
                episode_success_rates=data["episode_success_rates"],
                wall_time_s=float(data["wall_time_s"]),
            )


def _discounted(rewards: list[float], gamma: float) -> np.ndarray:
    out = np.zeros(len(rewards))
    running = 0.0
    for k in range(len(rewards) - 1, -1, -1):
        running = rewards[k] + gamma * running
        out[k] = running
    return out


def record_demonstrations(
    make_env: Callable[[], ParallelEnv],
    expert: Policy,
    n_episodes: int,
    seed: int,
    gamma: float = 0.99,
    progress: bool = False,
) -> Demonstrations:
    """Run ``n_episodes`` expert episodes and keep every live robot's step.

    Args:
        make_env: builds the ParallelEnv (one is made and reset ``n_episodes`` times).
        expert: the demonstrating policy (reset with each episode's seed).
        n_episodes: episodes to record.
        seed: episode ``k`` uses seed ``seed + k`` for both the env and the expert.
        gamma: discount of the returns-to-go.
        progress: show a progress bar over episodes.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes: expected >= 1, got {n_episodes}")
    env = make_env()
    start = time.perf_counter()
    observations_out: list[np.ndarray] = []
    actions_out: list[np.ndarray] = []
    returns_out: list[np.ndarray] = []
    success_rates = []
    for k in tqdm(range(n_episodes), desc="demonstrations", disable=not progress):
        observations, _ = env.reset(seed=seed + k)
        expert.reset(seed + k)
        per_robot_obs: dict[str, list[np.ndarray]] = {a: [] for a in env.agents}
        per_robot_act: dict[str, list[np.ndarray]] = {a: [] for a in env.agents}
        per_robot_rew: dict[str, list[float]] = {a: [] for a in env.agents}
        arrived = 0
        n_robots = len(env.agents)
        while env.agents:
            actions = expert.act(env, observations)
            actions = {
                a: np.clip(np.asarray(actions[a], dtype=np.float32), -1.0, 1.0) for a in env.agents
            }
            for agent in env.agents:
                per_robot_obs[agent].append(np.asarray(observations[agent], dtype=np.float32))
                per_robot_act[agent].append(actions[agent])
            observations, rewards, terminations, _, infos = env.step(actions)
            for agent, reward in rewards.items():
                per_robot_rew[agent].append(float(reward))
                if terminations[agent] and infos[agent].get("arrived", False):
                    arrived += 1
        for agent, rows in per_robot_obs.items():
            if rows:
                observations_out.append(np.stack(rows))
                actions_out.append(np.stack(per_robot_act[agent]))
                returns_out.append(_discounted(per_robot_rew[agent], gamma))
        success_rates.append(arrived / n_robots)
    env.close()
    return Demonstrations(
        observations=np.concatenate(observations_out).astype(np.float32),
        actions=np.concatenate(actions_out).astype(np.float32),
        returns_to_go=np.concatenate(returns_out).astype(np.float32),
        episode_success_rates=np.asarray(success_rates),
        wall_time_s=time.perf_counter() - start,
    )


def behaviour_clone(
    policy: torch.nn.Module,
    demonstrations: Demonstrations,
    epochs: int = 20,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    value_coef: float = 0.5,
    seed: int = 0,
    progress: bool = False,
) -> list[dict[str, float]]:
    """Pre-train an SB3 ``ActorCriticPolicy`` on demonstrations, in place.

    Loss per batch: ``-mean log pi(a_expert | o) + value_coef * mean (V(o) - G)^2`` with ``G``
    the return-to-go. The policy's own optimizer is left untouched (a fresh Adam is used).

    Args:
        policy: ``model.policy`` of a PPO model (anything with ``evaluate_actions``).
        demonstrations: the expert data.
        epochs: passes over the data.
        batch_size: rows per gradient step.
        learning_rate: Adam step size.
        value_coef: weight of the value regression (0 to skip it).
        seed: seeds the shuffling.
        progress: show a progress bar over epochs.

    Returns:
        Per epoch: mean ``nll`` (negative log-likelihood, nats per action), ``mean_abs_error``
        of the Gaussian mean against the expert action, and ``value_mse``.
    """
    device = policy.device
    observations = torch.as_tensor(demonstrations.observations, device=device)
    actions = torch.as_tensor(demonstrations.actions, device=device)
    returns = torch.as_tensor(demonstrations.returns_to_go, device=device)
    optimizer = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    generator = torch.Generator().manual_seed(seed)
    policy.set_training_mode(True)
    history = []
    n = len(actions)
    for _ in tqdm(range(epochs), desc="behaviour cloning", disable=not progress):
        order = torch.randperm(n, generator=generator)
        totals = {"nll": 0.0, "mean_abs_error": 0.0, "value_mse": 0.0}
        for begin in range(0, n, batch_size):
            index = order[begin : begin + batch_size]
            obs, act, ret = observations[index], actions[index], returns[index]
            values, log_prob, _ = policy.evaluate_actions(obs, act)
            nll = -log_prob.mean()
            value_mse = torch.mean((values.flatten() - ret) ** 2)
            loss = nll + value_coef * value_mse
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            optimizer.step()
            with torch.no_grad():
                mean = policy.get_distribution(obs).distribution.mean
            weight = len(index) / n
            totals["nll"] += nll.detach().item() * weight
            totals["mean_abs_error"] += torch.mean(torch.abs(mean - act)).item() * weight
            totals["value_mse"] += value_mse.detach().item() * weight
        history.append(totals)
    policy.set_training_mode(False)
    return history

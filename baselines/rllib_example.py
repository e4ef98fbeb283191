"""Multi-agent PPO with RLlib on ``nav_v0``: every robot is an agent of RLlib's
``ParallelPettingZooEnv`` wrapper, and all of them share one policy (parameter sharing).

An example of plugging the environment into RLlib, not one of the project's baselines (those
are in :mod:`panelnav.baselines.train`). RLlib pins an exact gymnasium release
(``ray[rllib]==2.61`` pins ``gymnasium==1.2.2``), so install it into an environment of its own::

    pip install -e . "ray[rllib]"            # resolves gymnasium to RLlib's pin
    python -m panelnav.baselines.rllib_example --iterations 2

Run ``--help`` for the options; the defaults are a budget of seconds, enough to see the loop
work, not to learn the task. ``--checkpoint DIR`` saves the trained algorithm.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass, field
from typing import Any

ENV_NAME = "panelnav_nav_v0"
"""The name the env is registered under with RLlib."""

POLICY_ID = "shared_policy"
"""The one policy every robot maps to."""


@dataclass(frozen=True)
class Args:
    """Everything a run depends on. Steps are robot-steps (one agent, one control period)."""

    scenario: str = "circle_swap"
    """Built-in scenario name."""
    scenario_params: dict[str, Any] = field(default_factory=lambda: {"n": 2, "radius": 0.6})
    """Keyword overrides of the built-in scenario."""
    dynamics: str = "holonomic"
    """``holonomic`` or ``unicycle``."""
    time_limit_s: float = 10.0
    """Episode time limit, simulated seconds (short episodes finish inside a tiny budget)."""
    iterations: int = 2
    """Training iterations (one batch of experience and its PPO update each)."""
    train_batch_size: int = 400
    """Robot-steps collected per iteration."""
    minibatch_size: int = 100
    """PPO minibatch, robot-steps."""
    num_epochs: int = 2
    """PPO passes over each batch."""
    learning_rate: float = 3e-4
    """Adam step size."""
    gamma: float = 0.99
    """Discount per control period."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the policy and value MLPs."""
    num_env_runners: int = 0
    """Sampling actors (0: sample in the driver process)."""
    num_cpus: int | None = 2
    """CPUs of the local Ray instance (None: all; ignored with an address)."""
    address: str | None = None
    """Ray cluster to connect to (``auto`` or ``HOST:PORT``; None: a local instance)."""
    seed: int = 0
    """Seeds RLlib (network init, sampling) and the env runners' resets."""
    checkpoint: str = ""
    """If set, save the trained algorithm to this directory."""

    def __post_init__(self) -> None:
        for name in ("iterations", "train_batch_size", "minibatch_size", "num_epochs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        if self.minibatch_size > self.train_batch_size:
            raise ValueError("minibatch_size: must not exceed train_batch_size")
        if self.num_env_runners < 0:
            raise ValueError(f"num_env_runners: expected >= 0, got {self.num_env_runners}")
        object.__setattr__(self, "hidden", tuple(int(w) for w in self.hidden))

    def env_config(self) -> dict[str, Any]:
        """The ``nav_v0.parallel_env`` options (RLlib hands them to the env creator)."""
        return {
            "scenario": self.scenario,
            "scenario_params": dict(self.scenario_params),
            "dynamics": self.dynamics,
            "time_limit": self.time_limit_s,
        }


def make_env(env_config: dict[str, Any]) -> Any:
    """The RLlib env creator: ``nav_v0``'s ParallelEnv in ``ParallelPettingZooEnv``."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from panelnav.envs import nav_v0

    return ParallelPettingZooEnv(nav_v0.parallel_env(**dict(env_config)))


def shared_policy(agent_id: str, *args: Any, **kwargs: Any) -> str:
    """Policy mapping: every robot acts with the one shared policy."""
    return POLICY_ID


def build_config(args: Args) -> Any:
    """The ``PPOConfig`` of the run (new API stack: RLModule, EnvRunner, Learner)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=args.env_config())
        .multi_agent(
            policies={POLICY_ID}, policy_mapping_fn=shared_policy, count_steps_by="agent_steps"
        )
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(
                rl_module_specs={
                    POLICY_ID: RLModuleSpec(model_config={"fcnet_hiddens": list(args.hidden)})
                }
            )
        )
        .env_runners(num_env_runners=args.num_env_runners)
        .training(
            train_batch_size_per_learner=args.train_batch_size,
            minibatch_size=args.minibatch_size,
            num_epochs=args.num_epochs,
            lr=args.learning_rate,
            gamma=args.gamma,
        )
        .debugging(seed=args.seed)
    )


def train(args: Args) -> list[dict[str, Any]]:
    """Build PPO and run ``args.iterations`` iterations; returns one summary per iteration
    (robot-steps so far, mean episode return, wall time)."""
    from ray.tune.registry import register_env

    from panelnav.baselines.ray_backend import ray_session

    num_cpus = None if args.address else args.num_cpus
    history = []
    with ray_session(args.address, num_cpus=num_cpus):
        register_env(ENV_NAME, make_env)
        algo = build_config(args).build_algo()
        try:
            started = time.perf_counter()
            for iteration in range(1, args.iterations + 1):
                result = algo.train()
                runners = result["env_runners"]
                sampled = runners.get("num_module_steps_sampled_lifetime", {})
                history.append(
                    {
                        "iteration": iteration,
                        "robot_steps": int(sampled.get(POLICY_ID, 0)),
                        "episode_return_mean": float(
                            runners.get("episode_return_mean", float("nan"))
                        ),
                        "wall_time_s": time.perf_counter() - started,
                    }
                )
            if args.checkpoint:
                algo.save_to_path(args.checkpoint)
        finally:
            algo.stop()
    return history


def main(argv: list[str] | None = None) -> None:
    """``python -m panelnav.baselines.rllib_example``: one option per :class:`Args` field."""
    defaults = Args()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(Args):
        if f.name in ("scenario_params", "hidden"):
            continue
        default = getattr(defaults, f.name)
        kind = type(default) if default is not None else (str if f.name == "address" else int)
        parser.add_argument("--" + f.name.replace("_", "-"), type=kind, default=default)
    parser.add_argument("--scenario-params", type=json.loads, default=defaults.scenario_params)
    parser.add_argument("--hidden", type=int, nargs="+", default=list(defaults.hidden))
    args = Args(**vars(parser.parse_args(argv)))
    for summary in train(args):
        print(
            f"iteration {summary['iteration']}: {summary['robot_steps']} robot-steps, "
            f"mean episode return {summary['episode_return_mean']:.3f}, "
            f"{summary['wall_time_s']:.0f} s"
        )


if __name__ == "__main__":
    main()

"""Speed benchmark: agent-steps per second of ``nav_v0`` against PettingZoo MPE ``simple_spread``.

Run ``python -m panelnav.baselines.bench_env``. Both envs take uniform random actions drawn
from one seeded numpy generator, run episodes of the same length (``--episode-steps``) and
reset when an episode ends; the reset time is included. The envs of one agent count take
turns in short rounds, so a change in the machine's load weighs on all of them alike. An
agent-step is one agent's action in one ``step`` call. The figures are printed, never asserted:
they depend on the machine.

Our env simulates rigid bodies (pymunk, 10 physics substeps per step) and a 32-ray lidar
against every wall, obstacle and robot edge; MPE integrates point masses and observes positions.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Args:
    """Benchmark settings."""

    agent_counts: tuple[int, ...] = (3, 10)
    """Numbers of robots / MPE agents."""
    dynamics: tuple[str, ...] = ("holonomic", "unicycle")
    """Our dynamics models to time."""
    lidar_rays: int = 32
    """Lidar rays per robot."""
    episode_steps: int = 100
    """Steps per episode for both envs (our time limit and MPE's ``max_cycles``)."""
    seconds: float = 3.0
    """Wall-clock time spent on each env, seconds (after a warm-up episode), in turns."""
    seed: int = 0
    """Seed of the action generator and of every reset."""


def _parse_args() -> Args:
    defaults = Args()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=list(defaults.agent_counts))
    parser.add_argument("--dynamics", nargs="+", default=list(defaults.dynamics))
    parser.add_argument("--lidar-rays", type=int, default=defaults.lidar_rays)
    parser.add_argument("--episode-steps", type=int, default=defaults.episode_steps)
    parser.add_argument("--seconds", type=float, default=defaults.seconds)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    ns = parser.parse_args()
    return Args(
        agent_counts=tuple(ns.agents),
        dynamics=tuple(ns.dynamics),
        lidar_rays=ns.lidar_rays,
        episode_steps=ns.episode_steps,
        seconds=ns.seconds,
        seed=ns.seed,
    )


class _Runner:
    """One env stepped with seeded uniform random actions, resetting at each episode's end."""

    def __init__(self, make_env: Callable[[], Any], seed: int) -> None:
        self.env = make_env()
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        agents = self.env.possible_agents
        self.lows = {a: self.env.action_space(a).low for a in agents}
        self.highs = {a: self.env.action_space(a).high for a in agents}
        self.episodes = 0
        self.agent_steps = 0
        self.seconds = 0.0

    def run_episode(self) -> int:
        """One whole episode; returns its agent-steps."""
        env, rng, lows, highs = self.env, self.rng, self.lows, self.highs
        env.reset(seed=self.seed + self.episodes)
        self.episodes += 1
        count = 0
        while env.agents:
            actions = {a: rng.uniform(lows[a], highs[a]).astype(np.float32) for a in env.agents}
            count += len(actions)
            env.step(actions)
        return count

    def run_for(self, seconds: float) -> None:
        """Whole episodes until ``seconds`` of wall time have passed; counted and timed."""
        start = time.perf_counter()
        while True:
            self.agent_steps += self.run_episode()
            elapsed = time.perf_counter() - start
            if elapsed >= seconds:
                break
        self.seconds += elapsed

    @property
    def rate(self) -> float:
        """Agent-steps per second so far."""
        return self.agent_steps / self.seconds


def agent_steps_per_second(
    makers: dict[str, Callable[[], Any]], seconds: float, seed: int, rounds: int = 6
) -> dict[str, float]:
    """Random-action agent-steps per second of several PettingZoo ParallelEnvs.

    Each env first runs one untimed warm-up episode; then the envs take turns, ``rounds``
    times, for ``seconds / rounds`` of wall time each (whole episodes, resets included), so a
    change in the machine's load during the run weighs on all of them alike.
    """
    runners = {name: _Runner(make, seed) for name, make in makers.items()}
    for runner in runners.values():
        runner.run_episode()
    for _ in range(rounds):
        for runner in runners.values():
            runner.run_for(seconds / rounds)
    for runner in runners.values():
        runner.env.close()
    return {name: runner.rate for name, runner in runners.items()}


def _make_nav(n: int, dynamics: str, args: Args) -> Callable[[], Any]:
    from panelnav.envs import nav_v0

    def make() -> Any:
        probe = nav_v0.parallel_env(scenario="circle_swap", scenario_params={"n": n})
        control_dt = probe.scenario.control_dt
        return nav_v0.parallel_env(
            scenario="circle_swap",
            scenario_params={"n": n},
            dynamics=dynamics,
            lidar_rays=args.lidar_rays,
            time_limit=args.episode_steps * control_dt,
        )

    return make


def _make_mpe(n: int, args: Args) -> Callable[[], Any]:
    from mpe2 import simple_spread_v3

    def make() -> Any:
        return simple_spread_v3.parallel_env(
            N=n, max_cycles=args.episode_steps, continuous_actions=True
        )

    return make


def main() -> None:
    """Time every configuration and print the table."""
    args = _parse_args()
    rows = []
    for n in args.agent_counts:
        makers = {"mpe": _make_mpe(n, args)}
        makers.update({dynamics: _make_nav(n, dynamics, args) for dynamics in args.dynamics})
        rates = agent_steps_per_second(makers, args.seconds * len(makers), args.seed)
        for dynamics in args.dynamics:
            rows.append((n, dynamics, rates[dynamics], rates["mpe"]))
    print(
        f"agent-steps/s, random actions, {args.lidar_rays}-ray lidar, "
        f"{args.episode_steps}-step episodes (resets included)"
    )
    header = f"{'agents':>6}  {'dynamics':<10}  {'nav_v0':>10}  {'MPE spread':>10}  {'ratio':>6}"
    print(header)
    print("-" * len(header))
    for n, dynamics, rate, mpe_rate in rows:
        print(f"{n:>6}  {dynamics:<10}  {rate:>10.0f}  {mpe_rate:>10.0f}  {rate / mpe_rate:>6.2f}")


if __name__ == "__main__":
    main()

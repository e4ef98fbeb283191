"""Parameter sharing: the multi-robot ParallelEnv as a stable-baselines3 ``VecEnv``.

Each of the ``n_slots`` VecEnv slots is one *learner* robot: its observations, actions,
rewards and dones are exactly those of that robot. Slots are bound to robots of a pool of env
copies; every robot of a copy that is not bound to a slot is driven by the same current
shared policy (``set_driver``, read live from the model, one batched call per step) and its
steps are simulated but never returned.

Robots that finish early. When a bound robot terminates (arrives; or collides with
``collision="terminate"``) or is truncated, its slot reports ``done`` with the robot's
``terminal_observation`` (and ``TimeLimit.truncated`` on a time-out, so SB3 bootstraps the
value), and is at once re-bound to a *live* robot: an unbound robot of a running copy if
there is one, else a robot of a freshly reset copy. A slot is therefore never attached to a
finished robot: no transition after a robot's termination enters the rollout buffer, and
nothing is zero-padded. A copy is reset only when none of its robots is bound, so every
recorded robot lives through its episode with the others continuing, arriving and parking
exactly as at evaluation time. The only cost: robots of the newest copy are simulated, unbound,
until slots free up for them, and the first steps of such a robot are not recorded (with
``n_slots`` a multiple of the robot count that is a small fraction of the steps).

Why not the alternatives:

- SuperSuit (``pettingzoo_env_to_vec_env_v1``, 3.11) refuses envs whose agents finish at
  different times unless wrapped in ``black_death_v3``, which emits zero observations and zero
  rewards with ``done=False`` for every finished robot until the whole episode ends: exactly
  the garbage transitions we must not train on (and its episode-end test
  ``(terminations & truncations).all()`` never fires here, so it steps a finished env).
- One learner per copy with all others driven: correct, but it simulates n robots for one
  transition, n times the cost per sample.
- Truncating the whole copy when any robot finishes: simple, but training then never sees
  parked robots, which the env has at evaluation time.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

Driver = Callable[[np.ndarray], np.ndarray]
"""Actions of the unbound robots: ``(m, obs_dim)`` observations -> ``(m, act_dim)`` actions."""

RobotId = tuple[int, int, str]
"""(copy index, episode number of that copy, agent name): one robot in one episode."""


def model_driver(model: Any, deterministic: bool = False) -> Driver:
    """A driver that acts with ``model``'s current policy (``model.predict``), sampled like the
    learner's own actions unless ``deterministic``."""

    def drive(observations: np.ndarray) -> np.ndarray:
        actions, _ = model.predict(observations, deterministic=deterministic)
        return np.asarray(actions)

    return drive


@dataclass
class _Copy:
    """One env copy of the pool and the bookkeeping of its robots."""

    index: int
    env: ParallelEnv
    episode: int = -1
    """Episodes begun so far, minus one."""
    running: bool = False
    """In an episode whose robots are stepped (False before the first reset and after a
    VecEnv reset, until the copy is reset again)."""
    observations: dict[str, np.ndarray] = field(default_factory=dict)
    bound: dict[str, int] = field(default_factory=dict)
    """agent -> slot, for the live robots bound to a slot."""
    returns: dict[str, float] = field(default_factory=dict)
    lengths: dict[str, int] = field(default_factory=dict)

    def unbound_live(self) -> list[str]:
        if not self.running:
            return []
        return [a for a in self.env.agents if a not in self.bound]


class SharedPolicyVecEnv(VecEnv):
    """``n_slots`` learner robots drawn from a pool of ParallelEnv copies (module docstring).

    Args:
        make_env: builds one ParallelEnv copy; every agent must have the same spaces.
        n_slots: number of VecEnv slots (``num_envs``), i.e. robots returned per step.
        seed: seeds the generator that draws each copy's reset seed; ``seed()`` replaces it.
        driver: actions of the unbound robots; usually ``model_driver(model)``, set with
            :meth:`set_driver` once the model exists.

    ``infos[i]`` is the robot's info from the env plus ``slot_robot`` (its :data:`RobotId`);
    on ``done`` also ``terminal_observation``, ``TimeLimit.truncated``, ``is_success``
    (arrived) and ``episode`` (``r`` return, ``l`` length in steps of the robot's whole
    episode, ``t`` wall seconds since this VecEnv was made), as SB3's ``Monitor`` writes it.
    """

    def __init__(
        self,
        make_env: Callable[[], ParallelEnv],
        n_slots: int,
        seed: int | None = None,
        driver: Driver | None = None,
    ) -> None:
        if isinstance(n_slots, bool) or not isinstance(n_slots, int) or n_slots < 1:
            raise ValueError(f"n_slots: expected an integer >= 1, got {n_slots!r}")
        self._make_env = make_env
        self._copies: list[_Copy] = [_Copy(0, make_env())]
        env = self._copies[0].env
        agents = list(env.possible_agents)
        observation_space = env.observation_space(agents[0])
        action_space = env.action_space(agents[0])
        for agent in agents[1:]:
            if env.observation_space(agent) != observation_space:
                raise ValueError(f"parameter sharing needs equal observation spaces ({agent})")
            if env.action_space(agent) != action_space:
                raise ValueError(f"parameter sharing needs equal action spaces ({agent})")
        if not isinstance(observation_space, spaces.Box) or not isinstance(
            action_space, spaces.Box
        ):
            raise ValueError("SharedPolicyVecEnv supports Box observations and actions only")
        self.robots_per_copy = len(agents)
        self.driver = driver
        self._rng = np.random.default_rng(seed)
        self._slot_robot: list[tuple[_Copy, str] | None] = [None] * n_slots
        self._actions: np.ndarray | None = None
        self._observations = np.zeros((n_slots, *observation_space.shape), dtype=np.float32)
        self._start_time = time.time()
        super().__init__(n_slots, observation_space, action_space)

    # -- binding ----------------------------------------------------------------------------

    def set_driver(self, driver: Driver) -> None:
        """Set how the unbound robots act (usually ``model_driver(model)``)."""
        self.driver = driver

    def _reset_copy(self, copy: _Copy) -> None:
        observations, _ = copy.env.reset(seed=int(self._rng.integers(2**31 - 1)))
        copy.episode += 1
        copy.running = True
        copy.observations = dict(observations)
        copy.bound = {}
        copy.returns = {a: 0.0 for a in copy.env.agents}
        copy.lengths = {a: 0 for a in copy.env.agents}

    def _bind(self, slot: int, copy: _Copy, agent: str) -> None:
        copy.bound[agent] = slot
        self._slot_robot[slot] = (copy, agent)
        self._observations[slot] = copy.observations[agent]

    def _bind_free_slot(self, slot: int) -> None:
        """Bind ``slot`` to an unbound live robot, resetting or adding a copy if none is left."""
        for copy in self._copies:
            unbound = copy.unbound_live()
            if unbound:
                self._bind(slot, copy, unbound[0])
                return
        # No live unbound robot anywhere, so a copy without bound robots has no live robots.
        idle = next((c for c in self._copies if not c.bound), None)
        if idle is None:
            idle = _Copy(len(self._copies), self._make_env())
            self._copies.append(idle)
        self._reset_copy(idle)
        self._bind(slot, idle, idle.env.agents[0])

    def robot_of_slot(self, slot: int) -> RobotId:
        """The robot bound to ``slot`` now."""
        bound = self._slot_robot[slot]
        if bound is None:
            raise RuntimeError("reset() the VecEnv first")
        copy, agent = bound
        return copy.index, copy.episode, agent

    # -- VecEnv API ---------------------------------------------------------------------------

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Reseed the reset-seed generator; takes effect from the next copy reset."""
        self._rng = np.random.default_rng(seed)
        return [seed] * self.num_envs

    def reset(self) -> VecEnvObs:
        """Reset every copy and bind the slots to fresh robots, copy by copy."""
        for copy in self._copies:
            copy.bound = {}
            copy.running = False
        self._slot_robot = [None] * self.num_envs
        for slot in range(self.num_envs):
            self._bind_free_slot(slot)
        self._reset_seeds()
        return self._observations.copy()

    def step_async(self, actions: np.ndarray) -> None:
        """Store the slots' actions, (n_slots, act_dim)."""
        self._actions = np.asarray(actions)

    def _driven_actions(self, running: list[_Copy]) -> dict[tuple[int, str], np.ndarray]:
        driven = [(c, a) for c in running for a in c.unbound_live()]
        if not driven:
            return {}
        if self.driver is None:
            raise RuntimeError(
                "SharedPolicyVecEnv: robots without a slot need a driver; "
                "call set_driver(model_driver(model)) after building the model"
            )
        batch = np.stack([c.observations[a] for c, a in driven])
        actions = np.asarray(self.driver(batch), dtype=np.float32).reshape(len(driven), -1)
        return {(c.index, a): actions[k] for k, (c, a) in enumerate(driven)}

    def step_wait(self) -> VecEnvStepReturn:
        """Step every running copy once; see the module docstring for what each slot sees."""
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        actions, self._actions = self._actions, None
        running = [c for c in self._copies if c.running and c.env.agents]
        driven = self._driven_actions(running)
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        freed: list[int] = []
        for copy in running:
            action_dict = {
                agent: (
                    actions[copy.bound[agent]]
                    if agent in copy.bound
                    else driven[(copy.index, agent)]
                )
                for agent in copy.env.agents
            }
            observations, step_rewards, terminations, truncations, step_infos = copy.env.step(
                action_dict
            )
            copy.observations = dict(observations)
            for agent, reward in step_rewards.items():
                copy.returns[agent] += float(reward)
                copy.lengths[agent] += 1
            for agent, slot in list(copy.bound.items()):
                info = dict(step_infos[agent])
                info["slot_robot"] = (copy.index, copy.episode, agent)
                rewards[slot] = step_rewards[agent]
                if terminations[agent] or truncations[agent]:
                    dones[slot] = True
                    info["terminal_observation"] = np.array(observations[agent])
                    info["TimeLimit.truncated"] = bool(
                        truncations[agent] and not terminations[agent]
                    )
                    info["is_success"] = bool(info.get("arrived", False))
                    info["episode"] = {
                        "r": copy.returns[agent],
                        "l": copy.lengths[agent],
                        "t": round(time.time() - self._start_time, 6),
                    }
                    del copy.bound[agent]
                    self._slot_robot[slot] = None
                    freed.append(slot)
                else:
                    self._observations[slot] = observations[agent]
                infos[slot] = info
        for slot in sorted(freed):
            self._bind_free_slot(slot)
        return self._observations.copy(), rewards, dones, infos

    def close(self) -> None:
        """Close every copy."""
        for copy in self._copies:
            copy.env.close()

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def _env_of_slot(self, slot: int) -> ParallelEnv:
        bound = self._slot_robot[slot]
        return bound[0].env if bound is not None else self._copies[0].env

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """``attr_name`` of the env copy each slot's robot lives in."""
        return [getattr(self._env_of_slot(i), attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set ``attr_name`` on every env copy (copies are shared between slots)."""
        for copy in self._copies:
            setattr(copy.env, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call ``method_name`` on the env copy of each slot."""
        return [
            getattr(self._env_of_slot(i), method_name)(*method_args, **method_kwargs)
            for i in self._indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """Copies are ParallelEnvs, never Gymnasium-wrapped."""
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Frames of each slot's env copy (needs ``render_mode="rgb_array"``)."""
        return [self._env_of_slot(i).render() for i in self._indices(None)]

    @property
    def n_copies(self) -> int:
        """Env copies in the pool so far."""
        return len(self._copies)

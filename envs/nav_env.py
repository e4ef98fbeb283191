"""The multi-robot navigation ParallelEnv: reset, step, observe, spaces, finishing agents.

Semantics (stable for ``nav_v0``):

- Agents are ``robot_0 ... robot_{n-1}`` in scenario order. ``step`` needs exactly one action
  for every agent in ``env.agents``; an action for any other name is an error.
- Actions are ``Box(-1, 1, (2,))``, scaled to the robot's limits: ``holonomic`` -> world-frame
  velocity ``a * max_speed`` (then limited to ``max_speed`` in norm); ``unicycle`` -> forward
  speed ``a[0] * max_speed`` and turn rate ``a[1] * max_turn_rate``. Values outside [-1, 1]
  are clipped to it. NaN/inf or a wrong shape is a ``ValueError`` naming the agent.
- A robot whose centre comes within ``scenario.goal_tolerance`` of its goal is terminated; it
  stays parked in the world as an obstacle. With ``collision="terminate"``, a robot in contact
  with anything is terminated too and stays where it is. At the time limit every remaining
  robot is truncated.
- ``infos[agent]`` holds ``reward_terms`` (each term of this step's reward), ``contacts``
  (``(kind, other)`` pairs touched this step), ``new_contacts`` (those that began this step),
  ``distance_to_goal`` (m), ``arrived`` and ``time_s``.
"""

from __future__ import annotations

import inspect
import math
import warnings
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from panelnav.envs.config import NavConfig
from panelnav.envs.observations import ObservationBuilder
from panelnav.envs.rewards import CONTACT_KINDS, TERMS, reward_rows
from panelnav.envs.scenario import Scenario
from panelnav.envs.scenario_library import BUILTINS, load_scenario
from panelnav.envs.sensors import Lidar
from panelnav.envs.snapshot import WorldSnapshot
from panelnav.envs.world import World

ActionDict = dict[str, np.ndarray]

_PLAIN_FLOATS = frozenset(np.dtype(t) for t in (np.float16, np.float32, np.float64))
"""Action dtypes whose elements are exactly Python floats."""


class NavParallelEnv(ParallelEnv):
    """Robots drive to goals among static and moving obstacles (see the module docstring).

    All keyword arguments are :class:`~panelnav.envs.config.NavConfig` fields.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "panelnav_nav_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, **options: Any) -> None:
        self.config = NavConfig.from_kwargs(**options)
        self.render_mode = self.config.render_mode
        base = self._make_scenario(seed=None)
        self._base_scenario = base
        self.possible_agents = [f"robot_{i}" for i in range(base.n_robots)]
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.lidar = Lidar(
            n_rays=self.config.lidar_rays, max_range_m=float(self.config.lidar_range)
        )
        self._action_spaces = {
            a: spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32) for a in self.possible_agents
        }
        self._setup(base)
        self._observation_spaces = {a: self._observer.space for a in self.possible_agents}
        self._state_space = self._make_state_space()
        self.agents: list[str] = []
        self._live: set[str] = set()
        n = len(self.possible_agents)
        self._no_contact = [(False,) * len(CONTACT_KINDS)] * n
        self._renderer = None
        self.np_random = np.random.default_rng()
        self.metadata = {**self.metadata, "render_fps": round(1.0 / base.control_dt)}

    # -- scenario and world ----------------------------------------------------------------

    def _make_scenario(self, seed: int | None) -> Scenario:
        config = self.config
        params = dict(config.scenario_params)
        if config.randomize_scenario:
            if not isinstance(config.scenario, str) or config.scenario not in BUILTINS:
                raise ValueError(
                    f"randomize_scenario: needs a seeded built-in scenario, got {config.scenario!r}"
                )
            if "seed" not in inspect.signature(BUILTINS[config.scenario]).parameters:
                raise ValueError(
                    f"randomize_scenario: built-in {config.scenario!r} takes no seed parameter"
                )
            if seed is not None:
                params["seed"] = seed
        if isinstance(config.scenario, Scenario):
            return load_scenario(config.scenario)
        return load_scenario(config.scenario, **params)

    def _setup(self, scenario: Scenario) -> None:
        """Build the world of ``scenario`` at its t = 0 state, and what depends on the scenario
        alone (kept from the last call when the scenario is the same)."""
        same_scenario = getattr(self, "scenario", None) is scenario
        self.scenario = scenario
        self.world = World(scenario, self.config.dynamics)
        if same_scenario:
            return
        self.time_limit_s = float(self.config.time_limit or scenario.time_limit)
        x0, y0, x1, y1 = scenario.arena.bounds
        self._observer = ObservationBuilder(
            static_polygons=(*self.world.static_polygons, *self.world.wall_polygons),
            sizes=self.world.sizes,
            max_speeds=self.world.max_speeds,
            arena_diagonal=math.hypot(x1 - x0, y1 - y0),
            lidar=self.lidar,
            n_neighbours=self.config.n_neighbours,
            neighbour_range=float(self.config.neighbour_range),
        )
        if hasattr(self, "_observation_spaces"):
            # Spaces are fixed at construction; keep the builder's bounds those of that space.
            space = self._observation_spaces[self.possible_agents[0]]
            self._observer.low, self._observer.high = space.low, space.high
        self._bounds = self.world.dynamics.command_bounds(
            self.world.max_speeds, self.world.max_turn_rates
        )
        self._bound_rows = self._bounds.tolist()
        self._goal_rows = self.world.goals.tolist()

    def _make_state_space(self) -> spaces.Box:
        n, m = len(self.possible_agents), len(self._base_scenario.moving_obstacles)
        size = 10 * n + 4 * m + 1
        return spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)

    # -- PettingZoo API ----------------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Box:
        """The observation space of ``agent`` (the same object on every call)."""
        return self._observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> spaces.Box:
        """``Box(-1, 1, (2,))``; see the module docstring for the scaling."""
        return self._action_spaces[self._check_agent(agent)]

    @property
    def state_space(self) -> spaces.Box:
        """Space of :meth:`state`."""
        return self._state_space

    def _check_agent(self, agent: str) -> str:
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        return agent

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode. ``seed`` seeds the env's one RNG (and the action spaces).

        ``nav_v0`` defines no reset options; any given are reported with a warning (PettingZoo's
        API test passes some) and have no effect.
        """
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"options: expected a dict or None, got {options!r}")
        if options:
            warnings.warn(
                f"reset: nav_v0 has no reset options; ignoring {sorted(options)}",
                UserWarning,
                stacklevel=2,
            )
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
            for i, agent in enumerate(self.possible_agents):
                self._action_spaces[agent].seed(seed + i)
        if self.config.randomize_scenario:
            scenario = self._make_scenario(seed=int(self.np_random.integers(2**31)))
            if scenario.n_robots != len(self.possible_agents):
                raise ValueError("randomize_scenario: the robot count changed between layouts")
        else:
            scenario = self._base_scenario
        self._setup(scenario)
        self.agents = list(self.possible_agents)
        self._live = set(self.agents)
        positions, headings, velocities, _ = self.world.robot_state()
        self._distances = np.linalg.norm(positions - self.world.goals, axis=1).tolist()
        self._trace = [positions.copy()]
        observations = self._observe(positions, headings, velocities)
        infos = {
            a: {"distance_to_goal": float(self._distances[i]), "time_s": 0.0}
            for i, a in enumerate(self.agents)
        }
        if self.render_mode == "human":
            self.render()
        return {a: observations[self._index[a]] for a in self.agents}, infos

    def _observe(
        self, positions: np.ndarray, headings: np.ndarray, velocities: np.ndarray
    ) -> np.ndarray:
        return self._observer.build(
            positions, headings, velocities, self.world.goals, self.world.moving_polygons()
        )

    def _validate_actions(self, actions: ActionDict) -> list[list[float]]:
        """Per robot, its physical command ``[a, b]`` from an action dict (zeros for agents not
        live)."""
        if not isinstance(actions, dict):
            raise TypeError(f"actions: expected a dict agent -> action, got {type(actions)}")
        agents = self.agents
        if actions.keys() == self._live:
            commands = self._plain_commands(actions)
            if commands is not None:
                return commands
        for agent in actions:
            if agent not in self._index:
                raise ValueError(f"actions: unknown agent {agent!r}")
            if agent not in self._live:
                raise ValueError(
                    f"actions: agent {agent!r} is not active (it terminated or was truncated)"
                )
        missing = [a for a in agents if a not in actions]
        if missing:
            raise ValueError(f"actions: missing an action for {missing}")
        commands = np.zeros((len(self.possible_agents), 2))
        for agent, action in actions.items():
            try:
                array = np.asarray(action, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"actions[{agent!r}]: not numeric: {action!r}") from None
            if array.shape != (2,):
                raise ValueError(f"actions[{agent!r}]: expected shape (2,), got {array.shape}")
            if not np.all(np.isfinite(array)):
                raise ValueError(f"actions[{agent!r}]: must be finite, got {array.tolist()}")
            commands[self._index[agent]] = np.clip(array, -1.0, 1.0)
        return (commands * self._bounds).tolist()

    def _plain_commands(self, actions: ActionDict) -> list[list[float]] | None:
        """``_validate_actions`` for the common case, every live agent's action a finite float
        array of shape (2,), computed with Python floats (the same arithmetic); None on any
        doubt, for the full checks to name the culprit."""
        commands = [[0.0, 0.0] for _ in self.possible_agents]
        index, bounds, isfinite = self._index, self._bound_rows, math.isfinite
        for agent in self.agents:
            action = actions[agent]
            if type(action) is not np.ndarray or action.dtype not in _PLAIN_FLOATS:
                return None
            if action.shape != (2,):
                return None
            x, y = action.tolist()
            if not (isfinite(x) and isfinite(y)):
                return None
            i = index[agent]
            x_bound, y_bound = bounds[i]
            # Clipped to [-1, 1] as np.clip does (a comparison chain is cheaper than min/max).
            x = x if -1.0 <= x <= 1.0 else (1.0 if x > 1.0 else -1.0)
            y = y if -1.0 <= y <= 1.0 else (1.0 if y > 1.0 else -1.0)
            commands[i] = [x * x_bound, y * y_bound]
        return commands

    def _contact_lists(
        self, contacts: list, new_contacts: list
    ) -> tuple[list[tuple[bool, ...]], list[list[tuple[str, int]]], list[list[tuple[str, int]]]]:
        """Per robot, whether it touched each contact kind (in ``CONTACT_KINDS`` order), and
        the (kind, other) pairs touched and begun this step (a robot-robot contact is listed
        for both robots)."""
        n = len(self.possible_agents)
        touched: list[list[tuple[str, int]]] = [[] for _ in range(n)]
        began: list[list[tuple[str, int]]] = [[] for _ in range(n)]
        if not contacts:
            return self._no_contact, touched, began
        in_contact = [[False] * len(CONTACT_KINDS) for _ in range(n)]
        row = {kind: i for i, kind in enumerate(CONTACT_KINDS)}
        for contact in contacts:
            in_contact[contact.robot][row[contact.kind]] = True
            touched[contact.robot].append((contact.kind, contact.other))
            if contact.kind == "robot":
                in_contact[contact.other][row["robot"]] = True
                touched[contact.other].append(("robot", contact.robot))
        for contact in new_contacts:
            began[contact.robot].append((contact.kind, contact.other))
            if contact.kind == "robot":
                began[contact.other].append(("robot", contact.robot))
        return [tuple(flags) for flags in in_contact], touched, began

    def step(self, actions: ActionDict) -> tuple[dict, dict, dict, dict, dict]:
        """Advance one control period; see the module docstring for the semantics."""
        if not self.agents:
            raise RuntimeError("step: the episode is over; call reset()")
        world = self.world
        commands = self._validate_actions(actions)
        # Python lists: for a handful of robots, plain floats beat numpy's per-call cost.
        active_before = world.active.tolist()
        world.set_command_rows(commands)
        contacts = world.step()
        positions, headings, velocities, _ = world.robot_state()
        distances = [
            math.sqrt((x - goal_x) * (x - goal_x) + (y - goal_y) * (y - goal_y))
            for (x, y), (goal_x, goal_y) in zip(positions.tolist(), self._goal_rows, strict=True)
        ]
        in_contact, touched, began = self._contact_lists(contacts, world.new_contacts)
        tolerance = self.scenario.goal_tolerance
        arrived_now = [
            active and distance <= tolerance
            for active, distance in zip(active_before, distances, strict=True)
        ]
        terms = reward_rows(
            self.config.reward_weights,
            self._distances,
            distances,
            arrived_now,
            in_contact,
            active_before,
            self.scenario.control_dt,
        )
        self._distances = distances
        terminated = arrived_now
        if self.config.collision == "terminate" and contacts:
            terminated = [
                done or (active and any(flags))
                for done, active, flags in zip(arrived_now, active_before, in_contact, strict=True)
            ]
        if any(terminated):
            for i, done in enumerate(terminated):
                if done:
                    world.deactivate(i, arrived=arrived_now[i])
        truncate = world.time_s >= self.time_limit_s - 1e-9
        observations_all = self._observe(positions, headings, velocities)
        self._trace.append(positions)

        arrived_list = world.arrived.tolist()
        time_s = world.time_s
        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        index = self._index
        for agent in self.agents:
            i = index[agent]
            agent_terms = terms[i]
            done = terminated[i]
            observations[agent] = observations_all[i]
            rewards[agent] = sum(agent_terms)
            terminations[agent] = done
            truncations[agent] = truncate and not done
            infos[agent] = {
                "reward_terms": dict(zip(TERMS, agent_terms, strict=True)),
                "contacts": touched[i],
                "new_contacts": began[i],
                "distance_to_goal": distances[i],
                "arrived": arrived_list[i],
                "time_s": time_s,
            }
        self.agents = [a for a in self.agents if not (terminations[a] or truncations[a])]
        self._live = set(self.agents)
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    # -- state, snapshot, rendering --------------------------------------------------------

    def snapshot(self) -> WorldSnapshot:
        """The full world state as read-only arrays (for scripted planners and metrics)."""
        return self.world.snapshot()

    def state(self) -> np.ndarray:
        """Global state: per robot ``x, y, cos h, sin h, vx, vy, goal x, goal y, active,
        arrived`` (world frame, m, m/s), per moving obstacle ``x, y, vx, vy`` (its reference
        point), then the elapsed fraction of the time limit."""
        positions, headings, velocities, _ = self.world.robot_state()
        robots = np.column_stack(
            [
                positions,
                np.cos(headings),
                np.sin(headings),
                velocities,
                self.world.goals,
                self.world.active,
                self.world.arrived,
            ]
        )
        movers = self.scenario.moving_obstacles
        _, moving_velocities = self.world.moving_state()
        moving = np.array(
            [
                np.r_[m.motion.position(self.world.time_s), v]
                for m, v in zip(movers, moving_velocities, strict=True)
            ]
        ).reshape(-1, 4)
        return np.concatenate(
            [robots.ravel(), moving.ravel(), [self.world.time_s / self.time_limit_s]]
        ).astype(np.float32)

    @property
    def trace(self) -> np.ndarray:
        """(steps + 1, n, 2) robot positions at every step of this episode, metres."""
        return np.stack(self._trace)

    def render(self) -> np.ndarray | None:
        """Draw the current state: an (H, W, 3) uint8 frame for ``rgb_array``; a window for
        ``human``. Needs the ``render`` extra (pygame)."""
        if self.render_mode is None:
            raise ValueError("render: the env was made without a render_mode")
        if self._renderer is None:
            from panelnav.envs.render import Renderer

            self._renderer = Renderer(
                self.scenario.arena.bounds,
                width_px=self.config.render_size,
                human=self.render_mode == "human",
                fps=self.metadata["render_fps"],
            )
        lidar = None
        if self.config.render_lidar:
            positions, headings, velocities, _ = self.world.robot_state()
            obs = self._observe(positions, headings, velocities)
            lidar = (self.lidar.ray_angles_rad, obs[:, self._observer.layout.slices["lidar"]])
        return self._renderer.draw(self.snapshot(), self.trace, lidar)

    def close(self) -> None:
        """Release the renderer's window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # pygame surfaces do not pickle; a new one is made on demand
        return state

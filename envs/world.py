"""The pymunk world: bodies, shapes, stepping and contacts. No rewards, no drawing.

Robots are dynamic boxes of their real size, dragged by a kinematic control body through a
pivot joint (and, for unicycles, a gear joint) with bounded force, as in pymunk's top-down
examples: the robot follows its command in free space and is stopped by contacts instead of
being pushed into them. Static obstacles and walls are static shapes; moving obstacles are
kinematic bodies placed exactly on their script at every substep. Build a new world on every
reset: a reused pymunk space keeps cached contact impulses and is not reproducible.

Collision detection is discrete: two bodies can overlap by up to their closing speed times
``physics_dt`` before the contact is seen and resolved (1 cm at 1 m/s with a 0.01 s step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk
import pymunk.autogeometry
from pymunk._chipmunk_cffi import ffi as _ffi
from pymunk._chipmunk_cffi import lib as _cp

from panelnav.envs.dynamics import Dynamics, make_dynamics
from panelnav.envs.geometry import box, signed_area
from panelnav.envs.scenario import ConstantVelocity, Motion, Scenario
from panelnav.envs.snapshot import WorldSnapshot, rectangle_corners

ROBOT, STATIC, MOVING, WALL = 1, 2, 3, 4
"""Collision types of the four kinds of shape."""

CONTACT_KINDS = {ROBOT: "robot", STATIC: "static", MOVING: "moving", WALL: "wall"}
"""Contact kind names by collision type: a contact ``(robot i, kind, index)``."""

WALL_THICKNESS_M = 0.5
"""Walls are boxes this thick just outside the arena, metres."""

ROBOT_MASS_KG = 1.0
"""Mass of every robot, kg."""

MAX_ACCELERATION = 20.0
"""Force bound of the drive joint divided by the robot's mass, m/s²."""

MAX_ANGULAR_ACCELERATION = 200.0
"""Torque bound of the steering joint divided by the robot's moment of inertia, rad/s²."""

PARKED_HOLD_FACTOR = 50.0
"""A parked robot's joints hold it with this many times the drive's force bound."""

COLLISION_SLOP_M = 0.001
"""Allowed penetration before pymunk pushes shapes apart, metres (pymunk's default is 0.1)."""


# The per-step and per-substep loops call Chipmunk through pymunk's cffi binding: the same C
# calls pymunk's ``Body`` properties and ``Space.step`` make, without their Python wrappers,
# which cost more than the work at these sizes. ``Space.step`` adds only bookkeeping for
# bodies added or removed during a step and for post-step callbacks, neither of which a world
# uses.
_set_position, _set_velocity = _cp.cpBodySetPosition, _cp.cpBodySetVelocity
_space_step = _cp.cpSpaceStep

# Cheaper still than those calls: the robots' and control bodies' motion is read and written
# in place, through a float64 view of the part of Chipmunk's ``cpBody`` struct that holds it
# (``_motion_view``). In Chipmunk 7 the struct begins with two function pointers, then mass,
# its inverse, moment, its inverse and the centre of gravity (2 words, cpFloat being a
# double), so that position, velocity, force, angle and angular velocity fill words 8 to 15.
# Writing a kinematic body's velocities there is what ``cpBodySetVelocity`` and
# ``cpBodySetAngularVelocity`` do: for a body that is not dynamic they only store the value.
# Robots' views are read-only: their motion is the solver's. When the module loads it checks
# the layout on a probe body (``_motion_layout_matches``); a pymunk that lays bodies out
# otherwise gets ``_AccessorMotion`` instead, the same values through the accessors.
_MOTION_WORDS = slice(8, 16)
_POSITION, _VELOCITY, _ANGLE, _ANGULAR_VELOCITY = 0, 2, 6, 7
"""Offsets in a motion view (float64 words): x then y for the vectors."""


def _motion_view(body: pymunk.Body) -> np.ndarray:
    """(8,) float64 view of ``body``'s position (2), velocity (2), force (2), angle and angular
    velocity inside its Chipmunk struct (world frame, m, m/s, N, rad, rad/s). The view holds
    the body's C data alive."""
    words = np.frombuffer(_ffi.buffer(body._body, 8 * _MOTION_WORDS.stop), np.float64)
    return words[_MOTION_WORDS]


class _AccessorMotion:
    """A body's motion words (see ``_motion_view``) through Chipmunk's accessors: slower, the
    same values, for a pymunk whose body layout is not the one checked. Velocities and the
    angular velocity can be written."""

    __slots__ = ("_handle",)

    def __init__(self, body: pymunk.Body) -> None:
        self._handle = body._body

    def __getitem__(self, word: int) -> float:
        handle = self._handle
        if word in (0, 1):
            position = _cp.cpBodyGetPosition(handle)
            return position.x if word == 0 else position.y
        if word in (2, 3):
            velocity = _cp.cpBodyGetVelocity(handle)
            return velocity.x if word == 2 else velocity.y
        if word in (4, 5):
            force = _cp.cpBodyGetForce(handle)
            return force.x if word == 4 else force.y
        if word == _ANGLE:
            return _cp.cpBodyGetAngle(handle)
        if word == _ANGULAR_VELOCITY:
            return _cp.cpBodyGetAngularVelocity(handle)
        raise IndexError(word)

    def __setitem__(self, word: int, value: float) -> None:
        handle = self._handle
        if word in (2, 3):
            velocity = _cp.cpBodyGetVelocity(handle)
            pair = (value, velocity.y) if word == 2 else (velocity.x, value)
            _cp.cpBodySetVelocity(handle, pair)
        elif word == _ANGULAR_VELOCITY:
            _cp.cpBodySetAngularVelocity(handle, value)
        else:
            raise IndexError(f"motion word {word} is read-only")

    def __array__(self, dtype: object = None, copy: object = None) -> np.ndarray:
        return np.array([self[word] for word in range(8)], dtype=dtype)


def _motion_layout_matches() -> bool:
    """Whether a motion view reads what pymunk's accessors report (on a probe body)."""
    probe = pymunk.Body(2.0, 3.0)
    probe.position, probe.velocity = (0.25, 0.5), (0.75, 1.25)
    probe.angle, probe.angular_velocity = 1.5, 1.75
    view = _motion_view(probe)
    found = (*view[_POSITION : _POSITION + 2], *view[_VELOCITY : _VELOCITY + 2])
    found += (view[_ANGLE], view[_ANGULAR_VELOCITY])
    return found == (0.25, 0.5, 0.75, 1.25, 1.5, 1.75)


_IN_PLACE = _motion_layout_matches()
"""Whether worlds read and write motion in place (else through the accessors)."""


@dataclass(frozen=True)
class Contact:
    """Robot ``robot`` touched ``kind`` number ``other`` (a robot index for ``robot`` contacts,
    where ``robot < other``; the scenario's obstacle index for ``static`` and ``moving``;
    0-3 for walls: bottom, right, top, left)."""

    robot: int
    kind: str
    other: int


def _record_contact(arbiter: pymunk.Arbiter, space: pymunk.Space, data: dict) -> None:
    """pymunk pre-solve callback: note the touching pair and its penetration depth."""
    a, b = arbiter.shapes
    kind_a, index_a = a.panelnav_tag
    kind_b, index_b = b.panelnav_tag
    if kind_a != ROBOT:
        (kind_a, index_a), (kind_b, index_b) = (kind_b, index_b), (kind_a, index_a)
    if kind_b == ROBOT and index_b < index_a:
        index_a, index_b = index_b, index_a
    data["touching"].add((index_a, kind_b, index_b))
    for point in arbiter.contact_point_set.points:
        if -point.distance > data["max_penetration"]:
            data["max_penetration"] = -point.distance


def _is_convex(polygon: np.ndarray) -> bool:
    edges = np.roll(polygon, -1, axis=0) - polygon
    cross = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
    return bool(np.all(cross >= -1e-12))


def convex_parts(polygon: np.ndarray) -> list[np.ndarray]:
    """Split a simple CCW polygon into convex pieces for the physics (pymunk's decomposition)."""
    if _is_convex(polygon):
        return [polygon]
    closed = [tuple(p) for p in polygon] + [tuple(polygon[0])]
    parts = pymunk.autogeometry.convex_decomposition(closed, 0.0)
    pieces = []
    for part in parts:
        piece = np.array([(p.x, p.y) for p in part[:-1]])
        if abs(signed_area(piece)) > 1e-12:
            pieces.append(piece)
    return pieces


def script_positions(motion: Motion, times_s: np.ndarray) -> np.ndarray:
    """(k, 2) reference positions of a moving obstacle's script at (k,) times, metres.

    Element for element the same arithmetic as ``motion.position(t)``, vectorised over time.
    """
    if isinstance(motion, ConstantVelocity):
        moving = np.minimum(np.maximum(times_s, motion.start_time), motion.stop_time)
        moving = moving - motion.start_time
        return np.asarray(motion.start) + moving[:, None] * np.asarray(motion.velocity)
    key_times = np.asarray(motion.times)
    points = np.asarray(motion.points)
    if motion.loop and len(key_times) > 1:
        period = key_times[-1] - key_times[0]
        wrapped = key_times[0] + (times_s - key_times[0]) % period
        times_s = np.where(times_s > key_times[-1], wrapped, times_s)
    return np.column_stack(
        [np.interp(times_s, key_times, points[:, 0]), np.interp(times_s, key_times, points[:, 1])]
    )


class World:
    """A pymunk simulation of one scenario under one dynamics model.

    Args:
        scenario: the task; the world is built at its t = 0 state.
        dynamics: ``"holonomic"``, ``"unicycle"`` or a dynamics instance.
    """

    def __init__(self, scenario: Scenario, dynamics: str | Dynamics = "holonomic") -> None:
        self.scenario = scenario
        self.dynamics = make_dynamics(dynamics)
        n = scenario.n_robots
        self.time_s = 0.0
        self.steps = 0
        self.active = np.ones(n, dtype=bool)
        self.arrived = np.zeros(n, dtype=bool)
        self._any_inactive = False
        self.sizes = np.array([[r.length, r.width] for r in scenario.robots])
        self.goals = np.array([r.goal for r in scenario.robots], dtype=float)
        self.max_speeds = np.array([r.max_speed for r in scenario.robots])
        self.max_turn_rates = np.array([r.max_turn_rate for r in scenario.robots])
        self._limit_lists = (self.max_speeds.tolist(), self.max_turn_rates.tolist())
        self._substeps = scenario.substeps
        self._command_list = np.zeros((n, 2)).tolist()
        self._contact_data: dict = {"touching": set(), "max_penetration": 0.0}
        self._previous_touching: set = set()
        self.space = self._build_space()
        self._make_motion_views()
        self.static_polygons = tuple(np.asarray(p, dtype=float) for p in scenario.static_obstacles)
        self.wall_polygons = self._wall_polygons() if scenario.arena.walled else ()
        self._moving_shapes = tuple(
            np.asarray(m.shape, dtype=float) for m in scenario.moving_obstacles
        )
        self._no_movers = (np.zeros((0, 2)), np.zeros((0, 2)))
        if scenario.moving_obstacles:
            path = self._script_positions(0, 2)
            self._moving_now = (path[:, 0], (path[:, 1] - path[:, 0]) / scenario.physics_dt)
        else:
            self._moving_now = self._no_movers

    # -- construction -------------------------------------------------------------------------

    def _wall_polygons(self) -> tuple[np.ndarray, ...]:
        x0, y0, x1, y1 = self.scenario.arena.bounds
        t = WALL_THICKNESS_M
        return (
            box(x0 - t, y0 - t, x1 + t, y0),
            box(x1, y0 - t, x1 + t, y1 + t),
            box(x0 - t, y1, x1 + t, y1 + t),
            box(x0 - t, y0 - t, x0, y1 + t),
        )

    def _build_space(self) -> pymunk.Space:
        scenario = self.scenario
        space = pymunk.Space()
        space.collision_slop = COLLISION_SLOP_M
        space.iterations = 20
        for kind in (ROBOT, STATIC, MOVING, WALL):
            space.on_collision(ROBOT, kind, pre_solve=_record_contact, data=self._contact_data)

        for index, polygon in enumerate(scenario.static_obstacles):
            for piece in convex_parts(np.asarray(polygon, dtype=float)):
                self._add_shape(space, space.static_body, piece, STATIC, index)
        if scenario.arena.walled:
            for index, polygon in enumerate(self._wall_polygons()):
                self._add_shape(space, space.static_body, polygon, WALL, index)

        self.moving_bodies: list[pymunk.Body] = []
        for index, mover in enumerate(scenario.moving_obstacles):
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            body.position = tuple(mover.motion.position(0.0))
            space.add(body)
            for piece in convex_parts(np.asarray(mover.shape, dtype=float)):
                self._add_shape(space, body, piece, MOVING, index)
            self.moving_bodies.append(body)

        self.robot_bodies: list[pymunk.Body] = []
        self.control_bodies: list[pymunk.Body] = []
        self._drive_joints: list[list[pymunk.Constraint]] = []
        for index, robot in enumerate(scenario.robots):
            size = (robot.length, robot.width)
            if self.dynamics.locks_rotation:
                moment = math.inf
            else:
                moment = pymunk.moment_for_box(ROBOT_MASS_KG, size)
            body = pymunk.Body(ROBOT_MASS_KG, moment)
            body.position = robot.start
            body.angle = robot.heading
            shape = pymunk.Poly.create_box(body, size, radius=0.0)
            shape.collision_type = ROBOT
            shape.friction = 0.2
            shape.elasticity = 0.0
            shape.panelnav_tag = (ROBOT, index)
            control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            control.position = robot.start
            control.angle = robot.heading
            pivot = pymunk.PivotJoint(control, body, (0.0, 0.0), (0.0, 0.0))
            pivot.max_bias = 0.0  # velocity constraint only: no positional spring
            pivot.max_force = ROBOT_MASS_KG * MAX_ACCELERATION
            space.add(body, shape, control, pivot)
            joints: list[pymunk.Constraint] = [pivot]
            if not self.dynamics.locks_rotation:
                gear = pymunk.GearJoint(control, body, 0.0, 1.0)
                gear.error_bias = 0.0
                gear.max_bias = 2.0 * robot.max_turn_rate
                gear.max_force = moment * MAX_ANGULAR_ACCELERATION
                space.add(gear)
                joints.append(gear)
            self.robot_bodies.append(body)
            self.control_bodies.append(control)
            self._drive_joints.append(joints)
        return space

    def _make_motion_views(self) -> None:
        """Motion views (see ``_motion_view``) of the robots (read-only) and of their control
        bodies, as arrays and as memoryviews (whose items are Python floats)."""
        if not _IN_PLACE:
            self._robot_motions = [_AccessorMotion(body) for body in self.robot_bodies]
            self._robot_words = self._robot_motions
            self._control_words = [_AccessorMotion(body) for body in self.control_bodies]
            return
        self._robot_motions = [_motion_view(body) for body in self.robot_bodies]
        for view in self._robot_motions:
            view.flags.writeable = False
        self._robot_words = [memoryview(view) for view in self._robot_motions]
        self._control_words = [memoryview(_motion_view(body)) for body in self.control_bodies]

    def __getstate__(self) -> dict:
        # Views of C memory do not pickle; a copy makes them anew from its own bodies.
        state = self.__dict__.copy()
        del state["_robot_motions"], state["_robot_words"], state["_control_words"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_motion_views()

    @staticmethod
    def _add_shape(
        space: pymunk.Space, body: pymunk.Body, polygon: np.ndarray, kind: int, index: int
    ) -> None:
        shape = pymunk.Poly(body, [tuple(p) for p in polygon.tolist()], radius=0.0)
        shape.collision_type = kind
        shape.friction = 0.2
        shape.elasticity = 0.0
        shape.panelnav_tag = (kind, index)
        space.add(shape)

    # -- stepping ----------------------------------------------------------------------------

    def set_commands(self, commands: np.ndarray) -> None:
        """Set every robot's physical command, (n, 2), in the dynamics model's units.

        Commands beyond a robot's limits are clipped (see the dynamics model). Robots that are
        not active are held still whatever their command.
        """
        commands = np.asarray(commands, dtype=float)
        shape = (len(self.robot_bodies), 2)
        if commands.shape != shape:
            raise ValueError(f"commands: expected shape {shape}, got {commands.shape}")
        if not np.isfinite(commands).all():
            raise ValueError(f"commands: must be finite, got {commands.tolist()}")
        self.set_command_rows(commands.tolist())

    def set_command_rows(self, commands: list[list[float]]) -> None:
        """``set_commands`` for commands already checked: one finite ``[a, b]`` row of Python
        floats per robot. The same result as ``set_commands`` for the same values."""
        # Plain floats: for a handful of robots this beats any numpy round trip.
        clipped = self.dynamics.clip_rows(commands, *self._limit_lists)
        if self._any_inactive:
            for i, active in enumerate(self.active.tolist()):
                if not active:
                    clipped[i] = [0.0, 0.0]
        self._command_list = clipped
        if self.dynamics.steers_per_substep:
            # The turn rate holds for the whole control period; only the drive direction is
            # re-aimed at every substep (see ``_steer``).
            for control, (_, turn_rate) in zip(self._control_words, clipped, strict=True):
                control[_ANGULAR_VELOCITY] = turn_rate
        else:
            headings = [robot[_ANGLE] for robot in self._robot_words]
            linear, angular = self.dynamics.control_velocity_rows(clipped, headings)
            for control, (vx, vy), turn_rate in zip(
                self._control_words, linear, angular, strict=True
            ):
                control[_VELOCITY] = vx
                control[_VELOCITY + 1] = vy
                control[_ANGULAR_VELOCITY] = turn_rate

    def _steer(self, dt: float) -> None:
        """Aim every unicycle's drive along the heading it will have at the end of the substep,
        so that the velocity it reaches carries no sideways component at that instant."""
        cos, sin = math.cos, math.sin
        for robot, control, (speed, turn_rate) in zip(
            self._robot_words, self._control_words, self._command_list, strict=True
        ):
            heading = robot[_ANGLE] + turn_rate * dt
            control[_VELOCITY] = speed * cos(heading)
            control[_VELOCITY + 1] = speed * sin(heading)

    def _script_positions(self, first_substep: int, count: int) -> np.ndarray:
        """(m, count, 2) moving-obstacle reference positions at substeps ``first_substep`` ..
        ``first_substep + count - 1`` (time = substep x physics_dt), exactly as their scripts
        give them."""
        times = (first_substep + np.arange(count)) * self.scenario.physics_dt
        return np.stack(
            [script_positions(m.motion, times) for m in self.scenario.moving_obstacles]
        ).reshape(-1, count, 2)

    def step(self) -> list[Contact]:
        """Advance one control period (``scenario.substeps`` physics steps).

        Returns the contacts that held at any substep of this period, each touching pair once.
        """
        dt = self.scenario.physics_dt
        substeps = self._substeps
        data = self._contact_data
        data["touching"] = set()
        space = self.space._space
        steer = self.dynamics.steers_per_substep
        first = self.steps * substeps
        movers = self.moving_bodies
        if steer and not movers:
            # ``_steer`` inlined, its per-step terms computed once.
            steering = [
                (robot, control, speed, turn_rate * dt)
                for robot, control, (speed, turn_rate) in zip(
                    self._robot_words, self._control_words, self._command_list, strict=True
                )
            ]
            cos, sin = math.cos, math.sin
            angle, vx, vy = _ANGLE, _VELOCITY, _VELOCITY + 1  # locals: cheaper in the loop
            for _ in range(substeps):
                for robot, control, speed, turn in steering:
                    heading = robot[angle] + turn
                    control[vx] = speed * cos(heading)
                    control[vy] = speed * sin(heading)
                _space_step(space, dt)
        elif movers:
            # Positions at the start, at the end of every substep, and one substep further (for
            # the velocity reported at the end of the step).
            path = self._script_positions(first, substeps + 2)
            velocities = np.diff(path[:, : substeps + 1], axis=1) / dt
            # Per substep: (body, velocity during it, position at its end) for every mover.
            schedule = [
                list(zip(movers, map(tuple, v), map(tuple, p), strict=True))
                for v, p in zip(
                    velocities.transpose(1, 0, 2).tolist(),
                    path[:, 1:].transpose(1, 0, 2).tolist(),
                    strict=False,
                )
            ]
            for k in range(substeps):
                if steer:
                    self._steer(dt)
                for body, velocity, _ in schedule[k]:
                    _set_velocity(body._body, velocity)
                _space_step(space, dt)
                for body, _, position in schedule[k]:
                    _set_position(body._body, position)
        else:
            for _ in range(substeps):
                _space_step(space, dt)
        self.steps += 1
        self.time_s = self.steps * self.scenario.control_dt
        if movers:
            self._moving_now = (
                path[:, substeps],
                (path[:, substeps + 1] - path[:, substeps]) / dt,
            )
        else:
            self._moving_now = self._no_movers
        if not data["touching"] and not self._previous_touching:
            self.new_contacts = []
            return []
        touching = sorted(data["touching"])
        contacts = [Contact(robot=a, kind=CONTACT_KINDS[k], other=b) for a, k, b in touching]
        previous = self._previous_touching
        self.new_contacts = [
            c for c, key in zip(contacts, touching, strict=True) if key not in previous
        ]
        self._previous_touching = set(touching)
        return contacts

    @property
    def max_penetration_m(self) -> float:
        """Deepest penetration of any contact since the world was built, metres."""
        return float(self._contact_data["max_penetration"])

    def deactivate(self, robot: int, arrived: bool) -> None:
        """Stop driving ``robot``; it stays in the world as an obstacle (parked if ``arrived``).

        Its joints then brake with ``PARKED_HOLD_FACTOR`` times the drive's force, so other robots
        cannot shove it off its goal; a moving obstacle (kinematic, unstoppable) still can.
        """
        if self.active[robot]:
            for joint in self._drive_joints[robot]:
                joint.max_force *= PARKED_HOLD_FACTOR
        self.active[robot] = False
        self._any_inactive = True
        self.arrived[robot] = arrived
        self._command_list[robot] = [0.0, 0.0]
        control = self.control_bodies[robot]
        control.velocity = (0.0, 0.0)
        control.angular_velocity = 0.0

    # -- reading ------------------------------------------------------------------------------

    def robot_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Positions (n, 2), headings (n,), velocities (n, 2), angular velocities (n,): world
        frame, m, rad, m/s, rad/s; views of one new array."""
        motion = np.concatenate(self._robot_motions).reshape(len(self._robot_motions), -1)
        return (
            motion[:, _POSITION : _POSITION + 2],
            motion[:, _ANGLE],
            motion[:, _VELOCITY : _VELOCITY + 2],
            motion[:, _ANGULAR_VELOCITY],
        )

    def moving_polygons(self) -> tuple[np.ndarray, ...]:
        """Moving obstacles' current polygons (each (k, 2)), world frame: those of
        :meth:`moving_state`."""
        if not self._moving_shapes:
            return ()
        positions = self._moving_now[0].tolist()
        return tuple(
            shape + position for shape, position in zip(self._moving_shapes, positions, strict=True)
        )

    def moving_state(self) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
        """Moving obstacles' current polygons (each (k, 2)) and velocities (m, 2), world frame.

        The polygons are where the physics has them (their script at the current physics time);
        a velocity is the script's mean velocity over the next physics substep.
        """
        return self.moving_polygons(), self._moving_now[1].copy()

    def snapshot(self) -> WorldSnapshot:
        """A read-only copy of the whole world state (see :class:`WorldSnapshot`)."""
        positions, headings, velocities, angular = self.robot_state()
        moving_polygons, moving_velocities = self.moving_state()
        arrays = {
            "positions": positions.copy(),
            "headings": headings.copy(),
            "velocities": velocities.copy(),
            "angular_velocities": angular.copy(),
            "sizes": self.sizes.copy(),
            "goals": self.goals.copy(),
            "max_speeds": self.max_speeds.copy(),
            "max_turn_rates": self.max_turn_rates.copy(),
            "active": self.active.copy(),
            "arrived": self.arrived.copy(),
            "robot_polygons": rectangle_corners(positions, headings, self.sizes),
            "moving_velocities": moving_velocities,
        }
        for value in arrays.values():
            value.setflags(write=False)
        for polygon in (*self.static_polygons, *moving_polygons, *self.wall_polygons):
            polygon.setflags(write=False)
        return WorldSnapshot(
            time_s=self.time_s,
            control_dt_s=self.scenario.control_dt,
            agent_ids=tuple(f"robot_{i}" for i in range(self.scenario.n_robots)),
            static_polygons=self.static_polygons,
            moving_polygons=moving_polygons,
            wall_polygons=self.wall_polygons,
            arena=self.scenario.arena.bounds,
            walled=self.scenario.arena.walled,
            goal_tolerance_m=self.scenario.goal_tolerance,
            **arrays,
        )

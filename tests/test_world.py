"""Physics truths of the pymunk world: no sinking, exact scripts, dynamics, contacts, replay."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from panelnav.envs import (
    Arena,
    ConstantVelocity,
    MovingObstacle,
    RobotSpec,
    Scenario,
    load_scenario,
)
from panelnav.envs.dynamics import make_dynamics
from panelnav.envs.snapshot import rectangle_corners
from panelnav.envs.world import Contact, World, convex_parts

PENETRATION_LIMIT_M = 0.01


def _obstacle_pieces(world: World) -> list[np.ndarray]:
    """Convex CCW pieces of every non-robot body at the world's current time."""
    pieces = [part for p in world.static_polygons for part in convex_parts(p)]
    pieces += list(world.wall_polygons)
    moving, _ = world.moving_state()
    pieces += [part for p in moving for part in convex_parts(p)]
    return pieces


def _depth_inside(points: np.ndarray, polygon: np.ndarray) -> float:
    """Deepest any of (k, 2) points lies inside a convex CCW polygon, metres (0 if none is)."""
    edges = np.roll(polygon, -1, axis=0) - polygon
    outward = np.column_stack([edges[:, 1], -edges[:, 0]]) / np.hypot(*edges.T)[:, None]
    # (k, e) signed distance of every point from every edge line, positive outside.
    signed = np.einsum("ked,ed->ke", points[:, None, :] - polygon[None, :, :], outward)
    inside_depth = -signed.max(axis=1)  # > 0 inside: distance to the nearest edge line
    return float(max(0.0, inside_depth.max()))


def _depth_inside_robots(
    points: np.ndarray, positions: np.ndarray, headings: np.ndarray, sizes: np.ndarray
) -> np.ndarray:
    """(n, k): how deep each of (k, 2) points lies inside each robot rectangle, metres (0 if
    outside)."""
    offsets = points[None, :, :] - positions[:, None, :]
    cos, sin = np.cos(headings)[:, None], np.sin(headings)[:, None]
    along = np.abs(cos * offsets[..., 0] + sin * offsets[..., 1])
    across = np.abs(-sin * offsets[..., 0] + cos * offsets[..., 1])
    depth = np.minimum(0.5 * sizes[:, :1] - along, 0.5 * sizes[:, 1:] - across)
    return np.maximum(depth, 0.0)


def _overlap_depth(a: np.ndarray, b: np.ndarray) -> float:
    """Penetration depth of two convex polygons by the separating-axis theorem: the shortest
    translation that separates them, metres (0 if they are apart or touch)."""
    depth = np.inf
    for polygon in (a, b):
        edges = np.roll(polygon, -1, axis=0) - polygon
        axes = np.column_stack([edges[:, 1], -edges[:, 0]]) / np.hypot(*edges.T)[:, None]
        on_a, on_b = a @ axes.T, b @ axes.T  # (vertices, axes) projections
        overlap = np.minimum(on_a.max(0) - on_b.min(0), on_b.max(0) - on_a.min(0))
        depth = min(depth, float(overlap.min()))
        if depth <= 0.0:
            return 0.0
    return depth


def _geometric_penetration(world: World) -> float:
    """Deepest overlap between a robot and anything else, from body poses, sizes and the
    scenario's polygons only (no pymunk contact data)."""
    positions, headings, _, _ = world.robot_state()
    bodies = rectangle_corners(positions, headings, world.sizes)
    radius = 0.5 * np.hypot(*world.sizes.T)
    others = [(p, p.mean(0), np.hypot(*(p - p.mean(0)).T).max()) for p in _obstacle_pieces(world)]
    others += [(body, centre, r) for body, centre, r in zip(bodies, positions, radius, strict=True)]
    deepest = 0.0
    for i, body in enumerate(bodies):
        for j, (polygon, centre, r) in enumerate(others):
            if j == len(others) - len(bodies) + i:
                continue  # itself
            if np.hypot(*(centre - positions[i])) < r + radius[i]:
                deepest = max(deepest, _overlap_depth(body, polygon))
    return deepest


def _random_commands(
    world: World, rng: np.random.Generator, hold_steps: tuple[int, int] = (10, 40)
) -> tuple[np.ndarray, np.ndarray]:
    """Full-speed commands for every robot and how many more steps each is held."""
    n = world.scenario.n_robots
    if world.dynamics.name == "holonomic":
        angle = rng.uniform(0, 2 * np.pi, n)
        commands = world.max_speeds[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    else:
        commands = np.column_stack(
            [
                world.max_speeds * rng.choice([-1.0, 1.0], n),
                world.max_turn_rates * rng.uniform(-1.0, 1.0, n),
            ]
        )
    return commands, rng.integers(*hold_steps, size=n)


CLUTTERED = [
    ("random_clutter", {"n_robots": 6, "n_obstacles": 6, "n_moving": 2, "seed": 3}),
    ("random_clutter", {"n_robots": 8, "n_obstacles": 4, "n_moving": 2, "seed": 8}),
    ("doorway", {"n": 6}),
    ("crossing", {"n_per_group": 2}),
    ("corridor_swap", {"n_per_side": 3}),
    ("circle_swap", {"n": 8, "radius": 1.0}),
]


def _ram(
    world: World, rng: np.random.Generator, steps: int, check: bool = True
) -> tuple[float, int]:
    """Drive every robot at full speed with persistent random commands; returns the deepest
    geometric overlap seen at any step and the number of robot-commands issued."""
    commands, hold = _random_commands(world, rng)
    issued = 0
    deepest = 0.0
    for _ in range(steps):
        expired = hold <= 0
        if expired.any():
            fresh, fresh_hold = _random_commands(world, rng)
            commands[expired], hold[expired] = fresh[expired], fresh_hold[expired]
            issued += int(expired.sum())
        world.set_commands(commands)
        world.step()
        hold -= 1
        if check:
            deepest = max(deepest, _geometric_penetration(world))
    return deepest, issued + len(commands)


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
@pytest.mark.parametrize(("name", "params"), CLUTTERED, ids=lambda v: str(v) if v else "")
def test_no_robot_sinks_into_anything(name: str, params: dict, dynamics: str) -> None:
    world = World(load_scenario(name, **params), dynamics)
    rng = np.random.default_rng(zlib.crc32(f"{name}{params}{dynamics}".encode()))
    deepest, issued = _ram(world, rng, steps=200)
    assert issued >= 40
    assert world.max_penetration_m < PENETRATION_LIMIT_M
    assert 0.0 < deepest < PENETRATION_LIMIT_M  # bodies did touch (within the slop)
    positions = world.robot_state()[0]
    assert np.all(world.scenario.arena.contains(positions))


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
def test_fast_robots_crashing_head_on_do_not_sink(dynamics: str) -> None:
    """The fastest built-in robots (0.5 m/s), ten of them in a small circle.

    Discrete collision detection lets bodies overlap by up to their closing speed times the
    physics step before a contact is seen: 1 m/s head-on at 0.01 s is the 1 cm budget.
    """
    world = World(load_scenario("circle_swap", n=10, radius=1.2, max_speed=0.5), dynamics)
    rng = np.random.default_rng(7)
    deepest, _ = _ram(world, rng, steps=150)
    assert world.max_penetration_m < PENETRATION_LIMIT_M
    assert deepest < PENETRATION_LIMIT_M


def test_the_geometric_check_detects_overlap() -> None:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert _overlap_depth(square, square + np.array([0.9, 0.0])) == pytest.approx(0.1)
    assert _overlap_depth(square, square + np.array([0.97, 0.5])) == pytest.approx(0.03)
    assert _overlap_depth(square, square + np.array([1.1, 0.0])) == 0.0
    assert _overlap_depth(square, square + np.array([1.0, 0.0])) == 0.0
    diamond = np.array([[0.5, -0.2], [1.2, 0.5], [0.5, 1.2], [-0.2, 0.5]])
    assert _overlap_depth(square, diamond) > 0.2


# -- moving obstacles ----------------------------------------------------------------------


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
@pytest.mark.parametrize(
    ("name", "params"),
    [
        ("random_clutter", {"n_robots": 4, "n_moving": 2, "seed": 1}),
        ("paper_example_2", {}),
        ("paper_hardware", {}),
    ],
)
def test_moving_obstacles_are_exactly_where_their_script_says(
    name: str, params: dict, dynamics: str
) -> None:
    scenario = load_scenario(name, **params)
    world = World(scenario, dynamics)
    rng = np.random.default_rng(0)
    movers = scenario.moving_obstacles
    # The hardware dummy stops at 27 s: run past it.
    for step in range(1, 320):
        commands, _ = _random_commands(world, rng)
        world.set_commands(commands)
        world.step()
        t = step * scenario.substeps * scenario.physics_dt
        snapshot = world.snapshot()
        for body, mover, polygon, velocity in zip(
            world.moving_bodies,
            movers,
            snapshot.moving_polygons,
            snapshot.moving_velocities,
            strict=True,
        ):
            assert tuple(body.position) == tuple(mover.motion.position(t))
            assert np.array_equal(polygon, mover.polygon(t))
            expected = mover.motion.position(t + scenario.physics_dt) - mover.motion.position(t)
            np.testing.assert_allclose(velocity, expected / scenario.physics_dt, atol=1e-9)
            assert body.angle == 0.0
        np.testing.assert_allclose(snapshot.time_s, t, atol=1e-9)
    dummy_position = world.moving_bodies[-1].position
    if name == "paper_hardware":
        assert tuple(dummy_position) == pytest.approx((1.2, 0.0))


def test_moving_shapes_in_the_physics_match_the_polygons() -> None:
    scenario = load_scenario("random_clutter", n_moving=2, seed=4)
    world = World(scenario)
    for _ in range(25):
        world.step()
    polygons, _ = world.moving_state()
    for index, body in enumerate(world.moving_bodies):
        world_vertices = np.array(
            [tuple(body.local_to_world(v)) for s in body.shapes for v in s.get_vertices()]
        )
        polygon = polygons[index]
        for vertex in world_vertices:
            assert np.min(np.hypot(*(polygon - vertex).T)) < 1e-9


# -- dynamics ------------------------------------------------------------------------------


def _open_world(dynamics: str, n: int = 1, **robot: float) -> World:
    robots = tuple(
        RobotSpec(start=(-3.0 + 2.0 * i, -3.0), goal=(-3.0 + 2.0 * i, 3.0), **robot)
        for i in range(n)
    )
    return World(Scenario(name="open", arena=Arena(-5, -5, 5, 5), robots=robots), dynamics)


def test_a_unicycle_does_not_slip_sideways_in_free_motion() -> None:
    world = _open_world("unicycle", n=3, max_speed=0.3, max_turn_rate=1.5)
    rng = np.random.default_rng(2)
    lateral_worst = 0.0
    for _ in range(30):
        commands = np.column_stack([rng.uniform(-0.3, 0.3, 3), rng.uniform(-1.5, 1.5, 3)])
        world.set_commands(commands)
        for _ in range(5):
            contacts = world.step()
            assert contacts == []
            _, headings, velocities, angular = world.robot_state()
            left = np.column_stack([-np.sin(headings), np.cos(headings)])
            forward = np.column_stack([np.cos(headings), np.sin(headings)])
            lateral_worst = max(lateral_worst, float(np.abs((velocities * left).sum(1)).max()))
            np.testing.assert_allclose((velocities * forward).sum(1), commands[:, 0], atol=1e-6)
            np.testing.assert_allclose(angular, commands[:, 1], atol=1e-6)
    assert lateral_worst < 1e-9


def test_unicycle_commands_are_clipped_to_the_limits() -> None:
    world = _open_world("unicycle", max_speed=0.2, max_turn_rate=1.0)
    world.set_commands(np.array([[5.0, -9.0]]))
    world.step()
    _, _, velocities, angular = world.robot_state()
    assert np.hypot(*velocities[0]) == pytest.approx(0.2, abs=1e-6)
    assert angular[0] == pytest.approx(-1.0, abs=1e-6)


def test_holonomic_speed_is_limited_in_norm_and_direction_kept() -> None:
    world = _open_world("holonomic", max_speed=0.2)
    world.set_commands(np.array([[3.0, 4.0]]))
    world.step()
    velocity = world.robot_state()[2][0]
    np.testing.assert_allclose(velocity, [0.12, 0.16], atol=1e-6)
    world.set_commands(np.array([[0.03, -0.04]]))
    world.step()
    np.testing.assert_allclose(world.robot_state()[2][0], [0.03, -0.04], atol=1e-6)


@pytest.mark.parametrize("name", ["doorway", "crossing", "circle_swap"])
def test_holonomic_heading_never_changes_even_in_collisions(name: str) -> None:
    scenario = load_scenario(name)
    world = World(scenario, "holonomic")
    start = np.array([r.heading for r in scenario.robots])
    rng = np.random.default_rng(5)
    for _ in range(10):
        _ram(world, rng, steps=20, check=False)
        _, headings, _, angular = world.robot_state()
        assert np.array_equal(headings, start)
        assert np.all(angular == 0.0)
    assert world.max_penetration_m > 0.0, "the run should include collisions"


def test_bad_commands_are_errors() -> None:
    world = _open_world("holonomic", n=2)
    with pytest.raises(ValueError, match="shape"):
        world.set_commands(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        world.set_commands(np.array([[0.0, np.nan], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="dynamics"):
        _open_world("skateboard")


# -- contacts ------------------------------------------------------------------------------


def _boxed(dynamics: str, starts: list[tuple[float, float]]) -> World:
    robots = tuple(RobotSpec(start=s, goal=(0.0, 0.0 + 0.5 * i)) for i, s in enumerate(starts))
    if len(robots) == 1:
        robots = (RobotSpec(start=starts[0], goal=(0.0, 0.0)),)
    return World(Scenario(name="box", arena=Arena(-1.0, -1.0, 1.0, 1.0), robots=robots), dynamics)


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
@pytest.mark.parametrize(
    ("command", "wall"),
    [((1.0, 0.0), 1), ((0.0, 1.0), 2), ((-1.0, 0.0), 3), ((0.0, -1.0), 0)],
)
def test_a_robot_pushed_into_a_wall_reports_that_wall_once(
    dynamics: str, command: tuple[float, float], wall: int
) -> None:
    world = _boxed(dynamics, [(0.0, 0.0)])
    if dynamics == "unicycle":
        # Face the wall first, then drive forward into it.
        target = math.atan2(command[1], command[0])
        for body, control in zip(world.robot_bodies, world.control_bodies, strict=True):
            body.angle = control.angle = target
        command = (1.0, 0.0)
    world.set_commands(np.array([command]) * 0.1)
    began = []
    held = 0
    for _ in range(150):
        contacts = world.step()
        began += world.new_contacts
        if contacts:
            assert contacts == [Contact(robot=0, kind="wall", other=wall)]
            held += 1
    assert held > 40
    assert began == [Contact(robot=0, kind="wall", other=wall)]
    assert world.max_penetration_m < PENETRATION_LIMIT_M


def test_a_robot_in_a_corner_touches_both_walls() -> None:
    world = _boxed("holonomic", [(0.0, 0.0)])
    world.set_commands(np.array([[0.1, 0.1]]))
    for _ in range(200):
        contacts = world.step()
    assert contacts == [Contact(0, "wall", 1), Contact(0, "wall", 2)]


def test_robot_robot_contacts_are_reported_once_lower_index_first() -> None:
    world = _boxed("holonomic", [(0.4, 0.0), (-0.4, 0.0)])
    world.set_commands(np.array([[-0.1, 0.0], [0.1, 0.0]]))
    seen = []
    for _ in range(80):
        seen.append(world.step())
    touching = [c for c in seen if c]
    assert touching, "the robots should meet"
    for contacts in touching:
        assert contacts == [Contact(robot=0, kind="robot", other=1)]


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
def test_contact_lists_are_clean_in_a_crowd(dynamics: str) -> None:
    world = World(load_scenario("circle_swap", n=8, radius=0.8), dynamics)
    rng = np.random.default_rng(1)
    kinds = set()
    previous: set = set()
    for step in range(200):
        if step < 60:
            # Everyone at full speed towards the centre (the start headings face it), then chaos.
            commands = np.column_stack([world.max_speeds, np.zeros(8)])
            if dynamics == "holonomic":
                positions = world.robot_state()[0]
                commands = -positions / np.hypot(*positions.T)[:, None] * world.max_speeds[:, None]
        else:
            commands, _ = _random_commands(world, rng)
        world.set_commands(commands)
        contacts = world.step()
        keys = [(c.robot, c.kind, c.other) for c in contacts]
        assert keys == sorted(set(keys)), "each pair once per step, in a stable order"
        for c in contacts:
            kinds.add(c.kind)
            assert c.kind in {"robot", "static", "moving", "wall"}
            if c.kind == "robot":
                assert c.robot < c.other, "robot pairs once, lower index first"
        assert {(c.robot, c.kind, c.other) for c in world.new_contacts} == set(keys) - previous
        previous = set(keys)
    assert "robot" in kinds


def test_contacts_with_static_and_moving_obstacles_have_their_kind() -> None:
    scenario = Scenario(
        name="kinds",
        arena=Arena(-2.0, -2.0, 2.0, 2.0),
        robots=(
            RobotSpec(start=(-1.0, 0.0), goal=(1.0, 1.5)),
            RobotSpec(start=(-1.0, -1.2), goal=(1.0, -1.5)),
        ),
        static_obstacles=(((-0.2, -0.5), (0.2, -0.5), (0.2, 0.5), (-0.2, 0.5)),),
        moving_obstacles=(
            MovingObstacle(
                shape=((-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (-0.1, 0.1)),
                motion=ConstantVelocity(start=(0.5, -1.2), velocity=(-0.2, 0.0), stop_time=7.0),
            ),
        ),
    )
    world = World(scenario, "holonomic")
    world.set_commands(np.array([[0.1, 0.0], [0.0, 0.0]]))
    kinds: dict[int, set] = {0: set(), 1: set()}
    for _ in range(100):
        for c in world.step():
            kinds[c.robot].add((c.kind, c.other))
    assert ("static", 0) in kinds[0]
    assert ("moving", 0) in kinds[1]


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
def test_a_parked_robot_stays_an_obstacle(dynamics: str) -> None:
    world = _boxed(dynamics, [(0.4, 0.0), (-0.4, 0.0)])  # both face +x
    world.deactivate(0, arrived=True)
    assert not world.active[0] and world.arrived[0]
    parked_at = world.robot_state()[0][0].copy()
    # Robot 0's command is ignored; robot 1 drives into it at full speed and keeps pushing.
    forward = [[-0.1, 0.0], [0.1, 0.0]]
    world.set_commands(np.array(forward))
    touching = 0
    for _ in range(150):
        contacts = world.step()
        touching += Contact(0, "robot", 1) in contacts
    positions = world.robot_state()[0]
    assert touching > 50
    np.testing.assert_allclose(positions[0], parked_at, atol=1e-3)
    assert positions[1, 0] == pytest.approx(parked_at[0] - 0.2, abs=0.01)  # nose to tail
    assert world.max_penetration_m < PENETRATION_LIMIT_M
    snapshot = world.snapshot()
    assert not snapshot.active[0] and snapshot.arrived[0]
    assert len(world.space.bodies) == len(World(world.scenario).space.bodies)


def test_a_moving_obstacle_still_shoves_a_parked_robot() -> None:
    scenario = Scenario(
        name="shove",
        arena=Arena(-2.0, -2.0, 2.0, 2.0),
        robots=(RobotSpec(start=(0.0, 0.0), goal=(1.0, 1.0)),),
        moving_obstacles=(
            MovingObstacle(
                shape=((-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (-0.1, 0.1)),
                motion=ConstantVelocity(start=(-1.0, 0.0), velocity=(0.2, 0.0), stop_time=8.0),
            ),
        ),
    )
    world = World(scenario)
    world.deactivate(0, arrived=True)
    for _ in range(100):
        world.step()
    assert world.robot_state()[0][0, 0] > 0.7
    assert world.max_penetration_m < PENETRATION_LIMIT_M


# -- determinism and the snapshot -----------------------------------------------------------


def _state(world: World) -> tuple:
    positions, headings, velocities, angular = world.robot_state()
    moving, moving_velocities = world.moving_state()
    return (
        positions.tobytes(),
        headings.tobytes(),
        velocities.tobytes(),
        angular.tobytes(),
        tuple(p.tobytes() for p in moving),
        moving_velocities.tobytes(),
        world.time_s,
        world.max_penetration_m,
    )


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
def test_two_worlds_with_one_command_sequence_are_bit_identical(dynamics: str) -> None:
    scenario = load_scenario("random_clutter", n_robots=6, n_moving=2, seed=2)
    first, second = World(scenario, dynamics), World(scenario, dynamics)
    rng = np.random.default_rng(3)
    for step in range(200):
        commands, _ = _random_commands(first, rng)
        if step == 120:
            first.deactivate(2, arrived=False)
            second.deactivate(2, arrived=False)
        first.set_commands(commands)
        second.set_commands(commands.copy())
        assert first.step() == second.step()
        assert first.new_contacts == second.new_contacts
        assert _state(first) == _state(second)


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
def test_command_rows_drive_exactly_as_command_arrays(dynamics: str) -> None:
    # ``set_command_rows`` (plain floats, for the env) and ``set_commands`` (arrays, checked)
    # clip the same way and move the world the same way, bit for bit.
    scenario = load_scenario("random_clutter", n_robots=5, n_moving=2, seed=3)
    first, second = World(scenario, dynamics), World(scenario, dynamics)
    rng = np.random.default_rng(4)
    for step in range(150):
        commands, _ = _random_commands(first, rng)
        commands = commands * rng.uniform(0.0, 2.5, (len(commands), 1))  # some beyond limits
        if step == 90:
            first.deactivate(1, arrived=True)
            second.deactivate(1, arrived=True)
        first.set_commands(commands)
        second.set_command_rows(commands.tolist())
        assert first.step() == second.step()
        assert _state(first) == _state(second)


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
def test_dynamics_row_versions_match_the_array_versions(dynamics: str) -> None:
    model = make_dynamics(dynamics)
    rng = np.random.default_rng(5)
    max_speeds, max_turn_rates = rng.uniform(0.1, 1.0, 40), rng.uniform(0.5, 3.0, 40)
    commands = rng.uniform(-3.0, 3.0, (40, 2))
    commands[::5] = 0.0
    commands[1::5] = -0.0
    commands[2::5] = np.column_stack([max_speeds[2::5], -max_turn_rates[2::5]])  # at the limits
    clipped = model.clip(commands, max_speeds, max_turn_rates)
    rows = model.clip_rows(commands.tolist(), max_speeds.tolist(), max_turn_rates.tolist())
    assert np.array(rows).tobytes() == clipped.tobytes()
    headings = rng.uniform(-7.0, 7.0, 40)
    linear, angular = model.control_velocities(clipped, headings)
    linear_rows, angular_rows = model.control_velocity_rows(rows, headings.tolist())
    assert np.array(linear_rows).tobytes() == linear.tobytes()
    assert np.array(angular_rows).tobytes() == angular.tobytes()


def test_the_snapshot_is_a_read_only_copy() -> None:
    world = World(load_scenario("paper_example_2"))
    snapshot = world.snapshot()
    for name in ("positions", "headings", "velocities", "goals", "active", "robot_polygons"):
        with pytest.raises(ValueError):
            getattr(snapshot, name)[0] = 0
    for polygon in (*snapshot.static_polygons, *snapshot.moving_polygons):
        with pytest.raises(ValueError):
            polygon[0, 0] = 1.0
    before = snapshot.positions.copy()
    world.set_commands(np.full((5, 2), 0.1))
    world.step()
    assert np.array_equal(snapshot.positions, before)
    assert snapshot.n_robots == 5
    assert snapshot.agent_ids == tuple(f"robot_{i}" for i in range(5))
    assert len(snapshot.obstacle_polygons()) == 3  # two boxes, one mover, no walls (open)
    np.testing.assert_allclose(
        snapshot.robot_polygons,
        rectangle_corners(snapshot.positions, snapshot.headings, snapshot.sizes),
    )


def test_robots_are_bodies_of_their_real_size() -> None:
    scenario = load_scenario("paper_hardware")
    world = World(scenario)
    for body, robot in zip(world.robot_bodies, scenario.robots, strict=True):
        (shape,) = body.shapes
        xs, ys = zip(*(tuple(v) for v in shape.get_vertices()), strict=True)
        assert max(xs) - min(xs) == pytest.approx(robot.length)
        assert max(ys) - min(ys) == pytest.approx(robot.width)
    assert world.space.collision_slop <= 0.005


def _pymunk_motion(bodies: list) -> bytes:
    """Every body's position, angle, velocity and angular velocity through pymunk's API."""
    return np.array(
        [(*b.position, b.angle, *b.velocity, b.angular_velocity) for b in bodies]
    ).tobytes()


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
def test_motion_read_and_written_in_place_is_what_pymunk_reports(dynamics: str) -> None:
    # The world reads robots and writes control bodies through views of Chipmunk's body
    # structs: the values are those of pymunk's accessors, bit for bit.
    scenario = load_scenario("random_clutter", n_robots=5, n_moving=2, seed=6)
    world = World(scenario, dynamics)
    rng = np.random.default_rng(8)
    for step in range(60):
        commands, _ = _random_commands(world, rng)
        if step == 40:
            world.deactivate(3, arrived=False)
        world.set_commands(commands)
        clipped = world.dynamics.clip(commands, world.max_speeds, world.max_turn_rates)
        clipped[~world.active] = 0.0
        if dynamics == "holonomic":
            for control, command in zip(world.control_bodies, clipped.tolist(), strict=True):
                assert (*control.velocity, control.angular_velocity) == (*command, 0.0)
        else:
            turn_rates = [control.angular_velocity for control in world.control_bodies]
            assert turn_rates == clipped[:, 1].tolist()
        world.step()
        positions, headings, velocities, angular = world.robot_state()
        rows = np.column_stack([positions, headings, velocities, angular])
        assert rows.tobytes() == _pymunk_motion(world.robot_bodies)


@pytest.mark.parametrize(
    ("name", "params"),
    [("circle_swap", {"n": 6, "radius": 1.0}), ("random_clutter", {"n_moving": 2, "seed": 2})],
)
def test_unicycle_steering_matches_steering_through_pymunk(name: str, params: dict) -> None:
    # Reference: the unicycle drive re-aimed at every substep with pymunk's own API.
    scenario = load_scenario(name, **params)
    world, reference = World(scenario, "unicycle"), World(scenario, "unicycle")
    dt = scenario.physics_dt
    rng = np.random.default_rng(9)
    for _ in range(80):
        commands, _ = _random_commands(world, rng)
        world.set_commands(commands)
        clipped = reference.dynamics.clip(commands, reference.max_speeds, reference.max_turn_rates)
        for control, (_, turn_rate) in zip(reference.control_bodies, clipped, strict=True):
            control.angular_velocity = float(turn_rate)
        world.step()
        for substep in range(scenario.substeps):
            for body, control, (speed, turn_rate) in zip(
                reference.robot_bodies, reference.control_bodies, clipped.tolist(), strict=True
            ):
                heading = body.angle + turn_rate * dt
                control.velocity = (speed * math.cos(heading), speed * math.sin(heading))
            time_s = (reference.steps * scenario.substeps + substep) * dt
            for body, mover in zip(reference.moving_bodies, scenario.moving_obstacles, strict=True):
                start, end = mover.motion.position(time_s), mover.motion.position(time_s + dt)
                body.velocity = tuple((end - start) / dt)
            reference.space.step(dt)
            for body, mover in zip(reference.moving_bodies, scenario.moving_obstacles, strict=True):
                body.position = tuple(mover.motion.position(time_s + dt))
        reference.steps += 1
        assert _pymunk_motion(world.robot_bodies) == _pymunk_motion(reference.robot_bodies)
        assert _pymunk_motion(world.control_bodies) == _pymunk_motion(reference.control_bodies)


@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
def test_worlds_without_in_place_motion_behave_the_same(
    dynamics: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A pymunk whose body layout is not the checked one gets the accessors instead of views
    # of the body structs: the same rollout, bit for bit.
    from panelnav.envs import world as world_module

    scenario = load_scenario("random_clutter", n_robots=4, n_moving=2, seed=7)
    fast = World(scenario, dynamics)
    monkeypatch.setattr(world_module, "_IN_PLACE", False)
    slow = World(scenario, dynamics)
    assert not isinstance(slow._control_words[0], memoryview)
    rng = np.random.default_rng(3)
    for step in range(60):
        commands, _ = _random_commands(fast, rng)
        if step == 30:
            fast.deactivate(2, arrived=True)
            slow.deactivate(2, arrived=True)
        fast.set_commands(commands)
        slow.set_commands(commands)
        assert fast.step() == slow.step()
        assert _state(fast) == _state(slow)
        for a, b in zip(fast.robot_state(), slow.robot_state(), strict=True):
            assert a.tobytes() == b.tobytes()

"""The panel method as the reference policy, in the physics environment.

On the paper's three scenarios, with both dynamics, every robot must reach its goal within the
scenario's time limit with zero contacts of any kind, and every field the planner followed
must satisfy the convergence condition ``a_max > 0`` and ``0 < -Omega < g``. Arrival times are
printed beside the paper's (run with ``-s`` to see them).
"""

from __future__ import annotations

import numpy as np
import pytest

from panelnav.envs import nav_v0
from panelnav.planners import PanelPolicy

PAPER_ARRIVALS_S = {
    "paper_example_1": {"robot_0": 58.0, "robot_1": 50.0, "robot_2": 27.0},
    "paper_example_2": {"robot_3": 132.0, "robot_1": 150.0, "robot_0": 173.0},
    "paper_hardware": {},
}


def run_panel(
    scenario: str, dynamics: str, mode: str = "robust", config: dict | None = None, **params
):
    """One episode; returns arrival times, contact events and the count of followed fields that
    did not converge. ``config``: planner settings (``PanelPolicy`` keywords)."""
    env = nav_v0.parallel_env(scenario=scenario, dynamics=dynamics, scenario_params=params)
    policy = PanelPolicy(mode=mode, **(config or {}))
    policy.reset(seed=0)
    env.reset(seed=0)
    arrivals: dict[str, float] = {}
    contacts: list = []
    unconverged = 0
    followed = 0
    while env.agents:
        live = np.array([a in env.agents for a in env.unwrapped.possible_agents])
        actions = policy.act(env)
        diagnostics = policy.last_plan.diagnostics
        moving = live & ~diagnostics["held"] & ~diagnostics["snapped"]
        moving &= ~diagnostics["escaped_stagnation"] & ~diagnostics["escaped_inside"]
        # Dodging a moving obstacle or driving a clear straight line (a failed field's, or the
        # final approach to a goal only the inflation covers) is not following the field.
        moving &= ~diagnostics["dodged"] & ~diagnostics["straight"]
        moving &= ~diagnostics["final_approach"]
        followed += int(moving.sum())
        unconverged += int((moving & ~diagnostics["converged"]).sum())
        _, _, terminations, _, infos = env.step(actions)
        for agent, info in infos.items():
            contacts.extend((agent, *c) for c in info["new_contacts"])
            if terminations[agent] and info["arrived"]:
                arrivals[agent] = info["time_s"]
    return env, arrivals, contacts, unconverged, followed


@pytest.mark.slow
@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
@pytest.mark.parametrize("scenario", ["paper_example_1", "paper_example_2", "paper_hardware"])
def test_panel_method_solves_the_paper_scenarios_without_contact(scenario, dynamics) -> None:
    env, arrivals, contacts, unconverged, followed = run_panel(scenario, dynamics)
    n = len(env.unwrapped.possible_agents)
    paper = PAPER_ARRIVALS_S[scenario]
    print(
        f"\n{scenario} ({dynamics}): arrivals (ours / paper) ",
        {a: (round(t, 1), paper.get(a)) for a, t in sorted(arrivals.items())},
    )
    assert len(arrivals) == n, f"only {sorted(arrivals)} arrived"
    assert max(arrivals.values()) <= env.unwrapped.time_limit_s
    assert contacts == []
    assert env.unwrapped.world.max_penetration_m == 0.0
    assert followed > 0 and unconverged == 0


@pytest.mark.slow
@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
@pytest.mark.parametrize(
    ("scenario", "params"),
    [
        ("circle_swap", {"n": 8}),
        ("corridor_swap", {}),
        ("crossing", {}),
        ("doorway", {}),
        ("random_clutter", {"seed": 3}),
        ("random_clutter", {"seed": 5, "n_robots": 4, "n_obstacles": 6, "n_moving": 2}),
    ],
)
def test_panel_method_on_standard_scenarios(scenario, params, dynamics) -> None:
    env, arrivals, contacts, unconverged, _ = run_panel(scenario, dynamics, **params)
    assert len(arrivals) == len(env.unwrapped.possible_agents)
    assert contacts == [] and unconverged == 0


DENSE_CLUTTER = {"n_robots": 6, "n_obstacles": 8, "n_moving": 1, "seed": 119}


@pytest.mark.slow
@pytest.mark.parametrize("dynamics", ["holonomic", "unicycle"])
def test_with_the_walls_as_mirrors_no_robot_slides_along_a_wall_for_ever(dynamics) -> None:
    # Dense clutter seed 119: without the walls as mirror lines (the default) a robot slides
    # to and fro along the bottom wall until the time limit; with them every robot arrives.
    env, arrivals, contacts, unconverged, _ = run_panel(
        "random_clutter", dynamics, config={"wall_image_range_m": 0.45}, **DENSE_CLUTTER
    )
    assert len(arrivals) == len(env.unwrapped.possible_agents)
    assert contacts == [] and unconverged == 0
    env, arrivals, _, _, _ = run_panel("random_clutter", dynamics, **DENSE_CLUTTER)
    assert len(arrivals) < len(env.unwrapped.possible_agents)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper_example_1", "crossing"])
def test_the_local_solver_drives_the_scenarios_too(scenario) -> None:
    # With so few robots the local solver keeps every robot exactly (those stuck to a wall in
    # the obstacle block), so the passage test must ask every field, as the exact solver does.
    env, arrivals, contacts, unconverged, _ = run_panel(
        scenario, "holonomic", config={"solver": "local"}
    )
    assert len(arrivals) == len(env.unwrapped.possible_agents)
    assert contacts == [] and unconverged == 0


def test_paper_mode_is_the_literal_algorithm_and_moves_robots() -> None:
    """Paper mode runs the published algorithm; it need not finish (spec §3), but it plans."""
    env = nav_v0.parallel_env(scenario="paper_example_1")
    env.reset(seed=0)
    policy = PanelPolicy(mode="paper")
    actions = policy.act(env)
    assert set(actions) == set(env.agents)
    speeds = np.hypot(*np.array(list(actions.values())).T)
    assert np.isclose(speeds.max(), 1.0)  # the u_max robot moves at v_max
    assert policy.last_plan.diagnostics["converged"].all()

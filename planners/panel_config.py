"""Configuration of the multi-robot panel-method planner: the paper and robust modes.

Every fix of spec §3 is a field of :class:`PanelConfig`, so each can be switched on its own.
Lengths in metres, times in seconds, angles in degrees where a name says so.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from panelnav.planners.geometry import (
    check_non_negative,
    check_positive,
)
from panelnav.planners.panel import (
    ILL_CONDITIONED,
    check_field_parameters,
)

Mode = Literal["paper", "robust"]
Inflation = Literal["circumradius", "half_largest_dimension"]
RobotObstacle = Literal["inflated", "doubled"]
Solver = Literal["block", "naive", "local"]
ConditionEstimate = Literal["global", "per_robot", "off"]


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------

_MODE_DEFAULTS: dict[str, dict[str, Any]] = {
    "robust": {
        "inflation": "circumradius",
        "robot_obstacle": "inflated",
        "union_panels": True,
        "merge_gap_m": 0.03,
        "arrival_radius_m": 0.01,
        "arrived_as_obstacles": True,
        "arrived_leave_u_max": True,
        "hold_on_nonpositive_a_max": True,
        "symmetry_rel_tol": 0.03,
        "low_speed_hold_fraction": 0.25,
        "escape_from_inside": True,
        "goal_proxy_margin_m": 0.05,
        "yield_angle_deg": 60.0,
        "moving_lookahead_s": 1.0,
        "dodge_moving_obstacles": True,
        "walls_limit_u_max": True,
        "wall_slide_fraction": 0.5,
        "straight_when_field_fails": True,
        "final_approach_m": 1.0,
        "body_approach_taper_m": 0.05,
    },
    "paper": {
        "inflation": "half_largest_dimension",
        "robot_obstacle": "doubled",
        "union_panels": False,
        "merge_gap_m": 0.0,
        "arrival_radius_m": 0.0,
        "arrived_as_obstacles": True,
        "arrived_leave_u_max": False,
        "hold_on_nonpositive_a_max": False,
        "symmetry_rel_tol": 0.0,
        "low_speed_hold_fraction": 0.0,
        "escape_from_inside": False,
        "goal_proxy_margin_m": 0.0,
        "moving_lookahead_s": 0.0,
        "dodge_moving_obstacles": False,
        "walls_limit_u_max": False,
        "wall_slide_fraction": 0.0,
        "straight_when_field_fails": False,
        "final_approach_m": 0.0,
        "body_approach_taper_m": 0.0,
    },
}


@dataclass(frozen=True)
class PanelConfig:
    """Settings of :class:`PanelMethodPlanner`, validated at construction.

    Fields left as None take the default of ``mode``: ``"paper"`` is the literal algorithm of
    the paper's §4 (spec §4), ``"robust"`` switches on the fixes of spec §3. Any fix can be
    set explicitly in either mode.
    """

    mode: Mode = "robust"
    """``"paper"`` or ``"robust"``: which defaults the None fields take."""
    uniform_speed: float = 1.0
    """U, speed of the uniform flow, m/s (paper: 1)."""
    goal_strength: float = 30.0
    """g, strength of the goal sink, m²/s (paper: 30)."""
    ratio: float = 0.99
    """a / a_max, in [0, 1) for convergence (paper: 0.99)."""
    inflation: Inflation | None = None
    """Obstacle inflation radius: ``"half_largest_dimension"`` of the largest robot (paper) or
    the largest robot ``"circumradius"`` (robust; covers a rotated robot, spec §3 fix 8)."""
    robot_obstacle: RobotObstacle | None = None
    """Other robots as rectangles ``"doubled"`` in size (paper) or their body ``"inflated"`` by
    the inflation radius (robust; contains the doubled rectangle)."""
    union_panels: bool | None = None
    """Panels on the boundary of the union of all bodies (robust, spec §3 fix 3) instead of on
    every edge (paper)."""
    merge_gap_m: float | None = None
    """Bodies closer than this are grown by it so they overlap, metres (robust 0.03, paper 0:
    off)."""
    max_panel_length_m: float | None = None
    """Split edges into panels no longer than this, metres; None keeps one panel per edge
    (spec §3 fix 7)."""
    arrival_radius_m: float | None = None
    """A robot this close to its goal is snapped onto it and leaves ``u_max``, metres (robust
    0.01, paper 0: off; spec §3 fix 1)."""
    arrived_as_obstacles: bool | None = None
    """Robots the environment marks arrived stay obstacles for the others (both modes; spec §3
    fix 2)."""
    arrived_leave_u_max: bool | None = None
    """Robots marked arrived do not count in ``u_max`` (robust); in paper mode they do, as the
    paper keeps every robot in the group."""
    hold_on_nonpositive_a_max: bool | None = None
    """A robot whose field has ``a_max <= 0``, fails the convergence condition (also: a singular
    system) or whose goal is covered by another body holds still for the cycle (robust; spec §3
    fix 4)."""
    straight_when_field_fails: bool | None = None
    """A robot that would hold because its field fails (``a_max <= 0``, the convergence
    condition fails, or a singular system) while its goal is free drives straight to the goal
    at its v_max when that segment keeps out of every other inflated body, instead of holding
    (robust; paper: off). A long constant-strength panel close to the goal (a goal just behind
    a parked robot in a corridor) can make ``a_max`` negative although the way is clear."""
    final_approach_m: float | None = None
    """A robot this close to its goal that would hold or escape because its goal or itself lies
    inside another inflated body (inflation is for planning; the robot may physically fit)
    drives straight to the goal when that segment keeps every other body, as it physically is,
    farther than the robot's circumradius plus :attr:`final_approach_margin_m` plus one
    control period of travel of it and the fastest robot, metres (robust 1.0; paper 0: off).
    The bodies are checked every cycle. A parked robot whose inflated corner covers the goal of
    another would otherwise keep it from its goal for ever."""
    final_approach_margin_m: float = 0.03
    """Clearance kept by the final approach beyond the robot's circumradius, metres."""
    symmetry_rel_tol: float | None = None
    """Relative tolerance on ``|u|`` for the symmetry step (robust 0.03; paper 0: exact
    equality; spec §3 fix 5)."""
    low_speed_hold_fraction: float | None = None
    """A robot planned slower than this fraction of its v_max holds still (robust 0.25, paper 0:
    off; spec §3 fix 6)."""
    escape_from_inside: bool | None = None
    """A robot whose position lies inside another body moves towards the nearest point of its
    field's boundary (robust), where the field is meaningless."""
    goal_proxy_margin_m: float | None = None
    """When every driving robot would hold and some goals are covered by active robots' bodies
    (swaps: each goal is another robot's start), those goals are moved this far outside the
    covering body for the cycle, metres (robust 0.05; paper 0: off). See :func:`goal_proxies`."""
    yield_angle_deg: float | None = None
    """A robot whose field turns by more than this because a passage is blocked for now (by a
    driving robot or a moving obstacle touching a static obstacle) waits instead, degrees
    (robust 60; paper None: off). See ``PanelMethodPlanner._passage_yield``."""
    moving_lookahead_s: float | None = None
    """A moving obstacle is the region it sweeps over this many seconds at its current
    velocity (robust 1.0; paper 0: its current polygon). A robot inside that region escapes
    from it, so a waiting robot steps aside."""
    dodge_moving_obstacles: bool | None = None
    """A robot inside the inflated region a moving obstacle sweeps over the look-ahead (it
    would be hit if it stayed) steps aside at its full speed, across the obstacle's line of
    travel, whatever its field says (robust; paper: off). A moving obstacle is kinematic and
    cannot be stopped, so neither holding nor the slow inside escape is safe there."""
    mover_taper_m: float = 0.15
    """With ``dodge_moving_obstacles``, a robot closer than this to a travelling obstacle's
    inflated swept region moves towards it no faster than ``v_max * gap / mover_taper_m``,
    metres (see :func:`approach_limited_velocities`); one that its current velocity takes in
    faster dodges. An obstacle standing still is a body of every field like the others."""
    body_approach_taper_m: float | None = None
    """A robot following its field closer than this to the inflated body of a static obstacle,
    or of a robot standing still this cycle (parked, or held), moves towards it no faster than
    ``v_max * gap / max(taper, v_max * dt)``, ``gap`` being the distance from its centre to the
    body, so that no step crosses into it, metres (robust 0.05; paper 0: off). The field's
    normal velocity vanishes at each panel's control point only: along a long panel beside
    another body (a slot between an obstacle and a robot), the flow between control points
    can lead into the panel's body."""
    walls_limit_u_max: bool | None = None
    """The symmetry step and the ``u_max`` normalisation see each field as the arena walls let
    the robot follow it (a full-speed step along the field, wall-limited, scaled back to
    ``|u|``), so a robot whose field points into a wall does not set everyone's pace and
    freeze the others (robust; paper: off, and walls only limit the final velocities)."""
    wall_slide_fraction: float | None = None
    """With ``walls_limit_u_max``, a robot whose field the walls cut to less than this fraction
    of ``|u|`` (the field points mostly into a wall or a corner) slides along the wall instead,
    at ``|u|``, in the wall direction that leads most towards its goal, when that direction
    is free of every other inflated body for ``wall_slide_lookahead_m`` (robust: 0.5; paper
    and 0: off). Walls are not panels, so next to a wall the field can point into it: the
    outflow of nearby obstacles' sources has nowhere else to go."""
    wall_slide_lookahead_m: float = 0.3
    """Length of the stretch along the wall that must be free for a slide, metres."""
    wall_image_range_m: float = 0.0
    """A robot closer than this to the mirror line of an arena wall (the wall face moved in by
    the robot's enclosing radius) whose free-space field leads into the wall follows its field
    solved with that wall as a mirror (and the other axis's nearer wall faded in towards a
    corner), blended with its free-space field (:mod:`~panelnav.planners.wall_images`),
    metres (0: off, the default in both modes; 0.45 is the tested setting). On dense random
    clutter it frees robots that slid along a wall for ever, but where the half- and
    quarter-plane fields disagree a robot can step to and fro between them, and it cost one
    of the 50 seeds of ``clutter50``, so it is an option (see the README)."""
    wall_image_full_m: float = 0.15
    """Within this distance of a mirror line the mirrored field alone is followed; between it and
    ``wall_image_range_m`` the blend weight falls linearly to 0, metres."""
    wall_image_max_panels: int = 400
    """Fields with more panels than this are not mirrored (each mirrored field is a dense solve
    of its own)."""
    wall_extension_m: float = 3.0
    """Static obstacles touching an arena wall are continued this far beyond it, metres (see
    :func:`wall_extensions`)."""
    wall_buffer_m: float = 0.03
    """Arena walls are not panels (they would enclose the field); a robot's enclosing disc keeps
    this gap to them, metres (see :func:`wall_limited_velocities`)."""
    wall_taper_m: float = 0.15
    """Within this distance of the buffer the speed towards a wall falls to 0, metres."""
    stagnation_speed_ratio: float = 1e-3
    """``|u| < stagnation_speed_ratio * U`` marks a stagnation point (paper §5)."""
    escape_speed_fraction: float = 0.2
    """Speed of stagnation and inside escapes as a fraction of v_max."""
    solver: Solver = "block"
    """``"block"``: one factorisation and block removal (exact); ``"naive"``: a dense solve per
    robot (exact, slow reference); ``"local"``: nearest robots exactly, far robots as multipoles
    (approximate, for very many robots)."""
    condition_estimate: ConditionEstimate = "global"
    """How the ``condition`` diagnostic is computed by the block solver: ``"global"`` (the
    all-panel matrix, same for every robot), ``"per_robot"`` (Hager estimate of each J_k) or
    ``"off"``."""
    local_neighbours: int = 7
    """Number of nearest robots whose panels the ``"local"`` solver treats exactly (7: about
    as accurate as 8, 8 % faster at 1000 robots; see ``local_fields.solve_fields_local``)."""
    local_goal_neighbours: int = 4
    """Number of robots nearest to each goal that the ``"local"`` solver treats exactly."""
    condition_limit: float = ILL_CONDITIONED
    """Condition number above which a field counts as ill-conditioned (diagnostic only)."""

    def __post_init__(self) -> None:
        if self.mode not in _MODE_DEFAULTS:
            raise ValueError(f"mode must be 'paper' or 'robust', got {self.mode!r}")
        for name, value in _MODE_DEFAULTS[self.mode].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        check_field_parameters(self.uniform_speed, self.goal_strength, self.ratio)
        _check_choice(self.inflation, ("circumradius", "half_largest_dimension"), "inflation")
        _check_choice(self.robot_obstacle, ("inflated", "doubled"), "robot_obstacle")
        _check_choice(self.solver, ("block", "naive", "local"), "solver")
        _check_choice(self.condition_estimate, ("global", "per_robot", "off"), "condition_estimate")
        for name in (
            "union_panels",
            "arrived_as_obstacles",
            "arrived_leave_u_max",
            "hold_on_nonpositive_a_max",
            "escape_from_inside",
            "dodge_moving_obstacles",
            "walls_limit_u_max",
            "straight_when_field_fails",
        ):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        for name in (
            "merge_gap_m",
            "arrival_radius_m",
            "symmetry_rel_tol",
            "goal_proxy_margin_m",
            "moving_lookahead_s",
            "final_approach_m",
            "final_approach_margin_m",
            "wall_image_range_m",
            "wall_image_full_m",
            "body_approach_taper_m",
        ):
            check_non_negative(getattr(self, name), name)
        for name in ("low_speed_hold_fraction", "escape_speed_fraction", "wall_slide_fraction"):
            value = check_non_negative(getattr(self, name), name)
            if value > 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        check_non_negative(self.stagnation_speed_ratio, "stagnation_speed_ratio")
        check_non_negative(self.wall_buffer_m, "wall_buffer_m")
        check_positive(self.wall_taper_m, "wall_taper_m")
        check_positive(self.mover_taper_m, "mover_taper_m")
        check_positive(self.wall_extension_m, "wall_extension_m")
        check_positive(self.wall_slide_lookahead_m, "wall_slide_lookahead_m")
        if self.yield_angle_deg is not None and not 0.0 < self.yield_angle_deg < 180.0:
            raise ValueError(
                f"yield_angle_deg must be in (0, 180) or None, got {self.yield_angle_deg!r}"
            )
        if self.max_panel_length_m is not None:
            check_positive(self.max_panel_length_m, "max_panel_length_m")
        for name in ("local_neighbours", "local_goal_neighbours", "wall_image_max_panels"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
        check_positive(self.condition_limit, "condition_limit")

    @classmethod
    def paper(cls, **overrides: Any) -> PanelConfig:
        """The literal algorithm of the paper's §4 (for reproduction); fields can be overridden."""
        return cls(mode="paper", **overrides)

    @classmethod
    def robust(cls, **overrides: Any) -> PanelConfig:
        """The default: the paper's algorithm with the fixes of spec §3."""
        return cls(mode="robust", **overrides)

    def replace(self, **changes: Any) -> PanelConfig:
        """A copy with some fields changed (validated again). Fields already resolved from a
        mode keep their values, so use :meth:`paper` or :meth:`robust` to switch mode."""
        return dataclasses.replace(self, **changes)


def _check_choice(value: object, choices: tuple[str, ...], name: str) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")

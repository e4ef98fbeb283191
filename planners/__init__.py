"""Scripted planners: geometry in, world-frame velocities out (no physics, no env internals).

The panel method (harmonic potential fields from source panels, Fahimi, Nataraj and
Ashrafiuon, Robotica 2009) is the reference; ORCA, a classical potential field and
straight-to-goal are the classical baselines. :mod:`panelnav.planners.policy` turns any of
them into a policy that drives the environment.
"""

from panelnav.planners.base import Planner, PlanResult
from panelnav.planners.policy import PanelPolicy, PlannerPolicy, Policy, panel_policy
from panelnav.planners.tracking import TrackerConfig, UnicycleTracker

__all__ = [
    "PanelPolicy",
    "PlanResult",
    "Planner",
    "PlannerPolicy",
    "Policy",
    "TrackerConfig",
    "UnicycleTracker",
    "panel_policy",
]

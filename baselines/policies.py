"""The policy registry: every policy the harness and the command line know, by name.

``make_policy(spec)`` builds a fresh :class:`~panelnav.planners.policy.Policy` from a string:

- ``panel`` (robust mode), ``panel-paper`` (the literal published algorithm);
- ``orca``, ``apf`` (classical potential field), ``straight`` (straight to the goal);
- a stable-baselines3 model file: ``PATH.zip`` (algorithm read from the file) or
  ``ALGO:PATH`` (e.g. ``ppo:runs/agent.zip``), acting on each live robot's observation with
  one shared network (parameter sharing); a residual model saved by ``panelnav train``
  (``variant = "residual"`` in its metadata) is loaded with its reference planner.

Planner modules are imported only when their policy is made, so the registry works with
whatever planners are installed; a missing one gives an error that says which module. New
policies are added with :func:`register_policy`.
"""

from __future__ import annotations

import importlib
import json
import pickle
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from panelnav.planners.policy import PlannerPolicy, Policy


class PolicyError(ValueError):
    """A policy spec cannot be turned into a policy."""


@dataclass(frozen=True)
class PolicyEntry:
    """A registered policy."""

    name: str
    """Registry name (the spec string)."""
    factory: Callable[[], Policy]
    """Makes a fresh policy."""
    description: str
    """One line for listings."""
    module: str | None = None
    """The module the policy needs, if any (checked by :func:`policy_available`)."""


POLICIES: dict[str, PolicyEntry] = {}
"""Registered policies by name."""


def register_policy(
    name: str, factory: Callable[[], Policy], description: str, module: str | None = None
) -> None:
    """Register ``factory`` under ``name`` (replacing an entry of that name)."""
    POLICIES[name] = PolicyEntry(name, factory, description, module)


def _planner(module: str, cls: str, name: str) -> Callable[[], Policy]:
    def factory() -> Policy:
        try:
            planner_cls = getattr(importlib.import_module(module), cls)
        except (ImportError, AttributeError) as error:
            raise PolicyError(
                f"policy {name!r} needs {module}.{cls}, which cannot be imported: {error}"
            ) from error
        return PlannerPolicy(planner_cls(), name=name)

    return factory


def _panel(mode: str, name: str, **config: Any) -> Callable[[], Policy]:
    def factory() -> Policy:
        try:
            from panelnav.planners.policy import PanelPolicy

            policy = PanelPolicy(mode=mode, **config)
        except ImportError as error:
            raise PolicyError(
                f"policy {name!r} needs panelnav.planners.multi, which cannot be imported: {error}"
            ) from error
        policy.name = name
        return policy

    return factory


register_policy(
    "panel",
    _panel("robust", "panel"),
    "panel method, robust mode (the reference planner)",
    "panelnav.planners.multi",
)
register_policy(
    "panel-paper",
    _panel("paper", "panel-paper"),
    "panel method exactly as published (Fahimi et al. 2009)",
    "panelnav.planners.multi",
)
register_policy(
    "panel-mirrors",
    _panel("robust", "panel-mirrors", wall_image_range_m=0.45),
    "panel method, robust mode, arena walls as mirror lines (an option)",
    "panelnav.planners.multi",
)
register_policy(
    "panel-local",
    _panel("robust", "panel-local", solver="local"),
    "panel method, robust mode, neighbour + far-field approximation (for hundreds of robots)",
    "panelnav.planners.multi",
)
register_policy(
    "orca",
    _planner("panelnav.planners.orca", "OrcaPlanner", "orca"),
    "optimal reciprocal collision avoidance (pyrvo)",
    "panelnav.planners.orca",
)
register_policy(
    "apf",
    _planner("panelnav.planners.apf", "PotentialFieldPlanner", "apf"),
    "classical artificial potential field (Khatib-style)",
    "panelnav.planners.apf",
)
register_policy(
    "straight",
    _planner("panelnav.planners.straight", "StraightToGoalPlanner", "straight"),
    "drive straight at the goal (lower bound)",
    "panelnav.planners.straight",
)


def policy_available(name: str) -> tuple[bool, str]:
    """Whether registered policy ``name`` can be made here, and why not if it cannot."""
    entry = POLICIES.get(name)
    if entry is None:
        return False, f"unknown policy {name!r}"
    if entry.module is None:
        return True, ""
    try:
        importlib.import_module(entry.module)
    except ImportError as error:
        return False, f"{entry.module} cannot be imported: {error}"
    return True, ""


# -- stable-baselines3 ------------------------------------------------------------------------

SB3_ALGORITHMS = ("ppo", "sac", "td3", "a2c", "ddpg")
"""Algorithms accepted in ``ALGO:PATH`` specs (stable-baselines3 class names, lower case)."""


def _model_data(path: str | Path) -> dict[str, Any]:
    """The JSON ``data`` member of a stable-baselines3 model zip."""
    try:
        with zipfile.ZipFile(path) as archive:
            return json.loads(archive.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as error:
        raise PolicyError(f"{path}: not a stable-baselines3 model file ({error})") from None


def model_metadata(path: str | Path) -> dict[str, Any]:
    """The ``panelnav_metadata`` a model saved by ``panelnav train`` carries ({} if none)."""
    metadata = _model_data(path).get("panelnav_metadata")
    return metadata if isinstance(metadata, dict) else {}


def detect_sb3_algorithm(path: str | Path) -> str:
    """The algorithm that saved the stable-baselines3 model at ``path`` (``ppo``, ``sac``, ...).

    Reads the ``data`` member of the zip: off-policy algorithms name their own policy module
    (``stable_baselines3.sac.policies``); PPO and A2C share one, and are told apart by PPO's
    clipping range.
    """
    data = _model_data(path)
    module = str(data.get("policy_class", {}).get("__module__", ""))
    for algo in ("sac", "td3", "ddpg"):
        if f".{algo}." in module:
            return algo
    if "clip_range" in data:
        return "ppo"
    if "normalize_advantage" in data or "rms_prop_eps" in data:
        return "a2c"
    raise PolicyError(f"{path}: cannot tell the algorithm; use a spec like 'ppo:{path}'")


class SB3Policy:
    """A stable-baselines3 model as a policy: one shared network acts for every live robot.

    Each step, the observations of ``env.agents`` are stacked into one batch and passed to
    ``model.predict(batch, deterministic=True)``. If observation normalisation statistics are
    given (a pickled ``VecNormalize``), observations are normalised with them first.

    Args:
        path: the model's ``.zip`` file.
        algo: ``ppo``, ``sac``, ... (default: read from the file, see
            :func:`detect_sb3_algorithm`).
        vecnormalize: a pickled ``VecNormalize`` whose observation statistics the model was
            trained with (default: ``vecnormalize.pkl`` beside the model, if present).
        device: torch device for the network.
        name: label for tables (default: the file's stem).
    """

    def __init__(
        self,
        path: str | Path,
        algo: str | None = None,
        vecnormalize: str | Path | None = None,
        device: str = "cpu",
        name: str | None = None,
    ) -> None:
        path = Path(path)
        if not path.is_file():
            raise PolicyError(f"{path}: no such model file")
        try:
            import stable_baselines3
        except ImportError as error:
            raise PolicyError(
                "learned policies need stable-baselines3: pip install 'panelnav[rl]'"
            ) from error
        algo = (algo or detect_sb3_algorithm(path)).lower()
        if algo not in SB3_ALGORITHMS:
            raise PolicyError(f"algorithm: expected one of {SB3_ALGORITHMS}, got {algo!r}")
        cls = getattr(stable_baselines3, algo.upper())
        self.model = cls.load(str(path), device=device)
        self.algo = algo
        self.path = path
        self.name = name or path.stem
        if vecnormalize is None and (path.parent / "vecnormalize.pkl").is_file():
            vecnormalize = path.parent / "vecnormalize.pkl"
        self.normalizer = None
        if vecnormalize is not None:
            with open(vecnormalize, "rb") as file:
                self.normalizer = pickle.load(file)

    def reset(self, seed: int | None = None) -> None:
        """New episode. Nothing to reseed: actions are deterministic (and seeding SB3 would
        reseed torch and numpy process-wide)."""

    def act(
        self, env: Any, observations: dict[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """Deterministic actions for every agent in ``env.agents`` from its observation."""
        if observations is None:
            raise ValueError(f"{self.name}: a learned policy needs the env's observations")
        agents = list(env.agents)
        if not agents:
            return {}
        batch = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])
        if self.normalizer is not None:
            batch = self.normalizer.normalize_obs(batch).astype(np.float32)
        actions, _ = self.model.predict(batch, deterministic=True)
        actions = np.asarray(actions, dtype=np.float32).reshape(len(agents), -1)
        return {a: actions[k] for k, a in enumerate(agents)}


def _is_model_spec(spec: str) -> bool:
    head, sep, rest = spec.partition(":")
    return spec.endswith(".zip") or (bool(sep) and head.lower() in SB3_ALGORITHMS and bool(rest))


def make_policy(spec: str | Callable[[], Policy]) -> Policy:
    """A fresh policy from a registry name, a model spec (``PATH.zip``, ``ALGO:PATH``) or a
    zero-argument factory (which must be picklable to use worker processes)."""
    if callable(spec):
        policy = spec()
        if not isinstance(policy, Policy):
            raise PolicyError(f"{spec!r} did not return a policy (name, reset, act)")
        return policy
    if not isinstance(spec, str) or not spec:
        raise PolicyError(f"policy: expected a name or a model path, got {spec!r}")
    if spec in POLICIES:
        return POLICIES[spec].factory()
    if _is_model_spec(spec):
        head, sep, rest = spec.partition(":")
        algo, path = (
            (head.lower(), rest) if sep and head.lower() in SB3_ALGORITHMS else (None, spec)
        )
        if not Path(path).is_file():
            raise PolicyError(f"{path}: no such model file")
        if model_metadata(path).get("variant") == "residual":
            # a residual agent corrects the panel method's command: its own loader wires both
            from panelnav.baselines.train import load_policy

            return load_policy(path)
        return SB3Policy(path, algo=algo)
    known = ", ".join(sorted(POLICIES))
    raise PolicyError(f"unknown policy {spec!r} (known: {known}, or a PATH.zip model)")


def policy_label(spec: str | Callable[[], Policy]) -> str:
    """The name a spec's policy appears under in tables, without building it."""
    if callable(spec):
        return str(getattr(spec, "__name__", "policy"))
    if spec in POLICIES:
        return spec
    if _is_model_spec(spec):
        head, sep, rest = spec.partition(":")
        path = rest if sep and head.lower() in SB3_ALGORITHMS else spec
        return Path(path).stem
    return spec


def validate_policy_spec(spec: str) -> None:
    """Fail early (with a clear message) for a spec that cannot work, without building it."""
    if spec in POLICIES:
        ok, why = policy_available(spec)
        if not ok:
            raise PolicyError(f"policy {spec!r} is not available: {why}")
        return
    if _is_model_spec(spec):
        head, sep, rest = spec.partition(":")
        path = Path(rest if sep and head.lower() in SB3_ALGORITHMS else spec)
        if not path.is_file():
            raise PolicyError(f"{path}: no such model file")
        return
    known = ", ".join(sorted(POLICIES))
    raise PolicyError(f"unknown policy {spec!r} (known: {known}, or a PATH.zip model)")


__all__ = [
    "POLICIES",
    "SB3_ALGORITHMS",
    "PolicyEntry",
    "PolicyError",
    "SB3Policy",
    "detect_sb3_algorithm",
    "make_policy",
    "model_metadata",
    "policy_available",
    "policy_label",
    "register_policy",
    "validate_policy_spec",
]

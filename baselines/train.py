"""Train learned baselines on ``nav_v0`` with stable-baselines3 PPO and one shared policy.

Variants (``Args.variant``):

- ``ppo``: PPO from scratch.
- ``bc``: behaviour cloning of the expert (panel method) demonstrations; no RL.
- ``bc_ppo``: behaviour cloning, then PPO fine-tuning from the cloned actor and critic.
- ``residual``: PPO on corrections to the expert's command (``panelnav.baselines.residual``).

Every robot is one learner slot of :class:`~panelnav.baselines.vec_env.SharedPolicyVecEnv`
(parameter sharing); the network scales observations by their ``Box`` bounds inside itself
(:class:`~panelnav.baselines.networks.BoundsScaledExtractor`), so the saved ``model.zip`` acts on
raw env observations: ``PPO.load(path).predict(obs, deterministic=True)``. The model carries
its training metadata (variant, env options, residual settings) in the attribute
``panelnav_metadata``.

Run ``panelnav train --help`` or ``python -m panelnav.baselines.train --help``. Outputs in
``out_dir``: ``model.zip``, ``checkpoints/``, ``tb/`` (TensorBoard), ``args.json`` and
``train_log.json`` (wall times, demonstration and cloning statistics); with demonstrations
also ``demonstrations.npz``, and for ``bc_ppo`` the cloned model before fine-tuning,
``bc_model.zip``.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import itertools
import json
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pettingzoo import ParallelEnv

VARIANTS = ("ppo", "bc", "bc_ppo", "residual")
"""Training variants; see the module docstring."""


@dataclass(frozen=True)
class Args:
    """Everything a training run depends on. Steps are robot-steps (one robot, one control
    period); with ``n_slots`` slots one VecEnv step is ``n_slots`` robot-steps."""

    variant: str = "ppo"
    """One of ``ppo``, ``bc``, ``bc_ppo``, ``residual``."""
    scenario: str = "open_single"
    """Built-in scenario name (or a scenario file path)."""
    scenario_params: dict[str, Any] = field(default_factory=dict)
    """Keyword overrides of the built-in scenario, e.g. ``{"n_robots": 4}``."""
    randomize_scenario: bool = False
    """New seeded layout on every reset (``random_clutter``)."""
    dynamics: str = "holonomic"
    """``holonomic`` or ``unicycle``."""
    collision: str = "continue"
    """Env option ``collision``: ``continue`` or ``terminate``."""
    reward_weights: dict[str, float] = field(default_factory=dict)
    """Training-reward overrides of ``RewardWeights`` fields, e.g. ``{"progress": 5.0}``
    (evaluation never uses rewards: the harness scores episodes by their metrics)."""
    seed: int = 0
    """Seeds torch (network init, action sampling), the VecEnv's reset seeds and the
    demonstrations."""
    total_timesteps: int = 100_000
    """PPO budget, robot-steps (ignored by ``bc``)."""
    n_slots: int = 8
    """Learner robots per VecEnv step (SB3's ``n_envs``)."""
    n_steps: int = 128
    """Steps per slot per PPO rollout (rollout size ``n_slots * n_steps``)."""
    batch_size: int = 256
    """PPO minibatch size, robot-steps."""
    n_epochs: int = 10
    """PPO epochs per rollout."""
    learning_rate: float = 3e-4
    """Adam step size of PPO."""
    gamma: float = 0.99
    """Discount per control period."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO ratio clipping."""
    ent_coef: float = 0.0
    """Entropy bonus weight."""
    vf_coef: float = 0.5
    """Value loss weight."""
    max_grad_norm: float = 0.5
    """Gradient clipping norm."""
    target_kl: float | None = None
    """Stop a PPO epoch loop early above this KL (None: never)."""
    goal_features: bool = True
    """Append the goal's direction and squashed distance to the network's input features."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer widths of both the actor and the critic MLP."""
    log_std_init: float = -0.5
    """Initial log standard deviation of the Gaussian actions (action units)."""
    expert: str = "panel"
    """Demonstrating / reference policy: ``panel``, ``panel-paper`` or ``straight``."""
    demo_episodes: int = 20
    """Expert episodes recorded for ``bc`` and ``bc_ppo``."""
    bc_epochs: int = 30
    """Behaviour-cloning passes over the demonstrations."""
    bc_batch_size: int = 256
    """Behaviour-cloning minibatch size, robot-steps."""
    bc_learning_rate: float = 1e-3
    """Behaviour-cloning Adam step size."""
    bc_log_std: float = -1.0
    """``bc_ppo``: log standard deviation the cloned policy explores with in fine-tuning."""
    correction_scale: float = 0.5
    """``residual``: largest change per action component (action units)."""
    out_dir: str = "runs/ppo"
    """Output directory."""
    checkpoint_freq: int = 50_000
    """Save a checkpoint every this many robot-steps (0: none)."""
    tensorboard: bool = True
    """Write TensorBoard logs to ``out_dir/tb``."""
    progress_bar: bool = True
    """Show SB3's progress bar (needs ``rich``)."""
    torch_threads: int = 1
    """Torch intra-op threads (1 is fastest for these small networks on a loaded machine)."""
    verbose: int = 0
    """SB3 verbosity (0, 1 or 2)."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {VARIANTS}, got {self.variant!r}")
        for name in ("n_slots", "n_steps", "batch_size", "n_epochs", "torch_threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        for name in ("total_timesteps", "demo_episodes", "bc_epochs", "checkpoint_freq"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name}: expected an integer >= 0, got {value!r}")
        if self.variant in ("bc", "bc_ppo") and (self.demo_episodes < 1 or self.bc_epochs < 1):
            raise ValueError(f"{self.variant}: needs demo_episodes >= 1 and bc_epochs >= 1")
        if not 0.0 < self.correction_scale <= 2.0:
            raise ValueError(f"correction_scale: expected (0, 2], got {self.correction_scale}")
        if not isinstance(self.scenario_params, dict):
            raise ValueError(f"scenario_params: expected a dict, got {self.scenario_params!r}")
        if not isinstance(self.reward_weights, dict):
            raise ValueError(f"reward_weights: expected a dict, got {self.reward_weights!r}")
        object.__setattr__(self, "net_arch", tuple(int(w) for w in self.net_arch))

    def env_options(self) -> dict[str, Any]:
        """The ``nav_v0.parallel_env`` options of this run (JSON-ready)."""
        return {
            "scenario": self.scenario,
            "scenario_params": dict(self.scenario_params),
            "randomize_scenario": self.randomize_scenario,
            "dynamics": self.dynamics,
            "collision": self.collision,
            "reward_weights": dict(self.reward_weights),
        }


PRESETS: dict[str, dict[str, Any]] = {
    "open_single": {
        "scenario": "open_single",
        "total_timesteps": 40_000,
        "n_slots": 8,
        "n_steps": 128,
        "batch_size": 256,
        "learning_rate": 1e-3,
        "log_std_init": -0.5,
    },
    "random_clutter_4": {
        "scenario": "random_clutter",
        "scenario_params": {"n_robots": 4, "n_obstacles": 6, "n_moving": 1},
        "randomize_scenario": True,
        "n_slots": 16,
        "n_steps": 256,
        "batch_size": 1024,
        "n_epochs": 5,
        "learning_rate": 3e-4,
        "gamma": 0.99,
        "net_arch": (128, 128),
        "total_timesteps": 600_000,
        "demo_episodes": 16,
        "checkpoint_freq": 100_000,
    },
}
"""Named recipes (overrides of :class:`Args` defaults) used by the tests and the results."""


def field_docs(cls: type = Args) -> dict[str, str]:
    """The docstring under each field of a dataclass, by field name (for ``--help``)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, following in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(following, ast.Expr)
            and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str)
        ):
            docs[node.target.id] = " ".join(following.value.value.split())
    return docs


def make_env_factory(args: Args, residual: bool | None = None) -> Any:
    """A zero-argument builder of the run's ParallelEnv (residual-wrapped for ``residual``)."""
    from panelnav.envs import nav_v0

    options = args.env_options()
    wrap = args.variant == "residual" if residual is None else residual

    def make() -> ParallelEnv:
        env = nav_v0.parallel_env(**options)
        if wrap:
            from panelnav.baselines.residual import ResidualParallelEnv, make_reference

            return ResidualParallelEnv(env, make_reference(args.expert), args.correction_scale)
        return env

    return make


@dataclass
class TrainResult:
    """What :func:`train` produced."""

    model_path: Path
    """The saved model (``out_dir/model.zip``)."""
    model: Any
    """The trained PPO model (in memory)."""
    log: dict[str, Any]
    """The contents of ``train_log.json``."""


def train(args: Args) -> TrainResult:
    """Run one training job as described by ``args``; see the module docstring."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.utils import set_random_seed

    from panelnav.baselines.imitation import behaviour_clone, record_demonstrations
    from panelnav.baselines.networks import BoundsScaledExtractor
    from panelnav.baselines.residual import make_reference
    from panelnav.baselines.vec_env import SharedPolicyVecEnv, model_driver

    started = time.perf_counter()
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2))
    log: dict[str, Any] = {"args": dataclasses.asdict(args)}

    # -- seeding: torch's global RNG drives network init and action sampling (SB3 uses it);
    # the environments draw their reset seeds from the VecEnv's own generator.
    torch.set_num_threads(args.torch_threads)
    set_random_seed(args.seed)

    # -- the vectorised env: one slot per learner robot, others driven by the same policy.
    venv = SharedPolicyVecEnv(make_env_factory(args), n_slots=args.n_slots, seed=args.seed)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        learning_rate=args.learning_rate,
        gamma=args.gamma,
        gae_lambda=args.gae_lambda,
        clip_range=args.clip_range,
        ent_coef=args.ent_coef,
        vf_coef=args.vf_coef,
        max_grad_norm=args.max_grad_norm,
        target_kl=args.target_kl,
        policy_kwargs={
            "features_extractor_class": BoundsScaledExtractor,
            "features_extractor_kwargs": {"goal_slice": (0, 2) if args.goal_features else None},
            "net_arch": {"pi": list(args.net_arch), "vf": list(args.net_arch)},
            "log_std_init": args.log_std_init,
        },
        tensorboard_log=str(out / "tb") if args.tensorboard else None,
        seed=args.seed,
        device="cpu",
        verbose=args.verbose,
    )
    venv.set_driver(model_driver(model))

    # -- imitation: demonstrations from the expert, then behaviour cloning.
    if args.variant in ("bc", "bc_ppo"):
        demos = record_demonstrations(
            make_env_factory(args, residual=False),
            make_reference(args.expert),
            n_episodes=args.demo_episodes,
            seed=args.seed * 1_000_003 + 7,
            gamma=args.gamma,
            progress=args.progress_bar,
        )
        history = behaviour_clone(
            model.policy,
            demos,
            epochs=args.bc_epochs,
            batch_size=args.bc_batch_size,
            learning_rate=args.bc_learning_rate,
            seed=args.seed,
            progress=args.progress_bar,
        )
        log["demonstrations"] = {
            "robot_steps": len(demos),
            "episodes": args.demo_episodes,
            "expert_success_rate": float(np.mean(demos.episode_success_rates)),
            "wall_time_s": demos.wall_time_s,
        }
        log["behaviour_cloning"] = history
        demos.save(str(out / "demonstrations.npz"))
        if args.variant == "bc_ppo":
            # The cloned policy before fine-tuning is itself the ``bc`` result.
            _save(model, out / "bc_model.zip", args, "bc", time.perf_counter() - started)
            with torch.no_grad():
                model.policy.log_std.fill_(args.bc_log_std)

    # -- the PPO loop, with checkpoints (which carry the metadata too) and TensorBoard logs.
    if args.variant != "bc" and args.total_timesteps > 0:
        _set_metadata(model, args, args.variant, time.perf_counter() - started)
        callbacks = []
        if args.checkpoint_freq > 0:
            callbacks.append(
                CheckpointCallback(
                    save_freq=max(args.checkpoint_freq // args.n_slots, 1),
                    save_path=str(out / "checkpoints"),
                    name_prefix=args.variant,
                )
            )
        ppo_started = time.perf_counter()
        model.learn(
            total_timesteps=args.total_timesteps,
            callback=callbacks,
            tb_log_name=args.variant,
            progress_bar=args.progress_bar,
        )
        log["ppo"] = {
            "robot_steps": int(model.num_timesteps),
            "wall_time_s": time.perf_counter() - ppo_started,
            "env_copies": venv.n_copies,
        }

    # -- save: the model and the metadata the harness needs to rebuild the policy.
    log["wall_time_s"] = time.perf_counter() - started
    model_path = out / "model.zip"
    _save(model, model_path, args, args.variant, log["wall_time_s"])
    venv.close()
    (out / "train_log.json").write_text(json.dumps(log, indent=2))
    return TrainResult(model_path=model_path, model=model, log=log)


def _set_metadata(model: Any, args: Args, variant: str, wall_time_s: float) -> None:
    """Attach ``panelnav_metadata`` (variant, env options, seed, robot-steps, wall time;
    residual models also their correction scale and reference), saved with the model."""
    from panelnav.baselines.residual import METADATA_ATTRIBUTE

    metadata = {
        "variant": variant,
        "env_options": args.env_options(),
        "seed": args.seed,
        "robot_steps": int(model.num_timesteps),
        "wall_time_s": wall_time_s,
    }
    if variant == "residual":
        metadata |= {"correction_scale": args.correction_scale, "reference": args.expert}
    setattr(model, METADATA_ATTRIBUTE, metadata)


def _save(model: Any, path: Path, args: Args, variant: str, wall_time_s: float) -> None:
    """Save ``model`` with up-to-date metadata (see :func:`_set_metadata`)."""
    _set_metadata(model, args, variant, wall_time_s)
    model.save(str(path))


def load_policy(path: str | Path, name: str | None = None) -> Any:
    """The benchmark policy for a model saved by :func:`train`: a
    :class:`~panelnav.baselines.residual.ResidualPolicy` for residual models, else the
    harness's :class:`~panelnav.baselines.policies.SB3Policy`."""
    from stable_baselines3 import PPO

    from panelnav.baselines.residual import METADATA_ATTRIBUTE, ResidualPolicy

    path = Path(path)
    model = PPO.load(str(path), device="cpu")
    metadata = getattr(model, METADATA_ATTRIBUTE, None) or {}
    if metadata.get("variant") == "residual":
        return ResidualPolicy(model, name=name or path.stem)
    from panelnav.baselines.policies import SB3Policy

    return SB3Policy(path, algo="ppo", name=name or path.stem)


def main(argv: list[str] | None = None) -> None:
    """``python -m panelnav.baselines.train``: same options as ``panelnav train``."""
    import argparse

    from panelnav.baselines.train_cli import add_train_arguments, args_from_namespace

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_train_arguments(parser)
    result = train(args_from_namespace(parser.parse_args(argv)))
    print(f"saved {result.model_path} ({result.log['wall_time_s']:.0f} s)")


if __name__ == "__main__":
    main()

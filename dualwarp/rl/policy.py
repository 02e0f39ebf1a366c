"""PPO (rsl-rl 5.5) over :class:`dualwarp.rl.env.DualGripperEnv`: configuration, training, checkpoints.

One-step episodes make PPO a contextual bandit: ``num_steps_per_env`` = 1 (each iteration is one
batch of trials, one transition per env), ``gamma`` irrelevant (every step is terminal). The actor
outputs the two 6D orientations (a Gaussian over R^12, Gram-Schmidt in the env), the critic the
expected reward of the state.

Checkpoints (:func:`save_policy`) hold rsl-rl's own ``alg.save()`` dict plus the runner config
they were built with, written atomically; :func:`load_policy` rebuilds a runner on an env and
loads them. rsl-rl's per-iteration ``model_<it>.pt`` files and its TensorBoard logs go to the
runner's ``log_dir``.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import torch
from rsl_rl.runners import OnPolicyRunner

from dualwarp.io import atomic_file

__all__ = [
    "DOWNWARD_GRASPS",
    "POLICY_FORMAT",
    "load_policy",
    "make_runner",
    "ppo_config",
    "policy_actions",
    "save_policy",
    "train_policy",
]

POLICY_FORMAT = "dualwarp.rl.policy"

DOWNWARD_GRASPS = (0.0, 0.0, -1.0, 1.0, 0.0, 0.0) * 2
"""Default mean action of an untrained actor: both grippers approach straight down (-z) with the
finger axis along +x, i.e. top-down grasps at the prior's (mostly top) points, the orientations the
random sampler draws around the upward normals of rims and top edges."""


def ppo_config(
    *,
    hidden_dims: tuple[int, ...] = (256, 256, 128),
    learning_rate: float = 3e-4,
    entropy_coef: float = 0.005,
    init_std: float = 0.1,
    num_learning_epochs: int = 5,
    num_mini_batches: int = 4,
    save_interval: int = 50,
    initial_action: tuple[float, ...] | None = None,
) -> dict:
    """The rsl-rl 5.x runner configuration (a fresh dict; the runner mutates what it gets).

    Args:
        hidden_dims: hidden widths of the actor and critic MLPs.
        learning_rate: Adam learning rate (adaptive schedule on the KL).
        entropy_coef: entropy bonus.
        init_std: initial standard deviation of the Gaussian over each action component. Pick-up
            grasps are sharp in orientation (``python -m dualwarp.bench.grasp_noise``, CPU, 3 rounds
            of 32 pairs: the fixed top-down grasps succeed in 12.5 % of valid trials, 4.9 % with
            noise of std 0.1, 1.7 % at 0.15, none at 0.5), so exploring at 0.5 left PPO almost no
            successes to learn from (H100, 40 iterations: no better than random sampling).
        num_learning_epochs: PPO epochs per iteration.
        num_mini_batches: mini-batches per epoch (at most ``num_envs``).
        save_interval: iterations between rsl-rl's own checkpoints in the log directory.
        initial_action: mean action [12] of the untrained actor (its output layer's bias; weights
            scaled by 0.01 so that the state barely moves it at first); default
            :data:`DOWNWARD_GRASPS`; an empty tuple keeps rsl-rl's own initialisation (mean about 0:
            orientations spread over SO(3), mostly invalid spawns).
    """
    initial = DOWNWARD_GRASPS if initial_action is None else tuple(initial_action)
    return {
        "dualwarp": {"initial_action": [float(x) for x in initial] or None},
        "num_steps_per_env": 1,
        "save_interval": int(save_interval),
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "logger": "tensorboard",
        "check_for_nan": True,
        "actor": {
            "class_name": "rsl_rl.models.MLPModel",
            "hidden_dims": list(hidden_dims),
            "activation": "elu",
            "obs_normalization": True,
            "distribution_cfg": {
                "class_name": "rsl_rl.modules.GaussianDistribution",
                "init_std": float(init_std),
            },
        },
        "critic": {
            "class_name": "rsl_rl.models.MLPModel",
            "hidden_dims": list(hidden_dims),
            "activation": "elu",
            "obs_normalization": True,
        },
        "algorithm": {
            "class_name": "rsl_rl.algorithms.PPO",
            "num_learning_epochs": int(num_learning_epochs),
            "num_mini_batches": int(num_mini_batches),
            "clip_param": 0.2,
            "gamma": 0.0,
            "lam": 0.0,
            "value_loss_coef": 1.0,
            "entropy_coef": float(entropy_coef),
            "learning_rate": float(learning_rate),
            "max_grad_norm": 1.0,
            "schedule": "adaptive",
            "desired_kl": 0.01,
        },
    }


def make_runner(
    env, config: dict | None = None, *, log_dir: str | os.PathLike | None = None
) -> OnPolicyRunner:
    """An :class:`OnPolicyRunner` on ``env`` with a deep copy of ``config`` (default :func:`ppo_config`).

    ``num_mini_batches`` is capped at ``env.num_envs`` (one transition per env and iteration).
    """
    cfg = copy.deepcopy(config if config is not None else ppo_config())
    ours = cfg.pop("dualwarp", None) or {}
    cfg["algorithm"]["num_mini_batches"] = max(
        1, min(int(cfg["algorithm"]["num_mini_batches"]), env.num_envs)
    )
    runner = OnPolicyRunner(
        env, cfg, log_dir=None if log_dir is None else str(log_dir), device=str(env.device)
    )
    initial = ours.get("initial_action")
    if initial is not None:
        last = [m for m in runner.alg.actor.mlp.modules() if isinstance(m, torch.nn.Linear)][-1]
        if last.out_features != len(initial):
            raise ValueError(
                f"initial_action has {len(initial)} entries; the actor outputs {last.out_features}"
            )
        with torch.no_grad():
            last.weight.mul_(0.01)
            last.bias.copy_(torch.tensor(initial, dtype=last.bias.dtype, device=last.bias.device))
    runner.dualwarp_config = copy.deepcopy(config if config is not None else ppo_config())
    runner.dualwarp_config["algorithm"]["num_mini_batches"] = cfg["algorithm"]["num_mini_batches"]
    return runner


def train_policy(
    env,
    iterations: int,
    *,
    config: dict | None = None,
    log_dir: str | os.PathLike | None = None,
    runner: OnPolicyRunner | None = None,
) -> OnPolicyRunner:
    """Run ``iterations`` PPO iterations (each one batch of ``env.num_envs`` trials).

    Args:
        env: a :class:`dualwarp.rl.env.DualGripperEnv`.
        iterations: PPO iterations (>= 1).
        config: runner configuration (default :func:`ppo_config`); ignored when ``runner`` is given.
        log_dir: rsl-rl's log and checkpoint directory (None: no logs).
        runner: continue training this runner.

    Returns:
        The runner.
    """
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    runner = runner or make_runner(env, config, log_dir=log_dir)
    runner.learn(num_learning_iterations=int(iterations))
    return runner


def save_policy(path: str | os.PathLike, runner: OnPolicyRunner, *, info: dict | None = None) -> Path:
    """Write the runner's networks, optimiser and config to ``path`` atomically."""
    path = Path(path)
    payload = {
        "format": POLICY_FORMAT,
        "version": 1,
        "config": copy.deepcopy(getattr(runner, "dualwarp_config", runner.cfg)),
        "iteration": int(runner.current_learning_iteration),
        "contact_frame": getattr(runner.env, "contact_frame", "world"),
        "state": runner.alg.save(),
        "info": dict(info or {}),
    }
    with atomic_file(path, "wb") as f:
        torch.save(payload, f)
    return path


def load_policy(path: str | os.PathLike, env, *, log_dir: str | os.PathLike | None = None) -> OnPolicyRunner:
    """A runner on ``env`` with the networks and optimiser of the checkpoint at ``path``.

    Raises:
        FileNotFoundError: no file. ValueError: not a dualwarp policy checkpoint, one for other
        observation / action sizes, or one whose actions are read in another contact frame.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no policy checkpoint (train one with dualwarp.rl.collect)")
    try:
        d = torch.load(path, map_location=str(env.device), weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is reported the same way
        raise ValueError(f"{path}: not a readable policy checkpoint ({e})") from e
    if not isinstance(d, dict) or d.get("format") != POLICY_FORMAT or d.get("version") != 1:
        raise ValueError(f"{path}: not a {POLICY_FORMAT} version 1 checkpoint")
    frame = d.get("contact_frame", "world")  # checkpoints before contact frames acted in the world frame
    if frame != getattr(env, "contact_frame", "world"):
        raise ValueError(
            f"{path}: the policy's actions are in the {frame!r} contact frame, the env reads them in "
            f"{env.contact_frame!r} (pass contact_frame={frame!r}, or train a new policy)"
        )
    runner = make_runner(env, d["config"], log_dir=log_dir)
    try:
        runner.alg.load(d["state"], None, True)
    except RuntimeError as e:
        raise ValueError(f"{path}: policy does not fit this env's observation/action sizes ({e})") from e
    runner.current_learning_iteration = int(d["iteration"])
    runner.dualwarp_info = dict(d.get("info") or {})
    return runner


@torch.no_grad()
def policy_actions(runner: OnPolicyRunner, obs, *, stochastic: bool = False) -> torch.Tensor:
    """Actions [B, 12] of the runner's actor for observations ``obs`` (a TensorDict).

    Args:
        runner: a trained (or loaded) runner.
        obs: ``env.get_observations()``.
        stochastic: sample from the policy's Gaussian (True) or take its mean (False).
    """
    actor = runner.alg.get_policy()
    was = actor.training
    actor.eval()
    try:
        return actor(obs.to(runner.device), stochastic_output=stochastic).detach()
    finally:
        actor.train(was)

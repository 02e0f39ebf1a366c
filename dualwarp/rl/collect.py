"""RL-augmented collection: a round source whose grasps come from a trained policy (PPO or CEM).

:class:`RLRoundSource` wraps a :class:`dualwarp.trials.collect.EngineRoundSource` (same engine,
scanner, catalog, cameras and collaboration check) and plugs into :func:`dualwarp.trials.collect.collect`
unchanged, so RL data has the dataset format, resumption and exact positive counts of random data.
Per round: objects settle and are scanned, the prior's top points give the two contact points,
the policy's action turns (and shifts) the prior's grasps (:mod:`dualwarp.rl.actions`), and the
engine runs the pair with both solo replays (with the
base source's ``solo_replays="pair_successes"``: the pair alone, then its check engine replays only
the pairs that succeeded; PPO then steps B worlds, not 3 B, since its reward needs the pair alone).

:func:`prepare_sampler` trains (or loads) the prior and the policy and keeps them, with rsl-rl's
logs and checkpoints, in an RL directory beside the dataset (``<out>.rl`` by default: the dataset
directory itself may only hold the store's files)::

    <out>.rl/prior.pt        single-gripper prior (or absent with --prior geometric)
    <out>.rl/policy.pt       the policy used for collection (PPO or CEM: ``optimizer``)
    <out>.rl/ppo/            rsl-rl's TensorBoard logs and model_<it>.pt checkpoints (PPO)
    <out>.rl/cem/            log.jsonl and TensorBoard logs (CEM)
    <out>.rl/sampler.json    what was trained, how long it took

Command line: ``dualwarp collect --task picking-up --sampler rl --positives N --out DIR``.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from dualwarp.config import bounds, check_bounds, check_choices, choices
from dualwarp.data.store import ShardData
from dualwarp.io import atomic_file, write_atomic
from dualwarp.models.pointnet2 import PointNet2Config
from dualwarp.rl.actions import ACTION_SPACES, ActionMapping
from dualwarp.rl.cem import CEMConfig, CEMPolicy, train_cem
from dualwarp.rl.env import CONTACT_FRAMES, DualGripperEnv, RewardConfig
from dualwarp.rl.policy import (
    OPTIMIZERS,
    PPOConfig,
    load_policy,
    make_runner,
    policy_actions,
    save_policy,
    train_policy,
)
from dualwarp.rl.prior import (
    PRIOR_PHASES,
    GeometricPrior,
    PriorTrainConfig,
    SingleGripperData,
    SingleGripperPrior,
    load_prior,
    run_single_gripper_trials,
    save_prior,
    train_prior,
)
from dualwarp.runtime import DEFAULT_SEED, SEED_BOUNDS
from dualwarp.trials.collect import round_shard

__all__ = [
    "RLRoundSource",
    "RLSamplerConfig",
    "prepare_sampler",
]


@dataclass
class RLSamplerConfig:
    """Settings of the RL sampler (stored in the dataset manifest through :meth:`RLRoundSource.config`)."""

    prior: str = field(default="learned", metadata=choices("learned", "geometric"))
    """Contact-point prior: ``"learned"`` (single-gripper Where2Act-style, picking-up only) or
    ``"geometric"`` (point height)."""
    top_fraction: float = field(default=0.1, metadata=bounds(gt=0, le=1))
    """Share of the scan's points (best prior scores) the contact points are drawn from."""
    min_distance: float = field(default=0.25, metadata=bounds(ge=0))
    """Smallest distance between the two contact points [m] (relaxed to the farthest candidate on
    objects smaller than that)."""
    prior_rounds: int = field(default=4, metadata=bounds(ge=1))
    """Rounds of single-gripper trials the learned prior is trained on (B trials each)."""
    prior_critic_epochs: int = field(default=5, metadata=bounds(ge=1))
    """Critic epochs of the learned prior."""
    prior_affordance_epochs: int = field(default=5, metadata=bounds(ge=1))
    """Affordance epochs of the learned prior."""
    ppo_iterations: int = field(default=100, metadata=bounds(ge=1))
    """Iterations of the optimizer when no policy is found: PPO iterations or CEM generations, one
    batch of B trials each (the same budget for both)."""
    optimizer: str = field(default="ppo", metadata=choices(*OPTIMIZERS))
    """What trains the policy: ``"ppo"`` (rsl-rl) or ``"cem"`` (cross-entropy method over the
    action, state-independent; :mod:`dualwarp.rl.cem`)."""
    actions: str = field(default="residual", metadata=choices(*ACTION_SPACES))
    """Action mapping (:mod:`dualwarp.rl.actions`): ``"residual"`` (a bounded turn and contact offset
    of the prior's top-down grasp, 10 numbers) or ``"rot6d"`` (two 6D orientations, 12)."""
    max_angle: float = field(default=math.radians(30.0), metadata=bounds(gt=0, le=math.pi))
    """Bound of the residual's rotation [rad]."""
    max_offset: float = field(default=0.02, metadata=bounds(ge=0))
    """Bound of the residual's contact offset [m]."""
    curriculum_iterations: int = field(default=0, metadata=bounds(ge=0))
    """Iterations over which the reward's steadiness threshold narrows from ``curriculum_start_tilt``
    to the task's (3 deg); 0: no curriculum."""
    curriculum_start_tilt: float = field(default=math.radians(10.0), metadata=bounds(gt=0, le=math.pi))
    """The curriculum's first steadiness threshold [rad]."""
    stochastic: bool = False
    """Collect with actions sampled from the policy's Gaussian (True) or take its mean (False, the
    default). Pick-up grasps are sharp in orientation (``dualwarp bench grasp_noise``,
    CPU, geometric prior, 3 rounds of 32 pairs): fixed top-down grasps succeed in 12.5 % of valid
    trials, 1.7 % with Gaussian noise of std 0.15 on each 6D component, none at 0.5, so sampling
    throws most of a policy's skill away."""
    contact_frame: str = field(default="rim", metadata=choices(*CONTACT_FRAMES))
    """Frame the policy's orientations are read in: ``"rim"`` (turned about z so that x lies across
    the rim at each contact) or ``"world"`` (see :mod:`dualwarp.rl.env`)."""
    seed: int = field(default=DEFAULT_SEED, metadata=SEED_BOUNDS)
    """Seed of the prior's trials and of PPO's episodes."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO's settings (``optimizer="ppo"``): network widths, learning rate, exploration noise."""

    def __post_init__(self):
        check_choices(self)
        check_bounds(self)
        self.action_mapping()  # checks the bounds

    def action_mapping(self) -> ActionMapping:
        """The :class:`~dualwarp.rl.actions.ActionMapping` of these settings."""
        return ActionMapping(kind=self.actions, max_angle=self.max_angle, max_offset=self.max_offset)

    def make_env(self, base, prior) -> DualGripperEnv:
        """The sampler's env on ``base`` with ``prior`` (contacts, action mapping, reward curriculum)."""
        start = self.curriculum_start_tilt if self.curriculum_iterations else 0.0
        reward = RewardConfig(curriculum_start_tilt=start, curriculum_steps=self.curriculum_iterations)
        return DualGripperEnv(base, prior, top_fraction=self.top_fraction, min_distance=self.min_distance,
                              seed=self.seed, contact_frame=self.contact_frame, actions=self.action_mapping(),
                              reward=reward)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()



class RLRoundSource:
    """Rounds of policy-chosen trials for :func:`dualwarp.trials.collect.collect`.

    Args:
        base: the random source whose engine, scanner and catalog are used.
        prior: contact-point prior (``scores(points, normals)``).
        runner: the policy: an rsl-rl runner or a :class:`~dualwarp.rl.cem.CEMPolicy`.
        config: sampler settings.
        policy_id: identifies the policy in the manifest (e.g. the checkpoint's SHA-256).
        env: the env to draw episodes with (default: the runner's when it is on ``base``, else a new
            one of ``config``).
    """

    def __init__(self, base, prior, runner, *, config: RLSamplerConfig | None = None, policy_id: str = "",
                 env: DualGripperEnv | None = None):
        self.base = base
        self.task = base.task
        self.cfg = config or RLSamplerConfig()
        self.prior = prior
        self.runner = runner
        self.policy_id = policy_id
        env = env or getattr(runner, "env", None)
        own = isinstance(env, DualGripperEnv) and env.source is base
        self.env = env if own else self.cfg.make_env(base, prior)

    def config(self) -> dict:
        """The base source's settings plus the sampler's (compared on resume). The rounds keep no
        blocked draws (``keep_spawn_contacts`` 0, whatever the base source's); PPO's settings are
        named only where they differ from :class:`PPOConfig`'s (the policy's id names the policy, and
        manifests written before the setting have none)."""
        rl = asdict(self.cfg)
        if self.cfg.ppo == PPOConfig():
            del rl["ppo"]
        return {
            **self.base.config(),
            "keep_spawn_contacts": 0.0,
            "source": "rl",
            "rl": {**rl, "prior_kind": self.prior.describe(), "policy": self.policy_id},
        }

    def config_defaults(self) -> dict:
        """The base source's (see :meth:`EngineRoundSource.config_defaults`)."""
        return self.base.config_defaults()

    def run_round(self, round_index: int, seed: int) -> ShardData:
        """One round of B policy-chosen trials with the collaboration check (deterministic in ``seed``
        up to the physics and, with ``stochastic``, the policy's sampling on the device)."""
        dev = self.base.device
        g = torch.Generator(device=dev).manual_seed(int(seed))
        e = self.env.new_episodes(g)
        obs = self.env.get_observations()
        if self.cfg.stochastic:
            torch.manual_seed(int(seed) & 0xFFFFFFFF)
        actions = policy_actions(self.runner, obs, stochastic=self.cfg.stochastic).to(dev)
        last = self.env.execute(actions)
        out = last["outcome"]
        ob = e["observation"]
        # The contact points are the cloud points the episodes drew (world p1/p2 of the env are
        # those points unless a caller replaced them with set_contacts, which rounds never do).
        out, task, task_world = self.base.label(out, e["task"], e["task_world"], ob.cloud.base_rotation)
        if self.base.check_engine is not None:  # solo_replays="pair_successes": replay the pair successes
            out = self.base.check_pair_successes(out, last["pair"], task_world)
        return round_shard(
            self.base.entries, ob.object_index, ob.cloud, ob.cameras, ob.pose, task=task,
            task_world=task_world, actions=last["pair"], outcome=out, usable=last["usable"],
        )


def default_rl_dir(out: str | Path) -> Path:
    """Where the sampler of dataset ``out`` lives: ``<out>.rl`` beside it."""
    out = Path(out)
    return out.parent / (out.name + ".rl")


def prepare_sampler(
    base, rl_dir: str | Path, *, config: RLSamplerConfig | None = None, log=print
) -> RLRoundSource:
    """Load the prior and policy from ``rl_dir``, training and saving whichever is missing.

    Args:
        base: a :class:`dualwarp.trials.collect.EngineRoundSource`.
        rl_dir: the sampler's directory (created).
        config: sampler settings.
        log: where progress lines go.

    Returns:
        The :class:`RLRoundSource`; ``sampler.json`` in ``rl_dir`` records the training times [s].
    """
    cfg = config or RLSamplerConfig()
    rl_dir = Path(rl_dir)
    rl_dir.mkdir(parents=True, exist_ok=True)
    times: dict = {}
    t = time.perf_counter()
    prior_path = rl_dir / "prior.pt"
    if cfg.prior == "geometric":
        prior = GeometricPrior()
    elif prior_path.exists():
        prior = load_prior(prior_path, device=base.device)
        log(f"prior: loaded {prior_path}")
    else:
        if not base.task_config.spec.checks_grasps:
            raise ValueError(
                f"the learned prior is a grasp primitive for picking-up; use --prior geometric "
                f"for task {base.task!r}"
            )
        data = _prior_trials(base, cfg, rl_dir, log)
        # The paper's backbone needs clouds of at least its first level's 1,024 centres; smaller
        # clouds (CPU runs, tests) get the narrow backbone.
        small = base.cfg.points < PointNet2Config().npoints[0]
        prior = SingleGripperPrior(PointNet2Config.small() if small else None).to(base.device)
        stats = train_prior(
            prior,
            data,
            config=PriorTrainConfig(
                critic_epochs=cfg.prior_critic_epochs,
                affordance_epochs=cfg.prior_affordance_epochs,
                seed=cfg.seed,
            ),
            checkpoint_dir=rl_dir,
        )
        save_prior(prior_path, prior, info={"trials": data.count, **stats})
        for leftover in (PRIOR_TRIALS, *(f"prior_{p}.partial.pt" for p in PRIOR_PHASES)):
            (rl_dir / leftover).unlink(missing_ok=True)
        times["prior_seconds"] = time.perf_counter() - t
        # Recorded now, so that a call killed during PPO keeps the prior's training time.
        _update_sampler_record(rl_dir, cfg, base.task, times)
        log(f"prior: trained on {data.count} single-gripper trials ({stats}) -> {prior_path}")
    t = time.perf_counter()
    env = cfg.make_env(base, prior)
    policy_path = rl_dir / "policy.pt"
    if policy_path.exists():
        runner = load_policy(policy_path, env)
        _check_optimizer(runner, cfg, policy_path)
        log(f"policy: loaded {policy_path}")
    else:
        runner, seconds = _train_policy_resumably(env, cfg, rl_dir, log)
        save_policy(policy_path, runner, info={"iterations": cfg.ppo_iterations, "optimizer": cfg.optimizer})
        (rl_dir / PARTIAL_POLICY).unlink(missing_ok=True)
        times["ppo_seconds"] = seconds
        log(f"policy: {cfg.ppo_iterations} {cfg.optimizer.upper()} iterations -> {policy_path}")
    _update_sampler_record(rl_dir, cfg, base.task, times)
    return RLRoundSource(base, prior, runner, config=cfg, policy_id=_sha256(policy_path), env=env)


PRIOR_TRIALS = "prior_trials.pt"
"""The prior's single-gripper trials, kept in the sampler's directory until the prior is saved (a
call killed while the prior trains resumes its training on the same trials)."""


def _prior_trials(base, cfg: RLSamplerConfig, rl_dir: Path, log) -> SingleGripperData:
    """The prior's single-gripper trials: ``rl_dir/prior_trials.pt`` when an earlier call left them,
    else ``cfg.prior_rounds`` rounds run now and written there atomically."""
    path = rl_dir / PRIOR_TRIALS
    if path.is_file():
        try:
            saved = torch.load(path, weights_only=True)
            data = SingleGripperData(**saved["data"])
        except Exception as e:  # noqa: BLE001 - any unreadable file is reported the same way
            raise ValueError(f"{path}: not a readable set of prior trials ({e}); delete it to run them "
                             f"again") from e
        if saved.get("rounds") != cfg.prior_rounds or saved.get("seed") != cfg.seed:
            raise ValueError(f"{path}: trials of {saved.get('rounds')} rounds, seed {saved.get('seed')}; "
                             f"this sampler asks for {cfg.prior_rounds}, seed {cfg.seed}; delete it")
        log(f"prior: {data.count} single-gripper trials loaded from {path}")
        return data
    data = run_single_gripper_trials(base, rounds=cfg.prior_rounds, seed=cfg.seed)
    with atomic_file(path) as f:
        torch.save({"rounds": cfg.prior_rounds, "seed": cfg.seed, "data": asdict(data)}, f)
    return data


PARTIAL_POLICY = "policy.partial.pt"
"""The policy of an unfinished PPO run, saved every :data:`PPO_SEGMENT` iterations."""
PPO_SEGMENT = 10
"""Optimizer iterations between saves of the unfinished policy (what a killed run loses at most)."""


def _train_policy_resumably(env, cfg: RLSamplerConfig, rl_dir: Path, log) -> tuple:
    """Train ``cfg.ppo_iterations`` iterations of ``cfg.optimizer`` in segments, continuing
    ``rl_dir/policy.partial.pt``.

    A call cut off (a time limit, a kill) loses at most one segment. A resumed PPO run continues
    the saved networks and optimiser, not the random streams, so it is not bit-identical to an
    uninterrupted one (a CEM run is: its draws are seeded by generation). The reward's curriculum
    continues from the iterations done.

    Returns:
        ``(policy, seconds)``: the trained policy and the training wall time over all calls [s].
    """
    iterations, cem = cfg.ppo_iterations, cfg.optimizer == "cem"
    partial = rl_dir / PARTIAL_POLICY
    logs = rl_dir / cfg.optimizer
    if partial.exists():
        policy = load_policy(partial, env, log_dir=logs)
        _check_optimizer(policy, cfg, partial)
        done = int(policy.dualwarp_info.get("iterations_done", 0))
        spent = float(policy.dualwarp_info.get("seconds", 0.0))
        log(f"policy: resuming {partial} after {done} of {iterations} {cfg.optimizer.upper()} iterations")
    elif cem:
        policy, done, spent = None, 0, 0.0
    else:
        policy, done, spent = make_runner(env, cfg.ppo.runner_config(), log_dir=logs), 0, 0.0
    t = time.perf_counter()
    while done < iterations:
        n = min(PPO_SEGMENT, iterations - done)
        env.steps = done
        if cem:
            policy = train_cem(env, n, policy=policy, config=CEMConfig(seed=cfg.seed), log_dir=logs)
        else:
            policy.current_learning_iteration = done
            train_policy(env, n, runner=policy)
        done += n
        elapsed = spent + time.perf_counter() - t
        save_policy(partial, policy, info={"iterations_done": done, "seconds": elapsed})
    return policy, spent + time.perf_counter() - t


def _check_optimizer(policy, cfg: RLSamplerConfig, path: Path) -> None:
    """Raise ValueError when the policy at ``path`` was trained by another optimizer than ``cfg``'s."""
    kind = "cem" if isinstance(policy, CEMPolicy) else "ppo"
    if kind != cfg.optimizer:
        raise ValueError(f"{path}: a {kind.upper()} policy, but the sampler's optimizer is {cfg.optimizer!r} "
                         f"(use another RL directory, or optimizer={kind!r})")


def _update_sampler_record(rl_dir: Path, cfg: RLSamplerConfig, task: str, times: dict) -> None:
    """Merge ``times`` (training wall times [s]) into ``rl_dir/sampler.json``, atomically."""
    path = rl_dir / "sampler.json"
    previous = json.loads(path.read_text()) if path.exists() else {}
    record = {**previous, "config": asdict(cfg), "task": task, **times}
    write_atomic(path, json.dumps(record, indent=2) + "\n")

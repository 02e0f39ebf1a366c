"""An rsl-rl ``VecEnv`` over the trial engine: one-step episodes choosing two gripper orientations.

State (13-d, world frame): object position [m] (3), object quaternion (x, y, z, w) (4), contact
point p1 [m] (3), contact point p2 [m] (3); tasks other than picking-up append their task
parameter (world frame), since their success depends on it. The contact points come from a prior
(:mod:`dualwarp.rl.prior`) over the episode's partial scan. Action (12-d): the 6D orientations of
gripper 1 and gripper 2 (approach, finger; world frame), mapped to rotations by Gram-Schmidt.
Every step runs one batch of trials on the engine and ends every episode; the next observation is
a fresh round of objects, scans and contact points.

Contact frames (``contact_frame="rim"``, the default): each gripper's action is read in a frame
turned about world z so that its x axis lies across the surface at the contact point
(:func:`rim_finger_axes`: across a rim or a wall top, the thin way), so the untrained actor's mean,
straight down with the fingers along x (:data:`dualwarp.rl.policy.DOWNWARD_GRASPS`), pinches a rim
wherever it runs; the fixed world-x finger axis lands the fingers on the top of every wall that
runs along x. ``contact_frame="world"`` reads the actions in the world frame, as the paper did.

Reward (:func:`trial_reward`, the paper's pick-up reward, batched on the device): 1 for task
success; else, when the lifted object stayed steady but rose only ``d`` < the success distance,
``20 d``; else, when it rose enough but not steadily (rotated), 0.15; plus 0.5 when both grasps
held after closing and 0.5 when both still held after lifting. Invalid trials earn 0. Tasks other
than picking-up earn the success term only.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from dualwarp.actions import ActionPair
from dualwarp.rotation import rotation_from_6d
from dualwarp.tasks import get_task

__all__ = [
    "OBS_DIM",
    "ACTION_DIM",
    "CONTACT_FRAMES",
    "DualGripperEnv",
    "RewardConfig",
    "observation_dim",
    "rim_finger_axes",
    "trial_reward",
]

CONTACT_FRAMES = ("rim", "world")
"""Frames the env can read each gripper's action in (see the module docstring)."""

OBS_DIM = 13
"""Observation width of picking-up (the paper's state): object position (3), quaternion (4), p1 (3),
p2 (3). The other tasks append their task parameter: see :func:`observation_dim`."""


def observation_dim(task: str) -> int:
    """Observation width for ``task``: :data:`OBS_DIM`, plus the world-frame task parameter
    (3, rotating 1) for every task that does not grasp (picking-up's lift is "mostly up")."""
    spec = get_task(task)
    return OBS_DIM if spec.grasps else OBS_DIM + spec.param_dim
ACTION_DIM = 12
"""Action width: two 6D orientations."""


@dataclass
class RewardConfig:
    """Terms of the RL reward (the paper's values)."""

    success: float = 1.0
    """Reward of a successful trial."""
    partial_lift_scale: float = 20.0
    """Reward per metre of a steady lift that stayed below the success distance [1/m]."""
    rotated_lift: float = 0.15
    """Reward of a lift beyond the success distance that was not steady."""
    grasp_closed: float = 0.5
    """Bonus when both grippers held the object after closing (picking-up)."""
    grasp_lifted: float = 0.5
    """Bonus when both grippers still held it after lifting (picking-up)."""


def trial_reward(outcome, task_config, *, config: RewardConfig | None = None) -> torch.Tensor:
    """The RL reward of a batch of trials, on the outcome's device.

    Args:
        outcome: a :class:`dualwarp.sim.engine.TrialOutcome` (leading size B).
        task_config: the engine's :class:`dualwarp.sim.tasks.TaskConfig` (``min_distance`` [m],
            ``steady_tilt`` [rad]).
        config: reward terms.

    Returns:
        Rewards, float32 [B].
    """
    cfg = config or RewardConfig()
    success = outcome.success.float()
    if not task_config.picking:
        return torch.where(outcome.valid, cfg.success * success, torch.zeros_like(success))
    rise = outcome.displacement[:, 2]
    steady = outcome.tilt <= task_config.steady_tilt
    partial = steady & (rise > 0.0) & (rise < task_config.min_distance)
    rotated = ~steady & (rise >= task_config.min_distance)
    lift = torch.where(
        outcome.success,
        torch.full_like(rise, cfg.success),
        torch.where(
            partial,
            cfg.partial_lift_scale * rise.clamp_min(0.0),
            torch.where(rotated, torch.full_like(rise, cfg.rotated_lift), torch.zeros_like(rise)),
        ),
    )
    grasp = (
        cfg.grasp_closed * outcome.grasp_closed.all(dim=1).float()
        + cfg.grasp_lifted * outcome.grasp_lifted.all(dim=1).float()
    )
    total = lift + grasp
    return torch.where(outcome.valid, total, torch.zeros_like(total)).float()


def rim_finger_axes(
    points: torch.Tensor,
    valid: torch.Tensor,
    contact: torch.Tensor,
    *,
    radius: float = 0.03,
    height: float = 0.02,
    min_anisotropy: float = 2.0,
) -> torch.Tensor:
    """Horizontal finger axes across the surface at contact points: across a rim, the thin way.

    The scan points within ``radius`` (horizontally) and ``height`` (vertically) of the contact
    spread along a rim or a wall's top and little across it; the axis is the horizontal direction
    of least spread (the minor axis of their xy covariance). Where fewer than three points are near,
    or the spread is round (major/minor standard deviation below ``min_anisotropy``, a flat top),
    the axis is world x. Batched; no host synchronisation.

    Args:
        points: clouds in the world frame [m], shape [B, N, 3].
        valid: usable points, bool [B, N].
        contact: contact points in the world frame [m], shape [B, 3].
        radius, height: neighbourhood half-sizes [m].
        min_anisotropy: smallest ratio of the spread's major to minor standard deviation.

    Returns:
        Unit axes (x, y, 0), shape [B, 3] (sign arbitrary: a parallel gripper is symmetric).
    """
    d = points - contact[:, None, :]
    near = valid & (d[..., :2].norm(dim=-1) < radius) & (d[..., 2].abs() < height)
    w = near.float()
    count = w.sum(dim=1)
    xy = d[..., :2]
    mean = (w[..., None] * xy).sum(dim=1) / count.clamp_min(1.0)[:, None]
    c = (xy - mean[:, None, :]) * w[..., None]
    cxx = (c[..., 0] * c[..., 0]).sum(dim=1)
    cyy = (c[..., 1] * c[..., 1]).sum(dim=1)
    cxy = (c[..., 0] * c[..., 1]).sum(dim=1)
    # Eigen-decomposition of the 2 x 2 covariance in closed form: the major axis is at angle theta.
    theta = 0.5 * torch.atan2(2.0 * cxy, cxx - cyy)
    half_sum, half_diff = 0.5 * (cxx + cyy), torch.sqrt((0.5 * (cxx - cyy)) ** 2 + cxy**2)
    major, minor = half_sum + half_diff, (half_sum - half_diff).clamp_min(0.0)
    shaped = (count >= 3) & (major > min_anisotropy**2 * minor)
    across = torch.stack([-torch.sin(theta), torch.cos(theta), torch.zeros_like(theta)], dim=-1)
    world_x = torch.zeros_like(across)
    world_x[:, 0] = 1.0
    return torch.where(shaped[:, None], across, world_x)


def yaw_frame(axis: torch.Tensor) -> torch.Tensor:
    """Rotations about world z taking x to the horizontal unit ``axis`` [B, 3]: shape [B, 3, 3]."""
    c, s = axis[:, 0], axis[:, 1]
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack(
        [torch.stack([c, -s, zero], -1), torch.stack([s, c, zero], -1), torch.stack([zero, zero, one], -1)],
        dim=1,
    )


class DualGripperEnv(VecEnv):
    """One-step episodes of dual-gripper trials (``num_envs`` = the source's trials per round).

    Args:
        source: a :class:`dualwarp.trials.collect.EngineRoundSource` (engine, scanner, catalog).
        prior: contact-point prior with ``scores(points, normals) -> [B, N]``
            (:class:`~dualwarp.rl.prior.SingleGripperPrior` or :class:`~dualwarp.rl.prior.GeometricPrior`).
        top_fraction: share of a scan's points the contact points are drawn from (best scores).
        min_distance: smallest distance between the two contact points [m].
        reward: reward terms.
        seed: seed of the episode draws (episode round r uses ``seed + r``).
        score_chunk: clouds scored by the prior at once (bounds its memory on large batches).
        contact_frame: ``"rim"`` (actions in each contact's rim frame) or ``"world"``.
    """

    def __init__(
        self,
        source,
        prior,
        *,
        top_fraction: float = 0.1,
        min_distance: float = 0.25,
        reward: RewardConfig | None = None,
        seed: int = 0,
        score_chunk: int = 256,
        contact_frame: str = "rim",
    ):
        if contact_frame not in CONTACT_FRAMES:
            raise ValueError(f"contact_frame must be one of {CONTACT_FRAMES}, got {contact_frame!r}")
        self.contact_frame = contact_frame
        self.source = source
        self.prior = prior
        self.top_fraction = float(top_fraction)
        self.min_distance = float(min_distance)
        self.reward_config = reward or RewardConfig()
        self.seed = int(seed)
        self.score_chunk = int(score_chunk)
        self.num_envs = source.cfg.pairs_per_round
        self.num_actions = ACTION_DIM
        self.max_episode_length = 1
        self.device = source.device
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.cfg = {
            "task": source.task,
            "top_fraction": self.top_fraction,
            "min_distance": self.min_distance,
            "reward": asdict(self.reward_config),
            "seed": self.seed,
            "contact_frame": self.contact_frame,
            "prior": prior.describe(),
        }
        self.rounds = 0
        """Episode rounds drawn so far."""
        self.last: dict | None = None
        """The last step: ``actions``, ``pair``, ``outcome``, ``reward``, ``usable`` and the episode."""
        self.new_episodes()

    # -- episodes ------------------------------------------------------------------------------
    def scores(self, points: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        """Prior scores of clouds [B, N, 3] in chunks of ``score_chunk``, shape [B, N]."""
        return torch.cat(
            [
                self.prior.scores(p, n)
                for p, n in zip(points.split(self.score_chunk), normals.split(self.score_chunk))
            ]
        )

    def new_episodes(self, generator: torch.Generator | None = None) -> dict:
        """Draw a round of objects, scans and contact points; returns (and keeps) the episode.

        Args:
            generator: torch generator on the device (default: seeded from ``seed`` and the round).

        Returns:
            ``episode`` dict: ``observation`` (:class:`dualwarp.trials.Observation`),
            ``index1``, ``index2`` [B], ``usable`` [B] bool, ``far`` [B] bool, ``p1``, ``p2`` (world) [B, 3].
        """
        from dualwarp.rl.prior import sample_prior_pairs

        if generator is None:
            generator = torch.Generator(device=self.device).manual_seed(self.seed + self.rounds)
        obs = self.source.scenes.random_round(generator, yaw_range=self.source.cfg.object_yaw_range)
        cloud = obs.cloud
        scores = self.scores(cloud.points, cloud.normals)
        i1, i2, ok, far = sample_prior_pairs(
            scores,
            cloud.points,
            obs.valid,
            top_fraction=self.top_fraction,
            min_distance=self.min_distance,
            generator=generator,
        )
        rows = torch.arange(self.num_envs, device=self.device)
        spec = get_task(self.source.task)
        task = spec.sample(self.num_envs, generator=generator, device=self.device)
        base = cloud.base_rotation
        task_world = spec.turn(task, base)
        self.episode = {
            "observation": obs,
            "index1": i1,
            "index2": i2,
            "usable": ok,
            "far": far,
            "p1": cloud.points_world[rows, i1],
            "p2": cloud.points_world[rows, i2],
            "task": task,
            "task_world": task_world,
        }
        self.rounds += 1
        return self.episode

    def set_contacts(
        self, p1: torch.Tensor, p2: torch.Tensor, *, task_world: torch.Tensor | None = None
    ) -> None:
        """Replace the current episodes' contact points (world frame [m], [B, 3]) and optionally their
        world-frame task parameters ([B, 3], rotating [B, 1]); for scripted tests and replays."""
        B = self.num_envs
        if not (isinstance(p1, torch.Tensor) and isinstance(p2, torch.Tensor)):
            raise TypeError("p1 and p2 must be torch tensors")
        if p1.shape != (B, 3) or p2.shape != (B, 3):
            raise ValueError(f"p1 and p2 must have shape ({B}, 3), got {tuple(p1.shape)}, {tuple(p2.shape)}")
        self.episode["p1"], self.episode["p2"] = p1.to(self.device).float(), p2.to(self.device).float()
        self.episode["usable"] = torch.ones(B, dtype=torch.bool, device=self.device)
        if task_world is not None:
            want = tuple(self.episode["task_world"].shape)
            if tuple(task_world.shape) != want:
                raise ValueError(f"task_world must have shape {want}, got {tuple(task_world.shape)}")
            self.episode["task_world"] = task_world.to(self.device).float()

    # -- VecEnv --------------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        """The state of the current episodes: ``{"policy": [B, 13]}`` (other tasks than picking-up
        append their world-frame task parameter: [B, 16], rotating [B, 14])."""
        e = self.episode
        parts = [e["observation"].pose, e["p1"], e["p2"]]
        if not self.source.task_config.picking:
            parts.append(e["task_world"])
        state = torch.cat(parts, dim=-1).float()
        return TensorDict({"policy": state}, batch_size=[self.num_envs], device=self.device)

    def execute(self, actions: torch.Tensor) -> dict:
        """Run the current episodes' trials with orientations ``actions`` [B, 12] (no new episodes).

        Returns:
            The step record (also kept as :attr:`last`): ``actions``, ``pair`` (the world-frame
            :class:`~dualwarp.actions.ActionPair` the engine ran, with the episodes' scan indices),
            ``outcome``, ``reward`` [B], ``usable`` [B] and ``episode``.
        """
        B = self.num_envs
        if actions.shape != (B, ACTION_DIM):
            raise ValueError(f"actions must have shape ({B}, {ACTION_DIM}), got {tuple(actions.shape)}")
        actions = actions.to(self.device).float()
        e = self.episode
        R1, R2 = rotation_from_6d(actions[:, :6]), rotation_from_6d(actions[:, 6:])
        if self.contact_frame == "rim":
            cloud, seen = e["observation"].cloud, e["observation"].valid
            R1 = yaw_frame(rim_finger_axes(cloud.points_world, seen, e["p1"])) @ R1
            R2 = yaw_frame(rim_finger_axes(cloud.points_world, seen, e["p2"])) @ R2
        usable = e["usable"]
        pair = ActionPair(e["p1"], R1, e["p2"], R2, e["index1"], e["index2"]).with_identity_where(~usable)
        outcome = self.source.engine.run(pair, e["task_world"])
        reward = trial_reward(outcome, self.source.task_config, config=self.reward_config)
        reward = torch.where(usable, reward, torch.zeros_like(reward))
        self.last = {
            "actions": actions,
            "pair": pair,
            "outcome": outcome,
            "reward": reward,
            "usable": usable,
            "episode": e,
        }
        return self.last

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Run the trials with orientations ``actions`` [B, 12]; every episode ends.

        Returns:
            ``(next observations, rewards [B], dones [B] (all 1), extras)``; ``extras["log"]``
            holds the batch means of the reward terms.
        """
        last = self.execute(actions)
        outcome, reward = last["outcome"], last["reward"]
        valid = (outcome.valid & last["usable"]).float()
        extras = {
            "log": {
                "/trial/reward": reward.mean(),
                "/trial/success": (outcome.success.float() * valid).mean(),
                "/trial/positive": (outcome.positive.float() * valid).mean(),
                "/trial/valid": valid.mean(),
                "/trial/grasp_closed": outcome.grasp_closed.all(dim=1).float().mean(),
                "/trial/grasp_lifted": outcome.grasp_lifted.all(dim=1).float().mean(),
            }
        }
        self.new_episodes()
        dones = torch.ones(self.num_envs, dtype=torch.long, device=self.device)
        return self.get_observations(), reward, dones, extras

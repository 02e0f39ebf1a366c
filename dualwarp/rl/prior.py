"""The single-gripper prior that picks the contact points of RL trials (the paper's use of
Where2Act's pulling affordance).

Where2Act-style pull/grasp primitive, learnt from single-gripper trials of the trial engine:

* :class:`SingleGripperPrior` holds a critic ``C(f(p), p, R) -> P(grasp holds)`` and an
  affordance ``A(f(p), p) -> score``, each over its own PointNet++ backbone on the camera-base
  cloud. The critic learns from trial outcomes (BCE); the affordance learns, as in Where2Act, to
  regress the mean of the critic's best quarter of scores over random orientations at a point (L1).
* :func:`run_single_gripper_trials` runs the trials: gripper 1 at a random visible point with a
  random orientation above the tangent plane, gripper 2 parked 2 m above the object with its
  approach +z (free space, a valid action); the label is "gripper 1 still held something after
  closing and after lifting".
* :class:`GeometricPrior` (an option, not the default) scores points by their height.
* :func:`sample_prior_pairs` samples the two contact points from the top 10 % of a prior's scores,
  at least 0.25 m apart.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from dualwarp.actions import ActionPair
from dualwarp.models.checkpoint import CheckpointError, checkpoint_payload, load_checkpoint, save_checkpoint
from dualwarp.models.loop import CheckpointSpec, TrainLoop, make_adam
from dualwarp.models.pointnet2 import PointNet2Config, PointNet2SSG
from dualwarp.rotation import rotation_to_6d
from dualwarp.runtime import DEFAULT_SEED, SEED_BOUNDS, mix_seed
from dualwarp.trials.sampling import sample_contact_pairs, sample_orientations

__all__ = [
    "GeometricPrior",
    "PriorTrainConfig",
    "SingleGripperData",
    "SingleGripperPrior",
    "load_prior",
    "park_pose",
    "run_single_gripper_trials",
    "sample_prior_pairs",
    "save_prior",
    "top_fraction_mask",
    "train_prior",
]

PARK_HEIGHT = 2.0
"""Height [m] above the object's origin where the idle second gripper of a single-gripper trial waits."""


def _mlp(widths: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(widths[:-2], widths[1:-1]):
        layers += [nn.Linear(a, b), nn.LeakyReLU(0.01)]
    layers.append(nn.Linear(widths[-2], widths[-1]))
    return nn.Sequential(*layers)


class SingleGripperPrior(nn.Module):
    """Critic and affordance of a single-gripper grasp primitive over a scan.

    Args:
        backbone: PointNet++ sizes (both networks; default the paper's).
        hidden_dim: hidden width of the two heads.
    """

    def __init__(self, backbone: PointNet2Config | None = None, *, hidden_dim: int = 128):
        super().__init__()
        self.backbone_config = backbone or PointNet2Config()
        self.hidden_dim = int(hidden_dim)
        feat = self.backbone_config.feat_dim
        self.critic_backbone = PointNet2SSG(PointNet2Config.from_dict(self.backbone_config.to_dict()))
        self.affordance_backbone = PointNet2SSG(PointNet2Config.from_dict(self.backbone_config.to_dict()))
        self.critic_head = _mlp([feat + 3 + 6, self.hidden_dim, 1])
        self.affordance_head = _mlp([feat + 3, self.hidden_dim, 1])

    @staticmethod
    def _check_points(points: torch.Tensor) -> None:
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must have shape [B, N, 3], got {tuple(points.shape)}")

    def critic_logits(self, points: torch.Tensor, index: torch.Tensor, rot6d: torch.Tensor) -> torch.Tensor:
        """Critic logits of K actions per cloud.

        Args:
            points: camera-base clouds [m], shape [B, N, 3].
            index: contact point index in each cloud, int64 [B, K].
            rot6d: gripper orientations (6D, camera-base frame), shape [B, K, 6].

        Returns:
            Logits of "the grasp holds", shape [B, K].
        """
        self._check_points(points)
        B, K = index.shape
        if rot6d.shape != (B, K, 6):
            raise ValueError(f"rot6d must have shape [{B}, {K}, 6], got {tuple(rot6d.shape)}")
        feats = self.critic_backbone(points)
        rows = torch.arange(B, device=points.device)[:, None]
        x = torch.cat([feats[rows, index], points[rows, index], rot6d], dim=-1)
        return self.critic_head(x)[..., 0]

    def affordance_logits(self, points: torch.Tensor) -> torch.Tensor:
        """Per-point affordance logits, shape [B, N], of camera-base clouds [m] of shape [B, N, 3]."""
        self._check_points(points)
        feats = self.affordance_backbone(points)
        return self.affordance_head(torch.cat([feats, points], dim=-1))[..., 0]

    @torch.no_grad()
    def scores(self, points: torch.Tensor, normals: torch.Tensor | None = None) -> torch.Tensor:
        """Per-point actionability in [0, 1], shape [B, N] (``normals`` unused; for the prior protocol)."""
        was = self.training
        self.eval()
        try:
            return torch.sigmoid(self.affordance_logits(points.float()))
        finally:
            self.train(was)

    def describe(self) -> dict:
        """Plain-type description (checkpoints, manifests)."""
        return {"kind": "learned", "backbone": self.backbone_config.to_dict(), "hidden_dim": self.hidden_dim}


class GeometricPrior:
    """A hand-made prior: the higher a point (camera-base z), the higher its score (rims, top edges).

    An option for ablations and for runs without a trained prior; not the default.
    """

    def scores(self, points: torch.Tensor, normals: torch.Tensor | None = None) -> torch.Tensor:
        """Per-point scores in [0, 1] (normalised height within each cloud), shape [B, N]."""
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must have shape [B, N, 3], got {tuple(points.shape)}")
        z = points[..., 2]
        lo, hi = z.min(dim=1, keepdim=True).values, z.max(dim=1, keepdim=True).values
        return (z - lo) / (hi - lo).clamp_min(1e-9)

    def describe(self) -> dict:
        return {"kind": "geometric"}


# ----------------------------------------------------------------------------- pair sampling
def top_fraction_mask(scores: torch.Tensor, valid: torch.Tensor, fraction: float) -> torch.Tensor:
    """The ``ceil(fraction * valid count)`` best-scored valid points of each cloud.

    Args:
        scores: per-point scores, shape [B, N].
        valid: usable points, bool [B, N].
        fraction: share of the valid points to keep, in (0, 1].

    Returns:
        Bool mask [B, N] (ties broken by index order of the sort).
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"top fraction must lie in (0, 1], got {fraction!r}")
    if scores.shape != valid.shape or valid.dtype != torch.bool:
        raise ValueError(f"scores {tuple(scores.shape)} and bool valid {tuple(valid.shape)} must match")
    B, N = scores.shape
    masked = torch.where(valid, scores.float(), torch.full_like(scores.float(), -math.inf))
    order = masked.argsort(dim=1, descending=True)
    rank = torch.empty_like(order)
    rank.scatter_(1, order, torch.arange(N, device=scores.device).expand(B, N))
    keep = torch.ceil(valid.sum(dim=1).float() * fraction).long()
    return (rank < keep[:, None]) & valid


def sample_prior_pairs(
    scores: torch.Tensor,
    points: torch.Tensor,
    valid: torch.Tensor,
    *,
    top_fraction: float = 0.1,
    min_distance: float = 0.25,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Two contact points per cloud from the top ``top_fraction`` of the prior, ``min_distance`` apart.

    Where no two top points are that far apart (an object smaller than the distance), the second
    point is the top point farthest from the first, and ``far`` says so.

    Args:
        scores: prior scores, shape [B, N].
        points: the clouds [m], shape [B, N, 3] (any frame; distances only).
        valid: usable points, bool [B, N].
        top_fraction: share of the valid points that are candidates.
        min_distance: smallest distance between the two points [m].
        generator: torch generator on the device of ``scores``.

    Returns:
        ``(index1, index2, ok, far)``, shapes [B] (int64, int64, bool, bool): ``ok`` when the cloud
        had two distinct candidates (else both indices are 0), ``far`` when they are at least
        ``min_distance`` apart.
    """
    top = top_fraction_mask(scores, valid, top_fraction)
    i1, i2, far = sample_contact_pairs(top, points=points, min_distance=min_distance, generator=generator)
    j1, _, ok = sample_contact_pairs(top, generator=generator)
    B = points.shape[0]
    rows = torch.arange(B, device=points.device)
    dist = (points - points[rows, j1][:, None]).norm(dim=-1)
    j2 = torch.where(top, dist, torch.full_like(dist, -1.0)).argmax(dim=1)
    i1 = torch.where(far, i1, torch.where(ok, j1, torch.zeros_like(j1)))
    i2 = torch.where(far, i2, torch.where(ok, j2, torch.zeros_like(j2)))
    ok = ok & (i1 != i2)
    return i1, i2, ok, far & ok


# ----------------------------------------------------------------------------- single-gripper trials
def park_pose(object_position: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Contact point and rotation of an idle second gripper: ``PARK_HEIGHT`` above the object,
    approach +z (away from it), finger axis +x.

    Args:
        object_position: object origins [m], shape [B, 3].

    Returns:
        ``(p [B, 3], R [B, 3, 3])`` in the world frame.
    """
    B = object_position.shape[0]
    p = object_position.clone()
    p[:, 2] += PARK_HEIGHT
    R = torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], device=p.device)
    # columns: approach (0, 0, 1), finger (1, 0, 0), approach x finger (0, 1, 0)
    return p, R.expand(B, 3, 3).contiguous()


@dataclass
class SingleGripperData:
    """Single-gripper trials (CPU tensors, leading size M)."""

    points: torch.Tensor
    """Camera-base clouds [m], shape [M, N, 3]."""
    normals: torch.Tensor
    """Their outward normals, shape [M, N, 3]."""
    index: torch.Tensor
    """Contact point index, int64 [M]."""
    rot6d: torch.Tensor
    """Gripper orientation (6D, camera-base frame), shape [M, 6]."""
    label: torch.Tensor
    """The grasp held after closing and after lifting, bool [M]."""

    @property
    def count(self) -> int:
        return int(self.index.shape[0])

    def cat(self, other: SingleGripperData) -> SingleGripperData:
        return SingleGripperData(
            **{
                k: torch.cat([getattr(self, k), getattr(other, k)])
                for k in ("points", "normals", "index", "rot6d", "label")
            }
        )


def run_single_gripper_trials(source, *, rounds: int, seed: int = 0) -> SingleGripperData:
    """Run ``rounds`` rounds of single-gripper grasp trials on ``source``'s engine.

    Args:
        source: a :class:`dualwarp.trials.collect.EngineRoundSource` of task ``"picking-up"`` (its
            engine runs the grasp-close-lift protocol; B trials a round).
        rounds: rounds to run (B trials each; invalid trials and unseen objects are dropped).
        seed: seed of the first round (round r uses ``seed + r``).

    Returns:
        The valid trials as :class:`SingleGripperData`.
    """
    if not source.task_config.spec.checks_grasps:
        raise ValueError(f"single-gripper grasp trials need a grasping task's source (picking-up), "
                         f"got task {source.task!r}")
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    out: SingleGripperData | None = None
    for r in range(rounds):
        g = torch.Generator(device=source.device).manual_seed(int(seed) + r)
        obs = source.scenes.random_round(g, yaw_range=source.cfg.object_yaw_range)
        cloud = obs.cloud
        B = obs.pose.shape[0]
        rows = torch.arange(B, device=source.device)
        i1, _, ok = sample_contact_pairs(obs.valid, generator=g)
        R = sample_orientations(cloud.normals[rows, i1], generator=g)
        base = cloud.base_rotation
        Rw = torch.where(ok[:, None, None], base @ R, torch.eye(3, device=source.device).expand(B, 3, 3))
        p2, R2 = park_pose(obs.pose[:, :3])
        up = torch.zeros(B, 3, device=source.device)
        up[:, 2] = 1.0
        res = source.engine.run(ActionPair(p1=cloud.points_world[rows, i1], R1=Rw, p2=p2, R2=R2), up)
        keep = (ok & res.valid).cpu()
        label = (res.grasp_closed[:, 0] & res.grasp_lifted[:, 0]).cpu()
        part = SingleGripperData(
            points=cloud.points.detach().cpu()[keep],
            normals=cloud.normals.detach().cpu()[keep],
            index=i1.cpu()[keep],
            rot6d=rotation_to_6d(R).cpu()[keep],
            label=label[keep],
        )
        out = part if out is None else out.cat(part)
    return out


# ----------------------------------------------------------------------------- training
@dataclass
class PriorTrainConfig:
    """Training of the single-gripper prior."""

    critic_epochs: int = 20
    """Passes over the trials for the critic."""
    affordance_epochs: int = 20
    """Passes over the clouds for the affordance."""
    batch_size: int = 32
    """Trials (critic) or clouds (affordance) per step."""
    lr: float = 1e-3
    """Adam learning rate."""
    affordance_points: int = 32
    """Points per cloud whose critic targets the affordance regresses each step."""
    affordance_orientations: int = 16
    """Random orientations per point for the critic target (its best quarter is averaged)."""
    seed: int = field(default=DEFAULT_SEED, metadata=SEED_BOUNDS)
    """Seed of batching and of the target orientations."""
    checkpoint_every: int = 200
    """With a ``checkpoint_dir``: write the unfinished phase's checkpoint every this many steps
    (what a killed training loses at most)."""
    extra: dict = field(default_factory=dict)
    """Free-form notes stored with the checkpoint."""


PRIOR_PHASES = ("critic", "affordance")
"""The prior's training phases, in order; with a ``checkpoint_dir`` each writes
``prior_<phase>.partial.pt`` there."""


def train_prior(
    prior: SingleGripperPrior, data: SingleGripperData, *, config: PriorTrainConfig | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
) -> dict:
    """Train the critic (BCE, positives re-weighted to balance the classes), then the affordance.

    Every step's batch and target orientations are drawn from generators seeded by its epoch and
    step, so that a training resumed from a phase checkpoint continues exactly as an uninterrupted
    one.

    Args:
        prior: the networks (trained in place, on their own device).
        data: single-gripper trials.
        config: training settings.
        checkpoint_dir: where each phase's checkpoint goes (``prior_<phase>.partial.pt``, every
            ``config.checkpoint_every`` steps and at its end) and is resumed from; the caller
            deletes them once the prior is saved. None: nothing is written.

    Returns:
        Final figures: ``critic_loss``, ``affordance_loss``, ``positive_rate``.
    """
    cfg = config or PriorTrainConfig()
    if data.count < 1:
        raise ValueError("no single-gripper trials to train the prior on")
    dev = next(prior.parameters()).device
    gd = torch.Generator(device=dev)
    positives = int(data.label.sum())
    pos_weight = torch.tensor(max(1.0, (data.count - positives) / max(positives, 1)), device=dev)
    # an epoch: the trials shuffled by a generator of (seed, epoch), in batches; BatchNorm needs two
    # samples, so a last batch of one is left out
    usable = sum(len(b) >= 2 for b in torch.arange(data.count).split(cfg.batch_size))

    def batches(start: int):
        """The batches of steps ``start``, ``start + 1``, ... (a resumable TrainLoop source)."""
        epoch, first = divmod(start, usable)
        while True:
            g = torch.Generator().manual_seed(mix_seed(cfg.seed, epoch))
            order = torch.randperm(data.count, generator=g)
            yield from [b for b in order.split(cfg.batch_size) if b.numel() >= 2][first:]
            epoch, first = epoch + 1, 0

    def critic_loss(batch: torch.Tensor, _step: int) -> dict[str, torch.Tensor]:
        pts, index, rot = data.points[batch].to(dev), data.index[batch].to(dev), data.rot6d[batch].to(dev)
        logit = prior.critic_logits(pts, index[:, None], rot[:, None])
        label = data.label[batch].to(dev).float()
        return {"total": F.binary_cross_entropy_with_logits(logit[:, 0], label, pos_weight=pos_weight)}

    K, n = cfg.affordance_points, cfg.affordance_orientations
    best = max(1, n // 4)

    def affordance_loss(batch: torch.Tensor, step: int) -> dict[str, torch.Tensor]:
        gd.manual_seed(mix_seed(cfg.seed, step, 0xAFF))
        pts, nrm = data.points[batch].to(dev), data.normals[batch].to(dev)
        Bb, N = pts.shape[:2]
        idx = torch.randint(N, (Bb, K), generator=gd, device=dev)
        rows = torch.arange(Bb, device=dev)[:, None]
        normals = nrm[rows, idx].reshape(-1, 3).repeat_interleave(n, dim=0)
        rot = rotation_to_6d(sample_orientations(normals, generator=gd)).reshape(Bb, K * n, 6)
        with torch.no_grad():
            prior.critic_backbone.eval()
            prior.critic_head.eval()
            c = torch.sigmoid(prior.critic_logits(pts, idx.repeat_interleave(n, dim=1), rot))
            target = c.reshape(Bb, K, n).topk(best, dim=-1).values.mean(-1)
        prior.affordance_backbone.train()
        pred = torch.sigmoid(prior.affordance_logits(pts))[rows, idx]
        return {"total": (pred - target).abs().mean()}

    prior.train()
    last = {}
    settings = {k: v for k, v in asdict(cfg).items() if k not in ("extra", "checkpoint_every")}
    for name, loss, epochs in zip(PRIOR_PHASES, (critic_loss, affordance_loss),
                                  (cfg.critic_epochs, cfg.affordance_epochs)):
        backbone, head = getattr(prior, f"{name}_backbone"), getattr(prior, f"{name}_head")
        opt = make_adam(backbone.parameters(), lr=cfg.lr)
        opt.add_param_group({"params": head.parameters()})
        spec = None
        if checkpoint_dir is not None:
            spec = CheckpointSpec(Path(checkpoint_dir) / f"prior_{name}.partial.pt", kind="prior",
                                  stage=f"prior_{name}", config=settings, every=cfg.checkpoint_every,
                                  network_config={"backbone": prior.backbone_config.to_dict(),
                                                  "hidden_dim": prior.hidden_dim},
                                  extra=lambda: {"trials": data.count})
        loop = TrainLoop({f"{name}_backbone": backbone, f"{name}_head": head}, opt, device=dev,
                         distributed=False, checkpoint=spec)
        if spec is not None and spec.path.is_file():
            _resume_phase(loop, spec, settings, data.count)
        run = loop.run(loss, batches, epochs * usable, desc=f"prior {name}")
        last[name] = run.last or dict((loop.resumed or {}).get("last_losses") or {})
    prior.eval()
    return {
        "critic_loss": last["critic"].get("total", float("nan")),
        "affordance_loss": last["affordance"].get("total", float("nan")),
        "positive_rate": positives / data.count,
    }


def _resume_phase(loop: TrainLoop, spec: CheckpointSpec, settings: dict, trials: int) -> None:
    """Continue ``loop`` from its phase checkpoint, which must be of these settings and trials."""
    ckpt = load_checkpoint(spec.path, kind="prior")
    if ckpt.get("config") != settings or ckpt.get("trials") != trials:
        raise ValueError(f"{spec.path}: a prior training of other settings or trials "
                         f"({ckpt.get('config')}, {ckpt.get('trials')} trials; now {settings}, {trials}); "
                         f"delete it to start the prior over")
    loop.resume(ckpt)


# ----------------------------------------------------------------------------- checkpoints
def save_prior(path: str | os.PathLike, prior: SingleGripperPrior, *, info: dict | None = None) -> Path:
    """Write the prior's weights and sizes to ``path`` atomically: a checkpoint of kind ``"prior"``
    (:mod:`dualwarp.models.checkpoint`), ``info`` stored with it."""
    return save_checkpoint(path, checkpoint_payload(
        kind="prior", stage="prior", config={},
        network_config={"backbone": prior.backbone_config.to_dict(), "hidden_dim": prior.hidden_dim},
        networks={"prior": {k: v.detach().cpu() for k, v in prior.state_dict().items()}},
        step=0, done=True, info=dict(info or {}),
    ))


def load_prior(path: str | os.PathLike, *, device: str | torch.device = "cpu") -> SingleGripperPrior:
    """Read a prior written by :func:`save_prior` (or by its older format, ``"dualwarp.rl.prior"``
    version 1); ``weights_only``, clear errors on anything else."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no prior checkpoint (write one with save_prior)")
    try:
        d = load_checkpoint(path, kind="prior")
    except CheckpointError as e:
        raise ValueError(f"not a readable prior checkpoint: {e}") from e
    sizes = d["network_config"]
    prior = SingleGripperPrior(PointNet2Config.from_dict(sizes["backbone"]), hidden_dim=sizes["hidden_dim"])
    prior.load_state_dict(d["networks"]["prior"])
    return prior.to(device).eval()

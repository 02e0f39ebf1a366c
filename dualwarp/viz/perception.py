"""Perception views of a scan, side by side like the paper's Figures 4 and 5.

For one cloud (camera-base frame, centred) and a task parameter, :func:`perception_maps`
computes, with the six networks of :mod:`dualwarp.models.networks`:

- ``a1``: A1's actionability of every point as the first contact point;
- ``a2``: A2's score of every point as the second contact point, given u1 = (p1, R1);
- ``c1``: C1's success probability of the first gripper at every point with one orientation R;
- ``c2``: C2's success probability of the second gripper at every point with orientation R,
  given u1;
- the proposal of :func:`dualwarp.models.inference.propose` (both grippers' poses).

:func:`log_perception_snapshot` logs them under ``<prefix>/<view>`` (each view its own entity
subtree, with a blueprint of one 3D view each); colours come from :func:`score_colors`, a
monotone colormap (viridis: luminance increases with the score) over the fixed scale [0, 1], so
that an untrained network's 0.49-0.51 looks as flat as it is (``<view>/scale`` says the scale and
the map's actual range). Training code can call it every few epochs with ``step=epoch``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dualwarp.rotation import rotation_from_6d, rotation_to_6d
from dualwarp.viz.output import require_rerun

VIEWS = ("a1", "a2", "c1", "c2", "proposal")
COLORMAP = "viridis"


def map_range(scores, *, relative: bool = False) -> tuple[float, float]:
    """Colour range of a map: the fixed [0, 1]; with ``relative`` its own [min, max] (when not constant).

    A relative range stretches any spread, however small, over the whole colormap: use it only to
    look for structure, saying so."""
    if relative:
        lo, hi = float(scores.min()), float(scores.max())
        if hi > lo:
            return lo, hi
    return 0.0, 1.0


def score_colors(scores, *, vmin: float = 0.0, vmax: float = 1.0) -> np.ndarray:
    """RGB colours (uint8, [N, 3]) of ``scores`` [N] through the viridis colormap over [vmin, vmax].

    Viridis is monotone: its luminance increases with the score, so brighter is better.
    """
    from matplotlib import colormaps

    s = np.asarray(scores.detach().cpu() if isinstance(scores, torch.Tensor) else scores, dtype=np.float64)
    if vmax <= vmin:
        raise ValueError(f"score_colors: need vmax > vmin, got [{vmin}, {vmax}]")
    lut = colormaps[COLORMAP].resampled(256)
    x = np.clip((s - vmin) / (vmax - vmin), 0.0, 1.0)
    return (lut(x)[..., :3] * 255.0 + 0.5).astype(np.uint8)


def scale_text(scores, vmin: float, vmax: float) -> str:
    """What a map's colours mean: the colour scale and the map's actual range."""
    s = np.asarray(scores.detach().cpu() if isinstance(scores, torch.Tensor) else scores, dtype=np.float64)
    kind = "fixed" if (vmin, vmax) == (0.0, 1.0) else "this map's own min to max"
    return (f"colours: {COLORMAP} over [{vmin:.3f}, {vmax:.3f}] ({kind}); "
            f"this map's scores: {s.min():.3f} .. {s.max():.3f}")


@dataclass
class PerceptionMaps:
    """Per-point maps of one cloud (CPU tensors) and the conditions they were computed with."""

    points: torch.Tensor
    """The cloud [m], camera-base frame, shape [N, 3]."""
    task: torch.Tensor
    """Task parameter, shape [T]."""
    a1: torch.Tensor
    """A1 scores in (0, 1), shape [N]."""
    a2: torch.Tensor
    """A2 scores given u1, shape [N]."""
    c1: torch.Tensor
    """C1 success probabilities with orientation ``rot``, shape [N]."""
    c2: torch.Tensor
    """C2 success probabilities with orientation ``rot`` given u1, shape [N]."""
    p1: torch.Tensor
    """u1's contact point [m], shape [3]."""
    R1: torch.Tensor
    """u1's rotation (columns approach, finger, approach x finger), shape [3, 3]."""
    R: torch.Tensor
    """The rotation the critic maps are evaluated with, shape [3, 3]."""
    proposal: dict | None
    """One proposed pair (p1, R1, p2, R2, score) from ``propose``, or None."""


@torch.no_grad()
def perception_maps(
    nets,
    pcs: torch.Tensor,
    task,
    *,
    u1: tuple | None = None,
    R=None,
    proposals: bool = True,
    proposal_config=None,
    generator: torch.Generator | None = None,
) -> PerceptionMaps:
    """Compute the per-point maps of one cloud.

    Args:
        nets: :class:`dualwarp.models.networks.PerceptionNetworks` (their device is used).
        pcs: cloud [m], camera-base frame, centred, shape [N, 3] or [1, N, 3].
        task: task parameter, shape [T].
        u1: the first action (p1 [3] [m], R1 [3, 3]); default: A1's best point with P1's first
            proposal there (the chain the paper visualises).
        R: rotation [3, 3] for the critic maps; default u1's rotation.
        proposals: also run :func:`dualwarp.models.inference.propose` for one pair.
        proposal_config: its :class:`~dualwarp.models.inference.ProposalConfig`.
        generator: torch generator on the networks' device.
    """
    from dualwarp.models.inference import ProposalConfig, propose
    from dualwarp.models.pointnet2 import gather_points

    device = next(nets.parameters()).device
    nets.eval()
    pcs = torch.as_tensor(pcs, dtype=torch.float32, device=device)
    if pcs.dim() == 2:
        pcs = pcs[None]
    if pcs.dim() != 3 or pcs.shape[0] != 1 or pcs.shape[-1] != 3:
        raise ValueError(f"perception_maps: pcs must have shape [N, 3] or [1, N, 3], got {list(pcs.shape)}")
    t_dim = nets.config.task_dim
    task = torch.as_tensor(task, dtype=torch.float32, device=device).reshape(-1)
    if task.shape != (t_dim,):
        raise ValueError(
            f"perception_maps: task must have {t_dim} values for {nets.config.task!r}, got {list(task.shape)}"
        )
    tb = task[None]
    a1 = nets.a1.score_all(pcs, tb)[0]
    if u1 is None:
        i1 = a1.argmax()[None]
        f = gather_points(nets.p1.features(pcs), i1[:, None])[:, 0]
        p1 = pcs[0, i1]
        rot1 = nets.p1.sample(f, tb, p1, 1, generator=generator)[0, 0]
        p1 = p1[0]
    else:
        p1 = torch.as_tensor(u1[0], dtype=torch.float32, device=device).reshape(3)
        rot1 = rotation_to_6d(torch.as_tensor(u1[1], dtype=torch.float32, device=device).reshape(3, 3))
        i1 = (pcs[0] - p1).square().sum(-1).argmin()[None]  # M2 reads the feature of the nearest point
    rot = rot1 if R is None else rotation_to_6d(torch.as_tensor(R, dtype=torch.float32,
                                                                device=device).reshape(3, 3))
    a2 = nets.a2.score_all(pcs, tb, p1[None], rot1[None], p1_index=i1)[0]
    n = pcs.shape[1]
    f_c1 = nets.c1.features(pcs)[0]
    c1 = torch.sigmoid(nets.c1.head(f_c1, tb.expand(n, -1), pcs[0], rot.expand(n, 6)))
    f_c2 = nets.c2.features(pcs)
    f1 = nets.c2.first_feature(f_c2, i1)
    c2 = torch.sigmoid(
        nets.c2.head(f_c2[0], tb.expand(n, -1), pcs[0], rot.expand(n, 6), p1.expand(n, 3), rot1.expand(n, 6),
                     None if f1 is None else f1.expand(n, -1))
    )
    proposal = None
    if proposals:
        cfg = proposal_config or ProposalConfig()
        pr = propose(nets, pcs, task, config=cfg, generator=generator)
        proposal = {
            "p1": pr.pair.p1[0].cpu(),
            "R1": pr.pair.R1[0].cpu(),
            "p2": pr.pair.p2[0].cpu(),
            "R2": pr.pair.R2[0].cpu(),
            "score": float(pr.score[0]),
            "first_score": float(pr.first_score[0]),
        }
    return PerceptionMaps(
        points=pcs[0].cpu(),
        task=task.cpu(),
        a1=a1.cpu(),
        a2=a2.cpu(),
        c1=c1.cpu(),
        c2=c2.cpu(),
        p1=p1.cpu(),
        R1=rotation_from_6d(rot1).cpu(),
        R=rotation_from_6d(rot).cpu(),
        proposal=proposal,
    )


def _gripper_arrows(
    rr, recording, path: str, p: np.ndarray, R: np.ndarray, color, length: float, static: bool
) -> None:
    recording.log(
        f"{path}/approach",
        rr.Arrows3D(origins=[p - length * R[:, 0]], vectors=[length * R[:, 0]], colors=[color]),
        static=static,
    )
    recording.log(
        f"{path}/finger_axis",
        rr.Arrows3D(
            origins=[p - 0.5 * length * R[:, 1]], vectors=[length * R[:, 1]], colors=[(240, 200, 40)]
        ),
        static=static,
    )
    recording.log(
        f"{path}/contact",
        rr.Points3D([p], colors=[color], radii=0.02, labels=[path.rsplit("/", 1)[-1]]),
        static=static,
    )


def log_perception_snapshot(
    recording,
    nets,
    pcs,
    task,
    *,
    u1: tuple | None = None,
    R=None,
    proposals: bool = True,
    proposal_config=None,
    prefix: str = "perception",
    step: int | None = None,
    point_radius: float = 0.006,
    generator: torch.Generator | None = None,
    blueprint: bool = True,
    relative: bool = False,
) -> PerceptionMaps:
    """Log the A1 / A2 / C1 / C2 heatmaps and the proposal of one cloud side by side.

    Args:
        recording: an ``rr.RecordingStream``.
        nets, pcs, task, u1, R, proposals, proposal_config, generator: as :func:`perception_maps`.
        prefix: root entity; each view is logged under ``<prefix>/<view>``.
        step: training step/epoch for the ``train_step`` timeline (None: static, e.g. one scan).
        point_radius: rendered point radius [m].
        blueprint: send a blueprint with one 3D view per map, side by side.
        relative: colour each map over its own [min, max] instead of the fixed [0, 1] (the raw
            scores are logged too, as ``<view>/scores``, and ``<view>/scale`` names the scale).

    Returns:
        The :class:`PerceptionMaps` that were logged.
    """
    rr = require_rerun()
    maps = perception_maps(
        nets,
        pcs,
        task,
        u1=u1,
        R=R,
        proposals=proposals,
        proposal_config=proposal_config,
        generator=generator,
    )
    static = step is None
    if not static:
        recording.set_time("train_step", sequence=int(step))
    pts = maps.points.numpy()
    p1 = maps.p1.numpy()
    R1 = maps.R1.numpy()
    R = maps.R.numpy()
    captions = {
        "a1": "A1: first contact actionability",
        "a2": "A2: second contact given u1",
        "c1": "C1: first gripper success, orientation R",
        "c2": "C2: second gripper success, orientation R, given u1",
    }
    for view in ("a1", "a2", "c1", "c2"):
        scores = getattr(maps, view)
        lo, hi = map_range(scores, relative=relative)
        recording.log(
            f"{prefix}/{view}/cloud",
            rr.Points3D(pts, colors=score_colors(scores, vmin=lo, vmax=hi), radii=point_radius),
            static=static,
        )
        recording.log(f"{prefix}/{view}/scores", rr.AnyValues(score=scores.numpy()), static=static)
        recording.log(f"{prefix}/{view}/scale", rr.TextDocument(scale_text(scores, lo, hi)), static=static)
        if view != "a1":
            _gripper_arrows(rr, recording, f"{prefix}/{view}/u1", p1, R1, (230, 80, 60), 0.1, static)
        if view in ("c1", "c2"):
            recording.log(
                f"{prefix}/{view}/orientation",
                rr.TextDocument(
                    f"{captions[view]}; approach {np.round(R[:, 0], 3).tolist()}, "
                    f"finger {np.round(R[:, 1], 3).tolist()}"
                ),
                static=static,
            )
    if maps.proposal is not None:
        pr = maps.proposal
        recording.log(
            f"{prefix}/proposal/cloud",
            rr.Points3D(pts, colors=(170, 170, 170), radii=point_radius),
            static=static,
        )
        _gripper_arrows(
            rr,
            recording,
            f"{prefix}/proposal/u1",
            pr["p1"].numpy(),
            pr["R1"].numpy(),
            (230, 80, 60),
            0.1,
            static,
        )
        _gripper_arrows(
            rr,
            recording,
            f"{prefix}/proposal/u2",
            pr["p2"].numpy(),
            pr["R2"].numpy(),
            (60, 120, 230),
            0.1,
            static,
        )
        recording.log(
            f"{prefix}/proposal/score",
            rr.TextDocument(f"C2 pair score {pr['score']:.3f}; C1 first score {pr['first_score']:.3f}"),
            static=static,
        )
    if blueprint:
        rrb = rr.blueprint
        views = [v for v in VIEWS if v != "proposal" or maps.proposal is not None]
        names = {**captions, "proposal": "P1/P2 proposal"}
        recording.send_blueprint(
            rrb.Blueprint(
                rrb.Horizontal(*[rrb.Spatial3DView(origin=f"/{prefix}/{v}", name=names[v]) for v in views])
            )
        )
    return maps


__all__ = [
    "COLORMAP",
    "PerceptionMaps",
    "VIEWS",
    "log_perception_snapshot",
    "perception_maps",
    "map_range",
    "scale_text",
    "score_colors",
]

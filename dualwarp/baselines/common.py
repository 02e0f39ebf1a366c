"""What every action proposer returns.

A proposer sees a :class:`dualwarp.trials.Observation` (the partial scans in the camera-base frame,
as the networks take them, and the world frame, the task, and -- for the Heuristic baseline only --
the ground-truth object pose and extents) and returns :class:`PairActions` in the world frame,
which the trial engine executes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["PairActions", "check_actions", "snap_to_scan"]


@dataclass
class PairActions:
    """One dual-gripper action pair a state, world frame."""

    p1: torch.Tensor
    """First contact points [m], shape [B, 3]."""
    R1: torch.Tensor
    """First rotations (columns approach, finger, approach x finger), shape [B, 3, 3]."""
    p2: torch.Tensor
    """Second contact points [m], shape [B, 3]."""
    R2: torch.Tensor
    """Second rotations, shape [B, 3, 3]."""
    index1: torch.Tensor | None = None
    """Index of p1 in the scan, int64 [B] (None where the proposer does not pick scan points)."""
    index2: torch.Tensor | None = None
    """Index of p2 in the scan, int64 [B]."""


def check_actions(actions: PairActions, count: int, *, where: str) -> None:
    """Raise ``ValueError`` naming ``where`` if the actions are not B finite points and rotations."""
    for name in ("p1", "p2"):
        v = getattr(actions, name)
        if tuple(v.shape) != (count, 3) or not bool(torch.isfinite(v).all()):
            raise ValueError(f"{where}: {name} must be finite with shape [{count}, 3], got {tuple(v.shape)}")
    for name in ("R1", "R2"):
        v = getattr(actions, name)
        if tuple(v.shape) != (count, 3, 3) or not bool(torch.isfinite(v).all()):
            raise ValueError(f"{where}: {name} must be finite with shape [{count}, 3, 3], "
                             f"got {tuple(v.shape)}")


def snap_to_scan(points_world: torch.Tensor, valid: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor,
                                                                                         torch.Tensor]:
    """The visible scan point nearest to each query point (batched, no loop).

    Args:
        points_world: scan points [m], shape [B, N, 3].
        valid: usable points, shape [B, N] bool.
        p: query points [m], shape [B, 3].

    Returns:
        ``(snapped [B, 3], index [B] int64)``.
    """
    d = (points_world - p[:, None]).norm(dim=-1)
    d = torch.where(valid, d, torch.full_like(d, float("inf")))
    index = d.argmin(dim=1)
    rows = torch.arange(points_world.shape[0], device=points_world.device)
    return points_world[rows, index], index

"""What every action proposer sees, and what it returns.

An :class:`Observation` is one batch of evaluation states: the partial scans (camera-base frame,
as the networks take them, and world frame), the task, and -- for the Heuristic baseline only --
the ground-truth object pose and extents. Proposers return :class:`PairActions` in the world
frame, which the trial engine executes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Observation", "PairActions", "check_actions", "snap_to_scan"]


@dataclass
class Observation:
    """A batch of B evaluation states (torch tensors on one device)."""

    task: str
    """Task name."""
    points: torch.Tensor
    """Scan points, camera-base frame, centred [m], shape [B, N, 3]."""
    normals: torch.Tensor
    """Outward unit normals, camera-base frame, shape [B, N, 3]."""
    points_world: torch.Tensor
    """The same points in the world frame [m], shape [B, N, 3]."""
    base_rotation: torch.Tensor
    """Camera-base axes as world columns, shape [B, 3, 3]."""
    task_param: torch.Tensor
    """Task parameter in the camera-base frame, shape [B, 3] (unit vector) or [B, 1] (angle [rad])."""
    task_world: torch.Tensor
    """Task parameter in the world frame, same shape as ``task_param``."""
    pose: torch.Tensor
    """Settled object poses (x, y, z, qx, qy, qz, qw), world frame, shape [B, 7]."""
    extents: torch.Tensor
    """Full bounding-box sizes of the objects in their own frame [m], shape [B, 3]."""
    valid: torch.Tensor
    """Points that belong to a seen object, shape [B, N] bool."""
    centre: torch.Tensor
    """World position of the camera-base origin (the cloud centre) [m], shape [B, 3]."""

    @property
    def count(self) -> int:
        """Batch size B."""
        return int(self.points.shape[0])

    def to_world(self, p: torch.Tensor, R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Camera-base points [B, 3] and rotations [B, 3, 3] to the world frame: ``(p_w, R_w)``."""
        return (self.base_rotation @ p[..., None])[..., 0] + self.centre, self.base_rotation @ R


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

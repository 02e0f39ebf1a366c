"""What the proposers share: every proposer returns one :class:`dualwarp.actions.ActionPair`.

A proposer sees a :class:`dualwarp.trials.Observation` (the partial scans in the camera-base frame,
as the networks take them, and the world frame, the task, and -- for the Heuristic baseline only --
the ground-truth object pose and extents) and returns a :class:`dualwarp.actions.ActionPair` in the
world frame, which the trial engine executes.
"""

from __future__ import annotations

import torch

__all__ = ["snap_to_scan"]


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

"""Object-frame geometry shared by the heuristic rules of the task modules (torch, batched).

Objects rest upright, so a settled pose's yaw about world z is its whole rotation; the rules
place points on the object's axis-aligned bounding box in that yaw frame (origin at the centre
of the box's bottom face) and turn them back to the world.
"""

from __future__ import annotations

import torch

PALM_MARGIN = 0.008
"""Clearance [m] the heuristic rules keep between the palm and the ground, on top of the palm's
half width."""


def palm_reach(profile) -> float:
    """How far [m] the palm of ``profile``'s gripper (a :class:`dualwarp.tasks.PhysicsProfile`)
    reaches from the approach axis along its finger axis, plus :data:`PALM_MARGIN`: a contact lower
    than this cannot take a vertical finger axis without the palm touching the ground (0.11 m for
    the 1x hand, 0.212 m for the released pushing profile's 2x hand)."""
    return profile.palm_half_width + PALM_MARGIN


def yaw_of(pose: torch.Tensor) -> torch.Tensor:
    """Heading about world z [rad] of poses (x, y, z, qx, qy, qz, qw), shape [B, 7] -> [B]."""
    qx, qy, qz, qw = pose[:, 3], pose[:, 4], pose[:, 5], pose[:, 6]
    return torch.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def yaw_frame(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin of the objects' yaw, each [B, 1]."""
    yaw = yaw_of(pose)
    return torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]


def vec_to_world(v: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Object-yaw-frame vectors [B, 3] to world vectors [B, 3] (``c``, ``s`` from :func:`yaw_frame`)."""
    x = c[:, 0] * v[:, 0] - s[:, 0] * v[:, 1]
    y = s[:, 0] * v[:, 0] + c[:, 0] * v[:, 1]
    return torch.stack([x, y, v[:, 2]], dim=1)


def gripper_frame(approach: torch.Tensor, finger: torch.Tensor) -> torch.Tensor:
    """Rotations [B, 3, 3] from unit approach axes and (not necessarily orthogonal) finger hints [B, 3]."""
    a = torch.nn.functional.normalize(approach, dim=1)
    f = finger - (finger * a).sum(dim=1, keepdim=True) * a
    f = torch.nn.functional.normalize(f, dim=1)
    return torch.stack([a, f, torch.linalg.cross(a, f)], dim=2)


def unit_axes(B: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The x, y and z unit vectors, each [B, 3], with ``like``'s dtype and device."""
    ex, ey, ez = (torch.zeros(B, 3, dtype=like.dtype, device=like.device) for _ in range(3))
    ex[:, 0], ey[:, 1], ez[:, 2] = 1.0, 1.0, 1.0
    return ex, ey, ez


def box_entry(origin: torch.Tensor, direction: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Where the ray ``origin + t * direction`` (t <= 0, going backwards) leaves the box ``|x| <= half``.

    Shapes: origin [B, 3] (inside the box), direction [B, 3] (unit), half [B, 3] -> [B, 3].
    """
    d = torch.where(direction.abs() < 1e-9, torch.full_like(direction, 1e-9), direction)
    # Distance backwards to each slab boundary on the side opposite the direction.
    t = (origin + torch.sign(d) * half) / d
    t = torch.where(direction.abs() < 1e-9, torch.full_like(t, float("inf")), t)
    back = t.min(dim=1).values
    return origin - back[:, None] * direction


__all__ = [
    "PALM_MARGIN", "box_entry", "gripper_frame", "palm_reach", "unit_axes", "vec_to_world", "yaw_frame",
    "yaw_of",
]

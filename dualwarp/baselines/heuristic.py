"""The paper's Heuristic baseline, from ground-truth object pose and extents.

Rules (DualAfford, Sec. 5.2):

- pushing: two points halfway up, at the left and right fifths of the object's width across
  the push, both grippers pushing along l.

Points are placed on the object's axis-aligned bounding box (object frame) at the face that
looks against l, so they touch the real surface only where it fills its box; that is the
heuristic's known weakness, and the reason it is a baseline.
"""

from __future__ import annotations

import torch

PALM_HALF_WIDTH = 0.11
"""Half the gripper palm's extent along its finger axis, plus a margin [m]."""


def yaw_of(pose: torch.Tensor) -> torch.Tensor:
    """Heading about world z [rad] of poses (x, y, z, qx, qy, qz, qw), shape [B, 7] -> [B]."""
    qx, qy, qz, qw = pose[:, 3], pose[:, 4], pose[:, 5], pose[:, 6]
    return torch.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def _box_entry(origin: torch.Tensor, direction: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Where the ray ``origin + t * direction`` (t <= 0, going backwards) leaves the box ``|x| <= half``.

    Shapes: origin [B, 3] (inside the box), direction [B, 3] (unit), half [B, 3] -> [B, 3].
    """
    d = torch.where(direction.abs() < 1e-9, torch.full_like(direction, 1e-9), direction)
    # Distance backwards to each slab boundary on the side opposite the direction.
    t = (origin + torch.sign(d) * half) / d
    t = torch.where(direction.abs() < 1e-9, torch.full_like(t, float("inf")), t)
    back = t.min(dim=1).values
    return origin - back[:, None] * direction


def heuristic_pushing(
    pose: torch.Tensor, extents: torch.Tensor, direction: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Two pushes at the left and right fifths, halfway up, along ``direction``.

    Args:
        pose: settled object poses (x, y, z, qx, qy, qz, qw), shape [B, 7], world frame.
        extents: full bounding-box sizes of the objects in their own frame [m], shape [B, 3]
            (object frame origin at the bottom-face centre of the box).
        direction: push directions l (horizontal unit vectors), shape [B, 3], world frame.

    Returns:
        p1, R1, p2, R2 in the world frame: points [B, 3], rotations [B, 3, 3] (approach along
        l; the finger axis vertical, so that two palms fit side by side, unless the contact is
        too low for the palm's half width, then horizontal across l).
    """
    yaw = yaw_of(pose)
    c, s = torch.cos(yaw), torch.sin(yaw)
    # l in the object's yaw frame (objects rest upright, so yaw is their whole rotation).
    lx = c * direction[:, 0] + s * direction[:, 1]
    ly = -s * direction[:, 0] + c * direction[:, 1]
    l_obj = torch.stack([lx, ly, torch.zeros_like(lx)], dim=1)
    l_obj = torch.nn.functional.normalize(l_obj, dim=1)
    across = torch.stack([-l_obj[:, 1], l_obj[:, 0], torch.zeros_like(lx)], dim=1)
    half = 0.5 * extents
    # Width of the box across the push: the support of the box along `across`.
    width = 2.0 * (across.abs() * half).sum(dim=1)
    centre = torch.zeros_like(l_obj)
    points = []
    for side in (1.0, -1.0):
        origin = centre + side * 0.3 * width[:, None] * across
        origin = torch.maximum(torch.minimum(origin, half - 1e-4), -half + 1e-4)
        hit = _box_entry(origin, l_obj, half)
        hit[:, 2] = half[:, 2]  # halfway up: the box's centre height above its bottom face
        points.append(hit)
    cos, sin = c[:, None], s[:, None]

    def to_world(p_obj: torch.Tensor) -> torch.Tensor:
        x = cos[:, 0] * p_obj[:, 0] - sin[:, 0] * p_obj[:, 1]
        y = sin[:, 0] * p_obj[:, 0] + cos[:, 0] * p_obj[:, 1]
        return torch.stack([x, y, p_obj[:, 2]], dim=1) + pose[:, :3]

    approach = torch.nn.functional.normalize(
        torch.stack([direction[:, 0], direction[:, 1], torch.zeros_like(lx)], dim=1), dim=1
    )
    across_world = torch.stack([-approach[:, 1], approach[:, 0], torch.zeros_like(lx)], dim=1)
    up = torch.zeros_like(approach)
    up[:, 2] = 1.0
    low = (half[:, 2] < PALM_HALF_WIDTH)[:, None]
    finger = torch.where(low, across_world, up)
    R = torch.stack([approach, finger, torch.linalg.cross(approach, finger)], dim=2)
    return to_world(points[0]), R, to_world(points[1]), R.clone()

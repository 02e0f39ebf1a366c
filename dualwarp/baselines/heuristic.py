"""The paper's Heuristic baseline, from ground-truth object pose and extents.

Rules (DualAfford, Sec. 5.2):

- pushing: two points halfway up, at the left and right fifths of the object's width across
  the push, both grippers pushing along l.
- rotating: a fulcrum on the top face, within the top one-tenth's side strip on the side of the
  rotation (the side the object turns towards), pointing down; the other gripper halfway up on
  the front face pushing horizontally, closer to the fulcrum for larger |theta|.
- toppling: points one-fifth up, at the left and right fifths, both grippers along l.
- picking-up: the left and right top edges, both grippers approaching down (along -l's vertical
  part, l being mostly up), the fingers across the edge so that they close around the wall.

"Left/right" and "front" are taken in the object's frame: for rotating and picking-up the front
face is the object's -x face (the camera's side in the released protocol, azimuth in the front
half) and left/right are along its y axis; for pushing and toppling they are across l.

Points are placed on the object's axis-aligned bounding box (object frame) at the face that
looks against l, so they touch the real surface only where it fills its box; that is the
heuristic's known weakness, and the reason it is a baseline.
"""

from __future__ import annotations

import math

import torch

from dualwarp.data.sampling import TASKS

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


def _yaw_frame(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin of the objects' yaw, each [B, 1]."""
    yaw = yaw_of(pose)
    return torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]


def _vec_to_world(v: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Object-yaw-frame vectors [B, 3] to world vectors [B, 3]."""
    x = c[:, 0] * v[:, 0] - s[:, 0] * v[:, 1]
    y = s[:, 0] * v[:, 0] + c[:, 0] * v[:, 1]
    return torch.stack([x, y, v[:, 2]], dim=1)


def _frame(approach: torch.Tensor, finger: torch.Tensor) -> torch.Tensor:
    """Rotations [B, 3, 3] from unit approach axes and (not necessarily orthogonal) finger hints [B, 3]."""
    a = torch.nn.functional.normalize(approach, dim=1)
    f = finger - (finger * a).sum(dim=1, keepdim=True) * a
    f = torch.nn.functional.normalize(f, dim=1)
    return torch.stack([a, f, torch.linalg.cross(a, f)], dim=2)


def _basis(B: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    ex, ey, ez = (torch.zeros(B, 3, dtype=like.dtype, device=like.device) for _ in range(3))
    ex[:, 0], ey[:, 1], ez[:, 2] = 1.0, 1.0, 1.0
    return ex, ey, ez


def heuristic_toppling(
    pose: torch.Tensor, extents: torch.Tensor, direction: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Two pushes at the left and right fifths, one-fifth up, along ``direction``.

    Args and returns as :func:`heuristic_pushing` (the contact height is 0.2 of the box's).
    """
    p1, R1, p2, R2 = heuristic_pushing(pose, extents, direction)
    # heuristic_pushing puts the points halfway up: move them to one-fifth of the height.
    drop = (0.5 - 0.2) * extents[:, 2]
    p1, p2 = p1.clone(), p2.clone()
    p1[:, 2] -= drop
    p2[:, 2] -= drop
    return p1, R1, p2, R2


def heuristic_rotating(
    pose: torch.Tensor, extents: torch.Tensor, angle: torch.Tensor, *, angle_range: tuple[float, float] = (
        math.radians(10.0), math.radians(50.0))
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A fulcrum pressing down near the side of the rotation, and a horizontal push on the front face.

    Args:
        pose: settled object poses, shape [B, 7], world frame.
        extents: full bounding-box sizes [m], shape [B, 3].
        angle: signed rotation theta [rad] (> 0 anticlockwise about z), shape [B] or [B, 1].
        angle_range: the task's |theta| range [rad]; the push moves from 0.7 to 0.3 of the width
            away from the fulcrum as |theta| goes from its low to its high end.

    Returns:
        p1 (the fulcrum), R1, p2 (the push), R2 in the world frame: [B, 3], [B, 3, 3] each.
    """
    angle = angle.reshape(-1)
    B = pose.shape[0]
    if angle.shape[0] != B:
        raise ValueError(f"heuristic_rotating: angle must have B={B} entries, got shape {tuple(angle.shape)}")
    c, s = _yaw_frame(pose)
    half = 0.5 * extents
    ex, ey, ez = _basis(B, pose)
    sign = torch.where(angle >= 0, 1.0, -1.0).to(pose.dtype)
    # Pushing +x on the -x face at y < y_f turns the object anticlockwise about the fulcrum at y_f > 0.
    y_f = sign * 0.8 * half[:, 1]  # inside the side tenth of the width
    fulcrum = torch.stack([torch.zeros_like(y_f), y_f, extents[:, 2]], dim=1)
    lo, hi = angle_range
    frac = ((angle.abs() - lo) / max(hi - lo, 1e-9)).clamp(0.0, 1.0)
    gap = (0.7 - 0.4 * frac) * extents[:, 1]
    push = torch.stack([-half[:, 0], y_f - sign * gap, half[:, 2]], dim=1)
    low = (half[:, 2] < PALM_HALF_WIDTH)[:, None]
    R_f = _frame(_vec_to_world(-ez, c, s), _vec_to_world(ex, c, s))
    R_p = _frame(_vec_to_world(ex, c, s), torch.where(low, _vec_to_world(ey, c, s), ez))
    return (_vec_to_world(fulcrum, c, s) + pose[:, :3], R_f, _vec_to_world(push, c, s) + pose[:, :3], R_p)


def heuristic_picking_up(
    pose: torch.Tensor, extents: torch.Tensor, direction: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Grasps on the left and right top edges, approaching down, fingers across the edge.

    Args:
        pose: settled object poses, shape [B, 7], world frame.
        extents: full bounding-box sizes [m], shape [B, 3].
        direction: lift directions l (unit, mostly up), shape [B, 3], world frame (the rule does not
            depend on it beyond checking its shape; the grasps then lift along l).

    Returns:
        p1 (the left edge, +y), R1, p2 (the right edge, -y), R2 in the world frame.
    """
    B = pose.shape[0]
    if tuple(direction.shape) != (B, 3):
        raise ValueError(f"heuristic_picking_up: direction must have shape [{B}, 3], "
                         f"got {tuple(direction.shape)}")
    c, s = _yaw_frame(pose)
    half = 0.5 * extents
    ex, ey, ez = _basis(B, pose)
    zero = torch.zeros(B, dtype=pose.dtype, device=pose.device)
    points = []
    for side in (1.0, -1.0):
        p = torch.stack([zero, side * half[:, 1], extents[:, 2]], dim=1)
        points.append(_vec_to_world(p, c, s) + pose[:, :3])
    R = _frame(_vec_to_world(-ez, c, s), _vec_to_world(ey, c, s))
    return points[0], R, points[1], R.clone()


def heuristic_actions(
    task: str, pose: torch.Tensor, extents: torch.Tensor, task_world: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The paper's heuristic for ``task``: (p1, R1, p2, R2) in the world frame.

    Args:
        task: one of ``"pushing"``, ``"rotating"``, ``"toppling"``, ``"picking-up"``.
        pose: settled object poses, shape [B, 7].
        extents: full bounding-box sizes [m], shape [B, 3].
        task_world: task parameter in the world frame, [B, 3] (unit vector) or [B, 1] (angle [rad]).
    """
    if task not in TASKS:
        raise ValueError(f"heuristic_actions: task must be one of {TASKS}, got {task!r}")
    if pose.dim() != 2 or pose.shape[1] != 7 or tuple(extents.shape) != (pose.shape[0], 3):
        raise ValueError(f"heuristic_actions: pose must be [B, 7] and extents [B, 3], got "
                         f"{tuple(pose.shape)} and {tuple(extents.shape)}")
    if task == "pushing":
        return heuristic_pushing(pose, extents, task_world)
    if task == "toppling":
        return heuristic_toppling(pose, extents, task_world)
    if task == "rotating":
        return heuristic_rotating(pose, extents, task_world)
    return heuristic_picking_up(pose, extents, task_world)

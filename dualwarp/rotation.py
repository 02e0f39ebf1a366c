"""Gripper orientations: the 6D representation, Gram-Schmidt, and the geodesic distance.

Convention (shared by the whole of dualwarp): a gripper rotation ``R`` has as columns

* column 0, the approach direction ``a`` (unit, from the palm into the object),
* column 1, the finger axis ``f`` (the direction the fingers open and close along),
* column 2, ``a x f``.

Its 6D representation (Zhou et al., CVPR 2019) is the first two columns concatenated,
``[a_x, a_y, a_z, f_x, f_y, f_z]``; :func:`rotation_from_6d` maps any 6-vector with non-parallel
halves back to a rotation by Gram-Schmidt, so network outputs need no constraint.
"""

from __future__ import annotations

import math

import torch

_EPS = 1e-8


def _check_last(x: torch.Tensor, shape: tuple[int, ...], name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[x.dim() - len(shape):]) != shape or x.dim() < len(shape):
        raise ValueError(f"{name} must have shape [..., {', '.join(map(str, shape))}], got {list(x.shape)}")


def rotation_from_6d(d6: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt: 6D representation to rotation matrix.

    Args:
        d6: approach and finger vectors concatenated (any length, not necessarily orthogonal),
            shape [..., 6].

    Returns:
        Rotation matrices with columns (approach, finger, approach x finger), orthonormal with
        determinant 1, shape [..., 3, 3].
    """
    _check_last(d6, (6,), "d6")
    a, f = d6[..., :3], d6[..., 3:]
    b1 = a / a.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    f = f - (b1 * f).sum(-1, keepdim=True) * b1
    b2 = f / f.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def rotation_to_6d(rot: torch.Tensor) -> torch.Tensor:
    """Rotation matrix to its 6D representation (first two columns concatenated).

    Args:
        rot: rotation matrices, shape [..., 3, 3].

    Returns:
        ``[approach, finger]``, shape [..., 6].
    """
    _check_last(rot, (3, 3), "rot")
    return torch.cat([rot[..., :, 0], rot[..., :, 1]], dim=-1)


def normalize_6d(d6: torch.Tensor) -> torch.Tensor:
    """Project a 6D vector onto a valid one (unit, orthogonal halves), shape [..., 6] -> [..., 6]."""
    return rotation_to_6d(rotation_from_6d(d6))


def geodesic_distance(rot_a: torch.Tensor, rot_b: torch.Tensor) -> torch.Tensor:
    """Angle of the relative rotation ``rot_a^T rot_b`` [rad], in [0, pi].

    Computed as ``atan2(|sin|, cos)`` of the relative rotation, which (unlike ``acos`` of the
    trace) keeps finite gradients at 0 and pi and is exact at both ends.

    Args:
        rot_a: rotation matrices, shape [..., 3, 3].
        rot_b: rotation matrices, broadcastable against ``rot_a``, shape [..., 3, 3].

    Returns:
        Geodesic distances [rad], shape [...] (the broadcast batch shape).
    """
    _check_last(rot_a, (3, 3), "rot_a")
    _check_last(rot_b, (3, 3), "rot_b")
    rel = rot_a.transpose(-1, -2) @ rot_b
    cos = 0.5 * (rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2] - 1.0)
    axis = torch.stack(
        [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]],
        dim=-1,
    )
    sin = 0.5 * torch.sqrt((axis * axis).sum(-1) + _EPS * _EPS)
    return torch.atan2(sin, cos).clamp(0.0, math.pi)


def geodesic_distance_6d(d6_a: torch.Tensor, d6_b: torch.Tensor) -> torch.Tensor:
    """Geodesic distance [rad] between the rotations of two 6D representations, shape [..., 6] -> [...]."""
    return geodesic_distance(rotation_from_6d(d6_a), rotation_from_6d(d6_b))


def random_rotations(count: int, *, generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """Uniformly random rotations (normalised Gaussian quaternions), shape [count, 3, 3]."""
    q = torch.randn(count, 4, generator=generator, device=device)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        dim=-2,
    )


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``v`` [B, 3] by unit quaternions ``q`` [B, 4] in (x, y, z, w) order (Warp's)."""
    xyz, w = q[:, :3], q[:, 3:]
    t = 2.0 * torch.linalg.cross(xyz, v, dim=-1)
    return v + w * t + torch.linalg.cross(xyz, t, dim=-1)


def orthonormal_basis(n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two unit vectors completing unit vectors ``n`` [B, 3] to a right-handed frame (b1, b2, n).

    Branch-free construction of Duff et al. (2017), continuous except at n_z = -1 exactly.
    """
    x, y, z = n.unbind(-1)
    sign = torch.where(z >= 0, torch.ones_like(z), -torch.ones_like(z))
    a = -1.0 / (sign + z)
    b = x * y * a
    b1 = torch.stack([1.0 + sign * x * x * a, sign * b, -sign * x], dim=-1)
    b2 = torch.stack([b, sign + y * y * a, -y], dim=-1)
    return b1, b2


def yaw_matrix(yaw: torch.Tensor) -> torch.Tensor:
    """Rotations about z by ``yaw`` [B] [rad], shape [B, 3, 3]."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([torch.stack([c, -s, zero], -1), torch.stack([s, c, zero], -1),
                        torch.stack([zero, zero, one], -1)], -2)

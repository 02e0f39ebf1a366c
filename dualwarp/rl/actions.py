"""How the RL sampler's raw actions (what a policy outputs, any vector of R^n) become gripper poses.

Every mapping reads each gripper's action in its *contact frame* ``F`` (a rotation about world z:
``F = yaw_frame(rim axis)`` in the env's ``"rim"`` frame, the identity in its ``"world"`` frame;
see :mod:`dualwarp.rl.env`). The prior's grasp in that frame is :data:`DOWN`: approach straight
down (-z), fingers along x, i.e. across the rim in the rim frame.

``"residual"`` (the default, :data:`RESIDUAL_DIM` = 10 numbers, 5 per gripper ``[w (3), o (2)]``)
    a bounded residual around the prior's top-down grasp, every number changing the grasp:

    * rotation: ``R = F @ DOWN @ exp([omega]x)`` with the axis-angle vector
      ``omega = max_angle * tanh(|w|) * w / |w|`` in the grasp's own frame, so the geodesic angle
      between ``R`` and the prior's grasp ``F @ DOWN`` is ``max_angle * tanh(|w|) < max_angle``
      [rad];
    * contact offset: ``o' = max_offset * tanh(|o|) * o / |o|`` [m] in the contact frame's
      horizontal plane (x across the rim, y along it), ``|o'| < max_offset``; the contact point
      becomes the visible scan point nearest to ``p + F @ (o'_x, o'_y, 0)`` (so it moves at most
      ``2 max_offset``: p itself is a candidate), so that a trial stays a pair of scan points and
      the stored record ``(p, R)`` is exactly what ran (a free offset would store one contact and
      execute another).

    The zero action is the prior's grasp at the prior's points. Why not 6D: two 6D orientations
    have 12 numbers for 6 rotational degrees of freedom (the Gram-Schmidt map ignores each
    column's length and the second column's part along the first), so half of a Gaussian's
    exploration moved nothing; and a 6D vector has no bound on how far it turns the grasp.

``"rot6d"`` (the earlier mapping, 12 numbers): the two 6D orientations ``[approach, finger]``
    (Zhou et al. 2019) read in the contact frame, ``R = F @ rotation_from_6d(a)``; the contact
    points are the prior's. Its prior grasp is :data:`DOWNWARD_GRASPS`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch

from dualwarp.config import check_choices, choices
from dualwarp.rotation import rotation_from_6d, rotation_to_6d

__all__ = [
    "ACTION_SPACES",
    "DOWN",
    "DOWNWARD_GRASPS",
    "RESIDUAL_DIM",
    "ROT6D_DIM",
    "ActionMapping",
    "axis_angle_matrix",
    "bounded_vector",
    "nearest_scan_point",
]

ACTION_SPACES = ("residual", "rot6d")
"""The action mappings (see the module docstring)."""

RESIDUAL_DIM = 10
"""Width of a ``"residual"`` action: per gripper a rotation residual (3) and a contact offset (2)."""
ROT6D_DIM = 12
"""Width of a ``"rot6d"`` action: two 6D orientations."""

DOWN = ((0.0, 1.0, 0.0), (0.0, 0.0, -1.0), (-1.0, 0.0, 0.0))
"""The prior's grasp in a contact frame, rows of a rotation matrix whose columns are approach
(0, 0, -1), finger (1, 0, 0) and approach x finger (0, -1, 0): straight down, fingers along x."""

DOWNWARD_GRASPS = tuple(rotation_to_6d(torch.tensor(DOWN)).tolist()) * 2
"""The prior's grasp of both grippers as a ``"rot6d"`` action: (0, 0, -1, 1, 0, 0) twice."""


def bounded_vector(a: torch.Tensor, bound: float) -> torch.Tensor:
    """``bound * tanh(|a|) * a / |a|`` over the last axis: any vector of R^k to the open ball of
    radius ``bound`` (0 to 0, smooth there, direction kept).

    Args:
        a: vectors, shape [..., k].
        bound: radius of the ball (same unit as the result).

    Returns:
        Shape [..., k], norms ``bound * tanh(|a|) < bound``.
    """
    n = a.norm(dim=-1, keepdim=True)
    # tanh(n) / n -> 1 as n -> 0; below 1e-6 the ratio is 1 to float precision.
    ratio = torch.where(n > 1e-6, torch.tanh(n) / n.clamp_min(1e-6), torch.ones_like(n))
    return bound * ratio * a


def axis_angle_matrix(omega: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``exp([omega]x)`` of axis-angle vectors (Rodrigues' formula).

    Args:
        omega: axis times angle [rad], shape [B, 3].

    Returns:
        Rotations, shape [B, 3, 3] (the identity for omega = 0).
    """
    theta = omega.norm(dim=-1)
    small = theta < 1e-6
    t = theta.clamp_min(1e-6)
    # sin(t) / t and (1 - cos(t)) / t^2 with their limits 1 and 1/2 at t -> 0.
    a = torch.where(small, torch.ones_like(theta), torch.sin(t) / t)
    b = torch.where(small, torch.full_like(theta, 0.5), (1.0 - torch.cos(t)) / (t * t))
    x, y, z = omega.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1),
                     torch.stack([-y, x, zero], -1)], -2)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand_as(K)
    return eye + a[:, None, None] * K + b[:, None, None] * (K @ K)


def nearest_scan_point(points: torch.Tensor, valid: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Index of the valid scan point nearest to each target, int64 [B].

    Args:
        points: scans [m], shape [B, N, 3]. valid: usable points, bool [B, N].
        target: points [m], shape [B, 3], in the scans' frame.
    """
    d = (points - target[:, None, :]).square().sum(-1)
    return torch.where(valid, d, torch.full_like(d, math.inf)).argmin(dim=1)


@dataclass(frozen=True)
class ActionMapping:
    """Raw policy actions to gripper rotations and contact offsets (see the module docstring)."""

    kind: str = field(default="residual", metadata=choices(*ACTION_SPACES))
    """``"residual"`` (bounded residual around the prior's top-down grasp) or ``"rot6d"``."""
    max_angle: float = math.radians(30.0)
    """Bound of the residual rotation's angle [rad] (``"residual"``)."""
    max_offset: float = 0.02
    """Bound of the contact offset's length [m] (``"residual"``)."""

    def __post_init__(self):
        check_choices(self)
        if not 0.0 <= self.max_angle <= math.pi or self.max_offset < 0.0:
            raise ValueError(f"ActionMapping: need 0 <= max_angle <= pi [rad] and max_offset >= 0 [m], "
                             f"got {self.max_angle}, {self.max_offset}")

    @property
    def dim(self) -> int:
        """Width of one action: :data:`RESIDUAL_DIM` or :data:`ROT6D_DIM`."""
        return RESIDUAL_DIM if self.kind == "residual" else ROT6D_DIM

    @property
    def initial_action(self) -> tuple[float, ...]:
        """The action of the prior's grasp (an untrained policy's mean): zeros, or
        :data:`DOWNWARD_GRASPS`."""
        return (0.0,) * RESIDUAL_DIM if self.kind == "residual" else DOWNWARD_GRASPS

    def describe(self) -> dict:
        """Plain-type description (checkpoints, manifests)."""
        return asdict(self)

    def apply(self, actions: torch.Tensor, frame1: torch.Tensor, frame2: torch.Tensor):
        """World rotations and contact offsets of a batch of raw actions.

        Args:
            actions: raw actions, shape [B, dim] (any real values).
            frame1, frame2: each gripper's contact frame (rotations about world z), [B, 3, 3].

        Returns:
            ``(R1, R2, offset1, offset2)``: world rotations [B, 3, 3] (columns approach, finger,
            approach x finger) and world-frame contact offsets [m] [B, 3] (horizontal; zeros for
            ``"rot6d"``).
        """
        B = actions.shape[0]
        if actions.shape != (B, self.dim):
            raise ValueError(f"actions must have shape ({B}, {self.dim}) for the {self.kind!r} mapping, "
                             f"got {tuple(actions.shape)}")
        if self.kind == "rot6d":
            zero = torch.zeros(B, 3, dtype=actions.dtype, device=actions.device)
            return (frame1 @ rotation_from_6d(actions[:, :6]), frame2 @ rotation_from_6d(actions[:, 6:]),
                    zero, zero.clone())
        down = torch.tensor(DOWN, dtype=actions.dtype, device=actions.device)
        out = []
        for a, frame in ((actions[:, :5], frame1), (actions[:, 5:], frame2)):
            R = frame @ down @ axis_angle_matrix(bounded_vector(a[:, :3], self.max_angle))
            o = bounded_vector(a[:, 3:5], self.max_offset)
            offset = (frame[:, :, :2] @ o[:, :, None])[:, :, 0]
            out.append((R, offset))
        (R1, o1), (R2, o2) = out
        return R1, R2, o1, o2

"""The random interaction sampler of the paper, batched on the device (torch).

A random interaction (released DualAfford code, ``collect_data.py`` / ``utils.cal_final_pose``):

* two distinct contact points, uniform over the visible points of the scan;
* at each, a gripper orientation in the hemisphere above the tangent plane: the approach
  direction (column 0 of R, from the palm into the object) deviates from the inward normal
  ``-n`` by an angle ``|N(0, 25 deg)|`` in a uniformly random direction; the finger axis
  (column 1) is uniform on the circle orthogonal to the approach; column 2 = approach x finger.
  The released code draws the angle without a bound (so about 3 in 10,000 draws leave the
  hemisphere); here the half-normal is truncated at ``max_deviation`` (default 90 deg) by
  inverse-CDF sampling, so every approach points into the surface.

The task parameter comes from the task's module (:meth:`dualwarp.tasks.Task.sample`); in the
released collection the task of a trial is its *observed* motion, so a random trial needs no task up
front and the drawn one serves only as the fallback of the hindsight label.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from dualwarp.actions import ActionPair
from dualwarp.rotation import orthonormal_basis
from dualwarp.tasks import get_task
from dualwarp.tasks.base import unit

__all__ = [
    "Interactions",
    "OrientationConfig",
    "sample_contact_pairs",
    "sample_interactions",
    "sample_orientations",
]


@dataclass
class OrientationConfig:
    """Orientation sampling around the inward normal."""

    deviation_std: float = math.radians(25.0)
    """Standard deviation of the half-normal deviation from the inward normal [rad]."""
    max_deviation: float = 0.5 * math.pi
    """Truncation of the deviation [rad], at most pi/2 (the tangent plane)."""

    def __post_init__(self):
        if not self.deviation_std > 0.0:
            raise ValueError(f"OrientationConfig.deviation_std must be > 0 [rad], got {self.deviation_std}")
        if not 0.0 < self.max_deviation <= 0.5 * math.pi:
            raise ValueError(
                f"OrientationConfig.max_deviation must lie in (0, pi/2] [rad], got {self.max_deviation}"
            )


@dataclass
class Interactions:
    """A batch of random two-gripper interactions (frame: that of the input points)."""

    pair: ActionPair
    """The action pairs: contact points [m] [B, 3], rotations [B, 3, 3] and their scan indices int64 [B]."""
    task: torch.Tensor
    """Task parameter, shape [B, 3] (unit vector) or [B, 1] (rotating: angle [rad])."""
    valid: torch.Tensor
    """The cloud had two usable points (else indices are 0 and the actions meaningless), [B] bool."""

    def where(self, take: torch.Tensor, other: Interactions) -> Interactions:
        """Rows of ``other`` where ``take`` ([B] bool) is True, rows of ``self`` elsewhere."""
        return Interactions(self.pair.where(take, other.pair),
                            torch.where(take[:, None], other.task, self.task),
                            torch.where(take, other.valid, self.valid))


def sample_orientations(
    normals: torch.Tensor,
    *,
    config: OrientationConfig | None = None,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Random gripper rotations above the tangent planes of the given outward normals.

    Args:
        normals: Outward unit surface normals, shape [B, 3].
        config: Deviation distribution; default :class:`OrientationConfig`.
        generator: Torch generator on the normals' device.

    Returns:
        Rotations, shape [B, 3, 3]: column 0 the approach (``dot(approach, n) < 0``), column 1
        the finger axis, column 2 their cross product.
    """
    if normals.dim() != 2 or normals.shape[-1] != 3:
        raise ValueError(f"normals must have shape [B, 3], got {tuple(normals.shape)}")
    config = config or OrientationConfig()
    B = normals.shape[0]
    dev, dt = normals.device, normals.dtype
    inward = -unit(normals)
    u = torch.rand(3, B, generator=generator, device=dev, dtype=dt)
    # truncated half-normal by inverse CDF: P(|X| < t) = erf(t / (sigma sqrt 2))
    s = config.deviation_std * math.sqrt(2.0)
    top = math.erf(config.max_deviation / s)
    deviation = (s * torch.erfinv(u[0] * top)).clamp(max=config.max_deviation)
    e1, e2 = orthonormal_basis(inward)
    phi = 2.0 * math.pi * u[1]
    tilt = phi.cos()[:, None] * e1 + phi.sin()[:, None] * e2
    approach = unit(deviation.cos()[:, None] * inward + deviation.sin()[:, None] * tilt)
    f1, f2 = orthonormal_basis(approach)
    psi = 2.0 * math.pi * u[2]
    finger = unit(psi.cos()[:, None] * f1 + psi.sin()[:, None] * f2)
    return torch.stack([approach, finger, torch.cross(approach, finger, dim=-1)], dim=-1)


def sample_contact_pairs(
    valid: torch.Tensor,
    *,
    points: torch.Tensor | None = None,
    min_distance: float = 0.0,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Two distinct random point indices per cloud, uniform over the valid points.

    Args:
        valid: Usable points, shape [B, P], bool.
        points: Point positions [m], shape [B, P, 3]; needed only with ``min_distance``.
        min_distance: Smallest distance between the two points [m] (0: any two distinct points).
        generator: Torch generator on the device of ``valid``.

    Returns:
        ``(index1, index2, ok)``: shapes [B], [B] (int64) and [B] (bool; False where no such
        pair exists, then both indices are 0).
    """
    if valid.dim() != 2 or valid.dtype != torch.bool:
        raise ValueError(f"valid must be a bool tensor [B, P], got {valid.dtype} {tuple(valid.shape)}")
    B, P = valid.shape
    if P < 2:
        raise ValueError(f"clouds need at least 2 points to pick a pair, got shape {tuple(valid.shape)}")
    keys = torch.rand(2, B, P, generator=generator, device=valid.device)
    first_key = torch.where(valid, keys[0], torch.full_like(keys[0], -1.0))
    index1 = first_key.argmax(dim=1)
    second_ok = valid.clone()
    second_ok[torch.arange(B, device=valid.device), index1] = False
    if min_distance > 0.0:
        if points is None or points.shape[:2] != valid.shape or points.shape[-1] != 3:
            raise ValueError(f"min_distance needs points of shape [{B}, {P}, 3]")
        anchor = torch.gather(points, 1, index1[:, None, None].expand(-1, 1, 3))
        second_ok &= (points - anchor).norm(dim=-1) >= min_distance
    second_key = torch.where(second_ok, keys[1], torch.full_like(keys[1], -1.0))
    index2 = second_key.argmax(dim=1)
    ok = valid.any(dim=1) & second_ok.any(dim=1)
    zero = torch.zeros_like(index1)
    return torch.where(ok, index1, zero), torch.where(ok, index2, zero), ok


def sample_interactions(
    points: torch.Tensor,
    normals: torch.Tensor,
    task: str,
    *,
    valid: torch.Tensor | None = None,
    min_distance: float = 0.0,
    orientation: OrientationConfig | None = None,
    generator: torch.Generator | None = None,
) -> Interactions:
    """One random two-gripper interaction per cloud.

    Args:
        points: Cloud points [m], shape [B, P, 3] (e.g. :class:`~dualwarp.sensing.scan.Cloud`
            points in the camera-base frame, or world points).
        normals: Outward unit normals, shape [B, P, 3], same frame.
        task: Task name (for the task parameter).
        valid: Usable points, shape [B, P] bool; default all.
        min_distance: Smallest distance between the two contact points [m].
        orientation: Orientation distribution; default :class:`OrientationConfig`.
        generator: Torch generator on the points' device; one generator and seed give the same
            batch again.

    Returns:
        :class:`Interactions` in the frame of ``points``.
    """
    task_spec = get_task(task)
    if points.dim() != 3 or points.shape[-1] != 3 or normals.shape != points.shape:
        raise ValueError(
            f"points and normals must both have shape [B, P, 3], got {tuple(points.shape)} and "
            f"{tuple(normals.shape)}"
        )
    B, P, _ = points.shape
    if valid is None:
        valid = torch.ones(B, P, dtype=torch.bool, device=points.device)
    elif valid.shape != (B, P):
        raise ValueError(f"valid must have shape [{B}, {P}], got {tuple(valid.shape)}")
    i1, i2, ok = sample_contact_pairs(valid, points=points, min_distance=min_distance, generator=generator)
    rows = torch.arange(B, device=points.device)
    both = torch.cat([normals[rows, i1], normals[rows, i2]], dim=0)
    R = sample_orientations(both, config=orientation, generator=generator)
    l = task_spec.sample(B, generator=generator, device=points.device).to(points.dtype)
    pair = ActionPair(p1=points[rows, i1], R1=R[:B], p2=points[rows, i2], R2=R[B:], index1=i1, index2=i2)
    return Interactions(pair=pair, task=l, valid=ok)

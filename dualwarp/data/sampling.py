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

Task parameters (:func:`sample_task`), in the frame of the points (world or camera-base; both
are z up, and every distribution here is invariant under rotations about z):

* ``pushing`` -- a horizontal unit vector, uniform azimuth;
* ``rotating`` -- a signed angle [rad], magnitude uniform in [10, 50] deg (the success check
  needs more than 10 deg; the released code's task range is (-50, 50) deg), random sign;
* ``toppling`` -- a horizontal unit vector, uniform azimuth;
* ``picking-up`` -- a unit vector uniform in a cone of half-angle 30 deg about +z ("mostly up").

In the released collection the task of a trial is its *observed* motion, so a random trial
needs no task up front; :func:`sample_task` serves evaluation configurations and the random
baseline, and :func:`perturb_task` the task-perturbed negatives of the released dataset
(a task at least 30 deg (pushing, toppling), 20 deg (rotating, within (-50, 50) deg) or
45 deg (picking-up) away from the observed one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch

__all__ = [
    "TASKS",
    "Interactions",
    "OrientationConfig",
    "TaskConfig",
    "orthonormal_basis",
    "perturb_task",
    "sample_contact_pairs",
    "sample_interactions",
    "sample_orientations",
    "sample_task",
    "task_dim",
]

TASKS = ("pushing", "rotating", "toppling", "picking-up")


def _check_task(task: str) -> None:
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")


def task_dim(task: str) -> int:
    """Length of the task parameter: 1 for rotating (an angle), else 3 (a unit vector)."""
    _check_task(task)
    return 1 if task == "rotating" else 3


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
class TaskConfig:
    """Ranges of the random task parameters."""

    rotate_min: float = math.radians(10.0)
    """Smallest rotation magnitude [rad]."""
    rotate_max: float = math.radians(50.0)
    """Largest rotation magnitude [rad]."""
    pickup_cone: float = math.radians(30.0)
    """Half-angle of the cone about +z of pick-up directions [rad]."""
    perturb_angle: dict | None = None
    """Smallest angle [rad] between a perturbed and the original task, per task name; default the
    released code's 30 deg (pushing, toppling), 20 deg (rotating), 45 deg (picking-up)."""

    def __post_init__(self):
        if not 0.0 <= self.rotate_min <= self.rotate_max:
            raise ValueError(
                f"TaskConfig needs 0 <= rotate_min <= rotate_max, got {self.rotate_min}, {self.rotate_max}"
            )
        if not 0.0 <= self.pickup_cone <= math.pi:
            raise ValueError(f"TaskConfig.pickup_cone must lie in [0, pi] [rad], got {self.pickup_cone}")
        default = {
            "pushing": math.radians(30.0),
            "rotating": math.radians(20.0),
            "toppling": math.radians(30.0),
            "picking-up": math.radians(45.0),
        }
        default.update(self.perturb_angle or {})
        for name in default:
            _check_task(name)
        self.perturb_angle = default


@dataclass
class Interactions:
    """A batch of random two-gripper actions (frame: that of the input points)."""

    p1: torch.Tensor
    """First contact point [m], shape [B, 3]."""
    R1: torch.Tensor
    """First gripper rotation (columns approach, finger, approach x finger), shape [B, 3, 3]."""
    p2: torch.Tensor
    """Second contact point [m], shape [B, 3]."""
    R2: torch.Tensor
    """Second gripper rotation, shape [B, 3, 3]."""
    index1: torch.Tensor
    """Index of p1 in the cloud, shape [B], int64."""
    index2: torch.Tensor
    """Index of p2 in the cloud, shape [B], int64."""
    task: torch.Tensor
    """Task parameter, shape [B, 3] (unit vector) or [B, 1] (rotating: angle [rad])."""
    valid: torch.Tensor
    """The cloud had two usable points (else indices are 0 and the actions meaningless), [B] bool."""

    def where(self, take: torch.Tensor, other: Interactions) -> Interactions:
        """Rows of ``other`` where ``take`` ([B] bool) is True, rows of ``self`` elsewhere."""
        def pick(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
            return torch.where(take.reshape(-1, *([1] * (a.dim() - 1))), b, a)

        return Interactions(**{f.name: pick(getattr(self, f.name), getattr(other, f.name))
                               for f in fields(self)})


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


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)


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
    inward = -_unit(normals)
    u = torch.rand(3, B, generator=generator, device=dev, dtype=dt)
    # truncated half-normal by inverse CDF: P(|X| < t) = erf(t / (sigma sqrt 2))
    s = config.deviation_std * math.sqrt(2.0)
    top = math.erf(config.max_deviation / s)
    deviation = (s * torch.erfinv(u[0] * top)).clamp(max=config.max_deviation)
    e1, e2 = orthonormal_basis(inward)
    phi = 2.0 * math.pi * u[1]
    tilt = phi.cos()[:, None] * e1 + phi.sin()[:, None] * e2
    approach = _unit(deviation.cos()[:, None] * inward + deviation.sin()[:, None] * tilt)
    f1, f2 = orthonormal_basis(approach)
    psi = 2.0 * math.pi * u[2]
    finger = _unit(psi.cos()[:, None] * f1 + psi.sin()[:, None] * f2)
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


def _horizontal(angle: torch.Tensor) -> torch.Tensor:
    return torch.stack([angle.cos(), angle.sin(), torch.zeros_like(angle)], dim=-1)


def sample_task(
    task: str,
    count: int,
    *,
    config: TaskConfig | None = None,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Random task parameters (see the module docstring for the distributions).

    Args:
        task: ``"pushing"``, ``"rotating"``, ``"toppling"`` or ``"picking-up"``.
        count: Batch size B.
        config: Ranges; default :class:`TaskConfig`.
        generator: Torch generator on ``device``.
        device: Torch device; default the generator's, else CPU.

    Returns:
        Shape [B, 3] (unit vectors) or [B, 1] (rotating: signed angle [rad], > 0 anticlockwise).
    """
    _check_task(task)
    config = config or TaskConfig()
    if device is None:
        device = generator.device if generator is not None else "cpu"
    u = torch.rand(2, int(count), generator=generator, device=device)
    if task in ("pushing", "toppling"):
        return _horizontal(2.0 * math.pi * u[0])
    if task == "rotating":
        magnitude = config.rotate_min + (config.rotate_max - config.rotate_min) * u[0]
        sign = torch.where(u[1] < 0.5, -1.0, 1.0)
        return (sign * magnitude)[:, None]
    # picking-up: uniform on the spherical cap of half-angle pickup_cone about +z
    cos_theta = 1.0 - u[0] * (1.0 - math.cos(config.pickup_cone))
    sin_theta = (1.0 - cos_theta**2).clamp_min(0.0).sqrt()
    phi = 2.0 * math.pi * u[1]
    return torch.stack([sin_theta * phi.cos(), sin_theta * phi.sin(), cos_theta], dim=-1)


def perturb_task(
    task: str,
    l: torch.Tensor,
    *,
    config: TaskConfig | None = None,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Random tasks at least ``config.perturb_angle[task]`` away from ``l`` (negatives' tasks).

    Pushing/toppling: a horizontal unit vector whose azimuth differs from that of ``l`` by at
    least the angle. Rotating: an angle in [-rotate_max, rotate_max] at least the angle away
    from ``l``. Picking-up: a unit vector uniform on the sphere outside the cone of that
    half-angle about ``l``. All rejection-free.

    Args:
        task: Task name.
        l: Tasks to move away from, shape [B, 3] or [B, 1] (rotating) as :func:`sample_task`.
        config: Ranges; default :class:`TaskConfig`.
        generator: Torch generator on the device of ``l``.

    Returns:
        Tasks, same shape as ``l``.
    """
    _check_task(task)
    config = config or TaskConfig()
    dim = task_dim(task)
    if l.dim() != 2 or l.shape[1] != dim:
        raise ValueError(f"l for {task!r} must have shape [B, {dim}], got {tuple(l.shape)}")
    gap = float(config.perturb_angle[task])
    B = l.shape[0]
    u = torch.rand(2, B, generator=generator, device=l.device, dtype=l.dtype)
    if task in ("pushing", "toppling"):
        if not 0.0 <= gap <= math.pi:
            raise ValueError(f"perturb_angle for {task!r} must lie in [0, pi], got {gap}")
        base = torch.atan2(l[:, 1], l[:, 0])
        return _horizontal(base + gap + (2.0 * math.pi - 2.0 * gap) * u[0])
    if task == "rotating":
        lo, hi = -config.rotate_max, config.rotate_max
        if not 0.0 <= gap < hi:
            raise ValueError(f"perturb_angle['rotating'] must lie in [0, rotate_max={hi}) [rad], got {gap}")
        theta = l[:, 0]
        left = (theta - gap).clamp(lo, hi) - lo  # length of [lo, theta - gap]
        right = hi - (theta + gap).clamp(lo, hi)  # length of [theta + gap, hi]
        s = u[0] * (left + right)  # left + right >= 2 (hi - gap) > 0
        return torch.where(s < left, lo + s, (theta + gap).clamp(lo, hi) + (s - left))[:, None]
    # picking-up: cos(angle to l) uniform in [-1, cos(gap)]
    axis = _unit(l)
    cos_a = -1.0 + u[0] * (1.0 + math.cos(gap))
    sin_a = (1.0 - cos_a**2).clamp_min(0.0).sqrt()
    e1, e2 = orthonormal_basis(axis)
    phi = 2.0 * math.pi * u[1]
    return cos_a[:, None] * axis + sin_a[:, None] * (phi.cos()[:, None] * e1 + phi.sin()[:, None] * e2)


def sample_interactions(
    points: torch.Tensor,
    normals: torch.Tensor,
    task: str,
    *,
    valid: torch.Tensor | None = None,
    min_distance: float = 0.0,
    orientation: OrientationConfig | None = None,
    task_config: TaskConfig | None = None,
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
        task_config: Task ranges; default :class:`TaskConfig`.
        generator: Torch generator on the points' device; one generator and seed give the same
            batch again.

    Returns:
        :class:`Interactions` in the frame of ``points``.
    """
    _check_task(task)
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
    l = sample_task(task, B, config=task_config, generator=generator, device=points.device).to(points.dtype)
    return Interactions(
        p1=points[rows, i1],
        R1=R[:B],
        p2=points[rows, i2],
        R2=R[B:],
        index1=i1,
        index2=i2,
        task=l,
        valid=ok,
    )

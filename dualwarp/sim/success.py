"""Success checks as Warp kernels over each world's object motion, in the world frame.

Motion of one object between its settled pose ``pose0`` and its final pose ``pose1``:

- displacement: ``p1 - p0`` [m];
- yaw: the twist of the relative rotation ``q1 q0^-1`` about world z [rad], in (-pi, pi];
- tilt: the angle between the object's up axis before and after [rad];
- tilt direction: the horizontal unit vector the up axis moved toward.

The four checks follow the paper's definitions with every threshold from :class:`TaskConfig`.
"""

from __future__ import annotations

import torch
import warp as wp

from dualwarp.sim.tasks import TASKS, TaskConfig

TASK_ID = {name: i for i, name in enumerate(TASKS)}


@wp.func
def twist_about_z(q_rel: wp.quat) -> float:
    """Rotation angle of ``q_rel`` about world z (swing-twist decomposition) [rad], in (-pi, pi]."""
    angle = 2.0 * wp.atan2(q_rel[2], q_rel[3])
    if angle > wp.pi:
        angle -= 2.0 * wp.pi
    if angle <= -wp.pi:
        angle += 2.0 * wp.pi
    return angle


@wp.func
def angle_between(a: wp.vec3, b: wp.vec3) -> float:
    """Angle between two non-zero vectors [rad]; pi when either is zero."""
    la = wp.length(a)
    lb = wp.length(b)
    if la < 1.0e-9 or lb < 1.0e-9:
        return wp.pi
    return wp.acos(wp.clamp(wp.dot(a, b) / (la * lb), -1.0, 1.0))


@wp.kernel
def measure_motion_kernel(
    pose0: wp.array[wp.transform],
    pose1: wp.array[wp.transform],
    displacement: wp.array[wp.vec3],
    yaw: wp.array[float],
    tilt: wp.array[float],
    tilt_direction: wp.array[wp.vec3],
):
    """Per world: displacement [m], yaw [rad], tilt [rad] and tilt direction between two poses."""
    w = wp.tid()
    x0 = pose0[w]
    x1 = pose1[w]
    q0 = wp.transform_get_rotation(x0)
    q1 = wp.transform_get_rotation(x1)
    displacement[w] = wp.transform_get_translation(x1) - wp.transform_get_translation(x0)
    yaw[w] = twist_about_z(q1 * wp.quat_inverse(q0))
    up0 = wp.quat_rotate(q0, wp.vec3(0.0, 0.0, 1.0))
    up1 = wp.quat_rotate(q1, wp.vec3(0.0, 0.0, 1.0))
    tilt[w] = wp.acos(wp.clamp(wp.dot(up0, up1), -1.0, 1.0))
    move = up1 - up0
    horizontal = wp.vec3(move[0], move[1], 0.0)
    n = wp.length(horizontal)
    if n > 1.0e-9:
        tilt_direction[w] = horizontal / n
    else:
        tilt_direction[w] = wp.vec3(0.0, 0.0, 0.0)


@wp.struct
class SuccessThresholds:
    """The thresholds of :class:`TaskConfig` as a Warp struct (angles [rad], distances [m])."""

    task: int
    min_distance: float
    direction_tolerance: float
    min_rotation: float
    rotation_tolerance: float
    max_yaw: float
    max_tilt: float
    steady_tilt: float


def thresholds_from_config(cfg: TaskConfig) -> SuccessThresholds:
    s = SuccessThresholds()
    s.task = TASK_ID[cfg.task]
    s.min_distance = cfg.min_distance
    s.direction_tolerance = cfg.direction_tolerance
    s.min_rotation = cfg.min_rotation
    s.rotation_tolerance = cfg.rotation_tolerance
    s.max_yaw = cfg.max_yaw
    s.max_tilt = cfg.max_tilt
    s.steady_tilt = cfg.steady_tilt
    return s


@wp.func
def task_succeeded(
    th: SuccessThresholds, l: wp.vec3, displacement: wp.vec3, yaw: float, tilt: float, tilt_dir: wp.vec3
) -> int:
    """1 when the motion accomplishes the task with parameter ``l`` (rotating: ``l[0]`` = angle)."""
    if th.task == 0:  # pushing: horizontal motion along l, neither turned nor toppled
        moved = wp.vec3(displacement[0], displacement[1], 0.0)
        want = wp.vec3(l[0], l[1], 0.0)
        if wp.length(moved) <= th.min_distance:
            return 0
        if angle_between(moved, want) >= th.direction_tolerance:
            return 0
        if wp.abs(yaw) >= th.max_yaw or tilt >= th.max_tilt:
            return 0
        return 1
    if th.task == 1:  # rotating: yaw of the requested sign, close to the requested angle
        theta = l[0]
        if wp.abs(yaw) <= th.min_rotation or yaw * theta <= 0.0:
            return 0
        if wp.abs(yaw - theta) >= th.rotation_tolerance or tilt >= th.max_tilt:
            return 0
        return 1
    if th.task == 2:  # toppling: tilt toward l, not turned
        want = wp.vec3(l[0], l[1], 0.0)
        if tilt <= th.min_rotation:
            return 0
        if angle_between(tilt_dir, want) >= th.direction_tolerance:
            return 0
        if wp.abs(yaw) >= th.max_yaw:
            return 0
        return 1
    # picking-up: rises along l and stays steady
    if displacement[2] <= th.min_distance:
        return 0
    if angle_between(displacement, l) >= th.direction_tolerance:
        return 0
    if tilt >= th.steady_tilt:
        return 0
    return 1


@wp.kernel
def task_success_kernel(
    th: SuccessThresholds,
    task_param: wp.array[wp.vec3],
    displacement: wp.array[wp.vec3],
    yaw: wp.array[float],
    tilt: wp.array[float],
    tilt_direction: wp.array[wp.vec3],
    success: wp.array[wp.int32],
):
    w = wp.tid()
    success[w] = task_succeeded(th, task_param[w], displacement[w], yaw[w], tilt[w], tilt_direction[w])


def check_success(cfg: TaskConfig, task_param, pose0, pose1, *, device=None) -> dict:
    """Evaluate ``cfg``'s success check for poses given as Warp arrays (a convenience for tests/tools).

    Args:
        cfg: task protocol and thresholds.
        task_param: wp.array of vec3, shape [W] (rotating: x holds the angle [rad]).
        pose0, pose1: wp.array of transform, shape [W]: settled and final object poses.

    Returns:
        dict of wp.arrays: ``success`` (int32), ``displacement``, ``yaw``, ``tilt``, ``tilt_direction``.
    """
    device = device or pose0.device
    n = pose0.shape[0]
    out = {
        "displacement": wp.empty(n, dtype=wp.vec3, device=device),
        "yaw": wp.empty(n, dtype=float, device=device),
        "tilt": wp.empty(n, dtype=float, device=device),
        "tilt_direction": wp.empty(n, dtype=wp.vec3, device=device),
        "success": wp.empty(n, dtype=wp.int32, device=device),
    }
    wp.launch(
        measure_motion_kernel,
        dim=n,
        inputs=[pose0, pose1],
        outputs=[out["displacement"], out["yaw"], out["tilt"], out["tilt_direction"]],
        device=device,
    )
    wp.launch(
        task_success_kernel,
        dim=n,
        inputs=[
            thresholds_from_config(cfg),
            task_param,
            out["displacement"],
            out["yaw"],
            out["tilt"],
            out["tilt_direction"],
        ],
        outputs=[out["success"]],
        device=device,
    )
    return out


def judge_motion(cfg: TaskConfig, task_param: torch.Tensor, displacement: torch.Tensor, yaw: torch.Tensor,
                 tilt: torch.Tensor, tilt_direction: torch.Tensor) -> torch.Tensor:
    """``cfg``'s success check on measured motions given as torch tensors (any device).

    Args:
        task_param: [N, 3] (rotating: x holds the angle [rad]).
        displacement: [N, 3] [m]. yaw, tilt: [N] [rad]. tilt_direction: [N, 3].

    Returns:
        bool [N], the same verdict as the engine's own check (one implementation: ``task_succeeded``).
    """
    n = displacement.shape[0]
    for name, t, shape in (("task_param", task_param, (n, 3)), ("displacement", displacement, (n, 3)),
                           ("yaw", yaw, (n,)), ("tilt", tilt, (n,)),
                           ("tilt_direction", tilt_direction, (n, 3))):
        if tuple(t.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
    dev = displacement.device
    success = torch.zeros(n, dtype=torch.int32, device=dev)
    if n == 0:
        return success.bool()

    def vec(t: torch.Tensor) -> wp.array:
        return wp.from_torch(t.detach().to(dev, torch.float32).contiguous(), dtype=wp.vec3)

    def flt(t: torch.Tensor) -> wp.array:
        return wp.from_torch(t.detach().to(dev, torch.float32).contiguous())

    from dualwarp.sensing._interop import launch_scope

    with launch_scope(dev):
        wp.launch(
            task_success_kernel,
            dim=n,
            inputs=[thresholds_from_config(cfg), vec(task_param), vec(displacement), flt(yaw), flt(tilt),
                    vec(tilt_direction)],
            outputs=[wp.from_torch(success)],
        )
    return success.bool()


def hindsight_task_param(task: str, displacement: torch.Tensor, yaw: torch.Tensor,
                         tilt_direction: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
    """The task parameter that names the motion a trial produced (world frame).

    The released DualAfford collection labels each trial with what the pair did: pushing with
    the horizontal direction of the displacement, rotating with the achieved yaw, toppling with
    the tilt direction, picking-up with the direction of the displacement. Where the motion has
    no direction (it did not move), ``fallback`` (the parameter drawn before the trial) is kept.

    Args:
        task: task name.
        displacement: object displacement [m], [B, 3]. yaw: [B] [rad]. tilt_direction: [B, 3].
        fallback: [B, 3], or [B, 1] for rotating (angle [rad]).

    Returns:
        [B, 3] unit vectors, or [B, 1] angles [rad] for rotating.
    """
    if task == "rotating":
        return yaw.reshape(-1, 1).to(fallback.dtype)
    if task == "pushing":
        motion = torch.cat([displacement[:, :2], torch.zeros_like(displacement[:, 2:])], dim=1)
    elif task == "toppling":
        motion = tilt_direction
    elif task == "picking-up":
        motion = displacement
    else:
        raise ValueError(f"unknown task {task!r}; expected one of {TASKS}")
    norm = motion.norm(dim=1, keepdim=True)
    return torch.where(norm > 1e-9, motion / norm.clamp_min(1e-12), fallback)

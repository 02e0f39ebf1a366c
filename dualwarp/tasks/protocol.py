"""The trial protocol and success thresholds of a task, with documented defaults.

One :class:`TaskConfig` describes one task's open-loop trial: how far back the grippers spawn,
how deep they push, how fast they move, how long each phase lasts, and the success thresholds of
the paper (DualAfford, ICLR 2023, and its released code). Distances are measured at the gripper's
tool centre point (TCP, the fingertip centre) along the approach axis, from the contact point.
Each task module sets the fields where its protocol differs (:attr:`dualwarp.tasks.Task.protocol_overrides`);
``get_task(name).protocol()`` is a task's default.

The paper's released protocol ran SAPIEN at 500 Hz with 3500-4000 steps per approach; dualwarp
moves faster (``approach_speed``) and settles shorter, keeping every count here so that a user can
check that success rates do not depend on them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import warp as wp


@dataclass(frozen=True)
class TaskConfig:
    """The trial protocol and success thresholds of one task (SI units, angles in radians)."""

    task: str
    object_settle_steps: int = 250
    """Steps the object settles on the ground before the grippers spawn (0.5 s at 2 ms)."""
    settled_speed: float = 0.05
    """An object faster than this [m/s] (or 10x this in rad/s) after settling is invalid."""
    spawn_distance: float = 0.35
    """TCP spawn distance back from the contact point along the approach axis [m]
    (the released code spawns the hand 0.45 m back; the Franka TCP is 0.1034 m ahead of it)."""
    push_depth: float = 0.15
    """How far past the contact point the TCP is driven [m] (pushing, rotating, toppling)."""
    grasp_depth: float = 0.03
    """How far past the contact point the TCP goes before closing [m] (picking-up)."""
    approach_speed: float = 0.4
    """TCP speed while approaching and lifting [m/s]."""
    hold_steps: int = 150
    """Steps holding the final targets before the outcome is measured."""
    close_steps: int = 150
    """Steps closing the fingers (picking-up)."""
    lift_distance: float = 0.30
    """How far the TCP moves back along the approach after the grasp (picking-up) [m]."""
    spawn_contact_tolerance: float = 0.002
    """A spawn pose closer than this [m] to the object, the ground or the other gripper is invalid."""
    workspace_radius: float = 3.0
    """An object farther than this [m] from its start, or below z = -0.2 m, left the workspace."""
    grasp_min_gap: float = 0.004
    """A grasp holds when the fingers stay more than this apart [m] after closing (the released code
    used 0.01 m; dualwarp's walls and rims are 6-10 mm thick, so 4 mm tells a wall from nothing)."""
    grasp_max_normal_angle: float = math.radians(45.0)
    """A grasp also needs each finger to touch the object with a contact normal within this angle of
    the finger axis: a finger jammed on a lid or a wall's top keeps the fingers apart but squeezes
    nothing (45 deg is the friction cone of the pads' friction coefficient 1)."""
    grasp_contact_tolerance: float = 0.001
    """A finger contact counts as touching when its gap is below this [m]."""
    # Success thresholds (paper, Sec. 4.1 and released code).
    min_distance: float = 0.05
    """Pushing / picking-up: the object moves (rises) more than this [m]."""
    direction_tolerance: float = math.radians(30.0)
    """Pushing / toppling: motion (tilt) direction within this angle of l; picking-up uses 45 deg."""
    min_rotation: float = math.radians(10.0)
    """Rotating: yaw beyond this, with the sign of l; toppling: tilt beyond this."""
    rotation_tolerance: float = math.radians(30.0)
    """Rotating: achieved yaw within this of the requested angle."""
    max_yaw: float = math.radians(5.0)
    """Pushing / toppling: the object must not turn more than this about world z (a single push at
    one end of a bench translates it by the threshold while turning it about 9 degrees)."""
    max_tilt: float = math.radians(10.0)
    """Pushing / rotating: the object must not tilt more than this (toppled); rotating defaults to
    20 deg, since a fulcrum pressed on one end of a bench rocks it by about 12 deg while it turns."""
    steady_tilt: float = math.radians(10.0)
    """Picking-up: the lifted object stays within this tilt (released code: 3 deg for collection,
    10 deg for evaluation; use ``replace(cfg, steady_tilt=math.radians(3))`` when collecting)."""

    def __post_init__(self):
        from dualwarp.tasks import get_task

        get_task(self.task)  # a registered task, or a ValueError naming the registered ones
        # A captured phase must leave the double-buffered state where it found it (even steps).
        for name in ("object_settle_steps", "hold_steps", "close_steps"):
            value = getattr(self, name)
            if value < 2 or value % 2:
                raise ValueError(f"TaskConfig.{name} must be an even count >= 2, got {value}")

    @property
    def picking(self) -> bool:
        """The protocol grasps and lifts (the task's :attr:`~dualwarp.tasks.Task.grasps`)."""
        from dualwarp.tasks import get_task

        return get_task(self.task).grasps

    def phase_steps(self, dt: float) -> dict[str, int]:
        """Step count of each phase after the object settled, in order, for step size ``dt`` [s]."""
        if self.picking:
            approach = self.spawn_distance + self.grasp_depth
            return {
                "approach": _steps(approach / self.approach_speed, dt),
                "close": self.close_steps,
                "lift": _steps(self.lift_distance / self.approach_speed, dt),
                "hold": self.hold_steps,
            }
        approach = self.spawn_distance + self.push_depth
        return {"approach": _steps(approach / self.approach_speed, dt), "hold": self.hold_steps}

    def total_steps(self, dt: float) -> int:
        """All steps of one trial, object settling included."""
        return self.object_settle_steps + sum(self.phase_steps(dt).values())


def _steps(seconds: float, dt: float) -> int:
    # Even counts keep the double-buffered state in place across a captured graph.
    n = max(2, int(math.ceil(seconds / dt)))
    return n + (n % 2)


@wp.struct
class SuccessThresholds:
    """The thresholds of :class:`TaskConfig` as a Warp struct (angles [rad], distances [m])."""

    min_distance: float
    direction_tolerance: float
    min_rotation: float
    rotation_tolerance: float
    max_yaw: float
    max_tilt: float
    steady_tilt: float


def thresholds_from_config(cfg: TaskConfig) -> SuccessThresholds:
    """``cfg``'s thresholds for the success kernels."""
    s = SuccessThresholds()
    s.min_distance = cfg.min_distance
    s.direction_tolerance = cfg.direction_tolerance
    s.min_rotation = cfg.min_rotation
    s.rotation_tolerance = cfg.rotation_tolerance
    s.max_yaw = cfg.max_yaw
    s.max_tilt = cfg.max_tilt
    s.steady_tilt = cfg.steady_tilt
    return s


__all__ = ["SuccessThresholds", "TaskConfig", "thresholds_from_config"]

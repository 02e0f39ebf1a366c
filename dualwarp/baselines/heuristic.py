"""The paper's Heuristic baseline, from ground-truth object pose and extents.

Each task's rule lives in its module (:meth:`dualwarp.tasks.Task.heuristic`; DualAfford, Sec. 5.2):

- pushing: two points halfway up, at the left and right fifths of the object's width across
  the push, both grippers pushing along l.
- rotating: a fulcrum on the top face, within the top one-tenth's side strip on the side of the
  rotation, pointing down; the other gripper halfway up on the front face pushing horizontally,
  closer to the fulcrum for larger |theta|.
- toppling: points one-fifth up, at the left and right fifths, both grippers along l.
- picking-up: the left and right top edges, both grippers approaching down, the fingers across
  the edge so that they close around the wall.

"Left/right" and "front" are taken in the object's frame: for rotating and picking-up the front
face is the object's -x face (the camera's side in the released protocol, azimuth in the front
half) and left/right are along its y axis; for pushing and toppling they are across l.

Points are placed on the object's axis-aligned bounding box (object frame) at the face that
looks against l, so they touch the real surface only where it fills its box; that is the
heuristic's known weakness, and the reason it is a baseline.
"""

from __future__ import annotations

import torch

from dualwarp.actions import ActionPair
from dualwarp.tasks import get_task


def heuristic_actions(task: str, pose: torch.Tensor, extents: torch.Tensor,
                      task_world: torch.Tensor, *, physics: str | None = None) -> ActionPair:
    """The paper's heuristic for ``task``: an :class:`~dualwarp.actions.ActionPair` in the world
    frame (bounding-box points, no scan indices).

    Args:
        task: one of ``"pushing"``, ``"rotating"``, ``"toppling"``, ``"picking-up"``.
        pose: settled object poses, shape [B, 7].
        extents: full bounding-box sizes [m], shape [B, 3].
        task_world: task parameter in the world frame, [B, 3] (unit vector) or [B, 1] (angle [rad]).
        physics: the physics profile of the engine that runs the pair (``TaskConfig.physics``;
            None: the task's default): its gripper's size sets the finger axes (a 2x hand needs a
            higher contact for a vertical finger axis than the 1x hand).
    """
    spec = get_task(task)
    if pose.dim() != 2 or pose.shape[1] != 7 or tuple(extents.shape) != (pose.shape[0], 3):
        raise ValueError(f"heuristic_actions: pose must be [B, 7] and extents [B, 3], got "
                         f"{tuple(pose.shape)} and {tuple(extents.shape)}")
    profile = spec.physics_profile() if physics is None else spec.physics_profile(physics)
    return ActionPair(*spec.heuristic(pose, extents, task_world, profile=profile))

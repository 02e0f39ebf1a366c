"""Scene states: what a round needs to rebuild a scene (object, start yaw, camera, task), and
reading them back from the positives of a stored dataset.

A :class:`SceneStates` is the scene half of C trials before anything is simulated: which asset,
the yaw it starts with before settling, the camera's azimuth and elevation about the settled
object, and the task parameter (world frame). :func:`observe_states` rebuilds those scenes in a
:class:`dualwarp.trials.SceneBatch` (settle, place the cameras, scan) and sets the task.

:func:`stored_positives` reads the states of a dataset's positive trials (the released
evaluation draws its configurations from held-out ones, :mod:`dualwarp.evaluation.protocol`; the
released collaborative adaptation its states from the training data's, :mod:`dualwarp.adaptation`):
the scene's ``asset`` name gives the index in the entries the round uses, the stored ``camera`` row
(azimuth, elevation [rad], distance [m]) the camera, ``task_world`` (the hindsight label of the
trial) the task. The start yaw is not stored: a collection whose ``object_yaw_range`` is 0 (the released
protocol, the default) started every object at yaw 0, which is then exact; otherwise it is the
heading of the stored settled pose (the object's x axis about world z), which re-settles to the
stored pose up to the settling's own small drift. A state read back and observed again
reproduces the stored settled pose and scan (``tests/evaluation``: on the CPU, within 2 mm).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import torch

__all__ = ["SceneStates", "observe_states", "stored_positives"]


@dataclass
class SceneStates:
    """The scene half of C trials (CPU tensors, leading size C)."""

    object_index: torch.Tensor
    """Asset index into the round's entries, int64 [C]."""
    yaw: torch.Tensor
    """Object yaw before settling [rad], float32 [C]."""
    azimuth: torch.Tensor
    """Camera azimuth about the object [rad] (world frame), float32 [C]."""
    elevation: torch.Tensor
    """Camera elevation [rad], float32 [C]."""
    task_world: torch.Tensor
    """Task parameter in the world frame, float32 [C, 3] (unit vector) or [C, 1] (angle [rad])."""

    @property
    def count(self) -> int:
        """Number of states C."""
        return int(self.object_index.shape[0])

    def take(self, index: torch.Tensor) -> SceneStates:
        """The states at rows ``index`` (int64 [K], repeats allowed)."""
        index = torch.as_tensor(index, dtype=torch.int64)
        return SceneStates(**{f.name: getattr(self, f.name)[index] for f in fields(self)})


def observe_states(scenes: Any, states: SceneStates, task: str) -> Any:
    """Settle, place the cameras, scan: the :class:`dualwarp.trials.Observation` of ``states`` in
    ``scenes`` (a :class:`dualwarp.trials.SceneBatch` of B = ``states.count`` trials), its task set
    from ``states.task_world``."""
    dev = scenes.device
    obj = states.object_index.to(dev)
    yaw = states.yaw.to(dev)
    pose = scenes.settle(obj, yaw)
    cams = scenes.cameras_at(obj, pose, states.azimuth, states.elevation)
    obs = scenes.observe(obj, pose, cams, yaw=yaw)
    return obs.with_task(task, task_world=states.task_world.to(dev))


def _heading(pose: torch.Tensor) -> torch.Tensor:
    """Yaw [rad] [S] of the x axis of quaternions ``pose[:, 3:7]`` (x, y, z, w) about world z."""
    x, y, z, w = pose[:, 3], pose[:, 4], pose[:, 5], pose[:, 6]
    return torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def stored_positives(dataset: str | os.PathLike, entries: Sequence, *, task: str,
                     verify: str = "checksum") -> SceneStates:
    """The scene states of every positive trial of a stored dataset, in the dataset's order.

    Args:
        dataset: an interaction dataset directory (a single store or a rank-sharded one).
        entries: the catalog entries the states index into (a ``name`` each); every positive's asset
            must be among them (the split the dataset was collected on).
        task: the dataset's task.
        verify: the shards' check when opening (as for :class:`dualwarp.data.store.InteractionStore`).

    Returns:
        :class:`SceneStates` of the P positives (P may be 0).

    Raises:
        DatasetError: the dataset is missing, of another task, or unreadable.
        ValueError: a positive's asset is not in ``entries``.
    """
    from dualwarp.data.parts import open_dataset

    store = open_dataset(dataset, task=task, verify=verify)
    if store.positive_count == 0:
        from dualwarp.tasks import get_task

        empty = torch.zeros(0)
        return SceneStates(torch.zeros(0, dtype=torch.int64), empty, empty, empty,
                           torch.zeros(0, get_task(task).param_dim))
    data = store.read_all(scenes=False)
    rows = torch.nonzero(data.trials["positive"], as_tuple=False).flatten()
    scene = data.trials["scene"][rows]
    lookup = {e.name: i for i, e in enumerate(entries)}
    missing = sorted({data.assets[s] for s in scene.tolist()} - set(lookup))
    if missing:
        raise ValueError(f"{dataset}: positives of assets {missing[:5]} that are not among the "
                         f"{len(lookup)} entries given (collected on another split or catalog?)")
    object_index = torch.tensor([lookup[data.assets[s]] for s in scene.tolist()], dtype=torch.int64)
    camera = data.scenes["camera"][scene].float()
    if float(store.config.get("object_yaw_range", -1.0)) == 0.0:
        yaw = torch.zeros(rows.numel())
    else:
        yaw = _heading(data.scenes["object_pose"][scene].float())
    return SceneStates(object_index, yaw, camera[:, 0].contiguous(), camera[:, 1].contiguous(),
                       data.trials["task_world"][rows].float())

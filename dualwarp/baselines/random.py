"""The Random baseline: two distinct visible scan points, orientations above their tangent planes.

The same distribution as the random data collection (:func:`dualwarp.trials.sampling.sample_interactions`),
drawn in the camera-base frame and brought to the world frame; the task parameter is ignored.
"""

from __future__ import annotations

import torch

from dualwarp.actions import ActionPair
from dualwarp.trials import Observation
from dualwarp.trials.sampling import OrientationConfig, sample_interactions


def random_actions(
    obs: Observation,
    *,
    min_distance: float = 0.0,
    orientation: OrientationConfig | None = None,
    generator: torch.Generator | None = None,
) -> ActionPair:
    """One random action pair a state.

    Args:
        obs: the states (scans in the camera-base frame).
        min_distance: smallest distance between the two contact points [m].
        orientation: orientation distribution (default: the released code's).
        generator: torch generator on the scans' device.

    Returns:
        An :class:`~dualwarp.actions.ActionPair` in the world frame: scan points, with their indices.
    """
    inter = sample_interactions(obs.points, obs.normals, obs.task, valid=obs.valid, min_distance=min_distance,
                                orientation=orientation, generator=generator)
    return inter.pair.on_scan(obs.base_rotation, obs.points_world)

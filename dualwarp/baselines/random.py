"""The Random baseline: two distinct visible scan points, orientations above their tangent planes.

The same distribution as the random data collection (:func:`dualwarp.trials.sampling.sample_interactions`),
drawn in the camera-base frame and brought to the world frame; the task parameter is ignored.
"""

from __future__ import annotations

import torch

from dualwarp.baselines.common import PairActions
from dualwarp.trials import Observation
from dualwarp.trials.sampling import OrientationConfig, sample_interactions


def random_actions(
    obs: Observation,
    *,
    min_distance: float = 0.0,
    orientation: OrientationConfig | None = None,
    generator: torch.Generator | None = None,
) -> PairActions:
    """One random action pair a state.

    Args:
        obs: the states (scans in the camera-base frame).
        min_distance: smallest distance between the two contact points [m].
        orientation: orientation distribution (default: the released code's).
        generator: torch generator on the scans' device.

    Returns:
        :class:`PairActions` in the world frame, with the scan indices of the contact points.
    """
    inter = sample_interactions(obs.points, obs.normals, obs.task, valid=obs.valid, min_distance=min_distance,
                                orientation=orientation, generator=generator)
    p1, R1 = obs.to_world(inter.p1, inter.R1)
    p2, R2 = obs.to_world(inter.p2, inter.R2)
    return PairActions(p1, R1, p2, R2, inter.index1, inter.index2)

"""dualwarp.sensing: the paper's camera, ray-cast partial scans, and Warp point-cloud operators.

* :mod:`dualwarp.sensing.camera` -- camera sampling, poses and the camera-base frame.
* :mod:`dualwarp.sensing.scan` -- :class:`Scanner` (Warp ray casting), :func:`sample_cloud`.
* :mod:`dualwarp.sensing.pointops` -- farthest-point sampling, ball query, three-NN (Warp and
  torch reference) and the gathers PointNet++ needs.
"""

from dualwarp.sensing.camera import CameraConfig, Cameras, cameras_from_angles, sample_cameras
from dualwarp.sensing.pointops import (
    ball_query,
    ball_query_reference,
    farthest_point_sample,
    farthest_point_sample_reference,
    gather_operation,
    group_points,
    index_points,
    three_interpolate,
    three_interpolation_weights,
    three_nn,
    three_nn_reference,
)
from dualwarp.sensing.scan import Cloud, Scan, Scanner, compact_visible, sample_cloud

__all__ = [
    "CameraConfig",
    "Cameras",
    "Cloud",
    "Scan",
    "Scanner",
    "ball_query",
    "ball_query_reference",
    "cameras_from_angles",
    "compact_visible",
    "farthest_point_sample",
    "farthest_point_sample_reference",
    "gather_operation",
    "group_points",
    "index_points",
    "sample_cameras",
    "sample_cloud",
    "three_interpolate",
    "three_interpolation_weights",
    "three_nn",
    "three_nn_reference",
]

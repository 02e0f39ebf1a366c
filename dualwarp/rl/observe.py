"""One round of scanned objects on a :class:`dualwarp.data.collect.EngineRoundSource`'s engine.

The RL sampler needs the scene part of a collection round (objects settled, random cameras, partial
scans, farthest-point sampled clouds) without the random interaction; this module runs that part on
the source's engine and scanner, with the same camera placement as the source's ``run_round``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Observation", "observe_round"]



@dataclass
class Observation:
    """The scenes of one round (tensors on the engine's device, leading size B)."""

    object_index: torch.Tensor
    """Asset index of each trial's object (into ``source.entries``), int64 [B]."""
    yaw: torch.Tensor
    """Yaw each object started with before settling [rad], shape [B]."""
    pose: torch.Tensor
    """Settled object poses (x, y, z, qx, qy, qz, qw) [m], shape [B, 7]."""
    cameras: object
    """The :class:`dualwarp.sensing.camera.Cameras` of the round."""
    cloud: object
    """The :class:`dualwarp.sensing.scan.Cloud` of the round (camera-base and world frames)."""
    seen: torch.Tensor
    """Usable points: the trial's scan saw at least two points, bool [B, N]."""


def observe_round(source, generator: torch.Generator) -> Observation:
    """Draw B objects, settle them, scan them (the scene half of ``EngineRoundSource.run_round``).

    Args:
        source: a :class:`dualwarp.data.collect.EngineRoundSource` (its engine, scanner, entries,
            camera and config are used; nothing of it is changed but the engine's state).
        generator: torch generator on the engine's device.

    Returns:
        An :class:`Observation`.
    """
    from dualwarp.sensing.camera import object_centres, sample_cameras
    from dualwarp.sensing.scan import sample_cloud

    B, dev = source.cfg.pairs_per_round, source.device
    obj = torch.randint(len(source.entries), (B,), generator=generator, device=dev)
    yaw = (torch.rand(B, generator=generator, device=dev) * 2.0 - 1.0) * source.cfg.object_yaw_range
    pose = source.engine.reset(obj, yaw=yaw)
    height = torch.tensor([float(e.extents[2]) for e in source.entries], device=dev)
    cams = sample_cameras(
        B,
        target=object_centres(pose, height[obj]),
        config=source.camera,
        generator=generator,
        device=dev,
    )
    scan = source.scanner.scan(obj, pose, cams)
    cloud = sample_cloud(scan, source.cfg.points)
    seen = cloud.distinct()
    return Observation(object_index=obj, yaw=yaw, pose=pose, cameras=cams, cloud=cloud, seen=seen)

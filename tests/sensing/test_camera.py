"""Camera placement, intrinsics and the camera-base frame."""

from __future__ import annotations

import math

import pytest
import torch

from dualwarp.sensing.camera import CameraConfig, cameras_from_angles, sample_cameras


def _is_rotation(R: torch.Tensor, atol=1e-5) -> bool:
    eye = torch.eye(3).expand_as(R)
    return torch.allclose(R.transpose(-1, -2) @ R, eye, atol=atol) and torch.allclose(
        torch.linalg.det(R), torch.ones(R.shape[0]), atol=atol
    )


def test_sampled_cameras_follow_the_released_placement():
    g = torch.Generator().manual_seed(0)
    target = torch.tensor([0.3, -0.2, 0.4])
    cams = sample_cameras(2000, target=target, generator=g)
    cfg = CameraConfig()
    assert cams.count == 2000 and (cams.width, cams.height) == (448, 448)
    assert math.isclose(cams.fov, math.radians(35.0))
    assert (cams.azimuth >= 0.5 * math.pi).all() and (cams.azimuth <= 1.5 * math.pi).all()
    assert (cams.elevation >= math.pi / 6).all() and (cams.elevation <= math.pi / 3).all()
    # both halves of the ranges are used (uniform draws)
    assert 0.45 < float((cams.azimuth < math.pi).float().mean()) < 0.55
    offset = cams.position - target
    assert torch.allclose(offset.norm(dim=-1), torch.full((2000,), cfg.distance), atol=1e-5)
    assert (offset[:, 0] <= 1e-6).all()  # front half: the camera sits on the -x side
    assert torch.allclose(torch.asin(offset[:, 2] / cfg.distance), cams.elevation, atol=1e-4)
    R = cams.rotation
    assert _is_rotation(R)
    assert torch.allclose(R[:, :, 0], -offset / cfg.distance, atol=1e-5)  # forward looks at the target
    assert (R[:, 2, 2] > 0).all()
    assert torch.allclose(R[:, 2, 1], torch.zeros(2000), atol=1e-6)  # left axis horizontal


def test_sampling_is_seeded():
    a = sample_cameras(16, generator=torch.Generator().manual_seed(7))
    b = sample_cameras(16, generator=torch.Generator().manual_seed(7))
    c = sample_cameras(16, generator=torch.Generator().manual_seed(8))
    assert torch.equal(a.position, b.position) and not torch.equal(a.position, c.position)


def test_camera_base_frame_is_yaw_only_and_faces_forward():
    cams = cameras_from_angles(torch.tensor([0.6 * math.pi, math.pi, 1.4 * math.pi]), math.pi / 4)
    base = cams.base_rotation()
    assert _is_rotation(base)
    assert torch.allclose(base[:, :, 2], torch.tensor([0.0, 0.0, 1.0]).expand(3, 3))
    assert torch.allclose(base[:, 2, :2], torch.zeros(3, 2), atol=1e-7)
    forward = cams.rotation[:, :, 0]
    horizontal = forward[:, :2] / forward[:, :2].norm(dim=-1, keepdim=True)
    assert torch.allclose(base[:, :2, 0], horizontal, atol=1e-6)
    # camera at azimuth pi looks along +x: the base frame is the world frame
    assert torch.allclose(base[1], torch.eye(3), atol=1e-6)
    pts = torch.randn(3, 5, 3)
    origin = torch.randn(3, 3)
    local = cams.world_to_base(pts, origin)
    assert torch.allclose(cams.base_to_world(local, origin), pts, atol=1e-5)
    assert torch.allclose(local.norm(dim=-1), (pts - origin[:, None]).norm(dim=-1), atol=1e-5)
    assert torch.allclose(local[..., 2], pts[..., 2] - origin[:, None, 2], atol=1e-6)


def test_object_yaw_turns_the_azimuth():
    cams = cameras_from_angles(math.pi, math.pi / 4, count=2, object_yaw=torch.tensor([0.0, 0.5 * math.pi]))
    assert torch.allclose(cams.azimuth, torch.tensor([math.pi, 1.5 * math.pi]))
    assert cams.position[1, 1] < -1.0  # the object's -x side is world -y after a +90 deg yaw


def test_pixel_rays_span_the_vertical_field_of_view():
    cfg = CameraConfig(width=8, height=6, fov=math.radians(40.0))
    cams = cameras_from_angles(math.pi, 0.3, config=cfg)
    rays = cams.ray_directions().reshape(6, 8, 3)
    assert torch.allclose(rays.norm(dim=-1), torch.ones(6, 8))
    # the top edge of the image is fov/2 above the axis: pixel centres half a pixel inside it
    f = cams.focal_length
    assert math.isclose(f, 3.0 / math.tan(math.radians(20.0)), rel_tol=1e-6)
    top = rays[0, :, 2] / rays[0, :, 0]
    assert torch.allclose(top, torch.full((8,), 2.5 / f), atol=1e-6)
    # rows go down (-z), columns go right (-y, since y is left)
    assert (rays[0, 0, 2] > rays[-1, 0, 2]) and (rays[0, 0, 1] > rays[0, -1, 1])
    assert torch.allclose(rays[:, :4, 1], -rays[:, 4:, 1].flip(1), atol=1e-6)


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="fov"):
        CameraConfig(fov=4.0)
    with pytest.raises(ValueError, match="elevation_range"):
        CameraConfig(elevation_range=(0.2, 2.0))
    with pytest.raises(ValueError, match="target must have shape"):
        cameras_from_angles(torch.zeros(3), 0.5, target=torch.zeros(2, 3))

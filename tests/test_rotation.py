import math

import pytest
import torch

from dualwarp.rotation import (
    geodesic_distance,
    geodesic_distance_6d,
    normalize_6d,
    random_rotations,
    rotation_from_6d,
    rotation_to_6d,
)


def _rot_about(axis: torch.Tensor, angle: float) -> torch.Tensor:
    k = axis / axis.norm()
    K = torch.tensor([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return torch.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def test_6d_to_rotation_is_orthonormal_with_det_one():
    # seeded: an unseeded draw depended on what earlier tests of the worker drew, and a rare
    # near-parallel pair of columns loses float32 precision in the Gram-Schmidt step
    g = torch.Generator().manual_seed(0)
    d6 = torch.randn(500, 6, generator=g) * (torch.rand(500, 1, generator=g) * 10 + 0.1)
    R = rotation_from_6d(d6)
    assert R.shape == (500, 3, 3)
    eye = torch.eye(3).expand(500, 3, 3)
    assert torch.allclose(R.transpose(1, 2) @ R, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(500), atol=1e-5)
    # column 0 is the normalised approach, column 1 lies in the plane of the two inputs
    assert torch.allclose(R[:, :, 0], d6[:, :3] / d6[:, :3].norm(dim=-1, keepdim=True), atol=1e-5)
    assert torch.allclose((R[:, :, 2] * d6[:, 3:]).sum(-1), torch.zeros(500), atol=1e-4)


def test_rotation_6d_round_trip():
    R = random_rotations(100, generator=torch.Generator().manual_seed(3))
    assert torch.allclose(rotation_from_6d(rotation_to_6d(R)), R, atol=1e-5)
    d6 = rotation_to_6d(R)
    assert torch.allclose(normalize_6d(d6), d6, atol=1e-5)


def test_geodesic_zero_for_equal_and_pi_for_opposite():
    R = random_rotations(64, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(geodesic_distance(R, R), torch.zeros(64), atol=1e-3)
    axes = torch.randn(64, 3)
    flip = torch.stack([_rot_about(a, math.pi) for a in axes])
    d = geodesic_distance(R, R @ flip)
    assert torch.allclose(d, torch.full((64,), math.pi), atol=1e-4)
    # and a known angle in between
    half = torch.stack([_rot_about(a, 1.0) for a in axes])
    assert torch.allclose(geodesic_distance(R, R @ half), torch.ones(64), atol=1e-4)
    # 6D version agrees
    assert torch.allclose(geodesic_distance_6d(rotation_to_6d(R), rotation_to_6d(R @ half)), torch.ones(64),
                          atol=1e-4)


def test_geodesic_gradients_finite_at_both_ends():
    R = random_rotations(8, generator=torch.Generator().manual_seed(2))
    flip = _rot_about(torch.tensor([0.0, 0.0, 1.0]), math.pi)
    for other in (R, R @ flip):
        d6 = rotation_to_6d(other).clone().requires_grad_(True)
        geodesic_distance(R, rotation_from_6d(d6)).sum().backward()
        assert torch.isfinite(d6.grad).all()


def test_shape_errors():
    with pytest.raises(ValueError, match=r"\[\.\.\., 6\]"):
        rotation_from_6d(torch.zeros(3, 5))
    with pytest.raises(ValueError, match=r"\[\.\.\., 3, 3\]"):
        geodesic_distance(torch.zeros(3, 3, 2), torch.zeros(3, 3, 3))

"""The RL action mappings: bounds of the residual, the zero action as the prior's grasp, the 6D option."""

from __future__ import annotations

import math

import pytest
import torch

from dualwarp.rl.actions import (
    DOWN,
    DOWNWARD_GRASPS,
    RESIDUAL_DIM,
    ROT6D_DIM,
    ActionMapping,
    axis_angle_matrix,
    bounded_vector,
)
from dualwarp.rl.env import yaw_frame
from dualwarp.rotation import geodesic_distance


def _frames(B: int, g: torch.Generator, dtype=torch.float32) -> torch.Tensor:
    yaw = torch.rand(B, generator=g, dtype=dtype) * 2 * math.pi
    return yaw_frame(torch.stack([yaw.cos(), yaw.sin(), torch.zeros_like(yaw)], -1))


def test_any_residual_action_stays_within_the_stated_bounds():
    mapping = ActionMapping(max_angle=math.radians(30.0), max_offset=0.02)
    g = torch.Generator().manual_seed(0)
    # Actions of every scale, from 1e-4 to 1e4, and a few extreme rows.
    scale = 10.0 ** torch.linspace(-4, 4, 400)[:, None]
    a = torch.randn(400, RESIDUAL_DIM, generator=g, dtype=torch.float64) * scale
    a = torch.cat([a, torch.full((1, RESIDUAL_DIM), 1e30, dtype=torch.float64),
                   torch.full((1, RESIDUAL_DIM), -1e30, dtype=torch.float64)])
    B = a.shape[0]
    f1, f2 = _frames(B, g, torch.float64), _frames(B, g, torch.float64)
    R1, R2, o1, o2 = mapping.apply(a, f1, f2)
    down = torch.tensor(DOWN, dtype=torch.float64)
    for R, f, o, w in ((R1, f1, o1, a[:, :3]), (R2, f2, o2, a[:, 5:8])):
        eye = torch.eye(3, dtype=torch.float64).expand(B, 3, 3)
        torch.testing.assert_close(R.transpose(1, 2) @ R, eye, atol=1e-9, rtol=0)
        assert torch.all(torch.linalg.det(R) > 0)
        angle = geodesic_distance(R, f @ down)
        assert float(angle.max()) <= mapping.max_angle + 1e-9
        # The angle is the stated max_angle * tanh(|w|) (checked where it is not at the bound).
        small = w.norm(dim=1) < 2.0
        torch.testing.assert_close(angle[small], mapping.max_angle * torch.tanh(w[small].norm(dim=1)),
                                   atol=1e-6, rtol=0)
        assert float(o.norm(dim=1).max()) <= mapping.max_offset + 1e-12
        assert float(o[:, 2].abs().max()) == 0.0  # horizontal
    assert torch.isfinite(R1).all() and torch.isfinite(o1).all()
    # The offset is read in the contact frame: (1, 0) is across the rim (the frame's x axis).
    across = torch.zeros(1, RESIDUAL_DIM, dtype=torch.float64)
    across[0, 3] = 100.0
    _, _, o, _ = mapping.apply(across, f1[:1], f2[:1])
    torch.testing.assert_close(o[0], mapping.max_offset * f1[0, :, 0])


def test_the_zero_action_is_the_priors_grasp():
    g = torch.Generator().manual_seed(1)
    f1, f2 = _frames(5, g), _frames(5, g)
    down = torch.tensor(DOWN)
    R1, R2, o1, o2 = ActionMapping().apply(torch.zeros(5, RESIDUAL_DIM), f1, f2)
    torch.testing.assert_close(R1, f1 @ down, atol=0, rtol=0)
    torch.testing.assert_close(R2, f2 @ down, atol=0, rtol=0)
    assert not o1.any() and not o2.any()
    assert ActionMapping().initial_action == (0.0,) * RESIDUAL_DIM
    # The 6D option: its prior grasp is DOWNWARD_GRASPS, and it moves no contact.
    old = ActionMapping(kind="rot6d")
    assert old.dim == ROT6D_DIM and old.initial_action == DOWNWARD_GRASPS
    R1, R2, o1, _ = old.apply(torch.tensor([DOWNWARD_GRASPS] * 5), f1, f2)
    torch.testing.assert_close(R1, f1 @ down)
    torch.testing.assert_close(R2, f2 @ down)
    assert not o1.any()
    # The finger axis of the prior's grasp is the contact frame's x axis, the approach straight down.
    torch.testing.assert_close(R1[:, :, 1], f1[:, :, 0])
    torch.testing.assert_close(R1[:, :, 0], torch.tensor([0.0, 0.0, -1.0]).expand(5, 3))


def test_axis_angle_and_bounded_vectors():
    g = torch.Generator().manual_seed(2)
    w = torch.randn(50, 3, generator=g, dtype=torch.float64)
    w[0] = 0.0
    w[1] = 1e-9
    zero = torch.zeros(50, dtype=torch.float64)
    K = torch.stack([torch.stack([zero, -w[:, 2], w[:, 1]], -1), torch.stack([w[:, 2], zero, -w[:, 0]], -1),
                     torch.stack([-w[:, 1], w[:, 0], zero], -1)], -2)
    torch.testing.assert_close(axis_angle_matrix(w), torch.linalg.matrix_exp(K), atol=1e-12, rtol=0)
    v = bounded_vector(w, 0.5)
    torch.testing.assert_close(v.norm(dim=1), 0.5 * torch.tanh(w.norm(dim=1)))
    assert not v[0].any()
    with pytest.raises(ValueError, match="shape"):
        eye = torch.eye(3).expand(2, 3, 3)
        ActionMapping().apply(torch.zeros(2, ROT6D_DIM), eye, eye)
    with pytest.raises(ValueError, match="max_angle"):
        ActionMapping(max_angle=-0.1)
    with pytest.raises(ValueError, match="kind"):
        ActionMapping(kind="euler")

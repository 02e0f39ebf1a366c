import math

import torch

from dualwarp.models.losses import critic_bce_loss, kl_divergence, l1_loss, proposal_loss
from dualwarp.rotation import random_rotations, rotation_to_6d


def test_proposal_loss_terms_and_weights():
    R = rotation_to_6d(random_rotations(4, generator=torch.Generator().manual_seed(0)))
    zeros = torch.zeros(4, 8)
    out = proposal_loss(R, R, zeros, zeros)
    assert out["geodesic"] < 1e-3 and out["kl"].abs() < 1e-6
    flipped = torch.cat([-R[:, :3], R[:, 3:]], -1)  # approach reversed: rotation by pi about the finger
    out = proposal_loss(flipped, R, torch.ones(4, 8), zeros, geodesic_weight=5.0, kl_weight=0.02)
    assert abs(float(out["geodesic"]) - math.pi) < 1e-3
    assert abs(float(out["kl"]) - 4.0) < 1e-5  # 0.5 * 8 * mu^2
    assert abs(float(out["total"]) - (5.0 * math.pi + 0.02 * 4.0)) < 1e-2


def test_proposal_loss_masks_positives_and_is_zero_without_them():
    R = rotation_to_6d(random_rotations(4, generator=torch.Generator().manual_seed(1)))
    other = rotation_to_6d(random_rotations(4, generator=torch.Generator().manual_seed(2)))
    pred = torch.cat([R[:2], other[2:]])
    z = torch.zeros(4, 3)
    masked = proposal_loss(pred, R, z, z, mask=torch.tensor([True, True, False, False]))
    assert masked["geodesic"] < 1e-3
    none = proposal_loss(pred, R, z, z, mask=torch.zeros(4, dtype=torch.bool))
    assert float(none["total"]) == 0.0 and torch.isfinite(none["total"])


def test_kl_and_simple_losses():
    mu, logvar = torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, math.log(2.0)]])
    assert torch.allclose(kl_divergence(mu, logvar), torch.tensor([0.5 * (1 + 2 - 1 - math.log(2.0))]))
    assert abs(float(l1_loss(torch.tensor([0.2, 0.9]), torch.tensor([0.0, 1.0]))) - 0.15) < 1e-6
    logits = torch.tensor([10.0, -10.0])
    assert critic_bce_loss(logits, torch.tensor([1.0, 0.0])) < 1e-3
    assert critic_bce_loss(logits, torch.tensor([0.0, 1.0])) > 9.0

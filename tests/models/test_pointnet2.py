import copy

import pytest
import torch

from dualwarp.models.pointnet2 import PointNet2Config, PointNet2SSG
from dualwarp.models.synthetic import box_surface_points


def _clouds(b=2, n=256, seed=0):
    return box_surface_points(b, n, generator=torch.Generator().manual_seed(seed))


def test_paper_sizes_by_default():
    cfg = PointNet2Config()
    assert cfg.npoints == (1024, 256, 64, 16)
    assert cfg.radii == (0.1, 0.2, 0.4, 0.8)
    assert cfg.nsample == 32 and cfg.feat_dim == 128 and len(cfg.fp_mlps) == 4
    net = PointNet2SSG(cfg)
    # SA1 sees xyz offsets + xyz features (6 inputs); the finest FP layer gets 128 + 3 channels
    assert net.sa[0].mlp[0].in_channels == 6
    assert net.fp[0].mlp[0].in_channels == 131
    assert net.fp[3].mlp[0].in_channels == 512 + 256


def test_output_shape_and_finite():
    net = PointNet2SSG(PointNet2Config.small()).eval()
    out = net(_clouds())
    assert out.shape == (2, 256, 32)
    assert torch.isfinite(out).all()
    assert (out >= 0).all()  # ReLU head


def test_warp_backend_equals_torch_backend_same_weights():
    warp_net = PointNet2SSG(PointNet2Config.small(backend="warp"))
    torch_net = copy.deepcopy(warp_net)
    torch_net.set_backend("torch")
    assert torch_net.backend == "torch" and warp_net.backend == "warp"
    x = _clouds(3, 200, seed=4)
    # training mode (batch-norm statistics from the batch) and gradients
    out_w, out_t = warp_net(x), torch_net(x)
    assert torch.allclose(out_w, out_t, atol=1e-5)
    out_w.square().mean().backward()
    out_t.square().mean().backward()
    for (name, pw), (_, pt) in zip(warp_net.named_parameters(), torch_net.named_parameters()):
        assert torch.allclose(pw.grad, pt.grad, atol=1e-5, rtol=1e-4), name
    warp_net.eval()
    torch_net.eval()
    assert torch.allclose(warp_net(x), torch_net(x), atol=1e-5)


def test_bad_config_and_input_errors():
    with pytest.raises(ValueError, match="one entry per level"):
        PointNet2Config(npoints=(64, 16), radii=(0.1,))
    with pytest.raises(ValueError, match="must decrease"):
        PointNet2Config.small(npoints=(16, 32, 8, 4))
    with pytest.raises(ValueError, match="backend"):
        PointNet2Config(backend="cuda")
    net = PointNet2SSG(PointNet2Config.small())
    with pytest.raises(ValueError, match=r"\[B, N, 3\]"):
        net(torch.zeros(2, 100, 4))
    with pytest.raises(ValueError, match="fewer than the first level"):
        net(torch.zeros(1, 32, 3))


def test_config_dict_round_trip():
    cfg = PointNet2Config.small(backend="torch")
    assert PointNet2Config.from_dict(cfg.to_dict()) == cfg

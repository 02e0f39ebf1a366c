import pytest
import torch
from torch import nn
from torch.utils.data import default_collate

from dualwarp.models.networks import NetworkConfig, PerceptionNetworks, SplitLinear
from dualwarp.models.synthetic import SyntheticPairDataset
from dualwarp.rotation import rotation_from_6d

from .conftest import POINTS, small_network_config


@pytest.fixture(scope="module")
def nets():
    torch.manual_seed(0)
    return PerceptionNetworks(small_network_config()).eval()


@pytest.fixture(scope="module")
def batch():
    data = SyntheticPairDataset(6, num_clouds=3, num_points=POINTS, seed=5)
    return default_collate([data[i] for i in range(6)])


def test_paper_mlp_sizes():
    n = PerceptionNetworks(NetworkConfig(task="pushing"))
    width = lambda layer: layer.linear.in_features  # noqa: E731
    # M2 = M1's inputs + (p1, R1) encodings (32 + 32) + the 128-wide backbone feature at p1
    assert width(n.a1.fc1) == 192 and width(n.a2.fc1) == 384
    assert width(n.c1.fc1) == 224 and width(n.c2.fc1) == 416
    assert width(n.p1.enc1) == 224 and width(n.p1.dec1) == 224
    assert width(n.p2.enc1) == 416 and width(n.p2.dec1) == 416
    old = PerceptionNetworks(NetworkConfig.from_dict({k: v for k, v in NetworkConfig().to_dict().items()
                                                      if k != "first_point_feature"}))
    assert not old.config.first_point_feature  # a checkpoint from before the feature at p1
    assert width(old.a2.fc1) == 256 and width(old.c2.fc1) == 288 and width(old.p2.enc1) == 288
    assert n.p1.enc2.out_features == 32 and n.p1.enc_mu.out_features == 32 and n.p1.dec2.out_features == 6
    assert n.c2.fc1.linear.out_features == 128 and n.c2.fc2.out_features == 1
    assert n.c1.task_enc.in_features == 3 and n.c1.task_enc.out_features == 32
    assert NetworkConfig(task="rotating").task_dim == 1
    with pytest.raises(ValueError, match="unknown task"):
        NetworkConfig(task="pulling")


def test_split_linear_equals_linear_of_concatenation():
    torch.manual_seed(1)
    split = SplitLinear([4, 3, 5], 7)
    x = [torch.randn(10, 4), torch.randn(10, 3), torch.randn(10, 5)]
    ref = nn.functional.linear(torch.cat(x, -1), split.linear.weight, split.linear.bias)
    assert torch.allclose(split(x), ref, atol=1e-6)
    # broadcasting pieces equal their expanded versions
    y = [torch.randn(2, 1, 6, 4), torch.randn(2, 3, 1, 3), torch.randn(1, 1, 1, 5)]
    full = [t.expand(2, 3, 6, -1) for t in y]
    assert torch.allclose(split(y), split(full), atol=1e-6)


def test_critics_shapes_and_ranges(nets, batch):
    b = batch
    logit2 = nets.c2(b["pcs"], b["task"], b["p2_index"], b["p2"], b["R2"], b["p1"], b["R1"],
                     p1_index=b["p1_index"])
    logit1 = nets.c1(b["pcs"], b["task"], b["p1_index"], b["p1"], b["R1"])
    for logit in (logit1, logit2):
        assert logit.shape == (6,) and torch.isfinite(logit).all()
        prob = torch.sigmoid(logit)
        assert ((prob > 0) & (prob < 1)).all()


def test_affordance_shapes_ranges_and_consistency(nets, batch):
    b = batch
    s1 = nets.a1.score_all(b["pcs"], b["task"])
    assert s1.shape == (6, POINTS) and ((s1 > 0) & (s1 < 1)).all()
    at = nets.a1(b["pcs"], b["task"], b["p1_index"], b["p1"])
    assert torch.allclose(at, s1[torch.arange(6), b["p1_index"]], atol=1e-5)
    # A2 with K conditions a cloud equals K single-condition calls
    p1 = torch.stack([b["p1"], b["p2"]], 1)
    r1 = torch.stack([b["R1"], b["R2"]], 1)
    i1 = torch.stack([b["p1_index"], b["p2_index"]], 1)
    s2 = nets.a2.score_all(b["pcs"], b["task"], p1, r1, p1_index=i1)
    assert s2.shape == (6, 2, POINTS) and ((s2 > 0) & (s2 < 1)).all()
    for k in range(2):
        one = nets.a2.score_all(b["pcs"], b["task"], p1[:, k], r1[:, k], p1_index=i1[:, k])
        assert torch.allclose(s2[:, k], one, atol=1e-5)
    at2 = nets.a2(b["pcs"], b["task"], b["p2_index"], b["p2"], b["p1"], b["R1"], p1_index=b["p1_index"])
    assert torch.allclose(at2, s2[torch.arange(6), 0, b["p2_index"]], atol=1e-5)


def test_proposals_shapes_and_valid_rotations(nets, batch):
    b = batch
    pred, mu, logvar = nets.p2(b["pcs"], b["task"], b["p2_index"], b["p2"], b["R2"], b["p1"], b["R1"],
                               p1_index=b["p1_index"])
    assert pred.shape == (6, 6) and mu.shape == (6, 32) and logvar.shape == (6, 32)
    f = nets.p1.gather(nets.p1.features(b["pcs"]), b["p1_index"])
    samples = nets.p1.sample(f, b["task"], b["p1"], 5)
    assert samples.shape == (6, 5, 6)
    a, fin = samples[..., :3], samples[..., 3:]
    assert torch.allclose(a.norm(dim=-1), torch.ones(6, 5), atol=1e-5)
    assert torch.allclose(fin.norm(dim=-1), torch.ones(6, 5), atol=1e-5)
    assert torch.allclose((a * fin).sum(-1), torch.zeros(6, 5), atol=1e-5)
    R = rotation_from_6d(samples)
    assert torch.allclose(torch.linalg.det(R), torch.ones(6, 5), atol=1e-5)
    feats2 = nets.p2.features(b["pcs"])
    f2 = nets.p2.gather(feats2, b["p2_index"])
    s2 = nets.p2.sample(f2, b["task"], b["p2"], 3, b["p1"], b["R1"], f1=nets.p2.gather(feats2, b["p1_index"]))
    assert s2.shape == (6, 3, 6)


def test_m2_reads_the_point_feature_at_p1(nets, batch):
    """Same (p1, R1), another point's feature as p1's: C2's logit moves (the released M2 input)."""
    b = batch
    args = (b["pcs"], b["task"], b["p2_index"], b["p2"], b["R2"], b["p1"], b["R1"])
    same = nets.c2(*args, p1_index=b["p1_index"])
    other = nets.c2(*args, p1_index=(b["p1_index"] + 7) % POINTS)
    assert not torch.allclose(same, other)


def test_condition_errors(nets, batch):
    b = batch
    with pytest.raises(ValueError, match="M2 needs the first gripper"):
        nets.c2(b["pcs"], b["task"], b["p2_index"], b["p2"], b["R2"])
    with pytest.raises(ValueError, match="needs p1_index"):
        nets.c2(b["pcs"], b["task"], b["p2_index"], b["p2"], b["R2"], b["p1"], b["R1"])
    with pytest.raises(ValueError, match="needs its backbone feature at p1"):
        nets.p2.sample(torch.zeros(6, nets.p2.feat_dim), b["task"], b["p2"], 3, b["p1"], b["R1"])
    with pytest.raises(ValueError, match="M1 takes no first-gripper"):
        nets.c1(b["pcs"], b["task"], b["p1_index"], b["p1"], b["R1"], b["p1"], b["R1"])
    with pytest.raises(ValueError, match="task must have shape"):
        nets.a1.score_all(b["pcs"], torch.zeros(6, 1))


def test_rotating_task_takes_an_angle():
    data = SyntheticPairDataset(4, num_clouds=2, num_points=POINTS, task="rotating", seed=3)
    b = default_collate([data[i] for i in range(4)])
    assert b["task"].shape == (4, 1) and (b["task"].abs() <= torch.pi / 2).all()
    n = PerceptionNetworks(small_network_config(task="rotating")).eval()
    assert n.c2(b["pcs"], b["task"], b["p2_index"], b["p2"], b["R2"], b["p1"], b["R1"],
                p1_index=b["p1_index"]).shape == (4,)
    assert n.a1.score_all(b["pcs"], b["task"]).shape == (4, POINTS)

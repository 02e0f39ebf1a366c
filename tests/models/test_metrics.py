import pytest
import torch

from dualwarp.models.losses import a2_targets
from dualwarp.models.metrics import (
    a2_agreement,
    affordance_agreement,
    average_ranks,
    critic_auc,
    critic_point_scores,
    ranking_auc,
)
from dualwarp.models.networks import PerceptionNetworks
from dualwarp.models.synthetic import SyntheticPairDataset, actionable_second_points, success_rule

from .conftest import POINTS, small_network_config


def _pairwise_auc(s, y):
    pos, neg = s[y], s[~y]
    d = pos[:, None] - neg[None, :]
    return float(((d > 0).double() + 0.5 * (d == 0).double()).mean())


def test_average_ranks_share_ties():
    r = average_ranks(torch.tensor([[0.0, 3.0, 3.0, 7.0], [5.0, 5.0, 5.0, 1.0]]))
    assert r.tolist() == [[1.0, 2.5, 2.5, 4.0], [3.0, 3.0, 3.0, 1.0]]
    with pytest.raises(ValueError, match="NaN"):
        average_ranks(torch.tensor([0.0, float("nan")]))


def test_ranking_auc_matches_pairwise_count_with_ties_and_batches():
    g = torch.Generator().manual_seed(0)
    scores = torch.randint(0, 6, (5, 40), generator=g).float()  # many ties
    labels = torch.rand(5, 40, generator=g) < 0.4
    auc = ranking_auc(scores, labels)
    assert auc.shape == (5,)
    for i in range(5):
        assert auc[i].item() == pytest.approx(_pairwise_auc(scores[i], labels[i]), abs=1e-12)
    # invariant to monotone maps of the scores, complementary under negation, {0, 1} labels accepted
    assert torch.allclose(ranking_auc(torch.sigmoid(scores), labels.float()), auc)
    assert torch.allclose(ranking_auc(-scores, labels), 1 - auc)
    assert ranking_auc(torch.tensor([0.1, 0.9, 0.4]), torch.tensor([False, True, False])).item() == 1.0
    assert ranking_auc(torch.ones(4), torch.tensor([0, 1, 0, 1])).item() == 0.5  # all tied
    assert torch.isnan(ranking_auc(torch.rand(3), torch.ones(3, dtype=torch.bool)))  # one class
    with pytest.raises(ValueError, match="labels must be"):
        ranking_auc(torch.rand(3), torch.tensor([0.0, 2.0, 1.0]))


def test_affordance_agreement_of_same_reversed_and_unrelated_maps():
    g = torch.Generator().manual_seed(0)
    c = torch.rand(16, 64, generator=g)
    same = affordance_agreement(2 * c + 1, c, top_k=8)  # a monotone map of the critic's
    assert torch.allclose(same.rank_correlation, torch.ones(16, dtype=torch.float64))
    assert (same.top_k_overlap == 1).all() and (same.top_k_auc == 1).all()
    assert (same.critic_at_top_k > same.critic_mean).all()
    rev = affordance_agreement(-c, c, top_k=8)
    assert torch.allclose(rev.rank_correlation, -torch.ones(16, dtype=torch.float64))
    assert (rev.top_k_overlap == 0).all() and (rev.top_k_auc == 0).all()
    other = affordance_agreement(torch.rand(16, 64, generator=g), c, top_k=8).summary()
    assert abs(other["rank_correlation"]) < 0.1 and abs(other["top_k_auc"] - 0.5) < 0.1
    with pytest.raises(ValueError, match="top_k"):
        affordance_agreement(c, c, top_k=64)


def test_critic_point_scores_are_a2_targets_at_every_point():
    nets = PerceptionNetworks(small_network_config()).eval()
    d = SyntheticPairDataset(3, num_clouds=3, num_points=POINTS, seed=4)
    b = {k: torch.stack([d[i][k] for i in range(3)]) for k in d[0]}
    B, N, n = 3, POINTS, 4
    got = critic_point_scores(nets.p2, nets.c2, b["pcs"], b["task"], b["p1"], b["R1"], p1_index=b["p1_index"],
                              proposals=n, generator=torch.Generator().manual_seed(5))
    assert got.shape == (B, N)
    # the same as A2's target with every point of every cloud as p2 (the same latent draws, in order)
    rep = lambda x: x.repeat_interleave(N, 0)  # noqa: E731
    want = a2_targets(nets.p2, nets.c2, rep(b["pcs"]), rep(b["task"]), torch.arange(N).repeat(B),
                      b["pcs"].reshape(-1, 3), rep(b["p1"]), rep(b["R1"]), p1_index=rep(b["p1_index"]),
                      proposals=n, generator=torch.Generator().manual_seed(5))
    assert torch.allclose(got, want.view(B, N), atol=1e-5)
    best = critic_point_scores(nets.p2, nets.c2, b["pcs"], b["task"], b["p1"], b["R1"],
                               p1_index=b["p1_index"], proposals=n, reduce="max",
                               generator=torch.Generator().manual_seed(5))
    assert (best >= got - 1e-6).all()


def test_critic_auc_rates_a_dataset():
    nets = PerceptionNetworks(small_network_config()).eval()
    d = SyntheticPairDataset(40, num_clouds=4, num_points=POINTS, seed=3)
    auc, logits, labels = critic_auc(nets, d, batch_size=16)
    assert logits.shape == labels.shape == (40,) and labels.float().mean() == 0.5
    assert auc == pytest.approx(float(ranking_auc(logits, labels)))
    auc1, logits1, _ = critic_auc(nets, d, critic="c1", max_items=24)
    assert logits1.shape == (24,) and 0 <= auc1 <= 1


def test_a2_agreement_compares_a2_with_the_critic_map():
    nets = PerceptionNetworks(small_network_config()).eval()
    d = SyntheticPairDataset(4, num_clouds=4, num_points=POINTS, seed=4)
    b = {k: torch.stack([d[i][k] for i in range(4)]) for k in d[0]}
    args = (b["pcs"], b["task"], b["p1"], b["R1"])
    got = a2_agreement(nets, *args, p1_index=b["p1_index"], top_k=4, proposals=3,
                       generator=torch.Generator().manual_seed(1))
    ref = critic_point_scores(nets.p2, nets.c2, *args, p1_index=b["p1_index"], proposals=3,
                              generator=torch.Generator().manual_seed(1))
    want = affordance_agreement(nets.a2.score_all(*args, p1_index=b["p1_index"]), ref, top_k=4)
    for name in ("rank_correlation", "top_k_overlap", "top_k_auc", "critic_at_top_k", "critic_mean"):
        assert torch.allclose(getattr(got, name), getattr(want, name)), name
    assert set(got.summary()) == set(want.__dataclass_fields__)


def test_actionable_second_points_are_where_the_rule_can_succeed():
    d = SyntheticPairDataset(8, num_clouds=2, num_points=POINTS, seed=5)
    pcs, p1 = d.clouds[d.cloud_index], d.p1  # [8, N, 3], [8, 3]
    truth = actionable_second_points(pcs, p1)
    a1 = torch.nn.functional.normalize(torch.randn(8, 3, generator=torch.Generator().manual_seed(0)), dim=-1)
    flat = lambda x: x[:, None].expand(-1, POINTS, -1).reshape(-1, 3)  # noqa: E731
    facing = success_rule(flat(p1), pcs.reshape(-1, 3), flat(a1), -flat(a1)).view(8, POINTS)
    assert torch.equal(truth, facing) and 0.2 < truth.float().mean() < 0.8

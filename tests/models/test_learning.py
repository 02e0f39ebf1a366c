"""The learning check (issue #17): on the synthetic rule, where the right answer is known, the
trained networks rank and place actions on shapes they never saw, and untrained ones do not.

The shared ``trained_run`` trained on clouds of seed 1 and selected its weights on clouds of
seed 2; the check rates clouds of seed 3, which neither step saw. For A2, "where the critic
does" is the trained critic's own map (mean C2 over P2's proposals at every point, A2's training
target), and since A2 could agree with a critic that learnt nothing, A2 is also checked against
the rule: its top points must lie where a second gripper can succeed (the other side of y = 0).
"""

from __future__ import annotations

import torch

from dualwarp.models.inference import load_perception
from dualwarp.models.metrics import affordance_agreement, critic_auc, critic_point_scores, ranking_auc
from dualwarp.models.networks import PerceptionNetworks
from dualwarp.models.synthetic import SyntheticPairDataset, actionable_second_points

from .conftest import POINTS

TOP_K = 8  # of 64 points
PROPOSALS = 16


def held_out_set() -> SyntheticPairDataset:
    """Interactions on 8 clouds that neither the training (seed 1) nor model selection (seed 2) saw."""
    return SyntheticPairDataset(512, num_clouds=8, num_points=POINTS, seed=3)


def _conditions(test: SyntheticPairDataset, count: int = 256) -> dict[str, torch.Tensor]:
    """The first ``count`` items' clouds and first actions u1, stacked (A2's conditions)."""
    keys = ("pcs", "task", "p1", "R1", "p1_index")
    return {k: torch.stack([test[i][k] for i in range(count)]) for k in keys}


@torch.no_grad()
def critic_map(critic: PerceptionNetworks, b: dict[str, torch.Tensor]) -> torch.Tensor:
    """``critic``'s own affordance map [B, N] at the conditions ``b`` (fixed latent noise)."""
    return critic_point_scores(critic.p2, critic.c2, b["pcs"], b["task"], b["p1"], b["R1"],
                               p1_index=b["p1_index"], proposals=PROPOSALS,
                               generator=torch.Generator().manual_seed(0))


@torch.no_grad()
def learning_check(nets: PerceptionNetworks, test: SyntheticPairDataset, b: dict[str, torch.Tensor],
                   reference: torch.Tensor) -> dict[str, float]:
    """C2's ranking AUC on ``test``; A2's map at the conditions ``b`` against the critic map
    ``reference`` [B, N] and against the rule."""
    auc, _, _ = critic_auc(nets, test, batch_size=128)
    scores = nets.a2.score_all(b["pcs"], b["task"], b["p1"], b["R1"], p1_index=b["p1_index"])  # [B, N]
    agree = affordance_agreement(scores, reference, top_k=TOP_K)
    truth = actionable_second_points(b["pcs"], b["p1"])
    top = scores.topk(TOP_K, dim=-1).indices
    return {
        "c2_auc": auc,
        **{f"a2_{k}": v for k, v in agree.summary().items()},
        "a2_top_k_actionable": float(truth.gather(1, top).float().mean()),  # chance: truth's mean, ~0.5
        "a2_auc_vs_rule": float(ranking_auc(scores, truth).nanmean()),
    }


def test_trained_networks_learn_the_rule_on_held_out_shapes(trained_run):
    nets = load_perception(trained_run.run_dir)
    torch.manual_seed(0)
    untrained = PerceptionNetworks(trained_run.network_config).eval()
    test = held_out_set()
    b = _conditions(test)
    reference = critic_map(nets, b)  # the trained critic's map, for the trained and the untrained A2
    got = learning_check(nets, test, b, reference)
    base = learning_check(untrained, test, b, reference)
    report = f"trained {got}\nuntrained {base}"
    # C2 ranks successful actions above failed ones
    assert got["c2_auc"] > 0.8, report
    assert base["c2_auc"] < 0.65, report
    # A2 puts its top points where the trained critic does ...
    assert got["a2_top_k_auc"] > 0.75 and got["a2_rank_correlation"] > 0.5, report
    assert base["a2_top_k_auc"] < 0.65 and base["a2_rank_correlation"] < 0.25, report
    assert got["a2_critic_at_top_k"] > got["a2_critic_mean"] + 0.2, report
    # ... and where the rule says a second gripper can succeed
    assert got["a2_top_k_actionable"] > 0.8 and got["a2_auc_vs_rule"] > 0.8, report
    assert base["a2_top_k_actionable"] < 0.7, report

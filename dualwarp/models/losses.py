"""Losses of the six networks and the critic-made targets of the affordance and first-critic losses.

* C2: binary cross-entropy against the interaction outcome.
* P1, P2: cVAE loss on positive interactions only: geodesic distance between the decoded and the
  true orientation (x 5.0) plus the KL divergence of the latent to N(0, I) (x 0.02).
* A2: L1 to the mean C2 probability over ``n`` P2 proposals at (p1, R1, p2).
* C1: L1 to the mean C2 probability over A2's top second points x P2 proposals there.
* A1: L1 to the mean C1 probability over ``n`` P1 proposals at p1.

Every target is computed without gradients from networks trained earlier (the teachers).
Masked means divide by ``max(count, 1)``, so a batch without positives gives a zero proposal
loss instead of a host synchronisation or a NaN.

Under mixed precision (``torch.autocast``, e.g. a stage with ``amp``), the losses and the targets'
final probabilities are computed in float32 with autocast off (BCE with logits, the geodesic
distance's Gram-Schmidt and acos, the KL's exp), whatever the dtype of the network outputs.

The target functions take ``geometry``: the clouds' shared index structure
(:meth:`dualwarp.models.networks.PerceptionNetworks.geometry`), so the teachers' backbones do not
recompute FPS, ball query and three-NN (None: each computes its own; same result).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dualwarp.models.networks import Affordance, Critic, Geometry, Proposal
from dualwarp.rotation import geodesic_distance_6d


def _fp32(device: torch.device):
    """A context with autocast off on ``device``'s type (losses run in float32)."""
    return torch.autocast(device.type, enabled=False)


def _masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is None:
        return x.mean()
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


def critic_bce_loss(logits: torch.Tensor, success: torch.Tensor) -> torch.Tensor:
    """BCE of success logits [B] against outcomes [B] in {0, 1}; returns a float32 scalar."""
    with _fp32(logits.device):
        return F.binary_cross_entropy_with_logits(logits.float(), success.float())


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, exp(logvar)) || N(0, I)) summed over the latent: [..., z] -> [...]."""
    return 0.5 * (mu * mu + logvar.exp() - 1.0 - logvar).sum(-1)


def proposal_loss(
    pred6: torch.Tensor,
    true6: torch.Tensor,
    mu: torch.Tensor,
    logvar: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    geodesic_weight: float = 5.0,
    kl_weight: float = 0.02,
) -> dict[str, torch.Tensor]:
    """cVAE loss of a proposal network.

    Args:
        pred6: decoded orientations (raw 6D), shape [B, 6].
        true6: interaction orientations (6D), shape [B, 6].
        mu: latent means, shape [B, z].
        logvar: latent log-variances, shape [B, z].
        mask: which rows count (the positives), bool or {0, 1}, shape [B]; None counts all.
        geodesic_weight: weight of the geodesic term.
        kl_weight: weight of the KL term.

    Returns:
        ``{"total", "geodesic" [rad], "kl"}`` float32 scalars (means over the counted rows).
    """
    with _fp32(pred6.device):
        geo = _masked_mean(geodesic_distance_6d(pred6.float(), true6.float()), mask)
        kl = _masked_mean(kl_divergence(mu.float(), logvar.float()), mask)
    return {"total": geodesic_weight * geo + kl_weight * kl, "geodesic": geo, "kl": kl}


def l1_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute error of scores [B] against targets [B]; returns a float32 scalar."""
    with _fp32(pred.device):
        return (pred.float() - target.float()).abs().mean()


def _probability(logits: torch.Tensor) -> torch.Tensor:
    """sigmoid in float32 (autocast off): logits [...] -> probabilities [...]."""
    with _fp32(logits.device):
        return torch.sigmoid(logits.float())


@torch.no_grad()
def a2_targets(p2: Proposal, c2: Critic, pcs, task, p2_index, p2_pos, p1_pos, rot1, *, proposals: int,
               p1_index: torch.Tensor | None = None, feats_p2: torch.Tensor | None = None,
               feats_c2: torch.Tensor | None = None, generator: torch.Generator | None = None,
               geometry: Geometry = None) -> torch.Tensor:
    """A2's target: mean C2 probability over ``proposals`` P2 orientations at the second point.

    Args:
        p2, c2: trained M2 proposal and critic (eval mode).
        pcs: clouds [m], shape [B, N, 3]; task [B, T]; p2_index [B]; p2_pos, p1_pos [B, 3] [m]; rot1 [B, 6].
        proposals: P2 samples per row.
        p1_index: index of p1 in each cloud, int64 [B] (networks with ``first_point_feature``).
        feats_p2, feats_c2: the two backbones' features of ``pcs`` if already computed, [B, N, F].
        geometry: shared index structure of ``pcs`` (see the module docstring), or None.

    Returns:
        Targets in [0, 1], shape [B].
    """
    feats_p2 = p2.features(pcs, geometry) if feats_p2 is None else feats_p2
    feats_c2 = c2.features(pcs, geometry) if feats_c2 is None else feats_c2
    fp, fc = p2.gather(feats_p2, p2_index), c2.gather(feats_c2, p2_index)
    f1p, f1c = p2.first_feature(feats_p2, p1_index), c2.first_feature(feats_c2, p1_index)
    rot2 = p2.sample(fp, task, p2_pos, proposals, p1_pos, rot1, f1=f1p, generator=generator)  # [B, n, 6]
    u = lambda x: None if x is None else x[:, None]  # noqa: E731
    prob = _probability(c2.head(u(fc), u(task), u(p2_pos), rot2, u(p1_pos), u(rot1), u(f1c)))  # [B, n]
    return prob.mean(-1)


@torch.no_grad()
def c1_targets(a2: Affordance, p2: Proposal, c2: Critic, pcs, task, p1_pos, rot1, *, top_points: int,
               proposals: int, p1_index: torch.Tensor | None = None, generator: torch.Generator | None = None,
               geometry: Geometry = None) -> torch.Tensor:
    """C1's target: mean C2 probability over A2's ``top_points`` best second points x ``proposals`` P2
    orientations at each, given u1 = (p1, R1).

    Args:
        a2, p2, c2: trained M2 networks (eval mode).
        pcs: clouds [m], shape [B, N, 3]; task [B, T]; p1_pos [B, 3] [m]; rot1 [B, 6].
        top_points: second points kept from A2's ranking.
        proposals: P2 samples per second point.
        p1_index: index of p1 in each cloud, int64 [B] (networks with ``first_point_feature``).
        geometry: shared index structure of ``pcs`` (see the module docstring), or None.

    Returns:
        Targets in [0, 1], shape [B].
    """
    scores = a2.score_all(pcs, task, p1_pos, rot1, p1_index=p1_index, geometry=geometry)  # [B, N]
    k = min(int(top_points), pcs.shape[1])
    idx = scores.topk(k, dim=1).indices  # [B, k]
    pos = p2.gather(pcs, idx)  # [B, k, 3]
    feats_p2, feats_c2 = p2.features(pcs, geometry), c2.features(pcs, geometry)
    fp, fc = p2.gather(feats_p2, idx), c2.gather(feats_c2, idx)
    f1p, f1c = p2.first_feature(feats_p2, p1_index), c2.first_feature(feats_c2, p1_index)  # [B, F] or None
    u = lambda x: None if x is None else x[:, None]  # noqa: E731
    rot2 = p2.sample(fp, u(task), pos, proposals, u(p1_pos), u(rot1), f1=u(f1p),
                     generator=generator)  # [B, k, n, 6]
    uu = lambda x: None if x is None else x[:, :, None]  # noqa: E731
    prob = _probability(
        c2.head(uu(fc), task[:, None, None], uu(pos), rot2, p1_pos[:, None, None], rot1[:, None, None],
                None if f1c is None else f1c[:, None, None])
    )  # [B, k, n]
    return prob.flatten(1).mean(-1)


@torch.no_grad()
def a1_targets(p1: Proposal, c1: Critic, pcs, task, p1_index, p1_pos, *, proposals: int,
               generator: torch.Generator | None = None, geometry: Geometry = None) -> torch.Tensor:
    """A1's target: mean C1 probability over ``proposals`` P1 orientations at p1.

    Args:
        p1, c1: trained M1 proposal and critic (eval mode).
        pcs: clouds [m], shape [B, N, 3]; task [B, T]; p1_index [B]; p1_pos [B, 3] [m].
        geometry: shared index structure of ``pcs`` (see the module docstring), or None.

    Returns:
        Targets in [0, 1], shape [B].
    """
    fp = p1.gather(p1.features(pcs, geometry), p1_index)
    fc = c1.gather(c1.features(pcs, geometry), p1_index)
    rot1 = p1.sample(fp, task, p1_pos, proposals, generator=generator)  # [B, n, 6]
    u = lambda x: x[:, None]  # noqa: E731
    return _probability(c1.head(u(fc), u(task), u(p1_pos), rot1)).mean(-1)

"""The single-gripper prior: trials, training, top-10% points on the object, pair sampling, checkpoints."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

from dualwarp.models.pointnet2 import PointNet2Config
from dualwarp.rl.prior import (
    GeometricPrior,
    PriorTrainConfig,
    SingleGripperData,
    SingleGripperPrior,
    load_prior,
    park_pose,
    run_single_gripper_trials,
    sample_prior_pairs,
    save_prior,
    top_fraction_mask,
    train_prior,
)
from dualwarp.scenes.usd import read_render_mesh


def _line_cloud(B=3, N=101):
    x = torch.linspace(0.0, 1.0, N)
    pts = torch.zeros(B, N, 3)
    pts[:, :, 0] = x
    return pts


def test_top_fraction_and_pair_distance():
    pts = _line_cloud()
    valid = torch.ones(3, 101, dtype=torch.bool)
    valid[2, 50:] = False  # the third cloud sees only x < 0.5
    scores = pts[..., 0].clone()
    top = top_fraction_mask(scores, valid, 0.1)
    assert top.sum(1).tolist() == [11, 11, 5]
    assert bool((pts[0, top[0], 0] >= 0.9 - 1e-6).all())
    assert not bool((top & ~valid).any())
    g = torch.Generator().manual_seed(0)
    # Top points of the two ends of the line: pairs far apart exist.
    ends = (pts[..., 0] - 0.5).abs()
    i1, i2, ok, far = sample_prior_pairs(
        ends, pts, valid[:2].repeat(2, 1)[:3], min_distance=0.25, generator=g
    )
    rows = torch.arange(3)
    d = (pts[rows, i1] - pts[rows, i2]).norm(dim=-1)
    assert ok[:2].all() and far[:2].all() and bool((d[:2] >= 0.25).all())
    # Top points of one end only: no pair 0.25 m apart; the farthest candidate is taken instead.
    i1, i2, ok, far = sample_prior_pairs(scores, pts, valid, min_distance=0.25, generator=g)
    d = (pts[rows, i1] - pts[rows, i2]).norm(dim=-1)
    assert ok.all() and not far.any()
    assert bool(top[rows, i1].all() and top[rows, i2].all())
    assert d[0].item() >= 0.04  # the farthest top point from p1 is an end of the 0.1 m top segment
    with pytest.raises(ValueError, match="top fraction"):
        top_fraction_mask(scores, valid, 0.0)


def test_park_pose_is_far_above_and_points_away():
    p, R = park_pose(torch.tensor([[0.1, 0.2, 0.0]]))
    assert p[0, 2].item() == pytest.approx(2.0)
    torch.testing.assert_close(R[0, :, 0], torch.tensor([0.0, 0.0, 1.0]))
    torch.testing.assert_close(R[0] @ R[0].T, torch.eye(3))
    assert torch.linalg.det(R[0]).item() == pytest.approx(1.0)


def _object_distance(entry, pose, points_world):
    """Distance [m] of world points [M, 3] to the asset's render mesh placed at ``pose`` (x, y, z, qx..qw)."""
    mesh = read_render_mesh(entry.path)
    q = pose[3:].numpy().astype(np.float64)
    T = trimesh.transformations.quaternion_matrix([q[3], q[0], q[1], q[2]])
    T[:3, 3] = pose[:3].numpy()
    placed = mesh.copy()
    placed.apply_transform(T)
    _, dist, _ = trimesh.proximity.closest_point(placed, points_world.numpy().astype(np.float64))
    return dist


def test_learned_prior_trains_and_its_top_points_lie_on_the_object(source, bucket, tmp_path):
    data = run_single_gripper_trials(source, rounds=1, seed=1)
    assert 1 <= data.count <= 2
    assert data.points.shape == (data.count, 256, 3) and data.rot6d.shape == (data.count, 6)
    assert data.label.dtype == torch.bool
    data = data.cat(data)  # BatchNorm needs two clouds a batch
    prior = SingleGripperPrior(PointNet2Config.small(), hidden_dim=16)
    cfg = PriorTrainConfig(
        critic_epochs=2, affordance_epochs=2, batch_size=4, affordance_points=8, affordance_orientations=4
    )
    stats = train_prior(prior, data, config=cfg)
    assert math.isfinite(stats["critic_loss"]) and math.isfinite(stats["affordance_loss"])
    obs = source.scenes.random_round(torch.Generator().manual_seed(5), yaw_range=source.cfg.object_yaw_range)
    cloud = obs.cloud
    scores = prior.scores(cloud.points, cloud.normals)
    assert scores.shape == (2, 256) and bool(((scores >= 0) & (scores <= 1)).all())
    top = top_fraction_mask(scores, obs.valid, 0.1)
    assert top.sum(1).tolist() == [26, 26]
    for b in range(2):
        dist = _object_distance(bucket, obs.pose[b], cloud.points_world[b][top[b]])
        assert dist.max() < 0.01, f"top prior points off the bucket by up to {dist.max():.4f} m"
    i1, i2, ok, far = sample_prior_pairs(
        scores, cloud.points, obs.valid, generator=torch.Generator().manual_seed(0)
    )
    rows = torch.arange(2)
    assert ok.all() and bool(top[rows, i1].all() and top[rows, i2].all())
    d = (cloud.points[rows, i1] - cloud.points[rows, i2]).norm(dim=-1)
    assert bool((d[far] >= 0.25).all())
    # The checkpoint round-trips.
    path = save_prior(tmp_path / "prior.pt", prior, info=stats)
    again = load_prior(path)
    torch.testing.assert_close(again.scores(cloud.points), scores)
    (tmp_path / "bad.pt").write_bytes(b"\0" * 10)
    with pytest.raises(ValueError, match="bad.pt"):
        load_prior(tmp_path / "bad.pt")


def test_geometric_prior_prefers_high_points():
    pts = torch.rand(2, 50, 3)
    s = GeometricPrior().scores(pts)
    assert s.shape == (2, 50)
    top = s.argmax(1)
    torch.testing.assert_close(pts[torch.arange(2), top, 2], pts[..., 2].max(1).values)


def _synthetic_trials(count=10, points=64) -> SingleGripperData:
    g = torch.Generator().manual_seed(3)
    pts = torch.rand(count, points, 3, generator=g) - 0.5
    return SingleGripperData(points=pts, normals=torch.nn.functional.normalize(pts, dim=-1),
                             index=torch.randint(points, (count,), generator=g),
                             rot6d=torch.rand(count, 6, generator=g), label=torch.arange(count) % 3 == 0)


def _state(prior):
    return {k: v.clone() for k, v in prior.state_dict().items()}


def test_a_prior_training_killed_mid_phase_resumes_exactly(tmp_path, monkeypatch):
    import dualwarp.models.loop as loop

    data = _synthetic_trials()
    cfg = PriorTrainConfig(critic_epochs=2, affordance_epochs=2, batch_size=4, affordance_points=4,
                           affordance_orientations=4, checkpoint_every=2)
    torch.manual_seed(0)
    straight = SingleGripperPrior(PointNet2Config.small(npoints=(32, 16, 8, 4)), hidden_dim=16)
    resumed = SingleGripperPrior(PointNet2Config.small(npoints=(32, 16, 8, 4)), hidden_dim=16)
    resumed.load_state_dict(straight.state_dict())
    train_prior(straight, data, config=cfg)
    # a kill in the affordance phase, after its checkpoint at step 2 (an epoch is 3 steps)
    real_step, calls = loop.optimizer_step, {"n": 0}

    def dies_at_the_ninth(*a, **k):
        calls["n"] += 1
        if calls["n"] == 6 + 3:
            raise KeyboardInterrupt
        return real_step(*a, **k)

    monkeypatch.setattr(loop, "optimizer_step", dies_at_the_ninth)
    with pytest.raises(KeyboardInterrupt):
        train_prior(resumed, data, config=cfg, checkpoint_dir=tmp_path)
    monkeypatch.setattr(loop, "optimizer_step", real_step)
    assert {p.name for p in tmp_path.iterdir()} == {"prior_critic.partial.pt", "prior_affordance.partial.pt"}
    again = SingleGripperPrior(PointNet2Config.small(npoints=(32, 16, 8, 4)), hidden_dim=16)
    stats = train_prior(again, data, config=cfg, checkpoint_dir=tmp_path)
    assert math.isfinite(stats["critic_loss"]) and math.isfinite(stats["affordance_loss"])
    for k, v in _state(straight).items():
        assert torch.equal(v, again.state_dict()[k]), k
    with pytest.raises(ValueError, match="other settings or trials"):
        train_prior(again, data, config=replace(cfg, lr=0.1), checkpoint_dir=tmp_path)


def test_the_priors_trials_are_kept_until_the_prior_is_saved(tmp_path, monkeypatch):
    import dualwarp.rl.collect as rc

    runs = []
    monkeypatch.setattr(rc, "run_single_gripper_trials",
                        lambda base, rounds, seed: runs.append(rounds) or _synthetic_trials())
    cfg = rc.RLSamplerConfig(prior_rounds=2)
    first = rc._prior_trials(None, cfg, tmp_path, log=lambda line: None)
    again = rc._prior_trials(None, cfg, tmp_path, log=lambda line: None)  # a resumed call: no new trials
    assert runs == [2] and torch.equal(first.points, again.points) and torch.equal(first.label, again.label)
    with pytest.raises(ValueError, match="this sampler asks for 3"):
        rc._prior_trials(None, replace(cfg, prior_rounds=3), tmp_path, log=lambda line: None)
    (tmp_path / rc.PRIOR_TRIALS).write_bytes(b"\0" * 8)
    with pytest.raises(ValueError, match="not a readable set of prior trials"):
        rc._prior_trials(None, cfg, tmp_path, log=lambda line: None)

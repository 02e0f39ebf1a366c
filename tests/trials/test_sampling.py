"""The random interaction sampler: contact pairs, orientations, seeding (task parameters: tests/tasks)."""

from __future__ import annotations

import math

import pytest
import torch

from dualwarp.trials.sampling import (
    OrientationConfig,
    sample_contact_pairs,
    sample_interactions,
    sample_orientations,
)


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _unit_normals(n, seed=0):
    v = torch.randn(n, 3, generator=_gen(seed))
    v[:4] = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    return v / v.norm(dim=-1, keepdim=True)


def test_orientations_lie_in_the_hemisphere_and_are_rotations():
    n = _unit_normals(20000)
    R = sample_orientations(n, generator=_gen(1))
    assert R.shape == (20000, 3, 3)
    assert torch.allclose(R.transpose(1, 2) @ R, torch.eye(3).expand(20000, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(20000), atol=1e-5)
    approach, finger = R[:, :, 0], R[:, :, 1]
    assert torch.allclose(R[:, :, 2], torch.cross(approach, finger, dim=-1), atol=1e-6)
    cos_dev = -(approach * n).sum(-1)
    assert (cos_dev > 0).all()  # into the surface, above the tangent plane
    deviation = torch.rad2deg(torch.acos(cos_dev.clamp(max=1.0)))
    # |N(0, 25 deg)|: mean 25 sqrt(2/pi) = 19.9 deg, median 25 * 0.674 = 16.9 deg
    assert abs(float(deviation.mean()) - 19.95) < 0.6
    assert abs(float(deviation.median()) - 16.86) < 0.6
    # the tilt and the finger axis have no preferred direction about their axes
    tilt = approach + n * cos_dev[:, None]
    assert float(tilt.sum(0).norm() / tilt.norm(dim=-1).sum()) < 0.03
    assert float(finger.mean(0).norm()) < 0.03


def test_truncated_deviation_stays_below_the_bound():
    n = _unit_normals(5000, seed=2)
    cfg = OrientationConfig(deviation_std=math.radians(60.0), max_deviation=math.radians(30.0))
    R = sample_orientations(n, config=cfg, generator=_gen(3))
    cos_dev = -(R[:, :, 0] * n).sum(-1)
    assert (cos_dev >= math.cos(math.radians(30.0)) - 1e-5).all()
    with pytest.raises(ValueError, match="max_deviation"):
        OrientationConfig(max_deviation=2.0)


def test_contact_pairs_are_distinct_visible_points():
    B, P = 500, 50
    valid = torch.rand(B, P, generator=_gen(4)) < 0.3
    valid[0] = False
    valid[1] = False
    valid[1, 7] = True  # a single point: no pair
    valid[2] = False
    valid[2, [3, 9]] = True
    i1, i2, ok = sample_contact_pairs(valid, generator=_gen(5))
    enough = valid.sum(1) >= 2
    assert torch.equal(ok, enough)
    rows = torch.arange(B)
    assert valid[rows[ok], i1[ok]].all() and valid[rows[ok], i2[ok]].all()
    assert (i1[ok] != i2[ok]).all()
    assert {int(i1[2]), int(i2[2])} == {3, 9}
    assert i1[0] == 0 and i2[1] == 0
    # uniform over the valid points: every point of a full cloud gets picked
    full = torch.ones(4000, 5, dtype=torch.bool)
    a, b, _ = sample_contact_pairs(full, generator=_gen(6))
    assert torch.bincount(a, minlength=5).min() > 650 and torch.bincount(b, minlength=5).min() > 650


def test_min_distance_between_contacts():
    pts = torch.rand(300, 40, 3, generator=_gen(7))
    valid = torch.ones(300, 40, dtype=torch.bool)
    i1, i2, ok = sample_contact_pairs(valid, points=pts, min_distance=0.6, generator=_gen(8))
    rows = torch.arange(300)
    d = (pts[rows, i1] - pts[rows, i2]).norm(dim=-1)
    assert ok.float().mean() > 0.9 and (d[ok] >= 0.6).all()
    with pytest.raises(ValueError, match="min_distance needs points"):
        sample_contact_pairs(valid, min_distance=0.1)


def test_interactions_from_a_cloud_and_seeding():
    B, P = 64, 200
    g = _gen(11)
    pts = torch.rand(B, P, 3, generator=g)
    normals = torch.nn.functional.normalize(torch.randn(B, P, 3, generator=g), dim=-1)
    valid = torch.rand(B, P, generator=g) < 0.5
    a = sample_interactions(pts, normals, "pushing", valid=valid, generator=_gen(12))
    b = sample_interactions(pts, normals, "pushing", valid=valid, generator=_gen(12))
    c = sample_interactions(pts, normals, "pushing", valid=valid, generator=_gen(13))
    for name in ("p1", "R1", "p2", "R2", "index1", "index2"):
        assert torch.equal(getattr(a.pair, name), getattr(b.pair, name))
    assert torch.equal(a.task, b.task)
    assert not torch.equal(a.pair.R1, c.pair.R1) and not torch.equal(a.pair.index1, c.pair.index1)
    assert a.valid.all()
    task = a.task
    a = a.pair
    rows = torch.arange(B)
    assert (a.index1 != a.index2).all()
    assert valid[rows, a.index1].all() and valid[rows, a.index2].all()
    assert torch.equal(a.p1, pts[rows, a.index1]) and torch.equal(a.p2, pts[rows, a.index2])
    assert ((a.R1[:, :, 0] * normals[rows, a.index1]).sum(-1) < 0).all()
    assert ((a.R2[:, :, 0] * normals[rows, a.index2]).sum(-1) < 0).all()
    assert task.shape == (B, 3)
    assert sample_interactions(pts, normals, "rotating", generator=_gen(1)).task.shape == (B, 1)

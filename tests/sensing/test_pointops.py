"""Warp point ops against their torch references, and FPS against a brute-force check."""

from __future__ import annotations

import pytest
import torch
import warp as wp

from dualwarp.sensing import pointops as po
from tests.sensing.fps_checks import assert_same_up_to_ties, check_fps_kernel, farthest_gaps, rand


def test_fps_matches_reference_and_picks_the_farthest_point():
    xyz = rand(3, 2000, 3)
    idx = po.farthest_point_sample(xyz, 400)
    assert idx.shape == (3, 400) and idx.dtype == torch.int64
    assert (idx[:, 0] == 0).all()
    ref = po.farthest_point_sample_reference(xyz, 400)
    assert_same_up_to_ties(xyz, idx, ref)
    assert farthest_gaps(xyz, idx).abs().max() < 1e-6
    # distinct picks while points remain
    assert all(len(set(row.tolist())) == 400 for row in idx)


def test_fps_on_surface_clouds_with_duplicates_and_scale():
    # points on two planes (like a partial scan), far from the origin, some exact duplicates
    g = torch.Generator().manual_seed(3)
    uv = torch.rand(2, 1500, 2, generator=g)
    plane_a = torch.cat([uv[0], torch.zeros(1500, 1)], dim=1)
    plane_b = torch.cat([torch.zeros(1500, 1), uv[1]], dim=1)
    xyz = (torch.cat([plane_a, plane_b, plane_a[:200]], dim=0) * 0.7 + torch.tensor([10.0, -3.0, 2.0]))[None]
    idx = po.farthest_point_sample(xyz, 600, bucket_size=16)
    assert farthest_gaps(xyz, idx).abs().max() < 1e-5


def test_fps_counts_ignore_the_padding_and_repeat_when_exhausted():
    xyz = rand(3, 600, 3, seed=1)
    xyz[1, 250:] = 100.0  # far padding must never be picked
    counts = torch.tensor([600, 250, 0])
    idx = po.farthest_point_sample(xyz, 300, counts=counts)
    ref = po.farthest_point_sample_reference(xyz, 300, counts=counts)
    assert_same_up_to_ties(xyz[:1], idx[:1], ref[:1])
    assert farthest_gaps(xyz[:2], idx[:2, :250], counts[:2]).abs().max() < 1e-6
    assert idx[1].max() < 250 and len(set(idx[1, :250].tolist())) == 250
    assert (idx[2] == 0).all()
    assert (ref[1] < 250).all() and (ref[2] == 0).all()


def test_fps_with_cooperative_cpu_blocks():
    """The multi-lane path (several threads per cloud) as on CUDA, emulated with CPU fibers."""
    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    try:
        xyz = rand(2, 700, 3, seed=2)
        counts = torch.tensor([700, 333])
        idx = po.farthest_point_sample(xyz, 200, counts=counts, block_dim=8, bucket_size=8, group_size=2)
    finally:
        wp.config.enable_cpu_blocks = old
    assert farthest_gaps(xyz, idx, counts).abs().max() < 1e-6
    assert idx[1].max() < 333


def test_ball_query_matches_reference():
    xyz = rand(2, 500, 3, seed=4)
    new_xyz = torch.cat([xyz[:, :40], rand(2, 20, 3, seed=5) * 3.0 + 2.0], dim=1)  # last 20: nothing near
    idx = po.ball_query(0.15, 16, xyz, new_xyz)
    ref = po.ball_query_reference(0.15, 16, xyz, new_xyz)
    assert idx.shape == (2, 60, 16) and idx.dtype == torch.int64
    assert torch.equal(idx, ref)
    assert (idx[:, 40:] == 0).all()
    d = (po.index_points(xyz, idx) - new_xyz[:, :, None]).norm(dim=-1)
    assert (d[:, :40] < 0.15).all()
    # a query with fewer neighbours than nsample is padded with its first neighbour
    few = ((xyz[:, None] - new_xyz[:, :40, None]).norm(dim=-1) < 0.15).sum(-1) < 16
    assert few.any()
    b, s = few.nonzero()[0].tolist()
    n = int(((xyz[b] - new_xyz[b, s]).norm(dim=-1) < 0.15).sum())
    assert (idx[b, s, n:] == idx[b, s, 0]).all()
    assert torch.equal(po.ball_query(0.15, 16, xyz, new_xyz, backend="torch"), ref)


def test_three_nn_and_interpolation_match_reference():
    unknown, known = rand(2, 300, 3, seed=6), rand(2, 40, 3, seed=7)
    dist, idx = po.three_nn(unknown, known)
    rdist, ridx = po.three_nn_reference(unknown, known)
    assert dist.shape == (2, 300, 3) and idx.dtype == torch.int64
    assert torch.equal(idx, ridx)
    assert torch.allclose(dist, rdist, atol=1e-6)
    assert (dist[..., :-1] <= dist[..., 1:]).all()
    w = po.three_interpolation_weights(dist)
    assert torch.allclose(w.sum(-1), torch.ones(2, 300))
    feats = torch.randn(2, 5, 40, requires_grad=True)
    out = po.three_interpolate(feats, idx, w)
    picked = feats.transpose(1, 2)[torch.arange(2)[:, None, None], idx]  # [B, n, 3, C]
    manual = (picked * w[..., None]).sum(2).transpose(1, 2)
    assert torch.allclose(out, manual, atol=1e-6)
    out.sum().backward()
    assert torch.allclose(feats.grad.sum(), torch.tensor(2.0 * 300 * 5), atol=1e-3)


def test_gathers_are_plain_indexing_and_differentiable():
    feats = torch.randn(2, 4, 10, requires_grad=True)
    idx = torch.tensor([[0, 3, 3], [9, 1, 2]])
    g = po.gather_operation(feats, idx)
    assert torch.equal(g, torch.stack([feats[0][:, [0, 3, 3]], feats[1][:, [9, 1, 2]]]))
    grp = po.group_points(feats, idx[:, :, None].expand(-1, -1, 2).contiguous())
    assert grp.shape == (2, 4, 3, 2) and torch.equal(grp[..., 1], g)
    pts = torch.randn(2, 10, 3)
    assert torch.equal(po.index_points(pts, idx), torch.stack([pts[0, [0, 3, 3]], pts[1, [9, 1, 2]]]))
    g.sum().backward()
    assert feats.grad[0, :, 3].eq(2.0).all()


def test_bad_inputs_get_clear_errors():
    xyz = rand(2, 10, 3)
    with pytest.raises(ValueError, match="backend"):
        po.farthest_point_sample(xyz, 4, backend="cuda")
    with pytest.raises(TypeError, match="xyz must have dtype float32"):
        po.farthest_point_sample(xyz.double(), 4)
    with pytest.raises(ValueError, match="last dimension of size 3"):
        po.farthest_point_sample(xyz[..., :2], 4)
    with pytest.raises(ValueError, match=r"counts must lie in \[0, 10\]"):
        po.farthest_point_sample(xyz, 4, counts=torch.tensor([3, 11]))
    with pytest.raises(ValueError, match="radius must be > 0"):
        po.ball_query(0.0, 4, xyz, xyz)
    with pytest.raises(ValueError, match="at least 3 points"):
        po.three_nn(xyz, xyz[:, :2])


@pytest.mark.parametrize(
    ("algorithm", "lanes", "bucket_size", "group_size"),
    [("bucket", 5, 8, 2), ("chunk", 1, None, 4), ("chunk", 32, None, 3), ("chunk", 32, None, 2),
     ("chunk", 5, None, 4), ("warp", 32, None, None), ("warp", 5, None, None)],
    # few lane counts: each is a build of the module
)
def test_fps_kernels_match_the_reference(algorithm, lanes, bucket_size, group_size):
    """The three kernels with several lane counts (CPU fibers for the lanes; 5: not a power of 2);
    the sweep's variants: tests/bench/test_fps_variants.py."""
    check_fps_kernel(po.farthest_point_sample, lanes, algorithm=algorithm, bucket_size=bucket_size,
                     group_size=group_size)
    xyz = rand(1, 10, 3)
    for name in ("tiles", "strided"):
        with pytest.raises(ValueError, match="algorithm must be"):
            po.farthest_point_sample(xyz, 4, algorithm=name)


@pytest.mark.parametrize("lanes", [1, 5, 32])
def test_fps_warp_kernel_one_group_at_a_time(lanes):
    """The warp kernel (the CUDA default) without ``pairs``: touched groups and chunks one at a time."""
    check_fps_kernel(po.farthest_point_sample, lanes, algorithm="warp", pairs=False)
    with pytest.raises(ValueError, match=r"block_dim must lie in \[1, 32\], got 64"):
        po.farthest_point_sample(rand(1, 10, 3), 4, algorithm="warp", block_dim=64)

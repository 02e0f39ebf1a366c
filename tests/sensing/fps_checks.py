"""Checks of farthest-point sampling shared by the pointops tests and the bench's FPS-variant tests."""

from __future__ import annotations

import torch
import warp as wp

from dualwarp.sensing import pointops as po


def rand(*shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(*shape, generator=g)


def farthest_gaps(xyz: torch.Tensor, idx: torch.Tensor, counts: torch.Tensor | None = None) -> torch.Tensor:
    """For each step k >= 1: (max over valid points of the distance to picks[:k]) - (that of pick k)."""
    B, N, _ = xyz.shape
    valid = torch.ones(B, N, dtype=torch.bool) if counts is None else torch.arange(N)[None] < counts[:, None]
    picks = torch.gather(xyz, 1, idx[..., None].expand(-1, -1, 3)).double()
    x = xyz.double()
    d = torch.full((B, N), float("inf"), dtype=torch.float64)
    gaps = []
    for k in range(1, idx.shape[1]):
        d = torch.minimum(d, ((x - picks[:, k - 1 : k]) ** 2).sum(-1))
        best = torch.where(valid, d, torch.full_like(d, -1.0)).amax(dim=1)
        gaps.append(best - torch.gather(d, 1, idx[:, k : k + 1])[:, 0])
    return torch.stack(gaps, dim=1)


def assert_same_up_to_ties(xyz, a, b, counts=None):
    """Sequences equal until they first differ; there the two candidates must be equally far."""
    for row in range(a.shape[0]):
        diff = (a[row] != b[row]).nonzero()
        if len(diff) == 0:
            continue
        k = int(diff[0])
        n = xyz.shape[1] if counts is None else int(counts[row])
        sel = xyz[row, a[row, :k]].double()
        pts = xyz[row, :n].double()
        d = ((pts[:, None] - sel[None]) ** 2).sum(-1).amin(dim=1)
        da, db = d[a[row, k]], d[b[row, k]]
        assert torch.isclose(da, db, rtol=1e-5, atol=1e-9), f"row {row} step {k}: {da} vs {db}"


def check_fps_kernel(fps, lanes: int, **kw) -> None:
    """``fps(xyz, npoint, counts=..., block_dim=lanes, **kw)`` against the reference on three clouds
    (one with padding after its valid prefix), an empty cloud and more samples than valid points,
    its lanes as CPU fibers (as on CUDA) when there are several. A ``group_size`` of None is left
    to the kernel's default."""
    if kw.get("group_size", 0) is None:
        del kw["group_size"]
    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = lanes > 1
    try:
        xyz = rand(3, 900, 3, seed=6)
        xyz[2, 500:] = 50.0  # padding after the valid prefix must never be picked
        counts = torch.tensor([900, 900, 500])
        idx = fps(xyz, 300, counts=counts, block_dim=lanes, **kw)
        empty = fps(xyz[:1], 5, counts=torch.tensor([0]), block_dim=lanes, **kw)
        # more samples than valid points: every valid point once, then taken points repeat
        few = fps(xyz[2:], 520, counts=counts[2:], block_dim=lanes, **kw)
    finally:
        wp.config.enable_cpu_blocks = old
    ref = po.farthest_point_sample_reference(xyz, 300, counts=counts)
    assert_same_up_to_ties(xyz[:2], idx[:2], ref[:2])
    assert farthest_gaps(xyz, idx, counts).abs().max() < 1e-6
    assert idx[2].max() < 500 and len(set(idx[2].tolist())) == 300
    assert (empty == 0).all()
    assert few.max() < 500 and len(set(few[0, :500].tolist())) == 500

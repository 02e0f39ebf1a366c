"""The FPS check of ``bench.scan --sweep``: it accepts a correct run and rejects a wrong one, and every
setting of the sweep passes it."""

import torch
import warp as wp

from dualwarp.bench.fps_variants import farthest_point_sample_variant
from dualwarp.bench.scan import SWEEP, pick_distances
from dualwarp.sensing import pointops as po


def test_pick_distances_accept_a_correct_fps_and_reject_a_reordered_one():
    xyz = torch.rand(1, 3000, 3, generator=torch.Generator().manual_seed(0))
    ref = pick_distances(xyz[0], po.farthest_point_sample_reference(xyz, 1100)[0], rows=256)
    got = po.farthest_point_sample(xyz, 1100)[0]
    assert ref.shape == (1099,)
    assert torch.all(ref[1:] <= ref[:-1] + 1e-12)  # FPS pick distances never grow
    assert torch.allclose(pick_distances(xyz[0], got, rows=300), ref, rtol=0, atol=1e-5)
    swapped = got.clone()
    swapped[[5, 600]] = swapped[[600, 5]]
    assert not torch.allclose(pick_distances(xyz[0], swapped), ref, rtol=0, atol=1e-5)


def test_every_sweep_setting_runs_and_matches_the_reference():
    """Each ``--sweep`` setting on a small cloud, its lanes as CPU fibers (as on CUDA)."""
    xyz = torch.rand(1, 700, 3, generator=torch.Generator().manual_seed(1))
    ref = pick_distances(xyz[0], po.farthest_point_sample_reference(xyz, 120)[0])
    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    try:
        for setting in SWEEP:
            got = farthest_point_sample_variant(xyz, 120, **setting)[0]
            assert torch.allclose(pick_distances(xyz[0], got), ref, rtol=0, atol=1e-5), setting
    finally:
        wp.config.enable_cpu_blocks = old

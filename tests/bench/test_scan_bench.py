"""The FPS check of ``bench.scan --sweep``: it accepts a correct run and rejects a wrong one."""

import torch

from dualwarp.bench.scan import pick_distances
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

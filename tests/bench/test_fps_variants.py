"""The FPS kernels of the benchmark sweep (dualwarp.bench.fps_variants) against the reference."""

from __future__ import annotations

import pytest

from dualwarp.bench.fps_variants import farthest_point_sample_variant
from tests.sensing.fps_checks import check_fps_kernel, rand


@pytest.mark.parametrize(
    ("algorithm", "lanes", "bucket_size", "group_size"),
    [("strided", 1, 4, 8), ("strided", 64, 2, 4), ("strided", 32, 1, 2), ("strided", 5, 3, 3),
     ("strided", 64, 4, 8), ("chunk-parallel", 64, None, 3), ("chunk-parallel", 5, None, 2),
     ("chunk-parallel", 32, None, 1)],
)
def test_fps_variants_match_the_reference(algorithm, lanes, bucket_size, group_size):
    """Every sweep-only variant with several lane counts (CPU fibers for the lanes; 5: not a power of
    2). The lane counts are few (1, 5, 32, 64; the sweep test adds 16 and 128): each is a build of the
    module. The warp kernel, production's CUDA default, is tested in tests/sensing/test_pointops.py."""
    check_fps_kernel(
        farthest_point_sample_variant, lanes, algorithm=algorithm.split("-")[0], bucket_size=bucket_size,
        group_size=group_size, parallel_groups=algorithm.endswith("-parallel"),
    )
    xyz = rand(1, 10, 3)
    with pytest.raises(ValueError, match="algorithm must be"):
        farthest_point_sample_variant(xyz, 4, algorithm="tiles")
    with pytest.raises(ValueError, match=r"block_dim must lie in \[1, 32\], got 64"):
        farthest_point_sample_variant(xyz, 4, algorithm="warp", block_dim=64)

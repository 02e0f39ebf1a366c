"""Farthest-point sampling kernels timed by the benchmark sweep (``python -m dualwarp.bench.scan --sweep``)
but not used by default.

Production code calls :func:`dualwarp.sensing.pointops.farthest_point_sample`, which has the two
default kernels (chunk on CUDA, bucket on the CPU). :func:`farthest_point_sample_variant` takes
those and three variants, built on the same box hierarchy, packed keys and host code:

* ``warp``: one warp (``block_dim`` <= 32 lanes) a cloud; a chunk is ``block_dim`` consecutive
  points, a group ``block_dim`` chunks. Each level's boxes are tested side by side across the
  lanes and the touched ones gathered into a bit mask by a block sum, which for one warp is a
  register shuffle reduction (no shared memory, no barrier across warps). A step then waits on
  one memory round trip per touched group and per touched chunk (two a trip with ``pairs``),
  not on one per box as a walk over boxes does.
* ``strided``: lane l owns the sorted points l, l + block_dim, ...; its buckets are its shares of
  runs of ``bucket_size * block_dim`` consecutive points, with boxes of its own, so lanes share no
  box and a step needs no cross-lane work but the final argmax.
* ``chunk`` with ``parallel_groups``: the chunk kernel, its group boxes first tested side by side
  across the lanes (where there are at most 32 groups a lane) instead of one after another.
"""

from __future__ import annotations

import torch
import warp as wp

# the FPS building blocks of the production kernels (private to pointops, shared with these variants)
from dualwarp.sensing.pointops import (
    _FPS_DEFAULTS,
    _auto_fps_algorithm,
    _block_max,
    _box,
    _box_gap2,
    _check_fps,
    _fps_chunk_kernel,
    _fps_group_count,
    _fps_lanes,
    _fps_sizes,
    _groups_key,
    _key,
    _key_distance,
    _key_index,
    _lowered,
    _record,
    _run_fps_kernel,
    _sample_xyz,
    _update_chunk_group,
    _walk_buckets,
    _with_max,
    farthest_point_sample,
)

__all__ = ["ALGORITHMS", "farthest_point_sample_variant"]

ALGORITHMS = ("auto", "warp", "chunk", "strided", "bucket")
"""The ``algorithm`` values of :func:`farthest_point_sample_variant`."""

# (block_dim on CUDA, bucket_size) of the variants, from H100 sweeps of 1,024 x 30,000 -> 8,192
# (BENCHMARKS.md). strided: best 404 ms (block_dim 64, bucket 8, group 4), faster with larger
# buckets all the way to 8 (1,039 / 676 / 483 / 404 ms at buckets 1 / 2 / 4 / 8): a lane's boxes
# each span bucket_size * block_dim consecutive points, so they are loose, and every lane loads its own.
_DEFAULTS = {**_FPS_DEFAULTS, "warp": (32, None), "strided": (64, 8)}


@wp.kernel
def _fps_strided_kernel(
    points: wp.array2d(dtype=wp.vec4),
    buckets: wp.array2d(dtype=_box),
    bucket_arg: wp.array2d(dtype=int),
    groups: wp.array2d(dtype=_box),
    group_arg: wp.array2d(dtype=int),
    start: wp.array(dtype=int),
    bucket_size: int,
    group_size: int,
    npoint: int,
    out: wp.array2d(dtype=int),
):
    # The bucket kernel of pointops on the interleaved layout: lane l owns the sorted points
    # l, l + block_dim, ... and its own buckets and groups over them (_child with stride = lanes,
    # offset = lane), so all lanes work on the same region of space at once.
    cloud, lane = wp.tid()
    lanes = wp.block_dim()
    cur = _record(wp.int64(-1), start[cloud], out, cloud, lane, 0)
    for step in range(1, npoint):
        q = _sample_xyz(points, cloud, cur)
        key = _walk_buckets(
            points, buckets, bucket_arg, groups, group_arg, cloud, lane, lanes, q, bucket_size,
            group_size, lanes, lane,
        )
        cur = _record(_block_max(key), cur, out, cloud, lane, step)


@wp.kernel
def _fps_chunk_parallel_kernel(
    points: wp.array2d(dtype=wp.vec4),
    chunks: wp.array2d(dtype=_box),
    chunk_arg: wp.array2d(dtype=int),
    groups: wp.array2d(dtype=_box),
    group_arg: wp.array2d(dtype=int),
    start: wp.array(dtype=int),
    group_size: int,
    npoint: int,
    out: wp.array2d(dtype=int),
):
    # The chunk kernel of pointops (at most 32 groups a lane), its group boxes first tested side by
    # side: lane l tests groups l, l + block_dim, ... (bit j of its mask: group l + j block_dim),
    # so the walk reads one shared mask a group instead of waiting on one box load after another.
    cloud, lane = wp.tid()
    lanes = wp.block_dim()
    group_count = groups.shape[1]
    cur = _record(wp.int64(-1), start[cloud], out, cloud, lane, 0)
    for step in range(1, npoint):
        q = _sample_xyz(points, cloud, cur)
        mask = wp.int32(0)
        bit = wp.int32(0)
        g = lane
        while g < group_count:
            group = groups[cloud, g]
            if _box_gap2(group, q) < group[6]:
                mask = mask | (wp.int32(1) << bit)
            bit += 1
            g += lanes
        masks = wp.tile(mask)
        for g in range(group_count):
            if ((wp.tile_extract(masks, g % lanes) >> (g // lanes)) & 1) != 0:
                _update_chunk_group(
                    points, chunks, chunk_arg, groups, group_arg, cloud, lane, lanes, g, q, group_size
                )
        top = _block_max(_groups_key(groups, group_arg, cloud, lane, lanes))
        cur = _record(top, cur, out, cloud, lane, step)


@wp.func
def _lowest_bit(bits: int):
    # index of the lowest set bit of a non-zero int32
    return wp.bit_count((bits & (-bits)) - 1)


@wp.func
def _lowest_bit(bits: wp.int64):
    # index of the lowest set bit of a non-zero int64
    return wp.bit_count((bits & (-bits)) - wp.int64(1))


@wp.kernel
def _fps_warp_kernel(
    points: wp.array2d(dtype=wp.vec4),
    chunks: wp.array2d(dtype=_box),
    chunk_arg: wp.array2d(dtype=int),
    groups: wp.array2d(dtype=_box),
    group_arg: wp.array2d(dtype=int),
    start: wp.array(dtype=int),
    pairs: int,
    npoint: int,
    out: wp.array2d(dtype=int),
):
    # One warp per cloud (W = block_dim <= 32 lanes). Chunk c is the W consecutive sorted points
    # c * W + lane, group g the W chunks g * W + lane. A step tests the group boxes side by side
    # (lane l: groups l, l + W, ..., one row of W groups at a time) and gathers the touched ones
    # into a bit mask (a block sum of distinct bits: a shuffle reduction for one warp, with no
    # shared memory and no barrier across warps). Touched groups go two at a time (pairs != 0):
    # lane l loads chunk l of both, and the touched chunks of the two form one 64-bit mask (bit
    # lane: first group, bit 32 + lane: second), whose chunks are again updated two at a time, all
    # lanes at once, each reduced by one block max. So a step waits on one memory round trip per
    # pair of touched groups and per pair of touched chunks, not on one per box. Each lane keeps
    # the best key of its groups in a register (exact where it owns one group, i.e. up to W^3
    # points; otherwise re-read after a change).
    cloud, lane = wp.tid()
    W = wp.block_dim()
    group_count = groups.shape[1]
    rows = (group_count + W - 1) // W
    cur = _record(wp.int64(-1), start[cloud], out, cloud, lane, 0)
    mine = wp.int64(-1)  # best (distance, index) key of this lane's groups; none before step 1
    for step in range(1, npoint):
        q = _sample_xyz(points, cloud, cur)
        changed = int(0)
        for row in range(rows):
            own = row * W + lane
            hit = int(0)
            box = _box()
            if own < group_count:
                box = groups[cloud, own]
                if _box_gap2(box, q) < box[6]:
                    hit = 1
            touched = wp.tile_extract(wp.tile_sum(wp.tile(hit << lane)), 0)
            while touched != 0:
                ka = _lowest_bit(touched)
                touched = touched & (touched - 1)
                kb = int(-1)
                if pairs != 0 and touched != 0:
                    kb = _lowest_bit(touched)
                    touched = touched & (touched - 1)
                ga = row * W + ka
                gb = ga
                if kb >= 0:
                    gb = row * W + kb
                ca = ga * W + lane
                cb = gb * W + lane
                chunk_a = chunks[cloud, ca]
                chunk_b = chunks[cloud, cb]  # issued before chunk_a is used: both loads in flight
                arg_a = chunk_arg[cloud, ca]
                arg_b = chunk_arg[cloud, cb]
                ma = chunk_a[6]
                mb = chunk_b[6]
                hits = wp.int64(0)
                if _box_gap2(chunk_a, q) < ma:
                    hits = hits | (wp.int64(1) << wp.int64(lane))
                if kb >= 0 and _box_gap2(chunk_b, q) < mb:
                    hits = hits | (wp.int64(1) << wp.int64(32 + lane))
                hits = wp.tile_extract(wp.tile_sum(wp.tile(hits)), 0)
                while hits != wp.int64(0):
                    b1 = _lowest_bit(hits)
                    hits = hits & (hits - wp.int64(1))
                    b2 = b1
                    if pairs != 0 and hits != wp.int64(0):
                        b2 = _lowest_bit(hits)
                        hits = hits & (hits - wp.int64(1))
                    g1 = ga
                    if b1 >= 32:
                        g1 = gb
                    g2 = ga
                    if b2 >= 32:
                        g2 = gb
                    i = (g1 * W + b1 % 32) * W + lane
                    j = (g2 * W + b2 % 32) * W + lane
                    pi = points[cloud, i]
                    pj = points[cloud, j]  # issued before pi is used: both loads in flight
                    top_i = _block_max(_key(_lowered(points, cloud, i, pi, q), i))
                    top_j = top_i
                    if b2 != b1:
                        top_j = _block_max(_key(_lowered(points, cloud, j, pj, q), j))
                    if b1 == lane or b2 == lane:
                        top = top_i
                        if b2 == lane:
                            top = top_j
                        ma = _key_distance(top)
                        arg_a = _key_index(top)
                        chunks[cloud, ca] = _with_max(chunk_a, ma)
                        chunk_arg[cloud, ca] = arg_a
                    if b1 == 32 + lane or b2 == 32 + lane:
                        top = top_i
                        if b2 == 32 + lane:
                            top = top_j
                        mb = _key_distance(top)
                        arg_b = _key_index(top)
                        chunks[cloud, cb] = _with_max(chunk_b, mb)
                        chunk_arg[cloud, cb] = arg_b
                top_a = _block_max(_key(ma, arg_a))
                top_b = top_a
                if kb >= 0:
                    top_b = _block_max(_key(mb, arg_b))
                if lane == ka or lane == kb:
                    top = top_a
                    if lane == kb:
                        top = top_b
                    groups[cloud, own] = _with_max(box, _key_distance(top))
                    group_arg[cloud, own] = _key_index(top)
                    changed = 1
                    if rows == 1:
                        mine = top
        if changed != 0 and rows > 1:
            mine = _groups_key(groups, group_arg, cloud, lane, W)
        cur = _record(_block_max(mine), cur, out, cloud, lane, step)


def farthest_point_sample_variant(
    xyz: torch.Tensor,
    npoint: int,
    *,
    counts: torch.Tensor | None = None,
    algorithm: str = "auto",
    bucket_size: int | None = None,
    group_size: int = 8,
    block_dim: int | None = None,
    parallel_groups: bool = False,
    pairs: bool = True,
) -> torch.Tensor:
    """Warp farthest-point sampling by any kernel of the sweep, the defaults of
    :func:`~dualwarp.sensing.pointops.farthest_point_sample` included (same result).

    Args:
        xyz, npoint, counts, bucket_size, group_size: As for
            :func:`~dualwarp.sensing.pointops.farthest_point_sample` (bucket_size default 8 for
            strided; chunk and warp ignore it).
        algorithm: One of :data:`ALGORITHMS`: ``"auto"``, ``"chunk"`` and ``"bucket"`` as for
            ``farthest_point_sample``; ``"warp"`` (one warp a cloud, ``block_dim`` <= 32: chunks of
            ``block_dim`` consecutive sorted points, groups of ``block_dim`` chunks; the boxes of a
            level are tested side by side across the lanes and gathered with warp reductions;
            ``group_size`` ignored); ``"strided"`` (lane l of ``block_dim`` owns the sorted points
            l, l + block_dim, ...: a lane's bucket is its share of ``bucket_size * block_dim``
            consecutive points, so all lanes work on the same region of space at once).
        block_dim: Threads per cloud on CUDA (default 128 for chunk and bucket, 64 for strided, 32
            for warp).
        parallel_groups: chunk kernel: test the group boxes side by side across the lanes before
            walking them (where there are at most 32 groups a lane) instead of one after another.
        pairs: warp kernel: take touched groups and touched chunks two at a time (both loads of a
            pair in flight together) instead of one after another.

    Returns:
        Indices into ``xyz``, shape [B, npoint], int64.
    """
    _check_fps(xyz, npoint)
    algorithm = _auto_fps_algorithm(algorithm, xyz.device, ALGORITHMS)
    if algorithm == "bucket" or (algorithm == "chunk" and not parallel_groups):
        return farthest_point_sample(xyz, npoint, counts=counts, algorithm=algorithm,
                                     bucket_size=bucket_size, group_size=group_size, block_dim=block_dim)
    if algorithm == "warp":
        block_dim = _DEFAULTS["warp"][0] if block_dim is None else block_dim
        group_size = block_dim  # a group holds one chunk a lane
        if not 1 <= block_dim <= 32:
            raise ValueError(
                f"the warp kernel runs one warp a cloud: block_dim must lie in [1, 32], got {block_dim}"
            )
    bucket_size, block_dim = _fps_sizes(
        _DEFAULTS[algorithm], bucket_size, group_size, block_dim, chunked=algorithm != "strided"
    )
    lanes = _fps_lanes(xyz.device, block_dim)
    if algorithm == "strided":
        return _run_fps_kernel(_fps_strided_kernel, [bucket_size, group_size], xyz, npoint, counts,
                               block_dim=block_dim, bucket_size=bucket_size, group_size=group_size,
                               interleave=lanes)
    if algorithm == "warp":
        kernel, params, group_size = _fps_warp_kernel, [pairs], lanes  # a group: one chunk a lane
    else:  # chunk with parallel_groups
        parallel = _fps_group_count(xyz.shape[1], lanes, group_size) <= 32 * lanes
        kernel, params = (_fps_chunk_parallel_kernel if parallel else _fps_chunk_kernel), [group_size]
    # a bucket is a chunk of one point a lane
    return _run_fps_kernel(kernel, params, xyz, npoint, counts, block_dim=block_dim, bucket_size=lanes,
                           group_size=group_size)

"""The per-scan index cache (ScanGeometryCache): gathered geometry equals the per-step one, and
training with it gives the same losses and weights as without."""

from __future__ import annotations

import dataclasses
import math
import warnings

import pytest
import torch
from torch.utils.data import default_collate

from dualwarp.data.dataset import InteractionDataset
from dualwarp.models.checkpoint import load_checkpoint
from dualwarp.models.pointnet2 import ScanGeometryCache, compute_geometry, scan_geometry_bytes
from dualwarp.models.training import (
    M2AffordanceConfig,
    M2CriticProposalConfig,
    read_log,
    train_stage,
)
from dualwarp.sensing import pointops
from dualwarp.trials.collect import collect
from tests.data.interaction_synth import SyntheticSource

from .conftest import small_network_config

GEOMETRY_FIELDS = ("level_xyz", "centre_idx", "group_idx", "interp_idx", "interp_weight")


def _uniform_candidates(task, original, g):
    ang = torch.rand(original.shape[0], generator=g) * 2 * math.pi
    return torch.stack([torch.cos(ang), torch.sin(ang), torch.zeros_like(ang)], dim=-1)


@pytest.fixture(scope="module")
def shared_scans(tmp_path_factory):
    """An interaction directory whose scans are shared: two trials a scene, and the dataset adds
    each positive's perturbed copy and every item again with the grippers exchanged."""
    root = tmp_path_factory.mktemp("scans")
    collect(SyntheticSource(pairs=32, points=64, trials_per_scene=2, positive_rate=0.3), root, positives=12,
            seed=2, progress=False)
    return root


def _dataset(root, **kw):
    return InteractionDataset(root, exchange_grippers=True, in_memory=True, candidates=_uniform_candidates,
                              **kw)


def _assert_same(got, want):
    assert (got.key, got.batch_size, got.num_points) == (want.key, want.batch_size, want.num_points)
    for name in GEOMETRY_FIELDS:
        a, b = getattr(got, name), getattr(want, name)
        assert len(a) == len(b), name
        for level, (x, y) in enumerate(zip(a, b)):
            assert x.dtype == y.dtype and x.shape == y.shape, (name, level)
            assert torch.equal(x, y), (name, level)


@pytest.mark.parametrize("bound", ["none", "three_scans", "zero"])
@pytest.mark.parametrize("backend", ["warp", "torch"])
def test_cached_geometry_equals_the_per_step_one(shared_scans, backend, bound):
    data = _dataset(shared_scans)
    scenes = data.trials["scene"][data.item_row]
    assert scenes.unique().numel() < len(data) // 3  # many items a scan
    config = small_network_config(backend=backend).backbone
    per_scan = scan_geometry_bytes(config, 64)
    max_bytes = {"none": None, "three_scans": 3 * per_scan + 1, "zero": 0}[bound]
    cache = ScanGeometryCache(config, max_bytes=max_bytes)
    order = torch.randperm(len(data), generator=torch.Generator().manual_seed(0))
    seen: set[int] = set()
    for start in range(0, 5 * 12, 12):  # 5 batches of 12: scans repeat within and across batches
        batch = default_collate([data[int(i)] for i in order[start:start + 12]])
        got = cache.batch_geometry(batch["pcs"], batch["scene"])
        _assert_same(got, compute_geometry(batch["pcs"], config))
        seen.update(batch["scene"].tolist())
    stored = {"none": len(seen), "three_scans": 3, "zero": 0}[bound]
    assert len(cache) == stored and cache.computed == stored
    if bound == "none":
        assert cache.hits > 0 and cache.uncached == 0
    else:
        assert cache.uncached > 0
    assert cache.scan_bytes == per_scan
    # int16 indices and float32 weights a stored scan, the allocation within the bound
    assert all(t.dtype == torch.int16 for t in cache._store.get("group_idx", []))
    if max_bytes is not None:
        assert cache.nbytes <= max_bytes


def test_cache_refuses_other_clouds_and_scene_shapes(shared_scans):
    config = small_network_config().backbone
    cache = ScanGeometryCache(config)
    pcs = torch.rand(2, 64, 3)
    cache.batch_geometry(pcs, torch.tensor([0, 1]))
    with pytest.raises(ValueError, match="64-point clouds"):
        cache.batch_geometry(torch.rand(2, 80, 3), torch.tensor([0, 1]))
    with pytest.raises(ValueError, match="scenes must be"):
        cache.batch_geometry(pcs, torch.tensor([0.0, 1.0]))


def test_paper_sized_scan_bytes():
    from dualwarp.models.pointnet2 import PointNet2Config

    assert scan_geometry_bytes(PointNet2Config(), 8192) == 261_408  # 255 KiB, as the docstrings say
    assert scan_geometry_bytes(PointNet2Config(), 1024) == 132_384


def _train(root, run_dir, stage, *, cache: bool, max_steps: int, val=None, **kw):
    cfg_cls = M2CriticProposalConfig if stage == "c2p2" else M2AffordanceConfig
    extra = {} if stage == "c2p2" else {"proposals": 3}
    cfg = cfg_cls(epochs=3, max_steps=max_steps, batch_size=8, log_every=1, checkpoint_every=100, val_every=3,
                  val_batches=2, tensorboard=False, geometry_cache=cache, **extra)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return train_stage(stage, run_dir, _dataset(root), val_dataset=val, config=cfg,
                           network_config=small_network_config(), device="cpu", progress=False, **kw)


def _fps_calls(monkeypatch) -> list:
    calls = []
    real = pointops.farthest_point_sample
    monkeypatch.setattr(pointops, "farthest_point_sample",
                        lambda *a, **k: calls.append(a[0].shape[0]) or real(*a, **k))
    return calls


def test_training_with_and_without_the_cache_is_identical(shared_scans, tmp_path, monkeypatch):
    val = _dataset(shared_scans, perturb_seed=5)
    calls = _fps_calls(monkeypatch)
    runs = {}
    for cache in (False, True):
        calls.clear()
        run = tmp_path / f"cache_{cache}"
        c2p2 = _train(shared_scans, run, "c2p2", cache=cache, max_steps=7, val=val)
        a2 = _train(shared_scans, run, "a2", cache=cache, max_steps=4, val=val)
        runs[cache] = (run, c2p2, a2, sum(calls))
    (off, off_c2p2, off_a2, off_clouds), (on, on_c2p2, on_a2, on_clouds) = runs[False], runs[True]
    levels = len(small_network_config().backbone.npoints)
    assert on_clouds < off_clouds / 2  # clouds put through FPS (a level each): once a scan, not a step
    assert on_c2p2.val == off_c2p2.val and on_a2.val == off_a2.val and on_c2p2.val
    for stage in ("c2p2", "a2"):
        assert _losses(read_log(on, stage)) == _losses(read_log(off, stage))  # every step's, and validations'
        a = load_checkpoint(on / stage / "last.pt")
        b = load_checkpoint(off / stage / "last.pt")
        for name, weights in a["networks"].items():
            for k, v in weights.items():
                assert torch.equal(v, b["networks"][name][k]), (stage, name, k)
    assert off_clouds % levels == 0


def _losses(log: list[dict]) -> list[dict]:
    """Log records without their wall-clock time."""
    assert len(log) > 3
    return [{k: v for k, v in r.items() if k != "time"} for r in log]


def test_a_run_resumed_with_the_cache_toggled_continues_exactly(shared_scans, tmp_path):
    straight = _train(shared_scans, tmp_path / "a", "c2p2", cache=True, max_steps=6)
    _train(shared_scans, tmp_path / "b", "c2p2", cache=False, max_steps=3)
    resumed = _train(shared_scans, tmp_path / "b", "c2p2", cache=True, max_steps=6)
    assert straight.step == resumed.step == 6
    a, b = load_checkpoint(straight.checkpoint), load_checkpoint(resumed.checkpoint)
    for name, weights in a["networks"].items():
        for k, v in weights.items():
            assert torch.equal(v, b["networks"][name][k]), (name, k)
    assert dataclasses.asdict(M2CriticProposalConfig()).keys() <= a["config"].keys()

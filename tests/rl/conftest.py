"""Shared fixtures of the RL tests: one tiny picking-up source on a real bucket (CPU)."""

from __future__ import annotations

import pytest
import torch

from dualwarp.scenes.catalog import Catalog
from dualwarp.scenes.usd import read_asset_info, read_collision_parts, read_render_mesh
from dualwarp.trials.collect import EngineRoundSource, EngineSourceConfig


class OneAssetCatalog:
    """The catalog interface (``assets(task, split)``) over one entry."""

    def __init__(self, entry):
        self.entry = entry

    def assets(self, task, split):
        return [self.entry]


@pytest.fixture(scope="session")
def bucket():
    return next(
        e
        for e in Catalog.load().entries
        if e.category == "bucket" and read_asset_info(e.path)["style"] == "handle up"
    )


@pytest.fixture(scope="session")
def source(bucket):
    # A quicker protocol than the default (shorter settling and holding, faster moves) keeps the tests
    # short; the scripted rim grasp still lifts the bucket under it (placed for the 1x hand of the
    # "realistic" physics profile).
    fast = {"object_settle_steps": 60, "hold_steps": 30, "approach_speed": 1.0, "physics": "realistic"}
    config = EngineSourceConfig(pairs_per_round=2, points=256, image_size=256, task_overrides=fast)
    return EngineRoundSource("picking-up", config=config, catalog=OneAssetCatalog(bucket), device="cpu")


@pytest.fixture(scope="session")
def rims(bucket):
    """World-frame points in the middle of the +x and -x rims of the bucket (identity pose) [m]."""
    wall = [p for p in read_collision_parts(bucket.path) if p.bounds[0, 2] < 1e-6 and p.bounds[1, 2] > 0.1]
    top = max(p.bounds[1, 2] for p in wall)
    mesh = read_render_mesh(bucket.path)
    z = top - 0.01
    hits, _, _ = mesh.ray.intersects_location(
        [[1.0, 0.0, z], [0.0, 0.0, z]], [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    )
    xs = sorted(h[0] for h in hits if h[0] > 0.0)
    rim = 0.5 * (xs[0] + xs[-1])
    return torch.tensor([rim, 0.0, top]), torch.tensor([-rim, 0.0, top])

"""A tiny two-split catalog of procedural boxes for the evaluation tests."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import torch

torch.set_num_threads(1)


@dataclass
class Entry:
    name: str
    category: str
    path: str
    split: str
    extents: tuple
    mass: float


class TinyCatalog:
    """One box for the test shapes, another for the test categories (``assets(task, split)``)."""

    def __init__(self, root):
        from dualwarp.scenes.categories import generate_object
        from dualwarp.scenes.usd import write_object

        self.entries = []
        for seed, split in ((0, "test_shapes"), (1, "test_categories"), (2, "train")):
            spec = generate_object("box", seed)
            path = write_object(spec, root / f"{spec.name}.usda")
            self.entries.append(Entry(spec.name, "Box", str(path), split, tuple(spec.extents), spec.mass))

    def assets(self, task, split):
        return [e for e in self.entries if e.split == split]


@pytest.fixture(scope="session")
def tiny_catalog(tmp_path_factory):
    return TinyCatalog(tmp_path_factory.mktemp("eval_assets"))

"""A tiny two-split catalog of procedural boxes for the evaluation tests."""

from __future__ import annotations

import pytest
import torch

from tests.tiny_catalog import TinyCatalog

torch.set_num_threads(1)


def eval_catalog(root):
    """One box for the test shapes, another for the test categories, a third to train on."""
    return TinyCatalog(root, (("box", 0, "test_shapes"), ("box", 1, "test_categories"), ("box", 2, "train")),
                       title=True)


@pytest.fixture(scope="session")
def tiny_catalog(tmp_path_factory):
    return eval_catalog(tmp_path_factory.mktemp("eval_assets"))

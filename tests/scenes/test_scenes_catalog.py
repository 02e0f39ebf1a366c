"""The catalog: the paper's splits, the committed default set, deterministic rebuilds."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dualwarp.scenes.catalog import (
    DEFAULT_COUNT,
    REPO_CATALOG,
    SPLITS,
    Catalog,
    build_default,
    write_procedural,
)
from dualwarp.scenes.categories import CATEGORIES, category_slug
from dualwarp.tasks import TASKS

# DESIGN.md, "Categories (paper)", spelled as there
DESIGN_SPLITS = {
    "pushing": (["Box", "Dishwasher", "Display", "Bench", "Keyboard"], ["Kitchen Pot", "Toaster", "Basket"]),
    "rotating": (["Box", "Dishwasher", "Display", "Bench", "Keyboard"], ["Kitchen Pot", "Toaster", "Basket"]),
    "toppling": (
        ["Box", "Bucket", "Dishwasher", "Display", "Bench", "Bowl"],
        ["Kitchen Pot", "Toaster", "Basket"],
    ),
    "picking-up": (
        ["Eyeglasses", "Bucket", "Trash Can", "Pliers", "Basket", "Display"],
        ["Box", "Kitchen Pot", "Scissors", "Laptop"],
    ),
}


@pytest.fixture(scope="module")
def repo():
    return Catalog.load()


def test_task_splits_are_the_papers(repo):
    assert tuple(repo.tasks) == TASKS
    for task, (train, test) in DESIGN_SPLITS.items():
        cats = repo.categories(task)
        assert sorted(cats["train"]) == sorted(category_slug(c) for c in train)
        assert sorted(cats["test"]) == sorted(category_slug(c) for c in test)
    with pytest.raises(KeyError, match="unknown task"):
        repo.categories("lifting")


def test_default_set_size_and_shape_split(repo):
    counts = repo.category_counts()
    assert set(CATEGORIES) <= set(counts)
    for slug in CATEGORIES:
        c = counts[slug]
        assert c["train"] + c["test"] >= DEFAULT_COUNT >= 24
        assert c["train"] == 3 * c["test"], (slug, c)  # 3:1
    assert len(repo.entries) >= 15 * 24
    total = sum(e.path.stat().st_size for e in repo.entries)
    assert total <= 15e6
    for e in repo.entries:
        assert e.path.is_relative_to(REPO_CATALOG.parent / "assets" / e.category)
        assert e.path.name == f"{e.name}.usda"


def test_evaluation_splits_partition_the_assets(repo):
    for task in TASKS:
        got = {s: {e.name for e in repo.assets(task, s)} for s in SPLITS}
        assert all(got.values())
        assert not (got["train"] & got["test_shapes"]) and not (got["train"] & got["test_categories"])
        cats = repo.categories(task)
        wanted = {e.name for e in repo.entries if e.category in cats["train"] + cats["test"]}
        assert set().union(*got.values()) == wanted
        assert all(e.split == "train" for e in repo.assets(task, "train"))
        assert all(e.split == "test" for e in repo.assets(task, "test_shapes"))
    with pytest.raises(KeyError, match="unknown split"):
        repo.assets("pushing", "val")


def test_rebuild_reproduces_the_committed_files(repo, tmp_path):
    """Regenerating a subset (two seeds of every category) gives byte-identical files and entries."""
    fresh = write_procedural(tmp_path, list(CATEGORIES), [0, 3])
    committed = {e.name: e for e in repo.entries}
    for e in fresh:
        old = committed[e.name]
        assert e.path.read_bytes() == old.path.read_bytes(), e.name
        assert (e.split, e.seed, e.mass, e.mu) == (old.split, old.seed, old.mass, old.mu)
        np.testing.assert_allclose(e.extents, old.extents, atol=1e-9)


def test_build_default_keeps_imports_and_prunes_stale_files(tmp_path):
    path = tmp_path / "catalog.json"
    cat = build_default(path, count=5, categories=["Box", "bowl"])
    assert len(cat.entries) == 10 and path.is_file()
    # add an imported entry by hand, then rebuild one category smaller
    data = json.loads(path.read_text())
    imported = dict(data["assets"][0], name="mine", source="import", seed=None)
    data["assets"].append(imported)
    path.write_text(json.dumps(data))
    stale = tmp_path / "assets" / "box" / "box_004.usda"
    assert stale.is_file()
    cat = build_default(path, count=4, categories=["box"])
    names = [e.name for e in cat.entries]
    assert "mine" in names and "box_004" not in names and "bowl_004" in names
    assert not stale.exists()
    assert Catalog.load(path).category_counts()["box"] == {"train": 3 + 1, "test": 1}  # + the import
    with pytest.raises(ValueError, match="count"):
        build_default(path, count=2)


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.json"):
        Catalog.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ValueError, match="bad.json.*JSON"):
        Catalog.load(bad)
    path = tmp_path / "c.json"
    build_default(path, count=4, categories=["pliers"])
    data = json.loads(path.read_text())
    data["assets"][0]["split"] = "validation"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="c.json.*'validation'"):
        Catalog.load(path)
    data["assets"][0]["split"] = "train"
    data["assets"][0]["path"] = "assets/pliers/gone.usda"
    path.write_text(json.dumps(data))
    with pytest.raises(FileNotFoundError, match="gone.usda"):
        Catalog.load(path)


def test_a_binary_file_is_not_a_json_catalog(tmp_path):
    """A binary file (here the start of a PNG) passed as a catalog names the file, says it is not
    a JSON catalog, and an import into it changes nothing."""
    from dualwarp.scenes.importers import import_asset

    path = tmp_path / "gallery.png"
    raw = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256))
    path.write_bytes(raw)
    not_json = r"gallery\.png: not a JSON catalog"
    with pytest.raises(ValueError, match=not_json + r" \(not UTF-8 text: byte 0 is 0x89\)"):
        Catalog.load(path)
    mesh = tmp_path / "cube.obj"
    mesh.write_text("v 0 0 0\n")  # never read: the catalog is refused first
    with pytest.raises(ValueError, match=not_json):
        import_asset(mesh, catalog=path, size=0.1)
    assert path.read_bytes() == raw
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cube.obj", "gallery.png"]
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"list\.json: not a JSON catalog \(the top level is a list"):
        Catalog.load(listed)

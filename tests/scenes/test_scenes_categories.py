"""The procedural categories: rules, determinism, openings, mass properties."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import trimesh

from dualwarp.scenes import geometry as geo
from dualwarp.scenes.categories import (
    CATEGORIES,
    MATERIALS,
    MAX_PARTS,
    MIN_THICKNESS,
    category_slug,
    check_object,
    generate_object,
)

from .helpers import inside_any

SEEDS = range(24)

PAPER_TITLES = [
    "Box", "Dishwasher", "Display", "Bench", "Keyboard", "Bucket", "Bowl", "Basket", "Eyeglasses",
    "Trash Can", "Pliers", "Kitchen Pot", "Toaster", "Scissors", "Laptop",
]  # fmt: skip


def test_the_fifteen_paper_categories():
    assert [c.title for c in CATEGORIES.values()] == PAPER_TITLES
    assert category_slug("Trash Can") == "trash_can"
    assert category_slug("kitchen-pot") == "kitchen_pot"
    with pytest.raises(KeyError, match="'mug'"):
        category_slug("mug")


@pytest.mark.parametrize("category", list(CATEGORIES))
def test_every_instance_obeys_the_rules(category):
    cat = CATEGORIES[category]
    styles = set()
    for seed in SEEDS:
        obj = generate_object(category, seed)
        styles.add(obj.style)
        assert 1 <= len(obj.parts) <= MAX_PARTS
        assert min(geo.min_thickness(p) for p in obj.parts) >= MIN_THICKNESS - 2e-6
        lo, hi = geo.bounds(list(obj.parts))
        assert 0.1 <= (hi - lo).max() <= 0.8, (seed, hi - lo)
        # object frame: origin at the centre of the bottom face of the bounding box
        np.testing.assert_allclose([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], 0.0, atol=2e-6)
        assert cat.mass_range[0] <= obj.mass <= cat.mass_range[1]
        assert 0.4 <= obj.material.mu <= 0.9
        assert obj.material.name in cat.materials
    assert len(styles) >= 2, f"{category}: no variation in style over {len(SEEDS)} seeds: {styles}"


def part_structure(obj) -> tuple:
    """An instance's part structure: how many parts of each kind it has."""
    return tuple(sorted(Counter(p.kind for p in obj.parts).items()))


def proportion_spread(objs) -> float:
    """How much the shapes' proportions vary: for each instance the ratios of its sorted extents
    (largest / middle, middle / smallest), then the larger over those two of max / min across the
    instances (1.0: every instance a scaled copy of one shape)."""
    e = np.sort([o.extents for o in objs], axis=1)
    ratios = np.column_stack([e[:, 2] / e[:, 1], e[:, 1] / e[:, 0]])
    return float((ratios.max(axis=0) / ratios.min(axis=0)).max())


@pytest.mark.parametrize("category", list(CATEGORIES))
def test_instances_differ_in_parts_and_proportions_not_only_scale(category):
    """The 24 default instances of every category have at least two part structures (different
    counts of boxes, cylinders, capsules, hulls) and proportions that vary by 1.3x or more."""
    objs = [generate_object(category, seed) for seed in SEEDS]
    structures = {part_structure(o) for o in objs}
    assert len(structures) >= 2, f"{category}: one part structure over {len(SEEDS)} seeds: {structures}"
    assert proportion_spread(objs) >= 1.3, (category, proportion_spread(objs))


def test_generation_is_deterministic_and_varies_with_seed():
    a, b, c = generate_object("bucket", 5), generate_object("bucket", 5), generate_object("bucket", 6)
    assert a.mass == b.mass and len(a.parts) == len(b.parts)
    for pa, pb in zip(a.parts, b.parts):
        np.testing.assert_array_equal(geo.part_bounds(pa), geo.part_bounds(pb))
    assert not np.allclose(a.extents, c.extents)
    with pytest.raises(ValueError, match="seed"):
        generate_object("bucket", -1)


def test_check_object_reports_broken_rules():
    obj = generate_object("box", 0)
    thin = geo.box([0.0, 0.0, 0.001], [0.1, 0.1, 0.001])
    bad = type(obj)(obj.name, obj.category, obj.seed, (*obj.parts, thin), obj.mass, obj.material, obj.style)
    with pytest.raises(RuntimeError, match="box_000.*thinner"):
        check_object(bad)


OPEN_CONTAINERS = ["bucket", "bowl", "basket", "kitchen_pot", "trash_can", "box"]


@pytest.mark.parametrize("category", OPEN_CONTAINERS)
def test_concave_objects_keep_their_opening(category):
    """Open containers: the middle of the cavity is empty, the floor and the rim are solid."""
    checked = 0
    for seed in SEEDS:
        obj = generate_object(category, seed)
        if "lid" in obj.style and "lid: none" not in obj.style or obj.style in ("closed", "lidded"):
            continue
        parts = list(obj.parts)
        walls = [p for p in parts if p.kind == "hull" or p.kind == "box"]
        # the rim height: the top of the tallest wall part (handles excluded: capsules)
        rim = max(geo.part_bounds(p)[1, 2] for p in walls)
        # every container generator starts with its floor part; its centre is the cavity's axis
        fb = geo.part_bounds(parts[0])
        x, y, floor = (fb[0, 0] + fb[1, 0]) / 2, (fb[0, 1] + fb[1, 1]) / 2, fb[1, 2]
        centre = np.array([[x, y, 0.5 * (floor + rim)], [x, y, rim - 0.002]])
        assert not inside_any(parts, centre).any(), (category, seed, obj.style)
        assert inside_any(parts, np.array([[x, y, 0.5 * floor]]))[0], (category, seed)
        checked += 1
    assert checked >= 3


def test_handles_are_graspable():
    """Bail handles, basket arches and pot loops are thinner than the 0.08 m gripper opening."""
    for category in ("bucket", "basket", "kitchen_pot"):
        for seed in SEEDS:
            caps = [p for p in generate_object(category, seed).parts if p.kind == "capsule"]
            assert all(2 * p.size[0] < 0.06 for p in caps)


def test_mass_properties_match_meshes():
    parts = [
        geo.box([0.1, 0.0, 0.05], [0.1, 0.05, 0.05]),
        geo.cylinder([-0.05, 0.02, 0.1], 0.04, 0.06, axis=[1.0, 1.0, 0.0]),
        geo.capsule([0.0, 0.0, 0.2], [0.1, 0.05, 0.3], 0.02),
        geo.hull(np.random.default_rng(0).normal(size=(20, 3)) * 0.05 + [0.0, 0.0, 0.3]),
    ]
    meshes = [geo.part_mesh(p, sections=256) for p in parts]
    for part, mesh in zip(parts, meshes):
        vol, centroid, inertia = geo.part_mass_properties(part)
        np.testing.assert_allclose(vol, mesh.volume, rtol=2e-3)
        np.testing.assert_allclose(centroid, mesh.center_mass, atol=1e-6)
        np.testing.assert_allclose(inertia, mesh.moment_inertia, rtol=5e-3, atol=1e-10)
        np.testing.assert_allclose(geo.part_bounds(part), mesh.bounds, atol=5e-5)  # mesh facets lie inside
    com, inertia, density = geo.mass_properties(parts, 3.0)
    whole = trimesh.util.concatenate(meshes)
    np.testing.assert_allclose(com, whole.center_mass, atol=2e-4)
    np.testing.assert_allclose(density * whole.volume, 3.0, rtol=3e-3)
    np.testing.assert_allclose(inertia, whole.moment_inertia * density, rtol=1e-2)


def test_materials_are_within_the_documented_friction_range():
    assert all(0.4 <= m.mu <= 0.9 for m in MATERIALS.values())

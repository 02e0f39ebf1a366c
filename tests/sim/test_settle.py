"""The default assets, loaded through Newton's USD import, fall onto the ground and rest.

A deterministic sample of the committed assets (:func:`settle_sample`: per category the two
slenderest, the lightest and the heaviest, and the first of each shape split; 83 of the 360)
shares one model (one world per asset, the object body's shapes a body variant per asset),
stepped by the trial engine's solver (:class:`dualwarp.sim.physics.Stepper`: SolverMuJoCo with
Newton contacts, dt = 2 ms) for 1 s of simulated time after a 3 cm drop. ``dualwarp scenes check``
runs the same drop over every asset (all 360 rested when the sample was chosen, each with its worst
measure below a fifth of its limit, most below 2 %).
"""

from __future__ import annotations

import numpy as np
import pytest

from dualwarp.scenes.catalog import Catalog
from dualwarp.scenes.categories import CATEGORIES
from dualwarp.sim.settle import settle_assets


def settle_sample(entries) -> list:
    """Per category, the assets likeliest to fail the drop: the two slenderest (height over the
    shorter footprint side: the first to tip), the lightest and the heaviest (the jitteriest and the
    deepest in the ground), and the lowest seed of each shape split (train, test). In catalog order."""
    picked = set()
    for category in sorted({e.category for e in entries}):
        group = [e for e in entries if e.category == category]
        slender = sorted(group, key=lambda e: (-e.extents[2] / min(e.extents[0], e.extents[1]), e.name))
        by_mass = sorted(group, key=lambda e: (e.mass, e.name))
        picked |= {e.name for e in (*slender[:2], by_mass[0], by_mass[-1])}
        for split in sorted({e.split for e in group}):
            picked.add(min((e for e in group if e.split == split), key=lambda e: e.seed).name)
    return [e for e in entries if e.name in picked]


@pytest.fixture(scope="module")
def sample():
    return settle_sample(Catalog.load().entries)


@pytest.fixture(scope="module")
def report(sample):
    import warp as wp

    wp.config.quiet = True
    return settle_assets(
        [e.path for e in sample], names=[e.name for e in sample], drop=0.03, seconds=1.0, device="cpu"
    )


def test_the_sample_spans_every_category_and_both_shape_splits(sample):
    assert {e.category for e in sample} == set(CATEGORIES)
    assert {(e.category, e.split) for e in sample} == {(c, s) for c in CATEGORIES for s in ("train", "test")}
    assert 4 * len(CATEGORIES) <= len(sample) <= 6 * len(CATEGORIES)
    assert settle_sample(Catalog.load().entries) == sample  # deterministic


def test_the_sampled_default_assets_come_to_rest(report, sample):
    assert report.names == [e.name for e in sample]
    assert report.finite.all()
    # at rest (|v| < 1 cm/s, |w| < 0.05 rad/s), on the ground (|lowest point| < 5 mm: fell the
    # 3 cm and penetrates less than 5 mm), upright in its resting pose (tilt < 3 deg)
    failures = report.failures(max_speed=0.01, max_spin=0.05, max_penetration=0.005, max_tilt=np.radians(3.0))
    assert not failures, "\n".join(failures)
    assert np.abs(report.position[:, 2]).max() < 0.005


def test_report_flags_an_object_that_does_not_rest(tmp_path):
    """A thin slab leaning 15 deg past its edge topples: the check sees it (the check can fail)."""
    from dualwarp.scenes.geometry import box, recentre, render_mesh, rot_y
    from dualwarp.scenes.usd import build_stage, write_stage

    slab = recentre([box([0.0, 0.0, 0.15], [0.003, 0.1, 0.15], rot_y(np.radians(15.0)))])
    path = write_stage(build_stage(slab, render=render_mesh(slab), mass=1.0, mu=0.5), tmp_path / "slab.usda")
    import warp as wp

    wp.config.quiet = True
    rep = settle_assets([path], drop=0.0, seconds=0.5, device="cpu")
    assert rep.failures(), (rep.tilt, rep.spin)

"""Every default asset, loaded through Newton's USD import, falls onto the ground and rests.

All assets share one model (one world per asset, the object body's shapes a body variant per
asset), stepped by the trial engine's solver (:class:`dualwarp.sim.physics.Stepper`:
SolverMuJoCo with Newton contacts, dt = 2 ms) for 1 s of simulated time after a 3 cm drop.
"""

from __future__ import annotations

import numpy as np
import pytest

from dualwarp.scenes.catalog import Catalog
from dualwarp.sim.settle import settle_assets


@pytest.fixture(scope="module")
def report():
    import warp as wp

    wp.config.quiet = True
    entries = Catalog.load().entries
    return settle_assets(
        [e.path for e in entries], names=[e.name for e in entries], drop=0.03, seconds=1.0, device="cpu"
    )


def test_every_default_asset_comes_to_rest(report):
    assert len(report.names) >= 15 * 8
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

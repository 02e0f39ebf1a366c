"""Every default asset, loaded through Newton's USD import, falls onto the ground and rests.

All assets share one model: one world per asset, a single object body whose shape set is a body
variant per asset (``add_body_variants`` / ``select_body_variants``), stepped by the trial
engine's solver (:class:`dualwarp.sim.physics.Stepper`, SolverMuJoCo with Newton contacts,
dt = 2 ms) for 2 s of simulated time after a 3 cm drop.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dualwarp.scenes.catalog import Catalog
from dualwarp.scenes.usd import load_object_builder, read_collision_parts

DROP = 0.03  # [m]
SECONDS = 2.0
MAX_SPEED = 0.01  # [m/s]
MAX_SPIN = 0.05  # [rad/s]
MAX_PENETRATION = 0.005  # [m]
MAX_TILT_DEG = 3.0


@pytest.fixture(scope="module")
def settled():
    import newton
    import warp as wp

    from dualwarp.sim.physics import PhysicsConfig, Stepper

    wp.config.quiet = True
    entries = Catalog.load().entries
    env = newton.ModelBuilder()
    body = env.add_body(xform=wp.transform((0.0, 0.0, DROP), wp.quat_identity()), label="object")
    env.add_body_variants(
        body, [load_object_builder(e.path) for e in entries], labels=[e.name for e in entries]
    )
    scene = newton.ModelBuilder()
    scene.replicate(env, len(entries))
    scene.add_ground_plane()
    model = scene.finalize(device="cpu")
    config = PhysicsConfig()
    stepper = Stepper(model, config)  # the solver must exist before worlds get different variants
    flags = model.select_body_variants(wp.array(np.arange(len(entries)), dtype=wp.int32, device=model.device))
    stepper.notify_model_changed(flags)
    stepper.step(round(SECONDS / config.dt))
    return entries, stepper.state.body_q.numpy(), stepper.state.body_qd.numpy()


def test_every_default_asset_comes_to_rest(settled):
    entries, body_q, body_qd = settled
    assert len(entries) >= 15 * 8
    assert np.isfinite(body_q).all() and np.isfinite(body_qd).all()
    problems = []
    for i, entry in enumerate(entries):
        rot = Rotation.from_quat(body_q[i, 3:7])  # Newton stores (x, y, z, w)
        verts = np.concatenate([m.vertices for m in read_collision_parts(entry.path)])
        lowest = float((rot.apply(verts) + body_q[i, :3])[:, 2].min())
        speed, spin = np.linalg.norm(body_qd[i, :3]), np.linalg.norm(body_qd[i, 3:])
        tilt = np.degrees(np.arccos(np.clip(rot.as_matrix()[2, 2], -1.0, 1.0)))
        if not (speed < MAX_SPEED and spin < MAX_SPIN and lowest > -MAX_PENETRATION and tilt < MAX_TILT_DEG):
            problems.append(
                f"{entry.name}: |v| {speed:.4f} m/s, |w| {spin:.4f} rad/s, lowest {lowest * 1e3:.2f} mm, "
                f"tilt {tilt:.2f} deg"
            )
        if abs(lowest) > MAX_PENETRATION:  # it fell all the way (not hovering)
            problems.append(f"{entry.name}: lowest point at {lowest * 1e3:.2f} mm after the drop")
    assert not problems, "\n".join(problems)

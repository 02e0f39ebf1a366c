"""Success kernels on synthetic poses: both sides of every threshold, for all four tasks."""

import math

import numpy as np
import pytest
import warp as wp
from scipy.spatial.transform import Rotation

from dualwarp.sim.success import check_success
from dualwarp.tasks import get_task

DEG = math.pi / 180.0
START = (0.1, -0.2, 0.0)  # not the origin, so that displacement is measured relative to the start


def pose(position=(0.0, 0.0, 0.0), rotvec=(0.0, 0.0, 0.0)):
    q = Rotation.from_rotvec(rotvec).as_quat()  # x, y, z, w (Warp's order)
    return [*(np.asarray(START) + np.asarray(position)), *q]


def run(task, l, finals, **overrides):
    cfg = get_task(task).protocol(**overrides)
    n = len(finals)
    p0 = wp.array([pose()] * n, dtype=wp.transform, device="cpu")
    p1 = wp.array(finals, dtype=wp.transform, device="cpu")
    param = wp.array([l] * n, dtype=wp.vec3, device="cpu")
    out = check_success(cfg, param, p0, p1)
    return {k: v.numpy() for k, v in out.items()}


def test_pushing_thresholds():
    finals = [
        pose((0.06, 0.0, 0.0)),  # moved 6 cm along l: success
        pose((0.04, 0.0, 0.0)),  # 4 cm: too little
        pose((0.06 * math.cos(35 * DEG), 0.06 * math.sin(35 * DEG), 0.0)),  # 35 deg off l
        pose((0.06 * math.cos(25 * DEG), 0.06 * math.sin(25 * DEG), 0.0)),  # 25 deg off l: success
        pose((0.06, 0.0, 0.0), (0.0, 0.0, 20 * DEG)),  # turned 20 deg
        pose((0.06, 0.0, 0.0), (0.0, 12 * DEG, 0.0)),  # tilted 12 deg
    ]
    out = run("pushing", (1.0, 0.0, 0.0), finals)
    np.testing.assert_array_equal(out["success"], [1, 0, 0, 1, 0, 0])
    np.testing.assert_allclose(out["displacement"][0], [0.06, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(out["yaw"][4], 20 * DEG, atol=1e-5)


def test_rotating_sign_and_tolerance():
    finals = [pose(rotvec=(0.0, 0.0, a * DEG)) for a in (30, 8, -30, 75)]
    out = run("rotating", (40 * DEG, 0.0, 0.0), finals)
    # 30 deg of 40 requested: success; 8 deg: below 10; wrong sign; 75 deg: 35 deg off the request.
    np.testing.assert_array_equal(out["success"], [1, 0, 0, 0])
    np.testing.assert_allclose(out["yaw"], np.array([30, 8, -30, 75]) * DEG, atol=1e-5)
    out = run("rotating", (-40 * DEG, 0.0, 0.0), finals)
    np.testing.assert_array_equal(out["success"], [0, 0, 1, 0])


def test_rotating_rejects_toppled():
    out = run("rotating", (30 * DEG, 0.0, 0.0), [pose(rotvec=(25 * DEG, 0.0, 30 * DEG))])
    assert out["success"][0] == 0


def test_toppling_direction_and_yaw():
    # Tipping toward +x is a rotation about +y; the up axis moves toward +x.
    finals = [
        pose(rotvec=(0.0, 15 * DEG, 0.0)),  # toward +x: success
        pose(rotvec=(0.0, 8 * DEG, 0.0)),  # under 10 deg
        pose(rotvec=(-15 * DEG, 0.0, 0.0)),  # toward +y: 90 deg off
        pose(rotvec=(0.0, -15 * DEG, 0.0)),  # toward -x
    ]
    out = run("toppling", (1.0, 0.0, 0.0), finals)
    np.testing.assert_array_equal(out["success"], [1, 0, 0, 0])
    np.testing.assert_allclose(out["tilt"][0], 15 * DEG, atol=1e-5)
    np.testing.assert_allclose(out["tilt_direction"][0], [1.0, 0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(out["tilt_direction"][2], [0.0, 1.0, 0.0], atol=1e-5)
    # Toppled toward l but also turned about z beyond max_yaw.
    turned = Rotation.from_rotvec((0.0, 0.0, 20 * DEG)) * Rotation.from_rotvec((0.0, 15 * DEG, 0.0))
    out = run("toppling", (1.0, 0.0, 0.0), [[*START, *turned.as_quat()]])
    assert out["success"][0] == 0


def test_picking_rise_direction_steadiness():
    up = (0.0, 0.0, 1.0)
    finals = [
        pose((0.0, 0.0, 0.06)),  # rises 6 cm: success
        pose((0.0, 0.0, 0.04)),  # 4 cm
        pose((0.07, 0.0, 0.06)),  # 49 deg off vertical
        pose((0.0, 0.0, 0.06), (5 * DEG, 0.0, 0.0)),  # tilted 5 deg: steady at 10 deg
    ]
    out = run("picking-up", up, finals)
    np.testing.assert_array_equal(out["success"], [1, 0, 0, 1])
    out = run("picking-up", up, finals, steady_tilt=3 * DEG)  # the collection threshold
    np.testing.assert_array_equal(out["success"], [1, 0, 0, 0])


@pytest.mark.parametrize("task", ["pushing", "rotating", "toppling", "picking-up"])
def test_judge_motion_agrees_with_the_kernel_check(task):
    import torch

    from dualwarp.sim.success import judge_motion

    rng = np.random.default_rng(3)
    finals = [pose(rng.normal(0, 0.06, 3) * [1, 1, 1 if task == "picking-up" else 0], rng.normal(0, 0.25, 3))
              for _ in range(64)]
    l = {"rotating": (30 * DEG, 0.0, 0.0), "picking-up": (0.6, 0.0, 0.8)}.get(task, (0.0, 1.0, 0.0))
    out = run(task, l, finals)
    verdict = judge_motion(
        get_task(task).protocol(), torch.tensor([l] * 64, dtype=torch.float32),
        *(torch.from_numpy(out[k]) for k in ("displacement", "yaw", "tilt", "tilt_direction")),
    )
    np.testing.assert_array_equal(verdict.numpy(), out["success"].astype(bool))
    assert 0 < int(verdict.sum()) < 64 or task == "picking-up"

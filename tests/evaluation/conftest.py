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


def positives_store(root, catalog, split, positive, *, task="pushing", yaw_range=0.0, seed=0, points=64,
                    image_size=48, task_overrides=None):
    """A stored dataset of ``len(positive)`` trials on ``split`` of ``catalog``, the trials marked
    ``positive`` (a list of bools) positive, written as the collection writes them.

    The scenes are real (objects settled in the engine with start yaws uniform in
    [-yaw_range, yaw_range] [rad], random cameras, scans: ``SceneBatch.random_round``); the trials
    are not run: their contacts, rotations and task parameters (world frame, random horizontal unit
    vectors) are drawn and their outcomes set from ``positive``, so that a test of what reads the
    positives back pays for settling only.

    Returns:
        ``(path, data)``: the dataset directory and its :class:`ShardData` as written (CPU).
    """
    from dataclasses import asdict
    from types import SimpleNamespace

    from dualwarp.actions import ActionPair
    from dualwarp.data.store import InteractionStore
    from dualwarp.sensing.camera import CameraConfig
    from dualwarp.tasks import get_task
    from dualwarp.trials import SceneBatch
    from dualwarp.trials.collect import round_shard

    entries = list(catalog.assets(task, split))
    B = len(positive)
    spec = get_task(task)
    protocol = spec.collection_protocol(**(task_overrides or {}))
    camera = CameraConfig(width=image_size, height=image_size)
    scenes = SceneBatch(entries, task, B, config=protocol, solo=False, camera=camera, points=points,
                        device="cpu")
    g = torch.Generator().manual_seed(seed)
    obs = scenes.random_round(g, yaw_range=yaw_range)
    angle = torch.rand(B, generator=g) * 2 * torch.pi
    task_world = torch.stack([angle.cos(), angle.sin(), torch.zeros(B)], 1)
    base = obs.cloud.base_rotation
    eye = torch.eye(3).expand(B, 3, 3)
    flag = torch.tensor(positive, dtype=torch.bool)
    off = torch.zeros(B, dtype=torch.bool)
    outcome = SimpleNamespace(
        success=flag, solo1=off, solo2=off, positive=flag, valid=torch.ones(B, dtype=torch.bool),
        invalid_reason=torch.zeros(B, dtype=torch.int32), displacement=torch.zeros(B, 3), yaw=torch.zeros(B),
        tilt=torch.zeros(B), tilt_direction=torch.zeros(B, 3), final_pose=obs.pose)
    index1, index2 = torch.zeros(B, dtype=torch.int64), torch.ones(B, dtype=torch.int64)
    rows = torch.arange(B)
    world = obs.cloud.points_world
    pair = ActionPair(p1=world[rows, index1], R1=eye, p2=world[rows, index2], R2=eye, index1=index1,
                      index2=index2)
    data = round_shard(entries, obs.object_index, obs.cloud, obs.cameras, obs.pose,
                       task=spec.turn(task_world, base.transpose(1, 2)), task_world=task_world,
                       actions=pair, outcome=outcome).cpu()
    data.trials["trial_id"] = torch.arange(B, dtype=torch.int64)
    config = {"source": "test", "points": points, "split": split, "object_yaw_range": float(yaw_range),
              "camera": asdict(camera)}
    with InteractionStore.open_for_writing(root, task=task, config=config) as store:
        store.write_shard(data, round_index=0)
    return root, data

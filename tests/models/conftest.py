"""Shared settings and fixtures of the perception tests."""

from __future__ import annotations

import fcntl
import os
import pickle
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from dualwarp.models.networks import NetworkConfig
from dualwarp.models.pointnet2 import PointNet2Config
from dualwarp.models.synthetic import SyntheticPairDataset

# The test machines share two cores between several processes: torch's OpenMP threads then
# spin against each other and small ops get ~50x slower. One intra-op thread is fastest here.
torch.set_num_threads(1)

POINTS = 64


def small_network_config(task: str = "pushing", **backbone) -> NetworkConfig:
    """Paper-shaped networks with a narrow backbone and MLPs, for CPU tests on 64-point clouds."""
    backbone = {"npoints": (32, 16, 8, 4), **backbone}
    return NetworkConfig(task=task, backbone=PointNet2Config.small(**backbone), hidden_dim=64)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@dataclass
class TrainedRun:
    run_dir: Path
    train: SyntheticPairDataset
    val: SyntheticPairDataset
    network_config: NetworkConfig
    results: dict


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory) -> TrainedRun:
    """All four stages trained once on the synthetic rule (shared by the training and inference tests)."""
    # pytest-xdist runs the training and the inference tests in different processes: the first to
    # get here trains into the base directory they share, the others wait for it and load the run.
    shared = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        shared = shared.parent
    with open(shared / "perception_run.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = shared / "perception_run.pkl"
        if done.exists():
            return pickle.loads(done.read_bytes())
        run = _train_run(shared / "perception_run")
        done.write_bytes(pickle.dumps(run))
        return run


def _train_run(run_dir: Path) -> TrainedRun:
    from dualwarp.models.training import (
        M1AffordanceConfig,
        M1CriticProposalConfig,
        M2AffordanceConfig,
        M2CriticProposalConfig,
        train_perception,
    )

    train = SyntheticPairDataset(1536, num_clouds=16, num_points=POINTS, seed=1)
    val = SyntheticPairDataset(256, num_clouds=8, num_points=POINTS, seed=2)  # held-out clouds
    nc = small_network_config()
    common = dict(lr=3e-3, log_every=8, val_batches=4, tensorboard=False)
    configs = {
        "c2p2": M2CriticProposalConfig(epochs=4, val_every=64, **common),
        "a2": M2AffordanceConfig(epochs=2, val_every=48, proposals=16, **common),
        "c1p1": M1CriticProposalConfig(epochs=2, val_every=48, top_points=4, proposals=8, **common),
        "a1": M1AffordanceConfig(epochs=1, val_every=24, proposals=16, **common),
    }
    torch.manual_seed(0)
    run_dir.mkdir(parents=True, exist_ok=True)
    results = train_perception(run_dir, train, val_dataset=val, network_config=nc, configs=configs,
                               device="cpu", progress=False)
    return TrainedRun(run_dir, train, val, nc, results)

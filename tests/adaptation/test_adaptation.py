"""Collaborative adaptation on the real engine (CPU, tiny): rounds run, resume, and load as a run."""

from __future__ import annotations

import json

import pytest
import torch

from dualwarp.adaptation import AdaptationConfig, adapt, adaptation_rounds_done
from dualwarp.models.inference import load_perception
from dualwarp.models.networks import NetworkConfig
from dualwarp.models.pointnet2 import PointNet2Config
from dualwarp.models.synthetic import SyntheticPairDataset
from dualwarp.models.training import default_stage_config, train_perception
from tests.evaluation.conftest import eval_catalog
from tests.models.test_loop import check_common_checkpoint

torch.set_num_threads(1)

FAST = dict(object_settle_steps=40, hold_steps=20, approach_speed=1.5)
PROPOSAL = dict(first_points=2, first_proposals=3, first_actions=2, second_points=2, second_proposals=3)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("adapt")
    nc = NetworkConfig(task="pushing", backbone=PointNet2Config.small(npoints=(32, 16, 8, 4)), hidden_dim=32)
    data = SyntheticPairDataset(64, num_clouds=4, num_points=64, seed=1)
    common = dict(max_steps=2, batch_size=16, tensorboard=False)
    configs = {"c2p2": default_stage_config("c2p2", **common),
               "a2": default_stage_config("a2", proposals=2, **common),
               "c1p1": default_stage_config("c1p1", top_points=2, proposals=2, **common),
               "a1": default_stage_config("a1", proposals=2, **common)}
    with pytest.warns(UserWarning, match="no validation set"):
        train_perception(root / "train", data, network_config=nc, configs=configs, device="cpu",
                         progress=False)
    return root, eval_catalog(root / "assets")


def test_rounds_update_the_networks_and_resume(trained):
    root, catalog = trained
    cfg = AdaptationConfig(rounds=1, states_per_round=2, points=64, image_size=48, c2_steps=2, distil_steps=1,
                           batch_size=4, lr=1e-2, a2_proposals=2, c1_top_points=2, c1_proposals=2,
                           a1_proposals=2, proposal=PROPOSAL, task_overrides=FAST)
    out = root / "adapt"
    s1 = adapt(root / "train", out, task="pushing", config=cfg, catalog=catalog, device="cpu", progress=False)
    assert s1.rounds_done == 1 and s1.rounds_run == 1 and adaptation_rounds_done(out) == 1
    # the adaptation state and the exported stages are checkpoints of the one format
    state = check_common_checkpoint(out / "state.pt", "adaptation")
    assert state["step"] == 1 and state["done"] and set(state["networks"]) == {"all"}
    assert state["rng"] is not None
    assert check_common_checkpoint(out / "a1" / "last.pt", "perception")["adaptation_rounds"] == 1
    before = load_perception(root / "train")
    after = load_perception(out)  # loads as a training run ("Ours")
    for name in ("c2", "a2", "c1", "a1"):
        changed = any(not torch.equal(a, b) for a, b in zip(before.network(name).state_dict().values(),
                                                             after.network(name).state_dict().values()))
        assert changed, f"{name} was not updated by the round"
    buf = torch.load(out / "rounds" / "round_0000.pt", weights_only=True)
    assert buf["pcs"].shape[1:] == (64, 3) and buf["success"].shape[0] == buf["pcs"].shape[0] <= 2
    rows = torch.arange(buf["pcs"].shape[0])
    assert torch.equal(buf["pcs"][rows, buf["p1_index"]], buf["p1"])  # proposals are scan points
    # Resume: one more round only; a finished adaptation runs nothing.
    s2 = adapt(root / "train", out, task="pushing", config=AdaptationConfig(rounds=2), catalog=catalog,
               device="cpu", progress=False)
    assert s2.rounds_done == 2 and s2.rounds_run == 1 and len(s2.proposal_positive_rate) == 2
    s3 = adapt(root / "train", out, task="pushing", config=AdaptationConfig(rounds=2), catalog=catalog,
               device="cpu", progress=False)
    assert s3.rounds_run == 0
    log = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [x["round"] for x in log] == [0, 1] and log[1]["buffer"] >= log[0]["buffer"]


def test_wrong_task_is_refused(trained):
    root, catalog = trained
    with pytest.raises(Exception, match="not 'rotating'"):
        adapt(root / "train", root / "bad", task="rotating", catalog=catalog, device="cpu", progress=False)

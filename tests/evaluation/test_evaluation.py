"""Evaluation: same configurations for every method, reproducible for a seed, tables written."""

from __future__ import annotations

import csv
import json

import pytest
import torch

from dualwarp.evaluation.methods import HeuristicMethod, RandomMethod, build_methods
from dualwarp.evaluation.protocol import EvaluationConfig, evaluate, make_configurations
from dualwarp.evaluation.report import PAPER_TABLE, load_result, write_results

# Tiny and fast: a shorter settle, approach and hold than the protocol's (CPU test only).
FAST = dict(object_settle_steps=40, hold_steps=20, approach_speed=1.5)
CFG = dict(configurations=2, trials=1, batch=2, points=64, image_size=48, task_overrides=FAST)


class _Recorder:
    """Wraps a method and records the observations it was shown."""

    def __init__(self, inner, name):
        self.inner, self.name, self.seen, self.actions = inner, name, [], []

    def propose(self, obs, *, generator):
        act = self.inner.propose(obs, generator=generator)
        self.seen.append((obs.points.clone(), obs.task_world.clone(), obs.pose.clone()))
        self.actions.append(torch.cat([act.p1, act.p2, act.R1.flatten(1), act.R2.flatten(1)], 1))
        return act


def test_configurations_are_seeded():
    a = make_configurations("pushing", 3, 10, seed=5, split_index=0)
    b = make_configurations("pushing", 3, 10, seed=5, split_index=0)
    c = make_configurations("pushing", 3, 10, seed=6, split_index=0)
    for f in ("object_index", "azimuth", "elevation", "task_world"):
        assert torch.equal(getattr(a, f), getattr(b, f))
    assert not torch.equal(a.azimuth, c.azimuth)
    assert torch.allclose(a.task_world.norm(dim=1), torch.ones(10)) and (a.task_world[:, 2] == 0).all()


@pytest.fixture(scope="module")
def evaluated(tiny_catalog):
    methods = [_Recorder(RandomMethod(), "Random"), _Recorder(HeuristicMethod(), "Heuristic")]
    result = evaluate("pushing", methods, catalog=tiny_catalog, config=EvaluationConfig(seed=3, **CFG),
                      device="cpu", progress=False)
    return result, methods


def test_every_method_sees_the_same_configurations(evaluated):
    result, (rnd, heu) = evaluated
    assert len(rnd.seen) == len(heu.seen) == 2  # one batch per split
    for (pa, ta, qa), (pb, tb, qb) in zip(rnd.seen, heu.seen):
        assert torch.equal(pa, pb) and torch.equal(ta, tb) and torch.equal(qa, qb)
    assert set(result.success["Random"]) == {"test_shapes", "test_categories"}
    assert all(len(c) == 1 for c in result.success["Heuristic"]["test_shapes"])
    assert result.latency_ms["Random"] > 0


def test_evaluation_is_reproducible_for_a_seed(evaluated, tiny_catalog):
    result, first = evaluated
    methods = [_Recorder(RandomMethod(), "Random"), _Recorder(HeuristicMethod(), "Heuristic")]
    again = evaluate("pushing", methods, catalog=tiny_catalog,
                     config=EvaluationConfig(seed=3, splits=("test_shapes",), **CFG), device="cpu",
                     progress=False)
    for m in ("Random", "Heuristic"):
        assert again.success[m]["test_shapes"] == result.success[m]["test_shapes"]
        assert again.invalid[m]["test_shapes"] == result.invalid[m]["test_shapes"]
    for a, b in zip(first, methods):  # same scans and the same proposals on split 0
        assert torch.equal(a.seen[0][0], b.seen[0][0]) and torch.equal(a.actions[0], b.actions[0])
    assert not torch.equal(first[0].actions[0], first[1].actions[0])  # random differs from heuristic


def test_results_are_written(evaluated, tmp_path):
    result, _ = evaluated
    records = tmp_path / "records.jsonl"
    paths = write_results(result, tmp_path / "eval", records_path=records)
    md = paths["md"].read_text()
    assert "| Random |" in md and "| Heuristic |" in md
    assert f"{PAPER_TABLE['Random']['pushing']['test_shapes']:.2f}" in md
    rows = list(csv.DictReader(paths["csv"].open()))
    assert {(r["method"], r["split"]) for r in rows} == {
        (m, s) for m in ("Random", "Heuristic") for s in ("test_shapes", "test_categories")}
    for r in rows:
        rate = result.rate(r["method"], r["split"])
        assert float(r["sample_success_rate"]) == pytest.approx(rate, abs=0.01)
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    recs = [json.loads(line) for line in records.read_text().splitlines()]
    assert sum(r["name"] == "sample_success_rate" for r in recs) == 4
    assert load_result(paths["json"]).success == result.success


def test_bad_method_names_are_refused():
    with pytest.raises(ValueError, match="unknown method"):
        build_methods(["oracle"])
    with pytest.raises(ValueError, match="needs its checkpoint"):
        build_methods(["m-where2act"])


def test_latency_sweep_times_both_learnt_methods():
    from dualwarp.evaluation.latency import measure_latency
    from dualwarp.models.inference import ProposalConfig
    from dualwarp.models.networks import NetworkConfig
    from dualwarp.models.pointnet2 import PointNet2Config

    nc = NetworkConfig(backbone=PointNet2Config.small(npoints=(32, 16, 8, 4)), hidden_dim=16)
    pc = ProposalConfig(first_points=2, first_proposals=2, first_actions=1, second_points=2,
                        second_proposals=2)
    rows = measure_latency([32, 64], scans=1, repeats=1, network_config=nc, proposal_config=pc,
                           where2act_pairs_cap=32)
    assert [(r["method"], r["points"]) for r in rows] == [("Ours", 32), ("M-Where2Act", 32), ("Ours", 64)]
    assert all(r["latency_ms"] > 0 for r in rows)
    with pytest.raises(ValueError, match="fewer than the backbone"):
        measure_latency([16], network_config=nc)

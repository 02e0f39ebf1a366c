"""End to end on the real engine and scanner (CPU, tiny): one collection round, then the dataset."""

from __future__ import annotations

import pytest
import torch

from dualwarp.data.dataset import InteractionDataset
from dualwarp.data.store import InteractionStore
from dualwarp.sim.engine import asset_scale
from dualwarp.tasks import get_task
from dualwarp.trials.collect import EngineRoundSource, EngineSourceConfig, collect
from tests.tiny_catalog import TinyCatalog

REALISTIC = {"physics": "realistic"}
"""The physics of the counts pinned below (seeded rounds, written before the profiles)."""


def _tiny(root):
    """Two procedural boxes to train on."""
    return TinyCatalog(root, (("box", 0, "train"), ("box", 1, "train")), title=True)


def _rotate_z(v: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    return torch.stack(
        [c[:, 0] * v[:, 0] - s[:, 0] * v[:, 1], s[:, 0] * v[:, 0] + c[:, 0] * v[:, 1], v[:, 2]], -1
    )


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    root = tmp_path_factory.mktemp("engine")
    catalog = _tiny(root / "assets")
    config = EngineSourceConfig(pairs_per_round=4, points=128, image_size=64)
    source = EngineRoundSource("pushing", config=config, catalog=catalog, device="cpu")
    summary = collect(source, root / "data", positives=1000, seed=0, max_seconds=1e-3, progress=False)
    return root / "data", summary, catalog


def test_one_round_is_a_consistent_shard(collected):
    out, summary, catalog = collected
    assert summary.rounds == 1 and not summary.complete
    store = InteractionStore(out, task="pushing", verify="checksum")
    store.verify()
    data = store.read_all()
    tr, sc = data.trials, data.scenes
    T = data.trial_count
    assert T == 4 and data.scene_count == 4  # one scan per trial (every camera sees its object)
    assert set(data.assets) <= {e.name for e in catalog.entries} and set(data.categories) == {"Box"}
    # Contact points are cloud points, in both frames.
    rows = torch.arange(T)
    pts = sc["points"][tr["scene"]]
    assert torch.equal(pts[rows, tr["p1_index"]], tr["p1"]) and torch.equal(
        pts[rows, tr["p2_index"]], tr["p2"]
    )
    assert (tr["p1_index"] != tr["p2_index"]).all()
    yaw, origin = sc["cambase_yaw"][tr["scene"]], sc["cambase_origin"][tr["scene"]]
    for k in ("p1", "p2"):
        torch.testing.assert_close(_rotate_z(tr[k], yaw) + origin, tr[k + "_world"], atol=1e-5, rtol=0)
    for k in ("R1", "R2"):
        for half in (slice(0, 3), slice(3, 6)):
            torch.testing.assert_close(
                _rotate_z(tr[k][:, half], yaw), tr[k + "_world"][:, half], atol=1e-5, rtol=0
            )
        a, f = tr[k][:, :3], tr[k][:, 3:]
        torch.testing.assert_close(a.norm(dim=-1), torch.ones(T))
        torch.testing.assert_close((a * f).sum(-1), torch.zeros(T), atol=1e-5, rtol=0)
    torch.testing.assert_close(_rotate_z(tr["task"], yaw), tr["task_world"], atol=1e-5, rtol=0)
    # The approach points into the surface at each contact point (hemisphere above the tangent plane).
    nrm = sc["normals"][tr["scene"]]
    assert ((tr["R1"][:, :3] * nrm[rows, tr["p1_index"]]).sum(-1) < 0).all()
    # Every scan point lies on the object: in the world, above the ground, inside its resting box.
    world = _rotate_z(pts.reshape(-1, 3), yaw.repeat_interleave(128)) + origin.repeat_interleave(128, 0)
    assert float(world[:, 2].min()) > -2e-3
    pose = sc["object_pose"][tr["scene"]].repeat_interleave(128, 0)
    q, w = -pose[:, 3:6], pose[:, 6:7]  # inverse rotation
    v = world - pose[:, :3]
    t = 2.0 * torch.linalg.cross(q, v, dim=-1)
    local = v + w * t + torch.linalg.cross(q, t, dim=-1)
    # the catalog's extents are the assets' real sizes; the engine scales each under the profile
    profile = get_task("pushing").physics_profile(get_task("pushing").protocol().physics)
    extents = {e.name: torch.tensor(e.extents, dtype=torch.float32) * asset_scale(e.path, profile)
               for e in catalog.entries}
    ext = torch.stack([extents[data.assets[i]] for i in tr["scene"].tolist()]).repeat_interleave(128, 0)
    lo = torch.cat([-ext[:, :2] / 2, torch.zeros(len(ext), 1)], dim=1) - 2e-3
    hi = torch.cat([ext[:, :2] / 2, ext[:, 2:]], dim=1) + 2e-3
    assert ((local >= lo) & (local <= hi)).all()
    # Outcomes are consistent.
    pos = tr["positive"]
    assert torch.equal(pos, tr["valid"] & tr["success"] & ~tr["solo1"] & ~tr["solo2"])
    assert torch.equal(tr["valid"], tr["invalid_reason"] == 0)
    stats = store.stats()
    assert stats["Box"]["trials"] == 4 and stats["Box"]["positive"] == int(pos.sum())
    # Hindsight labels (the default): the task is the horizontal direction the pair moved the object.
    flat = tr["displacement"] * torch.tensor([1.0, 1.0, 0.0])
    moved = flat.norm(dim=1) > 1e-6
    assert moved.any()
    torch.testing.assert_close(tr["task_world"][moved], torch.nn.functional.normalize(flat[moved], dim=1),
                               atol=1e-5, rtol=0)


def test_spawn_retries_redraw_blocked_spawns(tmp_path, short_protocols):
    catalog = _tiny(tmp_path)
    blocked = {}
    for retries in (0, 4):
        config = EngineSourceConfig(pairs_per_round=16, points=128, image_size=64, spawn_retries=retries,
                                    task_overrides=REALISTIC)
        source = EngineRoundSource("pushing", config=config, catalog=catalog, device="cpu")
        data = source.run_round(0, 7).cpu()
        blocked[retries] = int(((data.trials["invalid_reason"] & 1) > 0).sum())
    assert blocked[0] >= 3 and blocked[4] == 0, blocked


def test_dataset_over_engine_data(collected):
    out, _, _ = collected
    ds = InteractionDataset(out, task="pushing")
    item = ds[0]
    assert item["pcs"].shape == (128, 3) and item["task"].shape == (3,)
    assert torch.equal(item["pcs"][item["p1_index"]], item["p1"])


def test_solo_window_is_checked_and_reaches_the_solo_thresholds(tmp_path):
    import math

    catalog = _tiny(tmp_path)
    with pytest.raises(ValueError, match="solo_direction_tolerance"):
        EngineRoundSource("pushing", config=EngineSourceConfig(solo_direction_tolerance=-1.0),
                          catalog=catalog, device="cpu")
    config = EngineSourceConfig(pairs_per_round=2, points=64, image_size=32,
                                solo_direction_tolerance=math.radians(5.0))
    source = EngineRoundSource("pushing", config=config, catalog=catalog, device="cpu")
    assert source.solo_task_config.direction_tolerance == pytest.approx(math.radians(5.0))
    assert source.task_config.direction_tolerance == pytest.approx(math.radians(30.0))
    assert source.config()["solo_direction_tolerance"] == pytest.approx(math.radians(5.0))


def test_solo_replays_of_pair_successes_only_give_the_same_verdicts(tmp_path, short_protocols):
    from dataclasses import replace

    catalog = _tiny(tmp_path)
    every = EngineSourceConfig(pairs_per_round=24, points=128, image_size=64, task_overrides=REALISTIC)
    a = EngineRoundSource("rotating", config=every, catalog=catalog, device="cpu").run_round(0, 7).trials
    paired = a["success"] & a["valid"]
    assert int(paired.sum()) == 5 and int(a["positive"].sum()) == 2  # seed 7: two of five pairs positive
    # Replays in batches of three: one full batch, then one of two padded to three.
    two_pass = replace(every, solo_replays="pair_successes", solo_check_trials=3)
    source = EngineRoundSource("rotating", config=two_pass, catalog=catalog, device="cpu")
    assert not source.engine.solo and source.check_engine.solo
    assert source.check_engine.trial_count == 3

    def no_second_settle(*args, **kwargs):
        raise AssertionError("the check engine settled again instead of taking the main engine's objects")

    source.check_engine.reset = no_second_settle
    b = source.run_round(0, 7).trials
    for name in ("success", "valid", "positive"):
        assert torch.equal(a[name], b[name]), name
    for name in ("solo1", "solo2"):
        assert torch.equal(a[name][paired], b[name][paired]), name
        assert not b[name][~paired].any(), name  # no replay ran for a failed pair
    torch.testing.assert_close(a["final_pose"][paired], b["final_pose"][paired], atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="solo_replays"):
        EngineRoundSource("rotating", config=replace(every, solo_replays="some"), catalog=catalog,
                          device="cpu")


def test_added_source_settings_are_fields_of_the_source_config():
    from dataclasses import fields

    from dualwarp.trials.collect import ADDED_CONFIG_KEYS, ADDED_SOURCE_SETTINGS

    assert set(ADDED_SOURCE_SETTINGS) <= {f.name for f in fields(EngineSourceConfig)}
    assert not set(ADDED_CONFIG_KEYS) & {f.name for f in fields(EngineSourceConfig)}
    assert EngineRoundSource.config_defaults() == {**ADDED_SOURCE_SETTINGS, **ADDED_CONFIG_KEYS}
    assert ADDED_CONFIG_KEYS["physics_profile"]["name"] == "realistic"


def test_the_manifest_records_the_physics_profile_the_trials_ran_under(collected):
    from dualwarp.data.store import InteractionStore
    from dualwarp.tasks import get_task

    out, _, _ = collected
    store = InteractionStore(out)
    assert store.physics_profile == get_task("pushing").physics_profile("released").as_dict()
    assert "physics" not in store.config["task_config"]  # named once, with its values


def _recording_first_spawn_check(source):
    """Wrap ``source.engine.spawn_clear`` so that the actions and verdict of its first call of each
    round (the first draws) are kept in the returned list."""
    calls = []
    clear = source.engine.spawn_clear

    def spawn_clear(actions):
        verdict = clear(actions)
        calls.append((actions, verdict.clone()))
        return verdict

    source.engine.spawn_clear = spawn_clear
    return calls


def _kept_rows(data):
    """The rows of a round that are kept blocked first draws: each lies just before its world's trial
    (the same scene)."""
    scene = data.trials["scene"]
    extra = torch.zeros(data.trial_count, dtype=torch.bool)
    extra[:-1] = scene[:-1] == scene[1:]
    return extra


def test_keep_spawn_contacts_stores_the_blocked_first_draws_unsimulated(tmp_path, short_protocols):
    from dualwarp.data.dataset import KIND_INVALID, BalancedSampler
    from dualwarp.data.store import InteractionStore
    from dualwarp.rotation import rotation_to_6d
    from dualwarp.sim.kernels import INVALID_SPAWN_CONTACT

    catalog = _tiny(tmp_path / "assets")
    base = dict(pairs_per_round=16, points=64, image_size=48, spawn_retries=4, task_overrides=REALISTIC)
    off = EngineRoundSource("rotating", config=EngineSourceConfig(**base), catalog=catalog,
                            device="cpu").run_round(0, 5).cpu()
    explicit = EngineSourceConfig(**base, keep_spawn_contacts=0.0)
    assert explicit == EngineSourceConfig(**base)  # 0: the default, the shard as before the setting
    source = EngineRoundSource("rotating", config=EngineSourceConfig(**base, keep_spawn_contacts=1.0),
                               catalog=catalog, device="cpu")
    calls = _recording_first_spawn_check(source)
    rounds = []
    for seed in (5, 8):
        start = len(calls)
        data = source.run_round(0, seed).cpu()
        actions, clear = calls[start]
        rounds.append(data)
        blocked = ~clear.cpu()  # every scan of the tiny boxes has two usable points
        extra = _kept_rows(data)
        # Every blocked first draw is stored, once, besides the trial of its world.
        assert int(blocked.sum()) >= 5 and int(extra.sum()) == int(blocked.sum())
        assert data.trial_count == 16 + int(blocked.sum()) and data.scene_count == 16
        t = {k: v[extra] for k, v in data.trials.items()}
        assert torch.equal(t["scene"], torch.nonzero(blocked).flatten())
        # Invalid, spawned in contact, no verdict and no motion, the object where it settled.
        assert not (t["valid"] | t["success"] | t["positive"] | t["solo1"] | t["solo2"]).any()
        assert (t["invalid_reason"] == int(INVALID_SPAWN_CONTACT)).all()
        for k in ("displacement", "yaw", "tilt", "tilt_direction"):
            assert not t[k].any(), k
        assert torch.equal(t["final_pose"], data.scenes["object_pose"][t["scene"]])
        # Their own actions (the first draws'), consistent in both frames.
        a = actions.take(torch.nonzero(blocked).flatten().to(actions.p1.device))
        torch.testing.assert_close(t["p1_world"], a.p1.cpu(), atol=1e-6, rtol=0)
        torch.testing.assert_close(t["p2_world"], a.p2.cpu(), atol=1e-6, rtol=0)
        torch.testing.assert_close(t["R1_world"], rotation_to_6d(a.R1).cpu(), atol=1e-6, rtol=0)
        torch.testing.assert_close(t["R2_world"], rotation_to_6d(a.R2).cpu(), atol=1e-6, rtol=0)
        pts = data.scenes["points"][t["scene"]]
        rows = torch.arange(int(extra.sum()))
        assert torch.equal(pts[rows, t["p1_index"]], t["p1"])
        assert torch.equal(pts[rows, t["p2_index"]], t["p2"])
        assert not torch.equal(t["R1_world"], data.trials["R1_world"][1:][extra[:-1]])  # not the re-draw's
    # The simulated trials are those of the round without the setting, bit for bit.
    first = rounds[0]
    for k, v in off.trials.items():
        assert torch.equal(first.trials[k][~_kept_rows(first)], v), k
    for k, v in off.scenes.items():
        assert torch.equal(first.scenes[k], v), k
    assert not (off.trials["invalid_reason"] != 0).any()  # so the invalid trials below are the kept draws
    # The dataset takes them as its invalid trials, and the balanced sampler's invalid share comes
    # from them (released proportions, no filling from other kinds).
    config = {**source.config(), "seed": 0, "keep_negatives": 1.0}
    with InteractionStore.open_for_writing(tmp_path / "data", task="rotating", config=config) as store:
        for r, data in enumerate(rounds):
            store.write_shard(data, round_index=r)
    ds = InteractionDataset(tmp_path / "data", task="rotating", exchange_grippers=True)
    spawned = (ds.trials["invalid_reason"] & int(INVALID_SPAWN_CONTACT)) != 0
    kept = torch.cat([_kept_rows(d) for d in rounds])  # the shards' trials, in order
    # invalid: the kept draws, and a simulated trial still blocked after its 4 re-draws (seed 8)
    assert spawned[kept].all() and int((spawned & ~kept).sum()) == 1
    assert torch.equal(ds.item_kind[: ds.trial_count] == KIND_INVALID, spawned)
    assert ds.kind_counts()["invalid"] == 2 * int(spawned.sum())
    positives = ds.kind_counts()["positive"]
    assert positives >= 4  # with the exchanged copies: an invalid share of round(0.2 * positives) >= 1
    sampler = BalancedSampler(ds, fill_shortfall=False)
    items = torch.tensor(list(sampler))
    invalid = items[ds.item_kind[items] == KIND_INVALID]
    assert invalid.numel() == round(0.2 * positives)
    assert spawned[ds.item_row[invalid]].all()


def test_keep_spawn_contacts_is_a_share_drawn_after_the_round(tmp_path, short_protocols):
    catalog = _tiny(tmp_path)
    base = dict(pairs_per_round=16, points=64, image_size=48, spawn_retries=4, task_overrides=REALISTIC)
    with pytest.raises(ValueError, match="keep_spawn_contacts"):
        EngineSourceConfig(**base, keep_spawn_contacts=1.5)
    source = EngineRoundSource("rotating", config=EngineSourceConfig(**base, keep_spawn_contacts=0.5),
                               catalog=catalog, device="cpu")
    calls = _recording_first_spawn_check(source)
    data = source.run_round(0, 8).cpu()
    blocked = ~calls[0][1].cpu()
    extra = _kept_rows(data)
    assert 0 < int(extra.sum()) < int(blocked.sum())  # seed 8: some of the 11 blocked first draws
    assert blocked[data.trials["scene"][extra]].all()


def test_a_dataset_of_before_keep_spawn_contacts_resumes(collected, tmp_path):
    import json
    import shutil

    from dualwarp.data.store import DatasetError, InteractionStore

    out, _, _ = collected
    old = tmp_path / "old"
    shutil.copytree(out, old)
    manifest = json.loads((old / "manifest.json").read_text())
    config = dict(manifest["config"])
    assert config["keep_spawn_contacts"] == 0.0
    del manifest["config"]["keep_spawn_contacts"]  # as written before the setting
    (old / "manifest.json").write_text(json.dumps(manifest))
    defaults = EngineRoundSource.config_defaults()
    with pytest.raises(DatasetError, match="keep_spawn_contacts: 0.0 in manifest vs 0.5"):
        InteractionStore.open_for_writing(old, task="pushing", config={**config, "keep_spawn_contacts": 0.5},
                                          defaults=defaults)
    with pytest.raises(DatasetError, match="keep_spawn_contacts"):  # the default is what lets it resume
        InteractionStore.open_for_writing(old, task="pushing", config=config)
    with InteractionStore.open_for_writing(old, task="pushing", config=config, defaults=defaults) as store:
        assert store.config["keep_spawn_contacts"] == 0.0 and store.next_round == 1
    assert json.loads((old / "manifest.json").read_text())["config"]["keep_spawn_contacts"] == 0.0

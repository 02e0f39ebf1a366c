"""Rollout recording and perception views, checked by reading the .rrd files back."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
import trimesh

from dualwarp.actions import ActionPair
from dualwarp.sim.engine import TrialEngine
from dualwarp.viz.recorder import RolloutRecorder
from tests.sim.conftest import box_variant, frame

rr = pytest.importorskip("rerun")

PUSH_X = frame((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))[None]
PUSH_L = torch.tensor([[1.0, 0.0, 0.0]])
"""Push along world +x."""
STRIDE = 50


def read_rrd(path) -> dict[str, list]:
    """Entity path -> record batches of its chunks (rerun 0.41's chunk reader)."""
    out: dict[str, list] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def column(batches, name) -> list:
    values = []
    for b in batches:
        if name in b.schema.names:
            values += b.column(name).to_pylist()
    return values


@pytest.fixture(scope="module")
def recorded():
    """One pushing trial on a box with both solo replays recorded every STRIDE steps."""
    rec = RolloutRecorder([0], stride=STRIDE, solo=True)
    from dualwarp.tasks import get_task

    engine = TrialEngine(  # the contact points suit the 1x hand of the "realistic" profile
        [box_variant(0.2, 0.4, 0.2)], task="pushing", trial_count=1, device="cpu", recorder=rec,
        config=get_task("pushing").protocol(physics="realistic"),
    )
    actions = ActionPair(
        torch.tensor([[-0.2, 0.24, 0.15]]),
        PUSH_X,
        torch.tensor([[-0.2, -0.24, 0.15]]),
        PUSH_X,
    )
    engine.reset(torch.zeros(1, dtype=torch.int64))
    out = engine.run(actions, PUSH_L)
    from dualwarp.viz.rollout import world_body_poses

    final = world_body_poses(engine, rec.world_index).clone()
    return engine, rec, actions, out, final


def test_recorded_frames_match_simulation(recorded):
    engine, rec, actions, out, final = recorded
    rnd = rec.rounds[-1]
    steps = [s for _, s in engine.run_phases]
    expected = 1 + sum(s // STRIDE for s in steps) + (1 if steps[-1] % STRIDE else 0)
    assert rec.frame_count == expected == rnd.body_q.shape[0] == len(rnd.times)
    assert rnd.roles == ["pair", "solo1", "solo2"]
    assert np.all(np.diff(rnd.times) > 0)
    assert rnd.times[-1] == pytest.approx(sum(steps) * engine.physics.dt)
    # Last frame = the engine's final state; frame 0's object = the settled start pose.
    assert torch.equal(rnd.body_q[-1], final)
    assert torch.allclose(rnd.body_q[0, :, 0], out.initial_pose.expand(3, 7))
    assert torch.equal(rnd.body_q[-1, 0, 0], out.final_pose[0])
    # The grippers move during the run, and the solo worlds' parked grippers are flagged.
    assert float((rnd.body_q[-1, 0, 1, :3] - rnd.body_q[0, 0, 1, :3]).norm()) > 0.05
    assert rnd.active.tolist() == [[True, True], [True, False], [False, True]]


def test_recording_does_not_change_the_outcome(recorded):
    engine, rec, actions, out, _ = recorded
    engine.set_recorder(None)
    try:
        engine.reset(torch.zeros(1, dtype=torch.int64))
        plain = engine.run(actions, PUSH_L)
    finally:
        engine.set_recorder(rec)
    for name in ("success", "solo1", "solo2", "valid", "final_pose", "displacement"):
        assert torch.equal(getattr(plain, name), getattr(out, name)), name


def test_switching_recording_off_and_on_keeps_its_captured_graphs(recorded):
    engine, rec, *_ = recorded
    plain, with_rec = ("approach", None), ("approach", engine._recorder_key(rec))
    engine._graphs = {plain: "plain graph", with_rec: "recording graph"}  # stand-ins for CUDA graphs
    try:
        engine.set_recorder(None)
        engine.set_recorder(rec)
        assert set(engine._graphs) == {plain, with_rec}
        engine.set_recorder(RolloutRecorder([0], stride=STRIDE, solo=True))
        assert set(engine._graphs) == {plain}
    finally:
        engine.set_recorder(rec)
        engine._graphs = {}


def test_rrd_holds_entities_frames_and_simulated_poses(recorded, tmp_path):
    from dualwarp.viz.output import close_recording, open_recording
    from dualwarp.viz.rollout import BODY_NAMES, log_rollout

    engine, rec, actions, out, final = recorded
    rnd = rec.rounds[-1]
    box = trimesh.creation.box(
        (0.4, 0.8, 0.4), transform=trimesh.transformations.translation_matrix((0, 0, 0.2))
    )
    path = tmp_path / "rollout.rrd"
    stream = open_recording("test_rollout", out=path)
    paths = log_rollout(stream, rnd, meshes=[box], gripper=engine.gripper)
    close_recording(stream)
    data = read_rrd(path)
    assert paths == ["rollout/trial_0/pair", "rollout/trial_0/solo1", "rollout/trial_0/solo2"]
    for sub in ("object/mesh", "contacts", "approach", "finger_axis", "task", "outcome", "gripper1/palm/box"):
        assert f"/rollout/trial_0/pair/{sub}" in data, sub
    assert "/rollout/trial_0/solo2/gripper1/palm" not in data  # parked gripper of the solo-2 world
    text = "\n".join(column(data["/rollout/trial_0/pair/outcome"], "TextDocument:text")[0])
    assert f"pair success: **{bool(out.success[0])}**" in text
    assert "invalid reason: none" in text
    for r, root in enumerate(paths):
        for b, name in enumerate(BODY_NAMES):
            batches = data.get(f"/{root}/{name}")
            if batches is None:
                continue
            times = np.array([t.total_seconds() for t in column(batches, "sim_time")])
            trans = np.array(column(batches, "Transform3D:translation")).reshape(len(times), 3)
            quat = np.array(column(batches, "Transform3D:quaternion")).reshape(len(times), 4)
            assert len(times) == rec.frame_count
            order = np.argsort(times)
            np.testing.assert_allclose(times[order], rnd.times, atol=1e-6)
            logged = np.concatenate([trans[order], quat[order]], axis=1)
            np.testing.assert_allclose(logged, rnd.body_q[:, r, b].double().numpy(), rtol=0, atol=1e-6)
            np.testing.assert_allclose(logged[-1], final[r, b].double().numpy(), rtol=0, atol=1e-6)


def test_recorder_rejects_bad_settings():
    engine_stub = type("E", (), {"trial_count": 2, "solo": False})()
    with pytest.raises(ValueError, match="stride"):
        RolloutRecorder([0], stride=0)
    with pytest.raises(ValueError, match="trial index 2"):
        RolloutRecorder([2]).attach(engine_stub)
    with pytest.raises(ValueError, match="solo=True"):
        RolloutRecorder([0], solo=True).attach(engine_stub)


def _lut_entries(batches) -> np.ndarray:
    """The viridis LUT entry (0..255) of each logged point colour."""
    from matplotlib import colormaps

    lut = (colormaps["viridis"].resampled(256)(np.arange(256))[:, :3] * 255.0).round()
    logged = np.array(column(batches, "Points3D:colors")[0], dtype=np.uint32)
    rgb = np.stack([(logged >> 24) & 255, (logged >> 16) & 255, (logged >> 8) & 255], axis=1).astype(float)
    return np.argmin(((rgb[:, None, :] - lut[None]) ** 2).sum(-1), axis=1)


def test_heatmap_colours_follow_scores_on_a_fixed_scale(tmp_path):
    from dualwarp.models.inference import ProposalConfig
    from dualwarp.models.networks import PerceptionNetworks
    from dualwarp.viz.output import close_recording, open_recording
    from dualwarp.viz.perception import log_perception_snapshot
    from tests.models.conftest import small_network_config

    torch.manual_seed(0)
    nets = PerceptionNetworks(small_network_config("pushing"))
    pcs = torch.rand(64, 3) * 0.3 - 0.15
    path = tmp_path / "heat.rrd"
    stream = open_recording("test_heat", out=path)
    cfg = ProposalConfig(
        first_points=2, first_proposals=4, first_actions=2, second_points=2, second_proposals=4
    )
    task = torch.tensor([1.0, 0.0, 0.0])
    maps = log_perception_snapshot(stream, nets, pcs, task, proposal_config=cfg)
    # The opt-in relative scale, for looking for structure: each map stretched over its own range.
    rel = log_perception_snapshot(stream, nets, pcs, task, proposals=False, prefix="rel", relative=True,
                                  blueprint=False)
    close_recording(stream)
    data = read_rrd(path)
    for sub in (
        "a1/cloud",
        "a2/cloud",
        "c1/cloud",
        "c2/cloud",
        "a2/u1/approach",
        "proposal/u1/approach",
        "proposal/u2/approach",
        "proposal/u2/finger_axis",
    ):
        assert f"/perception/{sub}" in data, sub
    assert column(data["/perception/proposal/u2/contact"], "Points3D:labels")[0] == ["u2"]
    for view in ("a1", "a2", "c1", "c2"):
        scores = getattr(maps, view).numpy().astype(np.float64)
        assert scores.max() > scores.min()  # an untrained network still varies over the points
        stored = np.array(column(data[f"/perception/{view}/scores"], "score")[0], dtype=np.float64)
        np.testing.assert_allclose(stored, scores, atol=1e-6)
        # Default: the fixed [0, 1] scale, so the LUT entry is the score itself.
        entry = _lut_entries(data[f"/perception/{view}/cloud"])
        assert np.abs(entry - np.clip((scores * 255).round(), 0, 255)).max() <= 1
        scale = column(data[f"/perception/{view}/scale"], "TextDocument:text")[0]
        scale = scale if isinstance(scale, str) else "".join(scale)
        assert "[0.000, 1.000] (fixed)" in scale and f"{scores.min():.3f} .. {scores.max():.3f}" in scale
        # relative=True: the colours rank the points as the scores do, over the whole colormap.
        scores = getattr(rel, view).numpy().astype(np.float64)
        entry = _lut_entries(data[f"/rel/{view}/cloud"])
        expected = np.clip(((scores - scores.min()) / (scores.max() - scores.min()) * 255).round(), 0, 255)
        assert np.abs(entry - expected).max() <= 1
        order = np.argsort(scores, kind="stable")
        assert np.all(np.diff(entry[order]) >= 0)
        assert entry[order[-1]] - entry[order[0]] >= 250


def _synthetic_maps(proposal: bool = True):
    from dualwarp.viz.perception import PerceptionMaps

    g = torch.Generator().manual_seed(0)
    n = 200
    pts = torch.rand(n, 3, generator=g) * 0.4 - 0.2
    near_half = {k: 0.49 + 0.02 * torch.rand(n, generator=g) for k in ("a1", "a2", "c1", "c2")}
    eye = torch.eye(3)
    pr = {"p1": pts[0], "R1": eye, "p2": pts[1], "R2": eye, "score": 0.5, "first_score": 0.5}
    return PerceptionMaps(points=pts, task=torch.tensor([1.0, 0.0, 0.0]), p1=pts[0], R1=eye, R=eye,
                          proposal=pr if proposal else None, **near_half)


def test_heatmap_png_uses_a_fixed_scale_and_shows_the_contacts(tmp_path):
    import matplotlib.pyplot as plt
    from matplotlib import colormaps
    from matplotlib.collections import PathCollection

    from dualwarp.viz.render import heatmaps_figure, render_heatmaps_png

    maps = _synthetic_maps()
    fig = heatmaps_figure(maps, title="UNTRAINED")
    try:
        axes3d = [ax for ax in fig.axes if ax.name == "3d"]
        assert len(axes3d) == 5
        s = maps.a1.numpy()
        lut = colormaps["viridis"].resampled(256)
        # the colours given (Path3DCollection.get_facecolor sorts them by depth for drawing)
        cloud = PathCollection.get_facecolor(axes3d[0].collections[0])[:, :3]
        # 0.49..0.51 on the fixed scale: all within a few LUT entries of the middle, not stretched
        np.testing.assert_allclose(cloud, lut(np.clip(s, 0, 1))[:, :3], atol=2.5 / 255)
        assert np.ptp(cloud, axis=0).max() < 0.05
        assert f"this map: {s.min():.3f} .. {s.max():.3f}" in axes3d[0].get_title()
        colorbar = [ax for ax in fig.axes if ax.name != "3d"]
        assert len(colorbar) == 1 and "fixed scale 0 to 1" in colorbar[0].get_ylabel()
        assert tuple(colorbar[0].get_ylim()) == (0.0, 1.0)
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        assert labels[:2] == ["u1: gripper 1 contact", "u2: gripper 2 contact"]
        # the proposal panel: both contacts as large outlined markers drawn above the grey cloud
        marks = axes3d[4].collections[1:]
        assert len(marks) >= 2
        big = [c for c in marks if isinstance(c, PathCollection) and c.get_sizes()[0] >= 100]
        assert len(big) == 2 and all(c.get_zorder() > axes3d[4].collections[0].get_zorder() for c in big)
        assert all(np.allclose(c.get_edgecolor()[0][:3], 0.0) for c in big)
    finally:
        plt.close(fig)
    out = render_heatmaps_png(_synthetic_maps(proposal=False), tmp_path / "h.png", title="UNTRAINED")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_output_options_are_checked(tmp_path):
    from dualwarp.viz.output import open_recording

    with pytest.raises(ValueError, match="choose one output"):
        open_recording("x", spawn=True, connect="rerun+http://127.0.0.1:1/proxy")
    with pytest.raises(ValueError, match=r"\.rrd"):
        open_recording("x", out=tmp_path / "a.txt")


def test_missing_rerun_gives_a_clear_message_and_recording_needs_none():
    code = (
        "import sys; sys.modules['rerun'] = None\n"
        "import dualwarp.viz.recorder, dualwarp.sim.engine, dualwarp.trials.collect\n"
        "from dualwarp.viz.output import RerunMissing, require_rerun\n"
        "try:\n    require_rerun()\nexcept RerunMissing as e:\n    print('MSG', e)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "MSG" in res.stdout and "pip install" in res.stdout


def test_cli_reports_bad_scan_clearly(tmp_path, capsys):
    from dualwarp.cli.viz import main

    missing = tmp_path / "none.npy"
    code = main(
        [
            "affordance",
            "--untrained",
            "--scan",
            str(missing),
            "--task",
            "1,0,0",
            "--out",
            str(tmp_path / "h.rrd"),
        ]
    )
    assert code == 2
    assert "scan file not found" in capsys.readouterr().err


def test_periodic_snapshots_go_on_the_train_step_timeline(tmp_path):
    from dualwarp.models.networks import PerceptionNetworks
    from dualwarp.viz.output import close_recording, open_recording
    from dualwarp.viz.perception import log_perception_snapshot
    from tests.models.conftest import small_network_config

    torch.manual_seed(1)
    nets = PerceptionNetworks(small_network_config("rotating"))
    pcs = torch.rand(64, 3) * 0.3 - 0.15
    path = tmp_path / "train.rrd"
    stream = open_recording("test_train", out=path)
    for epoch in (0, 5):
        log_perception_snapshot(
            stream, nets, pcs, torch.tensor([0.5]), proposals=False, step=epoch, blueprint=epoch == 0
        )
    close_recording(stream)
    data = read_rrd(path)
    assert sorted(column(data["/perception/c2/cloud"], "train_step")) == [0, 5]
    assert "/perception/proposal/cloud" not in data
    with pytest.raises(ValueError, match="task must have 1 values"):
        log_perception_snapshot(stream, nets, pcs, torch.tensor([1.0, 0.0, 0.0]), proposals=False)


def _box_mesh():
    return trimesh.creation.box(
        (0.4, 0.8, 0.4), transform=trimesh.transformations.translation_matrix((0, 0, 0.2))
    )


def test_png_render_of_a_recorded_rollout(recorded, tmp_path):
    from dualwarp.viz.render import render_rollout_png

    engine, rec, *_ = recorded
    out = render_rollout_png(
        rec.rounds[-1], tmp_path / "r.png", meshes=[_box_mesh()], frames=2, gripper=engine.gripper
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="world 5"):
        render_rollout_png(rec.rounds[-1], tmp_path / "bad.png", world=5)


def _texts(fig) -> str:
    return "\n".join(t.get_text() for ax in fig.axes for t in ax.texts) + "\n" + fig._suptitle.get_text()


def test_rollout_picture_shows_the_pair_and_both_solo_replays(recorded):
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgb
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from dualwarp.viz.render import rollout_figure, trial_rows
    from dualwarp.viz.rollout import GRIPPER_COLORS

    engine, rec, *_ = recorded
    rnd = rec.rounds[-1].to("cpu")
    assert trial_rows(rnd, 2) == trial_rows(rnd, 0) == [0, 1, 2]  # any world of the trial: its three
    fig = rollout_figure(rnd, meshes=[_box_mesh()], world=0, frames=2, gripper=engine.gripper)
    try:
        axes = fig.axes
        assert len(axes) == 3 * 3  # rows pair, solo1, solo2; columns 2 frames + the top view
        text = _texts(fig)
        for label in ("pair: both grippers", "solo 1: gripper 1 alone", "solo 2: gripper 2 alone"):
            assert label.replace(" ", "~") in text
        assert f"gripper 1 alone {bool(rnd.outcome['solo1'][0])}" in text
        red, blue = (tuple(np.asarray(c) / 255.0) for c in GRIPPER_COLORS)
        for row, wanted in enumerate(((red, blue), (red,), (blue,))):
            ax = axes[row * 3 + 1]  # the second frame of the row (3D)
            polys = [c for c in ax.collections if isinstance(c, Poly3DCollection)]
            mesh, grippers = polys[0], polys[1:]
            got = tuple(tuple(np.round(g.get_facecolor()[0][:3], 4)) for g in grippers)
            assert got == tuple(tuple(np.round(w, 4)) for w in wanted)  # a solo world: its gripper only
            assert mesh.get_facecolor()[0][3] < 0.5  # translucent object ...
            assert all(g.get_zorder() > mesh.get_zorder() for g in grippers)  # ... grippers drawn over it
            top = axes[row * 3 + 2]
            assert top.name != "3d"
            path = next(line for line in top.lines if line.get_marker() == ".")  # the object's path
            xy = np.stack(path.get_data(), axis=1)
            assert xy.shape[0] == rnd.body_q.shape[0]
            moved = rnd.body_q[-1, row, 0, :2] - rnd.body_q[0, row, 0, :2]
            np.testing.assert_allclose(xy[-1] - xy[0], moved.double().numpy(), atol=5e-3)  # bbox centre
            assert [to_rgb(line.get_color()) for line in top.lines if line.get_linestyle() == ":"] == \
                [to_rgb(c) for c in wanted]  # the active grippers' paths
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        for want in ("gripper 1", "gripper 2", "object at start", "object path", "contact points", "task"):
            assert any(lab.startswith(want) for lab in labels), want
    finally:
        plt.close(fig)


def test_rollout_picture_without_solo_replays_says_so(recorded):
    import dataclasses

    import matplotlib.pyplot as plt

    from dualwarp.viz.render import rollout_figure

    rnd = recorded[1].rounds[-1].to("cpu")
    pair = [0]
    only = dataclasses.replace(
        rnd, trials=rnd.trials[pair], roles=["pair"], worlds=rnd.worlds[pair], body_q=rnd.body_q[:, pair],
        variant=rnd.variant[pair], active=rnd.active[pair], point=rnd.point[pair],
        rotation=rnd.rotation[pair], task_param=rnd.task_param[pair], initial_pose=rnd.initial_pose[pair],
        final_pose=rnd.final_pose[pair], outcome={k: v[pair] for k, v in rnd.outcome.items()},
    )
    fig = rollout_figure(only, meshes=None, world=0, frames=1)
    try:
        assert len(fig.axes) == 2 and "solo replays not recorded" in _texts(fig)
    finally:
        plt.close(fig)

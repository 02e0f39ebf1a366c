"""The shared training loop and the one checkpoint format (CPU, tiny)."""

from __future__ import annotations

import copy
import itertools
import math

import pytest
import torch
from torch import nn

from dualwarp.baselines.where2act import Where2ActTrainConfig, load_where2act, train_where2act
from dualwarp.models.checkpoint import (
    FORMAT,
    FORMAT_VERSION,
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
    stage_checkpoint_path,
)
from dualwarp.models.inference import load_perception
from dualwarp.models.loop import (
    CheckpointSpec,
    GraphedStep,
    TrainLoop,
    load_optimizer_state,
    make_adam,
    optimizer_state,
    optimizer_step,
    read_run_log,
    scheduler_state,
)
from dualwarp.models.pointnet2 import PointNet2Config
from dualwarp.models.synthetic import SyntheticPairDataset
from dualwarp.models.training import M2CriticProposalConfig, default_stage_config, train_stage
from dualwarp.rl.prior import (
    PriorTrainConfig,
    SingleGripperData,
    SingleGripperPrior,
    load_prior,
    save_prior,
    train_prior,
)

from .conftest import POINTS, small_network_config
from .test_training import SMALL_STAGE

TOTAL = 8


# ------------------------------------------------------------------ a toy user of the loop
def _toy(path, *, init_seed: int = 0, every: int = 3):
    """A linear model, Adam with a step decay, checkpoints every ``every`` steps."""
    torch.manual_seed(init_seed)
    model = nn.Linear(3, 1)
    opt = torch.optim.Adam(model.parameters(), lr=0.05)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=2, gamma=0.5)
    spec = CheckpointSpec(path, kind="perception", stage="toy", config={"lr": 0.05}, network_config={},
                          every=every, extra=lambda: {"note": "toy"})
    return TrainLoop({"net": model}, opt, sched, device="cpu", checkpoint=spec), model


def _batches(start: int):
    """Batches keyed by their step: a resumed run gets those the straight run got."""
    for step in itertools.count(start):
        yield torch.randn(4, 3, generator=torch.Generator().manual_seed(step))


def _loss(model, *, fail_at: int | None = None):
    def loss(x, step):
        if step == fail_at:
            raise KeyboardInterrupt(f"killed at step {step}")
        noise = torch.randn(x.shape[0], 1)  # the global RNG: resumption must restore it
        mse = (model(x) + 0.1 * noise - x.sum(1, keepdim=True)).pow(2).mean()
        return {"total": mse, "noise": noise.mean()}

    return loss


def _train_records(directory):
    return {r["step"]: {k: v for k, v in r.items() if k != "time"}
            for r in read_run_log(directory) if r["split"] == "train"}


def test_a_killed_run_resumes_bit_exactly(tmp_path):
    loop, model = _toy(tmp_path / "a" / "last.pt")
    straight = loop.run(_loss(model), _batches, TOTAL, log_dir=tmp_path / "a", log_every=2)
    assert (straight.step, straight.ran) == (TOTAL, TOTAL) and set(straight.train) == {"total", "noise", "lr"}
    # killed during step 6: the checkpoint of step 3 (every 3) is what is left, unfinished
    loop, model = _toy(tmp_path / "b" / "last.pt")
    with pytest.raises(KeyboardInterrupt):
        loop.run(_loss(model, fail_at=5), _batches, TOTAL, log_dir=tmp_path / "b", log_every=2)
    ckpt = load_checkpoint(tmp_path / "b" / "last.pt", kind="perception", stage="toy")
    assert ckpt["step"] == 3 and not ckpt["done"] and ckpt["note"] == "toy"
    # a new process: other initial weights, another global RNG state
    loop, model = _toy(tmp_path / "b" / "last.pt", init_seed=99)
    torch.rand(17)
    loop.resume(ckpt)
    resumed = loop.run(_loss(model), _batches, TOTAL, log_dir=tmp_path / "b", log_every=2)
    assert (resumed.step, resumed.ran) == (TOTAL, TOTAL - 3)
    assert resumed.last == straight.last and resumed.train == straight.train
    a = load_checkpoint(tmp_path / "a" / "last.pt")
    b = load_checkpoint(tmp_path / "b" / "last.pt")
    assert a["done"] and b["done"] and a["step"] == b["step"] == TOTAL
    for k, v in a["networks"]["net"].items():
        assert torch.equal(v, b["networks"]["net"][k]), k
    for p, q in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert all(torch.equal(p[k], q[k]) for k in p)
    assert a["scheduler"] == b["scheduler"] and torch.equal(a["rng"]["cpu"], b["rng"]["cpu"])
    assert a["last_losses"] == b["last_losses"] == straight.last
    # the log goes on after the resumption (its records before the kill stay); every window agrees
    ra, rb = _train_records(tmp_path / "a"), _train_records(tmp_path / "b")
    assert sorted(ra) == sorted(rb) == [2, 4, 6, 8]
    assert ra == rb  # step 4 too: the window of steps 3-4 straddles the checkpoint of step 3
    assert ra[8]["lr"] == pytest.approx(0.05 * 0.5**4)


def test_a_finished_run_is_not_run_again_and_sources_are_checked(tmp_path):
    path = tmp_path / "last.pt"
    loop, model = _toy(path)
    loop.run(_loss(model), _batches, TOTAL)
    before = path.stat().st_mtime_ns
    loop, model = _toy(path)
    loop.resume(load_checkpoint(path))
    assert loop.finished(TOTAL) and not loop.finished(TOTAL + 1)
    again = loop.run(_loss(model), _batches, TOTAL)
    assert (again.step, again.ran, again.last) == (TOTAL, 0, {}) and path.stat().st_mtime_ns == before
    # more steps continue a finished run; a plain iterable cannot start mid-way
    with pytest.raises(ValueError, match="needs a batch source that starts at a given step"):
        loop.run(_loss(model), _batches(0), TOTAL + 2)
    assert loop.run(_loss(model), _batches, TOTAL + 2).ran == 2
    # a source that runs dry before the end is an error, not a short run
    loop, model = _toy(tmp_path / "dry.pt")
    with pytest.raises(RuntimeError, match="ended at step 3 of 5"):
        loop.run(_loss(model), [torch.zeros(4, 3)] * 3, 5)
    # without a checkpoint the loop writes nothing
    loop = TrainLoop({"net": model}, torch.optim.SGD(model.parameters(), lr=0.1), device="cpu")
    res = loop.run(_loss(model), _batches(0), 3)
    assert res.step == 3 and math.isfinite(res.last["total"]) and not (tmp_path / "none").exists()


def test_the_log_has_window_means_and_tensorboard_events(tmp_path):
    pytest.importorskip("torch.utils.tensorboard")
    loop, model = _toy(tmp_path / "last.pt", every=100)
    terms = []

    def loss(x, step):
        out = _loss(model)(x, step)
        terms.append({k: float(v.detach()) for k, v in out.items()})
        return out

    loop.run(loss, _batches, 5, log_dir=tmp_path, tensorboard=True, log_every=2)
    rec = _train_records(tmp_path)
    assert sorted(rec) == [2, 4, 5]  # every 2 steps and the last
    assert rec[4]["total"] == pytest.approx((terms[2]["total"] + terms[3]["total"]) / 2)
    assert rec[5]["total"] == pytest.approx(terms[4]["total"])
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))


# ------------------------------------------------------------------ one format for every writer
def check_common_checkpoint(path, kind: str) -> dict:
    """Load ``path`` with the one reader, as ``kind``; check the common schema; return it."""
    ckpt = load_checkpoint(path, kind=kind)
    assert (ckpt["format"], ckpt["format_version"]) == (FORMAT, FORMAT_VERSION)
    assert ckpt["kind"] == kind and all(k in ckpt for k in (*REQUIRED_KEYS, *OPTIONAL_KEYS))
    assert isinstance(ckpt["config"], dict) and isinstance(ckpt["network_config"], dict) and ckpt["saved_at"]
    assert ckpt["networks"] and all(isinstance(sd, dict) and sd for sd in ckpt["networks"].values())
    other = "prior" if kind != "prior" else "where2act"
    with pytest.raises(CheckpointError, match=f"kind {kind!r}, expected {other!r}"):
        load_checkpoint(path, kind=other)
    return ckpt


def _trials(count: int = 6, points: int = 64) -> SingleGripperData:
    g = torch.Generator().manual_seed(0)
    normals = nn.functional.normalize(torch.randn(count, points, 3, generator=g), dim=-1)
    return SingleGripperData(points=torch.rand(count, points, 3, generator=g), normals=normals,
                             index=torch.randint(points, (count,), generator=g),
                             rot6d=torch.randn(count, 6, generator=g), label=torch.arange(count) % 2 == 0)


@pytest.mark.filterwarnings("ignore:stage .* no validation set")
def test_every_trainer_writes_the_one_checkpoint_format(tmp_path):
    data = SyntheticPairDataset(32, num_clouds=2, num_points=POINTS, seed=1)
    nc = small_network_config()
    # a perception stage
    cfg = M2CriticProposalConfig(epochs=1, batch_size=8, max_steps=2, tensorboard=False)
    res = train_stage("c2p2", tmp_path / "run", data, config=cfg, network_config=nc, device="cpu",
                      progress=False)
    ckpt = check_common_checkpoint(res.checkpoint, "perception")
    assert ckpt["stage"] == "c2p2" and ckpt["done"] and ckpt["step"] == 2
    assert ckpt["optimizer"] is not None and ckpt["rng"] is not None and set(ckpt["last_losses"]) >= {"total"}
    # the baseline
    w2a = train_where2act(data, tmp_path / "where2act" / "last.pt", network_config=nc,
                          config=Where2ActTrainConfig(steps=2, affordance_steps=1, batch_size=8, proposals=2))
    ckpt = check_common_checkpoint(w2a, "where2act")
    assert ckpt["done"] and ckpt["step"] == 3 and ckpt["optimizer"] is not None and ckpt["rng"] is not None
    assert [r["step"] for r in read_run_log(w2a.parent) if r["split"] == "train"] == [3]
    load_where2act(w2a)
    # the RL sampler's prior
    prior = SingleGripperPrior(PointNet2Config.small(npoints=(32, 16, 8, 4)), hidden_dim=8)
    stats = train_prior(prior, _trials(), config=PriorTrainConfig(critic_epochs=1, affordance_epochs=1,
                                                                  batch_size=3, affordance_points=4,
                                                                  affordance_orientations=2))
    path = save_prior(tmp_path / "prior.pt", prior, info=stats)
    ckpt = check_common_checkpoint(path, "prior")
    assert ckpt["done"] and ckpt["info"] == stats and set(ckpt["networks"]) == {"prior"}
    again = load_prior(path)
    assert all(torch.equal(v, again.state_dict()[k]) for k, v in prior.state_dict().items())
    # (collaborative adaptation's state.pt: tests/adaptation, with check_common_checkpoint)


def test_older_formats_still_load(tmp_path):
    data = SyntheticPairDataset(32, num_clouds=2, num_points=POINTS, seed=1)
    nc = small_network_config()
    run = tmp_path / "run"
    with pytest.warns(UserWarning, match="no validation set"):
        for stage, extra in SMALL_STAGE.items():
            cfg = default_stage_config(stage, epochs=1, batch_size=8, max_steps=1, tensorboard=False, **extra)
            train_stage(stage, run, data, config=cfg, network_config=nc, device="cpu", progress=False)
    new = load_perception(run)

    def as_v1(path, **drop):
        """Rewrite a checkpoint as the perception format v1 wrote it: no kind, no schema defaults."""
        d = torch.load(path, weights_only=True)
        d = {k: v for k, v in d.items() if k not in ("kind", *drop)}
        torch.save({**d, "format": "dualwarp.perception.stage", "format_version": 1}, path)

    for stage in ("c2p2", "a2", "c1p1", "a1"):
        as_v1(stage_checkpoint_path(run, stage))
    old = load_perception(run)
    assert all(torch.equal(v, old.state_dict()[k]) for k, v in new.state_dict().items())
    ckpt = load_checkpoint(stage_checkpoint_path(run, "c2p2"), kind="perception")
    assert ckpt["format"] == "dualwarp.perception.stage" and ckpt["kind"] == "perception"
    # v1 M-Where2Act checkpoints had no optimizer, RNG or scheduler
    w2a = train_where2act(data, tmp_path / "w2a.pt", network_config=nc,
                          config=Where2ActTrainConfig(steps=1, affordance_steps=1, batch_size=8, proposals=2))
    as_v1(w2a, optimizer=None, scheduler=None, rng=None)
    assert load_checkpoint(w2a)["kind"] == "where2act" and load_checkpoint(w2a)["optimizer"] is None
    load_where2act(w2a)
    # v1 priors: their own layout
    prior = SingleGripperPrior(PointNet2Config.small(npoints=(32, 16, 8, 4)), hidden_dim=8)
    torch.save({"format": "dualwarp.rl.prior", "version": 1, **prior.describe(),
                "state_dict": prior.state_dict(), "info": {"trials": 3}}, tmp_path / "prior.pt")
    again = load_prior(tmp_path / "prior.pt")
    assert all(torch.equal(v, again.state_dict()[k]) for k, v in prior.state_dict().items())
    assert load_checkpoint(tmp_path / "prior.pt", kind="prior")["info"] == {"trials": 3}
    # other versions of the old formats are refused
    torch.save({"format": "dualwarp.rl.prior", "version": 2, "state_dict": {}}, tmp_path / "v2.pt")
    with pytest.raises(CheckpointError, match="format version 2"):
        load_checkpoint(tmp_path / "v2.pt")
    # and a payload of the schema needs its keys to be written
    with pytest.raises(ValueError, match=r"lacks \['kind'\]"):
        save_checkpoint(tmp_path / "x.pt", {"stage": "a1", "config": {}, "network_config": {}, "networks": {},
                                            "step": 0})


def test_checkpoints_carry_the_physics_profile_and_older_ones_read_as_realistic(tmp_path):
    from dualwarp.tasks import get_task

    released = get_task("pushing").physics_profile("released").as_dict()
    torch.manual_seed(0)
    model = nn.Linear(3, 1)
    opt = torch.optim.Adam(model.parameters(), lr=0.05)
    spec = CheckpointSpec(tmp_path / "last.pt", kind="perception", stage="toy", config={}, network_config={},
                          physics_profile=released)
    loop = TrainLoop({"net": model}, opt, device="cpu", checkpoint=spec)
    loop.run(_loss(model), _batches, 2)
    assert load_checkpoint(spec.path)["physics_profile"] == released
    # a file written before the field: every such run simulated the "realistic" settings
    d = torch.load(spec.path, weights_only=True)
    del d["physics_profile"]
    torch.save(d, spec.path)
    assert load_checkpoint(spec.path)["physics_profile"]["name"] == "realistic"


# ------------------------------------------------------------------ Adam implementations, CUDA graphs
def _adam_run(opt, model, steps: int, *, start: int = 0, sched=None):
    for step in range(start, start + steps):
        x = torch.randn(4, 3, generator=torch.Generator().manual_seed(step))
        opt.zero_grad(set_to_none=True)
        (model(x) - x.sum(1, keepdim=True)).pow(2).mean().backward()
        opt.step()
        if sched is not None:
            sched.step()


def test_make_adam_is_torch_adam_off_cuda():
    model = nn.Linear(3, 1)
    for graph in (False, True):  # graph=True asks for nothing off CUDA
        opt = make_adam(model.parameters(), lr=0.05, weight_decay=1e-5, graph=graph)
        ref = torch.optim.Adam(model.parameters(), lr=0.05, weight_decay=1e-5)
        assert opt.param_groups[0].keys() == ref.param_groups[0].keys()
        assert {k: v for k, v in opt.param_groups[0].items() if k != "params"} == \
            {k: v for k, v in ref.param_groups[0].items() if k != "params"}
    with pytest.raises(ValueError, match="no parameters"):
        make_adam([], lr=0.1)


def test_optimizer_state_resumes_across_implementations():
    """A foreach/for-loop Adam's checkpoint resumes into a fused one with a tensor lr (what a CUDA
    graph run builds) and back: the implementation and the lr tensor stay, the state carries over."""
    torch.manual_seed(0)
    model = nn.Linear(3, 1)
    twin = nn.Linear(3, 1)
    twin.load_state_dict(model.state_dict())
    plain = torch.optim.Adam(model.parameters(), lr=2**-6)
    plain_sched = torch.optim.lr_scheduler.StepLR(plain, step_size=2, gamma=0.5)
    _adam_run(plain, model, 3, sched=plain_sched)
    # deep copies: as from a checkpoint file (a state dict shares the optimizer's tensors)
    saved, saved_sched = copy.deepcopy(optimizer_state(plain)), copy.deepcopy(scheduler_state(plain_sched))
    assert isinstance(saved["param_groups"][0]["lr"], float)

    lr = torch.tensor(2**-6)
    fused = torch.optim.Adam(twin.parameters(), lr=lr, fused=True)
    fused_sched = torch.optim.lr_scheduler.StepLR(fused, step_size=2, gamma=0.5)
    twin.load_state_dict(model.state_dict())
    load_optimizer_state(fused, saved)
    fused_sched.load_state_dict(saved_sched)
    group = fused.param_groups[0]
    assert group["fused"] is True and group["lr"] is lr and float(lr) == 2**-7  # decayed once at step 2
    for p in twin.parameters():
        assert fused.state[p]["step"].dtype == torch.float32 and float(fused.state[p]["step"]) == 3
    _adam_run(plain, model, 3, start=3, sched=plain_sched)
    _adam_run(fused, twin, 3, start=3, sched=fused_sched)
    assert group["lr"] is lr and float(lr) == plain.param_groups[0]["lr"] == 2**-9  # decayed in place
    for p, q in zip(model.parameters(), twin.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-6, atol=1e-7)  # fused and for-loop kernels round alike
    # and back: the fused optimizer's state (lr as a float) loads into a plain Adam
    back = copy.deepcopy(optimizer_state(fused))
    assert isinstance(back["param_groups"][0]["lr"], float)
    assert all(isinstance(v, float) for v in scheduler_state(fused_sched)["base_lrs"])
    again = torch.optim.Adam(model.parameters(), lr=0.5)
    load_optimizer_state(again, back)
    assert again.param_groups[0]["lr"] == 2**-9 and again.param_groups[0]["fused"] is None
    assert all(again.state[p]["step"].device.type == "cpu" for p in model.parameters())


def _graph_toy():
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(3, 8), nn.BatchNorm1d(8), nn.ReLU(), nn.Linear(8, 1))
    opt = torch.optim.Adam(model.parameters(), lr=torch.tensor(2**-6), weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=3, gamma=0.5)

    def losses(batch):
        noise = torch.randn_like(batch["y"])  # the global RNG, drawn inside the step
        err = model(batch["x"]).squeeze(-1) - batch["y"] + 0.01 * noise
        return {"total": err.pow(2).mean(), "mae": err.abs().mean()}

    return model, opt, sched, losses


def _graph_batches():
    g = torch.Generator().manual_seed(5)
    sizes = [8, 8, 8, 8, 8, 5, 8, 8, 8, 8]  # a short batch mid-way (another shape: an eager step)
    out = []
    for i, n in enumerate(sizes):
        x = torch.randn(n, 3, generator=g)
        out.append({"x": x, "y": x.sum(-1), "meta": {"tag": "scan", "eager": i == 7}})
    return out


def test_graphed_step_replays_equal_eager_steps():
    """The capture-and-replay path (its CUDA graph emulated on the CPU) trains exactly as eager
    steps do: static buffers refreshed every step, the scheduler acting through the tensor lr,
    batches of another shape or that ``graphable`` refuses stepping eagerly."""
    batches = _graph_batches()
    model, opt, sched, losses = _graph_toy()
    eager = [optimizer_step(opt, sched, lambda b=b: losses(b)) for b in batches]
    want = [p.detach().clone() for p in model.parameters()] + [b.clone() for b in model.buffers()]

    model, opt, sched, losses = _graph_toy()
    step = GraphedStep(opt, sched, losses, device="cpu", warmup=2, emulate=True,
                       graphable=lambda b: not b["meta"]["eager"])
    assert step.active and not step.captured
    got = [step(b) for b in batches]
    assert step.captured and step.replays == 6 and step.eager_steps == 2  # 2 warm-up, 6 graph, 2 eager
    assert float(opt.param_groups[0]["lr"]) == 2**-6 * 0.5**3
    for a, b in zip(got, eager):
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), k
    have = [p.detach() for p in model.parameters()] + list(model.buffers())
    for a, b in zip(have, want):
        assert torch.equal(a, b)


def test_graphed_step_is_the_eager_step_off_cuda():
    batches = _graph_batches()[:4]
    model, opt, sched, losses = _graph_toy()
    eager = [optimizer_step(opt, sched, lambda b=b: losses(b)) for b in batches]
    model, opt, sched, losses = _graph_toy()
    step = GraphedStep(opt, sched, losses, device="cpu")  # enabled, but the CPU has no graphs
    assert not step.active
    got = [step(b) for b in batches]
    assert not step.captured and step.replays == 0
    assert all(torch.equal(a[k], b[k]) for a, b in zip(got, eager) for k in a)


def test_graphed_step_refuses_optimizers_a_graph_cannot_capture():
    if not torch.cuda.is_available():
        pytest.skip("needs CUDA (off CUDA the step is eager and takes any optimizer)")
    model = nn.Linear(3, 1).cuda()
    plain = torch.optim.Adam(model.parameters(), lr=0.1)
    with pytest.raises(ValueError, match="not capturable"):
        GraphedStep(plain, None, lambda b: {}, device="cuda")
    float_lr = torch.optim.Adam(model.parameters(), lr=0.1, capturable=True)
    sched = torch.optim.lr_scheduler.StepLR(float_lr, step_size=2)
    with pytest.raises(ValueError, match="tensor learning rates"):
        GraphedStep(float_lr, sched, lambda b: {}, device="cuda")
    GraphedStep(make_adam(model.parameters(), lr=0.1, graph=True), sched, lambda b: {}, device="cuda")

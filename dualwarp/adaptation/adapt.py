"""Collaborative adaptation (DualAfford Sec. 4.4), batched on the trial engine.

One round:

1. draw ``states_per_round`` training states (objects of the training split settled in the
   engine's worlds, a random camera and task each), scan them;
2. the trained M1 + M2 propose one action pair per state (:func:`dualwarp.models.inference.propose`);
3. the engine executes every pair and its two solo replays in parallel; the label of a pair is
   the collection's (positive: the pair succeeded and neither gripper alone did);
4. C2 is fine-tuned with BCE on all proposals executed so far (every round's buffer), then A2,
   C1 and A1 are re-distilled from the updated C2 (the training stages' own losses,
   :class:`dualwarp.models.training.StageLogic`) on the same states; each of the four is a run
   of the shared training loop (:class:`dualwarp.models.loop.TrainLoop`).

Outputs (``out_dir``): ``state.pt`` (a checkpoint of kind ``"adaptation"``: all six networks, the
round count as ``step``, written atomically after each round: a round is done exactly when it is
in there, so a killed run repeats at most the round it was in), ``rounds/round_XXXX.pt`` (the
executed proposals of each round, the replay buffer), ``<stage>/last.pt`` for every training stage
(so the adapted networks load with :func:`dualwarp.models.inference.load_perception` and evaluate
as "Ours"), and ``log.jsonl`` (a record a round, split ``"round"``, through
:class:`dualwarp.models.loop.RunLog`).
"""

from __future__ import annotations

import io
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from dualwarp.config import fields_of
from dualwarp.io import write_atomic
from dualwarp.models.checkpoint import (
    CheckpointError,
    checkpoint_payload,
    load_checkpoint,
    save_checkpoint,
    stage_checkpoint_path,
)
from dualwarp.models.inference import ProposalConfig
from dualwarp.models.loop import RunLog, TrainLoop, rng_state, set_rng_state
from dualwarp.rotation import rotation_to_6d
from dualwarp.runtime import mix_seed
from dualwarp.tasks import TaskConfig, get_task

STATE_NAME = "state.pt"
ITEM_KEYS = ("pcs", "task", "p1", "p2", "R1", "R2", "success", "p1_index", "p2_index")


@dataclass
class AdaptationConfig:
    """Settings of :func:`adapt`."""

    rounds: int = 5
    """Adaptation rounds."""
    states_per_round: int = 1024
    """Training states (= proposals executed, engine trials) per round."""
    points: int = 8192
    """Points a scan."""
    image_size: int = 448
    """Camera image width = height [pixels]."""
    split: str = "train"
    """Catalog split the training states come from."""
    c2_steps: int = 200
    """C2 BCE steps a round."""
    distil_steps: int = 100
    """Steps a round for each of A2, C1 and A1."""
    batch_size: int = 32
    """Items a step."""
    lr: float = 1e-4
    """Adam learning rate of the fine-tuning."""
    a2_proposals: int = 100
    """P2 proposals A2's target averages C2 over (the training stage's)."""
    c1_top_points: int = 10
    """A2-top points of C1's target."""
    c1_proposals: int = 100
    """P2 proposals a point of C1's target."""
    a1_proposals: int = 100
    """P1 proposals A1's target averages C1 over."""
    proposal: dict = field(default_factory=dict, metadata=fields_of(ProposalConfig))
    """Fields of :class:`dualwarp.models.inference.ProposalConfig` for the proposals."""
    task_overrides: dict = field(default_factory=dict, metadata=fields_of(TaskConfig))
    """Fields of :class:`dualwarp.tasks.TaskConfig` to override, on top of the task's collection
    protocol (picking-up: the 3 deg steady threshold, as in data collection)."""
    seed: int = 0
    """Seed of the states, proposals and batch orders."""

    def __post_init__(self):
        for name in ("rounds", "states_per_round", "points", "image_size", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"AdaptationConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("c2_steps", "distil_steps"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"AdaptationConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"AdaptationConfig.lr must be positive, got {self.lr}")


@dataclass
class AdaptationSummary:
    """Where an adaptation stands after :func:`adapt`."""

    rounds_done: int
    """Rounds finished (this call and earlier ones)."""
    rounds_run: int
    """Rounds run by this call."""
    proposal_positive_rate: list[float]
    """Fraction of each round's executed proposals that were positives (before that round's update)."""
    seconds: float
    """Wall time of this call [s]."""
    out_dir: Path
    """The adapted run directory."""


def adaptation_rounds_done(out_dir: str | os.PathLike) -> int:
    """Rounds finished in ``out_dir`` (0 when it holds no adaptation state)."""
    path = Path(out_dir) / STATE_NAME
    if not path.is_file():
        return 0
    return int(load_checkpoint(path, kind="adaptation", stage="adaptation")["step"])


class _Buffer(torch.utils.data.Dataset):
    """Executed proposals in the training batch contract (dict of stacked tensors)."""

    def __init__(self, parts: list[dict[str, torch.Tensor]]):
        self.data = {k: torch.cat([p[k] for p in parts]) for k in ITEM_KEYS}

    def __len__(self) -> int:
        return int(self.data["success"].shape[0])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[i] for k, v in self.data.items()}


def _batches(dataset: _Buffer, steps: int, batch_size: int, seed: int, device: torch.device):
    """``steps`` random batches (with replacement across epochs) moved to ``device``."""
    g = torch.Generator().manual_seed(seed)
    n = len(dataset)
    bs = min(batch_size, n)
    for _ in range(steps):
        idx = torch.randint(n, (bs,), generator=g)
        yield {k: v[idx].to(device) for k, v in dataset.data.items()}


def _finetune_loss(logic, net: torch.nn.Module, term: str | None):
    """The loss of one fine-tuning run: C2's BCE on the executed proposals (``term`` None), else
    ``term`` of the stage's losses (a distillation from the updated teachers)."""
    from dualwarp.models.losses import critic_bce_loss

    def loss(b: dict, _step: int) -> dict[str, torch.Tensor]:
        if term is None:
            logits = net(b["pcs"], b["task"], b["p2_index"], b["p2"], b["R2"], b["p1"], b["R1"])
            return {"total": critic_bce_loss(logits, b["success"])}
        return {"total": logic.losses(b)[term]}

    return loss


def adapt(
    perception_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    task: str,
    config: AdaptationConfig | None = None,
    catalog: Any = None,
    device: str | None = None,
    physics: Any = None,
    progress: bool = True,
) -> AdaptationSummary:
    """Run (or resume) collaborative adaptation of a trained run.

    Args:
        perception_dir: the training run directory (every stage finished).
        out_dir: the adaptation directory (see the module docstring); resumed when it holds a state.
        task: the task (must be the networks').
        config: settings; on resume the saved settings are used (``rounds`` may grow).
        catalog: a :class:`dualwarp.scenes.catalog.Catalog` (default ``Catalog.load()``).
        device: torch/Warp device (default: CUDA when available).
        physics: engine solver settings.
        progress: print one line a round.

    Returns:
        An :class:`AdaptationSummary`.

    Raises:
        CheckpointError: a training stage or the adaptation state is missing or unusable.
    """
    from dualwarp.models.inference import load_perception, propose
    from dualwarp.models.training import STAGE_NETWORKS, STAGES, StageLogic, default_stage_config
    from dualwarp.sensing.camera import CameraConfig
    from dualwarp.sim.engine import TrialActions
    from dualwarp.trials import SceneBatch

    start = time.perf_counter()
    out_dir = Path(out_dir)
    state_path = out_dir / STATE_NAME
    cfg = config or AdaptationConfig()
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    nets = load_perception(perception_dir, device=device)
    if nets.config.task != task:
        raise CheckpointError(f"{perception_dir}: networks are for {nets.config.task!r}, not {task!r}")
    done = 0
    history: list[float] = []
    if state_path.is_file():
        state = load_checkpoint(state_path, kind="adaptation", stage="adaptation", map_location=device)
        saved = AdaptationConfig(**state["config"])
        cfg = AdaptationConfig(**{**asdict(saved), "rounds": cfg.rounds})
        nets.load_state_dict(state["networks"]["all"])
        done = int(state["step"])
        history = list(state.get("proposal_positive_rate", []))
        if state["rng"] is not None:  # the proposal noise of the distillations goes on as in one call
            set_rng_state(state["rng"], torch.device(device))
    if catalog is None:
        from dualwarp.scenes.catalog import Catalog

        catalog = Catalog.load()
    entries = list(catalog.assets(task, cfg.split))
    if not entries:
        raise ValueError(f"adapt: the catalog has no {cfg.split!r} assets for task {task!r}")
    spec = get_task(task)
    task_cfg = spec.collection_protocol(**cfg.task_overrides)
    B = cfg.states_per_round
    rounds_run = 0
    scenes = None
    camera = CameraConfig(width=cfg.image_size, height=cfg.image_size)
    pcfg = ProposalConfig(**cfg.proposal)
    (out_dir / "rounds").mkdir(parents=True, exist_ok=True)
    log = RunLog(out_dir, tensorboard=False)
    while done < cfg.rounds:
        t0 = time.perf_counter()
        if scenes is None:
            scenes = SceneBatch(entries, task, B, config=task_cfg, physics=physics, solo=True, camera=camera,
                                points=cfg.points, device=device)
            engine, dev = scenes.engine, scenes.device
        g = torch.Generator(device=dev).manual_seed(mix_seed(cfg.seed, done, 0xADA))
        # 1. training states (the objects start unturned)
        obj = torch.randint(len(entries), (B,), generator=g, device=dev)
        pose = scenes.settle(obj)
        cloud = scenes.observe(obj, pose, scenes.random_cameras(obj, pose, g)).cloud
        task_cb = spec.sample(B, generator=g, device=dev)
        base = cloud.base_rotation
        task_world = spec.turn(task_cb, base)
        # 2. proposals of M1 + M2 (camera-base frame)
        prop = propose(nets, cloud.points, task_cb, config=pcfg, generator=g)
        rows = torch.arange(B, device=dev)
        i1, i2 = prop.p1_index.to(dev), prop.p2_index.to(dev)
        R1, R2 = prop.R1.to(dev), prop.R2.to(dev)
        # 3. execute in parallel (with the solo replays)
        out = engine.run(TrialActions(task_param=task_world, p1=cloud.points_world[rows, i1], R1=base @ R1,
                                      p2=cloud.points_world[rows, i2], R2=base @ R2))
        seen = (cloud.counts >= 2).cpu()
        part = {
            "pcs": cloud.points, "task": task_cb, "p1": cloud.points[rows, i1], "p2": cloud.points[rows, i2],
            "R1": rotation_to_6d(R1), "R2": rotation_to_6d(R2), "success": out.positive.float(),
            "p1_index": i1, "p2_index": i2,
        }
        part = {k: v.detach().cpu()[seen] for k, v in part.items()}
        buf = io.BytesIO()
        torch.save(part, buf)
        write_atomic(out_dir / "rounds" / f"round_{done:04d}.pt", buf.getvalue())
        rate = float(part["success"].mean()) if part["success"].numel() else 0.0
        history.append(rate)
        # 4. fine-tune C2 on all rounds so far, re-distil A2, C1, A1
        parts = [torch.load(out_dir / "rounds" / f"round_{r:04d}.pt", weights_only=True)
                 for r in range(done + 1)]
        data = _Buffer(parts)
        losses: dict[str, float] = {}
        if len(data):
            stage_cfg = {
                "a2": default_stage_config("a2", proposals=cfg.a2_proposals),
                "c1p1": default_stage_config("c1p1", top_points=cfg.c1_top_points,
                                             proposals=cfg.c1_proposals),
                "a1": default_stage_config("a1", proposals=cfg.a1_proposals),
            }
            plan = [("c2", "c2p2", None, cfg.c2_steps), ("a2", "a2", "a2_l1", cfg.distil_steps),
                    ("c1", "c1p1", "c1_l1", cfg.distil_steps), ("a1", "a1", "a1_l1", cfg.distil_steps)]
            for k, (net_name, stage, term, steps) in enumerate(plan):
                if steps == 0:
                    continue
                logic = StageLogic(stage, nets, stage_cfg.get(stage, default_stage_config(stage)))
                logic.set_mode(True)
                net = nets.network(net_name)
                loop = TrainLoop({net_name: net}, torch.optim.Adam(net.parameters(), lr=cfg.lr), device=dev,
                                 distributed=False)
                batches = _batches(data, steps, cfg.batch_size, mix_seed(cfg.seed, done, k), dev)
                result = loop.run(_finetune_loss(logic, net, term), batches, steps, desc=f"adapt {net_name}")
                losses[f"{net_name}_loss"] = result.last["total"]
        nets.eval()
        done += 1
        rounds_run += 1
        save_checkpoint(state_path, checkpoint_payload(
            kind="adaptation", stage="adaptation", config=asdict(cfg), network_config=nets.config.to_dict(),
            networks={"all": nets.state_dict()}, step=done, done=done >= cfg.rounds, rng=rng_state(dev),
            physics_profile=task_cfg.profile.as_dict(), proposal_positive_rate=history,
        ))
        line = {"round": done - 1, "states": int(part["success"].numel()), "proposal_positive_rate": rate,
                "buffer": len(data), "seconds": time.perf_counter() - t0, **losses}
        log.scalars("round", done, line)
        if progress:
            print(f"adapt {task} round {done}/{cfg.rounds}: positives {rate:.3f} of {line['states']} "
                  f"proposals, {line['seconds']:.1f} s", flush=True)
    log.close()
    _export_stages(nets, perception_dir, out_dir, done, STAGES, STAGE_NETWORKS, task_cfg.profile.as_dict())
    return AdaptationSummary(done, rounds_run, history, time.perf_counter() - start, out_dir)


def _export_stages(nets, perception_dir, out_dir: Path, rounds: int, stages, stage_networks,
                   physics_profile: dict) -> None:
    """Write ``out_dir/<stage>/last.pt`` for every stage (finished), from the adapted networks, which
    last learnt from trials under ``physics_profile``."""
    for stage in stages:
        src = load_checkpoint(stage_checkpoint_path(perception_dir, stage), stage=stage)
        path = stage_checkpoint_path(out_dir, stage)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(path, checkpoint_payload(
            kind="perception", stage=stage, config=src["config"], network_config=nets.config.to_dict(),
            networks={n: nets.network(n).state_dict() for n in stage_networks[stage]},
            step=int(src["step"]), done=True, physics_profile=physics_profile, adaptation_rounds=rounds,
            source=str(Path(perception_dir).resolve()),
        ))

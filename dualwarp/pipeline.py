"""``dualwarp pipeline``: scenes -> data -> training -> M-Where2Act -> adaptation -> evaluation.

Every stage writes its outputs under ``RUN_DIR/<stage>/`` and, last, ``RUN_DIR/<stage>/stage.json``
(its settings and wall time, atomically); a stage whose ``stage.json`` exists is skipped, so a
killed pipeline resumes at the stage it was in (data collection, training and adaptation also
resume inside their stage). ``RUN_DIR/config.json`` holds the whole configuration; a resumed run
must use the same one.

Stages: ``scenes`` (procedural USD assets and the catalog, ``RUN_DIR/scenes/catalog.json``),
``data`` (random interactions, :func:`dualwarp.trials.collect.collect`; picking-up uses the
RL-augmented sampler of :mod:`dualwarp.rl` unless ``data.rl`` is null), ``train`` (the four
perception stages, :func:`dualwarp.models.training.train_perception`), ``where2act`` (the
M-Where2Act baseline), ``adapt`` (collaborative adaptation, :func:`dualwarp.adaptation.adapt`)
and ``evaluate`` (every method on the same seeded configurations; ``RUN_DIR/evaluate/results.md``).

Presets: ``smoke`` (tiny, CPU, minutes; checks the plumbing, its numbers mean nothing) and
``full`` (the GPU preset, sized so that every stage finishes within a 10-minute run on one H100).
``--set stage.field=value`` overrides any field (JSON values), e.g. ``--set data.positives=50``.
"""

from __future__ import annotations

import copy
import datetime as _dt
import json
import math
import os
import time
from pathlib import Path

from dualwarp.io import write_atomic
from dualwarp.tasks import get_task

STAGE_ORDER = ("scenes", "data", "train", "where2act", "adapt", "evaluate")

_SMOKE = {
    "device": "cpu",
    "scenes": {"count": 4, "categories": None},
    "data": {
        "pairs_per_round": 8,
        "points": 64,
        "image_size": 48,
        "positives": 1000,
        "max_rounds": 2,
        "accept_incomplete": True,
        "keep_negatives": 1.0,
        # "pair_successes": solo replays only for the pairs that succeeded
        "solo_replays": "all",
        # picking-up only: RL-augmented sampling (dualwarp.rl), tiny for the smoke run
        "rl": {
            "prior_rounds": 1,
            "prior_critic_epochs": 1,
            "prior_affordance_epochs": 1,
            "ppo_iterations": 1,
        },
        "task_overrides": {"object_settle_steps": 40, "hold_steps": 20, "approach_speed": 1.5},
    },
    "network": {"small": True, "npoints": [32, 16, 8, 4], "hidden_dim": 32},
    "train": {
        "max_steps": 2,
        "batch_size": 4,
        "a2_proposals": 2,
        "c1_top_points": 2,
        "c1_proposals": 2,
        "a1_proposals": 2,
        "balanced": False,
    },
    "where2act": {"steps": 2, "affordance_steps": 1, "batch_size": 4, "proposals": 2},
    "adapt": {
        "rounds": 1,
        "states_per_round": 4,
        "points": 64,
        "image_size": 48,
        "c2_steps": 2,
        "distil_steps": 1,
        "batch_size": 4,
        "a2_proposals": 2,
        "c1_top_points": 2,
        "c1_proposals": 2,
        "a1_proposals": 2,
        "proposal": {
            "first_points": 2,
            "first_proposals": 3,
            "first_actions": 2,
            "second_points": 2,
            "second_proposals": 3,
        },
        "task_overrides": {"object_settle_steps": 40, "hold_steps": 20, "approach_speed": 1.5},
    },
    "evaluate": {
        "configurations": 4,
        "trials": 1,
        "batch": 4,
        "points": 64,
        "image_size": 48,
        "methods": ["random", "heuristic", "m-where2act", "ours-no-ca", "ours"],
        "proposal": {
            "first_points": 2,
            "first_proposals": 3,
            "first_actions": 2,
            "second_points": 2,
            "second_proposals": 3,
        },
        "where2act_proposal": {"candidates": 16, "pairs": 2, "proposals": 3},
        "task_overrides": {"object_settle_steps": 40, "hold_steps": 20, "approach_speed": 1.5},
    },
    "seed": 0,
}

_FULL = {
    "device": None,
    "scenes": {"count": 8, "categories": None},
    "data": {
        "pairs_per_round": 4096,
        "points": 8192,
        "image_size": 448,
        "positives": 10000,
        "max_rounds": None,
        "max_seconds": 540,
        "accept_incomplete": False,
        # ~1-5 % of random trials are positives: keep about 2 negatives a positive (RAM: scans are in memory)
        "keep_negatives": 0.05,
        "solo_replays": "all",
        # picking-up only: RL-augmented sampling with dualwarp.rl's GPU defaults
        "rl": {},
        "task_overrides": {},
    },
    "network": {"small": False},
    "train": {
        "max_steps": 3000,
        "batch_size": 32,
        "a2_proposals": 100,
        "c1_top_points": 10,
        "c1_proposals": 100,
        "a1_proposals": 100,
        "balanced": True,
    },
    "where2act": {"steps": 3000, "affordance_steps": 1500, "batch_size": 32, "proposals": 16},
    "adapt": {
        "rounds": 5,
        "states_per_round": 1024,
        "points": 8192,
        "image_size": 448,
        "c2_steps": 200,
        "distil_steps": 100,
        "batch_size": 32,
        "a2_proposals": 100,
        "c1_top_points": 10,
        "c1_proposals": 100,
        "a1_proposals": 100,
        "proposal": {},
        "task_overrides": {},
    },
    "evaluate": {
        "configurations": 500,
        "trials": 3,
        "batch": 500,
        "points": 8192,
        "image_size": 448,
        "methods": ["random", "heuristic", "m-where2act", "ours-no-ca", "ours"],
        "proposal": {},
        "where2act_proposal": {},
        "task_overrides": {},
    },
    "seed": 0,
}
PRESETS = {"smoke": _SMOKE, "full": _FULL}
"""Stage settings of each preset (``--set`` overrides fields)."""


class PipelineError(RuntimeError):
    """The run directory or the configuration does not allow the pipeline to go on."""


class PipelineIncomplete(PipelineError):
    """A stage stopped at its time budget before finishing; running the command again resumes it."""


def preset_config(task: str, preset: str, overrides: dict | None = None) -> dict:
    """The configuration of ``preset`` for ``task`` with ``overrides`` ({"stage.field": value}) applied."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {sorted(PRESETS)}")
    cfg = copy.deepcopy(PRESETS[preset])
    cfg["task"], cfg["preset"] = task, preset
    for key, value in (overrides or {}).items():
        *path, last = key.split(".")
        node = cfg
        for p in path:
            if p not in node or not isinstance(node[p], dict):
                raise ValueError(f"override {key!r}: no section {p!r} in the {preset} preset")
            node = node[p]
        node[last] = value
    return cfg


def _marker(run_dir: Path, stage: str) -> Path:
    return run_dir / stage / "stage.json"


def stage_done(run_dir: str | os.PathLike, stage: str) -> bool:
    """Whether ``stage`` of the pipeline in ``run_dir`` has finished."""
    return _marker(Path(run_dir), stage).is_file()


def _finish(run_dir: Path, stage: str, cfg: dict, seconds: float, **extra) -> None:
    body = {
        "stage": stage,
        "config": cfg,
        "seconds": seconds,
        "finished_at": _dt.datetime.now(_dt.timezone.utc).isoformat(),
        **extra,
    }
    write_atomic(_marker(run_dir, stage), json.dumps(body, indent=1, default=str))


def _network_config(cfg: dict):
    from dualwarp.models.networks import NetworkConfig
    from dualwarp.models.pointnet2 import PointNet2Config

    net = cfg["network"]
    if net.get("small"):
        backbone = PointNet2Config.small(npoints=tuple(net.get("npoints", (64, 32, 16, 8))))
        return NetworkConfig(task=cfg["task"], backbone=backbone, hidden_dim=int(net.get("hidden_dim", 64)))
    return NetworkConfig(task=cfg["task"])


def _stage_scenes(run_dir: Path, cfg: dict) -> dict:
    from dualwarp.scenes.catalog import PAPER_TASK_SPLITS, build_default

    s = cfg["scenes"]
    cats = s.get("categories") or (
        PAPER_TASK_SPLITS[cfg["task"]]["train"] + PAPER_TASK_SPLITS[cfg["task"]]["test"]
    )
    catalog = build_default(run_dir / "scenes" / "catalog.json", count=int(s["count"]), categories=cats)
    return {"assets": len(catalog.entries)}


def _catalog(run_dir: Path):
    from dualwarp.scenes.catalog import Catalog

    return Catalog.load(run_dir / "scenes" / "catalog.json")


def _stage_data(run_dir: Path, cfg: dict) -> dict:
    from dualwarp.trials.collect import EngineRoundSource, EngineSourceConfig, collect

    d = cfg["data"]
    src_cfg = EngineSourceConfig(
        pairs_per_round=int(d["pairs_per_round"]),
        points=int(d["points"]),
        image_size=int(d["image_size"]),
        solo_replays=str(d.get("solo_replays", "all")),
        task_overrides=dict(d.get("task_overrides", {})),
    )
    source = EngineRoundSource(cfg["task"], config=src_cfg, catalog=_catalog(run_dir), device=cfg["device"])
    extra = {}
    if get_task(cfg["task"]).grasps and d.get("rl") is not None:
        # The paper's RL-augmented sampling for picking-up (random pick-ups almost never succeed).
        from dualwarp.rl.collect import RLSamplerConfig, prepare_sampler

        t0 = time.perf_counter()
        source = prepare_sampler(
            source, run_dir / "data" / "interactions.rl", config=RLSamplerConfig(**d["rl"])
        )
        extra["rl_prepare_seconds"] = time.perf_counter() - t0
    summary = collect(
        source,
        run_dir / "data" / "interactions",
        positives=int(d["positives"]),
        seed=cfg["seed"],
        max_rounds=d.get("max_rounds"),
        keep_negatives=float(d.get("keep_negatives", 1.0)),
        max_seconds=d.get("max_seconds"),
        progress=True,
    )
    if not summary.complete and not d.get("accept_incomplete", False):
        raise PipelineIncomplete(
            f"data: {summary.positives} of {d['positives']} positives after this call's "
            f"{summary.rounds} rounds; run the same command again to continue collecting"
        )
    return {
        "positives": summary.positives,
        "trials": summary.trials_stored,
        "complete": summary.complete,
        **extra,
    }


def _stage_train(run_dir: Path, cfg: dict) -> dict:
    from dualwarp.data.dataset import BalancedSampler, InteractionDataset
    from dualwarp.models.training import default_stage_config, train_perception

    t = cfg["train"]
    data = InteractionDataset(run_dir / "data" / "interactions", task=cfg["task"], in_memory=True)
    balanced = bool(t.get("balanced")) and data.positive_rows.numel() > 0
    sampler = BalancedSampler(data, seed=cfg["seed"]) if balanced else None
    common = dict(
        max_steps=t["max_steps"],
        batch_size=int(t["batch_size"]),
        tensorboard=False,
        seed=cfg["seed"],
        epochs=10**6,
    )
    configs = {
        "c2p2": default_stage_config("c2p2", **common),
        "a2": default_stage_config("a2", proposals=int(t["a2_proposals"]), **common),
        "c1p1": default_stage_config(
            "c1p1", top_points=int(t["c1_top_points"]), proposals=int(t["c1_proposals"]), **common
        ),
        "a1": default_stage_config("a1", proposals=int(t["a1_proposals"]), **common),
    }
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*no validation set given.*")
        results = train_perception(
            run_dir / "train",
            data,
            network_config=_network_config(cfg),
            configs=configs,
            device=cfg["device"],
            sampler=sampler,
            progress=True,
        )
    return {"steps": {s: r.step for s, r in results.items()}, "items": len(data)}


def _stage_where2act(run_dir: Path, cfg: dict) -> dict:
    from dualwarp.baselines.where2act import Where2ActTrainConfig, train_where2act
    from dualwarp.data.dataset import BalancedSampler, InteractionDataset

    w = cfg["where2act"]
    data = InteractionDataset(run_dir / "data" / "interactions", task=cfg["task"], in_memory=True)
    balanced = bool(cfg["train"].get("balanced")) and data.positive_rows.numel() > 0
    sampler = BalancedSampler(data, seed=cfg["seed"]) if balanced else None
    tc = Where2ActTrainConfig(
        steps=int(w["steps"]),
        affordance_steps=int(w["affordance_steps"]),
        batch_size=int(w["batch_size"]),
        proposals=int(w["proposals"]),
        seed=cfg["seed"],
    )
    device = cfg["device"] or ("cuda" if _cuda() else "cpu")
    train_where2act(
        data,
        run_dir / "where2act" / "last.pt",
        config=tc,
        network_config=_network_config(cfg),
        device=device,
        sampler=sampler,
    )
    return {}


def _cuda() -> bool:
    import torch

    return torch.cuda.is_available()


def _stage_adapt(run_dir: Path, cfg: dict) -> dict:
    from dualwarp.adaptation import AdaptationConfig, adapt

    a = dict(cfg["adapt"])
    ac = AdaptationConfig(**a, seed=cfg["seed"])
    s = adapt(
        run_dir / "train",
        run_dir / "adapt",
        task=cfg["task"],
        config=ac,
        catalog=_catalog(run_dir),
        device=cfg["device"],
    )
    return {"rounds": s.rounds_done, "proposal_positive_rate": s.proposal_positive_rate}


def _stage_evaluate(run_dir: Path, cfg: dict, *, records: bool = False) -> dict:
    from dualwarp.baselines.where2act import Where2ActProposalConfig
    from dualwarp.evaluation.methods import build_methods
    from dualwarp.evaluation.protocol import EvaluationConfig, evaluate
    from dualwarp.evaluation.report import markdown_table, write_results
    from dualwarp.models.inference import ProposalConfig

    e = cfg["evaluate"]
    device = cfg["device"] or ("cuda" if _cuda() else "cpu")
    methods = build_methods(
        list(e["methods"]),
        where2act=run_dir / "where2act" / "last.pt",
        perception=run_dir / "train",
        adapted=run_dir / "adapt",
        device=device,
        where2act_config=Where2ActProposalConfig(**e.get("where2act_proposal", {})),
        proposal_config=ProposalConfig(**e.get("proposal", {})),
    )
    ec = EvaluationConfig(
        configurations=int(e["configurations"]),
        trials=int(e["trials"]),
        batch=int(e["batch"]),
        points=int(e["points"]),
        image_size=int(e["image_size"]),
        seed=cfg["seed"],
        task_overrides=dict(e.get("task_overrides", {})),
    )
    result = evaluate(cfg["task"], methods, catalog=_catalog(run_dir), config=ec, device=device)
    write_results(result, run_dir / "evaluate", records=records)
    print(markdown_table(result), flush=True)
    return {"rates": {m: {s: result.rate(m, s) for s in result.success[m]} for m in result.methods}}


_STAGES = {
    "scenes": _stage_scenes,
    "data": _stage_data,
    "train": _stage_train,
    "where2act": _stage_where2act,
    "adapt": _stage_adapt,
    "evaluate": _stage_evaluate,
}


def run_pipeline(
    task: str,
    run_dir: str | os.PathLike,
    *,
    preset: str = "smoke",
    overrides: dict | None = None,
    stages: tuple[str, ...] | None = None,
    records: bool | None = None,
) -> dict[str, float]:
    """Run the pipeline's stages in order, skipping finished ones.

    Args:
        task: task name.
        run_dir: the run directory (created; resumed when it holds ``config.json``).
        preset: ``"smoke"`` or ``"full"``.
        overrides: ``{"stage.field": value}`` changes to the preset.
        stages: run only up to these stages (default all, ``STAGE_ORDER``); earlier ones must be done.
        records: append the benchmark records (``sample_success_rate`` and ``proposal_latency``
            per method, ``pipeline_<task>_<preset>_minutes``) when the evaluation finishes
            (``dualwarp.records``; default: only for the ``full`` preset, since smoke
            numbers mean nothing).

    Returns:
        Wall time of every finished stage [s] (from its ``stage.json``).

    Raises:
        PipelineError: ``run_dir`` holds a run of another configuration.
    """
    get_task(task)  # a registered task, or a ValueError naming them
    run_dir = Path(run_dir)
    cfg = preset_config(task, preset, overrides)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg_path = run_dir / "config.json"
    text = json.dumps(cfg, indent=1, sort_keys=True)
    if cfg_path.is_file():
        if json.loads(cfg_path.read_text()) != json.loads(text):
            raise PipelineError(
                f"{cfg_path}: the run directory holds a run of another configuration; use a new "
                f"--run-dir or the same --preset/--set options"
            )
    else:
        write_atomic(cfg_path, text)
    if records is None:
        records = preset == "full"
    wanted = stages or STAGE_ORDER
    unknown = [s for s in wanted if s not in STAGE_ORDER]
    if unknown:
        raise ValueError(f"unknown stages {unknown}; expected names from {STAGE_ORDER}")
    times: dict[str, float] = {}
    for stage in STAGE_ORDER:
        if stage not in wanted:
            continue
        marker = _marker(run_dir, stage)
        if marker.is_file():
            times[stage] = float(json.loads(marker.read_text())["seconds"])
            print(f"pipeline: {stage} done, skipped ({times[stage]:.1f} s)", flush=True)
            continue
        for before in STAGE_ORDER[: STAGE_ORDER.index(stage)]:
            if not _marker(run_dir, before).is_file():
                raise PipelineError(f"{run_dir}: stage {stage!r} needs stage {before!r} finished first")
        print(f"pipeline: {stage} ...", flush=True)
        t0 = time.perf_counter()
        (run_dir / stage).mkdir(parents=True, exist_ok=True)
        options = {"records": records} if stage == "evaluate" else {}
        extra = _STAGES[stage](run_dir, cfg, **options)
        times[stage] = time.perf_counter() - t0
        _finish(run_dir, stage, cfg.get(stage, {}), times[stage], **(extra or {}))
        print(f"pipeline: {stage} finished in {times[stage]:.1f} s", flush=True)
        if stage == STAGE_ORDER[-1] and records:
            from dualwarp.records import append_record
            from dualwarp.sim.physics import device_name

            total = sum(float(json.loads(_marker(run_dir, s).read_text())["seconds"]) for s in STAGE_ORDER)
            append_record(
                f"pipeline_{get_task(task).label_name}_{preset}_minutes",
                total / 60.0,
                "min",
                device_name(cfg["device"] or ("cuda" if _cuda() else "cpu")),
                extra={"stages_s": {s: round(times.get(s, math.nan), 1) for s in STAGE_ORDER}},
            )
    return times


__all__ = [
    "PRESETS",
    "PipelineIncomplete",
    "STAGE_ORDER",
    "PipelineError",
    "preset_config",
    "run_pipeline",
    "stage_done",
]

"""Sample-success-rate on seeded configurations, every method on the same ones.

A *configuration* is (object, initial yaw, camera azimuth and elevation, task parameter), drawn on
the CPU from ``(seed, split)`` so it does not depend on the device. For a batch of configurations
the engine settles the objects, the scanner takes the partial scans, and every method proposes
``trials`` action pairs per configuration (fresh proposal randomness per trial); each proposal is
executed in its own world (the settled objects restored before each batch). The sample-success-rate
is successes / executed proposals; a trial the engine marks invalid (a gripper spawned in contact)
counts as a failure and is reported separately. The paper: 500 configurations x 3 trials a task.

Evaluation uses the task's default (evaluation) thresholds, e.g. picking-up's 10 deg steady tilt.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

from dualwarp.config import bounds, check_bounds, fields_of, on_cpu
from dualwarp.runtime import mix_seed, synchronize
from dualwarp.scenes.catalog import SPLITS as CATALOG_SPLITS
from dualwarp.sensing.scan import CPU_SCAN_POINTS, SCAN_POINTS
from dualwarp.tasks import TaskConfig, get_task

SPLITS = ("test_shapes", "test_categories")
"""The paper's two evaluation splits: train-category test shapes, and unseen categories."""

__all__ = ["SPLITS", "Configurations", "EvaluationConfig", "EvaluationResult", "evaluate",
           "make_configurations"]


@dataclass
class EvaluationConfig:
    """Sizes of an evaluation (defaults: the paper's protocol)."""

    configurations: int = field(default=500, metadata=bounds(ge=1))
    """Seeded configurations per split."""
    trials: int = field(default=3, metadata=bounds(ge=1))
    """Proposals executed per configuration and method."""
    batch: int = field(default=500, metadata=bounds(ge=1))
    """Configurations simulated together (engine worlds: one per configuration)."""
    points: int = field(default=SCAN_POINTS, metadata=bounds(ge=2) | on_cpu(CPU_SCAN_POINTS))
    """Points a scan after farthest-point sampling."""
    image_size: int = field(default=448, metadata=bounds(ge=1))
    """Camera image width = height [pixels]."""
    object_yaw_range: float = field(default=0.0, metadata=bounds(ge=0, le=math.pi))
    """Objects start with a yaw uniform in [-range, range] [rad] (released protocol: 0)."""
    seed: int = 0
    """Seed of the configurations and of the methods' proposal randomness."""
    splits: tuple[str, ...] = SPLITS
    """Catalog splits to evaluate on."""
    task_overrides: dict = field(default_factory=dict, metadata=fields_of(TaskConfig))
    """Fields of :class:`dualwarp.tasks.TaskConfig` to override."""

    def __post_init__(self):
        check_bounds(self)
        self.splits = tuple(self.splits)
        unknown = [s for s in self.splits if s not in CATALOG_SPLITS]
        if unknown or not self.splits:
            raise ValueError(f"EvaluationConfig.splits must be some of {', '.join(CATALOG_SPLITS)}, got "
                             f"{','.join(self.splits) or 'none'}")


@dataclass
class Configurations:
    """Seeded evaluation configurations of one split (CPU tensors, leading size C)."""

    object_index: torch.Tensor
    """Asset index into the split's entries, int64 [C]."""
    yaw: torch.Tensor
    """Initial object yaw [rad], [C]."""
    azimuth: torch.Tensor
    """Camera azimuth [rad] (world frame), [C]."""
    elevation: torch.Tensor
    """Camera elevation [rad], [C]."""
    task_world: torch.Tensor
    """Task parameter in the world frame, [C, 3] or [C, 1] (rotating)."""


def make_configurations(task: str, asset_count: int, count: int, *, seed: int, split_index: int,
                        camera: Any = None, yaw_range: float = 0.0) -> Configurations:
    """Draw ``count`` configurations (deterministic in ``seed`` and ``split_index``, on the CPU)."""
    from dualwarp.sensing.camera import CameraConfig

    if asset_count < 1:
        raise ValueError(f"make_configurations: the split has no assets for task {task!r}")
    camera = camera or CameraConfig()
    g = torch.Generator().manual_seed(mix_seed(seed, split_index, 0xC0F))
    obj = torch.randint(asset_count, (count,), generator=g)
    yaw = (torch.rand(count, generator=g) * 2.0 - 1.0) * yaw_range
    u = torch.rand(2, count, generator=g)
    a0, a1 = camera.azimuth_range
    e0, e1 = camera.elevation_range
    return Configurations(obj, yaw, a0 + (a1 - a0) * u[0], e0 + (e1 - e0) * u[1],
                          get_task(task).sample(count, generator=g))


@dataclass
class EvaluationResult:
    """Outcomes of every method on every split."""

    task: str
    config: dict
    """The :class:`EvaluationConfig` as a dict."""
    device: str
    """Device name (``dualwarp.sim.physics.device_name``)."""
    methods: list[str]
    """Row names, in order."""
    success: dict[str, dict[str, list[list[bool]]]]
    """``success[method][split][configuration][trial]``."""
    invalid: dict[str, dict[str, int]]
    """Invalid trials (counted as failures) per method and split."""
    latency_ms: dict[str, float]
    """Mean proposal wall time per scan [ms] per method (over all batches)."""
    seconds: float
    """Wall time of the evaluation [s]."""
    categories: dict[str, list[str]] = field(default_factory=dict)
    """Category of each configuration's object per split."""

    def rate(self, method: str, split: str) -> float:
        """Sample-success-rate [%] of ``method`` on ``split``."""
        s = np.asarray(self.success[method][split], dtype=bool)
        return 100.0 * float(s.mean()) if s.size else float("nan")

    def to_json(self) -> dict:
        return asdict(self)



def evaluate(
    task: str,
    methods: list,
    *,
    catalog: Any = None,
    config: EvaluationConfig | None = None,
    device: str | None = None,
    physics: Any = None,
    progress: bool = True,
) -> EvaluationResult:
    """Sample-success-rate of ``methods`` on the seeded configurations of each split.

    Args:
        task: task name.
        methods: objects with ``name`` and ``propose(obs, *, generator) -> ActionPair``
            (see :mod:`dualwarp.evaluation.methods`).
        catalog: a :class:`dualwarp.scenes.catalog.Catalog` (default ``Catalog.load()``).
        config: sizes and seed.
        device: torch/Warp device (default: CUDA when available).
        physics: engine solver settings (default :class:`dualwarp.sim.physics.PhysicsConfig`).
        progress: show a tqdm bar over batches.

    Returns:
        An :class:`EvaluationResult`.
    """
    from tqdm import tqdm

    from dualwarp.sensing.camera import CameraConfig
    from dualwarp.sim.physics import PhysicsConfig, device_name
    from dualwarp.trials import SceneBatch

    cfg = config or EvaluationConfig()
    if not methods:
        raise ValueError("evaluate: no methods given")
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise ValueError(f"evaluate: method names must be unique, got {names}")
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if catalog is None:
        from dualwarp.scenes.catalog import Catalog

        catalog = Catalog.load()
    physics = physics or PhysicsConfig()
    camera = CameraConfig(width=cfg.image_size, height=cfg.image_size)
    task_cfg = get_task(task).protocol(**cfg.task_overrides)
    success = {n: {} for n in names}
    invalid = {n: {} for n in names}
    latency_sum = dict.fromkeys(names, 0.0)
    latency_count = dict.fromkeys(names, 0)
    categories: dict[str, list[str]] = {}
    start = time.perf_counter()
    dev_name = "cpu"
    for si, split in enumerate(cfg.splits):
        entries = list(catalog.assets(task, split))
        if not entries:
            raise ValueError(f"evaluate: the catalog has no {split!r} assets for task {task!r}")
        confs = make_configurations(task, len(entries), cfg.configurations, seed=cfg.seed, split_index=si,
                                    camera=camera, yaw_range=cfg.object_yaw_range)
        categories[split] = [entries[i].category for i in confs.object_index.tolist()]
        B = min(cfg.batch, cfg.configurations)
        scenes = SceneBatch(entries, task, B, config=task_cfg, physics=physics, solo=False, camera=camera,
                            points=cfg.points, device=device)
        engine, dev = scenes.engine, scenes.device
        dev_name = device_name(engine.device)
        outcomes = {n: torch.zeros(cfg.configurations, cfg.trials, dtype=torch.bool) for n in names}
        bad = dict.fromkeys(names, 0)
        chunks = range(0, cfg.configurations, B)
        for c0 in tqdm(chunks, desc=f"evaluate {task} {split}", disable=not progress, dynamic_ncols=True):
            take = min(B, cfg.configurations - c0)
            sel = torch.arange(c0, c0 + B) % cfg.configurations if take < B else torch.arange(c0, c0 + B)
            obj = confs.object_index[sel].to(dev)
            yaw = confs.yaw[sel].to(dev)
            pose = scenes.settle(obj, yaw)
            cams = scenes.cameras_at(obj, pose, confs.azimuth[sel], confs.elevation[sel])
            task_world = confs.task_world[sel].to(dev)
            obs = scenes.observe(obj, pose, cams, yaw=yaw).with_task(task, task_world=task_world)
            cloud = obs.cloud
            fresh = True
            for mi, method in enumerate(methods):
                for t in range(cfg.trials):
                    g = torch.Generator(device=dev).manual_seed(mix_seed(cfg.seed, si, c0, t, mi, 0xE7A1))
                    synchronize(dev)
                    t0 = time.perf_counter()
                    act = method.propose(obs, generator=g)
                    synchronize(dev)
                    latency_sum[method.name] += time.perf_counter() - t0
                    latency_count[method.name] += B
                    act.check(B, where=f"method {method.name!r}")
                    if not fresh:
                        engine.restore()  # the same settled objects, without settling again
                    fresh = False
                    out = engine.run(act, task_world)
                    ok = (out.success & out.valid & (cloud.counts >= 2)).cpu()[:take]
                    outcomes[method.name][c0:c0 + take, t] = ok
                    bad[method.name] += int((~out.valid).cpu()[:take].sum())
        for n in names:
            success[n][split] = outcomes[n].tolist()
            invalid[n][split] = bad[n]
    latency = {n: 1000.0 * latency_sum[n] / max(latency_count[n], 1) for n in names}
    return EvaluationResult(task=task, config=asdict(cfg), device=dev_name, methods=names, success=success,
                            invalid=invalid, latency_ms=latency, seconds=time.perf_counter() - start,
                            categories=categories)


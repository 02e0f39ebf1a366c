"""A deterministic synthetic round source for the store / collect / dataset tests.

It produces structurally valid rounds (random scans, unit 6D rotations, outcomes with a set
positive rate) so the crash-safety and balancing logic can be tested without physics. It is
test infrastructure only; real data comes from :class:`dualwarp.trials.collect.EngineRoundSource`.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time

import torch

from dualwarp.data.store import ShardData
from dualwarp.tasks import get_task

ASSETS = [("box_000", "Box"), ("box_001", "Box"), ("bench_000", "Bench"), ("display_000", "Display")]


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def random_6d(n: int, g: torch.Generator) -> torch.Tensor:
    """Random proper 6D rotations (approach, finger), shape [n, 6]."""
    a = _unit(torch.randn(n, 3, generator=g))
    f = torch.randn(n, 3, generator=g)
    f = _unit(f - (f * a).sum(-1, keepdim=True) * a)
    return torch.cat([a, f], dim=-1)


class SyntheticSource:
    """Round source with ``pairs`` trials on ``pairs // trials_per_scene`` scenes per round."""

    def __init__(self, *, task: str = "pushing", pairs: int = 32, points: int = 64, trials_per_scene: int = 2,
                 positive_rate: float = 0.2, invalid_rate: float = 0.1, delay: float = 0.0):
        self.task = task
        self.pairs = pairs
        self.points = points
        self.trials_per_scene = trials_per_scene
        self.positive_rate = positive_rate
        self.invalid_rate = invalid_rate
        self.delay = delay

    def config(self) -> dict:
        return {"source": "synthetic", "points": self.points, "pairs_per_round": self.pairs,
                "trials_per_scene": self.trials_per_scene, "positive_rate": self.positive_rate}

    def run_round(self, round_index: int, seed: int) -> ShardData:
        if self.delay:
            time.sleep(self.delay)
        g = torch.Generator().manual_seed(seed)
        T, N, D = self.pairs, self.points, get_task(self.task).param_dim
        S = T // self.trials_per_scene
        pts = torch.rand(S, N, 3, generator=g) - 0.5
        yaw = torch.rand(S, generator=g) * 2 * math.pi - math.pi
        quat = torch.stack([torch.zeros(S), torch.zeros(S), torch.sin(yaw / 2), torch.cos(yaw / 2)], dim=-1)
        scenes = {
            "points": pts,
            "normals": _unit(torch.randn(S, N, 3, generator=g)),
            "camera": torch.tensor([math.pi, 0.7, 5.0]).expand(S, 3).clone(),
            "cambase_yaw": torch.rand(S, generator=g) * 2 * math.pi - math.pi,
            "cambase_origin": torch.rand(S, 3, generator=g),
            "object_pose": torch.cat([torch.rand(S, 3, generator=g), quat], dim=-1),
        }
        pick = torch.randint(len(ASSETS), (S,), generator=g).tolist()
        scene = torch.arange(T) // self.trials_per_scene
        if D == 3:
            ang = torch.rand(T, generator=g) * 2 * math.pi
            task = torch.stack([torch.cos(ang), torch.sin(ang), torch.zeros(T)], dim=-1)
        else:
            task = (torch.rand(T, 1, generator=g) - 0.5) * 2 * math.radians(50)
        if D == 3:  # the world task is the camera-base one turned by the camera-base yaw
            cy, sy = torch.cos(scenes["cambase_yaw"][scene]), torch.sin(scenes["cambase_yaw"][scene])
            task_world = torch.stack([cy * task[:, 0] - sy * task[:, 1], sy * task[:, 0] + cy * task[:, 1],
                                      task[:, 2]], dim=-1)
        else:
            task_world = task
        u = torch.rand(T, generator=g)
        valid = u >= self.invalid_rate
        positive = valid & (u < self.invalid_rate + self.positive_rate)
        solo_draw = torch.rand(T, generator=g)
        success = positive | (valid & (solo_draw < 0.1))
        solo1 = success & ~positive & (solo_draw < 0.05)
        solo2 = success & ~positive & ~solo1
        p1i = torch.randint(N, (T,), generator=g)
        p2i = (p1i + 1 + torch.randint(N - 1, (T,), generator=g)) % N
        p1 = pts[scene, p1i]
        p2 = pts[scene, p2i]
        # A 20 cm push along the task direction for positives, random otherwise; yaw/tilt small.
        disp = torch.where(positive[:, None], 0.2 * task_world if D == 3 else torch.zeros(T, 3),
                           0.02 * torch.randn(T, 3, generator=g))
        trials = {
            "scene": scene,
            "trial_id": torch.zeros(T, dtype=torch.int64),
            "task": task.float(),
            "task_world": task_world.float(),
            "p1": p1, "R1": random_6d(T, g), "p2": p2, "R2": random_6d(T, g),
            "p1_world": p1 + 1.0, "R1_world": random_6d(T, g),
            "p2_world": p2 + 1.0, "R2_world": random_6d(T, g),
            "p1_index": p1i, "p2_index": p2i,
            "success": success, "solo1": solo1, "solo2": solo2, "positive": positive, "valid": valid,
            "invalid_reason": (~valid).to(torch.int32),
            "displacement": disp.float(),
            "yaw": torch.where(positive, task[:, 0] if D == 1 else torch.zeros(T), torch.zeros(T)).float(),
            "tilt": torch.zeros(T),
            "tilt_direction": torch.cat([task_world[:, :2], torch.zeros(T, 1)], -1) if D == 3
            else torch.zeros(T, 3),
            "final_pose": torch.cat([torch.rand(T, 3, generator=g), quat[scene]], dim=-1),
        }
        return ShardData(scenes=scenes, trials=trials, assets=[ASSETS[i][0] for i in pick],
                         categories=[ASSETS[i][1] for i in pick])


def overwrite_row(path: str | os.PathLike, dataset: str, row: int, value: float = math.nan) -> None:
    """Write ``value`` (float32) over row ``row`` of ``dataset`` of an HDF5 shard, in place: the
    bytes inside its (uncompressed) chunk change, the file's size does not, as in a disk or copy
    fault."""
    import h5py
    import numpy as np

    with h5py.File(path, "r") as f:
        ds = f[dataset]
        assert ds.dtype == np.float32 and ds.compression is None, dataset
        start = row // ds.chunks[0] * ds.chunks[0]
        chunk = ds.id.get_chunk_info_by_coord((start,) + (0,) * (ds.ndim - 1))
        width = int(np.prod(ds.shape[1:], dtype=np.int64))
        offset = chunk.byte_offset + (row - start) * width * 4
    with open(path, "r+b") as f:
        f.seek(offset)
        f.write(np.full(width, value, dtype=np.float32).tobytes())


def snapshot(root: str | os.PathLike) -> dict[str, bytes]:
    """Every file under ``root`` by relative path, with its bytes (to assert nothing changed)."""
    from pathlib import Path

    root = Path(root)
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def main(argv: list[str]) -> int:
    """``python tests/data/interaction_synth.py OUT POSITIVES [RANK WORLD]``: a collection, or
    rank RANK of a WORLD-rank sharded one (the SIGKILL tests' child)."""
    import h5py

    from dualwarp.trials.collect import collect, collect_sharded

    # With DUALWARP_TEST_STOP_ROUND=r, the writer stops itself (SIGSTOP) right after writing the
    # first dataset of round r's shard, so the parent's SIGKILL lands mid-shard deterministically,
    # however loaded the machine is. The store code itself is unchanged.
    create = h5py.Group.create_dataset
    stop_round = os.environ.get("DUALWARP_TEST_STOP_ROUND")
    stop_name = None if stop_round is None else f".shard-{int(stop_round):06d}.h5.tmp"

    def stopping_create(self, *args, **kwargs):
        result = create(self, *args, **kwargs)
        if stop_name is not None and os.path.basename(self.file.filename) == stop_name:
            os.kill(os.getpid(), signal.SIGSTOP)
        return result

    h5py.Group.create_dataset = stopping_create
    out, positives = argv[0], int(argv[1])
    source = SyntheticSource(pairs=256, points=2048, trials_per_scene=1, positive_rate=0.05)
    if len(argv) > 2:
        collect_sharded(source, out, positives=positives, rank=int(argv[2]), world=int(argv[3]), seed=7,
                        progress=False)
    else:
        collect(source, out, positives=positives, seed=7, progress=False)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""``dualwarp trials``: one batch of random, collaboration-checked dual-gripper trials.

Draws objects from the catalog, settles them, scans each with the paper's camera, samples a
random interaction per object, runs it with the two solo replays, and prints a per-category
summary (valid trials, pair successes, positives, invalid reasons).
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

from dualwarp.cli import plain
from dualwarp.sim.kernels import INVALID_REASONS
from dualwarp.tasks import task_names


def add_batch_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="pushing", choices=task_names())
    parser.add_argument(
        "--trials", type=int, default=None, help="trials in the batch (default 8 CPU, 4096 CUDA)"
    )
    parser.add_argument(
        "--points", type=int, default=None, help="scan points after FPS (default 512 CPU, 8192 CUDA)"
    )
    parser.add_argument(
        "--image-size", type=int, default=None, help="camera pixels a side (default 96 CPU, 448 CUDA)"
    )
    parser.add_argument("--split", default="train", help="catalog split: train, test_shapes, test_categories")
    parser.add_argument("--device", default=None, help="torch/Warp device (default: CUDA when available)")
    parser.add_argument("--seed", type=int, default=0)


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "trials", help="run one batch of random dual-gripper trials", description=plain(__doc__)
    )
    add_batch_arguments(parser)
    parser.set_defaults(func=main)
    return parser


def run_batch(args: argparse.Namespace):
    """Run one round of ``args.trials`` random trials; returns (ShardData, seconds, device)."""
    import torch

    from dualwarp.trials.collect import EngineRoundSource, EngineSourceConfig

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    cpu = device.startswith("cpu")
    config = EngineSourceConfig(
        pairs_per_round=args.trials or (8 if cpu else 4096),
        points=args.points or (512 if cpu else 8192),
        image_size=args.image_size or (96 if cpu else 448),
        split=args.split,
    )
    t0 = time.perf_counter()
    source = EngineRoundSource(args.task, config=config, device=device)
    shard = source.run_round(0, seed=args.seed).cpu()
    return shard, time.perf_counter() - t0, device


def print_summary(shard, seconds: float, task: str, device: str) -> None:
    trials = shard.trials
    scene_category = [shard.categories[int(s)] for s in trials["scene"]]
    rows: dict[str, Counter] = {}
    for i, category in enumerate(scene_category):
        c = rows.setdefault(category, Counter())
        c["trials"] += 1
        c["valid"] += int(trials["valid"][i])
        c["pair"] += int(trials["success"][i] & trials["valid"][i])
        c["positive"] += int(trials["positive"][i])
        reason = int(trials["invalid_reason"][i])
        for bit, name in INVALID_REASONS.items():
            if reason & bit:
                c[name] += 1
    print(f"{task}: {shard.trial_count} trials on {device} in {seconds:.1f} s (build, settle, scan, run)")
    print(f"{'category':<14}{'trials':>7}{'valid':>7}{'pair ok':>8}{'positive':>9}  invalid reasons")
    for category in sorted(rows):
        c = rows[category]
        reasons = ", ".join(f"{name} {c[name]}" for name in INVALID_REASONS.values() if c[name]) or "-"
        print(f"{category:<14}{c['trials']:>7}{c['valid']:>7}{c['pair']:>8}{c['positive']:>9}  {reasons}")


def main(args: argparse.Namespace) -> int:
    shard, seconds, device = run_batch(args)
    print_summary(shard, seconds, args.task, device)
    return 0

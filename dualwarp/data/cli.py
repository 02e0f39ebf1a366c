"""``dualwarp collect``: random interaction data for one task, resumable, with exact positive counts."""

from __future__ import annotations

import argparse
import json

from dualwarp.data.store import TASKS

DEFAULTS = {
    # (pairs per round, points per scan) by device kind
    "cuda": (1024, 8192),
    "cpu": (16, 1024),
}


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``collect`` sub-command to ``subparsers``."""
    p = subparsers.add_parser(
        "collect",
        help="collect random dual-gripper interactions into an HDF5 dataset",
        description=(
            "Run rounds of random dual-gripper trials (each checked with both solo replays) on the "
            "catalog's objects and append them to DIR until it holds exactly N positives. Killed at "
            "any moment and started again with the same arguments, it resumes where it stopped."
        ),
    )
    p.add_argument("--task", required=True, choices=TASKS, help="task to collect")
    p.add_argument(
        "--positives", required=True, type=int, metavar="N", help="positives DIR must hold at the end"
    )
    p.add_argument("--out", required=True, metavar="DIR", help="dataset directory (created or resumed)")
    p.add_argument(
        "--pairs-per-round", type=int, metavar="W", help="trials per round (default 1024 on CUDA, 16 on CPU)"
    )
    p.add_argument("--points", type=int, help="points per scan after FPS (default 8192 on CUDA, 1024 on CPU)")
    p.add_argument("--device", help="torch/Warp device, e.g. cuda:0 or cpu (default: CUDA when available)")
    p.add_argument(
        "--seed", type=int, default=0, help="collection seed; round r uses a seed derived from (seed, r)"
    )
    p.add_argument("--split", default="train", help="catalog split of the objects (default train)")
    p.add_argument("--image-size", type=int, default=448, help="camera resolution in pixels (default 448)")
    p.add_argument(
        "--keep-negatives",
        type=float,
        default=1.0,
        metavar="P",
        help="store each non-positive trial with probability P (all are counted; default 1)",
    )
    p.add_argument("--max-rounds", type=int, help="stop after this many rounds (exit status 1 if short)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--sampler",
        choices=("random", "rl"),
        default="random",
        help="how actions are chosen: random (the paper's sampler) or rl (PPO orientations over a "
        "single-gripper prior's contact points; trains or loads it under --rl-dir)",
    )
    from dualwarp.rl.options import add_rl_arguments

    add_rl_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``dualwarp collect`` with parsed ``args``."""
    import torch

    from dualwarp.data.collect import EngineRoundSource, EngineSourceConfig, collect
    from dualwarp.data.report import rates_table
    from dualwarp.data.store import InteractionStore

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    pairs, points = DEFAULTS["cpu" if device.startswith("cpu") else "cuda"]
    config = EngineSourceConfig(
        pairs_per_round=args.pairs_per_round or pairs,
        points=args.points or points,
        split=args.split,
        image_size=args.image_size,
    )
    source = EngineRoundSource(args.task, config=config, device=device)
    if args.sampler == "rl":
        from dualwarp.rl.collect import rl_source_from_args

        source = rl_source_from_args(source, args)
    summary = collect(
        source,
        args.out,
        positives=args.positives,
        seed=args.seed,
        keep_negatives=args.keep_negatives,
        max_rounds=args.max_rounds,
        progress=not args.no_progress,
    )
    rate = summary.trials_run / summary.seconds if summary.seconds > 0 else 0.0
    print(
        json.dumps(
            {
                "out": str(args.out),
                "positives": summary.positives,
                "trials_stored": summary.trials_stored,
                "rounds_this_run": summary.rounds,
                "trials_this_run": summary.trials_run,
                "seconds": round(summary.seconds, 2),
                "trials_per_s": round(rate, 2),
            }
        )
    )
    print(rates_table(InteractionStore(args.out)))
    if not summary.complete:
        print(f"stopped by --max-rounds with {summary.positives} of {args.positives} positives; "
              "run the same command again to continue")
        return 1
    return 0

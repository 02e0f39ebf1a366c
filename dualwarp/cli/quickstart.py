"""``dualwarp quickstart``: the main job on a small default (CPU is fine).

1. Regenerates the default procedural scene set and the catalog (deterministic: it reproduces the
   committed files under ``scenes/``).
2. Runs one parallel batch of random, collaboration-checked pushing trials on it and prints the
   per-category outcome.

The full pipeline (data, training, adaptation, evaluation) will replace step 2.
"""

from __future__ import annotations

import argparse
import time

from dualwarp.cli.trials import add_batch_arguments, print_summary, run_batch


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "quickstart", help="build the scenes and run one trial batch", description=__doc__
    )
    add_batch_arguments(parser)
    parser.set_defaults(func=main)
    return parser


def main(args: argparse.Namespace) -> int:
    from dualwarp.scenes.catalog import build_default

    t0 = time.perf_counter()
    catalog = build_default()
    print(f"scenes: {len(catalog.entries)} assets rebuilt in {time.perf_counter() - t0:.1f} s")
    shard, seconds, device = run_batch(args)
    print_summary(shard, seconds, args.task, device)
    return 0

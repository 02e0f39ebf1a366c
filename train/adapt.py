"""Collaborative adaptation of a trained DualAfford run (the paper's last training step).

Usage::

    python train/adapt.py --task pushing --perception runs/push/train --out runs/push/adapt --rounds 5

Reads the training run's six networks, then repeats: draw training states on the engine, let
M1 + M2 propose a pair for each, execute them all in parallel, fine-tune C2 on the outcomes (BCE)
and re-distil A2, C1 and A1. Resumes from ``--out`` (a finished round is never repeated). The
adapted run loads with ``dualwarp.models.inference.load_perception(OUT)`` and evaluates as "Ours"
(``dualwarp evaluate --methods ours --adapted OUT``).
"""

from __future__ import annotations

import argparse
import sys

from dualwarp.adaptation import AdaptationConfig, adapt
from dualwarp.cli.options import add_device, add_options, build
from dualwarp.config import CommandParser
from dualwarp.tasks import task_names


def main(argv: list[str] | None = None) -> int:
    p = CommandParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, choices=task_names())
    p.add_argument("--perception", required=True, help="training run directory (all stages finished)")
    p.add_argument("--out", required=True, help="adaptation directory (resumed when it exists)")
    add_device(p, "torch device")
    add_options(p.add_argument_group("adaptation (AdaptationConfig)"), AdaptationConfig)
    args = p.parse_args(argv)
    cfg = build(args, AdaptationConfig, parser=p)
    from dualwarp.models.checkpoint import CheckpointError

    try:
        s = adapt(args.perception, args.out, task=args.task, config=cfg, device=args.device)
    except (CheckpointError, ValueError) as e:
        print(f"adapt: {e}", file=sys.stderr)
        return 2
    print(f"adapt: {s.rounds_done} rounds done ({s.rounds_run} this call, {s.seconds:.1f} s); "
          f"positive rate of the proposals per round: {[round(r, 4) for r in s.proposal_positive_rate]}")
    return 0


if __name__ == "__main__":
    from dualwarp.warp_interop import quiet_warp

    quiet_warp()  # DUALWARP_VERBOSE=1 keeps Warp's banner and module lines
    sys.exit(main())

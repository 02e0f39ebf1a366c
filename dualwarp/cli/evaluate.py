"""``dualwarp evaluate``: sample-success-rate of methods on seeded configurations, tables and chart.

Example (the paper's protocol on the GPU)::

    dualwarp evaluate --task pushing --methods random,heuristic,m-where2act,ours-no-ca,ours \\
        --where2act RUN/where2act/last.pt --perception RUN/train --adapted RUN/adapt --out RUN/evaluate
"""

from __future__ import annotations

import argparse
import sys

from dualwarp.cli import plain
from dualwarp.cli.options import add_options, options_of
from dualwarp.evaluation.methods import METHOD_NAMES
from dualwarp.evaluation.protocol import EvaluationConfig
from dualwarp.tasks import task_names


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``evaluate`` sub-parser."""
    p = subparsers.add_parser("evaluate", help="sample-success-rate of methods on seeded configurations",
                              description=plain(__doc__),
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, choices=task_names())
    p.add_argument("--methods", default="random,heuristic",
                   help=f"comma-separated, from {','.join(METHOD_NAMES)} (default: random,heuristic)")
    p.add_argument("--where2act", help="M-Where2Act checkpoint file (for m-where2act)")
    p.add_argument("--perception", help="training run directory (for ours-no-ca)")
    p.add_argument("--adapted", help="adapted run directory (for ours)")
    p.add_argument("--out", required=True, help="directory for results.{json,md,csv,png}")
    p.add_argument("--device", default=None, help="cpu or cuda[:N] (default: cuda when available)")
    p.add_argument("--no-records", action="store_true", help="do not append benchmark records")
    protocol = p.add_argument_group("protocol (EvaluationConfig)")
    add_options(protocol, EvaluationConfig, skip=("task_overrides",))
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from dualwarp.evaluation.methods import build_methods
    from dualwarp.evaluation.protocol import evaluate
    from dualwarp.evaluation.report import markdown_table, write_results
    from dualwarp.models.checkpoint import CheckpointError

    device = args.device
    if device is None:
        import torch

        device = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        methods = build_methods([m.strip() for m in args.methods.split(",") if m.strip()],
                                where2act=args.where2act, perception=args.perception, adapted=args.adapted,
                                device=device)
        cfg = EvaluationConfig(**options_of(args, EvaluationConfig, skip=("task_overrides",)))
    except (ValueError, CheckpointError) as e:
        print(f"dualwarp evaluate: {e}", file=sys.stderr)
        return 2
    result = evaluate(args.task, methods, config=cfg, device=device)
    paths = write_results(result, args.out, records=not args.no_records)
    print(markdown_table(result))
    print(f"wrote {', '.join(str(p) for p in paths.values())} in {result.seconds:.1f} s")
    return 0

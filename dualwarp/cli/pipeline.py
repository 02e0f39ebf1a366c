"""``dualwarp pipeline``: the command line of :mod:`dualwarp.pipeline`."""

from __future__ import annotations

import argparse
import json
import sys

from dualwarp import pipeline as _pipeline
from dualwarp.pipeline import PRESETS, STAGE_ORDER, PipelineError, PipelineIncomplete, run_pipeline
from dualwarp.tasks import task_names


def _parse_set(items: list[str]) -> dict:
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected stage.field=value")
        key, value = item.split("=", 1)
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``pipeline`` sub-parser."""
    p = subparsers.add_parser(
        "pipeline",
        help="scenes -> data -> training -> adaptation -> evaluation, resumable",
        description=_pipeline.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--task", required=True, choices=task_names())
    p.add_argument("--preset", default="smoke", choices=tuple(PRESETS))
    p.add_argument("--run-dir", required=True, help="directory of the run (resumed when it exists)")
    p.add_argument(
        "--until",
        choices=STAGE_ORDER,
        default=None,
        help="stop after this stage (e.g. to keep each GPU call under 10 minutes)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="STAGE.FIELD=VALUE",
        help="override a preset field (JSON value), repeatable",
    )
    p.add_argument("--device", default=None, help="override the preset's device (cpu, cuda)")
    p.add_argument(
        "--records",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="append the evaluation and wall-time records to benchmarks/results.jsonl (default: "
        "only for --preset full)",
    )
    p.set_defaults(func=_run)
    return p


def _run(args) -> int:
    try:
        overrides = _parse_set(args.set)
        if args.device is not None:
            overrides["device"] = args.device
        stages = STAGE_ORDER[: STAGE_ORDER.index(args.until) + 1] if args.until else None
        times = run_pipeline(args.task, args.run_dir, preset=args.preset, overrides=overrides, stages=stages,
                             records=args.records)
    except PipelineIncomplete as e:
        print(f"dualwarp pipeline: {e}", file=sys.stderr)
        return 3
    except (PipelineError, ValueError) as e:
        print(f"dualwarp pipeline: {e}", file=sys.stderr)
        return 2
    print("pipeline: " + ", ".join(f"{s} {t:.1f} s" for s, t in times.items()))
    return 0

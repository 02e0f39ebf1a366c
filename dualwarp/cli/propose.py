"""``dualwarp propose``: propose a dual-gripper action pair for a point-cloud file.

Example::

    dualwarp propose --checkpoint runs/push --scan scan.ply --task 1,0,0
    dualwarp propose --checkpoint runs/rotate --scan scans.npy --task 0.5 --camera-yaw 3.14 --out pairs.json

The scan is [N, 3] (or [S, N, 3] in a .npy for S scans at once), in metres, either already in the
camera-base orientation (z up, x the camera's horizontal forward axis) or in a z-up world frame
with ``--camera-yaw`` giving the camera's forward yaw. It is farthest-point resampled to
``--points``, centred, and the proposal is reported in the scan's own frame: contact points [m],
rotation matrices (columns: approach, finger, approach x finger), C2's and C1's scores and the
indices of the contact points in the input cloud.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings
from dataclasses import dataclass, field

from dualwarp.cli import plain
from dualwarp.cli.options import UsageError, add_device, add_options, add_seed, build, output_type
from dualwarp.config import bounds, on_cpu
from dualwarp.io import write_atomic
from dualwarp.sensing.scan import CPU_SCAN_POINTS, SCAN_POINTS


@dataclass
class ScanInput:
    """How a scan file is brought to the networks (``dualwarp propose``, ``dualwarp viz affordance``)."""

    points: int = field(default=SCAN_POINTS, metadata=bounds(ge=2) | on_cpu(CPU_SCAN_POINTS))
    """Points the scan is farthest-point resampled to (at least the backbone's first level)."""
    camera_yaw: float | None = None
    """Yaw of the camera's horizontal forward axis about world z [rad] when the scan is in a z-up
    world frame; none: the scan is in the camera-base orientation already."""


def task_numbers(text: str) -> list[float]:
    """``--task`` text as finite numbers (an ``argparse`` ``type``: refused while parsing)."""
    try:
        values = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers (got {text!r})") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected finite comma-separated numbers, not NaN or inf "
                                         f"(got {text!r})")
    return values


def add_scan_arguments(p: argparse.ArgumentParser) -> None:
    """``--scan``, ``--task`` and :class:`ScanInput`'s options."""
    p.add_argument("--scan", required=True, help="point cloud: .npy [N, 3] or [S, N, 3], or .ply")
    p.add_argument("--task", required=True, type=task_numbers, metavar="L",
                   help="task parameter l: comma-separated unit vector (pushing, toppling, picking-up) "
                        "or an angle [rad] (rotating), in the scan's frame; finite numbers")
    add_options(p, ScanInput)


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``propose`` sub-command."""
    from dualwarp.models.inference import ProposalConfig

    p = subparsers.add_parser("propose", help="propose a dual-gripper action pair for a point-cloud file",
                              description=plain(__doc__.split("\n\n")[0]))
    p.add_argument("--checkpoint", required=True, help="training run directory (holds <stage>/last.pt)")
    add_scan_arguments(p)
    add_device(p, "torch device")
    p.add_argument("--backend", choices=("warp", "torch"), default=None, help="point-op backend override")
    add_seed(p, "sampling seed")
    add_options(p.add_argument_group("sampling (ProposalConfig)"), ProposalConfig)
    p.add_argument("--out", type=output_type(directory=False), default=None,
                   help="also write the result as JSON to this file")
    p.set_defaults(func=run)
    return p


def parse_task(values: list[float], task_dim: int, task_name: str) -> list[float]:
    """``--task``'s numbers (:func:`task_numbers`) as ``task_dim`` numbers of the checkpoint's task
    (unit-normalised for vector tasks); :class:`UsageError` naming what the task takes otherwise."""
    shown = ",".join(f"{v:g}" for v in values)
    if len(values) != task_dim:
        kind = "an angle [rad]" if task_dim == 1 else f"a {task_dim}-vector"
        raise UsageError(f"--task {shown}: the checkpoint is for {task_name!r}, which takes {kind}, "
                         f"got {len(values)} number(s)")
    if task_dim == 3:
        norm = sum(v * v for v in values) ** 0.5
        if norm < 1e-9:
            raise UsageError(f"--task {shown}: a direction must be non-zero")
        values = [v / norm for v in values]
    return values


def load_inputs(args: argparse.Namespace, nets):
    """(scan [S, N, 3], task numbers, ScanInput) of ``args`` for networks ``nets``, checked:
    :class:`UsageError` for a bad scan file, task parameter or point count."""
    from dualwarp.models.inference import ScanError, load_scan

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UserWarning)
            scan = load_scan(args.scan)
    except ScanError as e:
        raise UsageError(f"--scan: {e}") from None
    for w in caught:
        print(f"dualwarp {args.command}: warning: {w.message}", file=sys.stderr)
    task = parse_task(args.task, nets.config.task_dim, nets.config.task)
    scan_input = build(args, ScanInput, device=str(next(nets.parameters()).device))
    first = nets.config.backbone.npoints[0]
    if scan_input.points < first:
        raise UsageError(f"--points {scan_input.points}: the backbone's first level takes {first} points; "
                         f"allowed: {first} or more")
    return scan, task, scan_input


PROPOSAL_ROWS = (("p1", "p1_index"), ("R1",), ("p2", "p2_index"), ("R2",), ("score", "first_score"))
"""How :func:`format_result` lays out a proposal: the keys of each row."""


def short_floats(value):
    """``value`` (a float or nested lists of them, computed in float32) with each float written as
    the shortest decimal that reads back as the same float32 (``0.12345679``, not
    ``0.12345679104328156``): nothing of the result is lost, and the rows stay short."""
    import numpy as np

    if isinstance(value, list):
        return [short_floats(v) for v in value]
    return float(str(np.float32(value)))


def format_result(result: dict) -> str:
    """``result`` as JSON text in compact rows: a line per top-level key, a proposal in the rows of
    :data:`PROPOSAL_ROWS` (its point and contact index, its rotation matrix, ...), not a number a line."""

    def pair(key, value) -> str:
        return f"{json.dumps(key)}: {json.dumps(value)}"

    def block(proposal: dict) -> str:
        rows = [row for row in PROPOSAL_ROWS if all(k in proposal for k in row)]
        listed = {k for row in rows for k in row}
        rows += [(k,) for k in proposal if k not in listed]
        return "    {" + ",\n     ".join(", ".join(pair(k, proposal[k]) for k in row) for row in rows) + "}"

    entries = []
    for key, value in result.items():
        if key == "proposals" and value:
            entries.append(f"  {json.dumps(key)}: [\n" + ",\n".join(map(block, value)) + "\n  ]")
        else:
            entries.append(f"  {pair(key, value)}")
    return "{\n" + ",\n".join(entries) + "\n}"


def run(args: argparse.Namespace) -> int:
    """Run ``dualwarp propose``; prints the result as JSON. Returns the exit code."""
    import torch
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # stdout carries the JSON result: no Warp banner on it

    from dualwarp.models.checkpoint import CheckpointError
    from dualwarp.models.inference import (
        ProposalConfig,
        load_perception,
        prepare_scans,
        propose,
        task_to_camera_base,
    )
    from dualwarp.runtime import default_device

    device = torch.device(args.device or default_device())
    cfg = build(args, ProposalConfig)
    try:
        nets = load_perception(args.checkpoint, device=device, backend=args.backend)
    except CheckpointError as e:
        raise UsageError(f"--checkpoint: {e}") from None
    scan, task, scan_input = load_inputs(args, nets)
    backend = nets.config.backbone.backend
    pts = torch.from_numpy(scan).to(device)
    if pts.shape[1] < scan_input.points:
        print(f"dualwarp propose: note: {pts.shape[1]} points a scan, fewer than --points "
              f"{scan_input.points}; points are repeated", file=sys.stderr)
    prep = prepare_scans(pts, num_points=scan_input.points, camera_yaw=scan_input.camera_yaw, backend=backend)
    l_cb = task_to_camera_base(torch.tensor(task, device=device), nets.config.task, scan_input.camera_yaw)
    gen = torch.Generator(device=device).manual_seed(args.seed)
    out = propose(nets, prep.pcs, l_cb, config=cfg, generator=gen)
    pair = prep.pair_to_input(out.pair)
    result = {
        "task_name": nets.config.task,
        "task": task,
        "checkpoint": os.fspath(args.checkpoint),
        "scan": os.fspath(args.scan),
        "frame": ("world (camera yaw given)" if scan_input.camera_yaw is not None
                  else "camera-base (as given)"),
        "proposals": [
            {
                "p1": short_floats(pair.p1[i].tolist()), "p1_index": int(pair.index1[i]),
                "R1": short_floats(pair.R1[i].tolist()),
                "p2": short_floats(pair.p2[i].tolist()), "p2_index": int(pair.index2[i]),
                "R2": short_floats(pair.R2[i].tolist()),
                "score": short_floats(float(out.score[i])),
                "first_score": short_floats(float(out.first_score[i])),
            }
            for i in range(pair.count)
        ],
    }
    text = format_result(result)
    print(text)
    if args.out:
        write_atomic(args.out, text + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``dualwarp propose ARGV`` (``python -m dualwarp.cli.propose ...`` and the thin scripts): the top-level
    command line's parsing and one-line errors."""
    from dualwarp.cli import main as dualwarp_main

    return dualwarp_main(["propose", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())

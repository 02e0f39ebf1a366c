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
import os
import sys

from dualwarp.cli import plain
from dualwarp.io import write_atomic


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``propose`` sub-command."""
    p = subparsers.add_parser("propose", help="propose a dual-gripper action pair for a point-cloud file",
                              description=plain(__doc__.split("\n\n")[0]))
    p.add_argument("--checkpoint", required=True, help="training run directory (holds <stage>/last.pt)")
    p.add_argument("--scan", required=True, help="point cloud: .npy [N, 3] or [S, N, 3], or .ply")
    p.add_argument("--task", required=True,
                   help="task parameter l: comma-separated unit vector (pushing, toppling, picking-up) "
                        "or an angle [rad] (rotating), in the scan's frame")
    p.add_argument("--camera-yaw", type=float, default=None,
                   help="yaw [rad] of the camera's horizontal forward axis when the scan is in a world frame")
    p.add_argument("--points", type=int, default=8192, help="points after resampling (default 8192)")
    p.add_argument("--device", default=None, help="torch device (default: cuda if available, else cpu)")
    p.add_argument("--backend", choices=("warp", "torch"), default=None, help="point-op backend override")
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument("--first-proposals", type=int, default=100, help="P1 proposals a first point")
    p.add_argument("--second-proposals", type=int, default=100, help="P2 proposals a second point")
    p.add_argument("--out", default=None, help="also write the result as JSON to this file")
    p.set_defaults(func=run)
    return p


def parse_task(text: str, task_dim: int, task_name: str) -> list[float]:
    """Parse ``--task`` into ``task_dim`` numbers (unit-normalised for vector tasks)."""
    try:
        values = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise ValueError(f"--task {text!r}: expected comma-separated numbers") from None
    if len(values) != task_dim:
        kind = "an angle [rad]" if task_dim == 1 else f"a {task_dim}-vector"
        raise ValueError(f"--task {text!r}: the checkpoint is for {task_name!r}, which takes {kind}, "
                         f"got {len(values)} number(s)")
    if task_dim == 3:
        norm = sum(v * v for v in values) ** 0.5
        if norm < 1e-9:
            raise ValueError(f"--task {text!r}: a direction must be non-zero")
        values = [v / norm for v in values]
    return values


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
        ScanError,
        load_perception,
        load_scan,
        prepare_scans,
        propose,
        task_to_camera_base,
    )

    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    try:
        nets = load_perception(args.checkpoint, device=device, backend=args.backend)
        scan = load_scan(args.scan)
        task = parse_task(args.task, nets.config.task_dim, nets.config.task)
        if args.points < nets.config.backbone.npoints[0]:
            raise ValueError(f"--points {args.points} is below the backbone's first level "
                             f"({nets.config.backbone.npoints[0]} points)")
    except (CheckpointError, ScanError, ValueError) as e:
        print(f"dualwarp propose: error: {e}", file=sys.stderr)
        return 2
    backend = nets.config.backbone.backend
    pts = torch.from_numpy(scan).to(device)
    if pts.shape[1] < args.points:
        print(f"dualwarp propose: note: {pts.shape[1]} points a scan, fewer than --points {args.points}; "
              "points are repeated", file=sys.stderr)
    prep = prepare_scans(pts, num_points=args.points, camera_yaw=args.camera_yaw, backend=backend)
    l_cb = task_to_camera_base(torch.tensor(task, device=device), nets.config.task, args.camera_yaw)
    gen = torch.Generator(device=device).manual_seed(args.seed)
    cfg = ProposalConfig(first_proposals=args.first_proposals, second_proposals=args.second_proposals)
    out = propose(nets, prep.pcs, l_cb, config=cfg, generator=gen)
    pair = prep.pair_to_input(out.pair)
    result = {
        "task_name": nets.config.task,
        "task": task,
        "checkpoint": os.fspath(args.checkpoint),
        "scan": os.fspath(args.scan),
        "frame": "world (camera yaw given)" if args.camera_yaw is not None else "camera-base (as given)",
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
    """Standalone entry (``python -m dualwarp.cli.propose ...``) until the top-level CLI lists it."""
    parser = argparse.ArgumentParser(prog="dualwarp")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    from dualwarp.warp_interop import quiet_warp

    quiet_warp()  # DUALWARP_VERBOSE=1 keeps Warp's banner and module lines
    sys.exit(main())

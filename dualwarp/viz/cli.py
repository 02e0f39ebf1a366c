"""``dualwarp viz``: rerun recordings of rollouts and perception maps (and README pictures).

    dualwarp viz rollout --task pushing --trials 4 --out rollout.rrd [--solo] [--png docs/rollout.png]
    dualwarp viz affordance --checkpoint RUN --scan FILE --task 1,0,0 --out heat.rrd [--png docs/heatmaps.png]
    dualwarp viz affordance --untrained --scan scan.npy --task 1,0,0 --png docs/heatmaps.png

``rollout`` runs one random round (the data collection's :class:`EngineRoundSource`: catalog
objects, random cameras, scans and interactions) with a :class:`RolloutRecorder` on the engine
and logs the recorded worlds; ``--save-scan`` keeps trial 0's point cloud (camera-base frame,
centred, .npy) for ``affordance``. Output: an .rrd file by default; ``--spawn``, ``--serve-web``
or ``--connect URL`` instead. rerun is needed only here (``pip install rerun-sdk``).
"""

from __future__ import annotations

import argparse
import sys

from dualwarp.viz.output import RerunMissing, add_output_arguments


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``viz`` command with its ``rollout`` and ``affordance`` sub-commands."""
    p = subparsers.add_parser(
        "viz",
        help="write rerun recordings of rollouts, scans and affordance heatmaps",
        description=__doc__.split("\n\n")[0],
    )
    sub = p.add_subparsers(dest="viz_command", metavar="VIEW", required=True)

    r = sub.add_parser("rollout", help="run a random trial batch and record it")
    r.add_argument("--task", default="pushing", choices=("pushing", "rotating", "toppling", "picking-up"))
    r.add_argument(
        "--trials", type=int, default=4, help="trials B in the batch (all recorded unless --record)"
    )
    r.add_argument("--record", type=int, default=None, help="record only the first N trials")
    r.add_argument("--stride", type=int, default=10, help="record every N simulation steps")
    r.add_argument("--solo", action="store_true", help="also record the solo-replay worlds")
    r.add_argument("--device", default=None, help="warp/torch device (default cuda if present, else cpu)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--points", type=int, default=2048, help="points a scan")
    r.add_argument("--image-size", type=int, default=224, help="camera image size [pixels]")
    r.add_argument("--split", default="train")
    r.add_argument("--save-scan", default=None, help="write trial 0's cloud (camera-base, .npy)")
    r.add_argument(
        "--png",
        default=None,
        help="also render frames of one pair world (the first successful valid one, else the first "
        "valid one, else trial 0) to this PNG (matplotlib)",
    )
    add_output_arguments(r, default_out="rollout.rrd")
    r.set_defaults(func=run_rollout)

    a = sub.add_parser("affordance", help="A1/A2/C1/C2 heatmaps and P1/P2 proposals of a scan")
    src = a.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="training run directory (holds <stage>/last.pt)")
    src.add_argument("--untrained", action="store_true", help="randomly initialised networks (labelled so)")
    a.add_argument("--net-task", default="pushing", help="task of --untrained networks")
    a.add_argument("--scan", required=True, help="point cloud: .npy [N, 3] (first of [S, N, 3]) or .ply")
    a.add_argument("--task", required=True, help="task parameter l (comma-separated vector, or angle [rad])")
    a.add_argument(
        "--camera-yaw", type=float, default=None, help="camera yaw [rad] if the scan is in a world frame"
    )
    a.add_argument("--points", type=int, default=2048, help="points after resampling")
    a.add_argument("--proposals", type=int, default=20, help="P1 / P2 proposals a point")
    a.add_argument("--device", default=None)
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--png", default=None, help="also render the maps to this PNG (matplotlib)")
    add_output_arguments(a, default_out="heatmaps.rrd")
    a.set_defaults(func=run_affordance)
    return p


def _fail(msg: str) -> int:
    print(f"dualwarp viz: error: {msg}", file=sys.stderr)
    return 2


def record_random_round(
    task: str,
    trials: int,
    *,
    record: int | None = None,
    stride: int = 10,
    solo: bool = False,
    device: str | None = None,
    seed: int = 0,
    points: int = 2048,
    image_size: int = 224,
    split: str = "train",
):
    """Run one random collection round with a recorder attached.

    Returns:
        (source, recorder, data): the :class:`EngineRoundSource`, the :class:`RolloutRecorder`
        holding the round, and the round's :class:`ShardData`.
    """
    from dualwarp.data.collect import EngineRoundSource, EngineSourceConfig
    from dualwarp.viz.recorder import RolloutRecorder

    cfg = EngineSourceConfig(pairs_per_round=trials, points=points, image_size=image_size, split=split)
    source = EngineRoundSource(task, config=cfg, device=device)
    rec = RolloutRecorder(range(min(trials, record or trials)), stride=stride, solo=solo)
    source.engine.set_recorder(rec)
    data = source.run_round(0, seed)
    return source, rec, data


def pick_world(rnd) -> int:
    """Recorded pair world to picture: the first valid successful one, else the first valid, else 0."""
    pair = [i for i, role in enumerate(rnd.roles) if role == "pair"]
    o = rnd.outcome
    for want in (lambda i: bool(o["valid"][i]) and bool(o["success"][i]), lambda i: bool(o["valid"][i])):
        for i in pair:
            if want(i):
                return i
    return 0


def run_rollout(args: argparse.Namespace) -> int:
    """``dualwarp viz rollout``."""
    if args.trials < 1 or args.stride < 1 or (args.record is not None and args.record < 1):
        return _fail(
            f"--trials, --stride and --record must be >= 1, got {args.trials}, {args.stride}, {args.record}"
        )
    try:
        from dualwarp.viz.output import close_recording, recording_from_args

        rec_stream = recording_from_args("dualwarp_rollout", args)
    except (RerunMissing, ValueError) as e:
        return _fail(str(e))
    import numpy as np

    from dualwarp.viz.rollout import log_rollout, meshes_for_engine, rollout_blueprint

    source, recorder, data = record_random_round(
        args.task,
        args.trials,
        record=args.record,
        stride=args.stride,
        solo=args.solo,
        device=args.device,
        seed=args.seed,
        points=args.points,
        image_size=args.image_size,
        split=args.split,
    )
    rnd = recorder.rounds[-1]
    meshes = meshes_for_engine([e.path for e in source.entries])
    paths = log_rollout(rec_stream, rnd, meshes=meshes, gripper=source.engine.gripper)
    rec_stream.send_blueprint(rollout_blueprint(paths))
    close_recording(rec_stream)
    print(
        f"recorded {len(paths)} worlds x {recorder.frame_count} frames (stride {args.stride}) "
        f"of {args.task}: "
        f"success {rnd.outcome['success'].tolist()}, valid {rnd.outcome['valid'].tolist()}"
    )
    if args.out and not (args.spawn or args.serve_web or args.connect):
        print(f"wrote {args.out}")
    if args.save_scan:
        from dualwarp.io import atomic_file

        with atomic_file(args.save_scan, "wb") as f:
            np.save(f, data.scenes["points"][0].numpy().astype(np.float32))
        print(f"wrote {args.save_scan} (trial 0's cloud, camera-base frame, {data.assets[0]})")
    if args.png:
        from dualwarp.viz.render import render_rollout_png

        world = pick_world(rnd)
        out = render_rollout_png(rnd, args.png, meshes=meshes, gripper=source.engine.gripper, world=world)
        print(f"wrote {out} (trial {int(rnd.trials[world])})")
    return 0


def run_affordance(args: argparse.Namespace) -> int:
    """``dualwarp viz affordance``."""
    import torch

    from dualwarp.models.checkpoint import CheckpointError
    from dualwarp.models.cli import parse_task
    from dualwarp.models.inference import (
        ProposalConfig,
        ScanError,
        load_perception,
        load_scan,
        prepare_scans,
        task_to_camera_base,
    )
    from dualwarp.models.networks import NetworkConfig, PerceptionNetworks

    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    try:
        if args.checkpoint:
            nets = load_perception(args.checkpoint, device=device)
            label = f"trained networks ({args.checkpoint})"
        else:
            torch.manual_seed(args.seed)
            nets = PerceptionNetworks(NetworkConfig(task=args.net_task)).to(device).eval()
            label = "UNTRAINED networks (random initialisation)"
        scan = load_scan(args.scan)[:1]
        task = parse_task(args.task, nets.config.task_dim, nets.config.task)
        if args.points < nets.config.backbone.npoints[0]:
            raise ValueError(
                f"--points {args.points} is below the backbone's first level "
                f"({nets.config.backbone.npoints[0]} points)"
            )
        from dualwarp.viz.output import close_recording, recording_from_args

        rec_stream = recording_from_args("dualwarp_affordance", args)
    except (CheckpointError, ScanError, ValueError, RerunMissing) as e:
        return _fail(str(e))
    from dualwarp.viz.perception import log_perception_snapshot

    prep = prepare_scans(
        torch.from_numpy(scan).to(device),
        num_points=args.points,
        camera_yaw=args.camera_yaw,
        backend=nets.config.backbone.backend,
    )
    l_cb = task_to_camera_base(torch.tensor(task, device=device), nets.config.task, args.camera_yaw)
    gen = torch.Generator(device=device).manual_seed(args.seed)
    cfg = ProposalConfig(first_proposals=args.proposals, second_proposals=args.proposals)
    maps = log_perception_snapshot(rec_stream, nets, prep.pcs[0], l_cb, proposal_config=cfg, generator=gen)
    rec_stream.log(
        "perception/info", __import__("rerun").TextDocument(f"{label}; scan {args.scan}"), static=True
    )
    close_recording(rec_stream)
    print(
        f"logged A1/A2/C1/C2 maps of {prep.pcs.shape[1]} points and a proposal (C2 score "
        f"{maps.proposal['score']:.3f}) with {label}"
    )
    if args.png:
        from dualwarp.viz.render import render_heatmaps_png

        print(f"wrote {render_heatmaps_png(maps, args.png, title=label)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the thin scripts under ``viz/``: ``main(["rollout", ...])``."""
    parser = argparse.ArgumentParser(prog="dualwarp")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["viz", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args) or 0)


__all__ = ["main", "record_random_round", "register", "run_affordance", "run_rollout"]

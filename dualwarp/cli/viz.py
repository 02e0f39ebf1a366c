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

from dualwarp.cli import plain
from dualwarp.tasks import task_names
from dualwarp.viz.output import RerunMissing, add_output_arguments


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``viz`` command with its ``rollout`` and ``affordance`` sub-commands."""
    p = subparsers.add_parser(
        "viz",
        help="write rerun recordings of rollouts, scans and affordance heatmaps",
        description=plain(__doc__.split("\n\n")[0]),
    )
    sub = p.add_subparsers(dest="viz_command", metavar="VIEW", required=True)

    r = sub.add_parser("rollout", help="run a random trial batch and record it")
    r.add_argument("--task", default="pushing", choices=task_names())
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
    r.add_argument(
        "--policy",
        choices=("random", "heuristic"),
        default="random",
        help="random: a collection round (random cameras, scans and interactions); heuristic: the "
        "task's heuristic baseline from ground-truth pose and extents (no scan)",
    )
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
    from dualwarp.trials.collect import EngineRoundSource, EngineSourceConfig
    from dualwarp.viz.recorder import RolloutRecorder

    cfg = EngineSourceConfig(pairs_per_round=trials, points=points, image_size=image_size, split=split)
    source = EngineRoundSource(task, config=cfg, device=device)
    rec = RolloutRecorder(range(min(trials, record or trials)), stride=stride, solo=solo)
    source.engine.set_recorder(rec)
    data = source.run_round(0, seed).cpu()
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


def record_heuristic_round(
    trials: int,
    *,
    task: str = "pushing",
    record: int | None = None,
    stride: int = 10,
    solo: bool = False,
    device: str | None = None,
    seed: int = 0,
    split: str = "train",
):
    """Run one batch of ``task``'s heuristic baseline (random objects and task parameters), recorded.

    Returns:
        (entries, engine, recorder): the catalog entries (asset index order), the engine, and the
        :class:`RolloutRecorder` holding the round.
    """
    import torch

    from dualwarp.baselines.heuristic import heuristic_actions
    from dualwarp.scenes.catalog import Catalog
    from dualwarp.sim.engine import TrialEngine
    from dualwarp.tasks import get_task
    from dualwarp.viz.recorder import RolloutRecorder

    entries = list(Catalog.load().assets(task, split))
    if not entries:
        raise ValueError(f"catalog has no {split!r} {task} assets: run `dualwarp scenes build` first")
    rec = RolloutRecorder(range(min(trials, record or trials)), stride=stride, solo=solo)
    engine = TrialEngine(
        [e.path for e in entries], task=task, trial_count=trials, device=device, recorder=rec
    )
    dev = engine.torch_device
    g = torch.Generator().manual_seed(int(seed))
    index = torch.randint(0, len(entries), (trials,), generator=g)
    task_world = get_task(task).sample(trials, generator=g).to(dev)
    extents = torch.tensor([list(e.extents) for e in entries], dtype=torch.float32, device=dev)
    pose = engine.reset(index.to(dev))
    engine.run(heuristic_actions(task, pose, extents[index.to(dev)], task_world), task_world)
    return entries, engine, rec


def trial_line(trial: int, outcome: dict, reason_text) -> str:
    """The summary line of one recorded trial: its verdicts when valid; "invalid" and why otherwise
    (an invalid trial's success flags are no verdict).

    Args:
        trial: the trial's index.
        outcome: its ``success``, ``solo1``, ``solo2``, ``positive``, ``valid``, ``invalid_reason``.
        reason_text: names the flags of ``invalid_reason`` (``dualwarp.viz.rollout.invalid_reason_text``).
    """
    if not bool(outcome["valid"]):
        return f"trial {trial}: invalid: {reason_text(int(outcome['invalid_reason']))}"
    return (f"trial {trial}: success {bool(outcome['success'])}, solo1 {bool(outcome['solo1'])}, "
            f"solo2 {bool(outcome['solo2'])}, positive {bool(outcome['positive'])}")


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

    from dualwarp.viz.rollout import invalid_reason_text, log_rollout, meshes_for_engine, rollout_blueprint

    data = None
    if args.policy == "heuristic":
        if args.save_scan:
            return _fail("--policy heuristic takes no scan (--save-scan)")
        try:
            entries, engine, recorder = record_heuristic_round(
                args.trials,
                task=args.task,
                record=args.record,
                stride=args.stride,
                solo=args.solo,
                device=args.device,
                seed=args.seed,
                split=args.split,
            )
        except ValueError as e:
            return _fail(str(e))
    else:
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
        entries, engine = source.entries, source.engine
    rnd = recorder.rounds[-1]
    meshes = meshes_for_engine([e.path for e in entries])
    paths = log_rollout(rec_stream, rnd, meshes=meshes, gripper=engine.gripper)
    rec_stream.send_blueprint(rollout_blueprint(paths))
    close_recording(rec_stream)
    print(
        f"recorded {len(paths)} worlds x {recorder.frame_count} frames (stride {args.stride}) of {args.task}"
    )
    for i in (i for i, role in enumerate(rnd.roles) if role == "pair"):
        o = {k: v[i].item() for k, v in rnd.outcome.items() if v[i].dim() == 0}
        print("  " + trial_line(int(rnd.trials[i]), o, invalid_reason_text))
    if args.out and not (args.spawn or args.serve_web or args.connect):
        print(f"wrote {args.out}")
    if args.save_scan and data is not None:
        from dualwarp.io import atomic_file

        with atomic_file(args.save_scan, "wb") as f:
            np.save(f, data.scenes["points"][0].numpy().astype(np.float32))
        print(f"wrote {args.save_scan} (trial 0's cloud, camera-base frame, {data.assets[0]})")
    if args.png:
        from dualwarp.viz.render import render_rollout_png

        world = pick_world(rnd)
        out = render_rollout_png(rnd, args.png, meshes=meshes, gripper=engine.gripper, world=world)
        print(f"wrote {out} (trial {int(rnd.trials[world])})")
    return 0


def run_affordance(args: argparse.Namespace) -> int:
    """``dualwarp viz affordance``."""
    import torch

    from dualwarp.cli.propose import parse_task
    from dualwarp.models.checkpoint import CheckpointError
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

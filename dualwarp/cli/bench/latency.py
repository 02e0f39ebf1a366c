"""``dualwarp bench latency``: the options of :mod:`dualwarp.evaluation.latency`."""

from __future__ import annotations

from dualwarp.cli.options import add_device, add_no_record
from dualwarp.config import CommandParser, argument_type, bounds
from dualwarp.evaluation import latency as bench


def cloud_sizes(first_level: int):
    """The ``argparse`` ``type`` of ``--points``: comma-separated cloud sizes, each at least
    ``first_level`` (the backbone's first level keeps that many centres); the text back, as
    :func:`dualwarp.evaluation.latency.run` reads it."""

    def check(sizes: tuple[int, ...]) -> str:
        if not sizes or min(sizes) < first_level:
            raise ValueError(f"expected cloud sizes of at least {first_level} points (the backbone's "
                             "first level), e.g. 1024,2048")
        return ",".join(map(str, sizes))

    return argument_type(tuple[int, ...], check=check)


def build_parser(prog: str = "dualwarp bench latency") -> CommandParser:
    """The parser of ``dualwarp bench latency`` (its ``usage`` line names ``prog``)."""
    from dualwarp.models.pointnet2 import PointNet2Config

    p = CommandParser(prog=prog, description=bench.__doc__)
    add_device(p, "torch device")
    p.add_argument("--points", type=cloud_sizes(PointNet2Config().npoints[0]), default="1024,2048,4096,8192",
                   metavar="N1,N2,...",
                   help="comma-separated cloud sizes (default: 1024,2048,4096,8192)")
    p.add_argument("--scans", type=argument_type(int, bounds(ge=1)), default=4)
    p.add_argument("--repeats", type=argument_type(int, bounds(ge=1)), default=3)
    p.add_argument(
        "--where2act-cap",
        type=argument_type(int, bounds(ge=1)),
        default=2048,
        help="largest size M-Where2Act is timed at (its n x n x hidden grid: 2 GB a scan at 2048)",
    )
    # dualwarp.evaluation.latency.run reads no_records; --no-records, the old spelling, still works
    add_no_record(p, dest="no_records", old_flags=("--no-records",))
    return p


def main(argv: list[str] | None = None, *, prog: str = "dualwarp bench latency") -> int:
    """``dualwarp bench latency ARGV``: parse, then :func:`dualwarp.evaluation.latency.run`."""
    from dualwarp.runtime import resolve_device

    args = build_parser(prog).parse_args(argv)
    args.device = resolve_device(args.device)
    return bench.run(args)

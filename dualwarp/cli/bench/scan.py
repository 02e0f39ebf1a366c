"""``dualwarp bench scan``: the options of :mod:`dualwarp.bench.scan`."""

from __future__ import annotations

from dualwarp.bench import scan as bench
from dualwarp.bench.fps_variants import ALGORITHMS
from dualwarp.cli.options import add_device, add_no_record, add_seed, add_source_options
from dualwarp.config import CommandParser, argument_type, bounds
from dualwarp.sensing.camera import IMAGE_SIZE
from dualwarp.sensing.scan import SCAN_POINTS


def build_parser(prog: str = "dualwarp bench scan") -> CommandParser:
    """The parser of ``dualwarp bench scan`` (its ``usage`` line names ``prog``)."""
    parser = CommandParser(
        prog=prog, description=bench.__doc__.splitlines()[0]
    )
    add_device(parser, "torch device", default="cpu")
    parser.add_argument("--worlds", type=argument_type(int, bounds(ge=1)), default=None,
                        help="scanned worlds (default 1024 CUDA, 4 CPU)")
    parser.add_argument("--width", type=argument_type(int, bounds(ge=1)), default=IMAGE_SIZE,
                        help="image width [pixels]")
    parser.add_argument("--height", type=argument_type(int, bounds(ge=1)), default=IMAGE_SIZE,
                        help="image height [pixels]")
    # the scan's sample_cloud points (None: chosen by device); --npoint, the old spelling, kept
    add_source_options(parser, ("points",), flags={"points": ("--points", "--npoint")})
    parser.add_argument("--fps-clouds", type=argument_type(int, bounds(ge=1)), default=None,
                        help="FPS clouds (default 1024 CUDA, 4 CPU)")
    parser.add_argument("--fps-points", type=argument_type(int, bounds(ge=1)), default=30000,
                        help="points per FPS cloud")
    parser.add_argument("--fps-npoint", type=argument_type(int, bounds(ge=1)), default=SCAN_POINTS,
                        help="FPS samples per cloud")
    parser.add_argument("--cloud", choices=("surface", "cube"), default="surface", help="FPS cloud shape")
    parser.add_argument("--algorithm", choices=ALGORITHMS, default="auto", help="FPS kernel")
    parser.add_argument("--bucket-size", type=argument_type(int, bounds(ge=1)), default=None,
                        help="FPS kernels: points of one lane per "
                        "bucket (default 8 strided, 32 bucket; chunk: block_dim)")
    parser.add_argument("--group-size", type=argument_type(int, bounds(ge=1)), default=8,
                        help="FPS kernels: buckets per group")
    parser.add_argument("--block-dim", type=argument_type(int, bounds(ge=1)), default=None,
                        help="FPS threads per cloud (CUDA; default "
                        "128 chunk and bucket, 64 strided)")
    parser.add_argument("--parallel-groups", action="store_true", help="chunk kernel: test the group "
                        "boxes side by side across the lanes")
    parser.add_argument("--no-pairs", dest="pairs", action="store_false", help="warp kernel: "
                        "take touched groups and chunks one at a time, not two at once")
    parser.add_argument("--sweep", action="store_true", help="time several FPS kernel settings, check each "
                        "against the torch reference on two clouds, record the fastest")
    parser.add_argument("--repeat", type=argument_type(int, bounds(ge=1)), default=3,
                        help="timed runs per figure (median reported)")
    parser.add_argument("--reference", action="store_true", help="also time the torch FPS reference")
    parser.add_argument("--only", choices=("all", "scan", "fps"), default="all", help="which figures to run")
    add_seed(parser)
    add_no_record(parser)
    return parser


def main(argv: list[str] | None = None, *, prog: str = "dualwarp bench scan") -> int:
    """``dualwarp bench scan ARGV``: parse, then :func:`dualwarp.bench.scan.run`."""
    args = build_parser(prog).parse_args(argv)
    return bench.run(args)

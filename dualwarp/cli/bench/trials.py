"""``dualwarp bench trials``: the options of :mod:`dualwarp.bench.trials`."""

from __future__ import annotations

from dualwarp.bench import trials as bench
from dualwarp.cli.options import add_device, add_no_record, add_seed
from dualwarp.config import CommandParser, argument_type, bounds


def build_parser(prog: str = "dualwarp bench trials") -> CommandParser:
    """The parser of ``dualwarp bench trials`` (its ``usage`` line names ``prog``)."""
    parser = CommandParser(prog=prog, description=bench.__doc__.splitlines()[0])
    add_device(parser, "Warp device")
    parser.add_argument(
        "--trials",
        type=argument_type(int, bounds(ge=1)),
        nargs="+",
        default=None,
        help="trial counts B (default: 1024 4096 8192 on CUDA, 4 on CPU)",
    )
    parser.add_argument(
        "--rounds", type=argument_type(int, bounds(ge=1)), default=None,
        help="timed rounds per count (default 3 CUDA, 1 CPU)"
    )
    parser.add_argument(
        "--assets", type=argument_type(int, bounds(ge=1)), default=16,
        help="how many training assets the batch draws from"
    )
    add_seed(parser)
    parser.add_argument(
        "--record-worlds", type=argument_type(int, bounds(ge=0)), default=0,
        help="also measure trials/s while recording the pair worlds of this many trials (e.g. 16)",
    )
    parser.add_argument("--record-stride", type=argument_type(int, bounds(ge=1)), default=10,
                        help="recording stride [steps]")
    add_no_record(parser, "print only; do not append to results.jsonl")
    return parser


def main(argv: list[str] | None = None, *, prog: str = "dualwarp bench trials") -> int:
    """``dualwarp bench trials ARGV``: parse, then :func:`dualwarp.bench.trials.run`."""
    args = build_parser(prog).parse_args(argv)
    return bench.run(args)

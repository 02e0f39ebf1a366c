"""``dualwarp bench ready``: the options of :mod:`dualwarp.bench.ready`."""

from __future__ import annotations

from dualwarp.bench import ready as bench
from dualwarp.cli.options import add_device, add_no_record, add_source_options, add_task_option
from dualwarp.config import CommandParser, argument_type, bounds


def build_parser(prog: str = "dualwarp bench ready") -> CommandParser:
    """The parser of ``dualwarp bench ready`` (its ``usage`` line names ``prog``)."""
    parser = CommandParser(prog=prog, description=bench.__doc__.splitlines()[0])
    parser.add_argument("--since", type=argument_type(float, bounds(gt=0)), required=True,
                        help="UTC time of the machine's first command [s since the epoch]")
    add_task_option(parser, allow_all=False, default="pushing")
    add_device(parser)
    # the first round of the benchmark is 1024 trials on any device (the collection's CUDA default)
    add_source_options(parser, ("pairs_per_round",), defaults={"pairs_per_round": 1024},
                       default_help={"pairs_per_round": "1024 on any device"})
    add_no_record(parser, "do not append the record")
    return parser


def main(argv: list[str] | None = None, *, prog: str = "dualwarp bench ready") -> int:
    """``dualwarp bench ready ARGV``: parse, then :func:`dualwarp.bench.ready.run`."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if args.since > bench.T_START:
        parser.error(f"--since {args.since:.0f} lies after this process started ({bench.T_START:.0f})")
    return bench.run(args)

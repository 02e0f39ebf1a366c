"""``dualwarp bench visible``: the options of :mod:`dualwarp.bench.visible`."""

from __future__ import annotations

from dualwarp.bench import visible as bench
from dualwarp.cli.options import add_device, add_no_record, add_seed, add_source_options, add_task_option
from dualwarp.config import CommandParser, argument_type, bounds
from dualwarp.tasks import PHYSICS_PROFILES


def build_parser(prog: str = "dualwarp bench visible") -> CommandParser:
    """The parser of ``dualwarp bench visible`` (its ``usage`` line names ``prog``)."""
    parser = CommandParser(prog=prog, description=bench.__doc__.splitlines()[0])
    add_task_option(parser, allow_all=True, default="all")
    parser.add_argument("--physics", nargs="+", default=list(PHYSICS_PROFILES[::-1]),
                        choices=PHYSICS_PROFILES, help="profiles to scan under (realistic: real sizes)")
    parser.add_argument("--per-category", type=argument_type(int, bounds(ge=1)), default=8,
                        help="random scenes a category, task and profile")
    add_source_options(parser, ("image_size",))
    add_device(parser, "torch/Warp device", default="cpu")
    add_seed(parser)
    add_no_record(parser)
    return parser


def main(argv: list[str] | None = None, *, prog: str = "dualwarp bench visible") -> int:
    """``dualwarp bench visible ARGV``: parse, then :func:`dualwarp.bench.visible.run`."""
    args = build_parser(prog).parse_args(argv)
    return bench.run(args)

"""``dualwarp bench grasp_noise``: the options of :mod:`dualwarp.bench.grasp_noise`."""

from __future__ import annotations

from dualwarp.bench import grasp_noise as bench
from dualwarp.cli.options import add_device, add_no_record, add_seed, add_source_options
from dualwarp.config import CommandParser, argument_type, bounds


def build_parser(prog: str = "dualwarp bench grasp_noise") -> CommandParser:
    """The parser of ``dualwarp bench grasp_noise`` (its ``usage`` line names ``prog``)."""
    p = CommandParser(
        prog=prog, description=bench.__doc__.split("\n\n")[0]
    )
    add_device(p)
    # None: chosen by device in dualwarp.bench.grasp_noise.run (smaller than the collection's on the CPU)
    add_source_options(p, ("pairs_per_round", "points", "image_size", "split"),
                       defaults={"pairs_per_round": None, "image_size": None},
                       default_help={"pairs_per_round": "1024; on the CPU 32",
                                     "image_size": "448; on the CPU 128"})
    p.add_argument("--rounds", type=argument_type(int, bounds(ge=1)), default=3,
                   help="rounds (each run once per noise level)")
    p.add_argument("--stds", type=argument_type(float, bounds(ge=0)), nargs="+",
                   default=[0.0, 0.03, 0.06, 0.1, 0.15, 0.5],
                   help="noise standard deviations of the 6D components")
    p.add_argument("--prior", default="geometric",
                   help="'geometric' (point height) or the path of a trained prior.pt")
    p.add_argument("--contact-frame", choices=("rim", "world"), default="rim",
                   help="frame of the grasps: fingers across the rim at each contact, or along world x")
    add_seed(p)
    add_no_record(p)
    return p


def main(argv: list[str] | None = None, *, prog: str = "dualwarp bench grasp_noise") -> int:
    """``dualwarp bench grasp_noise ARGV``: parse, then :func:`dualwarp.bench.grasp_noise.run`."""
    args = build_parser(prog).parse_args(argv)
    return bench.run(args)

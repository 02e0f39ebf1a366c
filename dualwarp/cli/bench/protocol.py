"""``dualwarp bench protocol``: the options of :mod:`dualwarp.bench.protocol`."""

from __future__ import annotations

import argparse
import json

from dualwarp.bench import protocol as bench
from dualwarp.cli.options import add_device, add_no_record, add_seed, add_source_options, add_task_option
from dualwarp.config import CommandParser, argument_type, bounds


def variant(text: str) -> tuple[str, dict]:
    """``--variant NAME=JSON``: (NAME, the JSON object of TaskConfig fields)."""
    name, sep, body = text.partition("=")
    if not sep or not name.isidentifier():
        raise argparse.ArgumentTypeError(f"expected NAME=JSON (NAME a Python identifier), got {text!r}")
    expected = f"{name}: expected a JSON object of TaskConfig fields, got {body!r}"
    try:
        value = json.loads(body)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{expected} ({e})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(expected)
    return name, value


def build_parser(prog: str = "dualwarp bench protocol") -> CommandParser:
    """The parser of ``dualwarp bench protocol`` (its ``usage`` line names ``prog``)."""
    parser = CommandParser(prog=prog, description=bench.__doc__.splitlines()[0])
    add_task_option(parser, allow_all=False, default="pushing")
    add_device(parser)
    parser.add_argument("--rounds", type=argument_type(int, bounds(ge=1)), default=12,
                        help="rounds a protocol (the same seeds for each)")
    # None: chosen by device in dualwarp.bench.protocol.run (a benchmark-sized 8192 trials a round on
    # CUDA, 128-pixel images on the CPU); 16 spawn retries, the benchmark's, against the library's 4
    add_source_options(parser, ("pairs_per_round", "points", "image_size", "spawn_retries"),
                       defaults={"pairs_per_round": None, "image_size": None, "spawn_retries": 16},
                       default_help={"pairs_per_round": "8192; on the CPU 16",
                                     "image_size": "448; on the CPU 128"})
    add_seed(parser)
    parser.add_argument("--variant", type=variant, action="append", default=None, metavar="NAME=JSON",
                        help=f"a protocol to compare (repeatable; default "
                             f"{json.dumps(bench.DEFAULT_VARIANTS)})")
    add_no_record(parser)
    return parser


def main(argv: list[str] | None = None, *, prog: str = "dualwarp bench protocol") -> int:
    """``dualwarp bench protocol ARGV``: parse, then :func:`dualwarp.bench.protocol.run`."""
    args = build_parser(prog).parse_args(argv)
    return bench.run(args)

"""The ``dualwarp`` command line.

Every command has a module in this package (library packages hold no command-line code); each
module exposes ``register(subparsers)``, which adds an ``argparse`` sub-parser whose ``func``
default runs the command. Modules are imported only when their command runs, so ``dualwarp --help``
stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command name -> (module that registers it, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "quickstart": ("dualwarp.cli.quickstart", "build the default scenes and run one parallel trial batch"),
    "scenes": ("dualwarp.cli.scenes", "build, list, import and show object assets"),
    "trials": ("dualwarp.cli.trials", "run a batch of dual-gripper trials"),
    "collect": ("dualwarp.cli.collect", "collect interaction data into an HDF5 dataset (resumable)"),
    "propose": ("dualwarp.cli.propose", "propose dual-gripper actions for a point-cloud scan"),
    "evaluate": ("dualwarp.cli.evaluate", "sample-success-rate of methods on seeded configurations"),
    "pipeline": ("dualwarp.cli.pipeline", "scenes, data, training, adaptation, evaluation (resumable)"),
    "viz": ("dualwarp.cli.viz", "write rerun recordings of rollouts, scans and affordance heatmaps"),
    "bench": ("dualwarp.cli.bench", "run a benchmark and append to benchmarks/results.jsonl"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dualwarp", description="dualwarp: dual-gripper affordance at GPU scale"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = argv[0] if argv and argv[0] in COMMANDS else None
    for name, (module, help_text) in COMMANDS.items():
        if name == wanted:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

"""The documents name every benchmark as ``dualwarp bench NAME`` (the one way to run one), and each
benchmark command they show in a code span parses with that benchmark's options as written."""

from __future__ import annotations

import importlib
import re
import shlex
from pathlib import Path

import pytest

from dualwarp.cli.bench import BENCHMARKS

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = sorted([ROOT / "README.md", ROOT / "BENCHMARKS.md", ROOT / "DATA.md", ROOT / "RESULTS.md",
                    *(ROOT / "docs").glob("*.md"), ROOT / "benchmarks" / "gpu_stages.sh"])
OLD_ENTRY_POINTS = re.compile(r"python -m\s+dualwarp\.|train/train_perception\.py --|train/adapt\.py --")
"""Module runs of library modules and the training scripts' old command lines."""


def _bench_spans() -> list[str]:
    spans = []
    for path in DOCUMENTS:
        if path.suffix == ".md":
            for span in re.findall(r"`(dualwarp bench [^`]+)`", path.read_text()):
                spans.append(" ".join(span.split()))
    return spans


def test_the_documents_run_every_command_through_dualwarp():
    for path in DOCUMENTS:
        text = path.read_text()
        assert not OLD_ENTRY_POINTS.findall(text), f"{path.name}: {OLD_ENTRY_POINTS.findall(text)}"
        for name in re.findall(r"dualwarp bench ([a-z_]+)", text):
            assert name in BENCHMARKS or name == "NAME", f"{path.name}: dualwarp bench {name}"


@pytest.mark.parametrize("command", sorted({s for s in _bench_spans()
                                            if s.split()[2] in BENCHMARKS and "$" not in s
                                            and len(s.split()) > 3}))
def test_every_benchmark_command_in_the_documents_parses(command, monkeypatch):
    """Parsed by the benchmark's parser (nothing run; a bare name is not a command line); a CUDA
    device is taken as written."""
    argv = shlex.split(command)[2:]
    module = importlib.import_module(f"dualwarp.cli.bench.{argv[0]}")
    # the documents' runs were on GPUs: every --device is checked by runtime.check_device
    monkeypatch.setattr("dualwarp.runtime.check_device", lambda text: text.strip().lower())
    module.build_parser().parse_args(argv[1:])

"""Benchmark records: the fields every record carries, and where its commit comes from."""

from __future__ import annotations

import json
import sys
from types import SimpleNamespace

from dualwarp.records import append_record, command_line


def test_a_record_has_the_required_fields_and_an_explicit_commit_wins(tmp_path, monkeypatch):
    path = tmp_path / "results.jsonl"
    monkeypatch.setenv("DUALWARP_COMMIT", "0123abc")
    append_record("fps_ms", 12.5, "ms", "cpu", extra={"clouds": 4}, path=path)
    monkeypatch.delenv("DUALWARP_COMMIT")
    append_record("fps_ms", 13.0, "ms", "cpu", path=path)
    first, second = (json.loads(line) for line in path.read_text().splitlines())
    assert set(first) >= {"name", "value", "unit", "device", "command", "commit", "date", "clouds"}
    assert first["commit"] == "0123abc" and first["value"] == 12.5
    assert second["commit"] != "0123abc" and second["commit"]  # the checkout's (or "unknown")


def test_the_command_of_a_module_run_reads_as_typed(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["/repo/dualwarp/bench/scan.py", "--sweep"])
    spec = SimpleNamespace(name="dualwarp.bench.scan")
    monkeypatch.setitem(sys.modules, "__main__", SimpleNamespace(__spec__=spec))
    assert command_line() == "python -m dualwarp.bench.scan --sweep"
    monkeypatch.setitem(sys.modules, "__main__", SimpleNamespace(__spec__=None))
    assert command_line() == "python /repo/dualwarp/bench/scan.py --sweep"


def test_the_default_results_file_is_the_repositorys():
    from pathlib import Path

    import dualwarp.records as records

    root = Path(__file__).resolve().parents[1]
    assert records.REPO_ROOT == root and records.DEFAULT_RESULTS == root / "benchmarks" / "results.jsonl"

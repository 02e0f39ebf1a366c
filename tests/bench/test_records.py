"""Benchmark records: the fields every record carries, and where its commit comes from."""

from __future__ import annotations

import json

from dualwarp.bench.records import append_record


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

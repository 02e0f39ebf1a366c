"""The pick-up bench at toy size: its table, its kept random rates, and a resumed call reusing both."""

from __future__ import annotations

import json

import dualwarp.bench.pickup_rl as bench

TOY = ["--device", "cpu", "--pairs-per-round", "2", "--points", "256", "--image-size", "64",
       "--random-rounds", "1", "--rl-rounds", "1", "--prior", "geometric", "--ppo-iterations", "1",
       "--positives", "0", "--splits", "train"]


def test_a_resumed_call_reuses_the_random_rates_and_the_sampler(tmp_path, monkeypatch, capsys,
                                                                short_protocols):
    monkeypatch.setenv("DUALWARP_RESULTS", str(tmp_path / "results.jsonl"))
    out = tmp_path / "bench"
    assert bench.main([*TOY, "--out", str(out)]) == 0
    first = capsys.readouterr().out
    assert "| category | split | random valid trials" in first and "| train |" in first
    state = json.loads((out / "bench_state.json").read_text())
    (kept,) = state["random"].values()
    assert set(kept) == {"train"} and all(len(v) == 2 for v in kept["train"].values())
    assert (out / "sampler-train" / "policy.pt").is_file()

    calls = []
    real_rates = bench._rates

    def counted(source, rounds, seed):
        calls.append(type(source).__name__)
        return real_rates(source, rounds, seed)

    monkeypatch.setattr(bench, "_rates", counted)
    assert bench.main([*TOY, "--out", str(out)]) == 0
    second = capsys.readouterr().out
    assert calls == ["RLRoundSource", "RLRoundSource"]  # RL and the untrained actor; random kept
    assert "policy: loaded" in second

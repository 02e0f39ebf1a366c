"""The collection loop: exact positive counts, resume, determinism, and survival of SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from dualwarp.data.store import DatasetError, InteractionStore
from dualwarp.trials.collect import collect, round_seed
from tests.data.interaction_synth import SyntheticSource

HERE = Path(__file__).resolve().parent


def _trial_keys(store: InteractionStore) -> list[tuple]:
    data = store.read_all(scenes=False)
    return list(zip(data.trials["trial_id"].tolist(), data.trials["p1"].sum(-1).tolist()))


def test_exact_count_and_extension(tmp_path):
    source = SyntheticSource(pairs=40, positive_rate=0.3)
    summary = collect(source, tmp_path, positives=25, seed=3, progress=False)
    store = InteractionStore(tmp_path)
    assert summary.positives == store.positive_count == 25
    # The last shard was cut right after its 25th positive.
    last = store.read_shard(len(store.shards) - 1)
    assert bool(last.trials["positive"][-1])
    # Asking for more continues with the next round; asking for fewer is refused.
    collect(source, tmp_path, positives=40, seed=3, progress=False)
    assert InteractionStore(tmp_path).positive_count == 40
    with pytest.raises(DatasetError, match="already holds 40 positives, more than the 30"):
        collect(source, tmp_path, positives=30, seed=3, progress=False)
    assert collect(source, tmp_path, positives=40, seed=3, progress=False).rounds == 0
    ids = InteractionStore(tmp_path).read_all(scenes=False).trials["trial_id"]
    assert ids.unique().numel() == ids.numel()


def test_seed_change_is_a_config_mismatch(tmp_path):
    source = SyntheticSource()
    collect(source, tmp_path, positives=5, seed=1, progress=False)
    with pytest.raises(DatasetError, match="seed: 1 in manifest vs 2"):
        collect(source, tmp_path, positives=10, seed=2, progress=False)


def test_interrupted_equals_uninterrupted(tmp_path):
    source = SyntheticSource(pairs=24, positive_rate=0.25)
    collect(source, tmp_path / "a", positives=30, seed=11, progress=False)
    partial = collect(source, tmp_path / "b", positives=30, seed=11, max_rounds=2, progress=False)
    assert partial.rounds == 2 and not partial.complete and partial.positives < 30
    collect(source, tmp_path / "b", positives=30, seed=11, progress=False)
    a, b = InteractionStore(tmp_path / "a"), InteractionStore(tmp_path / "b")
    assert _trial_keys(a) == _trial_keys(b)
    assert a.stats() == b.stats()
    assert round_seed(11, 0) != round_seed(11, 1) != round_seed(12, 1)


def test_max_seconds_stops_after_one_round_and_resumes(tmp_path):
    source = SyntheticSource(pairs=16, positive_rate=0.25)
    s = collect(source, tmp_path, positives=20, seed=4, max_seconds=0.0, progress=False)
    assert s.rounds == 1 and not s.complete and s.positives == InteractionStore(tmp_path).positive_count
    s = collect(source, tmp_path, positives=20, seed=4, progress=False)
    assert s.complete and s.positives == 20


def test_keep_negatives_thins_only_negatives(tmp_path):
    source = SyntheticSource(pairs=64, positive_rate=0.2)
    collect(source, tmp_path, positives=30, seed=5, keep_negatives=0.25, progress=False)
    store = InteractionStore(tmp_path)
    trials = store.read_all(scenes=False).trials
    stats = store.stats()
    run = sum(c["trials"] for c in stats.values())
    assert store.positive_count == 30 == sum(c["positive"] for c in stats.values())
    negatives_run = run - 30
    negatives_kept = int((~trials["positive"]).sum())
    assert 0.1 * negatives_run < negatives_kept < 0.45 * negatives_run


def _stopped(pid: int) -> bool:
    """The process is stopped (SIGSTOP), per /proc/PID/stat."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "T"
    except OSError:
        return False


def _wait_for(predicate, timeout: float, proc: subprocess.Popen) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"writer exited early with {proc.returncode}: {proc.stderr.read().decode()}")
        if time.monotonic() > end:
            raise AssertionError("timed out waiting for the writer")
        time.sleep(0.001)


def test_sigkill_mid_shard_then_resume(tmp_path):
    """A real writer process is SIGKILLed while a shard file is being written, twice; the
    resumed collection ends with exactly the requested positives, no duplicate trial, every
    shard readable, and the same trials as an uninterrupted run."""
    out = tmp_path / "killed"
    positives = 60  # ~5 rounds of 256 trials at 5 %
    cmd = [sys.executable, str(HERE.parent / "data" / "interaction_synth.py"), str(out), str(positives)]
    kills = 0
    for min_round in (0, 2):
        env = {**os.environ, "DUALWARP_TEST_STOP_ROUND": str(min_round)}
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
        try:
            tmp_name = f".shard-{min_round:06d}.h5.tmp"
            _wait_for(lambda n=tmp_name, pid=proc.pid: (out / n).exists() and _stopped(pid), 120, proc)
            os.kill(proc.pid, signal.SIGKILL)
        finally:
            proc.wait(30)
        assert proc.returncode == -signal.SIGKILL
        kills += 1
        assert (out / tmp_name).exists() and not (out / f"shard-{min_round:06d}.h5").exists(), \
            "the kill did not land while the shard was being written"
        # Whatever survived is a consistent dataset.
        store = InteractionStore(out, verify="checksum")
        store.verify()
        assert store.next_round == min_round
    proc = subprocess.run(cmd, capture_output=True, timeout=300)
    assert proc.returncode == 0, proc.stderr.decode()
    assert kills == 2
    store = InteractionStore(out, verify="checksum")
    store.verify()
    assert store.positive_count == positives
    assert [s.round for s in store.shards] == list(range(len(store.shards)))
    ids = store.read_all(scenes=False).trials["trial_id"]
    assert ids.unique().numel() == ids.numel()
    assert not list(out.glob(".shard-*"))
    # Same trials as one uninterrupted run in this process.
    ref = tmp_path / "ref"
    collect(SyntheticSource(pairs=256, points=2048, trials_per_scene=1, positive_rate=0.05), ref,
            positives=positives, seed=7, progress=False)
    ref_store = InteractionStore(ref)
    assert _trial_keys(store) == _trial_keys(ref_store)
    assert torch.equal(store.read_all().scenes["points"], ref_store.read_all().scenes["points"])

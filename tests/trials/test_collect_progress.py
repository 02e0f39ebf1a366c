"""The collection's progress bar counts toward the bound that ends the call, and says why it stopped."""

from __future__ import annotations

from dualwarp.trials.collect import CollectProgress, collect
from tests.data.interaction_synth import SyntheticSource


def _last_frame(err: str) -> str:
    """The bar's last drawing (tqdm redraws with carriage returns)."""
    lines = [line for line in err.replace("\r", "\n").splitlines() if line.startswith("collect ")]
    return [line for line in lines if "|" in line][-1]


def _collect(tmp_path, capsys, source, **kwargs):
    """(summary, stderr, the bar's last drawing) of a collection with its bar on."""
    summary = collect(source, tmp_path, progress=True, **kwargs)
    err = capsys.readouterr().err
    return summary, err, _last_frame(err)


def test_max_rounds_that_stop_first_are_what_the_bar_counts(tmp_path, capsys):
    summary, err, frame = _collect(tmp_path, capsys, SyntheticSource(pairs=8, positive_rate=0.2),
                                   positives=1000, max_rounds=2)
    assert (summary.rounds, summary.complete, summary.stopped_by) == (2, False, "max_rounds")
    assert "2/2" in frame and "round" in frame, frame
    assert f"positives={summary.positives}/1000" in frame, frame
    assert "/1000 [" not in frame  # no ETA of the positives (the smoke run's "16:36:38")
    assert (f"collect pushing: stopped at max rounds (2): {summary.positives} of 1000 positives (2 rounds"
            in err)


def test_positives_that_come_first_are_what_the_bar_counts(tmp_path, capsys):
    summary, err, frame = _collect(tmp_path, capsys, SyntheticSource(pairs=40, positive_rate=0.3),
                                   positives=5, max_rounds=100)
    assert (summary.positives, summary.complete, summary.stopped_by) == (5, True, "positives")
    assert "5/5" in frame and "pos" in frame and "positives=" not in frame, frame
    assert "collect pushing: positives reached: 5 of 5 positives (1 rounds" in err


def test_max_seconds_that_stop_first_are_what_the_bar_counts(tmp_path, capsys):
    summary, err, frame = _collect(tmp_path, capsys, SyntheticSource(pairs=8, positive_rate=0.2, delay=0.05),
                                   positives=10**6, max_seconds=0.12)
    # (a loaded machine may fit a single round into the 0.12 s)
    assert summary.stopped_by == "max_seconds" and not summary.complete and summary.rounds >= 1
    assert "0.12/0.12 [" in frame and f"positives={summary.positives}/1000000" in frame, frame
    assert "collect pushing: stopped at max seconds (0.12 s):" in err


def test_no_bar_no_closing_line(tmp_path, capsys):
    summary = collect(SyntheticSource(), tmp_path, positives=10**6, max_rounds=1, progress=False)
    assert summary.stopped_by == "max_rounds"
    assert capsys.readouterr().err == ""


def test_the_projection_picks_the_earliest_bound():
    bar = CollectProgress("collect pushing", positives=1000, have=0, max_rounds=2, max_seconds=None,
                          disable=True)
    assert bar.bound == "max_rounds"  # before any round: the rounds are known to end it
    # 3 positives in one round of 60 s: 1000 positives are 5.5 hours away, one round 60 s
    assert bar.projected_bound(3, 1, 60.0) == "max_rounds"
    # 600 positives in the first round: the next round reaches 1000 before the rounds run out
    assert bar.projected_bound(600, 1, 60.0) == "positives"
    bar = CollectProgress("c", positives=10000, have=100, max_rounds=None, max_seconds=540.0, disable=True)
    assert bar.bound == "max_seconds"
    assert bar.projected_bound(200, 1, 60.0) == "max_seconds"  # 100 a minute: 99 minutes to go
    assert bar.projected_bound(9000, 1, 60.0) == "positives"  # 8900 a minute: seconds to go
    assert bar.projected_bound(100, 1, 60.0) == "max_seconds"  # no positives yet: never by count
    bar = CollectProgress("c", positives=10, have=0, max_rounds=None, max_seconds=None, disable=True)
    assert bar.bound == "positives" and bar.projected_bound(0, 3, 1.0) == "positives"

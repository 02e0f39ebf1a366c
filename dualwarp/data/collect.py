"""Collection of interaction data: rounds of batched trials appended to a shard store.

The loop (:func:`collect`) is independent of where trials come from: a *round source* runs one
round of trials (``run_round(round_index, seed) -> ShardData``); the loop seeds each round from
``(seed, round_index)``, cuts the last round so the dataset ends with exactly the requested
number of positives, optionally thins the negatives, and writes the round as one shard.

Resuming: a restarted collection opens the same directory, which names the next round (one past
the last complete shard); a round killed before its shard was listed is simply run again with the
same seed, so no trial is stored twice and none is lost.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

from dualwarp.data.store import ROUND_STRIDE, DatasetError, InteractionStore, ShardData, category_stats


class RoundSource(Protocol):
    """Runs rounds of trials for :func:`collect`."""

    task: str
    """Task of every trial."""

    def config(self) -> dict:
        """JSON-serialisable settings that determine the trials (stored in the manifest,
        compared on resume); must hold ``"points"``, the points per scan."""
        ...

    def run_round(self, round_index: int, seed: int) -> ShardData:
        """Run one round of trials, deterministic given ``seed``; ``trial_id`` is overwritten."""
        ...


def round_seed(seed: int, round_index: int) -> int:
    """The seed of round ``round_index`` of a collection seeded with ``seed`` (a 63-bit int)."""
    state = np.random.SeedSequence([int(seed), int(round_index)]).generate_state(2, dtype=np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1])) & (2**63 - 1)


@dataclass
class CollectSummary:
    """What a call of :func:`collect` did and where the dataset stands."""

    rounds: int
    """Rounds run by this call."""
    trials_run: int
    """Trials simulated by this call (stored or not)."""
    positives: int
    """Positives in the dataset now."""
    trials_stored: int
    """Trials in the dataset now."""
    seconds: float
    """Wall time of this call [s]."""


def select_round_trials(
    data: ShardData, *, needed: int, keep_negatives: float, generator: torch.Generator
) -> tuple[ShardData, int]:
    """Cut a round at its ``needed``-th positive and thin its negatives.

    Args:
        data: all trials of the round, in the order they were sampled.
        needed: positives still missing from the dataset (> 0).
        keep_negatives: probability of storing each non-positive trial, in [0, 1].
        generator: torch generator (CPU) for the thinning.

    Returns:
        ``(kept, accounted)``: the trials to store, and how many of the round's trials count as
        run (those before the cut), which the statistics cover.
    """
    positive = data.trials["positive"]
    accounted = data.trial_count
    if int(positive.sum()) > needed:
        cut = int(torch.nonzero(positive, as_tuple=False).flatten()[needed - 1]) + 1
        accounted = cut
    keep = torch.zeros(data.trial_count, dtype=torch.bool)
    keep[:accounted] = True
    if keep_negatives < 1.0:
        draw = torch.rand(data.trial_count, generator=generator) < keep_negatives
        keep &= positive | draw
    return data.select_trials(keep), accounted


def collect(
    source: RoundSource,
    out: str | os.PathLike,
    *,
    positives: int,
    seed: int = 0,
    keep_negatives: float = 1.0,
    max_rounds: int | None = None,
    progress: bool = True,
) -> CollectSummary:
    """Run rounds of ``source`` until ``out`` holds exactly ``positives`` positive trials.

    Args:
        source: produces the trials of one round.
        out: dataset directory; created, or resumed when it holds a dataset of the same task and
            config (``source.config()`` plus ``seed`` and ``keep_negatives``).
        positives: positives the dataset must hold at the end.
        seed: collection seed; round ``r`` runs with ``round_seed(seed, r)``.
        keep_negatives: probability of storing each non-positive trial (all are counted in the
            manifest's statistics).
        max_rounds: stop with an error after this many rounds of this call without reaching the count.
        progress: show a tqdm bar (positives so far, trials/s).

    Returns:
        A :class:`CollectSummary`.

    Raises:
        DatasetError: ``out`` holds something else, or already more than ``positives`` positives.
        RuntimeError: ``max_rounds`` rounds ran without reaching ``positives``.
    """
    if not isinstance(positives, int) or positives <= 0:
        raise ValueError(f"positives must be a positive int, got {positives!r}")
    if not 0.0 <= keep_negatives <= 1.0:
        raise ValueError(f"keep_negatives must be in [0, 1], got {keep_negatives!r}")
    config = dict(source.config())
    config.update(seed=int(seed), keep_negatives=float(keep_negatives))
    start = time.perf_counter()
    rounds = trials_run = 0
    with InteractionStore.open_for_writing(out, task=source.task, config=config) as store:
        have = store.positive_count
        if have > positives:
            raise DatasetError(
                f"{store.root}: already holds {have} positives, more than the {positives} requested"
            )
        bar = tqdm(total=positives, initial=have, unit="pos", desc=f"collect {source.task}",
                   disable=not progress, dynamic_ncols=True)
        try:
            while store.positive_count < positives:
                if max_rounds is not None and rounds >= max_rounds:
                    raise RuntimeError(
                        f"{store.root}: {rounds} rounds gave {store.positive_count} of {positives} "
                        "positives; "
                        "raise max_rounds or check the success rate"
                    )
                r = store.next_round
                rs = round_seed(seed, r)
                data = source.run_round(r, rs)
                data.trials["trial_id"] = r * ROUND_STRIDE + torch.arange(data.trial_count, dtype=torch.int64)
                generator = torch.Generator().manual_seed(rs ^ 0x5DEECE66D)
                kept, accounted = select_round_trials(
                    data, needed=positives - store.positive_count, keep_negatives=keep_negatives,
                    generator=generator,
                )
                scene = data.trials["scene"][:accounted]
                cats = [data.categories[i] for i in scene.tolist()]
                stats = category_stats(cats, {k: v[:accounted] for k, v in data.trials.items()})
                store.write_shard(kept, round_index=r, stats=stats)
                rounds += 1
                trials_run += accounted
                elapsed = max(time.perf_counter() - start, 1e-9)
                bar.update(kept.positive_count)
                bar.set_postfix(trials=trials_run, trials_per_s=f"{trials_run / elapsed:.1f}", round=r,
                                refresh=False)
        finally:
            bar.close()
        return CollectSummary(
            rounds=rounds, trials_run=trials_run, positives=store.positive_count,
            trials_stored=store.trial_count, seconds=time.perf_counter() - start,
        )


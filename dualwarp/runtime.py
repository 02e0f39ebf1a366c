"""Run-time helpers every layer shares: seed mixing and device synchronisation."""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["mix_seed", "synchronize"]


def mix_seed(*parts: int) -> int:
    """A 63-bit seed mixed from integer ``parts`` (numpy's SeedSequence): the same on every machine,
    and unrelated for parts that differ in any place (e.g. ``mix_seed(seed, round, rank)``)."""
    state = np.random.SeedSequence([int(p) & (2**63 - 1) for p in parts]).generate_state(2, dtype=np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1])) & (2**63 - 1)


def synchronize(device: torch.device | str) -> None:
    """Wait for the work queued on a CUDA ``device`` (nothing to wait for on the CPU); for timings."""
    device = torch.device(device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)

"""Run-time helpers every layer shares: seed mixing, devices and their synchronisation, worker
processes that die with their parent."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import torch

from dualwarp.config import bounds

__all__ = ["DEFAULT_SEED", "DEVICES", "SEED_BOUNDS", "check_device", "default_device", "die_with_parent",
           "mix_seed", "process_pool", "resolve_device", "synchronize"]

DEVICES = "cpu, cuda or cuda:N"
"""The devices a command takes, in words."""

DEFAULT_SEED = 0
"""The seed of every setting that takes one (``seed`` fields, ``--seed``) when none is given."""

SEED_BOUNDS = bounds(ge=0)
"""A seed is an int >= 0 (:func:`mix_seed` takes 63 bits): the ``seed`` fields' metadata."""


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


def default_device() -> str:
    """``"cuda"`` when torch sees a CUDA device, else ``"cpu"``: the one place where a device left
    unset (``--device`` not given, ``device=None``) is chosen."""
    return "cuda" if torch.cuda.is_available() else "cpu"


def resolve_device(device: torch.device | str | None) -> str:
    """``device`` as text, or :func:`default_device` where it is None or empty."""
    return str(device) if device else default_device()


def check_device(text: str) -> str:
    """``text`` as a device this machine has (``cpu``, ``cuda``, ``cuda:N``), stripped.

    Raises:
        ValueError: not a device name, or a CUDA device this machine lacks (the message says which
            devices there are).
    """
    name = text.strip().lower()
    kind, _, index = name.partition(":")
    if kind not in ("cpu", "cuda") or (index and not index.isdigit()) or (kind == "cpu" and index):
        raise ValueError(f"expected {DEVICES}")
    if kind == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ValueError("this machine has no CUDA device (torch.cuda.is_available() is False); "
                             "allowed: cpu")
        if index and int(index) >= count:
            raise ValueError(f"this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}")
    return name


PR_SET_PDEATHSIG = 1
"""``prctl`` option: the signal the kernel sends this process when its parent dies (Linux)."""


def die_with_parent(parent: int) -> None:
    """Make this process (a worker started by process ``parent``) die when ``parent`` does, however
    it dies (``kill -9`` included): on Linux the kernel sends it SIGKILL (``prctl(PR_SET_PDEATHSIG)``);
    elsewhere a daemon thread polls the parent's pid once a second. A parent already gone when this
    runs (the worker was re-parented while starting) ends the worker at once.

    Use it as the ``initializer`` of a process pool (:func:`process_pool` does)."""
    armed = False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        armed = libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        armed = False
    if os.getppid() != parent:
        os._exit(1)
    if not armed:
        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def process_pool(workers: int, *, context: str = "fork"):
    """A ``concurrent.futures.ProcessPoolExecutor`` of ``workers`` processes (start method
    ``context``) that die with this process (:func:`die_with_parent`): a killed command leaves no
    worker running."""
    import concurrent.futures
    import multiprocessing

    return concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=multiprocessing.get_context(context), initializer=die_with_parent,
        initargs=(os.getpid(),))

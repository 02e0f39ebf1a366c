"""Warp's own output on the terminal: quiet unless asked (light: Warp is imported only when called).

:func:`quiet_warp` keeps Warp's banner, its per-module load lines and the CUDA driver's warning on
a machine without one off the terminal; every ``dualwarp`` command calls it, and ``import dualwarp``
calls it when Warp is first imported (library use). ``-v`` or ``DUALWARP_VERBOSE=1`` keeps them.
"""

from __future__ import annotations

import os
import sys
import tempfile

from dualwarp.environment import VERBOSE, env_value

__all__ = ["CUDA_DRIVER_WARNING", "quiet_warp", "verbose_requested"]

CUDA_DRIVER_WARNING = "Could not find or load the NVIDIA CUDA driver"
"""What Warp's native library prints to stderr at initialisation on a machine without a CUDA driver."""

_INITIALISED = False


def verbose_requested() -> bool:
    """Whether ``$DUALWARP_VERBOSE`` (:data:`dualwarp.environment.VERBOSE`) asks for Warp's own output."""
    return env_value(VERBOSE, "0") != "0"


def quiet_warp(verbose: bool | None = None) -> bool:
    """Keep Warp's routine output off the terminal, unless ``verbose``.

    Quiet: ``warp.config.log_level`` is raised to ``LOG_WARNING`` (no banner, no ``Module ... load
    on device ... took ... ms`` lines; warnings and errors still show) and, when Warp is not
    initialised yet, it is initialised here with the native library's stderr filtered: the line
    :data:`CUDA_DRIVER_WARNING` (a CPU machine) is dropped, anything else it prints is kept.
    Call it before anything initialises Warp (the ``dualwarp`` commands and the ``python -m``
    entry points do, first thing).

    Args:
        verbose: leave Warp's output as it is (None: :func:`verbose_requested`).

    Returns:
        Whether Warp was made quiet.
    """
    global _INITIALISED
    import warp as wp

    if verbose is None:
        verbose = verbose_requested()
    if verbose:
        return False
    wp.config.log_level = max(int(wp.config.log_level), wp.LOG_WARNING)
    if not _INITIALISED:
        _init_filtering_stderr(CUDA_DRIVER_WARNING)
        _INITIALISED = True
    return True


def _init_filtering_stderr(dropped: str) -> None:
    """``wp.init()`` with file descriptor 2 captured; its lines other than those holding ``dropped``
    are written back to stderr afterwards."""
    import warp as wp

    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to redirect
        wp.init()
        return
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            wp.init()
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
        captured.seek(0)
        text = captured.read().decode("utf-8", errors="replace")
    kept = "".join(line for line in text.splitlines(keepends=True) if dropped not in line)
    if kept:
        sys.stderr.write(kept)
        sys.stderr.flush()

"""Perception checkpoints: atomic writes and checked reads.

A training run writes one checkpoint a stage, ``<run dir>/<stage>/last.pt``, a dict with

* ``format`` (``"dualwarp.perception.stage"``) and ``format_version`` (an int),
* ``stage``, ``config`` (the stage's dataclass as a dict) and ``network_config``,
* ``networks`` (a state dict for each network the stage trains), ``optimizer``, ``scheduler``,
* ``step``, ``steps_per_epoch``, ``dataset_size``, ``done``, ``val`` (last validation figures),
  ``rng`` (torch generator states, for exact resumption), ``saved_at``.

Files are written to a temporary file in the same directory, fsynced and moved into place with
``os.replace``, so a crash never leaves a half-written checkpoint under the real name. They are
read with ``torch.load(weights_only=True)`` (no arbitrary code), and anything that is not a
checkpoint of this format and version raises :class:`CheckpointError` naming the file.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import torch

from dualwarp.io import atomic_file

FORMAT = "dualwarp.perception.stage"
FORMAT_VERSION = 1
CHECKPOINT_NAME = "last.pt"


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, unreadable, truncated, foreign or of another format version."""


def stage_checkpoint_path(run_dir: str | os.PathLike, stage: str) -> Path:
    """Where a run keeps a stage's checkpoint: ``run_dir/<stage>/last.pt``."""
    return Path(run_dir) / stage / CHECKPOINT_NAME


def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Write ``payload`` (with ``format`` and ``format_version`` added) to ``path`` atomically."""
    path = Path(path)
    data = {"format": FORMAT, "format_version": FORMAT_VERSION, **payload}
    with atomic_file(path, "wb") as f:  # fsyncs the file and its folder
        torch.save(data, f)
    return path


def load_checkpoint(path: str | os.PathLike, *, map_location: str | torch.device = "cpu",
                    stage: str | None = None) -> dict:
    """Read and check a perception checkpoint.

    Args:
        path: the checkpoint file.
        map_location: device its tensors load onto.
        stage: if given, the stage the checkpoint must belong to.

    Returns:
        The checkpoint dict.

    Raises:
        CheckpointError: the file is missing, not a torch file, truncated or corrupt, not a
            dualwarp perception checkpoint, of another format version, or of another stage.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError, zipfile.BadZipFile,
            AttributeError, ImportError, IndexError, KeyError, UnicodeDecodeError) as e:
        raise CheckpointError(
            f"{path}: not a readable checkpoint (truncated, corrupt, or not written by torch.save): "
            f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
        ) from e
    if not isinstance(data, dict) or "format" not in data:
        raise CheckpointError(
            f"{path}: not a dualwarp perception checkpoint (expected a dict with format={FORMAT!r}, "
            f"got {type(data).__name__}{' without a format key' if isinstance(data, dict) else ''})"
        )
    if data["format"] != FORMAT:
        raise CheckpointError(f"{path}: format {data['format']!r}, expected {FORMAT!r}")
    version = data.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: format version {version!r}, this dualwarp reads version {FORMAT_VERSION}"
        )
    missing = [k for k in ("stage", "config", "network_config", "networks", "step") if k not in data]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {missing}")
    if stage is not None and data["stage"] != stage:
        raise CheckpointError(f"{path}: checkpoint of stage {data['stage']!r}, expected {stage!r}")
    return data

"""The one checkpoint format of dualwarp: atomic writes, checked reads, one payload schema.

Every trainer writes its checkpoints with :func:`save_checkpoint` and every reader reads them with
:func:`load_checkpoint`: the perception stages (``<run dir>/<stage>/last.pt``, kind
``"perception"``), the M-Where2Act baseline (``"where2act"``), the single-gripper prior of the RL
sampler (``"prior"``) and collaborative adaptation's ``state.pt`` (``"adaptation"``). A
checkpoint is a dict (:func:`checkpoint_payload` builds one) with

* ``format`` (``"dualwarp.checkpoint"``) and ``format_version`` (an int), added on writing;
* ``kind`` (one of :data:`KINDS`: which trainer wrote it) and ``stage`` (its name within the kind:
  a perception stage, ``"m-where2act"``, ``"prior"``, ``"adaptation"``);
* ``config`` (the writer's training settings as a dict) and ``network_config`` (the sizes the
  networks are rebuilt from);
* ``networks`` (a state dict for each network, by name), ``optimizer`` and ``scheduler`` (state
  dicts, or None);
* ``physics_profile``: the physics profile (:class:`dualwarp.tasks.PhysicsProfile` as a dict) of
  the simulated data the networks learnt from or the trials they ran, or None (synthetic data); a
  file written before the profiles reads as ``realistic``, the settings all of them ran under;
* ``step`` (optimizer steps done; adaptation: rounds done; 0 where no loop counted them),
  ``done`` (whether the writer finished), ``rng`` (torch generator states, for exact resumption, or
  None), ``saved_at``;
* any further keys of the kind (e.g. a stage's ``steps_per_epoch``, ``dataset_size`` and ``val``,
  ``last_losses``, ``log_window``: the terms summed since the last log line and their step count,
  a multi-process run's ``world_size``, ``rng_ranks`` and ``log_window_ranks``).

Files are written to a temporary file in the same directory, fsynced and moved into place with
``os.replace``, so a crash never leaves a half-written checkpoint under the real name. They are
read with ``torch.load(weights_only=True)`` (no arbitrary code), and anything that is not a
checkpoint of this format and version raises :class:`CheckpointError` naming the file.

Two older formats still load, upgraded to this schema on reading (:func:`upgrade_legacy`): the
perception checkpoints of format ``"dualwarp.perception.stage"`` version 1 (stages, M-Where2Act and
adaptation states before the format was shared) and the prior files of format
``"dualwarp.rl.prior"`` version 1.
"""

from __future__ import annotations

import datetime as _dt
import os
import pickle
import zipfile
from pathlib import Path

import torch

from dualwarp.io import atomic_file
from dualwarp.tasks.protocol import REALISTIC

FORMAT = "dualwarp.checkpoint"
FORMAT_VERSION = 2
CHECKPOINT_NAME = "last.pt"
KINDS = ("perception", "where2act", "prior", "adaptation")
"""Writers of checkpoints: the perception stages, the M-Where2Act baseline, the RL sampler's
single-gripper prior, collaborative adaptation."""
REQUIRED_KEYS = ("kind", "stage", "config", "network_config", "networks", "step")
OPTIONAL_KEYS = {"done": False, "optimizer": None, "scheduler": None, "rng": None, "saved_at": None,
                 "physics_profile": REALISTIC.as_dict()}
"""Keys of the schema a reader may find absent (in a hand-made payload or an upgraded old file),
with the value :func:`load_checkpoint` gives them then."""

LEGACY_PERCEPTION_FORMAT = ("dualwarp.perception.stage", 1)
LEGACY_PRIOR_FORMAT = ("dualwarp.rl.prior", 1)
# The kinds of the stages a LEGACY_PERCEPTION_FORMAT file can hold (the rest are perception stages).
_LEGACY_STAGE_KINDS = {"m-where2act": "where2act", "adaptation": "adaptation"}


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, unreadable, truncated, foreign or of another format version."""


def stage_checkpoint_path(run_dir: str | os.PathLike, stage: str) -> Path:
    """Where a run keeps a stage's checkpoint: ``run_dir/<stage>/last.pt``."""
    return Path(run_dir) / stage / CHECKPOINT_NAME


def checkpoint_payload(*, kind: str, stage: str, config: dict, network_config: dict, networks: dict,
                       step: int, done: bool, optimizer: dict | None = None, scheduler: dict | None = None,
                       rng: dict | None = None, physics_profile: dict | None = None, **extra) -> dict:
    """A checkpoint dict of the common schema (module docstring), stamped with the time now (UTC).

    ``extra`` holds the kind's own keys."""
    if kind not in KINDS:
        raise ValueError(f"checkpoint kind {kind!r}; expected one of {KINDS}")
    return {
        "kind": kind, "stage": stage, "config": config, "network_config": network_config,
        "networks": networks, "optimizer": optimizer, "scheduler": scheduler, "step": int(step),
        "done": bool(done), "rng": rng, "physics_profile": physics_profile,
        "saved_at": _dt.datetime.now(_dt.timezone.utc).isoformat(), **extra,
    }


def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Write ``payload`` (with ``format`` and ``format_version`` set) to ``path`` atomically."""
    path = Path(path)
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise ValueError(f"{path}: a checkpoint payload needs {list(REQUIRED_KEYS)}; it lacks {missing}")
    data = {**payload, "format": FORMAT, "format_version": FORMAT_VERSION}
    with atomic_file(path, "wb") as f:  # fsyncs the file and its folder
        torch.save(data, f)
    return path


def load_checkpoint(path: str | os.PathLike, *, map_location: str | torch.device = "cpu",
                    stage: str | None = None, kind: str | None = None) -> dict:
    """Read and check a checkpoint of any kind (older formats are upgraded, :func:`upgrade_legacy`).

    Args:
        path: the checkpoint file.
        map_location: device its tensors load onto.
        stage: if given, the stage the checkpoint must belong to.
        kind: if given, the kind the checkpoint must be of (one of :data:`KINDS`).

    Returns:
        The checkpoint dict, every key of :data:`OPTIONAL_KEYS` present.

    Raises:
        CheckpointError: the file is missing, not a torch file, truncated or corrupt, not a
            dualwarp checkpoint, of another format version, or of another stage or kind.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError, zipfile.BadZipFile,
            AttributeError, ImportError, IndexError, KeyError, UnicodeDecodeError) as e:
        # torch's own text may advise weights_only=False: wrong here, a checkpoint needs no code to load
        said = str(e).splitlines()[0] if str(e) else ""
        said = "" if "weights_only" in str(e) or "Weights only" in said else f": {said}"
        raise CheckpointError(
            f"{path}: not a dualwarp checkpoint: torch cannot read it as one (truncated, corrupt, or "
            f"another kind of file; {type(e).__name__}{said})"
        ) from e
    if not isinstance(data, dict) or "format" not in data:
        raise CheckpointError(
            f"{path}: not a dualwarp checkpoint (expected a dict with format={FORMAT!r}, "
            f"got {type(data).__name__}{' without a format key' if isinstance(data, dict) else ''})"
        )
    fmt, version = data["format"], data.get("format_version", data.get("version"))
    if fmt not in (FORMAT, LEGACY_PERCEPTION_FORMAT[0], LEGACY_PRIOR_FORMAT[0]):
        raise CheckpointError(f"{path}: format {fmt!r}, expected {FORMAT!r}")
    if (fmt, version) not in ((FORMAT, FORMAT_VERSION), LEGACY_PERCEPTION_FORMAT, LEGACY_PRIOR_FORMAT):
        raise CheckpointError(
            f"{path}: format version {version!r} of {fmt!r}, this dualwarp reads version "
            f"{FORMAT_VERSION} (and version 1 of the older formats {LEGACY_PERCEPTION_FORMAT[0]!r}, "
            f"{LEGACY_PRIOR_FORMAT[0]!r})"
        )
    data = upgrade_legacy(data)
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {missing}")
    if stage is not None and data["stage"] != stage:
        raise CheckpointError(f"{path}: checkpoint of stage {data['stage']!r}, expected {stage!r}")
    if kind is not None and data["kind"] != kind:
        raise CheckpointError(f"{path}: checkpoint of kind {data['kind']!r}, expected {kind!r}")
    for k, default in OPTIONAL_KEYS.items():
        data.setdefault(k, dict(default) if isinstance(default, dict) else default)
    return data


def upgrade_legacy(data: dict) -> dict:
    """The common schema of a dict read from a file of an older format (others are returned as they are).

    * ``"dualwarp.perception.stage"`` version 1: the same keys less ``kind``, which follows from the
      stage (``"m-where2act"``: where2act, ``"adaptation"``: adaptation, the rest perception).
    * ``"dualwarp.rl.prior"`` version 1 (``save_prior`` before the shared format): ``backbone``,
      ``hidden_dim``, ``state_dict`` and ``info`` become ``network_config``, ``networks["prior"]``
      and ``info`` of a finished ``"prior"`` checkpoint.

    ``format`` and ``format_version`` keep the values read.
    """
    fmt = (data.get("format"), data.get("format_version", data.get("version")))
    if fmt == LEGACY_PERCEPTION_FORMAT and "stage" in data:
        return {**data, "kind": _LEGACY_STAGE_KINDS.get(data["stage"], "perception")}
    if fmt == LEGACY_PRIOR_FORMAT and {"backbone", "hidden_dim", "state_dict"} <= set(data):
        return {
            "format": data["format"], "format_version": fmt[1], "kind": "prior", "stage": "prior",
            "config": {}, "network_config": {"backbone": data["backbone"], "hidden_dim": data["hidden_dim"]},
            "networks": {"prior": data["state_dict"]}, "step": 0, "done": True,
            "info": dict(data.get("info") or {}),
        }
    return data

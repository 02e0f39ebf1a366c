"""Crash-safe file writes shared by every package: a file appears whole under its name or not at all."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO


@contextmanager
def atomic_file(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; on success fsync it and ``os.replace`` it
    onto ``path`` (then fsync the folder), on any error remove it and leave ``path`` untouched.

    The file gets the mode a plain ``open`` would give it (0666 less the umask), not the 0600 of
    the temporary file, so written figures and data are as readable as every other output."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.fchmod(fd, 0o666 & ~_umask())
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: str | os.PathLike, data: bytes | str) -> None:
    """Write ``data`` (bytes, or text as UTF-8) to ``path`` atomically."""
    with atomic_file(path, "wb") as f:
        f.write(data.encode("utf-8") if isinstance(data, str) else data)


def check_output(path: str | os.PathLike, *, directory: bool) -> Path:
    """``path`` as an output this process can write: a directory (``directory``) or a file, existing
    or not; for a new one, its nearest existing parent must be a writable directory. Nothing is
    created.

    Raises:
        ValueError: it exists as the other kind, or its parent is a file or not writable (the
            message says which).
    """
    path = Path(path).expanduser()
    if path.exists():
        if directory and not path.is_dir():
            raise ValueError("is a file, expected a directory (new or existing)")
        if not directory and path.is_dir():
            raise ValueError("is a directory, expected a file name")
        if not os.access(path, os.W_OK):
            raise ValueError("is not writable")
        return path
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"cannot be created: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"cannot be created: {parent} is not writable")
    return path

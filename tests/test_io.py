"""Atomic writes: whole files under their name, with the mode a plain open would give them."""

from __future__ import annotations

import os
import stat

import pytest

from dualwarp.io import atomic_file, write_atomic


def test_written_files_get_the_usual_mode_not_the_temporary_0600(tmp_path):
    old = os.umask(0o022)
    try:
        write_atomic(tmp_path / "figure.png", b"png")
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
    finally:
        os.umask(old)
    mode = stat.S_IMODE((tmp_path / "figure.png").stat().st_mode)
    assert mode == stat.S_IMODE(plain.stat().st_mode) == 0o644


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "manifest.json"
    write_atomic(target, "old")
    with pytest.raises(RuntimeError), atomic_file(target, "w") as f:
        f.write("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["manifest.json"]

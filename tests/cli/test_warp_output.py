"""Warp's own output: quiet by default in every command, ``-v`` keeps it; the cold-cache note."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

from dualwarp import warp_interop
from dualwarp.cli import build_parser
from dualwarp.environment import VERBOSE

KERNEL_SCRIPT = textwrap.dedent(
    """
    import sys

    {first}
    import warp as wp


    @wp.kernel
    def fill(a: wp.array(dtype=float)):
        a[wp.tid()] = 1.0


    a = wp.zeros(3, dtype=float, device="cpu")
    wp.launch(fill, dim=3, inputs=[a], device="cpu")
    print("sum", a.numpy().sum())
    """
)


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != VERBOSE}
    return {**env, **extra}


def _run_kernel(tmp_path, first, **env):
    script = tmp_path / "kernel.py"
    script.write_text(KERNEL_SCRIPT.format(first=first))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=_env(**env),
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert "sum 3.0" in out.stdout
    return out.stdout + out.stderr


def test_quiet_warp_hides_the_banner_module_lines_and_driver_warning(tmp_path):
    """Importing dualwarp is enough (library use: Warp imported after it, or before it), and
    :func:`quiet_warp` says so; DUALWARP_VERBOSE=1 leaves Warp's output as it is."""
    for first in ("import dualwarp", "import warp, dualwarp",
                  "from dualwarp.warp_interop import quiet_warp; print('quiet', quiet_warp())"):
        quiet = _run_kernel(tmp_path, first)
        expected = (["quiet True"] if "print" in first else []) + ["sum 3.0"]
        assert quiet.splitlines() == expected, (first, quiet)
    loud = _run_kernel(tmp_path, "from dualwarp.warp_interop import quiet_warp; print('quiet', quiet_warp())",
                       DUALWARP_VERBOSE="1")
    assert "quiet False" in loud
    assert "Module " in loud and "load on device 'cpu'" in loud and "Warp 1." in loud
    assert "Module " in _run_kernel(tmp_path, "import dualwarp", DUALWARP_VERBOSE="1")


def test_verbose_flag_before_or_after_the_command():
    given = (["-v", "trials"], ["trials", "--verbose"], ["scenes", "check", "-v"], ["scenes", "-v", "list"])
    for argv in given:
        assert build_parser(argv).parse_args(argv).verbose is True, argv
    for argv in (["trials"], ["scenes", "list"]):
        assert build_parser(argv).parse_args(argv).verbose is False, argv


def test_a_command_that_loads_warp_modules_prints_none_of_their_lines(tmp_path):
    """``dualwarp scenes check`` on four boxes (it builds a newton model and steps it, loading ~60 of
    Warp's modules: the same modules as a pipeline's data stage, at a fraction of its time)."""
    from dualwarp.scenes.catalog import build_default

    catalog = tmp_path / "catalog.json"
    build_default(catalog, count=4, categories=["Box"])
    cmd = [sys.executable, "-m", "dualwarp", "scenes", "check", "--catalog", str(catalog), "--seconds", "0.2",
           "--drop", "0", "--device", "cpu"]
    out = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("4 assets, 0.2 s simulated")
    text = out.stdout + out.stderr
    assert "Module " not in text and "load on device" not in text
    assert "Warp 1." not in text and warp_interop.CUDA_DRIVER_WARNING not in text


def test_the_main_job_prints_no_warp_lines(tmp_path):
    """``dualwarp pipeline --preset smoke`` up to its data stage (one round): the README's main job
    shows its own lines only."""
    cmd = [sys.executable, "-m", "dualwarp", "pipeline", "--task", "pushing", "--preset", "smoke",
           "--run-dir", str(tmp_path / "run"), "--until", "data", "--set", "data.max_rounds=1",
           "--set", "scenes.count=4", "--set", "scenes.categories=[\"Box\"]"]
    out = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    text = out.stdout + out.stderr
    assert "pipeline: data finished" in text
    assert "Module " not in text and "load on device" not in text
    assert "Warp 1." not in text and warp_interop.CUDA_DRIVER_WARNING not in text


def test_cache_holds_compiled_looks_for_newton_modules_of_the_device_kind(tmp_path):
    assert not warp_interop.cache_holds_compiled(tmp_path / "missing", "cpu")
    assert not warp_interop.cache_holds_compiled(tmp_path, "cpu")  # empty
    (tmp_path / "wp_dualwarp.sim.success_2a7d271").mkdir()
    (tmp_path / "wp_dualwarp.sim.success_2a7d271" / "wp_dualwarp.sim.success_2a7d271.cpu1.o").write_bytes(b"")
    assert not warp_interop.cache_holds_compiled(tmp_path, "cpu")  # the kit's own modules are quick
    module = tmp_path / "wp_newton._src.sim.model_1c04fe1"
    module.mkdir()
    (module / "wp_newton._src.sim.model_1c04fe1.cpp").write_text("")
    assert not warp_interop.cache_holds_compiled(tmp_path, "cpu")  # source only: not compiled
    (module / "wp_newton._src.sim.model_1c04fe1.cpu7f15fad8.o").write_bytes(b"")
    assert warp_interop.cache_holds_compiled(tmp_path, "cpu")
    assert not warp_interop.cache_holds_compiled(tmp_path, "cuda")
    (module / "wp_newton._src.sim.model_1c04fe1.sm90.cubin").write_bytes(b"")
    assert warp_interop.cache_holds_compiled(tmp_path, "cuda")


def test_the_compile_note_is_printed_once_and_only_for_a_cold_cache(tmp_path, monkeypatch, capsys):
    import warp as wp

    warp_interop.ensure_warp()
    monkeypatch.setattr(warp_interop, "_NOTED", set())
    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(tmp_path))
    assert warp_interop.kernel_cache_cold("cpu")
    assert warp_interop.note_kernel_compile("cpu")
    assert not warp_interop.note_kernel_compile("cpu")  # once a process
    err = capsys.readouterr().err
    assert err.count("compiling kernels (first run only, ~3 min on this machine") == 1
    assert str(tmp_path) in err

    monkeypatch.setattr(warp_interop, "_NOTED", set())
    module = tmp_path / "wp_newton._src.sim.model_1c04fe1"
    module.mkdir()
    (module / "wp_newton._src.sim.model_1c04fe1.cpu7f15fad8.o").write_bytes(b"")
    assert not warp_interop.note_kernel_compile("cpu")
    assert capsys.readouterr().err == ""


def test_no_note_when_warp_caches_no_kernels(tmp_path, monkeypatch):
    import warp as wp

    warp_interop.ensure_warp()
    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(tmp_path))
    monkeypatch.setattr(wp.config, "cache_kernels", False)
    assert not warp_interop.kernel_cache_cold("cpu")

"""Zero-copy hand-off between torch tensors and Warp launches (helpers of the Warp ops).

Every Warp op of the kit (sensing, success checks) takes and returns torch tensors. The tensors
are wrapped with :func:`warp.from_torch` (no copy), kernels run on the tensor's device and, on
CUDA, on the current torch stream, so they are ordered with the surrounding torch work without a
host sync.

Warp's own output: :func:`quiet_warp` (:mod:`dualwarp.warp_output`, re-exported here) keeps its
banner, its per-module load lines and the CUDA driver's warning on a machine without one off the
terminal (every ``dualwarp`` command calls it, ``import dualwarp`` too when Warp is first imported;
``-v`` or ``DUALWARP_VERBOSE=1`` keeps them), and :func:`note_kernel_compile` says once that the
kernels are being compiled when Warp's kernel cache is cold.
"""

from __future__ import annotations

import contextlib
import os
import sys

import torch
import warp as wp

from dualwarp.warp_output import CUDA_DRIVER_WARNING, quiet_warp, verbose_requested

__all__ = ["CUDA_DRIVER_WARNING", "quiet_warp", "verbose_requested"]  # and the helpers below

_INITIALISED = False
_STREAMS: dict[tuple[int, int], wp.Stream] = {}


COMPILE_MINUTES = {"cpu": 3, "cuda": 2}
"""About how long the kernels of a first run take to compile [min], by device kind: on the CPU the
smoke pipeline took 220 s with an empty kernel cache and 73 s warm on 2 cores (fresh clone of
``eb304f3``, README), its data stage 160 s against 18 s; on a fresh H100 the first engine
benchmark spent most of its first 111 s compiling (BENCHMARKS.md)."""

_NOTED: set[str] = set()


def ensure_warp() -> None:
    """Initialise Warp once."""
    global _INITIALISED
    if not _INITIALISED:
        wp.init()
        _INITIALISED = True


def _warp_device_of(device) -> wp.Device:
    return device if isinstance(device, wp.Device) else wp.get_device(str(torch.device(device)))


def kernel_cache_cold(device: wp.Device | torch.device | str) -> bool:
    """Whether Warp's kernel cache (``warp.config.kernel_cache_dir``) looks cold for ``device``'s
    kind: :func:`cache_holds_compiled` finds nothing there (False when Warp caches no kernels)."""
    ensure_warp()
    if not wp.config.cache_kernels:
        return False  # nothing is kept: every run compiles, no "first run" to announce
    kind = "cuda" if _warp_device_of(device).is_cuda else "cpu"
    return not cache_holds_compiled(wp.config.kernel_cache_dir, kind)


def cache_holds_compiled(root: str | os.PathLike | None, kind: str) -> bool:
    """Whether kernel cache directory ``root`` holds a compiled module of newton for device kind
    ``kind`` (``"cpu"``: an ``.o``; ``"cuda"``: a ``.cubin`` or ``.ptx``).

    newton's solver modules (with mujoco_warp's) are most of a first run's compilation, so this is
    a cheap proxy (a directory listing, then one module directory at a time), not a check of every
    module's hash: after an upgrade of newton its modules compile again although the cache holds
    older ones, and a kernel of the kit edited compiles again in seconds.
    """
    suffixes = (".cubin", ".ptx") if kind == "cuda" else (".o",)
    try:
        names = os.listdir(root)
    except (OSError, TypeError):
        return False
    for name in names:
        if not name.startswith("wp_newton."):
            continue
        try:
            if any(f.endswith(suffixes) for f in os.listdir(os.path.join(root, name))):
                return True
        except OSError:
            continue
    return False


def note_kernel_compile(device: wp.Device | torch.device | str) -> bool:
    """Say once a process and device kind, on stderr, that the kernels are being compiled when
    :func:`kernel_cache_cold` (in quiet mode, the only sign of life for the first minute or two).

    Returns:
        Whether the note was printed.
    """
    ensure_warp()
    device = _warp_device_of(device)
    kind = "cuda" if device.is_cuda else "cpu"
    if kind in _NOTED:
        return False
    _NOTED.add(kind)
    if not kernel_cache_cold(device):
        return False
    print(f"compiling kernels (first run only, ~{COMPILE_MINUTES[kind]} min on this machine; "
          f"Warp's kernel cache: {wp.config.kernel_cache_dir})", file=sys.stderr, flush=True)
    return True


def warp_device(device: torch.device | str) -> wp.context.Device:
    """The Warp device that aliases a torch device."""
    ensure_warp()
    return wp.device_from_torch(torch.device(device))


@contextlib.contextmanager
def launch_scope(device: torch.device | str):
    """Make Warp launch on ``device`` and, for CUDA, on torch's current stream."""
    ensure_warp()
    device = torch.device(device)
    wdev = wp.device_from_torch(device)
    if wdev.is_cuda:
        torch_stream = torch.cuda.current_stream(device)
        index = device.index if device.index is not None else torch.cuda.current_device()
        key = (index, torch_stream.cuda_stream)
        stream = _STREAMS.get(key)
        if stream is None:
            stream = _STREAMS[key] = wp.stream_from_torch(torch_stream)
        with wp.ScopedDevice(wdev), wp.ScopedStream(stream, sync_enter=False):
            yield wdev
    else:
        with wp.ScopedDevice(wdev):
            yield wdev


def check_tensor(
    name: str,
    t: torch.Tensor,
    *,
    ndim: int | None = None,
    last: int | None = None,
    dtypes: tuple[torch.dtype, ...] | None = None,
) -> None:
    """Raise a ``ValueError``/``TypeError`` naming ``name`` when ``t`` has the wrong kind or shape."""
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if ndim is not None and t.dim() != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {tuple(t.shape)}")
    if last is not None and (t.dim() == 0 or t.shape[-1] != last):
        raise ValueError(f"{name} must have a last dimension of size {last}, got shape {tuple(t.shape)}")
    if dtypes is not None and t.dtype not in dtypes:
        names = ", ".join(str(d).replace("torch.", "") for d in dtypes)
        raise TypeError(f"{name} must have dtype {names}, got {str(t.dtype).replace('torch.', '')}")


def vec3_array(t: torch.Tensor) -> wp.array:
    """Wrap a contiguous float32 tensor [..., 3] as a Warp ``vec3`` array (no copy)."""
    return wp.from_torch(t, dtype=wp.vec3)

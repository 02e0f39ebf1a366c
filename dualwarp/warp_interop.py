"""Zero-copy hand-off between torch tensors and Warp launches (helpers of the Warp ops).

Every Warp op of the kit (sensing, success checks) takes and returns torch tensors. The tensors
are wrapped with :func:`warp.from_torch` (no copy), kernels run on the tensor's device and, on
CUDA, on the current torch stream, so they are ordered with the surrounding torch work without a
host sync.
"""

from __future__ import annotations

import contextlib

import torch
import warp as wp

_INITIALISED = False
_STREAMS: dict[tuple[int, int], wp.Stream] = {}


def ensure_warp() -> None:
    """Initialise Warp once."""
    global _INITIALISED
    if not _INITIALISED:
        wp.init()
        _INITIALISED = True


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

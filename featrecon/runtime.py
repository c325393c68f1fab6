"""Process-level settings that make CPU training faster: denormal floats, allocator caching.

Denormals (:func:`flush_denormals`): x86 CPUs compute with subnormal floats (|x| < 1.2e-38)
10-100x slower than with normal ones, and small gradients and Adam moments produce them:
measured on a Full-Depth checkpoint (learnable decoder, 256x80 batch 4, one thread), the
depth net's forward+backward took 10.7 s with denormals and 0.9 s with them flushed to
zero. Flushing changes values below 1.2e-38 only. ``train.flush_denormal`` (default true)
controls it in the trainers; the CLI turns it on for every command.

Allocator:
PyTorch on the CPU allocates its large tensors with ``malloc``; glibc serves blocks above
its mmap threshold (128 KiB, adapting up to 32 MiB) with fresh ``mmap`` pages and gives
freed memory back to the system, so every step's activations page-fault in again (a
4.7 MB tensor is ~1200 faults). :func:`keep_freed_memory` raises both thresholds with
``mallopt`` so freed blocks are reused: measured with bench/warp.py on the 2-core machine,
the C=32 warp forward went from 40 ms to 17 ms. The cost is that the process keeps its
peak heap (it does not shrink between steps), which a training process reaches every
step anyway. Set ``FEATRECON_MALLOC=system`` to keep the allocator's defaults.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

M_TRIM_THRESHOLD = -1  # glibc mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Tune glibc malloc to reuse freed memory (once per process) -> True when applied.

    A no-op (False) off Linux/glibc or with ``FEATRECON_MALLOC=system``.
    """
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if os.environ.get("FEATRECON_MALLOC", "").lower() == "system" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (e.g. musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _applied = mallopt(M_MMAP_THRESHOLD, 1 << 30) == 1 and mallopt(M_TRIM_THRESHOLD, 2**31 - 1) == 1
    return _applied


def flush_denormals(enable: bool = True) -> bool:
    """Treat subnormal floats as zero on this process's CPU threads -> True when supported."""
    import torch

    return bool(torch.set_flush_denormal(bool(enable)))


def configure_cpu() -> None:
    """What the CLI applies to every command: flushed denormals, malloc keeping freed memory."""
    flush_denormals(True)
    keep_freed_memory()

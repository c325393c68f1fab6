"""Process-level settings that make CPU training faster: denormal floats, allocator caching.

* :func:`flush_denormals`: subnormal floats (|x| < 1.2e-38, from small gradients and Adam
  moments) are 10-100x slower on x86; flushing them changes nothing above 1.2e-38.
  ``train.flush_denormal`` (default true) in the trainers; the CLI turns it on for every command.
* :func:`keep_freed_memory`: glibc's ``malloc`` hands large freed blocks back to the system, so
  every step's activations page-fault in again; raising its thresholds with ``mallopt`` keeps
  them for reuse (the process keeps its peak heap). ``FEATRECON_MALLOC=system`` opts out.

The measurements behind both: docs/design_notes.md.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import re
import sys

from featrecon.errors import ConfigError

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


def torch_device(text: str, key: str = "--device"):
    """``text`` (cpu | cuda | cuda:N) as a torch.device that torch can use here; otherwise a
    one-line ConfigError naming ``key`` (the flag or config key that gave it)."""
    import torch  # lazy: this module is imported by the command line before any torch is needed

    text = str(text).strip()
    if not re.fullmatch(r"cpu|cuda(:\d+)?", text):
        raise ConfigError(f"{key}={text}: expected cpu, cuda or cuda:N")
    if text.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"{key}={text}: CUDA is not available (torch.cuda.is_available() is false)")
        index = int(text.split(":")[1]) if ":" in text else 0
        if index >= torch.cuda.device_count():
            raise ConfigError(f"{key}={text}: torch sees {torch.cuda.device_count()} CUDA device(s) (0 .. N-1)")
    return torch.device(text)

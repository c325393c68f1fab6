"""Atomic file writes: a failed write never replaces a good file.

Every output file of featrecon (checkpoints, reports, images, data) goes through these:
write to a temporary file in the same directory, flush and fsync, then ``os.replace``.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from featrecon.errors import FeatreconError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, mode: str = "wb"):
    """Yield a temp file object; on success it atomically replaces ``path``.

    On any exception the temp file is removed and ``path`` is untouched. An OSError
    (disk full, read-only directory) is re-raised as a one-line FeatreconError.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise FeatreconError(f"{path}: cannot write ({exc.strerror or exc})") from exc
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise FeatreconError(f"{path}: write failed, previous file kept ({exc.strerror or exc})") from exc
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))

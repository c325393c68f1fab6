"""Atomic file writes: a failed write never replaces a good file.

Every output file of featrecon (checkpoints, reports, images, data) goes through these:
write to a temporary file ``.<name>.<random>.tmp`` in the same directory, flush and
fsync, then ``os.replace`` (and fsync the directory, so the rename survives a crash).
A process killed mid-write leaves the old file and, at worst, a stale temp file that
:func:`remove_stale_temps` deletes.
"""
from __future__ import annotations

import contextlib
import glob
import os
import shutil
import tempfile
from pathlib import Path

from featrecon.errors import FeatreconError


def _umask() -> int:
    """The process umask, read without changing it where /proc allows."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):  # not supported everywhere (e.g. Windows): best effort
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, mode: str = "wb"):
    """Yield a temp file object; on success it atomically replaces ``path``.

    On any exception the temp file is removed and ``path`` is untouched. An OSError
    (disk full, read-only directory) is re-raised as a one-line FeatreconError.
    The new file gets the usual permissions (0666 minus the umask), not mkstemp's 0600.
    """
    path = Path(path)
    if path.is_dir():
        raise FeatreconError(f"{path}: is a folder (expected a file name)")
    if path.parent.exists() and not path.parent.is_dir():
        raise FeatreconError(f"{path.parent}: exists and is not a folder (needed as the folder of {path.name})")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise FeatreconError(f"{path}: cannot write ({exc.strerror or exc})") from exc
    try:
        with os.fdopen(fd, mode) as f:
            with contextlib.suppress(OSError, AttributeError):  # e.g. file systems without chmod: keep 0600
                os.fchmod(f.fileno(), 0o666 & ~_umask())
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            kept = "previous file kept" if path.is_file() else "nothing written"
            raise FeatreconError(f"{path}: write failed, {kept} ({exc.strerror or exc})") from exc
        raise
    _fsync_dir(path.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def remove_stale_temps(path: str | os.PathLike) -> list[Path]:
    """Delete the temp files an interrupted :func:`atomic_path` left next to ``path``.

    Only call this when no other process is writing ``path``. Returns the removed files.
    """
    path = Path(path)
    removed = []
    if path.parent.is_dir():
        for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed.append(tmp)
    return removed


#: the file that names the command whose outputs a folder holds (:func:`staged_dir`)
OUTPUT_MARKER = ".featrecon-output"


def _replaceable(out: Path, owner: str | None) -> bool:
    """An existing ``out`` may be replaced: empty, or the outputs of the same command ``owner``."""
    entries = list(out.iterdir())
    if not entries:
        return True
    try:
        return owner is not None and (out / OUTPUT_MARKER).read_text().strip() == owner
    except OSError:
        return False


def check_output_dir(out: str | os.PathLike, overwrite: bool = False, owner: str | None = None,
                     flag: str = "--overwrite") -> None:
    """The checks :func:`staged_dir` makes, on their own: call before the work, so that a refused
    folder costs nothing."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FeatreconError(f"{out}: exists and is not a folder (expected an output folder)")
    if out.is_dir() and not overwrite and not _replaceable(out, owner):
        raise FeatreconError(f"{out}: the output folder exists and holds other files; choose another or pass {flag}")


@contextlib.contextmanager
def staged_dir(out: str | os.PathLike, overwrite: bool = False, owner: str | None = None,
               flag: str = "--overwrite"):
    """Yield a fresh temporary folder beside ``out``; on success it becomes ``out``, on any exception
    it is removed and ``out`` is untouched: a command's outputs appear complete or not at all.

    ``owner`` (the command's name) is written into the folder (:data:`OUTPUT_MARKER`); an existing
    ``out`` is replaced when it is empty or holds ``owner``'s earlier outputs, and refused (before
    any work) otherwise unless ``overwrite``. The old folder goes only once the new one is
    complete. ``out`` naming a file is refused.
    """
    out = Path(out)
    check_output_dir(out, overwrite, owner, flag)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
        with contextlib.suppress(OSError):  # the usual permissions (0777 minus the umask), not mkdtemp's 0700
            os.chmod(stage, 0o777 & ~_umask())
    except OSError as exc:
        raise FeatreconError(f"{out}: cannot write ({exc.strerror or exc})") from exc
    try:
        yield stage
        if owner is not None:
            (stage / OUTPUT_MARKER).write_text(owner + "\n")
        old = None
        if out.exists():
            old = out.with_name(f".{out.name}.{os.getpid()}.replaced")
            os.replace(out, old)
        try:
            os.replace(stage, out)
        except OSError:
            if old is not None:
                os.replace(old, out)  # the previous outputs come back
            raise
        _fsync_dir(out.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException as exc:
        shutil.rmtree(stage, ignore_errors=True)
        if isinstance(exc, OSError):
            raise FeatreconError(f"{out}: write failed, nothing replaced ({exc.strerror or exc})") from exc
        raise

"""``python pause_in_checkpoint_write.py N MARKER featrecon-args...``: run the featrecon CLI, but the
N-th checkpoint write stops half-way: half the bytes are in the temp file, then ``MARKER`` is created
and the process waits for a signal. A test kills it there, so the kill lands inside the write by
construction instead of by timing."""
import os
import signal
import sys
from pathlib import Path

import featrecon.checkpoint as checkpoint
from featrecon.cli import main
from featrecon.io import atomic_path

pause_at, marker = int(sys.argv[1]), Path(sys.argv[2])
real_write = checkpoint.atomic_write_bytes
writes = 0


def paused_write(path, data: bytes) -> None:
    global writes
    writes += 1
    if writes < pause_at:
        return real_write(path, data)
    with atomic_path(path, "wb") as f:
        f.write(data[: len(data) // 2])
        f.flush()
        os.fsync(f.fileno())
        marker.touch()
        while True:  # a killing signal ends the process here
            signal.pause()


checkpoint.atomic_write_bytes = paused_write
sys.exit(main(sys.argv[3:]))

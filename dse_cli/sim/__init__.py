"""Everything PyBullet: worlds, the TurtleBot3 model, the lidar, stepping."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from typing import Iterator


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Silence what PyBullet's C code prints to file descriptor 1 (build time, argv[0]=)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # captured stdout (tests): nothing to silence
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        _c_flush()
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


try:
    _LIBC = ctypes.CDLL(None)
except OSError:  # no C library to flush
    _LIBC = None


def _c_flush() -> None:
    """Flush C's stdio buffers, so what C code printed goes where fd 1 points now."""
    if _LIBC is not None:
        _LIBC.fflush(None)

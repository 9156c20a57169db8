"""Everything PyBullet: worlds, the TurtleBot3 model, the lidar, stepping."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from typing import Iterator

try:
    _LIBC: ctypes.CDLL | None = ctypes.CDLL(None)
except OSError:  # no C library to flush
    _LIBC = None


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Silence what PyBullet's C code prints to file descriptors 1 and 2 (build time, argv[0]=)."""
    fds = []
    for stream in (sys.stdout, sys.stderr):
        try:
            fds.append(stream.fileno())
            stream.flush()
        except (AttributeError, OSError, ValueError):  # captured (tests): nothing to silence
            pass
    saved = [os.dup(fd) for fd in fds]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        yield
    finally:
        if _LIBC is not None:
            _LIBC.fflush(None)
        for fd, s in zip(fds, saved):
            os.dup2(s, fd)
            os.close(s)
        os.close(devnull)

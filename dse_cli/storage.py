"""The files dse writes: every one atomically (temp file, fsync, os.replace)."""

from __future__ import annotations

import csv
import io
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Sequence

from .errors import DseError, WriteError, write_error

_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write_bytes(path: Path, data: bytes, make_dirs: bool = True) -> None:
    """Write `data` to `path` so that a reader sees the old file or the new one, never a part; an
    OSError (no such folder, a file in the way, read-only, disk full) is a WriteError naming `path`,
    and the old file is left as it was. `make_dirs` False: a missing folder is an error, not made (a
    run directory that was removed is never made again, empty but for this file)."""
    atomic_write_files([(Path(path), data)], make_dirs)


def atomic_write_files(files: Sequence[tuple[Path, bytes]], make_dirs: bool = True) -> None:
    """Each file written as atomic_write_bytes does, in this order, with one fsync of the folders at the
    end instead of one per file (a run's outputs share a folder: 4 fsyncs a generation instead of 6)."""
    folders: dict[Path, None] = {}
    for path, data in files:
        path = Path(path)
        try:
            _write(path, data, make_dirs)
        except OSError as exc:
            raise write_error(path, exc) from None
        folders[path.parent] = None
    for folder in folders:
        try:
            _sync_dir(folder)
        except OSError as exc:
            raise write_error(folder, exc) from None


def _write(path: Path, data: bytes, make_dirs: bool) -> None:
    if make_dirs:
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes it private; give it the usual permissions
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _sync_dir(folder: Path) -> None:
    """The renames into `folder` made durable."""
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def atomic_write_text(path: Path, text: str, make_dirs: bool = True) -> None:
    atomic_write_bytes(path, text.encode("utf-8"), make_dirs)


def csv_line(values: Sequence[object]) -> str:
    """One row of csv_text's CSV (a row's text does not depend on the others)."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def csv_text(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()


class RunDirGone(WriteError):
    """The run directory was removed (or replaced by another folder) while the run wrote to it."""


class RunPlace:
    """The run directory as it was when the run began (device and inode), to tell when it is gone: every
    write then stops the run, rather than make an empty folder of the same name again."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        st = os.stat(run_dir)
        self.identity = (st.st_dev, st.st_ino)

    def gone(self) -> bool:
        try:
            st = os.stat(self.run_dir)
        except OSError:
            return True
        return (st.st_dev, st.st_ino) != self.identity

    def error(self) -> RunDirGone:
        return RunDirGone(f"{self.run_dir} was removed (or replaced) while the run wrote to it; the run stopped and "
                          "wrote nothing more (nothing is left to resume there): start a new run")

    def check(self) -> None:
        if self.gone():
            raise self.error()


def lock_run_dir(run_dir: Path) -> Any:
    """An exclusive lock on the run directory (its .lock) for as long as a coordinator writes to it (dse
    evolve, post-eval, a study's post-evaluation); close the returned file to release it."""
    import fcntl
    import stat

    path = run_dir / ".lock"
    try:  # without blocking: a FIFO there would hold open() until someone wrote to it
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NONBLOCK | os.O_CLOEXEC, 0o666)
    except OSError as exc:
        raise write_error(path, exc) from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise DseError(f"{path} is not a regular file; remove it (dse makes it), then try again")
    fh = os.fdopen(fd, "a")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise DseError(f"{run_dir} is in use by another dse evolve; wait for it to end, or stop it") from None
    return fh

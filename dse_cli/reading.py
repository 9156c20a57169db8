"""How dse reads a file it is given: run files, configs, genomes, targets and study files.

One discipline, so that no reader hangs, runs out of memory or prints a traceback:

* regular files only: a FIFO (which would block), a device (/dev/zero never ends), a socket or a
  folder is one line; the file is opened without blocking and checked with fstat on the open
  descriptor, so that what is checked is what is read (a symlink is followed, then judged);
* a size limit, enforced while reading (a file that grows past it is not read further);
* UTF-8 text, a bad byte named by its offset;
* JSON and TOML errors as one line with line and column; JSON objects and arrays nested at most
  MAX_DEPTH deep (deeper is no dse file, and would overflow a recursive reader later on).

Every error is a DseError (or the subclass the caller names) saying the path and what is wrong.
"""

from __future__ import annotations

import json
import os
import stat
import tomllib
from pathlib import Path
from typing import Any

from .errors import DseError, shorten

MB = 1 << 20
MAX_BYTES = 256 * MB  # a checkpoint of a large population is a few MB; nothing dse writes comes near this
MAX_DEPTH = 64  # a genome is 4 levels deep, a checkpoint 7

_open = os.open  # a test replaces it (root reads every file: a refusal cannot be made with chmod)
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def read_bytes(path: Path | str, what: str = "file", limit: int = MAX_BYTES, error: type[DseError] = DseError,
               missing: str = "file not found") -> bytes:
    """The bytes of the regular file `path`, at most `limit` of them; `what` names it in the message."""
    try:
        fd = _open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error(f"{path}: {missing}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a directory, not a file ({what})") from None
    except OSError as exc:
        raise error(f"{path}: cannot be read: {exc.strerror or exc}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise error(f"{path}: is {_kind(mode)}, not a regular file ({what})")
        os.set_blocking(fd, True)
        chunks, size = [], 0
        while True:
            chunk = os.read(fd, min(MB, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if size > limit:
                raise error(f"{path}: over the {_size(limit)} limit ({what}); is it the right file?")
        return b"".join(chunks)
    except OSError as exc:
        raise error(f"{path}: cannot be read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def _size(n: int) -> str:
    return f"{n // MB} MB" if n >= MB else f"{n} bytes"


def read_text(path: Path | str, what: str = "file", limit: int = MAX_BYTES, error: type[DseError] = DseError,
              missing: str = "file not found") -> str:
    """The file as UTF-8 text (a byte-order mark dropped)."""
    raw = read_bytes(path, what, limit, error, missing)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (bad byte at offset {exc.start})") from None


def depth_error(data: Any, max_depth: int = MAX_DEPTH) -> bool:
    """Whether the lists and dicts of `data` nest deeper than max_depth (checked without recursion)."""
    todo = [(data, 1)]
    while todo:
        item, depth = todo.pop()
        if isinstance(item, (dict, list)):
            if depth > max_depth:
                return True
            todo.extend((v, depth + 1) for v in (item.values() if isinstance(item, dict) else item))
    return False


def loads_json(text: str, path: Path | str, what: str = "JSON file", error: type[DseError] = DseError,
               max_depth: int = MAX_DEPTH, invalid: str = "not valid JSON", **kw: Any) -> Any:
    """JSON text parsed, with one-line errors ("PATH: {invalid} at line L column C: ..."); kw go to
    json.loads (object_pairs_hook, parse_constant)."""
    deep = f"{path}: {invalid}: nested too deeply (more than {max_depth} levels, {what})"
    try:
        data = json.loads(text, **kw)
    except json.JSONDecodeError as exc:
        raise error(f"{path}: {invalid} at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise error(deep) from None
    except ValueError as exc:  # e.g. a number too long to convert
        raise error(f"{path}: {invalid}: {shorten(str(exc))}") from None
    if depth_error(data, max_depth):
        raise error(deep)
    return data


def read_json(path: Path | str, what: str = "JSON file", limit: int = MAX_BYTES, error: type[DseError] = DseError,
              missing: str = "file not found", **kw: Any) -> Any:
    """A JSON file, read under this module's discipline."""
    return loads_json(read_text(path, what, limit, error, missing), path, what, error, **kw)


def read_toml(path: Path | str, what: str = "TOML file", limit: int = 16 * MB, error: type[DseError] = DseError,
              missing: str = "file not found") -> dict[str, Any]:
    """A TOML file as a dict: regular, at most `limit` bytes, UTF-8, valid TOML, bounded nesting."""
    text = read_text(path, what, limit, error, missing)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{path}: not valid TOML: nested too deeply") from None
    if depth_error(data):
        raise error(f"{path}: not valid TOML: nested too deeply (more than {MAX_DEPTH} levels)")
    return data


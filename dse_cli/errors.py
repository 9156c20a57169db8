"""The errors a user can cause, and the exit codes the CLI maps them to.

Anything that is a user's mistake (a bad file, an unknown name, an out-of-range value) is raised
as a DseError whose message names the thing and the fix; the CLI prints that one line and exits
with ``exit_code``. Any other exception is a bug of ours and keeps its traceback.
"""

from __future__ import annotations


class DseError(Exception):
    """A user-facing error: one line naming the file, the key and the fix."""

    exit_code = 2


class ConfigError(DseError):
    """A bad config.toml, flag value or template."""


class GenomeError(DseError):
    """A malformed or invalid genome file or guard expression."""


class WorldError(DseError):
    """A bad world file or an unknown world name."""


class PluginError(DseError):
    """A user plug-in (fitness.py, evolver.py) that cannot be loaded or is of the wrong shape."""


class EvaluationFailed(DseError):
    """An evaluation a command needs ended FAIL, TIMEOUT or CRASH (records.EXIT_CODES gives the code),
    or a run stopped because whole generations failed; details were printed."""

    exit_code = 1

    def __init__(self, message: str, exit_code: int = 1):
        super().__init__(message)
        self.exit_code = exit_code


class CompileError(DseError):
    """The simulation core could not be compiled in the process of its own that compiles it; that process
    printed why (its traceback: a bug of ours, or the machine's memory or disk)."""

    exit_code = 1


class Interrupted(DseError):
    """Ctrl-C or SIGTERM stopped a run; the message says how to continue it."""

    exit_code = 130


class WriteError(DseError):
    """A file or folder dse must write cannot be written (no such place, not a folder, read-only,
    disk full): the message names the path."""


def write_error(path: object, exc: OSError) -> WriteError:
    """The one line for an OSError while writing `path`."""
    where = exc.filename if exc.filename is not None else path
    why = exc.strerror or type(exc).__name__
    if isinstance(exc, (NotADirectoryError, FileExistsError)):
        why = f"{why} (a file stands where a folder is needed)"
    place = "" if str(where) == str(path) else f"{shorten(str(where))}: "
    return WriteError(f"cannot write {shorten(str(path))}: {place}{why}")


def shorten(text: str, limit: int = 120) -> str:
    """An echoed value cut to a readable length: its start and end, and how much was left out."""
    if len(text) <= limit:
        return text
    keep = limit // 2 - 10
    return f"{text[:keep]}…[{len(text) - 2 * keep} characters]…{text[-keep:]}"


def closest(name: str, known: list[str] | tuple[str, ...] | set[str]) -> str:
    """' (did you mean X?)' for the nearest known name, or '' when none is close."""
    import difflib

    match = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.6)
    return f" (did you mean '{match[0]}'?)" if match else ""


PATH_LIMIT = 400  # an absolute path is named whole up to this length (a Fuel cache under a deep HOME)


def readable(message: str, limit: int = 120) -> str:
    """A message with every echoed value longer than `limit` characters (a 10,000-character state
    name, a 900-digit number) cut to its start and end, so that the line stays readable; an absolute
    path (a place the user is told to look or put something) up to PATH_LIMIT is kept whole."""
    import re

    def cut(m: re.Match[str]) -> str:
        word = m.group(0)
        return word if word.startswith("/") and len(word) <= PATH_LIMIT else shorten(word, limit)

    message = re.sub(r"\S{%d,}" % (limit + 1), cut, message)
    return shorten(message, 2000)

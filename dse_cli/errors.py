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
    """Every evaluation of a command failed (the genome or fitness raised); details were printed."""

    exit_code = 1


def closest(name: str, known: list[str] | tuple[str, ...] | set[str]) -> str:
    """' (did you mean X?)' for the nearest known name, or '' when none is close."""
    import difflib

    match = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.6)
    return f" (did you mean '{match[0]}'?)" if match else ""

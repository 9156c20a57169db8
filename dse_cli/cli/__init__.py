"""The `dse` command line: parse flags, call one library function, render the result."""

from __future__ import annotations

from . import evaluate, evolve, export, posteval, ros2, runs, study, tools, world  # noqa: F401  (they register their commands on the app)
from .app import app, main

__all__ = ["app", "main"]

if __name__ == "__main__":
    main()

"""Where the shipped data lives: worlds/ and templates/.

In a source checkout they sit at the top of the repository; in an installed wheel (or an editable
install) they are the data packages ``dse_cli._data.worlds`` and ``dse_cli._data.templates``.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path


def data_dir(name: str) -> Path:
    """The folder of shipped data files `name` ('worlds' or 'templates')."""
    checkout = Path(__file__).resolve().parent.parent
    if (checkout / "pyproject.toml").is_file() and (checkout / name).is_dir():
        return checkout / name
    return Path(str(importlib.resources.files("dse_cli") / "_data" / name))


def template(name: str) -> Path:
    """A file shipped in templates/ (config.toml, fsm_template.json, example_genome.json, …)."""
    return data_dir("templates") / name

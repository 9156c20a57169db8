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


def shown(path: str | Path) -> str:
    """A file as a header line names it: a shipped template by its file name (fsm_template_follow.json,
    as a world's [evolve] table names it; the --template options take its path, templates/NAME), anything
    else as given."""
    p = Path(path)
    return p.name if p.parent == data_dir("templates") and p.is_file() else str(path)


def shipped_template_of(behaviour_set: str) -> Path | None:
    """The first genome template in templates/ that uses `behaviour_set` (e.g. follow_6), else None."""
    import json

    for path in sorted(template("").glob("fsm_template*.json")):
        try:
            if json.loads(path.read_text()).get("behaviour_set") == behaviour_set:
                return path
        except (OSError, ValueError, AttributeError):
            continue
    return None

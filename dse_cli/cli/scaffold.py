"""`dse init [DIR]`: the original's working-directory workflow, scaffolded from templates/."""

from __future__ import annotations

from pathlib import Path

from .. import config as cfgmod
from ..errors import DseError
from ..resources import template
from ..storage import atomic_write_text

# what `dse init` writes, and from which template
FILES = {
    "config.toml": None,  # generated: every key, with file_template pointing at the local template
    "fsm_template.json": "fsm_template.json",
    "evolver.py": "evolver.py",
    "fitness.py": "fitness.py",
    "rr.toml": "rr.toml",
    "study.toml": "study.toml",
    "test_candidate.json": "example_genome.json",
}


def init_dir(directory: Path, force: bool = False) -> list[tuple[Path, str]]:
    """Write the working-directory files; existing files are kept unless force. Returns (path, action)."""
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise DseError(f"{directory} exists and is not a directory")
    directory.mkdir(parents=True, exist_ok=True)
    done = []
    for name, source in FILES.items():
        path = directory / name
        existed = path.exists()
        if existed and not force:
            done.append((path, "kept (exists; --force overwrites)"))
            continue
        if source is None:
            text = cfgmod.to_toml(cfgmod.DEFAULTS.replace(file_template="fsm_template.json"))
        else:
            text = template(source).read_text()
        atomic_write_text(path, text)
        done.append((path, "overwritten" if existed else "written"))
    return done

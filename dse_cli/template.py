"""The genome template (the original's fsm_template.json plus its expression template): the
behaviour set, the guard variables with their bounds, the fitness to use, and the creation limits."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .behaviours import BehaviourSet, load_behaviour_set
from .episodes.controller import VARIABLES
from .errors import ConfigError, closest
from .genome import GenomeSpec
from .resources import template

KEYS = {"format", "version", "behaviour_set", "fitness", "variables", "num_transitions_creation",
        "max_transitions", "max_transitions_same", "enable_long_bool"}


@dataclass(frozen=True)
class Template:
    path: Path
    sha256: str
    spec: GenomeSpec
    behaviours: BehaviourSet
    fitness: str
    num_transitions_creation: int


# complexity over 10: the genome template: one check per key, each a one-line message naming it
def load_template(path: str | Path | None = None) -> Template:  # noqa: C901
    path = Path(path) if path else template("fsm_template.json")
    from .reading import read_bytes

    if not path.exists() and not path.is_symlink():
        shipped = template(path.name)
        hint = f"; the shipped {path.name} is {shipped}" if path.name and shipped.is_file() else ""
        raise ConfigError(f"genome template {path} not found{hint}")
    raw = read_bytes(path, "JSON genome template", error=ConfigError)
    try:
        data = json.loads(raw)
    except RecursionError:
        raise ConfigError(f"{path}: not a readable JSON genome template: nested too deeply") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a readable JSON genome template: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != "dse-fsm-template" or data.get("version") != 1:
        raise ConfigError(f"{path}: expected \"format\": \"dse-fsm-template\" and \"version\": 1")
    for k in data:
        if k not in KEYS:
            raise ConfigError(f"{path}: {k}: unknown key{closest(k, KEYS)}")

    def integer(k: str, default: int, lo: int, hi: int) -> int:
        v = data.get(k, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ConfigError(f"{path}: {k}: expected a whole number from {lo} to {hi}, got {v!r}")
        return v

    if not isinstance(data.get("behaviour_set", "basic_4"), str):
        known = sorted(q.stem for q in template("behaviours").glob("*.toml"))
        raise ConfigError(f"{path}: behaviour_set: expected the name of a behaviour set (known: "
                          f"{', '.join(known)}) or the path of a .toml file, got "
                          f"{data['behaviour_set']!r}")
    try:
        bset = load_behaviour_set(str(data.get("behaviour_set", "basic_4")), relative_to=path.parent)
    except ConfigError as exc:
        raise ConfigError(f"{path}: behaviour_set: {exc}") from None
    variables: dict[str, tuple[float, float]] = {}
    table: Any = data.get("variables")
    if not isinstance(table, dict) or not table:
        raise ConfigError(f"{path}: variables: expected an object of name: [low, high]")
    for name, bounds in table.items():
        if name not in VARIABLES:
            raise ConfigError(f"{path}: variables.{name}: unknown variable{closest(name, VARIABLES)}; "
                              f"known: {', '.join(VARIABLES)}")
        if (not isinstance(bounds, list) or len(bounds) != 2
                or not all(isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b)
                           for b in bounds)
                or bounds[0] >= bounds[1]):
            raise ConfigError(f"{path}: variables.{name}: expected [low, high] with low < high")
        variables[name] = (float(bounds[0]), float(bounds[1]))
    long_bool = data.get("enable_long_bool", False)
    if not isinstance(long_bool, bool):
        raise ConfigError(f"{path}: enable_long_bool: expected true or false")
    fitness = data.get("fitness", "driver")
    if not isinstance(fitness, str) or not fitness:
        raise ConfigError(f"{path}: fitness: expected the name of a fitness function")
    max_t = integer("max_transitions", 10, 1, 1000)
    spec = GenomeSpec(bset.names, str(data.get("behaviour_set", "basic_4")), variables, max_t,
                      integer("max_transitions_same", 10, 1, 1000), long_bool)
    return Template(path, hashlib.sha256(raw).hexdigest(), spec, bset, fitness,
                    integer("num_transitions_creation", 4, 0, max_t))

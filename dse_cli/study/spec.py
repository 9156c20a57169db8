"""study.toml: a base configuration, named conditions (config overrides), the seeds and the
post-evaluation of a study (templates/study.toml documents every key). Everything is checked here,
before anything runs: every error is one line naming the file, the key and the fix."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import config as cfgmod
from ..config import Config
from ..errors import ConfigError, DseError, closest, shorten
from .runrepeat import table

TOP_KEYS = ("study", "base", "conditions")
STUDY_KEYS = ("name", "seeds", "post_eval")
SEEDS_KEYS = ("start", "count")
POST_EVAL_KEYS = ("repeats", "physics")
PHYSICS = ("kinematic", "dynamic")
# keys the study itself sets in every run's configuration
CONTROLLED = {"seed": "[study] seeds", "num_post_eval": "[study] post_eval.repeats",
              "post_eval_physics": "[study] post_eval.physics"}
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
MAX_SEEDS = 10_000


@dataclass(frozen=True)
class Condition:
    name: str
    overrides: dict[str, Any]  # the condition's own keys
    cfg: Config  # defaults < [base] < the condition, with the study's post-evaluation keys


@dataclass(frozen=True)
class PostEval:
    repeats: int
    physics: tuple[str, ...]  # the physics reported, in order (the first one is the study's statistic)


@dataclass(frozen=True)
class Study:
    path: Path
    name: str
    seeds: tuple[int, ...]
    post_eval: PostEval
    base: dict[str, Any]
    conditions: tuple[Condition, ...]
    text: str  # the file as written, kept in the study directory


def _table(value: Any, where: str, known: tuple[str, ...], example: str) -> dict[str, Any]:
    return table(value, where, known, f"e.g. {example} (templates/study.toml documents every key)")


def _int(value: Any, where: str, lo: int, example: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < lo:
        raise ConfigError(f"{where}: expected a whole number >= {lo}, got {shorten(repr(value), 60)}; e.g. {example}")
    return value


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    example = "seeds = { start = 1, count = 20 } or seeds = [1, 2, 3]"
    if value is None:
        raise ConfigError(f"{where}: missing: a study needs seeds; add {example}")
    if isinstance(value, dict):
        _table(value, where, SEEDS_KEYS, "seeds = { start = 1, count = 20 }")
        for k in SEEDS_KEYS:
            if k not in value:
                raise ConfigError(f"{where}.{k}: missing; write {example}")
        start = _int(value["start"], f"{where}.start", 0, "start = 1")
        count = _int(value["count"], f"{where}.count", 1, "count = 20")
        if count > MAX_SEEDS:
            raise ConfigError(f"{where}.count: {count} seeds is more than {MAX_SEEDS}; split the study")
        seeds = list(range(start, start + count))
    elif isinstance(value, list):
        if not value:
            raise ConfigError(f"{where}: an empty list; give at least one seed, e.g. {example}")
        seeds = [_int(s, f"{where}[{i}]", 0, "seeds = [1, 2, 3]") for i, s in enumerate(value)]
        dup = sorted({s for s in seeds if seeds.count(s) > 1})
        if dup:
            raise ConfigError(f"{where}: seed {dup[0]} is listed twice; each seed is one run per condition")
    else:
        raise ConfigError(f"{where}: expected {example}, got {shorten(repr(value), 60)}")
    if max(seeds) > 2**63 - 1:
        raise ConfigError(f"{where}: seeds must be below 2**63")
    return tuple(seeds)


def _post_eval(value: Any, where: str) -> PostEval:
    example = 'post_eval = { repeats = 10, physics = ["kinematic", "dynamic"] }'
    data = _table(value, where, POST_EVAL_KEYS, example)
    repeats = _int(data.get("repeats", 10), f"{where}.repeats", 1, "repeats = 10")
    physics = data.get("physics", ["kinematic"])
    if isinstance(physics, str):
        physics = [physics]
    if not isinstance(physics, list) or not physics or len(set(map(str, physics))) != len(physics):
        raise ConfigError(f'{where}.physics: expected a list of different physics, e.g. physics = ["kinematic", '
                          '"dynamic"]')
    for ph in physics:
        if ph not in PHYSICS:
            raise ConfigError(f"{where}.physics: '{shorten(str(ph), 60)}' is not one of "
                              f"{', '.join(PHYSICS)}{closest(str(ph), PHYSICS)}")
    return PostEval(repeats, tuple(physics))


def _overrides(data: dict[str, Any], where: str) -> dict[str, Any]:
    for k in data:
        if k in CONTROLLED:
            raise ConfigError(f"{where}: {k} is set by the study ({CONTROLLED[k]}); remove it here")
        if k not in cfgmod.FIELDS:
            hint = closest(str(k), list(cfgmod.FIELDS))
            raise ConfigError(f"{where}: unknown config key '{shorten(str(k), 80)}'{hint}; "
                              "a condition overrides config keys (templates/config.toml lists every key)")
    return data


def run_config(base: dict[str, Any], overrides: dict[str, Any], post: PostEval, where: str) -> Config:
    """defaults < base < overrides, plus the post-evaluation keys; checked (values, ranges, world,
    fitness and plug-ins) as dse evolve checks them."""
    from ..episodes.assembly import prepare

    cfg = cfgmod.from_mapping({**base, **overrides}, where)
    extra = next((ph for ph in post.physics if ph != cfg.physics), "")
    cfg = cfg.replace(num_post_eval=post.repeats, post_eval_physics=extra)
    try:
        prepare(cfg)
    except DseError as exc:
        raise type(exc)(f"{where}: {exc}") from None
    return cfg


def load(path: Path) -> Study:
    """Read and check a study file; ConfigError (exit code 2) names the file, the key and the fix."""
    path = Path(path)
    data = _table(cfgmod.read_toml(path), str(path), TOP_KEYS, "[study] name = \"my-study\"")
    study = _table(data.get("study", {}), f"{path}: [study]", STUDY_KEYS, 'name = "my-study"')
    name = study.get("name", path.stem)
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise ConfigError(f"{path}: [study] name: '{shorten(str(name), 60)}' should be letters, digits, '.', '_' "
                          "or '-' (it names the study's folder), e.g. name = \"gate-vs-driver\"")
    seeds = _seeds(study.get("seeds"), f"{path}: [study] seeds")
    post = _post_eval(study.get("post_eval", {}), f"{path}: [study] post_eval")
    base = data.get("base", {})
    if not isinstance(base, dict):
        raise ConfigError(f'{path}: base: expected a table of config keys, e.g. [base] world = "arena_gate"')
    base = _overrides(base, f"{path}: [base]")
    raw = data.get("conditions")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{path}: conditions: missing; add at least one [[conditions]] with a name, e.g. "
                          "[[conditions]] name = \"gate\" fitness = \"gate\"")
    conditions: list[Condition] = []
    for i, entry in enumerate(raw):
        where = f"{path}: conditions[{i}]"
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: expected a table ([[conditions]] name = \"...\")")
        cname = entry.get("name")
        if not isinstance(cname, str) or not NAME.fullmatch(cname):
            raise ConfigError(f"{where}.name: {'missing' if cname is None else repr(shorten(str(cname), 60))}; each "
                              "condition needs a name of letters, digits, '.', '_' or '-', e.g. name = \"gate\"")
        if any(c.name == cname for c in conditions):
            raise ConfigError(f"{where}.name: '{cname}' names two conditions; give each its own name")
        where = f"{path}: conditions[{i}] ({cname})"
        overrides = _overrides({k: v for k, v in entry.items() if k != "name"}, where)
        conditions.append(Condition(cname, overrides, run_config(base, overrides, post, where)))
    from ..reading import read_text

    return Study(path, name, seeds, post, base, tuple(conditions), read_text(path, "study file", error=ConfigError))

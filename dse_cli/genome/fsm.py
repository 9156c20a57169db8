"""The FSM genome: states running behaviours, and ordered guarded transitions between them.

On disk a genome is JSON (``"format": "dse-fsm", "version": 1``); ``genome_from_dict`` checks
it against a ``GenomeSpec`` (from the genome template) with one-line errors naming the key.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dse_cli.errors import GenomeError, closest
from dse_cli.genome.expr import Expr, GuardError, parse, to_text

FORMAT = "dse-fsm"
VERSION = 1
MAX_FILE_BYTES = 10 * 1024 * 1024
TOP_KEYS = ("format", "version", "behaviour_set", "start", "states", "transitions", "meta")
_STATE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")


@dataclass(frozen=True)
class GenomeSpec:
    """What a genome is validated against (from the genome template)."""

    behaviours: tuple[str, ...]
    behaviour_set: str
    variables: Mapping[str, tuple[float, float]] = field(hash=False)
    max_transitions: int = 10
    max_transitions_same: int = 10
    enable_long_bool: bool = False
    max_states: int = 32


@dataclass(frozen=True)
class State:
    name: str
    behaviour: str


@dataclass(frozen=True)
class Transition:
    src: str
    dst: str
    guard: Expr

    @property
    def guard_text(self) -> str:
        return to_text(self.guard)


@dataclass(frozen=True)
class Genome:
    behaviour_set: str
    start: str
    states: tuple[State, ...]
    transitions: tuple[Transition, ...]
    meta: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def state(self, name: str) -> State:
        for s in self.states:
            if s.name == name:
                return s
        raise KeyError(name)


def _type_name(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "array"
    if isinstance(value, dict):
        return "object"
    return type(value).__name__


def _show(value: object) -> str:
    text = json.dumps(value) if isinstance(value, (str, int, float, bool)) else _type_name(value)
    return text if len(text) <= 40 else text[:37] + "..."


class _Checker:
    def __init__(self, source: str, base: str) -> None:
        self.source = source
        self.base = base

    def fail(self, path: str, message: str) -> GenomeError:
        where = self.base + path if path else self.base.rstrip(".")
        return GenomeError(f"{self.source}: {where}: {message}" if where else f"{self.source}: {message}")

    def obj(
        self, value: object, path: str, keys: tuple[str, ...], required: tuple[str, ...]
    ) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(path, f"expected an object, got {_show(value)}")
        prefix = f"{path}." if path else ""
        for key in value:
            if key not in keys:
                raise self.fail(
                    prefix + str(key),
                    f"unknown key; valid keys: {', '.join(keys)}" + closest(str(key), keys),
                )
        for key in required:
            if key not in value:
                raise self.fail(prefix + key, "missing key")
        return value

    def string(self, value: object, path: str) -> str:
        if not isinstance(value, str):
            raise self.fail(path, f"expected a string, got {_show(value)}")
        return value

    def state_ref(self, value: object, path: str, names: list[str]) -> str:
        name = self.string(value, path)
        if name not in names:
            known = sorted(names)
            raise self.fail(path, f"unknown state '{name}'; known: {', '.join(known)}" + closest(name, known))
        return name


def _state_path(name: str) -> str:
    if _STATE_NAME.fullmatch(name):
        return f"states.{name}"
    shown = json.dumps(name if len(name) <= 40 else name[:37] + "...")
    return f"states[{shown}]"


def _check_header(data: object, spec: GenomeSpec, check: _Checker) -> str:
    """format, version and behaviour_set present and of their kind; returns the line naming the valid set."""
    if not isinstance(data, dict):
        raise check.fail("", f'expected a JSON object with "format": "{FORMAT}", got {_show(data)}')
    if "format" not in data:
        raise check.fail("format", f'missing key (expected "{FORMAT}")')
    if data["format"] != FORMAT:
        raise check.fail("format", f'expected "{FORMAT}", got {_show(data["format"])}')
    version = data.get("version")
    if "version" not in data:
        raise check.fail("version", f"missing key (expected {VERSION})")
    if not isinstance(version, int) or isinstance(version, bool):
        raise check.fail("version", f"expected an integer, got {_show(version)}")
    if version != VERSION:
        raise check.fail(
            "version", f"format version {version} is not supported (this dse reads version {VERSION})"
        )
    valid_set = (
        f'the valid value is "{spec.behaviour_set}", the behaviour set of the genome template '
        f"(behaviours: {', '.join(spec.behaviours)})"
    )
    if "behaviour_set" not in data:
        raise check.fail("behaviour_set", f'missing key; {valid_set}: add "behaviour_set": "{spec.behaviour_set}"')
    if not isinstance(data["behaviour_set"], str):
        raise check.fail("behaviour_set", f"expected a string, got {_show(data['behaviour_set'])}; {valid_set}")
    return valid_set


def _states(raw_states: Any, spec: GenomeSpec, check: _Checker) -> list[State]:
    """A genome's "states": at least one, at most max_states, each a valid name with a known behaviour."""
    if not isinstance(raw_states, dict):
        raise check.fail("states", f"expected an object of states, got {_show(raw_states)}")
    if not raw_states:
        raise check.fail("states", "a genome needs at least one state")
    if len(raw_states) > spec.max_states:
        raise check.fail("states", f"{len(raw_states)} states exceed max_states {spec.max_states}")
    behaviours = sorted(spec.behaviours)
    states: list[State] = []
    for name, raw in raw_states.items():
        path = _state_path(name)
        if not _STATE_NAME.fullmatch(name):
            raise check.fail(
                path,
                "invalid state name; use 1-64 letters, digits and '_', not starting with a digit",
            )
        entry = check.obj(raw, path, ("behaviour",), ("behaviour",))
        behaviour = check.string(entry["behaviour"], f"{path}.behaviour")
        if behaviour not in spec.behaviours:
            raise check.fail(
                f"{path}.behaviour",
                f"unknown behaviour '{behaviour}'; known: {', '.join(behaviours)}"
                + closest(behaviour, behaviours),
            )
        states.append(State(name, behaviour))
    return states


def _transitions(raw_transitions: Any, spec: GenomeSpec, check: _Checker, names: list[str]) -> list[Transition]:
    """A genome's "transitions": between its states, each guard parsed, within max_transitions(_same)."""
    if not isinstance(raw_transitions, list):
        raise check.fail("transitions", f"expected an array of transitions, got {_show(raw_transitions)}")
    if len(raw_transitions) > spec.max_transitions:
        raise check.fail(
            "transitions",
            f"{len(raw_transitions)} transitions exceed max_transitions {spec.max_transitions}",
        )
    transitions: list[Transition] = []
    pairs: Counter[tuple[str, str]] = Counter()
    for i, raw in enumerate(raw_transitions):
        path = f"transitions[{i}]"
        entry = check.obj(raw, path, ("from", "to", "guard"), ("from", "to", "guard"))
        src = check.state_ref(entry["from"], f"{path}.from", names)
        dst = check.state_ref(entry["to"], f"{path}.to", names)
        text = check.string(entry["guard"], f"{path}.guard")
        try:
            guard = parse(text, spec.variables, spec.enable_long_bool)
        except GuardError as exc:
            raise check.fail(f"{path}.guard", str(exc)) from None
        pairs[(src, dst)] += 1
        if pairs[(src, dst)] > spec.max_transitions_same:
            raise check.fail(
                path,
                f"{pairs[(src, dst)]} transitions from '{src}' to '{dst}' exceed "
                f"max_transitions_same {spec.max_transitions_same}",
            )
        transitions.append(Transition(src, dst, guard))
    return transitions


def _from_dict(data: object, spec: GenomeSpec, check: _Checker) -> Genome:
    """A genome's JSON object, checked key by key (one line naming the first that is wrong)."""
    valid_set = _check_header(data, spec, check)
    top = check.obj(data, "", TOP_KEYS, TOP_KEYS[:-1])

    behaviour_set = top["behaviour_set"]
    if behaviour_set != spec.behaviour_set:
        raise check.fail(
            "behaviour_set",
            f"the genome uses behaviour set '{behaviour_set}' but the template uses '{spec.behaviour_set}'; "
            f"{valid_set}, or give a template of '{behaviour_set}' with --template FILE"
            f"{_shipped(behaviour_set)}",
        )

    states = _states(top["states"], spec, check)
    names = [s.name for s in states]

    start = check.state_ref(top["start"], "start", names)

    transitions = _transitions(top["transitions"], spec, check, names)

    meta = top.get("meta", {})
    if not isinstance(meta, dict):
        raise check.fail("meta", f"expected an object, got {_show(meta)}")
    return Genome(behaviour_set, start, tuple(states), tuple(transitions), dict(meta))


def genome_from_dict(data: object, spec: GenomeSpec, source: str) -> Genome:
    """Validate parsed genome JSON against ``spec``; errors are prefixed with ``source``."""
    return _from_dict(data, spec, _Checker(source, ""))


def genome_to_dict(g: Genome) -> dict[str, Any]:
    """The JSON form of ``g`` (inverse of ``genome_from_dict``)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "behaviour_set": g.behaviour_set,
        "start": g.start,
        "states": {s.name: {"behaviour": s.behaviour} for s in g.states},
        "transitions": [{"from": t.src, "to": t.dst, "guard": t.guard_text} for t in g.transitions],
        "meta": dict(g.meta),
    }


def dumps_genome(g: Genome) -> str:
    """Deterministic JSON text of ``g`` (indent 2, trailing newline)."""
    return json.dumps(genome_to_dict(g), indent=2) + "\n"


def _load_json(path: Path) -> object:
    def pairs_hook(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        result: dict[str, Any] = {}
        for key, value in pairs:
            if key in result:
                raise GenomeError(f"{path}: duplicate key '{key}' in a JSON object")
            result[key] = value
        return result

    def bad_constant(name: str) -> object:
        raise GenomeError(f"{path}: {name} is not valid JSON; use a finite number")

    from ..reading import loads_json, read_text

    text = read_text(path, "genome JSON file", MAX_FILE_BYTES, GenomeError, "no such file")
    return loads_json(text, path, "genome", GenomeError, invalid="invalid JSON", object_pairs_hook=pairs_hook,
                      parse_constant=bad_constant)


def load_genome(path: Path, spec: GenomeSpec) -> Genome:
    """Read and validate a genome file (or a wrapper object whose ``"genome"`` is one)."""
    data = _load_json(path)
    if isinstance(data, dict) and "format" not in data and isinstance(data.get("genome"), dict):
        return _from_dict(data["genome"], spec, _Checker(str(path), "genome."))
    return _from_dict(data, spec, _Checker(str(path), ""))


def reachable_states(g: Genome) -> set[str]:
    """The states reachable from ``g.start`` through transitions (including the start)."""
    seen = {g.start}
    todo = [g.start]
    while todo:
        current = todo.pop()
        for t in g.transitions:
            if t.src == current and t.dst not in seen:
                seen.add(t.dst)
                todo.append(t.dst)
    return seen


def _shipped(behaviour_set: str) -> str:
    """' (shipped: PATH)' when a template in templates/ uses `behaviour_set`, else ''."""
    from ..resources import shipped_template_of

    path = shipped_template_of(behaviour_set)
    return f" (shipped: {path})" if path else ""

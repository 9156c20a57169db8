"""The FSM genome model: JSON round trip, validation messages, loading files, reachability."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from dse_cli import reading
from dse_cli.errors import DseError, GenomeError
from dse_cli.genome import (
    Compare,
    Genome,
    GenomeSpec,
    State,
    Transition,
    dumps_genome,
    genome_from_dict,
    genome_to_dict,
    load_genome,
    reachable_states,
)

VARIABLES = {name: (0.0, 3.5) for name in ("back", "front", "left", "min", "right", "time_state")}
SPEC = GenomeSpec(
    behaviours=("forward", "backward", "left", "right"),
    behaviour_set="basic_4",
    variables=VARIABLES,
)
LONG_SPEC = GenomeSpec(("forward", "backward", "left", "right"), "basic_4", VARIABLES, enable_long_bool=True)

EXAMPLE: dict[str, Any] = {
    "format": "dse-fsm",
    "version": 1,
    "behaviour_set": "basic_4",
    "start": "drive",
    "states": {"drive": {"behaviour": "forward"}, "turn": {"behaviour": "left"}},
    "transitions": [
        {"from": "drive", "to": "turn", "guard": "front < 0.4"},
        {"from": "turn", "to": "drive", "guard": "front > 0.8"},
    ],
    "meta": {},
}


def data(**changes: Any) -> dict[str, Any]:
    result = copy.deepcopy(EXAMPLE)
    for key, value in changes.items():
        if value is ...:
            del result[key]
        else:
            result[key] = value
    return result


def error_of(raw: object, spec: GenomeSpec = SPEC, source: str = "genome.json") -> str:
    with pytest.raises(GenomeError) as info:
        genome_from_dict(raw, spec, source)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_example_parses() -> None:
    g = genome_from_dict(EXAMPLE, SPEC, "genome.json")
    assert g.start == "drive"
    assert g.states == (State("drive", "forward"), State("turn", "left"))
    assert g.transitions[0] == Transition("drive", "turn", Compare("front", "<", 0.4))
    assert g.transitions[1].guard_text == "front > 0.8"
    assert g.state("turn").behaviour == "left"
    assert genome_to_dict(g) == EXAMPLE
    assert list(genome_to_dict(g)) == list(EXAMPLE)
    hash(g)


def test_round_trip_and_dumps() -> None:
    raw = data(
        transitions=[
            {"from": "drive", "to": "turn", "guard": "(front < 0.4 and not left > 1) or min <= .2"},
            {"from": "turn", "to": "turn", "guard": "time_state > 2"},
        ],
        meta={"fitness": 1.5, "note": "kept"},
    )
    g = genome_from_dict(raw, LONG_SPEC, "g.json")
    assert genome_from_dict(genome_to_dict(g), LONG_SPEC, "g.json") == g
    text = dumps_genome(g)
    assert text.endswith("}\n") and text == dumps_genome(g)
    assert json.loads(text)["transitions"][0]["guard"] == "(front < 0.4 and not (left > 1.0)) or min <= 0.2"
    assert genome_from_dict(json.loads(text), LONG_SPEC, "g.json") == g
    assert g.meta == {"fitness": 1.5, "note": "kept"}


def test_meta_is_optional() -> None:
    g = genome_from_dict(data(meta=...), SPEC, "genome.json")
    assert g.meta == {}
    assert g == Genome(g.behaviour_set, g.start, g.states, g.transitions)


def test_transition_order_is_kept() -> None:
    transitions = [{"from": "drive", "to": "turn", "guard": f"front < {i}"} for i in range(5)]
    g = genome_from_dict(data(transitions=transitions), SPEC, "genome.json")
    assert [t.guard_text for t in g.transitions] == [f"front < {float(i)}" for i in range(5)]


@pytest.mark.parametrize(
    ("raw", "expected"),
    [
        ([], "genome.json: expected a JSON object"),
        (data(format=...), 'genome.json: format: missing key (expected "dse-fsm")'),
        (data(format="fsm"), 'genome.json: format: expected "dse-fsm", got "fsm"'),
        (data(version=...), "genome.json: version: missing key"),
        (data(version="1"), 'genome.json: version: expected an integer, got "1"'),
        (data(version=True), "genome.json: version: expected an integer, got true"),
        (
            data(version=2),
            "genome.json: version: format version 2 is not supported (this dse reads version 1)",
        ),
        (
            data(stats={}),
            "genome.json: stats: unknown key; valid keys: format, version, behaviour_set, "
            "start, states, transitions, meta (did you mean 'states'?)",
        ),
        (data(start=...), "genome.json: start: missing key"),
        (data(states=...), "genome.json: states: missing key"),
        (data(transitions=...), "genome.json: transitions: missing key"),
        (data(behaviour_set=4), "genome.json: behaviour_set: expected a string, got 4"),
        (
            data(behaviour_set="basic_6"),
            "genome.json: behaviour_set: the genome uses behaviour set 'basic_6' "
            "but the template uses 'basic_4'",
        ),
        (data(states=[]), "genome.json: states: expected an object of states, got array"),
        (data(states={}), "genome.json: states: a genome needs at least one state"),
        (data(states={"drive": "forward"}), 'genome.json: states.drive: expected an object, got "forward"'),
        (data(states={"drive": {}}), "genome.json: states.drive.behaviour: missing key"),
        (
            data(states={"drive": {"behavior": "left"}}),
            "genome.json: states.drive.behavior: unknown key; "
            "valid keys: behaviour (did you mean 'behaviour'?)",
        ),
        (data(states={"drive": {"behaviour": 1}}), "genome.json: states.drive.behaviour: expected a string"),
        (
            data(states={"drive": {"behaviour": "forward"}, "turn": {"behaviour": "lft"}}),
            "genome.json: states.turn.behaviour: unknown behaviour 'lft'; "
            "known: backward, forward, left, right (did you mean 'left'?)",
        ),
        (
            data(states={"2drive": {"behaviour": "forward"}}),
            'genome.json: states["2drive"]: invalid state name',
        ),
        (data(states={"a b": {"behaviour": "forward"}}), 'genome.json: states["a b"]: invalid state name'),
        (data(states={"x" * 65: {"behaviour": "forward"}}), "invalid state name"),
        (data(start=None), "genome.json: start: expected a string, got null"),
        (
            data(start="drvie"),
            "genome.json: start: unknown state 'drvie'; known: drive, turn (did you mean 'drive'?)",
        ),
        (data(transitions={}), "genome.json: transitions: expected an array of transitions, got object"),
        (data(transitions=[1]), "genome.json: transitions[0]: expected an object, got 1"),
        (
            data(transitions=[{"from": "drive", "to": "trun", "guard": "front < 1"}]),
            "genome.json: transitions[0].to: unknown state 'trun'; known: drive, turn (did you mean 'turn'?)",
        ),
        (
            data(transitions=[{"from": "dr", "to": "turn", "guard": "front < 1"}]),
            "genome.json: transitions[0].from: unknown state 'dr'; known: drive, turn",
        ),
        (
            data(transitions=[{"from": "drive", "to": "turn"}]),
            "genome.json: transitions[0].guard: missing key",
        ),
        (
            data(transitions=[{"from": "drive", "to": "turn", "guard": "front < 1", "prio": 1}]),
            "genome.json: transitions[0].prio: unknown key; valid keys: from, to, guard",
        ),
        (
            data(transitions=[{"from": "drive", "to": "turn", "guard": 0.4}]),
            "genome.json: transitions[0].guard: expected a string, got 0.4",
        ),
        (data(meta=[]), "genome.json: meta: expected an object, got array"),
    ],
)
def test_validation_errors(raw: object, expected: str) -> None:
    assert expected in error_of(raw)


def test_guard_errors_carry_the_path() -> None:
    transitions = [dict(t) for t in EXAMPLE["transitions"]] + [
        {"from": "drive", "to": "turn", "guard": "fornt < 1"}
    ]
    message = error_of(data(transitions=transitions))
    assert message == (
        "genome.json: transitions[2].guard: unknown variable 'fornt' at column 1; "
        "known: back, front, left, min, right, time_state (did you mean 'front'?)"
    )
    transitions[2]["guard"] = "front < 0.3 and left > 1"
    assert "transitions[2].guard: 'and' at column 13 needs enable_long_bool" in error_of(
        data(transitions=transitions)
    )
    assert genome_from_dict(data(transitions=transitions), LONG_SPEC, "g.json").transitions[2].guard_text == (
        "front < 0.3 and left > 1.0"
    )


def test_source_prefix() -> None:
    message = error_of(data(start="x"), source="hall_of_fame.json[rank 1]")
    assert message.startswith("hall_of_fame.json[rank 1]: start: unknown state 'x'")


def test_transition_limits() -> None:
    many = [{"from": "drive", "to": "turn", "guard": "front < 1"}] * 12
    assert "genome.json: transitions: 12 transitions exceed max_transitions 10" in error_of(
        data(transitions=many)
    )
    spec = GenomeSpec(SPEC.behaviours, "basic_4", VARIABLES, max_transitions=20, max_transitions_same=3)
    mixed = [{"from": "turn", "to": "drive", "guard": "front < 1"}] + many[:4]
    assert error_of(data(transitions=mixed), spec) == (
        "genome.json: transitions[4]: 4 transitions from 'drive' to 'turn' exceed max_transitions_same 3"
    )
    assert len(genome_from_dict(data(transitions=mixed[:4]), spec, "g").transitions) == 4
    assert len(genome_from_dict(data(transitions=many[:10]), SPEC, "g").transitions) == 10


def test_state_limit() -> None:
    states = {f"s{i}": {"behaviour": "forward"} for i in range(33)}
    message = error_of(data(states=states, start="s0", transitions=[]))
    assert "genome.json: states: 33 states exceed max_states 32" in message
    del states["s32"]
    assert len(genome_from_dict(data(states=states, start="s0", transitions=[]), SPEC, "g").states) == 32


def test_errors_are_dse_errors() -> None:
    with pytest.raises(DseError):
        genome_from_dict(data(version=2), SPEC, "genome.json")


def write(tmp_path: Path, text: str | bytes, name: str = "genome.json") -> Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def load_error(path: Path) -> str:
    with pytest.raises(GenomeError) as info:
        load_genome(path, SPEC)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def test_load_genome_ok(tmp_path: Path) -> None:
    g = genome_from_dict(EXAMPLE, SPEC, "x")
    path = write(tmp_path, dumps_genome(g))
    assert load_genome(path, SPEC) == g


def test_load_genome_wrapper(tmp_path: Path) -> None:
    path = write(tmp_path, json.dumps({"rank": 1, "fitness": 3.0, "genome": EXAMPLE}))
    assert load_genome(path, SPEC) == genome_from_dict(EXAMPLE, SPEC, "x")
    path = write(tmp_path, json.dumps({"rank": 1, "genome": data(start="nope")}))
    assert f"{path}: genome.start: unknown state 'nope'" in load_error(path)


def test_load_genome_bad_files(tmp_path: Path) -> None:
    assert load_error(tmp_path / "missing.json").endswith("missing.json: no such file")
    assert "is a directory" in load_error(tmp_path)
    assert "invalid JSON at line 2 column 1" in load_error(write(tmp_path, '{"format":\n}'))
    assert "invalid JSON at line 1 column 1" in load_error(write(tmp_path, ""))
    assert "not UTF-8" in load_error(write(tmp_path, b'{"format": "\xff"}'))
    assert "duplicate key 'drive'" in load_error(write(tmp_path, '{"states": {"drive": 1, "drive": 2}}'))
    assert "NaN is not valid JSON" in load_error(write(tmp_path, '{"meta": NaN}'))
    assert "nested too deeply" in load_error(write(tmp_path, "[" * 100_000 + "]" * 100_000))
    assert f"{tmp_path / 'genome.json'}: expected a JSON object" in load_error(write(tmp_path, "[1, 2]"))
    assert "version: format version 2 is not supported" in load_error(
        write(tmp_path, json.dumps(data(version=2)))
    )


def test_load_genome_size_limit(tmp_path: Path) -> None:
    path = tmp_path / "big.json"
    with path.open("wb") as f:
        f.truncate(10 * 1024 * 1024 + 1)
    assert "over the 10 MB limit" in load_error(path)


def test_load_genome_unreadable(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write(tmp_path, dumps_genome(genome_from_dict(EXAMPLE, SPEC, "x")))

    def refuse(path: object, flags: int) -> int:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(reading, "_open", refuse)
    assert "cannot be read: Permission denied" in load_error(path)


def test_reachable_states() -> None:
    states = {name: {"behaviour": "forward"} for name in ("a", "b", "c", "d", "e")}
    transitions = [
        {"from": "a", "to": "b", "guard": "front < 1"},
        {"from": "b", "to": "c", "guard": "front < 1"},
        {"from": "c", "to": "a", "guard": "front < 1"},
        {"from": "d", "to": "e", "guard": "front < 1"},
    ]
    g = genome_from_dict(data(states=states, start="a", transitions=transitions), SPEC, "g")
    assert reachable_states(g) == {"a", "b", "c"}
    g2 = genome_from_dict(data(states=states, start="e", transitions=transitions), SPEC, "g")
    assert reachable_states(g2) == {"e"}
    assert reachable_states(genome_from_dict(EXAMPLE, SPEC, "g")) == {"drive", "turn"}


@pytest.mark.parametrize("value", [..., 4, "basic_6"])
def test_a_missing_or_bad_behaviour_set_says_what_is_valid(value):
    msg = error_of(data(behaviour_set=value))
    assert msg.startswith("genome.json: behaviour_set: ")
    assert 'the valid value is "basic_4", the behaviour set of the genome template' in msg
    assert "behaviours: forward, backward, left, right" in msg and "\n" not in msg


def test_a_template_whose_behaviour_set_is_not_a_name_lists_the_known_sets(tmp_path):
    from dse_cli.errors import ConfigError
    from dse_cli.resources import template
    from dse_cli.template import load_template

    data = json.loads(template("fsm_template.json").read_text())
    for value, words in ((5, "expected the name of a behaviour set (known: basic_4, follow_6) or the path of a "
                             ".toml file"),
                         ("basic_5", "did you mean 'basic_4'?); known: basic_4")):
        (tmp_path / "t.json").write_text(json.dumps({**data, "behaviour_set": value}))
        with pytest.raises(ConfigError) as info:
            load_template(tmp_path / "t.json")
        assert "t.json: behaviour_set: " in str(info.value) and words in str(info.value)

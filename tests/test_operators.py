"""Variation operators: every result is a valid genome, deterministic given the rng, within the limits."""

from __future__ import annotations

import dataclasses
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dse_cli.genome import (
    And,
    Compare,
    Genome,
    GenomeSpec,
    Not,
    Or,
    State,
    Transition,
    genome_from_dict,
    reachable_states,
)
from dse_cli.genome import genome_to_dict as to_dict
from dse_cli.genome.operators import (
    MUTATIONS_ALTERING,
    MUTATIONS_ATOMIC,
    create,
    crossover,
    mutate,
    repair,
)
from dse_cli.template import load_template

SPEC = load_template().spec
LONG_SPEC = dataclasses.replace(SPEC, enable_long_bool=True)
SMALL_SPEC = dataclasses.replace(SPEC, max_transitions=5, max_transitions_same=2, max_states=6)
SPECS = st.sampled_from([SPEC, LONG_SPEC, SMALL_SPEC])
SEEDS = st.integers(0, 2**32 - 1)
FAST = settings(max_examples=100, deadline=None)


def assert_valid(g: Genome, spec: GenomeSpec) -> None:
    assert genome_from_dict(to_dict(g), spec, "x") == g


def compound(g: Genome, rng: random.Random) -> Genome:
    """``g`` with its guards combined into and/or/not trees (for enable_long_bool)."""
    guards = [t.guard for t in g.transitions]
    out = []
    for t in g.transitions:
        other = rng.choice(guards)
        guard = rng.choice([And(t.guard, other), Or(Not(other), t.guard), Not(And(other, Or(t.guard, other)))])
        out.append(Transition(t.src, t.dst, guard))
    return Genome(g.behaviour_set, g.start, g.states, tuple(out), dict(g.meta))


def evolved(spec: GenomeSpec, seed: int, steps: int = 5) -> Genome:
    rng = random.Random(seed)
    g = create(spec, rng, rng.randint(0, spec.max_transitions))
    if spec.enable_long_bool:
        g = compound(g, rng)
    for _ in range(steps):
        g = mutate(g, spec, rng, rng.random())
    return g


def test_mutation_names() -> None:
    assert len(set(MUTATIONS_ATOMIC + MUTATIONS_ALTERING)) == 9


@FAST
@given(SPECS, SEEDS, st.integers(0, 12))
def test_create_valid(spec: GenomeSpec, seed: int, n: int) -> None:
    g = create(spec, random.Random(seed), n)
    assert_valid(g, spec)
    assert len(g.transitions) == min(n, spec.max_transitions)
    assert [s.behaviour for s in g.states] == list(spec.behaviours)
    assert g == create(spec, random.Random(seed), n)


def test_create_default_count_and_guards() -> None:
    g = create(SPEC, random.Random(1))
    assert len(g.transitions) == 4
    for t in g.transitions:
        assert isinstance(t.guard, Compare)
        low, high = SPEC.variables[t.guard.var]
        assert low <= t.guard.value <= high and round(t.guard.value, 3) == t.guard.value


@FAST
@given(SPECS, SEEDS)
def test_mutate_valid_and_deterministic(spec: GenomeSpec, seed: int) -> None:
    g = evolved(spec, seed, steps=20)
    assert_valid(g, spec)
    assert g == evolved(spec, seed, steps=20)


@FAST
@given(SPECS, SEEDS, SEEDS)
def test_crossover_valid_and_from_parents(spec: GenomeSpec, seed_a: int, seed_b: int) -> None:
    a, b = evolved(spec, seed_a), evolved(spec, seed_b)
    c1, c2 = crossover(a, b, spec, random.Random(seed_a ^ seed_b))
    assert (c1, c2) == crossover(a, b, spec, random.Random(seed_a ^ seed_b))
    parent_states = set(a.states) | set(b.states)
    for child in (c1, c2):
        assert_valid(child, spec)
        assert set(child.states) <= parent_states
        assert set(child.transitions) <= set(a.transitions) | set(b.transitions)


def messy(seed: int) -> Genome:
    """An invalid genome: too many states and transitions, dangling references, unreachable states."""
    rng = random.Random(seed)
    names = [f"q{k}" for k in range(rng.randint(1, 12))]
    states = tuple(State(n, rng.choice(SPEC.behaviours)) for n in names)
    pool = names + ["ghost"]
    transitions = tuple(Transition(rng.choice(pool), rng.choice(pool), Compare("front", "<", 1.0))
                        for _ in range(rng.randint(0, 30)))
    return Genome(SPEC.behaviour_set, names[0], states, transitions)


@FAST
@given(SEEDS, st.sampled_from(["random", "levels"]))
def test_repair_valid(seed: int, mode: str) -> None:
    spec = dataclasses.replace(SMALL_SPEC, max_states=4)
    g = repair(messy(seed), spec, random.Random(seed), mode)
    assert_valid(g, spec)
    assert g == repair(messy(seed), spec, random.Random(seed), mode)


def chain_genome() -> Genome:
    states = tuple(State(f"s{k}", "forward") for k in range(5))

    def t(src: int, dst: int, v: float) -> Transition:
        return Transition(f"s{src}", f"s{dst}", Compare("front", "<", v))

    # s4 is unreachable; s3 is the deepest reachable state
    transitions = (t(0, 1, 1.0), t(1, 2, 1.0), t(3, 0, 1.0), t(2, 3, 1.0), t(3, 0, 2.0), t(4, 0, 1.0), t(3, 1, 1.0))
    return Genome("basic_4", "s0", states, transitions)


def test_repair_levels_removes_deepest() -> None:
    g = chain_genome()
    spec = dataclasses.replace(SPEC, max_transitions=4)
    kept = repair(g, spec, random.Random(0), "levels").transitions
    assert kept == (g.transitions[0], g.transitions[1], g.transitions[2], g.transitions[3])
    same = dataclasses.replace(SPEC, max_transitions_same=1)
    kept = repair(g, same, random.Random(0), "levels").transitions
    assert kept == tuple(t for i, t in enumerate(g.transitions) if i != 4)


def test_repair_random_keeps_exactly_max() -> None:
    g = chain_genome()
    spec = dataclasses.replace(SPEC, max_transitions=3)
    for seed in range(50):
        kept = repair(g, spec, random.Random(seed), "random").transitions
        assert len(kept) == 3
        assert [t for t in g.transitions if t in kept] == list(kept)


def test_repair_drops_dangling_and_extra_states() -> None:
    g = chain_genome()
    dangling = Transition("s0", "nowhere", g.transitions[0].guard)
    g = Genome(g.behaviour_set, g.start, g.states, g.transitions + (dangling,))
    spec = dataclasses.replace(SPEC, max_states=3)
    out = repair(g, spec, random.Random(0), "levels")
    assert [s.name for s in out.states] == ["s0", "s1", "s2"]
    assert out.transitions == g.transitions[:2]
    assert_valid(out, spec)


def test_repair_unknown_mode() -> None:
    with pytest.raises(ValueError, match="'random', 'levels'"):
        repair(chain_genome(), SPEC, random.Random(0), "nearest")


@pytest.mark.parametrize("spec", [SPEC, LONG_SPEC])
def test_atomic_keeps_transition_count(spec: GenomeSpec) -> None:
    rng = random.Random(7)
    g = create(spec, rng, 6)
    if spec.enable_long_bool:
        g = compound(g, rng)
    changed = 0
    for _ in range(500):
        new = mutate(g, spec, rng, ratio_mutation_atomic=1.0)
        assert len(new.transitions) == len(g.transitions) and new.states == g.states
        assert_valid(new, spec)
        changed += new != g
        g = new
    assert changed > 400


def test_altering_changes_structure() -> None:
    rng = random.Random(3)
    g = create(SPEC, rng)
    for _ in range(500):
        new = mutate(g, SPEC, rng, ratio_mutation_atomic=0.0)
        assert new.states != g.states or len(new.transitions) != len(g.transitions)
        assert_valid(new, SPEC)
        g = new


def test_add_state_is_reachable() -> None:
    rng = random.Random(5)
    g = create(SPEC, rng)
    for _ in range(300):
        new = mutate(g, SPEC, rng, ratio_mutation_atomic=0.0)
        added = {s.name for s in new.states} - {s.name for s in g.states}
        assert added <= reachable_states(new)
        g = new


def test_add_start_state_puts_a_manoeuvre_before_the_old_machine() -> None:
    rng = random.Random(11)
    seen = 0
    for _ in range(400):
        g = create(SPEC, rng)
        new = mutate(g, SPEC, rng, ratio_mutation_atomic=0.0)
        if new.start == g.start:
            continue
        seen += 1
        (added,) = {s.name for s in new.states} - {s.name for s in g.states}
        assert new.start == added
        out = [t for t in new.transitions if t.src == added]
        assert len(out) == 1 and out[0].dst == g.start  # one way on: into the old start
        assert new.transitions[:-1] == g.transitions and new.states[:-1] == g.states
        assert_valid(new, SPEC)
    assert 20 < seen < 200  # one of the five altering kinds


def test_without_start_states_the_start_never_changes() -> None:
    rng = random.Random(12)
    g = create(SPEC, rng)
    for _ in range(400):
        new = mutate(g, SPEC, rng, ratio_mutation_atomic=0.0, start_states=False)
        assert new.start == g.start
        g = new

"""Canonical genomes and clone merging, re-evaluation by fitness and age, ranking by evidence."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.evolution.ea import Evolution
from dse_cli.evolution.ranking import Individual, choose_re_eval, evidence_key
from dse_cli.genome import genome_from_dict, genome_to_dict, operators
from dse_cli.genome.canonical import canonical_key
from dse_cli.records import DONE, EvalResult
from dse_cli.template import load_template


@pytest.fixture(scope="module")
def tmpl():
    return load_template()


def genome(tmpl, start, states, transitions):
    data = {"format": "dse-fsm", "version": 1, "behaviour_set": tmpl.spec.behaviour_set, "start": start,
            "states": {n: {"behaviour": b} for n, b in states.items()},
            "transitions": [{"from": a, "to": b, "guard": g} for a, b, g in transitions]}
    return genome_from_dict(data, tmpl.spec, "test")


MACHINE = ("drive", {"drive": "forward", "turn": "left", "back": "backward"},
           [("drive", "turn", "front < 0.5"), ("turn", "drive", "front > 1.0"), ("drive", "back", "min < 0.2"),
            ("back", "turn", "time_state > 2")])


def test_renamed_reordered_states_and_interleaved_transitions_are_the_same_machine(tmpl):
    a = genome(tmpl, *MACHINE)
    b = genome(tmpl, "x9", {"y": "backward", "z": "left", "x9": "forward"},  # other names, other order
               [("z", "x9", "front>1"), ("x9", "z", "front<0.500"), ("y", "z", "time_state>2.0"),
                ("x9", "y", "min < 0.2")])  # other states' transitions interleaved differently
    assert canonical_key(a) == canonical_key(b)


def test_order_within_a_state_behaviour_and_start_are_semantic(tmpl):
    a = genome(tmpl, *MACHINE)
    start, states, trans = MACHINE
    swapped = [trans[2], trans[1], trans[0], trans[3]]  # drive's two transitions in the other order
    assert canonical_key(genome(tmpl, start, states, swapped)) != canonical_key(a)
    assert canonical_key(genome(tmpl, start, {**states, "back": "right"}, trans)) != canonical_key(a)
    assert canonical_key(genome(tmpl, "turn", states, trans)) != canonical_key(a)
    other_guard = [trans[0], trans[1], ("drive", "back", "min <= 0.2"), trans[3]]
    assert canonical_key(genome(tmpl, start, states, other_guard)) != canonical_key(a)


def test_unreachable_states_dead_duplicates_and_commuted_guards_are_dropped(tmpl):
    start, states, trans = MACHINE
    a = genome(tmpl, *MACHINE)
    extra = genome(tmpl, start, {**states, "lost": "right"},
                   trans + [("lost", "drive", "front < 1"), ("drive", "turn", "front < 0.5")])
    assert canonical_key(extra) == canonical_key(a)
    covered = [trans[0], ("drive", "turn", "front < 0.3"), ("drive", "back", "front >= 0.5"),
               ("drive", "back", "min < 0.2"), trans[1], trans[3]]  # after front < 0.5 and front >= 0.5: nothing
    assert canonical_key(genome(tmpl, start, states, covered)) == canonical_key(
        genome(tmpl, start, states, [trans[0], ("drive", "back", "front >= 0.5"), trans[1], trans[3]]))
    open_gap = [trans[0], ("drive", "back", "front > 0.5"), trans[2], trans[1], trans[3]]  # front == 0.5 is left
    assert "min" in canonical_key(genome(tmpl, start, states, open_gap))
    spec = tmpl.spec.__class__(**{**tmpl.spec.__dict__, "enable_long_bool": True})

    def long(guard):
        data = genome_to_dict(genome(tmpl, "s", {"s": "forward", "t": "left"}, [("s", "t", "front < 1")]))
        data["transitions"][0]["guard"] = guard
        return canonical_key(genome_from_dict(data, spec, "test"))

    assert long("front < 1 and (min > 0.2 and left < 2)") == long("(left < 2 and front < 1.0) and min > 0.2")
    assert long("front < 1 or min > 0.2") != long("front < 1 and min > 0.2")
    assert long("not (front < 1)") != long("front < 1")


class Scripted:
    """Fitness from a table by uid (default: the number of transitions); counts requests per uid."""

    counters = {"retries": 0, "restarts": 0, "timeouts": 0}

    def __init__(self, table=None):
        self.table = table or {}
        self.calls = []

    def evaluate(self, requests):
        self.calls.append(list(requests))
        return [EvalResult(r.uid, r.index, DONE, self.table.get(r.uid, len(r.genome["transitions"]))
                           + (r.seed % 1000) / 1e4) for r in requests]


def cfg_of(**over):
    base = {"seed": 3, "num_population": 10, "num_generations": 30, "num_re_eval": 3, "size_hall_of_fame": 5}
    return cfgmod.load(None, {**base, **over}, cwd=Path("/nonexistent"))


def test_a_clone_is_one_more_sample_of_the_existing_individual(tmpl):
    evo = Evolution(cfg_of(num_population=4), tmpl)
    g = genome(tmpl, *MACHINE)
    start, states, trans = MACHINE
    renamed = genome(tmpl, "a", {"a": "forward", "b": "left", "c": "backward"},
                     [("a", "b", "front < 0.5"), ("a", "c", "min < 0.2"), ("b", "a", "front > 1"),
                      ("c", "b", "time_state > 2")])
    other = genome(tmpl, start, states, trans[:3])
    new, clones = evo._admit([(x, None) for x in (g, renamed, other, g)])
    assert [i.uid for i in new] == [0, 1] and [i.uid for i in clones] == [0, 0]
    evo.population = new
    again, clones = evo._admit([(renamed, None)])
    assert again == [] and [i.uid for i in clones] == [0]


def test_clones_are_merged_in_a_run_and_counted(tmpl):
    ev = Scripted()
    evo = Evolution(cfg_of(num_generations=8, mode_clone="sample"), tmpl)
    while not evo.done:
        evo.step(ev)
    assert sum(r.clones_merged for r in evo.rows) > 0  # the original's operators copy 56 % of children
    for row in evo.rows:
        assert row.distinct_genomes == 10
    keys = [canonical_key(genome_from_dict(i.genome, evo.spec, "t")) for i in evo.population]
    assert len(set(keys)) == len(keys)
    by_uid: dict[int, list[int]] = {}
    for call in ev.calls:
        for q in call:
            by_uid.setdefault(q.uid, []).append(q.index)
    assert all(v == list(range(len(v))) for v in by_uid.values())  # every evaluation its own index and seed


def test_an_old_elite_accumulates_samples(tmpl):
    evo = Evolution(cfg_of(num_population=10, num_re_eval=3, num_generations=40), tmpl)
    ev = Scripted({0: 50.0})  # uid 0 is far better than anything else, whatever its genome
    while not evo.done:
        evo.step(ev)
    elite = next(i for i in evo.population if i.uid == 0)
    re_evaluated = sum(any(q.uid == 0 for q in call[-3:]) for call in ev.calls[1:])  # re-evaluations come last
    assert elite.age == 40 and re_evaluated >= 10 and len(elite.samples) > re_evaluated


def test_re_evaluation_prefers_a_good_old_elite_and_checks_a_lucky_newborn():
    rng = random.Random(1)
    elite = Individual(0, {}, 0, [10 + rng.gauss(0, 1) for _ in range(10)], age=30)
    lucky = Individual(40, {}, 29, [12.0], age=1)
    crowd = [Individual(k, {}, 28, [5.0 + k / 10], age=1) for k in range(1, 20)]
    chosen = choose_re_eval([elite, lucky, *crowd], 2)
    assert {i.uid for i in chosen} == {0, 40}
    assert [i.uid for i in choose_re_eval([elite, *crowd], 1)] == [0]


def test_a_newborn_with_one_lucky_sample_does_not_outrank_an_elite_with_ten(tmpl):
    elite = Individual(0, {}, 0, [10.0] * 10, age=30)
    lucky = Individual(40, {}, 29, [20.0], age=0)
    assert sorted([lucky, elite], key=lambda i: evidence_key(i, 3))[0] is elite
    assert sorted([lucky, Individual(1, {}, 0, [10.0] * 3)], key=lambda i: evidence_key(i, 3))[0].uid == 1
    evo = Evolution(cfg_of(), tmpl)
    assert evo.min_evals == 3 and Evolution(cfg_of(num_re_eval=0), tmpl).min_evals == 1
    assert Evolution(cfg_of(min_evals_hall_of_fame=7), tmpl).min_evals == 7
    g = genome_to_dict(operators.create(evo.spec, random.Random(0), 3))
    evo.population = [Individual(0, g, 0, [10.0] * 10, age=30)]
    evo._update_hall_of_fame([evo.population[0], Individual(40, g, 29, [20.0])])
    assert [e["uid"] for e in evo.hall_of_fame_json()["individuals"]] == [0, 40]  # listed, ranked after


def test_mode_clone_mutate_turns_clones_into_new_machines(tmpl):
    """With the original's operator probabilities most children are copies; mode_clone = mutate mutates
    them again until they are new machines, so (nearly) every child is a new individual."""
    merged, newborn = {}, {}
    for mode in ("sample", "mutate"):
        evo = Evolution(cfg_of(num_generations=8, mode_clone=mode), tmpl)
        while not evo.done:
            evo.step(Scripted())
        merged[mode] = sum(r.clones_merged for r in evo.rows[1:])
        newborn[mode] = evo.next_uid
    offspring = 8 * round(0.5 * 10)
    assert merged["sample"] > offspring / 3
    assert merged["mutate"] <= offspring / 20 and newborn["mutate"] >= 10 + offspring * 0.95
    assert newborn["mutate"] > newborn["sample"]

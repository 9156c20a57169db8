"""Variation operators of the FSM genome: create, mutate, crossover and repair.

Every operator takes an explicit ``random.Random`` (never the global one), so it is deterministic
given the rng state, and returns a genome that ``genome_from_dict`` accepts for the same spec.
"""

from __future__ import annotations

import random
from collections import Counter

from dse_cli.genome.expr import OPERATORS, Compare, comparisons, replace_comparison
from dse_cli.genome.fsm import Genome, GenomeSpec, State, Transition, reachable_states

MUTATIONS_ATOMIC = ("threshold", "variable", "operator", "target")
MUTATIONS_ALTERING = ("add_transition", "remove_transition", "add_state", "remove_state", "add_start_state")
REPAIR_MODES = ("random", "levels")


def _clip(value: float, low: float, high: float) -> float:
    return float(min(max(round(value, 3), low), high))


def _random_guard(spec: GenomeSpec, rng: random.Random) -> Compare:
    var = rng.choice(list(spec.variables))
    low, high = spec.variables[var]
    return Compare(var, rng.choice(OPERATORS), _clip(rng.uniform(low, high), low, high))


def _free_pairs(g: Genome, spec: GenomeSpec) -> list[tuple[str, str]]:
    """The (from, to) pairs that can take one more transition."""
    count = Counter((t.src, t.dst) for t in g.transitions)
    names = [s.name for s in g.states]
    return [(a, b) for a in names for b in names if count[(a, b)] < spec.max_transitions_same]


def _with(g: Genome, states: tuple[State, ...] | None = None, transitions: tuple[Transition, ...] | None = None,
          start: str | None = None) -> Genome:
    return Genome(g.behaviour_set, start or g.start, g.states if states is None else states,
                  g.transitions if transitions is None else transitions, dict(g.meta))


def _new_name(g: Genome) -> str:
    used = {s.name for s in g.states}
    k = 0
    while f"s{k}" in used:
        k += 1
    return f"s{k}"


def create(spec: GenomeSpec, rng: random.Random, num_transitions: int = 4) -> Genome:
    """A random genome: one state per behaviour, a random start, ``num_transitions`` random transitions."""
    n = min(len(spec.behaviours), spec.max_states)
    states = tuple(State(f"s{k}", spec.behaviours[k % len(spec.behaviours)]) for k in range(n))
    g = Genome(spec.behaviour_set, rng.choice(states).name, states, ())
    for _ in range(min(num_transitions, spec.max_transitions)):
        pairs = _free_pairs(g, spec)
        if not pairs:
            break
        src, dst = rng.choice(pairs)
        g = _with(g, transitions=g.transitions + (Transition(src, dst, _random_guard(spec, rng)),))
    return g


def _atomic(g: Genome, spec: GenomeSpec, rng: random.Random) -> Genome | None:
    if not g.transitions:
        return None
    count = Counter((t.src, t.dst) for t in g.transitions)
    targets = [(i, s.name) for i, t in enumerate(g.transitions) for s in g.states
               if s.name != t.dst and count[(t.src, s.name)] < spec.max_transitions_same]
    possible = ["threshold", "operator"] + (["variable"] if len(spec.variables) > 1 else [])
    possible += ["target"] if targets else []
    kind = rng.choice(sorted(possible, key=MUTATIONS_ATOMIC.index))
    transitions = list(g.transitions)
    if kind == "target":
        i, dst = rng.choice(targets)
        transitions[i] = Transition(transitions[i].src, dst, transitions[i].guard)
        return _with(g, transitions=tuple(transitions))
    i = rng.randrange(len(transitions))
    t = transitions[i]
    k = rng.randrange(len(comparisons(t.guard)))
    c = comparisons(t.guard)[k]
    low, high = spec.variables[c.var]
    if kind == "threshold":
        new = Compare(c.var, c.op, _clip(c.value + rng.gauss(0.0, 0.1 * (high - low)), low, high))
    elif kind == "operator":
        new = Compare(c.var, rng.choice([op for op in OPERATORS if op != c.op]), c.value)
    else:
        var = rng.choice([v for v in spec.variables if v != c.var])
        new_low, new_high = spec.variables[var]
        frac = (c.value - low) / (high - low) if high > low else 0.5
        new = Compare(var, c.op, _clip(new_low + frac * (new_high - new_low), new_low, new_high))
    transitions[i] = Transition(t.src, t.dst, replace_comparison(t.guard, k, new))
    return _with(g, transitions=tuple(transitions))


def _altering(g: Genome, spec: GenomeSpec, rng: random.Random, start_states: bool = True) -> Genome | None:
    pairs = _free_pairs(g, spec)
    room = len(g.transitions) < spec.max_transitions
    possible = (["add_transition"] if room and pairs else []) + (["remove_transition"] if g.transitions else [])
    possible += ["add_state"] if room and len(g.states) < spec.max_states else []
    possible += ["remove_state"] if len(g.states) > 1 else []
    possible += ["add_start_state"] if start_states and room and len(g.states) < spec.max_states else []
    if not possible:
        return None
    kind = rng.choice(possible)
    if kind == "add_transition":
        src, dst = rng.choice(pairs)
        return _with(g, transitions=g.transitions + (Transition(src, dst, _random_guard(spec, rng)),))
    if kind == "remove_transition":
        i = rng.randrange(len(g.transitions))
        return _with(g, transitions=g.transitions[:i] + g.transitions[i + 1 :])
    if kind == "add_start_state":  # a new first state: a manoeuvre before the old machine takes over
        new = State(_new_name(g), rng.choice(spec.behaviours))
        t = Transition(new.name, g.start, _random_guard(spec, rng))
        return _with(g, states=g.states + (new,), transitions=g.transitions + (t,), start=new.name)
    if kind == "add_state":
        reachable = reachable_states(g)
        src = rng.choice([s.name for s in g.states if s.name in reachable])
        new = State(_new_name(g), rng.choice(spec.behaviours))
        t = Transition(src, new.name, _random_guard(spec, rng))
        return _with(g, states=g.states + (new,), transitions=g.transitions + (t,))
    name = rng.choice([s.name for s in g.states if s.name != g.start])
    return _with(g, states=tuple(s for s in g.states if s.name != name),
                 transitions=tuple(t for t in g.transitions if name not in (t.src, t.dst)))


def mutate(g: Genome, spec: GenomeSpec, rng: random.Random, ratio_mutation_atomic: float = 0.5,
           start_states: bool = True) -> Genome:
    """An atomic mutation with probability ``ratio_mutation_atomic``, else an altering one (one of
    MUTATIONS_ALTERING, drawn uniformly from those possible; ``add_start_state`` only with
    ``start_states``: a new start state whose one transition leads to the old start).

    If no mutation of the chosen kind is possible, one of the other kind is made; if none at all,
    ``g`` is returned unchanged.
    """
    if rng.random() < ratio_mutation_atomic:
        return _atomic(g, spec, rng) or _altering(g, spec, rng, start_states) or g
    return _altering(g, spec, rng, start_states) or _atomic(g, spec, rng) or g


def _child(base: Genome, other: Genome, transitions: tuple[Transition, ...]) -> Genome:
    names = {s.name for s in base.states}
    states = list(base.states)
    for s in other.states:
        if s.name not in names and any(s.name in (t.src, t.dst) for t in transitions):
            states.append(s)
            names.add(s.name)
    return _with(base, states=tuple(states), transitions=transitions)


def crossover(a: Genome, b: Genome, spec: GenomeSpec, rng: random.Random,
              mode: str = "random") -> tuple[Genome, Genome]:
    """One-point crossover of the transition lists, states matched by name; both children repaired."""
    point = rng.randint(0, min(len(a.transitions), len(b.transitions)))
    c1 = _child(a, b, a.transitions[:point] + b.transitions[point:])
    c2 = _child(b, a, b.transitions[:point] + a.transitions[point:])
    return repair(c1, spec, rng, mode), repair(c2, spec, rng, mode)


def _levels(g: Genome) -> dict[str, float]:
    """BFS level of every state from the start; unreachable states are infinitely far."""
    level: dict[str, float] = {s.name: float("inf") for s in g.states}
    level[g.start] = 0
    frontier = [g.start]
    while frontier:
        following = []
        for t in g.transitions:
            if t.src in frontier and level.get(t.dst) == float("inf"):
                level[t.dst] = level[t.src] + 1
                following.append(t.dst)
        frontier = following
    return level


def repair(g: Genome, spec: GenomeSpec, rng: random.Random, mode: str = "random") -> Genome:
    """A valid genome from ``g``: no dangling transitions, within max_states and the transition limits."""
    if mode not in REPAIR_MODES:
        raise ValueError(f"unknown repair mode {mode!r}; allowed: {', '.join(map(repr, REPAIR_MODES))}")
    states = g.states or (State("s0", spec.behaviours[0]),)
    start = g.start if any(s.name == g.start for s in states) else states[0].name
    g = _with(g, states=states, start=start)
    if len(states) > spec.max_states:
        level = _levels(g)
        order = sorted((i for i, s in enumerate(states) if s.name != start),
                       key=lambda i: (level[states[i].name], i), reverse=True)
        drop = set(order[: len(states) - spec.max_states])
        g = _with(g, states=tuple(s for i, s in enumerate(states) if i not in drop))
    names = {s.name for s in g.states}
    transitions = [t for t in g.transitions if t.src in names and t.dst in names]
    level = _levels(_with(g, transitions=tuple(transitions)))
    while True:
        count = Counter((t.src, t.dst) for t in transitions)
        candidates = [i for i, t in enumerate(transitions) if count[(t.src, t.dst)] > spec.max_transitions_same]
        if not candidates and len(transitions) > spec.max_transitions:
            candidates = list(range(len(transitions)))
        if not candidates:
            return _with(g, transitions=tuple(transitions))
        if mode == "random":
            transitions.pop(rng.choice(candidates))
        else:
            transitions.pop(max(candidates, key=lambda i: (level[transitions[i].src], i)))

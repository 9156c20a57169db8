"""The canonical form of a genome: two genomes with the same canonical form are the same machine.

What does not change what an FSM does is normalised away:

* state names: states are numbered in the order a walk from the start state meets them (the start
  is 0, then the targets of its transitions in their order, then theirs, breadth first);
* unreachable states (no path of transitions from the start) and their transitions are dropped;
* the order of transitions *between* different source states (each state only checks its own);
* guard text: guards are compared as parsed expressions, printed canonically (``front<0.350`` is
  ``front < 0.35``), with the operands of ``and`` / ``or`` chains sorted (guards have no side
  effects, so ``a and b`` is ``b and a``);
* a transition that can never fire is dropped: one that repeats an earlier one of the same state,
  one whose guard is a comparison implied by the earlier comparisons of its state on the same
  variable (after ``front < 1``, ``front < 0.5`` never fires first), and every transition after
  comparisons that together are always true (``back < 2.7`` then ``back > 1.5``).

What is kept, because it changes behaviour: each state's behaviour, the start state, and the order
of a state's own transitions (the first true guard fires). Self-transitions are kept (they reset
``time_state``).
"""

from __future__ import annotations

import json

from dse_cli.genome.expr import And, Compare, Expr, Not, Or, to_text
from dse_cli.genome.fsm import Genome


def _flatten(expr: Expr, kind: type) -> list[Expr]:
    if isinstance(expr, (And, Or)) and isinstance(expr, kind):
        return _flatten(expr.left, kind) + _flatten(expr.right, kind)
    return [expr]


def guard_key(expr: Expr) -> str:
    """Canonical text of a guard: comparisons printed canonically, and/or chains flattened with
    their operands sorted, as JSON (["and", ...], ["not", ...])."""
    return json.dumps(_guard_tree(expr), separators=(",", ":"))


def _guard_tree(expr: Expr) -> object:
    if isinstance(expr, Not):
        return ["not", _guard_tree(expr.operand)]
    if isinstance(expr, (And, Or)):
        parts = [_guard_tree(e) for e in _flatten(expr, type(expr))]
        return ["and" if isinstance(expr, And) else "or",
                *sorted(parts, key=lambda p: json.dumps(p, separators=(",", ":")))]
    return to_text(expr)


Ray = tuple[float, bool]  # a threshold and whether it is included


class _Cover:
    """What the earlier comparisons of one state cover, per variable: the widest ray below
    (x < c, or x <= c when included) and the widest above (x > c, x >= c)."""

    def __init__(self) -> None:
        self.below: dict[str, Ray] = {}
        self.above: dict[str, Ray] = {}
        self.everything = False

    @staticmethod
    def _within(c: float, incl: bool, ray: Ray | None, below: bool) -> bool:
        if ray is None:
            return False
        rc, rincl = ray
        inside = c < rc if below else c > rc
        return inside or (c == rc and (rincl or not incl))

    def fires_never(self, guard: Expr) -> bool:
        if self.everything:
            return True
        if not isinstance(guard, Compare):
            return False
        below = guard.op in ("<", "<=")
        ray = (self.below if below else self.above).get(guard.var)
        return self._within(guard.value, guard.op in ("<=", ">="), ray, below)

    def add(self, guard: Expr) -> None:
        if not isinstance(guard, Compare):
            return
        below, incl = guard.op in ("<", "<="), guard.op in ("<=", ">=")
        side = self.below if below else self.above
        old = side.get(guard.var)
        if old is None or not self._within(guard.value, incl, old, below):
            side[guard.var] = (guard.value, incl)
        lo, hi = self.below.get(guard.var), self.above.get(guard.var)
        if lo is not None and hi is not None and (hi[0] < lo[0] or (hi[0] == lo[0] and (lo[1] or hi[1]))):
            self.everything = True


def canonical_key(g: Genome) -> str:
    """A string equal for two genomes exactly when their canonical forms are equal."""
    by_src: dict[str, list[tuple[str, str]]] = {s.name: [] for s in g.states}
    cover = {s.name: _Cover() for s in g.states}
    for t in g.transitions:
        entry = (guard_key(t.guard), t.dst)
        if entry not in by_src[t.src] and not cover[t.src].fires_never(t.guard):
            by_src[t.src].append(entry)
        cover[t.src].add(t.guard)
    number = {g.start: 0}
    order = [g.start]
    for name in order:  # breadth first; `order` grows while it is walked
        for _, dst in by_src[name]:
            if dst not in number:
                number[dst] = len(order)
                order.append(dst)
    behaviour = {s.name: s.behaviour for s in g.states}
    states = [[behaviour[name], [[guard, number[dst]] for guard, dst in by_src[name]]] for name in order]
    return json.dumps([g.behaviour_set, states], separators=(",", ":"))

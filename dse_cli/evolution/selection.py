"""Survivor selection: which `k` of population + offspring live on, as small objects chosen by name
(``mode_survival``; multi-objective runs always use NSGA-II over their objectives), as DEAP's
``toolbox.select`` and Revolve2's selectors. The rules are those of dse_cli.evolution.ea's docstring.

A selector's ``ordered`` says whether the survivors are kept in the selector's order, so that a
tournament picks the earliest drawn (NSGA-II and niches), instead of the best by rank_key.
"""

from __future__ import annotations

import heapq
import math
import statistics
from collections.abc import Callable, Sequence
from typing import Protocol

from deap import base, tools
from deap.tools.emo import assignCrowdingDist

from ..config import Config
from .pareto import Objectives
from .ranking import Individual, rank_key

Values = Callable[[Individual], "list[float] | None"]


# NSGA-II fitness (plain base.Fitness subclasses, never creator): all maximised, "min" objectives negated
class Fitness1(base.Fitness):
    weights = (1.0,)


class Fitness2(base.Fitness):
    weights = (1.0,) * 2


class Fitness3(base.Fitness):
    weights = (1.0,) * 3


class Fitness4(base.Fitness):
    weights = (1.0,) * 4


class Fitness5(base.Fitness):
    weights = (1.0,) * 5


NSGA_FITNESS: dict[int, type[base.Fitness]] = {1: Fitness1, 2: Fitness2, 3: Fitness3, 4: Fitness4, 5: Fitness5}


class _Ranked:
    """An individual as DEAP's NSGA-II sees it: a vector of values to maximise as its fitness."""

    def __init__(self, ind: Individual, values: list[float]) -> None:
        self.ind = ind
        self.fitness = NSGA_FITNESS[len(values)](values)


class Selector(Protocol):
    ordered: bool

    def select(self, candidates: list[Individual], offspring: list[Individual], k: int) -> list[Individual]:
        """The k survivors among `candidates` (population + offspring; `offspring` the newborn), in order."""
        ...


def nsga2(candidates: list[Individual], k: int, values: Values) -> list[Individual]:
    """NSGA-II survivors among those with `values`, in NSGA-II order; those without samples last."""
    valid = [i for i in candidates if values(i) is not None]
    invalid = sorted((i for i in candidates if values(i) is None), key=lambda i: i.uid)
    ranked = [_Ranked(i, v) for i in valid if (v := values(i)) is not None]
    chosen = [r.ind for r in tools.selNSGA2(ranked, min(k, len(valid)))] if valid and k else []
    return nsga2_order(chosen, values) + invalid[:k - len(chosen)]


def nsga2_order(inds: list[Individual], values: Values) -> list[Individual]:
    """Sorted by Pareto front, then larger crowding distance (within `inds`), then uid."""
    ranked = [_Ranked(i, v) for i in inds if (v := values(i)) is not None]
    order: dict[int, tuple[int, float, int]] = {}
    for f, front in enumerate(tools.sortNondominated(ranked, len(ranked))):
        assignCrowdingDist(front)
        for r in front:
            order[r.ind.uid] = (f, -r.fitness.crowding_dist, r.ind.uid)
    return sorted(inds, key=lambda i: order[i.uid])


def novelty(points: list[list[float]], k: int, archive: Sequence[list[float]] = ()) -> list[float]:
    """Each point's novelty: the mean Euclidean distance to its k nearest among the other points and the
    archive's (all of them, if fewer; 0.0 when there are none)."""
    out = []
    for a, pa in enumerate(points):
        others = [pb for b, pb in enumerate(points) if b != a] + list(archive)
        d = heapq.nsmallest(k, (math.dist(pa, pb) for pb in others if len(pb) == len(pa)))
        out.append(statistics.fmean(d) if d else 0.0)
    return out


def niches(candidates: list[Individual], k: int, size: float) -> list[Individual]:
    """The k survivors of mode_survival = niches, in their order: the best of each cell (square, `size`
    wide, of the mean end position) in rank_key order, then the second best of each cell, …; those
    without a finite end position or a valid sample after them, in rank_key order."""
    seen: dict[tuple[int, ...], int] = {}  # how many of each cell are placed already
    placed: list[tuple[int, int, Individual]] = []  # (place in its cell, place in rank_key order, individual)
    rest = []
    for position, ind in enumerate(sorted(candidates, key=rank_key)):
        mean = ind.end_mean
        if not ind.samples or not mean or not all(math.isfinite(v) for v in mean):
            rest.append(ind)
            continue
        cell = tuple(math.floor(v / size) for v in mean)
        seen[cell] = seen.get(cell, 0) + 1
        placed.append((seen[cell], position, ind))
    return ([ind for *_, ind in sorted(placed, key=lambda t: t[:2])] + rest)[:k]


class ByFitness:
    """mode_survival = fitness: the best k by mean fitness (rank_key)."""

    ordered = False

    def select(self, candidates: list[Individual], offspring: list[Individual], k: int) -> list[Individual]:
        return sorted(candidates, key=rank_key)[:k]


class ByNiches:
    """mode_survival = niches: local competition over where the robot ends (cells `size` m wide)."""

    ordered = True

    def __init__(self, size: float) -> None:
        self.size = size

    def select(self, candidates: list[Individual], offspring: list[Individual], k: int) -> list[Individual]:
        return niches(candidates, k, self.size)


class ByNovelty:
    """mode_survival = novelty: NSGA-II over (mean fitness, novelty of the mean end position among the
    candidates' and the archive's). The archive (end positions; in the checkpoint) gains the most
    novel newborn's each generation (ties: smaller uid)."""

    ordered = True

    def __init__(self, neighbours: int, archive: list[list[float]] | None = None) -> None:
        self.neighbours = neighbours
        self.archive: list[list[float]] = archive if archive is not None else []
        self.scores: dict[int, float] = {}  # this generation's novelty of each candidate, by uid

    def score(self, candidates: list[Individual]) -> None:
        placed = [i for i in candidates if i.end_samples]
        values = novelty([i.end_mean for i in placed], self.neighbours, self.archive)
        self.scores = {i.uid: v for i, v in zip(placed, values)}

    def values(self, ind: Individual) -> list[float] | None:
        """(mean fitness, novelty), both maximised (None without samples)."""
        return None if not ind.samples else [ind.fitness, self.scores.get(ind.uid, 0.0)]

    def archive_most_novel(self, offspring: list[Individual]) -> None:
        placed = [i for i in offspring if i.end_samples]
        if placed:
            best = min(placed, key=lambda i: (-self.scores[i.uid], i.uid))
            self.archive.append(best.end_mean)

    def select(self, candidates: list[Individual], offspring: list[Individual], k: int) -> list[Individual]:
        self.score(candidates)
        survivors = nsga2(candidates, k, self.values)
        self.archive_most_novel(offspring)
        return survivors


class ByObjectives:
    """Multi-objective runs: NSGA-II over the objective means ("min" ones negated)."""

    ordered = True

    def __init__(self, objectives: Objectives) -> None:
        self.objectives = objectives

    def values(self, ind: Individual) -> list[float] | None:
        if not ind.objective_samples:
            return None
        return [s * v for s, v in zip(self.objectives.signs, ind.objective_means)]

    def select(self, candidates: list[Individual], offspring: list[Individual], k: int) -> list[Individual]:
        return nsga2(candidates, k, self.values)


def selector(cfg: Config, objectives: Objectives | None) -> Selector:
    """The run's survivor selection: NSGA-II over the objectives when it has several, else mode_survival's."""
    if objectives is not None:
        return ByObjectives(objectives)
    chosen: dict[str, Callable[[], Selector]] = {
        "fitness": ByFitness, "niches": lambda: ByNiches(cfg.dist_niche),
        "novelty": lambda: ByNovelty(cfg.num_novelty_neighbours)}
    return chosen[cfg.mode_survival]()

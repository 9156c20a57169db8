"""Individuals and how they are ranked: by mean fitness (survivor selection, tournaments), by
evidence (the hall of fame and "the best"), and who is re-evaluated.

* ``rank_key``: a valid fitness before NaN, higher mean first, then older (smaller uid) first. This is
  the original's ranking; survivor selection and tournaments use it (with mode_survival = niches,
  within each cell of end positions; see dse_cli.evolution.ea).
* ``evidence_key``: the same, except that an individual with fewer than ``min_evals`` valid samples
  comes after every individual that has them. The hall of fame and the best of a generation use it,
  so a newborn with one lucky sample does not outrank an elite with ten.
* ``choose_re_eval``: the original's "re-evaluation based on fitness and genome age". Each member
  gets an upper confidence bound (UCB1 over its samples, the generations it has lived as time):

      priority = mean + sigma * sqrt(2 * ln(age + 2) / n)

  n its valid samples, age the generations it has survived, sigma the evaluation noise (pooled
  standard deviation of the samples of members with at least two; before there are any, the spread
  of the members' means). The ``num_re_eval`` members with the highest priority are evaluated again.
  A good mean raises the priority; few samples raise it, so a lucky newborn is checked at once; the
  bonus grows with age, so an old elite keeps accumulating samples as long as it stays good. Members
  without a valid sample (every evaluation failed) come last. Ties: the rank_key order.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from dataclasses import dataclass, field
from typing import Any, Callable


@dataclass
class Individual:
    uid: int
    genome: dict[str, Any]
    birth: int
    samples: list[float] = field(default_factory=list)
    failures: int = 0
    age: int = 0
    objective_samples: list[list[float]] = field(default_factory=list)  # one vector per valid evaluation
    end_samples: list[list[float]] = field(default_factory=list)  # where it ended (x, y m), per valid evaluation
    # the order of the genome's states, which the operators' choices depend on: the checkpoint is JSON
    # with sorted keys, which loses the order of the genome's "states" object (empty: as the dict has it)
    state_order: list[str] = field(default_factory=list)

    @property
    def fitness(self) -> float:
        return statistics.fmean(self.samples) if self.samples else math.nan

    @property
    def std(self) -> float:
        return statistics.pstdev(self.samples) if self.samples else 0.0

    @property
    def objective_means(self) -> list[float]:
        """The per-objective mean of the objective samples (empty without samples)."""
        return [statistics.fmean(col) for col in zip(*self.objective_samples)]

    @property
    def end_mean(self) -> list[float]:
        """The mean end position (empty without samples that carry one)."""
        return [statistics.fmean(col) for col in zip(*self.end_samples)]

    @property
    def num_evals(self) -> int:
        return len(self.samples) + self.failures

    def copy(self) -> Individual:
        return dataclasses.replace(self, samples=list(self.samples),
                                   objective_samples=[list(v) for v in self.objective_samples],
                                   end_samples=[list(v) for v in self.end_samples])


def rank_key(ind: Individual) -> tuple[int, float, int]:
    """Sort key, best first: a valid fitness before NaN, higher mean first, then older (smaller uid)."""
    f = ind.fitness
    return (1, 0.0, ind.uid) if math.isnan(f) else (0, -f, ind.uid)


def evidence_key(ind: Individual, min_evals: int) -> tuple[int, tuple[int, float, int]]:
    """Sort key, best first: at least min_evals valid samples before fewer, then rank_key."""
    return (0 if len(ind.samples) >= min_evals else 1, rank_key(ind))


def sample_variance(ind: Individual) -> float:
    return statistics.variance(ind.samples)


def noise_sigma(population: list[Individual], variance: Callable[[Individual], float] = sample_variance) -> float:
    """The evaluation noise: pooled sample standard deviation of the members with >= 2 samples; else
    the spread of the members' means; 1.0 when neither says anything. `variance`: sample_variance,
    or a memo of it (statistics.variance is exact, and slow on long sample lists)."""
    pairs = [(len(i.samples) - 1, variance(i)) for i in population if len(i.samples) >= 2]
    dof = sum(d for d, _ in pairs)
    if dof > 0:
        sigma = math.sqrt(sum(d * v for d, v in pairs) / dof)
    else:
        means = [i.fitness for i in population if i.samples]
        sigma = statistics.pstdev(means) if len(means) > 1 else 0.0
    return sigma if sigma > 0 and math.isfinite(sigma) else 1.0


def re_eval_priority(ind: Individual, sigma: float) -> float:
    """UCB1 of an individual's mean: higher is re-evaluated first; -inf without a valid sample."""
    if not ind.samples:
        return -math.inf
    return ind.fitness + sigma * math.sqrt(2.0 * math.log(ind.age + 2) / len(ind.samples))


def choose_re_eval(population: list[Individual], k: int,
                   variance: Callable[[Individual], float] = sample_variance) -> list[Individual]:
    """The k members to evaluate again this generation (see the module docstring)."""
    sigma = noise_sigma(population, variance)
    return sorted(population, key=lambda i: (-re_eval_priority(i, sigma), rank_key(i)))[:k]


def default_min_evals(num_re_eval: int) -> int:
    """min_evals_hall_of_fame when unset: what one generation's re-evaluation can give (num_re_eval
    samples), at least 1."""
    return max(1, num_re_eval)

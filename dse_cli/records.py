"""Plain frozen data that crosses a process or file boundary."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

# the original's evaluation status codes
WAIT, PROG, DONE, FAIL, REST = "WAIT", "PROG", "DONE", "FAIL", "REST"


@dataclass(frozen=True)
class EvalRequest:
    """One evaluation: a genome (as its JSON dict) run once with its own seed."""

    uid: int
    genome: dict[str, Any]
    seed: int
    index: int = 0  # which evaluation of this genome (0 = first, then re-evaluations)
    bots: int = 1  # bots it drives at once: num_bots in a swarm evaluation (one genome, one shared arena)
    history_every_s: float = 0.0  # > 0: the result carries the fitness components sampled this often


@dataclass(frozen=True)
class EvalResult:
    uid: int
    index: int
    status: str  # DONE or FAIL
    fitness: float = math.nan
    components: dict[str, float] = field(default_factory=dict)
    time_sim_s: float = 0.0
    wall_s: float = 0.0
    message: str = ""
    traceback: str = ""
    history: tuple[tuple[float, dict[str, float]], ...] = ()  # (t, components) samples, when asked
    attempts: int = 1  # how many times it was started (a hung or dead world makes it start again)
    objectives: dict[str, float] = field(default_factory=dict)  # the fitness's objectives() at the end


@dataclass(frozen=True)
class StatsRow:
    """One generation of stats.csv. The CSV header is these field names, in this order; the timing
    columns (TIMING) come last and are the only ones that differ between runs of the same seed."""

    generation: int
    evaluations: int  # evaluations run this generation (offspring + re-evaluations)
    re_evaluations: int
    failures: int  # evaluations that ended FAIL (NaN fitness)
    retries: int  # evaluations re-run after their world hung or died
    restarts: int  # world processes restarted
    timeouts: int  # evaluations that missed time_timeout
    clones_merged: int  # children that were the same machine as a member: one more sample of it instead
    distinct_genomes: int  # distinct canonical genomes in the population after survivor selection
    fitness_min: float  # over the population after survivor selection (failed individuals left out)
    fitness_max: float
    fitness_mean: float
    fitness_std: float
    fitness_median: float
    best_uid: int
    best_age: int
    best_num_evals: int
    wall_s: float
    evals_per_s: float
    # more columns (multi-objective runs: per objective, hypervolume), written before the timing ones
    extra: dict[str, float] = field(default_factory=dict)


TIMING = ("wall_s", "evals_per_s")
# what a faulted run may count differently from an unfaulted one with the same seed
FAULT_COUNTERS = ("retries", "restarts", "timeouts")

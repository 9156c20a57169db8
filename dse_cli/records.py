"""Plain frozen data that crosses a process or file boundary."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Iterable


class Status(StrEnum):
    """An evaluation's status. WAIT, PROG and REST are the original's codes for what a slot goes through
    (idle, running, resetting). A result ends as one of RESULTS: DONE (it has its fitness), or, with a
    one-line reason in its message and NaN fitness, FAIL (the genome or plug-in raised, called
    sys.exit() or handed over a value that is not a number), TIMEOUT (it ran past time_timeout) or CRASH
    (the process it ran in died: os._exit(), a signal, the OOM killer)."""

    WAIT = "WAIT"
    PROG = "PROG"
    DONE = "DONE"
    FAIL = "FAIL"
    TIMEOUT = "TIMEOUT"
    CRASH = "CRASH"
    REST = "REST"


WAIT, PROG, DONE, FAIL, REST = Status.WAIT, Status.PROG, Status.DONE, Status.FAIL, Status.REST
TIMEOUT, CRASH = Status.TIMEOUT, Status.CRASH
RESULTS = (DONE, FAIL, TIMEOUT, CRASH)  # what a result's status can be
# the exit code of a command whose evaluations ended so (eval-genome, test-fit, plot-behaviour): the
# worst of its evaluations' (CRASH, then TIMEOUT, then FAIL); 2 (bad input), 3 and 130 are taken
EXIT_CODES = {DONE: 0, FAIL: 1, TIMEOUT: 4, CRASH: 5}


def worst(statuses: Iterable[Status]) -> Status:
    """The status that decides a command's exit code: CRASH over TIMEOUT over FAIL over DONE."""
    return max(statuses, key=lambda s: (EXIT_CODES.get(s, 1), s), default=DONE)


class Event(StrEnum):
    """The "event" of an events.jsonl line: the run's life, the worlds', and the evaluations' faults."""

    START = "start"  # a run began
    RESUME = "resume"  # a run was continued
    WORLD_START = "world_start"  # a world process is ready
    RETRY = "retry"  # an evaluation runs again after its world hung or died (stats.csv: retries)
    TIMEOUT = "timeout"  # an attempt ran past time_timeout; its world is killed (stats.csv: timeouts)
    CRASH = "crash"  # a world process died
    RESTART = "restart"  # a world process was started again (stats.csv: restarts)
    FAIL = "fail"  # an evaluation's result is not DONE: its "status" FAIL, TIMEOUT or CRASH (stats.csv: failures)
    STOP = "stop"  # a run stopped early (interrupted, failed generations, a write error)
    FINISH = "finish"  # a run reached num_generations
    POST_EVAL = "post_eval"  # the hall of fame's post-evaluation began
    ROBOT_EVAL = "robot_eval"  # an evaluation ran on a ros2 robot (not reproducible from its seed)
    ROBOT_LOST = "robot_lost"  # a ros2 robot went silent (died, left the network): the run goes on without it


# the stats.csv column that counts each fault event
COUNTED = {Event.FAIL: "failures", Event.RETRY: "retries", Event.RESTART: "restarts", Event.TIMEOUT: "timeouts"}


@dataclass(frozen=True)
class EvalRequest:
    """One evaluation: a genome (as its JSON dict) run once with its own seed."""

    uid: int
    genome: dict[str, Any]
    seed: int
    index: int = 0  # which evaluation of this genome (0 = first, then re-evaluations)
    bots: int = 1  # bots it drives at once: num_bots in a swarm evaluation (one genome, one shared arena)
    history_every_s: float = 0.0  # > 0: the result carries the fitness components sampled this often
    trace: bool = False  # the result carries its trace rows (episodes.controller.TRACE_HEADER, bot first)
    record: bool = False  # the result carries its simulated ROS 2 topics (a bag's messages)


@dataclass(frozen=True)
class EvalResult:
    uid: int
    index: int
    status: Status  # one of RESULTS
    fitness: float = math.nan
    components: dict[str, float] = field(default_factory=dict)
    time_sim_s: float = 0.0
    wall_s: float = 0.0
    message: str = ""
    traceback: str = ""
    history: tuple[tuple[float, dict[str, float]], ...] = ()  # (t, components) samples, when asked
    attempts: int = 1  # how many times it was started (a hung or dead world makes it start again)
    objectives: dict[str, float] = field(default_factory=dict)  # the fitness's objectives() at the end
    end_xy_m: tuple[float, ...] = ()  # where the robot ended, (x, y) m; a swarm: every bot's, in bot order
    trace: tuple[tuple[Any, ...], ...] = ()  # when asked (EvalRequest.trace): one row per control cycle
    recorded: tuple[tuple[str, Any, int], ...] = ()  # when asked (EvalRequest.record): (topic, msg, t_ns)

    @property
    def line(self) -> str:
        """Its status and reason, as the one line a command prints: 'TIMEOUT: it ran past …'."""
        return f"{self.status}: {self.message}" if self.message else str(self.status)


@dataclass(frozen=True)
class StatsRow:
    """One generation of stats.csv. The CSV header is these field names, in this order; the timing
    columns (TIMING) come last and are the only ones that differ between runs of the same seed."""

    generation: int
    evaluations: int  # evaluations run this generation (offspring + re-evaluations)
    re_evaluations: int
    failures: int  # evaluations whose result is not DONE (FAIL, TIMEOUT or CRASH; NaN fitness)
    failures_fail: int  # of those, each status: FAIL (raised, sys.exit(), not a number)
    failures_timeout: int  # TIMEOUT (past time_timeout in every attempt)
    failures_crash: int  # CRASH (its process died in every attempt)
    retries: int  # evaluations re-run after their world hung or died
    restarts: int  # world processes restarted
    timeouts: int  # attempts that ran past time_timeout (retried until max_attempts; then a TIMEOUT result)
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
    # the hall of fame's rank 1 after this generation: the best by the evidence dse ranks by (at least
    # min_evals_hall_of_fame samples before fewer), the individual a run reports; -1 and NaN when empty
    hall_of_fame_uid: int
    hall_of_fame_fitness: float  # its mean fitness over its in-run samples
    hall_of_fame_num_evals: int  # how many samples that mean has
    wall_s: float
    evals_per_s: float
    # more columns (multi-objective runs: per objective, hypervolume), written before the timing ones
    extra: dict[str, float] = field(default_factory=dict)


TIMING = ("wall_s", "evals_per_s")
# the columns a checkpoint written before dse recorded them lacks (its rows get these)
HALL_OF_FAME_COLUMNS = {"hall_of_fame_uid": -1, "hall_of_fame_fitness": math.nan, "hall_of_fame_num_evals": 0}
# what a faulted run may count differently from an unfaulted one with the same seed
FAULT_COUNTERS = tuple(COUNTED[e] for e in (Event.RETRY, Event.RESTART, Event.TIMEOUT))

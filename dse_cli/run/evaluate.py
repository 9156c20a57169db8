"""Evaluating genomes and fitness functions outside evolution: what eval-genome and test-fit run
(the parts they run on are assembled by dse_cli.episodes.assembly)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import statistics
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..behaviours import Behaviour
from ..episodes.assembly import Prepared, prepare, uses_plugin
from ..episodes.controller import TRACE_HEADER
from ..errors import ConfigError, GenomeError
from ..genome import Genome, genome_from_dict, genome_to_dict, load_genome
from ..records import DONE, EXIT_CODES, REST, RESULTS, TIMEOUT, EvalRequest, EvalResult, Status, worst
from ..seeds import derive_seed
from ..storage import atomic_write_text, csv_text
from ..template import Template


def load_genome_file(path: Path, tmpl: Template, rank: int = 1) -> Genome:
    """A genome file, or entry `rank` (1 = best) of a hall_of_fame.json."""
    if path.is_file() and path.suffix == ".json":
        try:
            data = json.loads(path.read_text())
        except (ValueError, OSError, RecursionError):  # read as a genome below, which says what is wrong
            data = None
        if isinstance(data, dict) and isinstance(data.get("individuals"), list):
            entries = data["individuals"]
            if not 1 <= rank <= len(entries):
                raise GenomeError(f"{path}: --rank {rank} is out of range; the hall of fame holds "
                                  f"{len(entries)} individuals")
            entry = entries[rank - 1]
            if not isinstance(entry, dict):
                raise GenomeError(f"{path}: individuals[{rank - 1}]: expected an object with a \"genome\"")
            return genome_from_dict(entry.get("genome"), tmpl.spec, f"{path}[rank {rank}]")
    return load_genome(path, tmpl.spec)


def _world(prep: Prepared, gui: bool = False):
    from ..backends.corecache import ensure_compiled
    from ..sim.physics import build_world

    if gui and not os.environ.get("DISPLAY"):
        raise ConfigError("--gui needs a display, and DISPLAY is not set (run without --gui, or under "
                          "X11 / xvfb-run)")
    ensure_compiled()  # the core of these sources, not one cached from an earlier edit (corecache: Afresh)
    return build_world(prep.world, prep.cfg, gui)


@dataclass
class EvalReport:
    seeds: list[int]
    results: list[EvalResult]
    targets: list[str] = field(default_factory=list)

    @property
    def fitnesses(self) -> list[float]:
        return [r.fitness for r in self.results if not math.isnan(r.fitness)]

    @property
    def status(self) -> Status:
        """The worst of its results' statuses: what the command's exit code says (records.EXIT_CODES)."""
        return worst(r.status for r in self.results)

    def mean_std(self) -> tuple[float, float]:
        f = self.fitnesses
        if not f:
            return math.nan, math.nan
        return statistics.fmean(f), statistics.pstdev(f) if len(f) > 1 else 0.0


class Watchdog:
    """For a plug-in run in this process (--gui, --time-factor, --in-process): the runner checks
    time_timeout between control cycles, but a plug-in stuck inside one call never comes back to it.
    This thread ends the command then: one line on stderr and the exit code of a TIMEOUT, once an
    evaluation (its reset included) has run GRACE_S past time_timeout. Nothing has been written by then."""

    def __init__(self, timeout_s: float, why: str):
        self.timeout_s, self.why = timeout_s, why
        self.started: dict[int, float] = {}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._watch, name="dse-watchdog", daemon=True)

    def on_status(self, slot: int, status: str) -> None:
        if status == REST:
            self.started[slot] = time.monotonic()
        elif status in RESULTS:
            self.started.pop(slot, None)

    def _watch(self) -> None:
        from ..backends.coordinator import GRACE_S

        while not self.stop.wait(0.1):
            if any(time.monotonic() - t > self.timeout_s + GRACE_S for t in list(self.started.values())):
                sys.stdout.flush()
                sys.stderr.write(f"evaluation: {TIMEOUT}: it ran past time_timeout = {self.timeout_s:g} s in this "
                                 f"process ({self.why}), where it cannot be stopped alone: dse stops here, nothing "
                                 "written\n")
                sys.stderr.flush()
                os._exit(EXIT_CODES[TIMEOUT])

    def __enter__(self) -> "Watchdog":
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()


def run_requests(prep: Prepared, requests: list[EvalRequest], *, apart: bool, gui: bool = False,
                 time_factor: float = 0.0, history_every_s: float = 0.0,
                 on_sample: Callable[[float, dict[str, float]], None] | None = None,
                 why_here: str = "--in-process") -> list[EvalResult]:
    """The one way a command evaluates outside evolution. With `apart` (and no GUI or pacing, which
    need this process) on a world process of its own (coordinator.evaluate_apart: a plug-in that
    hangs is a TIMEOUT, one that ends its process a CRASH); else on a world here, a plug-in watched
    by a Watchdog. Either way a request's trace rows and topics (EvalRequest.trace, .record) come back
    in its result, and the results are in request order."""
    if apart and not (gui or time_factor):
        from ..backends.coordinator import evaluate_apart

        results = evaluate_apart(prep.cfg, requests)
        for t, comps in results[0].history if on_sample else ():
            on_sample(t, comps)  # type: ignore[misc]
        return results
    from ..episodes.episode import run_on_world  # (here: the compiled core, Numba, only where a world runs here)

    world = _world(prep, gui)
    why = "--gui" if gui else "--time-factor" if time_factor else why_here
    watch = Watchdog(prep.cfg.time_timeout, why) if uses_plugin(prep) else None
    try:
        with watch or contextlib.nullcontext():
            return run_on_world(world, prep.setup, requests, time_factor=1.0 if gui else time_factor,
                                history_every_s=history_every_s, on_sample=on_sample,
                                on_status=watch.on_status if watch else None)
    finally:
        world.close()


def evaluate_genome(prep: Prepared, genome: Genome, seed: int, repeats: int = 1, *,
                    trace_path: Path | None = None, gui: bool = False, time_factor: float = 0.0,
                    history_every_s: float = 0.0,
                    on_sample: Callable[[float, dict[str, float]], None] | None = None,
                    apart: bool = False, record: bool = False) -> EvalReport:
    """Run a genome `repeats` times (seeds derived from `seed`) and collect the results (run_requests:
    with `apart` in a world process of its own). The trace CSV is written, atomically, only when every
    repeat ended DONE (else nothing is written, an older file stays as it was); with `record` the first
    repeat's simulated topics come back in its result (`recorded`, for a rosbag2: dse_cli/ros2/bag.py)."""
    seeds = [derive_seed(seed, 0, i) for i in range(repeats)]
    bots = prep.cfg.num_bots if prep.cfg.eval_mode == "swarm" else 1
    requests = [EvalRequest(0, genome_to_dict(genome), s, i, bots, history_every_s, trace=trace_path is not None,
                            record=record and i == 0) for i, s in enumerate(seeds)]
    results = run_requests(prep, requests, apart=apart, gui=gui, time_factor=time_factor,
                           history_every_s=history_every_s, on_sample=on_sample)
    report = EvalReport(seeds, results)
    if trace_path is not None and report.status == DONE:
        rows = [[i, *row] for i, r in enumerate(results) for row in r.trace]
        atomic_write_text(trace_path, csv_text(["repeat", *TRACE_HEADER], rows))
    return report


def fixed_behaviour_genome(prep: Prepared, behaviour: str) -> Genome:
    """A one-state genome that runs `behaviour` for the whole evaluation (for test-fit)."""
    b: Behaviour = prep.template.behaviours.get(behaviour)
    data = {"format": "dse-fsm", "version": 1, "behaviour_set": prep.template.spec.behaviour_set,
            "start": "s0", "states": {"s0": {"behaviour": b.name}}, "transitions": []}
    return genome_from_dict(data, prep.template.spec, f"--behaviour {behaviour}")


def evaluate_on_targets(prep: Prepared, genome: Genome, seed: int, targets: list[dict[str, Any]],
                        apart: bool = False, notify: Callable[[str], None] = print,
                        record: Callable[[str, Any, int], None] | None = None) -> EvalReport:
    """One evaluation per target: a world in this process (or apart), a ros2 robot in real time."""

    report = EvalReport([], [], [])
    for i, t in enumerate(targets):
        s = derive_seed(seed, 0, i)
        report.seeds.append(s)
        report.targets.append(t["name"])
        if "ros2" in t:
            from ..ros2.target import evaluate as on_robot

            req = EvalRequest(0, genome_to_dict(genome), s, i)
            report.results += on_robot(prep, t["ros2"], [req], notify, record)
            continue
        p = prepare(dataclasses.replace(prep.cfg, world=t.get("world", prep.cfg.world), num_bots=1))
        report.results.append(evaluate_genome(p, genome, s, apart=apart).results[0])
    return report

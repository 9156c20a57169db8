"""Evaluating genomes and fitness functions outside evolution: what eval-genome and test-fit run
(the parts they run on are assembled by dse_cli.assembly)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from .assembly import Prepared, prepare
from .behaviours import Behaviour
from .episode import TRACE_HEADER, run_on_world
from .errors import ConfigError, GenomeError
from .genome import Genome, genome_from_dict, genome_to_dict, load_genome
from .records import EvalRequest, EvalResult
from .seeds import derive_seed
from .storage import atomic_write_text, csv_text
from .template import Template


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
    from .sim.world import build_world

    if gui and not os.environ.get("DISPLAY"):
        raise ConfigError("--gui needs a display, and DISPLAY is not set (run without --gui, or under "
                          "X11 / xvfb-run)")
    return build_world(prep.world, prep.cfg, gui)


@dataclass
class EvalReport:
    seeds: list[int]
    results: list[EvalResult]
    targets: list[str] = field(default_factory=list)

    @property
    def fitnesses(self) -> list[float]:
        return [r.fitness for r in self.results if not math.isnan(r.fitness)]

    def mean_std(self) -> tuple[float, float]:
        f = self.fitnesses
        if not f:
            return math.nan, math.nan
        return statistics.fmean(f), statistics.pstdev(f) if len(f) > 1 else 0.0


def evaluate_genome(prep: Prepared, genome: Genome, seed: int, repeats: int = 1, *,
                    trace_path: Path | None = None, gui: bool = False, time_factor: float = 0.0,
                    history_every_s: float = 0.0,
                    on_sample: Callable[[float, dict[str, float]], None] | None = None,
                    apart: bool = False, record: Callable[[str, Any, int], None] | None = None) -> EvalReport:
    """Run a genome `repeats` times (seeds derived from `seed`) and collect the results. With `apart`
    (and no trace, GUI, pacing or `record`, which need this process) they run in a world process of
    their own, so that a plug-in that hangs or ends its process is a FAIL, not the end of this one.
    `record(topic, msg, t_ns)` gets the first repeat's topics in sim time (dse_cli/ros2/bag.py)."""
    seeds = [derive_seed(seed, 0, i) for i in range(repeats)]
    bots = prep.cfg.num_bots if prep.cfg.eval_mode == "swarm" else 1
    requests = [EvalRequest(0, genome_to_dict(genome), s, i, bots, history_every_s) for i, s in enumerate(seeds)]
    if apart and not (trace_path or gui or time_factor or record):
        from .coordinator import evaluate_apart

        results = evaluate_apart(prep.cfg, requests)
        for t, comps in results[0].history if on_sample else ():
            on_sample(t, comps)  # type: ignore[misc]
        return EvalReport(seeds, results)
    traces: dict[int, list[list[Any]]] | None = {} if trace_path else None
    world = _world(prep, gui)
    try:
        results = run_on_world(world, prep.setup, requests, time_factor=1.0 if gui else time_factor,
                               traces=traces, history_every_s=history_every_s, on_sample=on_sample,
                               record=record)
    finally:
        world.close()
    if trace_path and traces is not None:
        rows = [[i, *row] for i in sorted(traces) for row in traces[i]]
        atomic_write_text(trace_path, csv_text(["repeat", *TRACE_HEADER], rows))
    return EvalReport(seeds, results)


def fixed_behaviour_genome(prep: Prepared, behaviour: str) -> Genome:
    """A one-state genome that runs `behaviour` for the whole evaluation (for test-fit)."""
    b: Behaviour = prep.template.behaviours.get(behaviour)
    data = {"format": "dse-fsm", "version": 1, "behaviour_set": prep.template.spec.behaviour_set,
            "start": "s0", "states": {"s0": {"behaviour": b.name}}, "transitions": []}
    return genome_from_dict(data, prep.template.spec, f"--behaviour {behaviour}")


def load_targets(path: Path) -> list[dict[str, Any]]:
    """eval_targets.json: a list (or {"targets": [...]}) of {"name", "type": "sim" | "ros2" | "real", …}; a
    ros2 entry (or "real", a ros2 one with defaults) is checked whole here and carried as its "ros2" key."""
    from .ros2 import targets as ros2_targets
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid JSON: nested too deeply") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not valid JSON: {exc}") from None
    targets = data.get("targets") if isinstance(data, dict) else data
    if not isinstance(targets, list) or not targets:
        raise ConfigError(f"{path}: expected a non-empty list of targets (or {{\"targets\": [...]}})")
    for i, t in enumerate(targets):
        kinds = ("sim", "ros2", "real")
        if not isinstance(t, dict) or t.get("type") not in kinds or not isinstance(t.get("name"), str):
            raise ConfigError(f"{path}: targets[{i}]: expected {{\"name\": str, \"type\": \"sim\", \"ros2\" or "
                              f"\"real\"}}{_type_hint(t)}")
        if "world" in t and not isinstance(t["world"], str):
            raise ConfigError(f"{path}: targets[{i}].world: expected a world name")
    out = [dict(t, ros2=ros2_targets.parse(t, f"{path}: targets[{i}]")) if ros2_targets.is_ros2(t) else t
           for i, t in enumerate(targets)]
    if any("ros2" in t for t in out):
        from .ros2 import require

        require()
    return out


def _type_hint(t: Any) -> str:
    kind = t.get("type") if isinstance(t, dict) else None
    return f" (unknown type {kind!r})" if isinstance(kind, str) else ""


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
            from .ros2.target import evaluate as on_robot

            req = EvalRequest(0, genome_to_dict(genome), s, i)
            report.results += on_robot(prep, t["ros2"], [req], notify, record)
            continue
        p = prepare(dataclasses.replace(prep.cfg, world=t.get("world", prep.cfg.world), num_bots=1))
        report.results.append(evaluate_genome(p, genome, s, apart=apart).results[0])
    return report

"""Evaluating genomes and fitness functions outside evolution: what eval-genome and test-fit run."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from . import swarm
from .behaviours import Behaviour
from .config import Config
from .controller import Controller
from .episode import TRACE_HEADER, Setup, run_on_world
from .errors import ConfigError, DseError, GenomeError, PluginError, closest
from .fitness import BUILTINS, FitnessFunction
from .genome import Genome, genome_from_dict, genome_to_dict, load_genome
from .plugins import find_class, load_module
from .records import EvalRequest, EvalResult
from .sim.worldspec import ImportOptions, WorldSpec, load_world
from .storage import atomic_write_text, csv_text
from .template import Template, load_template


def uses_plugin(prep: Prepared) -> bool:
    """Whether the fitness is a user's plug-in (code that may hang or end its process)."""
    return not prep.fitness_source.startswith("built-in")


def fresh_seed() -> int:
    return int.from_bytes(os.urandom(4), "little")


def derive_seed(run_seed: int, uid: int, index: int) -> int:
    """The seed of evaluation `index` of individual `uid` in a run with `run_seed`."""
    import numpy as np

    return int(np.random.SeedSequence([run_seed, uid, index]).generate_state(1, np.uint64)[0] >> 1)


def fitness_factory(cfg: Config, tmpl: Template) -> tuple[Callable[[], FitnessFunction], str]:
    """A zero-argument maker of the configured fitness function, and where it comes from."""
    name = cfg.fitness or tmpl.fitness
    path = Path(cfg.file_fitness) if cfg.file_fitness else None
    if path is None and name in BUILTINS:
        return BUILTINS[name], f"built-in '{name}'"
    if path is None:
        path = Path("fitness.py")
        if not path.is_file():
            raise ConfigError(f"fitness: '{name}' is not a built-in fitness{closest(name, list(BUILTINS))} "
                              f"(built-in: {', '.join(BUILTINS)}) and there is no ./fitness.py plug-in; "
                              "give --fitness-file PATH")
    module = load_module(path, "fitness")
    cls = find_class(module, path, FitnessFunction, name if cfg.fitness else None, "fitness")
    if not issubclass(cls, FitnessFunction):
        raise PluginError(f"{path}: class {cls.__name__} does not derive from dse_cli.fitness.FitnessFunction")
    try:
        cls()
    except DseError:
        raise
    except Exception as exc:
        raise PluginError(f"{path}: {cls.__name__}() raised {type(exc).__name__}: {exc}") from None
    return cls, f"{cls.__name__} from {path}"


@dataclass
class Prepared:
    cfg: Config
    template: Template
    world: WorldSpec
    setup: Setup
    fitness_source: str


def prepare(cfg: Config) -> Prepared:
    """Load and check everything an evaluation needs, before any world is built. The returned cfg is
    resolved: its fitness is the world file's `fitness` when neither fitness nor file_fitness is set."""
    tmpl = load_template(cfg.file_template or None)
    world = load_world(cfg.world, cfg.worlds_dir or None, ImportOptions.of(cfg))
    from .sim.worldspec import check_physics, check_rates

    check_physics(world, cfg.physics)
    check_rates(world, cfg.time_cycle)
    if cfg.spawn:
        poses = swarm.parse_spawn(cfg.spawn)
        for i, (x, y, _) in enumerate(poses):
            if not world.contains(x, y):
                raise ConfigError(f"spawn: pose {i + 1} ({x}, {y}) lies outside the {world.size_m[0]} x "
                                  f"{world.size_m[1]} m arena of world '{world.name}'")
        from .sim.worldspec import check_spawn

        try:
            check_spawn(poses, world.static, world.moving, lambda i: f"spawn: pose {i + 1}")
        except DseError as exc:
            raise ConfigError(f"{exc} (world '{world.name}')") from None
        world = dataclasses.replace(world, spawn=poses)
    if cfg.layout == "shared":
        where = "spawn" if cfg.spawn else f"world '{world.name}'"
        if cfg.num_bots > len(world.spawn):
            raise ConfigError(f"num_bots: {where} has {len(world.spawn)} spawn poses; the shared layout with "
                              f"num_bots {cfg.num_bots} needs one per bot (give them with --spawn)")
        swarm.check_overlap(world.spawn, cfg.num_bots, where)
    from . import spawn

    spawn.check(world, cfg)
    if world.fitness and not cfg.fitness and not cfg.file_fitness:  # the world's own fitness, unless one is given
        cfg = cfg.replace(fitness=world.fitness)
        origin = f"world {world.name}'s default"
    elif cfg.fitness or cfg.file_fitness:
        origin = "flag or config"
    else:
        origin = "genome template's"
    make_fitness, source = fitness_factory(cfg, tmpl)
    source = f"{source} ({origin})"

    def make_controller(genome: dict[str, Any]) -> Controller:
        return Controller(genome_from_dict(genome, tmpl.spec, "genome"), tmpl.behaviours)

    return Prepared(cfg, tmpl, world, Setup(cfg, tmpl.behaviours, make_controller, make_fitness), source)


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
                    apart: bool = False) -> EvalReport:
    """Run a genome `repeats` times (seeds derived from `seed`) and collect the results. With `apart`
    (and no trace, GUI or pacing, which need this process) they run in a world process of their own,
    so that a plug-in that hangs or ends its process is a FAIL, not the end of this one."""
    seeds = [derive_seed(seed, 0, i) for i in range(repeats)]
    bots = prep.cfg.num_bots if prep.cfg.eval_mode == "swarm" else 1
    requests = [EvalRequest(0, genome_to_dict(genome), s, i, bots, history_every_s) for i, s in enumerate(seeds)]
    if apart and not (trace_path or gui or time_factor):
        from .coordinator import evaluate_apart

        results = evaluate_apart(prep.cfg, requests)
        for t, comps in results[0].history if on_sample else ():
            on_sample(t, comps)  # type: ignore[misc]
        return EvalReport(seeds, results)
    traces: dict[int, list[list[Any]]] | None = {} if trace_path else None
    world = _world(prep, gui)
    try:
        results = run_on_world(world, prep.setup, requests, time_factor=1.0 if gui else time_factor,
                               traces=traces, history_every_s=history_every_s, on_sample=on_sample)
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
    import dataclasses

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

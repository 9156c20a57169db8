"""Configuration: one frozen dataclass, loaded with precedence CLI flag > config file > built-in default.

Every key is declared once below, with its default, unit and help text; the CLI help, the shipped
``templates/config.toml`` and the validation are all derived from that one declaration.

User plug-ins read the run's configuration as the original did::

    from dse_cli.config import config
    config.time_eval   # -> 60.0

There is no process-wide configuration behind that name: dse binds ``config`` in each plug-in module it
loads (dse_cli.plugins.load_module) to the Config it loads it for, and the import hands the module that
binding back (module ``__getattr__`` below). Library code is given its Config explicitly.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from .errors import ConfigError, DseError, closest, shorten
from .limits import MOVE_SAMPLES_MAX


def key(default: Any, help: str, unit: str = "", lo: float | None = None, hi: float | None = None,
        choices: tuple[str, ...] = (), section: str = "general", type: type | None = None) -> Any:
    """One configuration key. A default of None (with `type`) means "as the genome template says"."""
    meta = {"help": help, "unit": unit, "lo": lo, "hi": hi, "choices": choices, "section": section,
            "type": type or builtins_type(default)}
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata=meta)
    return field(default=default, metadata=meta)


def builtins_type(default: Any) -> type:
    return type(default)


@dataclass(frozen=True)
class Config:
    # --- where and what
    world: str = key("arena_empty", "world to evaluate in: a name from worlds/ or --worlds-dir, a world "
                     ".toml, a Gazebo .world/.sdf or a ROS map .yaml")
    worlds_dir: str = key("", "an extra folder of world files, searched before the shipped worlds")
    models_path: str = key("", "folders searched for an SDF world's model://NAME, separated by "
                           f"'{os.pathsep}' (--models-path may be repeated), before GAZEBO_MODEL_PATH, "
                           "GZ_SIM_RESOURCE_PATH and the world file's folder")
    map_wall_height_m: float = key(0.5, "height of the walls a ROS map's occupied cells become", "m",
                                   lo=0.01, hi=100.0)
    map_unknown: str = key("wall", "what a ROS map's unknown cells are: wall, or free space",
                           choices=("wall", "free"))
    strict: bool = key(False, "an SDF element dse cannot use is an error, instead of a warning that "
                       "it was skipped")
    layout: str = key("isolated", "isolated: each bot in its own copy of the arena; shared: all in one",
                      choices=("isolated", "shared"))
    num_worlds: int = key(1, "number of world processes", lo=1, hi=256)
    num_bots: int = key(1, "number of robots per world", lo=1, hi=64)
    seed: int = key(-1, "run seed; -1 draws a fresh one (printed and recorded)", lo=-1, hi=2**63 - 1)
    eval_mode: str = key("individual", "individual: each bot runs its own evaluation; swarm: one genome drives "
                         "all num_bots bots of one shared arena at once", choices=("individual", "swarm"))
    swarm_aggregate: str = key("mean", "how a swarm evaluation's fitness comes from its bots'",
                               choices=("mean", "min", "sum"))
    spawn: str = key("", "spawn poses 'x,y,yaw; x,y,yaw; …' (m, m, rad) instead of the world file's")
    spawn_file: str = key("", "a YAML file of spawn poses instead of the world file's: a list of [x, y, yaw] "
                          "(m, m, rad), or of {x, y, yaw} mappings as launch files pass them; not with spawn")
    spawn_mode: str = key("fixed", "start pose of an evaluation: fixed (the world's first spawn pose, as the "
                          "original), spawns (one of the world's spawn poses) or random (a random free pose in "
                          "spawn_region); drawn from the evaluation's seed; isolated layout only",
                          choices=("fixed", "spawns", "random"))
    spawn_region: str = key("", "region of spawn_mode random: 'x_min,x_max,y_min,y_max' (m); empty: the whole "
                            "arena")
    noise: bool = key(True, "sensor and actuation noise as set by the world file; false turns it off")
    lidar: str = key("analytic", "lidar ray caster: analytic (fast, exact for boxes/cylinders) or "
                     "pybullet (rayTestBatch, the reference)", choices=("analytic", "pybullet"))
    physics: str = key("kinematic", "robot physics: kinematic (fast: exact arcs of motor-limited wheel speeds) "
                       "or dynamic (a PyBullet multibody with velocity-driven wheel joints)",
                       choices=("kinematic", "dynamic"))
    backend: str = key("local", "where the worlds run: local processes, or ray (actors on a Ray cluster; "
                       "pip install 'dse[ray]')", choices=("local", "ray"))
    ray_address: str = key("", "the Ray cluster to join: auto, or HOST:PORT; empty: start an embedded "
                           "local cluster (with backend ray)")
    # --- evaluation
    time_eval: float = key(60.0, "simulated time of one evaluation", "s", lo=0.01, hi=86400.0, section="eval")
    time_cycle: float = key(0.01, "control cycle of the FSM and behaviours", "s", lo=0.001, hi=1.0,
                            section="eval")
    time_timeout: float = key(120.0, "wall-clock deadline of one evaluation, less its world's waits for a CPU",
                              "s", lo=0.1, hi=86400.0, section="eval")
    file_template: str = key("", "genome template (behaviour set, guard variables, limits); "
                             "empty: the shipped templates/fsm_template.json", section="eval")
    file_targets: str = key("", "eval_targets.json listing evaluation targets; empty: none",
                            section="eval")
    # --- fitness
    fitness: str = key("", "fitness function: driver, gate, or a class of the fitness plug-in; empty: "
                       "the genome template's (driver in the shipped one)", section="fitness")
    file_fitness: str = key("", "fitness plug-in file; empty: ./fitness.py when present (named here when a "
                            "run starts) unless fitness names a built-in", section="fitness")
    val_penalty: float = key(0.1, "base penalty, passed to plug-ins (unused by driver and gate, "
                             "as in the original)", lo=0.0, hi=1e6, section="fitness")
    dist_collision: float = key(0.2, "a valid lidar return at or below this counts as a collision",
                                "m", lo=0.0, hi=3.5, section="fitness")
    val_gate_bonus: float = key(10.0, "fitness a gate passing adds when it comes right at the start or right "
                                "after the last passing (less as time_gate_bonus runs out)",
                                "fitness units", lo=0.0, hi=1e6, section="fitness")
    time_gate_bonus: float = key(60.0, "time after which the gate bonus has decreased to zero", "s",
                                 lo=0.01, hi=86400.0, section="fitness")
    time_distance_sample: float = key(0.5, "the built-in fitnesses' distance is the path between odometry "
                                      "positions this far apart in time (a whole multiple of time_cycle), so "
                                      "vibrating on the spot earns nothing; 0: every control cycle, as the "
                                      "original (then also dist_min_move = 0, or a time_move_max of at most "
                                      "32 cycles)", "s", lo=0.0, hi=3600.0, section="fitness")
    dist_min_move: float = key(0.3, "the built-in fitnesses' distance counts the odometry path of moves only: "
                               "a stretch counts once the robot gets this far from where it was at most "
                               "time_move_max before, so vibrating, wandering to and fro or creeping earn "
                               "nothing; 0: every sample counts", "m", lo=0.0, hi=100.0, section="fitness")
    time_move_max: float = key(2.0, "the longest a move of dist_min_move may take (a whole multiple of the "
                               "distance samples, at most 32 of them): 0.3 m in 2 s is a net 0.15 m/s",
                               "s", lo=0.0, hi=3600.0, section="fitness")
    # --- evolution (the original's dist_ea and fsm_evolver: same names and defaults)
    num_generations: int = key(100, "number of generations", lo=0, hi=10**6, section="evolution")
    num_population: int = key(30, "number of individuals in the population", lo=2, hi=10**5,
                              section="evolution")
    num_tournament: int = key(2, "number of selection tournament participants", lo=1, hi=1000,
                              section="evolution")
    ratio_offspring: float = key(0.5, "ratio of offspring to population (0.5 = half the population size)",
                                 lo=0.0, hi=100.0, section="evolution")
    num_re_eval: int = key(3, "number of re-evaluations of existing individuals per generation", lo=0,
                           hi=10**5, section="evolution")
    prob_crossover: float = key(0.25, "probability of crossover for a pair of parents", lo=0.0, hi=1.0,
                                section="evolution")
    prob_mutation: float = key(0.25, "probability of mutation for an offspring", lo=0.0, hi=1.0,
                               section="evolution")
    ratio_mutation_atomic: float = key(0.5, "ratio of atomic to altering mutations (0.5 = 50/50)", lo=0.0,
                                       hi=1.0, section="evolution")
    mode_genome_repair: str = key("random", "how over-limit genomes are repaired: random or levels "
                                  "(remove transitions of the states furthest from the start first)",
                                  choices=("random", "levels"), section="evolution")
    mode_clone: str = key("mutate", "a child that is the same machine as a member (or an earlier child) is: mutate "
                          "(mutated again until it is a new machine, up to num_clone_mutations times, then a "
                          "sample) or sample (at once one more sample of that member)",
                          choices=("mutate", "sample"), section="evolution")
    num_clone_mutations: int = key(20, "mutations mode_clone = mutate tries on a clone before it counts as a sample",
                                   lo=1, hi=10**4, section="evolution")
    enable_start_mutation: bool = key(True, "altering mutations may add a new start state (a manoeuvre, then the old "
                                      "machine: add_start_state); false: the original's four", section="evolution")
    mode_survival: str = key("niches", "survivor selection: fitness (the original's: the best num_population of "
                             "population and offspring), novelty (NSGA-II over fitness and the novelty of where "
                             "the robot ends, so a population keeps exploring the world) or niches (local "
                             "competition: the best of each dist_niche-wide square cell of where the robot ends "
                             "first, then the second best of each, …, so a robot that got somewhere new survives "
                             "while its fitness is still low)",
                             choices=("fitness", "novelty", "niches"), section="evolution")
    dist_niche: float = key(1.0, "side of a cell of mode_survival = niches: robots whose mean end positions lie in "
                            "one cell compete for survival with each other first", "m", lo=0.01, hi=1e4,
                            section="evolution")
    num_novelty_neighbours: int = key(10, "novelty of an individual: the mean distance of its end position to "
                                      "this many nearest others (population, offspring, archive)", lo=1,
                                      hi=10**4, section="evolution")
    num_transitions_creation: int | None = key(None, "transitions of a new genome; unset: the genome "
                                               "template's (4)", lo=0, hi=1000, section="evolution", type=int)
    max_transitions: int | None = key(None, "maximum transitions of a genome; unset: the template's (10)",
                                      lo=1, hi=1000, section="evolution", type=int)
    max_transitions_same: int | None = key(None, "maximum transitions between the same two states; unset: "
                                           "the template's (10)", lo=1, hi=1000, section="evolution", type=int)
    enable_long_bool: bool | None = key(None, "guards with and/or/not; unset: the template's (false)",
                                        section="evolution", type=bool)
    size_hall_of_fame: int = key(10, "individuals kept in hall_of_fame.json", lo=1, hi=10**5,
                                 section="evolution")
    min_evals_hall_of_fame: int | None = key(None, "valid samples an individual needs to be ranked above those "
                                             "with fewer in the hall of fame and as a generation's best; unset: "
                                             "num_re_eval (what one generation's re-evaluation gives), at least 1",
                                             lo=1, hi=10**6, section="evolution", type=int)
    num_post_eval: int = key(10, "evaluations of each hall-of-fame individual on fresh seeds at the end of "
                             "evolve (post_eval.csv); 0: none", lo=0, hi=10**5, section="evolution")
    post_eval_physics: str = key("", "also post-evaluate in this physics (the reality gap); empty: only the run's",
                                 choices=("", "kinematic", "dynamic"), section="evolution")
    max_attempts: int = key(3, "attempts of an evaluation whose world hung or died before it counts as "
                            "TIMEOUT (it hung every time) or CRASH (its world died)", lo=1, hi=100,
                            section="evolution")
    max_failed_generations: int = key(1, "stop the run (exit code 1, resumable) after this many consecutive "
                                      "generations in which every evaluation failed; 0: never stop", lo=0,
                                      hi=10**6, section="evolution")
    file_evolver: str = key("", "evolver plug-in (a class Evolver with start_genome() and reproduce()); "
                            "empty: ./evolver.py when present (named here when a run starts), else the built-in "
                            "operators",
                            section="evolution")
    file_start_genome: str = key("", "the genome config.start_genome returns to an evolver plug-in; "
                                 "empty: templates/example_genome.json", section="evolution")
    objectives: str = key("", "multi-objective run: comma-separated objectives of the fitness (e.g. "
                          "distance,collision_time), survivor selection by NSGA-II; empty: the single fitness",
                          section="evolution")
    hv_reference: str = key("", "reference point of the hypervolume: comma-separated numbers, one per objective, "
                            "in their units; empty: one unit worse than any feasible value (-1 for max objectives, "
                            "time_eval + 1 for collision_time)",
                            section="evolution")
    fitness_params: dict = key({}, "parameters for plug-ins' declare_parameter(name, default)",
                               section="fitness_params")

    @property
    def start_genome(self) -> dict:
        """The genome dict of file_start_genome (what the original's config.start_genome was)."""
        from .resources import template

        path = Path(self.file_start_genome) if self.file_start_genome else template("example_genome.json")
        from .reading import read_json

        try:
            data: dict = read_json(path, "genome JSON file")
        except DseError as exc:
            raise ConfigError(f"file_start_genome: {exc}") from None
        return data

    def replace(self, **changes: Any) -> "Config":
        return validate(dataclasses.replace(self, **changes), "config")


FIELDS = {f.name: f for f in dataclasses.fields(Config)}
DEFAULTS = Config()


def _check_type(name: str, value: Any, source: str) -> Any:
    want = FIELDS[name].metadata["type"]
    if want is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, want) or (want is int and isinstance(value, bool)):
        raise ConfigError(f"{source}: {name}: expected {want.__name__}, got {type(value).__name__} "
                          f"{shorten(repr(value), 80)}")
    return value


def validate(cfg: Config, source: str) -> Config:
    """Range and choice checks naming the key; returns cfg unchanged."""
    for name, f in FIELDS.items():
        value, m = getattr(cfg, name), f.metadata
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{source}: {name}: must be a finite number, got {shorten(str(value), 80)}")
        if value is not None and m["lo"] is not None and not (m["lo"] <= value <= m["hi"]):
            raise ConfigError(f"{source}: {name}: {shorten(str(value), 80)} is out of range; allowed {m['lo']:g} "
                              f"to {m['hi']:g}{' ' + m['unit'] if m['unit'] else ''}")
        if m["choices"] and value not in m["choices"]:
            raise ConfigError(f"{source}: {name}: '{shorten(str(value), 80)}' is not one of "
                              f"{', '.join(m['choices'])}{closest(value, m['choices'])}")
    _check_objectives(cfg, source)
    move_samples(cfg.dist_min_move, cfg.time_move_max, cfg.time_distance_sample, cfg.time_cycle, source)
    spawn_region(cfg, source)
    for pname, pvalue in cfg.fitness_params.items():
        if not isinstance(pvalue, (bool, int, float, str)):
            raise ConfigError(f"{source}: fitness_params.{pname}: expected a number, bool or string")
    return cfg


def distance_every(time_distance_sample: float, time_cycle: float, source: str = "config") -> int:
    """Control cycles between the odometry samples of the built-in distance (1 when 0: every cycle)."""
    if time_distance_sample == 0:
        return 1
    every = time_distance_sample / time_cycle
    if abs(every - round(every)) > 1e-6 or round(every) < 1:
        raise ConfigError(f"{source}: time_distance_sample: {time_distance_sample:g} s is not a whole multiple of "
                          f"time_cycle {time_cycle:g} s; choose a multiple, or 0 for every cycle")
    return round(every)


def move_samples(dist_min_move: float, time_move_max: float, time_distance_sample: float, time_cycle: float,
                 source: str = "config") -> int:
    """Distance samples a move of dist_min_move may span (time_move_max); 1 when dist_min_move is 0."""
    period = distance_every(time_distance_sample, time_cycle, source) * time_cycle
    if dist_min_move == 0:
        return 1
    n = time_move_max / period
    if abs(n - round(n)) > 1e-6 or not 1 <= round(n) <= MOVE_SAMPLES_MAX:
        raise ConfigError(f"{source}: time_move_max: {time_move_max:g} s is not 1 to {MOVE_SAMPLES_MAX} distance "
                          f"samples of {period:g} s (time_distance_sample); choose time_move_max a whole multiple "
                          "of it in that range, a time_distance_sample that divides it, or dist_min_move = 0 to "
                          "count every sample")
    return round(n)


MAX_OBJECTIVES = 5


def objective_names(cfg: Config) -> list[str]:
    """The names of cfg.objectives (empty: a single-objective run)."""
    return [n.strip() for n in cfg.objectives.split(",")] if cfg.objectives.strip() else []


def _check_objectives(cfg: Config, source: str) -> None:
    """The syntax of objectives and hv_reference; the names are checked against the fitness at plan time."""
    names = objective_names(cfg)
    if any(not n for n in names) or len(set(names)) != len(names) or len(names) > MAX_OBJECTIVES:
        raise ConfigError(f"{source}: objectives: '{cfg.objectives}' should be 1 to {MAX_OBJECTIVES} different "
                          "names separated by commas, e.g. distance,collision_time")
    if not cfg.hv_reference.strip():
        return
    if not names:
        raise ConfigError(f"{source}: hv_reference: is only used with objectives; set objectives or leave it empty")
    try:
        ref = [float(x) for x in cfg.hv_reference.split(",")]
    except ValueError:
        ref = []
    if len(ref) != len(names) or not all(math.isfinite(x) for x in ref):
        raise ConfigError(f"{source}: hv_reference: '{cfg.hv_reference}' should be {len(names)} finite "
                          f"number(s) separated by commas, one per objective ({', '.join(names)})")


def spawn_region(cfg: Config, source: str = "config") -> tuple[float, float, float, float] | None:
    """cfg.spawn_region as (x_min, x_max, y_min, y_max) in m, or None when empty."""
    if not cfg.spawn_region.strip():
        return None
    try:
        box = [float(x) for x in cfg.spawn_region.split(",")]
    except ValueError:
        box = []
    if len(box) != 4 or not all(math.isfinite(x) for x in box) or box[0] >= box[1] or box[2] >= box[3]:
        raise ConfigError(f"{source}: spawn_region: '{cfg.spawn_region}' should be 'x_min,x_max,y_min,y_max' in m "
                          "with x_min < x_max and y_min < y_max, e.g. -1.8,-0.3,-1.3,1.3")
    return box[0], box[1], box[2], box[3]


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a dict, with one-line errors for a missing, malformed or irregular file (reading.py)."""
    from .reading import read_toml as read

    return read(path, "TOML file", error=ConfigError)


def from_mapping(data: Mapping[str, Any], source: str, base: Config = DEFAULTS) -> Config:
    """Apply a flat mapping of keys (from TOML or CLI flags) over `base`, checking every key."""
    changes: dict[str, Any] = {}
    for name, value in data.items():
        if name not in FIELDS:
            raise ConfigError(f"{source}: unknown key '{shorten(name, 80)}'{closest(name, list(FIELDS))}; "
                              "templates/config.toml lists every key")
        if name == "fitness_params":
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: fitness_params: expected a table of name = value")
            value = {**base.fitness_params, **value}
        else:
            value = _check_type(name, value, source)
        changes[name] = value
    cfg = validate(dataclasses.replace(base, **changes), source)
    if cfg.eval_mode == "swarm" and cfg.layout != "shared":  # a swarm shares one arena
        cfg = dataclasses.replace(cfg, layout="shared")
    return cfg


def load(path: Path | None = None, overrides: Mapping[str, Any] | None = None,
         cwd: Path | None = None) -> Config:
    """Built-in defaults < config file (`path`, else ./config.toml when present) < `overrides` (flags).

    Flags whose value is None were not given and do not override anything.
    """
    return load_with_keys(path, overrides, cwd)[0]


def load_with_keys(path: Path | None = None, overrides: Mapping[str, Any] | None = None,
                   cwd: Path | None = None) -> tuple[Config, frozenset[str]]:
    """`load`, and the keys the config file or a flag set: the world's [evolve] table applies to the
    others only (assembly.prepare)."""
    cfg, keys = DEFAULTS, set()
    if path is None and (cwd or Path.cwd()).joinpath("config.toml").is_file():
        path = (cwd or Path.cwd()) / "config.toml"
    if path is not None:
        data = read_toml(path)
        cfg, keys = from_mapping(data, str(path), cfg), set(data)
    given = {k: v for k, v in (overrides or {}).items() if v is not None}
    return from_mapping(given, "command line", cfg), frozenset(keys | set(given))


def config_items(cfg: Config) -> list[tuple[str, Any]]:
    """(key, value) of every set key, fitness_params as fitness_params.NAME."""
    items = [(k, getattr(cfg, k)) for k in FIELDS if k != "fitness_params" and getattr(cfg, k) is not None]
    return items + [(f"fitness_params.{k}", v) for k, v in sorted(cfg.fitness_params.items())]


def to_toml(cfg: Config, comments: bool = True) -> str:
    """The configuration as TOML, every key with its help and unit (templates/config.toml)."""
    lines: list[str] = []
    if comments:
        lines += ["# dse configuration: every key with its built-in default.",
                  "# Precedence: command-line flag > this file (./config.toml or --config) > default.", ""]
    section = None
    for name, f in FIELDS.items():
        if name == "fitness_params":
            continue
        if comments and f.metadata["section"] != section:
            section = f.metadata["section"]
            lines.append(f"# --- {section}")
        if comments:
            unit = f" [{f.metadata['unit']}]" if f.metadata["unit"] else ""
            lines.append(f"# {f.metadata['help']}{unit}")
        value = getattr(cfg, name)
        if value is None:
            lines.append(f"# {name} = (unset)")
        else:
            lines.append(f"{name} = {_toml_value(value)}")
    lines += ["", "# parameters for fitness plug-ins: self.declare_parameter(name, default) returns these",
              "[fitness_params]"] if comments else ["", "[fitness_params]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in sorted(cfg.fitness_params.items())]
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"') + '"'


PLUGIN_NAME = "config"  # the name a plug-in module imports; dse binds it before the module runs


def __getattr__(name: str) -> Any:
    """`from dse_cli.config import config` in a plug-in module dse loads: the Config dse bound to that
    module's `config` (so the import keeps it); anywhere else a clear ImportError, for there is no
    configuration of the process to fall back on."""
    if name != PLUGIN_NAME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import sys

    bound = sys._getframe(1).f_globals.get(PLUGIN_NAME)
    if isinstance(bound, Config):
        return bound
    raise ImportError("dse_cli.config.config is the run's configuration as dse hands it to a plug-in module it "
                      "loads (a fitness.py or evolver.py); elsewhere load one: dse_cli.config.load(path)")

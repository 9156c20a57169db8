"""The assembly of a run's parts: the configuration resolved into everything an evaluation needs
(genome template, world, fitness, controller maker: `Prepared`), checked before any world is built.
Evolution, world processes, eval-genome, test-fit, post-evaluation and the plots all start here."""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import Config
from ..config import from_mapping as config_from_mapping
from ..errors import ConfigError, DseError
from ..genome import genome_from_dict
from ..plugins import discover, fitness_factory
from . import swarm
from .controller import Controller
from .setup import Setup

__all__ = ["Prepared", "discover", "prepare", "uses_plugin"]
from ..sim.worldspec import ImportOptions, WorldSpec, load_world
from ..template import Template, load_template


def uses_plugin(prep: Prepared) -> bool:
    """Whether the fitness is a user's plug-in (code that may hang or end its process)."""
    return not prep.fitness_source.startswith("built-in")


@dataclass
class Prepared:
    """A run's parts, loaded and checked (see prepare)."""

    cfg: Config
    template: Template
    world: WorldSpec
    setup: Setup
    fitness_source: str
    world_settings: tuple[tuple[str, Any], ...] = ()  # the world's [evolve] keys applied to cfg


# complexity over 10: one check after another, each a one-line refusal, in the order a user fixes them
def prepare(cfg: Config, origins: dict[str, str] | None = None,  # noqa: C901
            explicit: frozenset[str] | None = None) -> Prepared:
    """Load and check everything an evaluation needs, before any world is built. The returned cfg is
    resolved: its fitness is the world file's `fitness` when neither fitness nor file_fitness is set.
    `origins` says where keys came from (for the fitness source: "--fitness-file", "./fitness.py, found
    in the working directory", ...)."""
    world = load_world(cfg.world, cfg.worlds_dir or None, ImportOptions.of(cfg))
    from ..sim.worldspec import check_physics, check_rates

    applied: tuple[tuple[str, Any], ...] = ()
    if explicit is not None and world.evolve:  # dse evolve: the world's [evolve] where no flag or file set a key
        applied = tuple((k, v) for k, v in world.evolve if k not in explicit)
        cfg = config_from_mapping(dict(applied), f"{world.path}: evolve", cfg)
    tmpl = load_template(cfg.file_template or None)  # (after the world's [evolve]: it may name the template)
    check_physics(world, cfg.physics)
    check_rates(world, cfg.time_cycle)
    if cfg.spawn and cfg.spawn_file:
        raise ConfigError("spawn and spawn_file both give spawn poses; keep one of them")
    if cfg.spawn or cfg.spawn_file:
        from pathlib import Path

        from ..sim.placement import read_pose_file
        from ..sim.worldspec import arena_bounds, check_spawn

        key = "spawn" if cfg.spawn else "spawn_file"
        try:
            poses = swarm.parse_spawn(cfg.spawn) if cfg.spawn else read_pose_file(Path(cfg.spawn_file), key)
        except DseError as exc:
            raise ConfigError(str(exc)) from None
        for i, (x, y, _) in enumerate(poses):
            if not world.contains(x, y):
                raise ConfigError(f"{key}: pose {i + 1} ({x:g}, {y:g}) lies outside the arena of world "
                                  f"'{world.name}' ({arena_bounds(world)})")
        try:
            check_spawn(poses, world.static, world.moving, lambda i: f"{key}: pose {i + 1}")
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
        origin = (origins or {}).get("file_fitness") or (origins or {}).get("fitness") or "flag or config"
    else:
        origin = "genome template's"
    make_fitness, source = fitness_factory(cfg, tmpl)
    source = f"{source} ({origin})"

    def make_controller(genome: dict[str, Any]) -> Controller:
        return Controller(genome_from_dict(genome, tmpl.spec, "genome"), tmpl.behaviours)

    return Prepared(cfg, tmpl, world, Setup(cfg, tmpl.behaviours, make_controller, make_fitness), source,
                    applied)


def sha256_of(path: Path | str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def recorded_files(prep: Prepared, evolver_path: str | None = None) -> dict[str, dict[str, str]]:
    """What versions.json records of the files a run reads: path and sha256 of its world, genome template,
    behaviour set and plug-ins (the world's and the template's as prepare read them)."""
    files = {"world": {"path": str(prep.world.path), "sha256": prep.world.sha256},
             "genome_template": {"path": str(prep.template.path), "sha256": prep.template.sha256},
             "behaviour_set": {"path": str(prep.template.behaviours.path),
                               "sha256": sha256_of(prep.template.behaviours.path)}}
    if prep.cfg.file_fitness:
        path = prep.cfg.file_fitness
        files["fitness_plugin"] = {"path": str(Path(path).resolve()), "sha256": sha256_of(path)}
    if evolver_path:
        files["evolver_plugin"] = {"path": str(Path(evolver_path).resolve()), "sha256": sha256_of(evolver_path)}
    return files


def check_recorded(prep: Prepared, recorded: dict[str, dict[str, str]]) -> None:
    """Refuse, in one line naming the file, a world, template, behaviour set or fitness plug-in whose content
    is no longer what the run recorded (a world process started after an edit would simulate something else)."""
    now = recorded_files(prep)
    for what, entry in now.items():
        if isinstance(recorded.get(what), dict) and recorded[what].get("sha256") != entry["sha256"]:
            raise DseError(f"the {what.replace('_', ' ')} {entry['path']} changed since the run began (its sha256 "
                           "differs from the one versions.json records), so this world would simulate another "
                           "run; restore the file, or start a new run")

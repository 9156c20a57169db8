"""`dse evolve`: one run of the EA on world processes, written to a run directory.

A run directory holds config.toml (the fully resolved configuration), versions.json (what produced
the numbers), stats.csv, hall_of_fame.json, checkpoint.json and events.jsonl. After every generation
stats.csv, hall_of_fame.json and then checkpoint.json are rewritten atomically from the EA's state,
so a run killed at any moment resumes from its last checkpoint and ends with the same files.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import hashlib
import json
import platform
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

from . import __version__
from . import config as cfgmod
from .config import Config
from .errors import ConfigError, DseError
from .evaluate import Prepared, fresh_seed, prepare
from .evolution import Evolution, load_evolver
from .records import TIMING, StatsRow
from .storage import atomic_write_text, csv_text

# what may differ on --resume: how the run is carried out, not what it computes
RESUMABLE = {"num_generations", "num_worlds", "time_timeout", "max_attempts", "backend", "ray_address",
             "num_post_eval", "post_eval_physics"}
FILES = ("config.toml", "versions.json", "stats.csv", "hall_of_fame.json", "checkpoint.json", "events.jsonl")


def utc_now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="milliseconds")


def new_run_dir(root: Path, name: str | None) -> Path:
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    base = root / (f"{stamp}-{name}" if name else stamp)
    path, n = base, 1
    while path.exists():
        path, n = Path(f"{base}_{n}"), n + 1
    return path


def _sha(path: Path | str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def versions(prep: Prepared, evolver_path: str | None) -> dict[str, Any]:
    libs: dict[str, str | None] = {}
    for dist in ("pybullet", "deap", "numpy", "typer"):
        try:
            libs[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            libs[dist] = None
    files = {"world": {"path": str(prep.world.path), "sha256": prep.world.sha256},
             "genome_template": {"path": str(prep.template.path), "sha256": prep.template.sha256},
             "behaviour_set": {"path": str(prep.template.behaviours.path),
                               "sha256": _sha(prep.template.behaviours.path)}}
    if prep.cfg.file_fitness or ".py" in prep.fitness_source:
        path = prep.cfg.file_fitness or "fitness.py"
        files["fitness_plugin"] = {"path": str(Path(path).resolve()), "sha256": _sha(path)}
    if evolver_path:
        files["evolver_plugin"] = {"path": str(Path(evolver_path).resolve()), "sha256": _sha(evolver_path)}
    return {"dse": __version__, "python": platform.python_version(), **libs, "platform": platform.platform(),
            "files": files, "command": sys.argv}


def stats_csv(rows: list[StatsRow]) -> str:
    """The CSV of the rows: StatsRow's fields in order, a row's `extra` columns just before the timing
    columns (the same for every row of a run)."""
    core = [f.name for f in dataclasses.fields(StatsRow) if f.name != "extra"]
    extra = list(rows[0].extra) if rows else []
    header = core[:-len(TIMING)] + extra + core[-len(TIMING):]
    return csv_text(header, ([r.extra[h] if h in r.extra else getattr(r, h) for h in header] for r in rows))


class Events:
    """events.jsonl: one JSON object per line, appended and flushed to disk as it happens."""

    def __init__(self, path: Path):
        self.path = path
        if path.exists():  # a line cut off by a kill is dropped
            text = path.read_text()
            if text and not text.endswith("\n"):
                atomic_write_text(path, text[: text.rfind("\n") + 1])
        self.fh = path.open("a")
        self.counts: dict[str, int] = {}

    def __call__(self, event: dict[str, Any]) -> None:
        import os

        self.counts[event["event"]] = self.counts.get(event["event"], 0) + 1
        self.fh.write(json.dumps({"time": utc_now(), **event}) + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


@dataclass
class Plan:
    """A run, checked and ready: everything is validated before any world starts."""

    cfg: Config
    prep: Prepared
    run_dir: Path
    evolution: Evolution
    evolver_path: str | None
    resumed: bool
    post_eval: list[dict[str, Any]] | None = None  # post_eval.csv's rows, once the run has post-evaluated


def plan(cfg: Config, run_dir: Path | None = None, resume: Path | None = None, name: str | None = None,
         given: dict[str, Any] | None = None, runs_root: Path = Path("runs")) -> Plan:
    if resume is not None:
        cfg = _resume_config(resume, given or {})
        run_dir = resume
    else:
        cfg = _absolute_paths(cfg)
        if cfg.seed < 0:
            cfg = cfg.replace(seed=fresh_seed())
    cfgmod.set_current(cfg)
    prep = prepare(cfg)
    cfg = prep.cfg  # the fitness resolved (a world may name its own), so config.toml records it
    evolver = load_evolver(cfg)
    evolver_path = None
    if evolver is not None:
        evolver_path = cfg.file_evolver or "evolver.py"
    state = None
    if resume is not None:
        _check_unchanged(resume, prep, evolver_path)
        try:
            state = json.loads((resume / "checkpoint.json").read_text())
        except (OSError, ValueError) as exc:
            raise DseError(f"{resume}/checkpoint.json: cannot be read ({exc}); nothing to resume") from None
    else:
        run_dir = run_dir or new_run_dir(runs_root, name)
        if (run_dir / "checkpoint.json").exists():
            raise DseError(f"{run_dir} already holds a run; continue it with --resume {run_dir}, or choose "
                           "another --run-dir")
    try:
        evolution = Evolution(cfg, prep.template, evolver, state)
    except DseError as exc:
        if resume is not None and str(exc).startswith("checkpoint"):
            raise DseError(f"{resume}/{exc}") from None
        raise
    assert run_dir is not None
    return Plan(cfg, prep, run_dir, evolution, evolver_path, resume is not None)


PATH_KEYS = ("worlds_dir", "file_template", "file_targets", "file_fitness", "file_evolver", "file_start_genome")


def _absolute_paths(cfg: Config) -> Config:
    """Every path of the run made absolute, and the plug-ins found in the working directory named, so
    that a resume from another directory runs the same code on the same files."""
    changes = {k: str(Path(getattr(cfg, k)).resolve()) for k in PATH_KEYS if getattr(cfg, k)}
    if not cfg.file_evolver and Path("evolver.py").is_file():
        changes["file_evolver"] = str(Path("evolver.py").resolve())
    from .fitness import BUILTINS

    fitness_builtin = not cfg.fitness or cfg.fitness in BUILTINS
    if not cfg.file_fitness and not fitness_builtin and Path("fitness.py").is_file():
        changes["file_fitness"] = str(Path("fitness.py").resolve())
    return cfg.replace(**changes) if changes else cfg


def _check_unchanged(run_dir: Path, prep: Prepared, evolver_path: str | None) -> None:
    """Refuse a resume whose world, template, behaviour set or plug-ins changed since the run began."""
    try:
        recorded = json.loads((run_dir / "versions.json").read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return  # nothing recorded to compare with
    now = versions(prep, evolver_path)["files"]
    for what, entry in recorded.items():
        if what in now and now[what]["sha256"] != entry.get("sha256"):
            raise DseError(f"--resume: the {what.replace('_', ' ')} {now[what]['path']} changed since the run "
                           "began, so the resumed run would not be the same run; restore it, or start a new run")
        if what not in now:
            raise DseError(f"--resume: the run used the {what.replace('_', ' ')} {entry.get('path')}, which this "
                           "resume does not find; run from the same setup")


def _resume_config(run_dir: Path, given: dict[str, Any]) -> Config:
    if not (run_dir / "checkpoint.json").is_file():
        raise DseError(f"{run_dir}: no checkpoint.json here, so there is no run to resume")
    stored = cfgmod.from_mapping(cfgmod.read_toml(run_dir / "config.toml"), str(run_dir / "config.toml"))
    for k, v in given.items():
        if v is not None and k not in RESUMABLE and getattr(stored, k) != v:
            raise ConfigError(f"--resume: {k} cannot change on resume (the run used {getattr(stored, k)!r}); "
                              f"only {', '.join(sorted(RESUMABLE))} may")
    return stored.replace(**{k: v for k, v in given.items() if k in RESUMABLE and v is not None})


def write_outputs(p: Plan) -> None:
    """stats.csv, hall_of_fame.json, then the checkpoint (last: it is what a resume trusts)."""
    evo = p.evolution
    atomic_write_text(p.run_dir / "stats.csv", stats_csv(evo.rows))
    atomic_write_text(p.run_dir / "hall_of_fame.json", json.dumps(evo.hall_of_fame_json(), indent=1) + "\n")
    atomic_write_text(p.run_dir / "checkpoint.json", json.dumps(evo.checkpoint()) + "\n")


def execute(p: Plan, on_generation: Callable[[StatsRow, Evolution], None] | None = None,
            on_start: Callable[[], None] | None = None,
            on_post_eval: Callable[[int, int], None] | None = None) -> Evolution:
    """Run (or continue) the plan's evolution to num_generations on world processes, then post-evaluate
    its hall of fame on fresh seeds (num_post_eval, post_eval_physics; see posteval)."""
    from .coordinator import Coordinator

    p.run_dir.mkdir(parents=True, exist_ok=True)
    lock = _lock(p.run_dir)
    atomic_write_text(p.run_dir / "config.toml", cfgmod.to_toml(p.cfg))
    events = Events(p.run_dir / "events.jsonl")
    events({"event": "resume" if p.resumed else "start", "generation": p.evolution.generation,
            "num_worlds": p.cfg.num_worlds, "num_bots": p.cfg.num_bots, "seed": p.cfg.seed})
    evo = p.evolution
    try:
        with Coordinator(p.cfg, on_event=events) as coordinator:
            if not p.resumed:
                info = versions(p.prep, p.evolver_path) | coordinator.describe()
                atomic_write_text(p.run_dir / "versions.json", json.dumps(info, indent=1) + "\n")
            if on_start:
                on_start()
            while not evo.done:
                row = evo.step(coordinator)
                write_outputs(p)
                if on_generation:
                    on_generation(row, evo)
            if p.cfg.num_post_eval > 0 and evo.hall_of_fame:
                from . import posteval

                events({"event": "post_eval", "num_post_eval": p.cfg.num_post_eval})
                p.post_eval = posteval.on_worlds(p.run_dir, p.cfg, posteval.physics_list(p.cfg, None),
                                                 p.cfg.num_post_eval, coordinator=coordinator, on_event=events,
                                                 on_progress=on_post_eval)
        events({"event": "finish", "generation": evo.generation - 1})
    except KeyboardInterrupt:
        events({"event": "stop", "generation": evo.generation, "reason": "interrupted"})
        raise
    finally:
        events.close()
        lock.close()
    return evo


def _lock(run_dir: Path) -> Any:
    """An exclusive lock on the run directory for as long as a coordinator writes to it."""
    import fcntl

    fh = (run_dir / ".lock").open("a")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise DseError(f"{run_dir} is in use by another dse evolve; wait for it to end, or stop it") from None
    return fh


def dry_run(p: Plan) -> str:
    """Validate everything and build one world in this process; nothing is written."""
    from .sim.world import build_world

    t0 = time.perf_counter()
    world = build_world(p.prep.world, p.cfg)
    world.close()
    return (f"dry run: configuration, template, world '{p.prep.world.name}', fitness {p.prep.fitness_source} "
            f"and plug-ins are valid; one world with {p.cfg.num_bots} bot(s) built in "
            f"{(time.perf_counter() - t0) * 1e3:.0f} ms; would write to {p.run_dir}")

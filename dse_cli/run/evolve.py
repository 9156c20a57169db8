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
import shlex
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

from .. import config as cfgmod
from ..config import Config
from ..episodes.assembly import Prepared, discover, prepare, recorded_files
from ..errors import ConfigError, DseError, EvaluationFailed, Interrupted, WriteError, shorten, write_error
from ..evolution.ea import Evolution
from ..plugins import describe, load_evolver
from ..reading import read_json, read_text
from ..records import EvalRequest, EvalResult, Event, StatsRow, Status
from ..seeds import fresh_seed
from ..sim.robot import SIM_MODEL, SIM_MODEL_SUMMARY
from ..storage import RunPlace, atomic_write_files, atomic_write_text, csv_text, lock_run_dir
from ..version import __version__
from . import runs
from .outputs import Encoder, Writer, row_values, stats_header

# what may differ on --resume: how the run is carried out, not what it computes
RESUMABLE = {"num_generations", "num_worlds", "time_timeout", "max_attempts", "max_failed_generations", "backend",
             "ray_address", "num_post_eval", "post_eval_physics"}
# keys added since the oldest dse whose runs can still be resumed (checkpoint version 4, simulation
# model 5: dse 0.6): a checkpoint of such a run hashed a config without them, which is the same run
# as long as they keep their default (a run that does not use niches never reads dist_niche)
KEYS_ADDED = ("dist_niche",)  # dse 0.7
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


def versions(prep: Prepared, evolver_path: str | None, files: dict[str, Any] | None = None) -> dict[str, Any]:
    """versions.json: what produced the run's numbers; `files` as recorded when the run was planned."""
    libs: dict[str, str | None] = {}
    for dist in ("pybullet", "deap", "numpy", "typer"):
        try:
            libs[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            libs[dist] = None
    files = files if files is not None else recorded_files(prep, evolver_path)
    return {"dse": __version__, "sim_model": SIM_MODEL, "python": platform.python_version(), **libs,
            "platform": platform.platform(), "files": files, "command": sys.argv}


def stats_csv(rows: list[StatsRow]) -> str:
    """The CSV of the rows: StatsRow's fields in order, a row's `extra` columns just before the timing
    columns (the same for every row of a run)."""
    header = stats_header(rows)
    return csv_text(header, (row_values(r, header) for r in rows))


class Events:
    """events.jsonl: one JSON object per line, appended and flushed to disk as it happens."""

    def __init__(self, path: Path, place: RunPlace | None = None):
        self.path, self.place = path, place
        if path.exists() or path.is_symlink():  # a line cut off by a kill is dropped
            text = read_text(path, "events.jsonl")
            if text and not text.endswith("\n"):
                atomic_write_text(path, text[: text.rfind("\n") + 1], make_dirs=False)
        self.fh = path.open("a")
        self.counts: dict[str, int] = {}

    def __call__(self, event: dict[str, Any]) -> None:
        import os

        self.counts[event["event"]] = self.counts.get(event["event"], 0) + 1
        if self.place is not None:  # appending to a removed file would succeed, and go nowhere
            self.place.check()
        try:
            self.fh.write(json.dumps({"time": utc_now(), **event}) + "\n")
            self.fh.flush()
            os.fsync(self.fh.fileno())
        except OSError as exc:
            raise write_error(self.path, exc) from None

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
    runs_root: Path = Path("runs")
    post_eval: list[dict[str, Any]] | None = None  # post_eval.csv's rows, once the run has post-evaluated
    plugins: list[str] = dataclasses.field(default_factory=list)  # for the header: each plug-in and its origin
    encoder: Encoder = dataclasses.field(default_factory=Encoder)  # the run's files, generation after generation
    files: dict[str, Any] = dataclasses.field(default_factory=dict)  # its input files' hashes, when planned


def plan(cfg: Config, run_dir: Path | None = None, resume: Path | None = None, name: str | None = None,
         given: dict[str, Any] | None = None, runs_root: Path = Path("runs"),
         explicit: frozenset[str] | None = None) -> Plan:
    """A run checked and ready. `explicit`: the keys a config file or flag set (config.load_with_keys); the
    world's [evolve] table sets the others. None (a caller with a Config only, or a resume, whose config.toml
    holds what the table set): the table is not applied."""
    if resume is not None:
        if run_dir is not None and Path(run_dir).resolve() != Path(resume).resolve():
            raise ConfigError(f"--resume {resume} continues the run in that directory; drop --run-dir {run_dir} "
                              "(a run cannot move), or start a new run there without --resume")
        cfg = _resume_config(resume, given or {})
        run_dir = resume
        origins = {k: f"{resume}/config.toml" for k in PATH_KEYS}
    else:
        if run_dir is not None and Path(run_dir).exists() and not Path(run_dir).is_dir():
            raise WriteError(f"--run-dir {shorten(str(run_dir))} is a file, not a folder; choose another --run-dir")
        cfg, found = discover(_absolute_paths(cfg))
        origins = {**{k: "--" + k.replace("_", "-") for k, v in (given or {}).items() if v is not None}, **found}
        if cfg.seed < 0:
            cfg = cfg.replace(seed=fresh_seed())
    prep = prepare(cfg, origins, None if resume is not None or explicit is None else explicit | set(origins))
    cfg = prep.cfg  # the fitness resolved (a world may name its own), so config.toml records it
    from ..ros2.targets import robots_of

    robots_of(cfg)  # a bad targets file is one line now, before the run directory is written
    evolver = load_evolver(cfg)
    evolver_path = cfg.file_evolver or None
    state = None
    if resume is not None:
        _check_unchanged(resume, prep, evolver_path)
        if (resume / "checkpoint.json").exists():  # else: stopped before its first generation, so it starts
            state = _read_checkpoint(resume, cfg)
    else:
        run_dir = run_dir or new_run_dir(runs_root, name)
        if (run_dir / "checkpoint.json").exists():
            raise DseError(f"{run_dir} already holds a run; continue it with --resume {run_dir}, or choose "
                           "another --run-dir")
    try:
        evolution = Evolution(cfg, prep.template, evolver, state, (prep.setup.make_fitness, prep.fitness_source))
    except DseError as exc:
        if resume is not None and str(exc).startswith("checkpoint"):
            raise DseError(f"{resume}/{exc}") from None
        raise
    assert run_dir is not None
    files = (_recorded(resume) if resume is not None else None) or recorded_files(prep, evolver_path)
    return Plan(cfg, prep, run_dir, evolution, evolver_path, resume is not None, runs_root,
                plugins=world_settings(prep) + describe(cfg, prep.fitness_source, {
                    **{k: evolve_origin(prep) for k, _ in prep.world_settings}, **origins}),
                files=files)


def start_genome_warning(cfg: Config, prep: Prepared) -> str:
    """One line when an evolver plug-in's config.start_genome (file_start_genome, the basic_4 example by
    default) is of another behaviour set than the template's: an evolver that starts from it fails at
    generation 0 (a plug-in may not use it, so this warns rather than refuses)."""
    if not cfg.file_evolver:
        return ""
    data = cfg.start_genome
    bset = data.get("behaviour_set", "basic_4") if isinstance(data, dict) else None
    want = prep.template.behaviours.name
    if not isinstance(bset, str) or bset == want:
        return ""
    where = cfg.file_start_genome or "templates/example_genome.json (file_start_genome's default)"
    return (f"config.start_genome, {where}, is a {bset} genome, but template {prep.template.path.name} evolves "
            f"{want} genomes: an evolver that starts from it fails; give --file-start-genome a {want} genome "
            f"or --template one of {bset}")


def world_settings(prep: Prepared) -> list[str]:
    """The header's part naming what the world's [evolve] table set, e.g. "world arena_gate's evolve table:
    num_population 100, spawn_mode random" (the words, not "[evolve]": rich reads brackets as markup)."""
    shown_here = [(k, v) for k, v in prep.world_settings if k != "file_template"]  # describe() names the template
    if not shown_here:
        return []
    return [f"{evolve_origin(prep)}: " + ", ".join(f"{k} {v}" for k, v in shown_here)]


def evolve_origin(prep: Prepared) -> str:
    """Who set the world's evolve keys: its [evolve] table, or dse for an imported world."""
    return prep.world.evolve_origin or f"world {prep.world.name}'s evolve table"


PATH_KEYS = ("worlds_dir", "file_template", "file_targets", "file_fitness", "file_evolver", "file_start_genome")


def _absolute_paths(cfg: Config) -> Config:
    """Every path of the run made absolute (the plug-ins found in the working directory are named by
    `discover`), so that a resume from another directory runs the same code on the same files."""
    changes = {k: str(Path(getattr(cfg, k)).resolve()) for k in PATH_KEYS if getattr(cfg, k)}
    return cfg.replace(**changes) if changes else cfg


def _check_unchanged(run_dir: Path, prep: Prepared, evolver_path: str | None) -> None:
    """Refuse a resume whose world, template, behaviour set or plug-ins changed since the run began."""
    try:
        info = read_json(run_dir / "versions.json", "versions.json")
        recorded = info["files"]
    except (DseError, KeyError, TypeError):
        return  # nothing recorded to compare with
    if info.get("sim_model", 1) != SIM_MODEL:
        raise DseError(f"--resume: {run_dir} was made by dse {info.get('dse', '?')}, whose simulation (model "
                       f"{info.get('sim_model', 1)}) differs from this dse's (model {SIM_MODEL}: "
                       f"{SIM_MODEL_SUMMARY}); resuming would mix two physics in one run: finish it with that dse, "
                       "or start a new run")
    now = versions(prep, evolver_path)["files"]
    for what, entry in recorded.items():
        if what in now and now[what]["sha256"] != entry.get("sha256"):
            raise DseError(f"--resume: the {what.replace('_', ' ')} {now[what]['path']} changed since the run "
                           "began, so the resumed run would not be the same run; restore it, or start a new run")
        if what not in now:
            raise DseError(f"--resume: the run used the {what.replace('_', ' ')} {entry.get('path')}, which this "
                           "resume does not find; run from the same setup")


def _recorded(run_dir: Path) -> dict[str, Any] | None:
    """versions.json's "files" (None when it has none to give)."""
    try:
        files = read_json(run_dir / "versions.json", "versions.json")["files"]
    except (DseError, KeyError, TypeError):
        return None
    return files if isinstance(files, dict) else None


def _read_checkpoint(run_dir: Path, cfg: Config) -> dict[str, Any]:
    """checkpoint.json, checked against the run's config.toml: the same seed and results-affecting keys
    (its stored hash), and a generation that its own stats rows account for."""
    path = run_dir / "checkpoint.json"
    try:
        state = read_json(path, "checkpoint")
    except DseError as exc:
        raise DseError(f"{exc}; it cannot be resumed") from None
    if not isinstance(state, dict):
        return state  # Evolution says what is wrong with it
    seed, generation, rows = state.get("seed"), state.get("generation"), state.get("rows")
    if isinstance(seed, int) and seed != cfg.seed:
        raise DseError(f"{path}: seed {shorten(str(seed))} differs from seed {cfg.seed} in config.toml; the "
                       "checkpoint is not this run's and cannot be resumed")
    if isinstance(generation, int) and isinstance(rows, list) and not 0 <= generation == len(rows):
        raise DseError(f"{path}: generation {shorten(str(generation))} is impossible (the checkpoint holds "
                       f"{len(rows)} generation(s) of stats); it is damaged and cannot be resumed")
    if "sha256" in state and state["sha256"] != content_hash(state):
        raise DseError(f"{path} was changed since dse wrote it (its sha256 does not match its content); "
                       "restore it, or start a new run")
    recorded = state.get("config_sha256")
    if recorded is not None and recorded not in (config_hash(cfg), config_hash(cfg, _at_default(cfg, KEYS_ADDED))):
        raise DseError(f"{run_dir}/config.toml was edited since the run began (a key that changes the results "
                       f"differs); restore it, or start a new run (only {', '.join(sorted(RESUMABLE))} may change "
                       "on resume, as flags)")
    return state


def _resume_config(run_dir: Path, given: dict[str, Any]) -> Config:
    if not (run_dir / "config.toml").is_file():
        raise DseError(f"{run_dir}: no checkpoint.json (nor config.toml) here, so there is no run to resume")
    stored = cfgmod.from_mapping(cfgmod.read_toml(run_dir / "config.toml"), str(run_dir / "config.toml"))
    for k, v in given.items():
        if v is not None and k not in RESUMABLE and getattr(stored, k) != v:
            raise ConfigError(f"--resume: {k} cannot change on resume (the run used {getattr(stored, k)!r}); "
                              f"only {', '.join(sorted(RESUMABLE))} may")
    return stored.replace(**{k: v for k, v in given.items() if k in RESUMABLE and v is not None})


def config_hash(cfg: Config, without: tuple[str, ...] = ()) -> str:
    """SHA-256 of the keys that decide a run's results (all but RESUMABLE, and `without`): the checkpoint
    stores it, so that a resume can tell an edited config.toml from the one the run began with."""
    kept = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in RESUMABLE and k not in without}
    return hashlib.sha256(json.dumps(kept, sort_keys=True, default=str).encode()).hexdigest()


def _at_default(cfg: Config, keys: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(k for k in keys if getattr(cfg, k) == getattr(cfgmod.DEFAULTS, k))


def output_files(p: Plan) -> list[tuple[Path, bytes]]:
    """stats.csv, hall_of_fame.json, then the checkpoint (last: it is what a resume trusts), encoded."""
    if p.encoder.config is not p.cfg:  # the hash of the config, once (a ms a generation otherwise)
        p.encoder.config, p.encoder.config_sha256 = p.cfg, config_hash(p.cfg)
    return p.encoder.files(p.run_dir, p.evolution, p.encoder.config_sha256)


def write_outputs(p: Plan) -> None:
    """The generation's files, written now (execute writes them in a thread: outputs.Writer)."""
    atomic_write_files(output_files(p), make_dirs=False)


def content_hash(state: dict[str, Any]) -> str:
    """SHA-256 of a checkpoint's content (all but its own "sha256"), to tell a hand-edited one."""
    kept = {k: v for k, v in state.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(kept, sort_keys=True).encode()).hexdigest()


def resume_command(run_dir: Path) -> str:
    return f"dse evolve --resume {shlex.quote(str(run_dir))}"


def failed_generations(rows: list[StatsRow]) -> int:
    """How many of the last generations had every one of their evaluations fail."""
    n = 0
    for row in reversed(rows):
        if not (row.evaluations and row.failures == row.evaluations):
            break
        n += 1
    return n


class _FailWatch:
    """The run's events, passed through; remembers the reason of the last failed evaluation."""

    def __init__(self, events: Callable[[dict[str, Any]], None]):
        self.events, self.reason = events, ""

    def __call__(self, event: dict[str, Any]) -> None:
        if event["event"] == Event.FAIL:
            lines = str(event.get("reason", "")).splitlines()
            self.reason = f"{event.get('status', Status.FAIL)}: {lines[-1] if lines else 'no reason given'}"
        self.events(event)


# complexity over 10: the run's sequence and its three ways out (failed generations, Ctrl-C, a failing
# disk), each keeping the files
def execute(p: Plan, on_generation: Callable[[StatsRow, Evolution], None] | None = None,  # noqa: C901
            on_start: Callable[[], None] | None = None,
            on_post_eval: Callable[[int, int], None] | None = None,
            on_end: Callable[[Callable[[list[EvalRequest]], list[EvalResult]]], None] | None = None) -> Evolution:
    """Run (or continue) the plan's evolution to num_generations on world processes, then post-evaluate
    its hall of fame on fresh seeds (num_post_eval, post_eval_physics; see posteval); then
    `on_end(evaluate)`, while the world processes still run: `evaluate` simulates requests on them.

    Ends early with EvaluationFailed (exit code 1) after max_failed_generations generations in a row
    in which every evaluation failed, with Interrupted on Ctrl-C or SIGTERM, and with WriteError when
    the run directory cannot be written; each time the files of the last generation are kept and
    the message says how to continue."""
    from ..backends.coordinator import Coordinator

    try:
        p.run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(p.run_dir, exc) from None
    evo = p.evolution
    again = resume_command(p.run_dir)
    writer = Writer()  # each generation's files, written while the next one breeds (its docstring: why safe)
    writer.saved = evo.generation  # generations in the checkpoint on disk
    events: Events | None = None
    lock = lock_run_dir(p.run_dir)
    place = RunPlace(p.run_dir)
    try:
        atomic_write_text(p.run_dir / "config.toml", cfgmod.to_toml(p.cfg), make_dirs=False)
        events = Events(p.run_dir / "events.jsonl", place)
        watch = _FailWatch(events)
        events({"event": Event.RESUME if p.resumed else "start", "generation": evo.generation,
                "num_worlds": p.cfg.num_worlds, "num_bots": p.cfg.num_bots, "seed": p.cfg.seed})
        if runs.in_runs(p.run_dir, p.runs_root):  # runs/latest: what the tools take when given no run
            runs.set_latest(p.run_dir, p.runs_root)
        from ..ros2.targets import robots_of

        # each world checks the files as the run recorded them (a resume: as versions.json has them)
        with Coordinator(p.cfg, on_event=watch, robots=robots_of(p.cfg), files=p.files) as coordinator:
            if not (p.run_dir / "versions.json").exists() or not p.resumed:
                info = versions(p.prep, p.evolver_path, p.files) | coordinator.describe()
                atomic_write_text(p.run_dir / "versions.json", json.dumps(info, indent=1) + "\n", make_dirs=False)
            if on_start:
                on_start()
            while not evo.done:
                row = _generation(evo, coordinator, writer)
                place.check()
                writer.submit(output_files(p), evo.generation)
                if on_generation:
                    on_generation(row, evo)
                _stop_if_failing(p, evo, writer, watch, again)
            writer.wait()
            if p.cfg.num_post_eval > 0 and evo.hall_of_fame:
                _post_evaluate(p, coordinator, events, on_post_eval)
            if on_end:  # the worlds still up: the CLI's report simulates the best on them
                on_end(coordinator.simulated().evaluate)
        events({"event": Event.FINISH, "generation": evo.generation - 1})
    except KeyboardInterrupt:
        _try(writer.wait)  # the generation being written is saved before the run stops
        _try(events, {"event": Event.STOP, "generation": evo.generation, "reason": "interrupted"})
        saved = writer.saved
        done = f"after generation {saved - 1}" if saved else "before its first generation"
        raise Interrupted(f"interrupted {done}; continue with: {again}") from None
    except WriteError as exc:
        if place.gone():
            raise place.error() from None  # the write failed because the folder is gone: say that
        _try(events, {"event": Event.STOP, "generation": evo.generation, "reason": str(exc)})
        saved = writer.saved
        kept = f"checkpoint.json of generation {saved - 1} is intact" if saved else "no generation was saved"
        raise WriteError(f"{exc}; {kept}; free space or fix the permissions, then continue with: {again}") from None
    finally:
        _try(writer.wait)  # any other way out: the last generation's files are whole before the lock goes
        if events is not None:
            _try(events.close)
        lock.close()
    return evo


def _stop_if_failing(p: Plan, evo: Evolution, writer: Writer, watch: _FailWatch, again: str) -> None:
    """EvaluationFailed after max_failed_generations generations in a row in which every evaluation failed
    (the last generation's files written first)."""
    failed = failed_generations(evo.rows)
    if p.cfg.max_failed_generations and failed >= p.cfg.max_failed_generations:
        writer.wait()
        watch.events({"event": Event.STOP, "generation": evo.generation, "reason": "failed generations"})
        raise EvaluationFailed(
            f"{p.run_dir}: every evaluation failed in {failed} generation(s) in a row "
            f"(max_failed_generations = {p.cfg.max_failed_generations}); last reason: "
            f"{shorten(watch.reason or 'unknown', 200)}; "
            f"the files of generation {evo.generation - 1} are kept (events.jsonl has the "
            f"tracebacks); fix the cause, then continue with {again}")


def _post_evaluate(p: Plan, coordinator: Any, events: Events,
                   on_post_eval: Callable[[int, int], None] | None) -> None:
    """The hall of fame on fresh seeds (num_post_eval, post_eval_physics) in simulation, on the run's own
    worlds (a further physics on worlds of its own; robots: post-eval --targets)."""
    from . import posteval

    events({"event": Event.POST_EVAL, "num_post_eval": p.cfg.num_post_eval})
    p.post_eval = posteval.on_worlds(p.run_dir, p.cfg, posteval.physics_list(p.cfg, None), p.cfg.num_post_eval,
                                     coordinator=coordinator.simulated(), on_event=events, on_progress=on_post_eval)


def _generation(evo: Evolution, coordinator: Any, writer: Writer) -> StatsRow:
    """One generation: the EA asks; its evaluations go out only once the files of the generation before
    it are on disk (outputs.Writer: what keeps a killed run's loss to one generation); the EA is told."""
    before = dict(coordinator.counters)
    requests = evo.ask()
    writer.wait()
    results = coordinator.evaluate(requests) if requests else []
    return evo.tell(results, {k: v - before.get(k, 0) for k, v in coordinator.counters.items()})


def _try(fn: Callable[..., Any] | None, *args: Any) -> None:
    """Record what we can when the disk is failing; the error being raised matters more."""
    try:
        if fn is not None:
            fn(*args)
    except (OSError, DseError):
        pass


def dry_run(p: Plan) -> str:
    """Validate everything and build one world in this process; nothing is written."""
    from ..backends.corecache import ensure_compiled
    from ..sim.physics import build_world

    ensure_compiled()
    t0 = time.perf_counter()
    world = build_world(p.prep.world, p.cfg)
    world.close()
    return (f"dry run: configuration, world '{p.prep.world.name}', {', '.join(p.plugins)} are valid; one world "
            f"with {p.cfg.num_bots} bot(s) built in {(time.perf_counter() - t0) * 1e3:.0f} ms; would write to "
            f"{p.run_dir}")

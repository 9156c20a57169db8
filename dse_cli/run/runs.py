"""The runs of a working directory: `runs/latest`, which run a command means, and what each run is.

A researcher works in one folder (config.toml, fitness.py, runs/). `dse evolve` points `runs/latest`
at the run it starts or resumes there; a command given no run uses `resolve()`, which follows that
pointer (or, when it is missing or points at a deleted run, takes the newest run in runs/), and a
command given a run directory or its hall_of_fame.json takes the run's own settings via `settings()`.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .. import config as cfgmod
from ..config import Config
from ..errors import DseError, shorten
from ..reading import read_json, read_text
from ..records import Event

RUNS = Path("runs")
LATEST = "latest"
CANDIDATE = Path("test_candidate.json")


class NothingToUse(DseError):
    """A command was given no run and found none to use."""


# --- runs/latest --------------------------------------------------------------------------------------
def set_latest(run_dir: Path, root: Path = RUNS) -> None:
    """Point root/latest at run_dir (a child of root), atomically: a symlink, else a pointer file."""
    from ..storage import atomic_write_text

    link = root / LATEST
    if run_dir.name == LATEST or (link.is_dir() and not link.is_symlink()):
        return  # a run that is itself called "latest" is its own pointer
    tmp = root / f".{LATEST}.{os.getpid()}.tmp"
    try:
        tmp.unlink(missing_ok=True)
        os.symlink(run_dir.name, tmp, target_is_directory=True)
        os.replace(tmp, link)
    except OSError:  # no symlinks here (some file systems): a file holding the run's name
        tmp.unlink(missing_ok=True)
        if link.is_symlink():
            link.unlink()
        atomic_write_text(link, run_dir.name + "\n")


def in_runs(run_dir: Path, root: Path = RUNS) -> bool:
    """Whether run_dir is a run of root (a direct child), the runs that runs/latest may point at."""
    try:
        return run_dir.resolve().parent == root.resolve()
    except OSError:
        return False


def _pointer(root: Path) -> str | None:
    link = root / LATEST
    if link.is_symlink():
        try:
            return os.readlink(link)
        except OSError:
            return None
    if link.is_file():
        try:
            return read_text(link, "runs/latest pointer", limit=4096).strip() or None
        except DseError:
            return None
    return None


def is_run(path: Path) -> bool:
    return path.is_dir() and (path / "config.toml").is_file()


def all_runs(root: Path = RUNS) -> list[Path]:
    """The run directories of root, oldest first (by start time)."""
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.name != LATEST and not p.is_symlink() and is_run(p)]
    return sorted(found, key=lambda p: (start_time(p), p.name))


def latest(root: Path = RUNS) -> tuple[Path | None, str]:
    """The latest run and how it was found (for a header line), or None and what was looked for."""
    name = _pointer(root)
    if name is not None:
        target = root / name
        if not in_runs(target, root):  # a run elsewhere: never written to because a link says so
            gone = f"{root / LATEST} points at {shorten(str(target))}, outside {root}/, so it is not followed"
        elif is_run(target):
            return target, f"the latest run {target}"
        else:
            gone = f"{root / LATEST} points at {target}, which is not a run any more"
    else:
        gone = f"no {root / LATEST}"
    runs = all_runs(root)
    if runs:
        return runs[-1], f"the newest run {runs[-1]} ({gone})"
    return None, f"{gone} and no run in {root}/"


# --- which run or genome a command means --------------------------------------------------------------
@dataclass(frozen=True)
class Found:
    path: Path             # what to read: a genome file, a hall_of_fame.json or a run directory
    run_dir: Path | None   # the run it belongs to (its config.toml holds the settings), else None
    how: str               # "" when given; else which default it is, for the command's first line


def run_of(path: Path) -> Path | None:
    """The run directory `path` is or whose hall_of_fame.json it is, else None (a plain genome file)."""
    if is_run(path):
        return path
    if path.name == "hall_of_fame.json" and path.is_file() and (path.parent / "config.toml").is_file():
        return path.parent
    return None


def resolve(arg: Path | None, command: str, *, genome_file: Path | None = None, genome_first: bool = False,
            root: Path = RUNS) -> Found:
    """What a command means: `arg` when given; else the latest run, or `genome_file` (e.g.
    ./test_candidate.json) when it exists; `genome_first` tries that file before the latest run.
    Nothing to use: NothingToUse, one line saying what was looked for and the two ways to give it."""
    if arg is not None:
        return Found(arg, run_of(arg), "")
    candidate = genome_file if genome_file is not None and genome_file.is_file() else None
    if candidate is not None and genome_first:
        return Found(candidate, None, f"the default ./{candidate}")
    run, how = latest(root)
    if run is not None:
        return Found(run, run, how)
    if candidate is not None:
        return Found(candidate, None, f"./{candidate} ({how})")
    looked = f"{how}{f', and no ./{genome_file}' if genome_file is not None else ''}"
    what = "a genome file, hall_of_fame.json or run directory" if genome_file else "a run directory"
    raise NothingToUse(f"{command}: nothing to use: {looked}; give {what} as the argument, or run "
                       "dse evolve here first")


def post_eval_fitness(entry: Any) -> float | None:
    """The fresh-seed (post-evaluation) mean fitness of a hall-of-fame entry, when it has one, in the
    run's own physics: entry["post_eval"] = {"seed": S, PHYSICS: {"fitness": mean, ...}, ...}, the run's
    physics first (dse_cli.run.posteval writes it so)."""
    post = entry.get("post_eval") if isinstance(entry, dict) else None
    if isinstance(post, dict):
        for part in post.values():
            v = part.get("fitness") if isinstance(part, dict) else None
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                return float(v)
    return None


def _hall_of_fame(path: Path) -> list[Any]:
    hof = path / "hall_of_fame.json" if path.is_dir() else path
    try:
        data = read_json(hof, "hall of fame")
    except DseError:  # not a hall of fame, or unreadable: the loader says why
        return []
    entries = data.get("individuals") if isinstance(data, dict) else None
    return entries if isinstance(entries, list) else []


def best_rank(path: Path) -> tuple[int, str]:
    """The rank of a run's (or hall_of_fame.json's) best: the best post-evaluated entry when any entry
    was post-evaluated, else 1; and a note saying which."""
    scored = [(f, i + 1) for i, e in enumerate(_hall_of_fame(path)) if (f := post_eval_fitness(e)) is not None]
    if not scored:
        return 1, "best"
    fitness, rank = max(scored, key=lambda t: (t[0], -t[1]))
    return rank, f"best post-evaluated (rank {rank}, fresh-seed fitness {fitness:.4g})"


# --- a run's own settings -----------------------------------------------------------------------------
def settings(run_dir: Path, flags: Mapping[str, Any], config_file: Path | None = None,
             fixed: Mapping[str, Any] | None = None) -> tuple[Config, str]:
    """The run's config.toml (or `config_file` instead, when given), then the flags that were given
    (not None) over it, then what the command itself fixes (`fixed`, e.g. num_bots 1); and a note for
    the header line saying so."""
    source = config_file or run_dir / "config.toml"
    cfg = cfgmod.from_mapping(cfgmod.read_toml(source), str(source))
    given = {k: v for k, v in flags.items() if v is not None}
    cfg = cfgmod.from_mapping({**given, **(fixed or {})}, "command line", cfg)
    shown = sorted("--" + k.replace("_", "-") for k in given if k != "seed")
    return cfg, f"settings of {source}" + (f" ({', '.join(shown)} from the command line)" if shown else "")


# --- what each run is (dse runs) ----------------------------------------------------------------------
def _events(run_dir: Path) -> list[dict[str, Any]]:
    """The run's events; a missing events.jsonl is none, an unreadable one a DseError."""
    path = run_dir / "events.jsonl"
    if not path.exists() and not path.is_symlink():
        return []
    lines = read_text(path, "events.jsonl").splitlines()
    out = []
    for line in lines:
        try:
            e = json.loads(line)
        except ValueError:
            continue
        if isinstance(e, dict):
            out.append(e)
    return out


def start_time(run_dir: Path) -> str:
    """When the run began (its first event), ISO 8601 UTC; else its config.toml's modification time."""
    try:
        first = _events(run_dir)[:3]
    except DseError:  # dse runs lists it as unreadable
        first = []
    for e in first:
        if isinstance(e.get("time"), str):
            return str(e["time"])
    try:
        mtime = (run_dir / "config.toml").stat().st_mtime
    except OSError:
        return ""
    return dt.datetime.fromtimestamp(mtime, dt.timezone.utc).isoformat(timespec="milliseconds")


def is_running(run_dir: Path) -> bool:
    """Whether a dse evolve holds the run's lock (see storage.lock_run_dir) right now."""
    import fcntl
    import stat

    try:  # without blocking: a FIFO in its place would hold open() for ever
        fd = os.open(run_dir / ".lock", os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return False
    with os.fdopen(fd) as fh:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return False
        try:
            fcntl.flock(fh, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return True
        fcntl.flock(fh, fcntl.LOCK_UN)
    return False


@dataclass(frozen=True)
class RunInfo:
    path: Path
    started: str
    world: str
    fitness: str
    generations_done: int
    generations_planned: int
    best_fitness: float | None
    best_post_evaluated: bool
    status: str  # finished, interrupted, failed, running, or unreadable (then `problem` says why)
    problem: str = ""


def _generations_done(run_dir: Path) -> int:
    path = run_dir / "stats.csv"
    if not path.exists() and not path.is_symlink():
        return 0
    try:
        return max(sum(1 for _ in csv.reader(io.StringIO(read_text(path, "stats.csv"), newline=""))) - 1, 0)
    except csv.Error as exc:
        raise DseError(f"{path}: not a CSV file ({exc})") from None


def status(run_dir: Path, cfg: Config | None, done: int) -> str:
    """running (its lock is held), finished (every planned generation done), failed (it stopped for a
    reason other than an interruption, or left nothing to resume), else interrupted (resumable, also
    when it stopped before its first checkpoint)."""
    if is_running(run_dir):
        return "running"
    if cfg is not None and done >= cfg.num_generations + 1:
        return "finished"
    stops = [e for e in _events(run_dir) if e.get("event") in (Event.START, Event.RESUME, Event.STOP, Event.FINISH)]
    last = stops[-1] if stops else {}
    if last.get("event") == Event.STOP and last.get("reason") not in (None, "interrupted"):
        return "failed"
    if cfg is None:  # without its config.toml there is nothing to resume
        return "failed"
    return "interrupted"  # with or without a checkpoint: one stopped before its first resumes from config.toml


def info(run_dir: Path) -> RunInfo:
    """What the run is; a run whose files cannot be read is "unreadable", its problem one line (so that
    one damaged run never hides the others from dse runs)."""
    try:
        return _info(run_dir)
    except DseError as exc:
        return RunInfo(run_dir, start_time(run_dir), "?", "?", 0, 0, None, False, "unreadable", str(exc))


def _info(run_dir: Path) -> RunInfo:
    _events(run_dir)  # readable (status reads it only for an unfinished run)
    try:
        cfg: Config | None = cfgmod.from_mapping(cfgmod.read_toml(run_dir / "config.toml"), "")
    except DseError:
        cfg = None
    done = _generations_done(run_dir)
    entries = _hall_of_fame(run_dir)
    rank, note = best_rank(run_dir)
    best: float | None = None
    if entries and isinstance(entries[rank - 1], dict):
        value = post_eval_fitness(entries[rank - 1]) if note != "best" else entries[rank - 1].get("fitness")
        best = float(value) if isinstance(value, (int, float)) else None
    return RunInfo(run_dir, start_time(run_dir), cfg.world if cfg else "?", _fitness_name(cfg), done,
                   cfg.num_generations + 1 if cfg else 0, best, note != "best", status(run_dir, cfg, done))


def _fitness_name(cfg: Config | None) -> str:
    if cfg is None:
        return "?"
    if cfg.fitness:
        return cfg.fitness
    from ..template import load_template

    try:
        return load_template(cfg.file_template or None).fitness
    except DseError:
        return "?"


def to_resume(num_generations: int | None, root: Path = RUNS) -> Path:
    """The run `dse evolve --resume` with no directory continues: the latest, unless it finished (and
    num_generations, when given, does not extend it)."""
    run, how = latest(root)
    if run is None:
        raise NothingToUse(f"evolve --resume: nothing to resume: {how}; give the run directory (dse evolve "
                           "--resume RUN_DIR), or start a run with dse evolve")
    i = info(run)
    if i.status == "finished" and (num_generations is None or num_generations + 1 <= i.generations_planned):
        raise DseError(f"evolve --resume: {how} finished ({i.generations_done} of {i.generations_planned} "
                       f"generations); extend it with --resume --num-generations N (N > "
                       f"{i.generations_planned - 1}), or start a new run with dse evolve")
    return run

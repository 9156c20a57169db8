"""runrepeat: run commands once per variation of their options (the original's tools/runrepeat.py).

templates/rr.toml documents the rr.toml format (every key with its default), the run semantics and the
logs folder: ``<run name>_cmd<i>.log`` per command and run, and ``summary.json``.
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import signal
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from .. import proctree
from ..config import read_toml
from ..errors import ConfigError, closest
from ..storage import atomic_write_text

TIMES = {"time_poll_procs": 5.0, "time_sleep_runs": 5.0, "time_wait_cmd": 5.0, "time_wait_kill": 3.0}
DEFAULT_WILDCARDS: dict[str, dict[str, str]] = {
    "input": {"card": "[INPUT]"},
    "output": {"card": "[OUTPUT]"},
    "options": {"card": "[OPTIONS]", "pre": "--", "op": " ", "post": ""},
}
WILDCARD_KEYS = ("card", "pre", "op", "post")
SUMMARY = "summary.json"


@dataclass(frozen=True)
class Wildcard:
    name: str
    card: str
    options: bool  # an options wildcard (declares pre/op/post): its value is a table of option = value
    pre: str = ""
    op: str = ""
    post: str = ""


@dataclass(frozen=True)
class RunBlock:
    cmds: list[list[str]]
    variations: list[list[dict[str, Any]]]


@dataclass(frozen=True)
class Spec:
    path: Path
    time_poll_procs: float
    time_sleep_runs: float
    time_wait_cmd: float
    time_wait_kill: float
    wildcards: dict[str, Wildcard]
    runs: list[RunBlock]


@dataclass(frozen=True)
class Run:
    index: int
    name: str
    cmds: list[list[str]]


# --- loading and validation


def table(value: Any, where: str, known: tuple[str, ...], hint: str) -> dict[str, Any]:
    """`value` as a table whose keys are all `known`; else a ConfigError naming `where` and the key."""
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: expected a table; {hint}")
    for k in value:
        if k not in known:
            raise ConfigError(f"{where}: unknown key '{k}'{closest(k, known)}; known: {', '.join(known)}")
    return value


def load(path: Path) -> Spec:
    """Read and check an rr.toml; every error names the key and the fix."""
    path = Path(path)
    data = table(read_toml(path), f"{path}", ("parameters", "runs"), "see templates/rr.toml")
    params = table(data.get("parameters", {}), f"{path}: parameters", (*TIMES, "wildcards"),
                    "e.g. [parameters] time_wait_cmd = 5.0")
    times: dict[str, float] = {}
    for name, default in TIMES.items():
        value = params.get(name, default)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise ConfigError(f"{path}: parameters.{name}: expected a number of seconds, e.g. {name} = {default}")
        if value < 0 or (name == "time_poll_procs" and value == 0):
            bound = "> 0" if name == "time_poll_procs" else ">= 0"
            raise ConfigError(f"{path}: parameters.{name}: {value} must be {bound} seconds, e.g. {name} = {default}")
        times[name] = float(value)
    declared = params.get("wildcards", {})
    if not isinstance(declared, dict):
        raise ConfigError(f'{path}: parameters.wildcards: expected a table, e.g. input = {{ card = "[INPUT]" }}')
    wildcards: dict[str, Wildcard] = {}
    for name in [*DEFAULT_WILDCARDS, *(n for n in declared if n not in DEFAULT_WILDCARDS)]:
        where = f"{path}: parameters.wildcards.{name}"
        hint = f'e.g. {name} = {{ card = "[{name.upper()}]" }}'
        entry = {**DEFAULT_WILDCARDS.get(name, {}), **table(declared.get(name, {}), where, WILDCARD_KEYS, hint)}
        for k, v in entry.items():
            if not isinstance(v, str):
                raise ConfigError(f"{where}.{k}: expected a string, e.g. {k} = {DEFAULT_WILDCARDS['options'][k]!r}")
        if not entry.get("card"):
            raise ConfigError(f'{where}.card: missing or empty; set e.g. card = "[{name.upper()}]"')
        wildcards[name] = Wildcard(name, entry["card"], any(k in entry for k in ("pre", "op", "post")),
                                   entry.get("pre", ""), entry.get("op", ""), entry.get("post", ""))
    runs = data.get("runs")
    if not isinstance(runs, list) or not runs:
        raise ConfigError(f"{path}: runs: missing or not an array of tables; add a [[runs]] with cmds = [[...]]")
    return Spec(path, wildcards=wildcards, runs=[_run_block(path, i, r, wildcards) for i, r in enumerate(runs)],
                **times)


MAX_RUNS = 100_000


def _grid(where: str, grid: Any, wildcards: dict[str, Wildcard]) -> list[list[dict[str, Any]]]:
    """The cartesian product of a grid table ({ options = { seed = [1, 2], fitness = ["gate", "driver"] },
    input = ["a.json", "b.json"] }) as variations, the last list varying fastest."""
    import itertools

    hint = 'e.g. grid = { options = { seed = [1, 2, 3], fitness = ["gate", "driver"] } }'
    grid = table(grid, where, tuple(wildcards), hint)
    axes: list[tuple[str, str | None, list[Any]]] = []  # (wildcard, option or None, values)
    for name, value in grid.items():
        items = table(value, f"{where}.{name}", tuple(value) if isinstance(value, dict) else (), hint).items() \
            if wildcards[name].options else [(None, value)]
        for opt, values in items:
            key = f"{where}.{name}" + (f".{opt}" if opt else "")
            if not isinstance(values, list) or not values:
                raise ConfigError(f"{key}: expected a non-empty list of values to combine; {hint}")
            for v in values:
                _check_value(f"{where}.{name}", wildcards[name], {opt: v} if opt else v)
            axes.append((name, opt, values))
    size = math.prod(len(v) for *_, v in axes)
    if size > MAX_RUNS:
        raise ConfigError(f"{where}: {size} combinations is more than {MAX_RUNS}; split the grid")
    out = []
    for combo in itertools.product(*(v for *_, v in axes)):
        entry: dict[str, Any] = {}
        for (name, opt, _), v in zip(axes, combo):
            if opt is None:
                entry[name] = v
            else:
                entry.setdefault(name, {})[opt] = v
        out.append([entry])
    return out


# complexity over 10: one rr.toml block: one check per key, each a one-line message
def _run_block(path: Path, i: int, run: Any, wildcards: dict[str, Wildcard]) -> RunBlock:  # noqa: C901
    where = f"{path}: runs[{i}]"
    run = table(run, where, ("cmds", "variations", "grid"), 'e.g. [[runs]] cmds = [["dse", "evolve", "[OPTIONS]"]]')
    cmds = run.get("cmds")
    if not isinstance(cmds, list) or not cmds:
        what = "missing" if cmds is None else "expected a non-empty list of commands"
        raise ConfigError(f'{where}.cmds: {what}; e.g. cmds = [["dse", "evolve", "[OPTIONS]"]]')
    for j, cmd in enumerate(cmds):
        if not isinstance(cmd, list) or not cmd or not all(isinstance(a, str) for a in cmd):
            raise ConfigError(f'{where}.cmds[{j}]: expected a non-empty list of strings, e.g. ["dse", "evolve"]')
    variations = run.get("variations", [[]])
    if not isinstance(variations, list) or not variations:
        raise ConfigError(f"{where}.variations: expected a non-empty list of variations (lists of tables); "
                          "leave it out for one run of the commands as written")
    used = {w.name for w in wildcards.values() if not w.options and any(w.card in a for c in cmds for a in c)}
    for j, variation in enumerate(variations):
        if not isinstance(variation, list):
            raise ConfigError(f"{where}.variations[{j}]: expected a list of tables, e.g. "
                              "[ { options = { world = \"arena_gate\" } } ]")
    if "grid" in run:  # every variation with every combination of the grid (a grid alone: variations [[]])
        grid = _grid(f"{where}.grid", run["grid"], wildcards)
        variations = [v + g for v in variations for g in grid]
    for j, variation in enumerate(variations):
        vw = f"{where}.variations[{j}]"
        for k, entry in enumerate(variation):
            table(entry, f"{vw}[{k}]", tuple(wildcards), 'e.g. { options = { world = "arena_gate" } }')
            for name, value in entry.items():
                _check_value(f"{vw}[{k}].{name}", wildcards[name], value)
        missing = sorted(used - {n for e in variation for n in e})
        if missing:
            raise ConfigError(f"{vw}: the commands use {wildcards[missing[0]].card} but no {missing[0]} is given; "
                              f"add {{ {missing[0]} = \"...\" }} to the variation")
    return RunBlock(cmds, variations)


def _check_value(where: str, w: Wildcard, value: Any) -> None:
    if not w.options and (not isinstance(value, (str, int, float)) or isinstance(value, bool)):
        raise ConfigError(f'{where}: expected a string or number, e.g. {w.name} = "file.json"')
    if w.options and not isinstance(value, dict):
        raise ConfigError(f'{where}: expected a table of option = value, e.g. {w.name} = {{ world = "arena_gate" }}')
    for opt, v in value.items() if w.options else ():
        if not isinstance(v, (str, int, float)):
            raise ConfigError(f"{where}.{opt}: expected a string, number or boolean, e.g. {opt} = 2")


# --- expansion (pure)


def _text(value: Any) -> str:
    return ("true" if value else "false") if isinstance(value, bool) else str(value)


def _option_args(w: Wildcard, opts: dict[str, Any]) -> list[list[str]]:
    """Each option's arguments: dse style (op is whitespace) ['--num-worlds', '2'] / ['--no-noise'], else ['k:=v']."""
    dse = w.op != "" and w.op.isspace()
    out = []
    for name, value in opts.items():
        if dse:
            name = name.replace("_", "-")
            if isinstance(value, bool):
                out.append([f"{w.pre}{'' if value else 'no-'}{name}{w.post}"])
            else:
                out.append([f"{w.pre}{name}", f"{_text(value)}{w.post}"])
        else:
            out.append([f"{w.pre}{name}{w.op}{_text(value)}{w.post}"])
    return out


def _substitute(cmd: list[str], wildcards: dict[str, Wildcard], values: dict[str, Any]) -> list[str]:
    by_card = {w.card: w for w in wildcards.values()}
    pattern = re.compile("|".join(re.escape(c) for c in sorted(by_card, key=len, reverse=True)))

    def text(w: Wildcard) -> str:
        if w.options:
            return " ".join(w.op.join(parts) for parts in _option_args(w, values.get(w.name, {})))
        return _text(values.get(w.name, w.card))

    out: list[str] = []
    for arg in cmd:
        w = by_card.get(arg)
        if w is not None and w.options:
            out.extend(a for parts in _option_args(w, values.get(w.name, {})) for a in parts)
        else:
            out.append(pattern.sub(lambda m: text(by_card[m.group(0)]), arg))
    return out


def _slug(values: dict[str, Any], wildcards: dict[str, Wildcard]) -> str:
    items = []
    for name, value in values.items():
        pairs = value.items() if wildcards[name].options else [(name, value)]
        items += [re.sub(r"[^A-Za-z0-9._-]+", "-", f"{k}-{_text(v)}") for k, v in pairs]
    slug = ""
    for item in items:  # whole items, up to 40 characters
        if len(slug) + len(item) + 1 > 41:
            break
        slug += "_" + item
    return slug[1:]


def expand(spec: Spec) -> list[Run]:
    """Every variation of every [[runs]] block as one Run, its cards replaced; runs are numbered run000, ..."""
    out: list[Run] = []
    for block in spec.runs:
        for variation in block.variations:
            values: dict[str, Any] = {}
            for entry in variation:
                for name, value in entry.items():
                    values[name] = {**values.get(name, {}), **value} if spec.wildcards[name].options else value
            slug = _slug(values, spec.wildcards)
            name = f"run{len(out):03d}" + (f"_{slug}" if slug else "")
            out.append(Run(len(out), name, [_substitute(c, spec.wildcards, values) for c in block.cmds]))
    return out


# --- running


def _killpg(proc: subprocess.Popen, sig: int) -> bool:
    """Send `sig` (0: only check) to the process group of `proc`; False when the group is gone."""
    proc.poll()  # reap the leader, so that a zombie leader does not count
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def stop_groups(procs: list[subprocess.Popen], wait_kill: float, tracked: dict[int, int]) -> None:
    """SIGINT every process group, SIGKILL what is left after `wait_kill` s, reap the leaders. A
    descendant that ended after its parent is re-parented to us when we are a child subreaper (dse
    runrepeat is): it is reaped while we wait, or its zombie would keep its group alive to the deadline."""
    for p in procs:
        _killpg(p, signal.SIGINT)
    deadline = time.monotonic() + wait_kill
    while time.monotonic() < deadline and any(_killpg(p, 0) for p in procs):
        proctree.reap(tracked)
        time.sleep(min(0.02, max(0.0, deadline - time.monotonic())))
    for p in procs:
        _killpg(p, signal.SIGKILL)
    for p in procs:
        p.wait()


def run_dir_of(cmd: list[str], log: Path) -> str | None:
    """The dse run directory a command wrote: its --run-dir DIR or --resume DIR, else the last line of
    its log when that names a run directory (dse evolve prints it last); None when it wrote none."""
    for i, arg in enumerate(cmd):
        if arg.startswith("--run-dir="):
            return arg.split("=", 1)[1]
        if arg in ("--run-dir", "--resume") and i + 1 < len(cmd) and not cmd[i + 1].startswith("-"):
            return cmd[i + 1]
    try:
        lines = log.read_text(errors="replace").strip().splitlines()
    except OSError:
        return None
    last = lines[-1].strip() if len(lines) > 1 else ""
    return last if last and (Path(last) / "config.toml").is_file() else None


def _execute(spec: Spec, run: Run, dir_logs: Path, stop: threading.Event, echo: Callable[[str], None]) -> dict:
    logs = [dir_logs / f"{run.name}_cmd{i}.log" for i in range(len(run.cmds))]
    entry: dict[str, Any] = {"index": run.index, "name": run.name, "cmds": run.cmds, "logs": [str(p) for p in logs],
                             "pids": [], "exit_codes": [None] * len(run.cmds), "start": round(time.time(), 3)}
    echo(f"{run.name}: starting {len(run.cmds)} command(s)")
    procs: list[subprocess.Popen] = []
    tracked: dict[int, int] = {}
    error = None
    last: int | None = None
    try:
        for i, (cmd, log) in enumerate(zip(run.cmds, logs, strict=True)):
            if i and stop.wait(spec.time_wait_cmd):
                break
            with log.open("wb") as fh:
                fh.write(f"$ {shlex.join(cmd)}\n".encode())
                fh.flush()
                try:
                    procs.append(subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                                                  start_new_session=True))
                except OSError as exc:
                    error = f"cmd{i}: cannot start {cmd[0]!r}: {exc.strerror or exc}"
                    fh.write(f"runrepeat: {error}\n".encode())
                    break
        if len(procs) == len(run.cmds):
            while (last := procs[-1].poll()) is None:
                tracked |= proctree.descendants({p.pid for p in procs})
                if stop.wait(spec.time_poll_procs):
                    break
    finally:
        tracked |= proctree.descendants({p.pid for p in procs})
        stop_groups(procs, spec.time_wait_kill, tracked)
        tracked = {pid: t for pid, t in tracked.items() if pid not in {p.pid for p in procs}}
        proctree.end(tracked, spec.time_wait_kill)  # descendants that left their command's process group
    end = round(time.time(), 3)
    entry["exit_codes"][:len(procs)] = [p.returncode for p in procs]
    status = "failed" if error else "interrupted" if last is None else "ok" if last == 0 else "failed"
    entry.update(pids=[p.pid for p in procs], end=end, duration=round(end - entry["start"], 3), status=status,
                 error=error, run_dirs=[run_dir_of(c, log) for c, log in zip(run.cmds, logs)])
    echo(f"{run.name}: {status} after {entry['duration']:.1f} s (exit codes {entry['exit_codes']})"
         + (f": {error}" if error else ""))
    return entry


def _read_summary(path: Path) -> dict[str, dict]:
    if not path.exists():
        return {}
    try:
        return {e["name"]: e for e in json.loads(path.read_text(encoding="utf-8"))}
    except (OSError, ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"{path}: not a runrepeat summary ({exc}); delete it or pass force") from None


def _already_done(runs: list[Run], summary_path: Path, force: bool) -> tuple[dict[str, dict], set[str]]:
    """summary.json's entries (none when `force` and it cannot be read) and the runs in it that ended ok
    with the same commands: those are skipped unless `force`."""
    try:
        old = _read_summary(summary_path)
    except ConfigError:
        if not force:
            raise
        old = {}
    done = set() if force else {r.name for r in runs if old.get(r.name, {}).get("status") == "ok"
                                and old[r.name].get("cmds") == r.cmds}
    return old, done


def _dry_run(runs: list[Run], done: set[str], echo: Callable[[str], None]) -> list[dict]:
    """--dry-run: each run's commands, said, and whether it would run."""
    for r in runs:
        echo(f"{r.name}:" + (" (ok in summary.json: skipped)" if r.name in done else ""))
        for cmd in r.cmds:
            echo(f"  {shlex.join(cmd)}")
    return [{"name": r.name, "cmds": r.cmds, "status": "skip" if r.name in done else "run"} for r in runs]


# complexity over 10: runs, their kill and their summaries together: the order is the behaviour
def run_all(spec: Spec, runs: list[Run], dir_logs: Path, *, force: bool = False, parallel: int = 1,  # noqa: C901
            dry_run: bool = False, echo: Callable[[str], None] = print, orphans: bool = False) -> list[dict]:
    """Run `runs` (skipping those ok in dir_logs/summary.json unless `force`), up to `parallel` at once.

    Returns the summary entries of `runs` (skipped ones as recorded); summary.json is rewritten after every run.
    On KeyboardInterrupt the running commands' process groups are stopped, the summary written, and it re-raised.
    With `orphans` (the caller is a child subreaper), every descendant left once no run is running is
    ended too: those that escaped before they were seen; never a process that was already the caller's
    before the runs began (run in-process, as by a test, the host's own children: multiprocessing's
    resource tracker was killed so).
    """
    if parallel < 1:
        raise ConfigError(f"parallel: {parallel} must be >= 1")
    dir_logs = Path(dir_logs)
    summary_path = dir_logs / SUMMARY
    old, done = _already_done(runs, summary_path, force)
    if dry_run:
        return _dry_run(runs, done, echo)
    dir_logs.mkdir(parents=True, exist_ok=True)
    merged = dict(old)
    for name in sorted(done):
        echo(f"{name}: ok in {summary_path}: skipped (force reruns it)")
    queue = deque(r for r in runs if r.name not in done)
    theirs = proctree.descendants({os.getpid()}) if orphans else {}  # pid -> start: not the runs' to end
    lock = threading.Lock()
    stop = threading.Event()
    active = [0]  # runs in progress

    def record(entry: dict) -> None:
        with lock:
            merged[entry["name"]] = entry
            atomic_write_text(summary_path, json.dumps(list(merged.values()), indent=1) + "\n")

    def worker(finished: threading.Event) -> None:
        try:
            while not stop.is_set():
                with lock:
                    if not queue:
                        return
                    run = queue.popleft()
                    active[0] += 1
                try:
                    record(_execute(spec, run, dir_logs, stop, echo))
                finally:
                    with lock:
                        active[0] -= 1
                        if orphans and not active[0]:
                            left = proctree.descendants({os.getpid()})
                            proctree.end({p: t for p, t in left.items() if theirs.get(p) != t}, spec.time_wait_kill)
                if queue and stop.wait(spec.time_sleep_runs):
                    return
        finally:
            finished.set()

    # Events, not Thread.join: a join interrupted by Ctrl-C may later return before the thread ended (3.11).
    finished = [threading.Event() for _ in range(min(parallel, len(queue)))]
    for ev in finished:
        threading.Thread(target=worker, args=(ev,), daemon=True).start()
    try:
        for ev in finished:
            while not ev.wait(0.05):
                pass
    except KeyboardInterrupt:
        stop.set()
        for ev in finished:
            ev.wait()
        echo("runrepeat: interrupted; the running commands were stopped")
        raise
    return [merged[r.name] for r in runs if r.name in merged]


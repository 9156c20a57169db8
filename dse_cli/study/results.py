"""results.csv of a study: one row per run, read from its run directory (the truth).

Columns: condition, seed, run_dir, status (finished, interrupted, failed, running, missing),
generations_done (stats.csv rows: generation 0 and num_generations more when finished),
num_evaluations (the budget spent: stats.csv's evaluations summed), the
run's final best (the hall-of-fame entry with the best fresh-seed mean in the study's first
physics; ties: the better rank) as rank, uid and fitness_run (its in-run mean), per physics P of
the study fitness_post_P, std_post_P (population std), median_post_P and num_post_P, and the mean of
each fitness component (the objectives: distance_post_P, collision_time_post_P, ...), then wall_s:
the run's wall time, summed over its sessions (events.jsonl, start or resume to stop or finish).
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import math
import statistics
from pathlib import Path
from typing import Any

from .. import reading
from ..errors import DseError
from ..records import Event
from ..run import runs as runsmod
from ..storage import atomic_write_text, csv_text
from .jobs import Job
from .spec import Study


def _best(entries: list[dict[str, Any]], physics: str) -> tuple[int, dict[str, Any]] | None:
    scored = []
    for rank, e in enumerate(entries, 1):
        pe = e.get("post_eval", {}).get(physics) if isinstance(e.get("post_eval"), dict) else None
        if isinstance(pe, dict) and pe.get("num_evals") and isinstance(pe.get("fitness"), (int, float)) \
                and not math.isnan(pe["fitness"]):
            scored.append((pe["fitness"], -rank, rank, e))
    if not scored:
        return None
    _, _, rank, e = max(scored, key=lambda t: (t[0], t[1]))
    return rank, e


def wall_s(run_dir: Path) -> float:
    """Seconds between each start/resume event and the next stop/finish event of events.jsonl, summed."""
    total, began = 0.0, None
    try:
        lines = reading.read_text(run_dir / "events.jsonl", "events").splitlines()
    except DseError:
        return math.nan
    for line in lines:
        try:
            e = json.loads(line)
            t = dt.datetime.fromisoformat(e["time"]).timestamp()
        except (ValueError, KeyError, TypeError):
            continue
        if e.get("event") in (Event.START, Event.RESUME):
            began = t
        elif e.get("event") in (Event.STOP, Event.FINISH) and began is not None:
            total, began = total + t - began, None
    return round(total, 3)


def _stats(run_dir: Path) -> tuple[int, int]:
    try:
        rows = list(csv.DictReader(io.StringIO(reading.read_text(run_dir / "stats.csv", "stats"), newline="")))
    except (DseError, csv.Error):
        return 0, 0
    return len(rows), sum(int(r.get("evaluations") or 0) for r in rows)


def run_row(study: Study, job: Job) -> dict[str, Any]:
    rd = job.run_dir
    row: dict[str, Any] = {"condition": job.condition, "seed": job.seed, "run_dir": str(rd)}
    if not (rd / "config.toml").is_file():
        return row | {"status": "missing"}
    info = runsmod.info(rd)
    gens, evals = _stats(rd)
    row |= {"status": info.status, "generations_done": gens, "num_evaluations": evals}
    try:
        entries = reading.read_json(rd / "hall_of_fame.json", "hall of fame")["individuals"]
    except (DseError, KeyError, TypeError):
        entries = []
    found = _best(entries, study.post_eval.physics[0])
    if found is not None:
        rank, e = found
        row |= {"rank": rank, "uid": e["uid"], "fitness_run": e["fitness"]}
        for ph in study.post_eval.physics:
            pe = e["post_eval"].get(ph, {})
            samples = [float(x) for x in pe.get("samples", [])]
            row |= {f"fitness_post_{ph}": pe.get("fitness", math.nan), f"std_post_{ph}": pe.get("std", math.nan),
                    f"median_post_{ph}": statistics.median(samples) if samples else math.nan,
                    f"num_post_{ph}": pe.get("num_evals", 0)}
            row |= {f"{k}_post_{ph}": v for k, v in pe.get("components", {}).items()}
    return row | {"wall_s": wall_s(rd)}


def collect(study: Study, jobs: list[Job]) -> list[dict[str, Any]]:
    return [run_row(study, j) for j in jobs]


def header(rows: list[dict[str, Any]]) -> list[str]:
    """The columns of all rows in order of first appearance, wall_s last."""
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols and k != "wall_s"]
    return cols + ["wall_s"]


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(round(v, 6))
    return v


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    cols = header(rows)
    atomic_write_text(path, csv_text(cols, ([_cell(r.get(c, "")) for c in cols] for r in rows)))


def values(rows: list[dict[str, Any]], condition: str, physics: str) -> list[float]:
    """The post-evaluation means of a condition's post-evaluated runs."""
    out = []
    for r in rows:
        v = r.get(f"fitness_post_{physics}")
        if r["condition"] == condition and isinstance(v, (int, float)) and not math.isnan(v) \
                and r.get(f"num_post_{physics}"):
            out.append(float(v))
    return out

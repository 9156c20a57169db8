"""Post-evaluation: a run's hall of fame evaluated again on fresh seeds, in the run's physics and
optionally in another one (the reality gap).

The fresh seeds come from their own stream, ``SeedSequence([seed, uid, k], spawn_key=(2,))``, while
every evaluation of the run used ``SeedSequence([run seed, uid, index])``: different streams, so the
seeds are disjoint (and checked against the individual's own in-run seeds). ``seed`` is the run seed
unless given.

Files in the run directory, each written atomically:

* ``post_eval.json`` (version 2): every post-evaluation result, keyed by physics, seed, uid and k, as
  ``[fitness or null, components, status]`` (status DONE, FAIL, TIMEOUT or CRASH; a version 1 file,
  dse 0.3's, simulation model 2, is refused with one line: its results are another physics'); what is
  there is not evaluated again, so a post-evaluation that was stopped resumes where it stopped, and
  running it twice changes nothing.
* ``post_eval.csv``: one row per hall-of-fame individual (in its order): ``rank, uid, fitness_run,
  num_evals_run`` (the in-run mean and evaluations), ``fitness_post, std_post, num_post`` (fresh seeds,
  the run's physics: the DONE ones), ``num_fail_post, num_timeout_post, num_crash_post`` (the others, by
  status) and the mean of each fitness component (``distance_post``, ``gate_passes_post``, ...); per
  extra physics P the same with the suffix ``_P`` and ``gap_P = fitness_post_P - fitness_post``.
* ``hall_of_fame.json``: each entry gains ``post_eval``: per physics its fitness, std, num_evals,
  failures (and ``statuses``: how many ended FAIL, TIMEOUT, CRASH), samples and component means, and
  the seed.
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path
from typing import Any, Callable, Protocol

from ..config import Config
from ..errors import DseError
from ..reading import read_json
from ..records import CRASH, DONE, FAIL, TIMEOUT, EvalRequest, EvalResult
from ..seeds import derive_seed
from ..storage import atomic_write_text, csv_text

FORMAT, VERSION = "dse-post-eval", 2
POST_STREAM = 2  # SeedSequence spawn_key of the post-evaluation seeds (the run's evaluations use none)


class Evaluator(Protocol):
    def evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]: ...


def post_seed(seed: int, uid: int, k: int) -> int:
    """The seed of post-evaluation k of individual uid."""
    import numpy as np

    ss = np.random.SeedSequence([seed, uid, k], spawn_key=(POST_STREAM,))
    return int(ss.generate_state(1, np.uint64)[0] >> 1)


def fresh_seeds(run_seed: int, seed: int, uid: int, num_evals: int, repeats: int) -> list[int]:
    """`repeats` post-evaluation seeds of uid, none of them a seed of its in-run evaluations."""
    used = {derive_seed(run_seed, uid, i) for i in range(num_evals)}
    out: list[int] = []
    k = 0
    while len(out) < repeats:
        s = post_seed(seed, uid, k)
        if s not in used:
            out.append(s)
        k += 1
    return out


def read_hall_of_fame(run_dir: Path) -> dict[str, Any]:
    path = run_dir / "hall_of_fame.json"
    if not path.exists() and not path.is_symlink():
        raise DseError(f"{run_dir}: no hall_of_fame.json; post-eval needs a run directory written by dse evolve")
    data = read_json(path, "hall of fame")
    try:
        entries = data["individuals"]
        for e in entries:
            _ = (int(e["uid"]), float(e["fitness"]), int(e["num_evals"]), e["genome"]["states"])
    except (ValueError, KeyError, TypeError) as exc:
        raise DseError(f"{path}: not a dse hall of fame ({exc}); rewrite it with dse evolve --resume") from None
    return data


class Store:
    """post_eval.json: results by "physics/seed" -> uid -> [fitness or null, components, status] per k."""

    def __init__(self, run_dir: Path):
        self.path = run_dir / "post_eval.json"
        self.data: dict[str, Any] = {"format": FORMAT, "version": VERSION, "results": {}}
        if self.path.exists() or self.path.is_symlink():
            try:
                data = read_json(self.path, "post_eval.json")
            except DseError as exc:
                raise DseError(f"{exc}; delete it to post-evaluate afresh") from None
            try:
                if isinstance(data, dict) and data.get("format") == FORMAT and data.get("version") == 1:
                    raise DseError(f"{self.path}: written by dse 0.3 (simulation model 2), whose results cannot be "
                                   "mixed with this dse's; delete it to post-evaluate afresh")
                if data.get("format") != FORMAT or data.get("version") != VERSION or \
                        not isinstance(data.get("results"), dict):
                    raise ValueError(f'expected "format": "{FORMAT}", "version": {VERSION}')
            except (ValueError, AttributeError, TypeError) as exc:
                raise DseError(f"{self.path}: cannot be read ({exc}); delete it to post-evaluate afresh") from None
            self.data = data | {"version": VERSION}

    def results(self, physics: str, seed: int, uid: int) -> list[Any]:
        return self.data["results"].setdefault(f"{physics}/{seed}", {}).setdefault(str(uid), [])

    def save(self) -> None:
        atomic_write_text(self.path, json.dumps(self.data, indent=1, sort_keys=True) + "\n", make_dirs=False)


def _summary(results: list[Any]) -> dict[str, Any]:
    values = [r[0] for r in results if r[0] is not None]
    comps: dict[str, list[float]] = {}
    for r in results:
        if r[0] is not None:
            for name, v in r[1].items():
                comps.setdefault(name, []).append(v)
    statuses = {str(st): sum(1 for r in results if r[0] is None and r[2] == st) for st in (FAIL, TIMEOUT, CRASH)}
    return {"fitness": statistics.fmean(values) if values else math.nan,
            "std": statistics.pstdev(values) if values else math.nan, "num_evals": len(values),
            "failures": len(results) - len(values), "statuses": statuses, "samples": values,
            "components": {k: statistics.fmean(v) for k, v in sorted(comps.items())}}


def post_evaluate(run_dir: Path, cfg: Config, physics: list[str], repeats: int | dict[str, int], seed: int | None,
                  evaluator_for: Callable[[str], Evaluator], chunk: int = 16,
                  on_progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Post-evaluate the hall of fame of run_dir in each physics (the first is the run's) and write
    post_eval.json, post_eval.csv and hall_of_fame.json; returns the CSV rows as dicts.
    evaluator_for(physics) gives the evaluator (world processes) of that physics; a "physics" may also be
    a ros2 robot ("ros2_NAME"), with repeats of its own (repeats as a dict by physics)."""
    seed = cfg.seed if seed is None else seed
    repeats_of = repeats if isinstance(repeats, dict) else {ph: repeats for ph in physics}
    hof = read_hall_of_fame(run_dir)
    entries = hof["individuals"]
    store = Store(run_dir)
    bots = cfg.num_bots if cfg.eval_mode == "swarm" else 1
    todo: dict[str, list[tuple[EvalRequest, list[Any]]]] = {}
    for ph in physics:
        for e in entries:
            got = store.results(ph, seed, e["uid"])
            seeds = fresh_seeds(cfg.seed, seed, e["uid"], e["num_evals"], repeats_of[ph])
            todo.setdefault(ph, []).extend(
                (EvalRequest(e["uid"], e["genome"], seeds[k], k, bots), got) for k in range(len(got), repeats_of[ph]))
    total, done = sum(len(v) for v in todo.values()), 0
    for ph, jobs in todo.items():
        if not jobs:
            continue
        evaluator = evaluator_for(ph)
        for at in range(0, len(jobs), chunk):
            part = jobs[at:at + chunk]
            for (_, got), r in zip(part, evaluator.evaluate([q for q, _ in part])):
                ok = r.status == DONE and not math.isnan(r.fitness)
                got.append([float(r.fitness) if ok else None, {k: float(v) for k, v in r.components.items()},
                            str(r.status) if r.status != DONE or ok else str(FAIL)])
            store.save()
            done += len(part)
            if on_progress:
                on_progress(done, total)
    rows = []
    for rank, e in enumerate(entries, 1):
        summaries = {ph: _summary(store.results(ph, seed, e["uid"])[:repeats_of[ph]]) for ph in physics}
        e["post_eval"] = {"seed": seed, **summaries}
        rows.append(_row(rank, e, physics, summaries))
    atomic_write_text(run_dir / "hall_of_fame.json", json.dumps(hof, indent=1) + "\n", make_dirs=False)
    header = list(dict.fromkeys(k for r in rows for k in r))
    atomic_write_text(run_dir / "post_eval.csv", csv_text(header, ([r.get(h, "") for h in header] for r in rows)),
                      make_dirs=False)
    return rows


def _row(rank: int, e: dict[str, Any], physics: list[str], summaries: dict[str, dict[str, Any]]) -> dict[str, Any]:
    row: dict[str, Any] = {"rank": rank, "uid": e["uid"], "fitness_run": e["fitness"], "num_evals_run": e["num_evals"]}
    for i, ph in enumerate(physics):
        s, suffix = summaries[ph], "" if i == 0 else f"_{ph}"
        row |= {f"fitness_post{suffix}": s["fitness"], f"std_post{suffix}": s["std"],
                f"num_post{suffix}": s["num_evals"]}
        row |= {f"num_{st.lower()}_post{suffix}": n for st, n in s["statuses"].items()}
        row |= {f"{k}_post{suffix}": v for k, v in s["components"].items()}
        if i:
            row[f"gap_{ph}"] = s["fitness"] - summaries[physics[0]]["fitness"]
    return row


def best(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The best post-evaluated individual (highest fresh-seed mean; ties: the better hall-of-fame rank)."""
    valid = [r for r in rows if r["num_post"] > 0]
    return max(valid, key=lambda r: (r["fitness_post"], -r["rank"])) if valid else None


def physics_list(cfg: Config, extra: str | None) -> list[str]:
    """The run's physics first, then the extra one (default: the run's post_eval_physics) when different."""
    extra = cfg.post_eval_physics if extra is None else extra
    return [cfg.physics] + ([extra] if extra and extra != cfg.physics else [])


def on_worlds(run_dir: Path, cfg: Config, physics: list[str], repeats: int | dict[str, int], seed: int | None = None,
              coordinator: Any = None, on_event: Callable[[dict[str, Any]], None] | None = None,
              on_progress: Callable[[int, int], None] | None = None,
              robots: dict[str, Callable[[], Any]] | None = None) -> list[dict[str, Any]]:
    """post_evaluate on world processes: `coordinator` (already running the run's physics) when given,
    and a coordinator of its own for every other physics, closed at the end; robots["ros2_NAME"]()
    opens the evaluator of a ros2 robot (dse_cli.ros2.target.RobotEvaluator)."""
    from ..backends.coordinator import Coordinator

    opened: list[Any] = []

    def evaluator_for(ph: str) -> Evaluator:
        if coordinator is not None and ph == cfg.physics:
            return coordinator  # type: ignore[no-any-return]
        if robots and ph in robots:
            opened.append(robots[ph]())
            return opened[-1]  # type: ignore[no-any-return]
        opened.append(Coordinator(cfg.replace(physics=ph), on_event=on_event))
        return opened[-1]  # type: ignore[no-any-return]

    chunk = max(8, 2 * cfg.num_worlds * cfg.num_bots)
    try:
        return post_evaluate(run_dir, cfg, physics, repeats, seed, evaluator_for, chunk, on_progress)
    finally:
        for c in reversed(opened):  # last opened first: each puts back the Ctrl-C handler it found
            c.close()

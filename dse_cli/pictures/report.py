"""`dse report RUN_DIR`: one self-contained HTML page for a run (its pictures embedded, and written
beside it as files): the settings, the stats plot, the best individual's FSM and behaviour, the hall
of fame, and the failures and restarts from events.jsonl."""

from __future__ import annotations

import base64
import html
import json
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable

from .. import config as cfgmod
from .. import reading
from ..errors import DseError
from ..records import COUNTED, EvalRequest, EvalResult, Event, Status
from ..storage import atomic_write_text
from . import representative


def html_img(path: Path) -> str:
    mime = "image/svg+xml" if path.suffix == ".svg" else "image/png"
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img src="data:{mime};base64,{data}" alt="{html.escape(path.name)}">'


def html_table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _events(run_dir: Path) -> list[dict[str, Any]]:
    path = run_dir / "events.jsonl"
    if not path.exists():
        return []
    out = []
    for line in reading.read_text(path, "events").splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def _front_section(run_dir: Path, out: Path, objectives: dict[str, str]) -> str:
    """The objectives (direction, hypervolume reference) and the picture of the Pareto front."""
    from .plots import plot_front

    hof = reading.read_json(run_dir / "hall_of_fame.json", "hall of fame")
    ref = hof.get("hv_reference") or []
    rows = [[n, "maximised" if d == "max" else "minimised", ref[k] if k < len(ref) else ""]
            for k, (n, d) in enumerate(objectives.items())]
    text = (f"<h2>Objectives and the Pareto front</h2><p>{len(hof['individuals'])} individuals on the front "
            "(the hall of fame below); stats.csv's hypervolume is measured against the reference point</p>"
            + html_table(["objective", "direction", "hypervolume reference"], rows))
    if 2 <= len(objectives) <= 3:
        text += html_img(plot_front(run_dir, out / "front.png"))
    return text


def _best_section(run_dir: Path, out: Path, cfg: Any, hof: list[dict[str, Any]], time_eval: float | None,
                  evaluate: Callable[[list[EvalRequest]], list[EvalResult]] | None, stats: Future[Path]) -> list[str]:
    """The best individual's parts of the page: its FSM drawn, its behaviour simulated and drawn (once
    `stats`, the stats plot drawn in another thread, is done: matplotlib draws in one thread at a time)."""
    from ..episodes.assembly import prepare
    from ..genome import genome_from_dict
    from .behaviour_plot import plot_behaviour, record
    from .plots import MissingDotError, plot_fsm

    if not hof:
        return []
    parts = []
    fresh = [e for e in hof if e.get("post_eval", {}).get(cfg.physics, {}).get("num_evals")]
    best = max(fresh, key=lambda e: e["post_eval"][cfg.physics]["fitness"]) if fresh else hof[0]
    prep = prepare(cfg.replace(num_worlds=1, time_eval=time_eval or cfg.time_eval,
                               num_bots=cfg.num_bots if cfg.layout == "shared" else 1))
    rank = hof.index(best) + 1
    genome = genome_from_dict(best["genome"], prep.template.spec, f"{run_dir}/hall_of_fame.json[rank {rank}]")
    title = f"best individual: uid {best['uid']} (rank {rank})"
    if fresh:
        pe = best["post_eval"][cfg.physics]
        title += (f", fresh-seed fitness {pe['fitness']:.3f} ± {pe['std']:.3f} on {pe['num_evals']} seeds "
                  f"(in-run {best['fitness']:.3f} over {best['num_evals']} evaluations)")
        task = representative.task_text(pe.get("components", {}), prep.world.gate is not None)
        title += f"; {task}" if task else ""
    else:
        title += f", in-run fitness {best['fitness']:.3f} over {best['num_evals']} evaluations (not post-evaluated)"
    same = cfg.layout == "isolated" and cfg.eval_mode == "individual" and time_eval in (None, cfg.time_eval)
    pick = representative.median_seed(run_dir, cfg.seed, best, cfg.physics) if same else None
    shown = (f"behaviour on fresh seed {pick[1] + 1} of {pick[3]}, the median one (fitness {pick[2]:.3f})" if pick
             else f"behaviour on the run seed {cfg.seed}")
    parts.append(f"<h2>The best individual</h2><p>{html.escape(title)}</p><p>{html.escape(shown)}"
                 f"{'; each gate pass is marked ★' if prep.world.gate is not None else ''}.</p>")
    try:
        parts.append(html_img(plot_fsm(genome, out / "best_fsm.png", title=f"uid {best['uid']}")))
    except MissingDotError as exc:
        parts.append(f"<p>(no FSM drawing: {html.escape(str(exc))})</p>")
    rec = record(prep, genome, cfg.seed, evaluate=evaluate if same else None,  # on the run's worlds: as here
                 seeds=[pick[0]] if pick else None)
    stats.result()
    label = f"uid {best['uid']} (rank {rank})" + (
        f", fresh-seed fitness {best['post_eval'][cfg.physics]['fitness']:.3f}; drawn: median seed {pick[1] + 1}/"
        f"{pick[3]}" if pick else "")
    parts.append(html_img(plot_behaviour(rec, out / "best_behaviour.png", title=label)))
    return parts


def write_report(run_dir: Path, time_eval: float | None = None,
                 evaluate: Callable[[list[EvalRequest]], list[EvalResult]] | None = None) -> Path:
    """Write RUN_DIR/report/index.html and its pictures; returns the HTML path. `evaluate`: where the
    best's behaviour is simulated (behaviour_plot.record), e.g. the run's own worlds."""
    from .plots import plot_stats

    run_dir = Path(run_dir)
    for name in ("config.toml", "stats.csv", "hall_of_fame.json"):
        if not (run_dir / name).is_file():
            raise DseError(f"{run_dir}: no {name}; dse report needs a run directory written by dse evolve")
    out = run_dir / "report"
    out.mkdir(exist_ok=True)
    cfg = cfgmod.from_mapping(cfgmod.read_toml(run_dir / "config.toml"), str(run_dir / "config.toml"))
    try:
        hof = reading.read_json(run_dir / "hall_of_fame.json", "hall of fame")["individuals"]
        for e in hof:
            _ = (e["uid"], e["fitness"], e["std"], e["num_evals"], e["birth"], e["age"], e["genome"]["states"],
                 e["genome"]["transitions"])
    except (ValueError, KeyError, TypeError) as exc:
        raise DseError(f"{run_dir}/hall_of_fame.json: not a dse hall of fame ({exc}); rewrite it with dse evolve "
                       "--resume") from None
    parts = [f"<h1>dse run {html.escape(run_dir.name)}</h1>"]
    # the stats plot (and matplotlib's import, ~1 s) in a thread, while this one draws the FSM (dot, a
    # subprocess) and waits for the best's behaviour to be simulated; the behaviour plot (matplotlib
    # again) waits for it, so only one thread draws with matplotlib at a time
    with ThreadPoolExecutor(1, thread_name_prefix="dse-report") as pool:
        stats = pool.submit(plot_stats, [run_dir], out / "stats.png")
        behaviour = _best_section(run_dir, out, cfg, hof, time_eval, evaluate, stats)
        parts.append("<h2>Fitness over generations</h2>" + html_img(stats.result()))
    objectives = reading.read_json(run_dir / "hall_of_fame.json", "hall of fame").get("objectives")
    if isinstance(objectives, dict) and objectives and hof:
        parts.append(_front_section(run_dir, out, objectives))
    parts += behaviour
    parts.append(_hall_of_fame_section(hof, cfg, objectives))
    parts.append(_failures_section(run_dir))
    settings = [[k, v] for k, v in sorted(cfgmod.config_items(cfg))]
    parts.append("<h2>Settings</h2>" + html_table(["key", "value"], settings))
    versions = run_dir / "versions.json"
    if versions.is_file():
        parts.append("<h2>Versions</h2><pre>" + html.escape(reading.read_text(versions, "versions")) + "</pre>")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;"
             "text-align:right}th{background:#eee}img{max-width:100%;display:block;margin:1em 0}")
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>dse run {html.escape(run_dir.name)}"
            f"</title><style>{style}</style></head><body>{''.join(parts)}</body></html>\n")
    path = out / "index.html"
    atomic_write_text(path, page)
    return path


def _hall_of_fame_section(hof: list[dict[str, Any]], cfg: Any, objectives: Any) -> str:
    """The report's hall-of-fame table: in-run and fresh-seed fitness, the task columns, the objectives
    of a multi-objective run, and each machine's size."""
    physics = [k for k in (hof[0].get("post_eval", {}) if hof else {}) if k != "seed"]
    post_head = [h for ph in physics for h in (f"fresh seeds ({ph})", "std", "n")]

    def post_cells(e: dict[str, Any]) -> list[str]:
        pe = e.get("post_eval", {})
        return [c for ph in physics for c in (f"{pe[ph]['fitness']:.4f}", f"{pe[ph]['std']:.4f}",
                                              str(pe[ph]["num_evals"]))] if pe else [""] * len(post_head)

    names = list(objectives) if isinstance(objectives, dict) else []
    first = physics[0] if physics else ""
    gate = any("gate_passes" in e.get("post_eval", {}).get(first, {}).get("components", {}) for e in hof)
    task_head = [f"{h}, fresh seeds" for _, h in representative.task_columns(gate)] if first else []

    def task_cells(e: dict[str, Any]) -> list[str]:
        comps = e.get("post_eval", {}).get(first, {}).get("components", {})
        return representative.task_cells(comps, gate) if first else []

    def objective_cells(e: dict[str, Any]) -> list[str]:
        return [f"{e.get('objectives', {}).get(n, float('nan')):.4f}" for n in names]

    intro = ("<h2>Hall of fame</h2><p>in-run: the mean of the samples evolution saw; fresh seeds: the "
             "post-evaluation on seeds the run never used (post_eval.csv), with what the robot did per "
             f"evaluation (the task columns; {html.escape(representative.collision_note(cfg.dist_collision))})"
             f"{'; a multi-objective run keeps its Pareto front here' if names else ''}</p>")
    head = ["rank", "uid", *names, "in-run fitness", "std", "evaluations", *post_head, *task_head, "birth", "age",
            "states", "transitions"]
    rows = [[i + 1, e["uid"], *objective_cells(e), f"{e['fitness']:.4f}", f"{e['std']:.4f}", e["num_evals"],
             *post_cells(e), *task_cells(e), e["birth"], e["age"], len(e["genome"]["states"]),
             len(e["genome"]["transitions"])] for i, e in enumerate(hof)]
    return intro + html_table(head, rows)


def _failures_section(run_dir: Path) -> str:
    """The report's table of failed evaluations, crashes and restarts (events.jsonl)."""
    events = [e for e in _events(run_dir) if e.get("event") in (Event.CRASH, *COUNTED)]
    rows = [[e.get("time", ""), f"{e['event']} ({e.get('status', Status.FAIL)})" if e["event"] == Event.FAIL
             else e["event"], e.get("world", ""), e.get("uid", ""), e.get("reason", e.get("exitcode", ""))]
            for e in events]
    body = html_table(["time", "event", "world", "uid", "detail"], rows) if events else "<p>none</p>"
    return f"<h2>Failures and restarts ({len(events)})</h2>" + body

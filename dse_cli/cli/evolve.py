"""`dse evolve`: every configuration key is a flag of the same name."""

from __future__ import annotations

import inspect
import time
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.table import Table

from ..config import DEFAULTS
from ..errors import ConfigError, DseError
from .app import (
    ConfigOpt,
    app,
    err,
    fitness_text,
    flags_of,
    join_models_path,
    out,
    print_table,
    print_world_warnings,
    std_text,
    user_errors,
)


def _evolve(**kw: Any) -> None:
    """Evolve FSM controllers: num_worlds world processes with num_bots robots each, the original's
    dist_ea on them; writes runs/<UTC time>[-name]/ (stats.csv, hall_of_fame.json, checkpoint.json,
    events.jsonl, config.toml, versions.json)."""
    import signal

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from ..run import evolve as run

    dry, quiet, no_report = kw.pop("dry_run"), kw.pop("quiet"), kw.pop("no_report")
    p = _plan(kw)
    cfg = p.cfg
    if not quiet:  # (a dry run too: it checks what the run would start with)
        _warn(p)
    if dry:
        out.print(run.dry_run(p))
        return
    signal.signal(signal.SIGTERM, raise_interrupt)
    total = cfg.num_generations + 1
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[info]}"), TimeRemainingColumn(), console=out, disable=quiet)
    if not quiet:
        out.print(f"{'resuming' if p.resumed else 'evolving'} in {p.run_dir} · world {p.prep.world.name} · "
                  f"{' · '.join(p.plugins)} · {cfg.num_worlds} world(s) x {cfg.num_bots} bot(s) · "
                  f"seed {cfg.seed}")
    t0 = time.perf_counter()
    first = p.evolution.generation
    with progress:
        task = progress.add_task("generation", total=total, completed=p.evolution.generation, info="starting worlds")

        def on_generation(row: Any, evo: Any) -> None:
            info = (f"{progress_scores(row, evo.objectives)} · {row.evals_per_s:.1f} evals/s"
                    f" · failures {sum(r.failures for r in evo.rows)}")
            progress.update(task, completed=evo.generation, info=info)

        post_task = None

        def on_post_eval(done: int, total: int) -> None:
            nonlocal post_task
            if post_task is None:
                post_task = progress.add_task("post-eval", total=total, info="hall of fame on fresh seeds")
            progress.update(post_task, completed=done)

        report: list[Any] = []

        def on_end(evaluate: Any) -> None:  # the report, its best simulated on the run's worlds
            if not no_report and p.evolution.hall_of_fame:
                from ..pictures.report import write_report

                progress.update(task, info="writing the report")
                report.append(write_report(p.run_dir, evaluate=evaluate))

        evo = run.execute(p, on_generation, on_post_eval=on_post_eval, on_end=on_end)
    if not quiet:
        print_table(_summary(p, evo, first, time.perf_counter() - t0, report[0] if report else None))
    out.print(str(p.run_dir))


def _plan(kw: dict[str, Any]) -> Any:
    """The run the flags ask for (run.plan): a new one from --config and the flags, or --resume's, whose
    own config.toml only flags such as --num-generations may change."""
    from .. import config as cfgmod
    from ..run import evolve as run

    config, run_dir, name = kw.pop("config"), kw.pop("run_dir"), kw.pop("name")
    resume = _resume_target(kw.pop("resume"), kw.pop("resume_dir"), kw.get("num_generations"))
    for k in ("file_fitness", "file_template", "file_evolver", "file_start_genome", "file_targets"):
        if kw.get(k) is not None:
            kw[k] = str(kw[k])
    join_models_path(kw)
    given = {k: v for k, v in kw.items() if v is not None}
    if resume is not None:
        if config is not None:
            raise ConfigError(f"--resume {resume} uses the run's own config.toml; drop --config {config} (only "
                              "flags such as --num-generations may change on resume)")
        cfg, explicit = cfgmod.DEFAULTS, None
    else:
        cfg, explicit = cfgmod.load_with_keys(config, given)
    return run.plan(cfg, run_dir, resume, name, given, explicit=explicit)


def _warn(p: Any) -> None:
    """What a run should know before it starts: an open world, a start genome of another behaviour set."""
    from ..run import evolve as run

    print_world_warnings(p.prep.world)
    if not p.resumed and (line := run.start_genome_warning(p.cfg, p.prep)):
        err.print(f"warning: {line}", markup=False)


def _summary(p: Any, evo: Any, first: int, took_s: float, report: Optional[Path]) -> Table:
    """The table dse evolve ends with: where the run is, what it found, what failed, what to run next."""
    table = Table(box=None, show_header=False, pad_edge=False)
    table.add_row("run directory", str(p.run_dir))
    table.add_row("generations", f"{evo.generation} ({evo.generation - first} this time, "
                  f"{took_s:.1f} s)")
    for label, text in best_lines(evo, p.post_eval):
        table.add_row(label, text)
    if evo.objectives is not None and evo.rows:
        obj = evo.objectives
        table.add_row("Pareto front", f"{len(evo.hall_of_fame)} individuals (hall_of_fame.json) · "
                      f"{progress_scores(evo.rows[-1], obj)} against reference "
                      f"({', '.join(f'{r:g}' for r in obj.reference)}) · dse plot-front {p.run_dir}")
    failures = sum(r.failures for r in evo.rows)
    by_status = {"FAIL": sum(r.failures_fail for r in evo.rows), "TIMEOUT": sum(r.failures_timeout for r in evo.rows),
                 "CRASH": sum(r.failures_crash for r in evo.rows)}  # stats.csv's: the run's own evaluations
    how = ", ".join(f"{k} {n}" for k, n in by_status.items() if n)
    table.add_row("failures / retries / restarts", f"{failures}{f' ({how})' if how else ''} / "
                  f"{sum(r.retries for r in evo.rows)} / {sum(r.restarts for r in evo.rows)} (events.jsonl)")
    from ..run.posteval import best

    top = best(p.post_eval) if p.post_eval else None
    table.add_row("look at the best", f"dse test-eval {p.run_dir} --rank {top['rank'] if top else 1}")
    table.add_row("plot it", f"dse plot-stats {p.run_dir} · dse plot-fsm {p.run_dir} · "
                  f"dse plot-behaviour {p.run_dir}")
    if report is not None:
        table.add_row("report", str(report))
    return table


def progress_scores(row: Any, objectives: Any) -> str:
    """The progress line's scores: best and mean fitness, or for a multi-objective run each objective's
    best in the population (max of a maximised one, min of a minimised one) and the hypervolume."""
    if objectives is None:
        return f"best {fitness_text(row.fitness_max)} mean {fitness_text(row.fitness_mean)}"
    best = [f"{n} {'max' if d == 'max' else 'min'} {fitness_text(row.extra[f'{n}_{d}'])}"
            for n, d in zip(objectives.names, objectives.directions)]
    return f"{' · '.join(best)} · hypervolume {fitness_text(row.extra['hypervolume'])}"


def _resume_target(resume: bool, resume_dir: Optional[Path], num_generations: Optional[int]) -> Optional[Path]:
    """--resume RUN_DIR continues that run; --resume alone the latest run in runs/ (dse runs lists them)."""
    from ..run import runs

    if resume_dir is not None and not resume:
        raise DseError(f"{resume_dir}: a run directory as argument is the run to continue with --resume; to "
                       "start a run in a directory use --run-dir")
    if not resume:
        return None
    return resume_dir if resume_dir is not None else runs.to_resume(num_generations)


def best_lines(evo: Any, rows: list[dict[str, Any]] | None) -> list[tuple[str, str]]:
    """The summary's best: the best post-evaluated individual (fresh seeds, n and std, in-run mean
    beside it, other physics after), else the hall of fame's first."""
    from ..run.posteval import best

    top = best(rows) if rows else None
    if top is None:
        if not evo.hall_of_fame:
            return []
        b = evo.hall_of_fame[0]
        return [("best individual", f"uid {b.uid}: fitness {b.fitness:.3f} over {b.num_evals} evaluation(s), "
                                    f"age {b.age} (not post-evaluated)")]
    text = (f"uid {top['uid']} (rank {top['rank']}): fresh-seed fitness {top['fitness_post']:.3f} ± "
            f"{std_text(top['std_post'], top['num_post'])} (n={top['num_post']}); in-run {top['fitness_run']:.3f} over "
            f"{top['num_evals_run']} evaluation(s)")
    lines = [("best individual", text)]
    from ..pictures.representative import collision_note, task_text

    comps = {k[:-len("_post")]: v for k, v in top.items() if k.endswith("_post")}
    task = task_text(comps, "gate_passes" in comps)
    if task:  # does it do the task: per evaluation, on fresh seeds
        note = collision_note(evo.cfg.dist_collision).removeprefix("t_collision: ")
        lines += [("  task, fresh seeds", task), ("  t_collision", note)]
    for k in top:
        if k.startswith("fitness_post_"):
            ph = k[len("fitness_post_"):]
            spread = std_text(top['std_post_' + ph], top['num_post_' + ph])
            lines.append((f"  in {ph} physics", f"{top[k]:.3f} ± {spread} "
                                                f"(n={top['num_post_' + ph]}), gap {top['gap_' + ph]:+.3f}"))
    lines.append(("post-evaluation", f"{len(rows or [])} hall-of-fame individuals, {top['num_post']} fresh seeds each "
                                     "(post_eval.csv)"))
    return lines


def raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _evolve_signature() -> inspect.Signature:
    """Every configuration key is a flag of the same name, next to the run's own options."""
    from ..config import FIELDS

    kw = inspect.Parameter.KEYWORD_ONLY
    params = [
        inspect.Parameter("config", kw, default=None, annotation=ConfigOpt),
        inspect.Parameter("run_dir", kw, default=None, annotation=Annotated[Optional[Path], typer.Option(
            help="where to write the run [default: runs/<UTC time>[-NAME]]")]),
        inspect.Parameter("resume_dir", kw, default=None, annotation=Annotated[Optional[Path], typer.Argument(
            metavar="RUN_DIR", show_default=False, help="with --resume: the run to continue [default: the "
            "latest run in runs/]")]),
        inspect.Parameter("resume", kw, default=False, annotation=Annotated[bool, typer.Option(
            "--resume", help="continue a stopped or killed run: RUN_DIR, or the latest in runs/ when it is "
            "unfinished (num_generations may be raised)")]),
        inspect.Parameter("name", kw, default=None, annotation=Annotated[Optional[str], typer.Option(
            help="a suffix for the run directory's name")]),
        inspect.Parameter("dry_run", kw, default=False, annotation=Annotated[bool, typer.Option(
            help="validate everything, build one world and exit")]),
        inspect.Parameter("quiet", kw, default=False, annotation=Annotated[bool, typer.Option(
            help="no progress display; print only the run directory")]),
        inspect.Parameter("no_report", kw, default=False, annotation=Annotated[bool, typer.Option(
            "--no-report", help="do not write report/index.html at the end")]),
    ]
    for name, f in FIELDS.items():
        if name == "fitness_params":
            continue
        m, flag = f.metadata, "--" + name.replace("_", "-")
        default = getattr(DEFAULTS, name)
        # None: the help says what unset means ("unset: the template's (10)", "unset: num_re_eval");
        # booleans as the other commands show theirs
        shown = "unset" if default is None else ("on" if default else "off") if isinstance(default, bool) else default
        help_ = f"{m['help']}{' [' + m['unit'] + ']' if m['unit'] else ''} [default: {shown}]"
        decl: tuple[str, ...] = (f"{flag}/--no-{name.replace('_', '-')}",) if m["type"] is bool else flags_of(name)
        repeat = {"metavar": "DIR"} if name == "models_path" else {}  # a repeatable flag
        typ = list[str] if repeat else m["type"]
        ann = Annotated[Optional[typ], typer.Option(*decl, help=help_, show_default=False, **repeat)]  # type: ignore
        params.append(inspect.Parameter(name, kw, default=None, annotation=ann))
    return inspect.Signature(params)


def evolve(**kw: Any) -> None:
    user_errors(_evolve)(**kw)


evolve.__signature__ = _evolve_signature()  # type: ignore[attr-defined]
evolve.__doc__ = _evolve.__doc__
app.command("evolve")(evolve)

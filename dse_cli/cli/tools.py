"""Seeing and repeating: plot-stats, plot-fsm, plot-behaviour, runrepeat, init, report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from ..errors import DseError
from ..pictures.picture import look
from .app import (
    ConfigOpt,
    FitnessFileOpt,
    FitnessOpt,
    PhysicsOpt,
    RankOpt,
    SeedOpt,
    TimeEvalOpt,
    TimeTimeoutOpt,
    WorldOpt,
    WorldsDirOpt,
    app,
    flags_of,
    genome_file_template,
    load_run,
    out,
    user_errors,
)

InputsArg = Annotated[Optional[list[Path]], typer.Argument(help="stats.csv files or run directories "
                                                           "[default: the latest run]", show_default=False)]
OutputOpt = Annotated[Optional[Path], typer.Option("--output", "-o", help="picture to write; the format "
                                                   "follows the extension")]
DpiOpt = Annotated[Optional[int], typer.Option(help="resolution of PNG and GIF pictures, dots per inch (a slide: "
                                               "100-150, print: 300) [default: 100]", show_default=False)]
SizeOpt = Annotated[Optional[str], typer.Option(help="picture size WIDTHxHEIGHT in inches, e.g. 8x5 (pixels = "
                                                "inches x --dpi) [default: the picture's own]", show_default=False)]


def _one_input(arg: Optional[Path], opt: Optional[Path], what: str) -> Optional[Path]:
    if arg is not None and opt is not None:
        raise DseError(f"give the {what} once: as an argument or with --input")
    return arg or opt


def _using(command: str, found: Any) -> None:
    """The first line of a command given no input: which default it used."""
    if found.how:
        out.print(f"{command}: using {found.how}", markup=False)


@app.command("plot-stats")
@user_errors
def plot_stats_cmd(
    inputs: InputsArg = None,
    input: Annotated[Optional[list[Path]], typer.Option("--input", "-i", help="as the original's tool: "
                                                        "a stats.csv (repeatable)")] = None,
    output: OutputOpt = None,
    aggregate: Annotated[bool, typer.Option(help="the mean across runs with a t-based 95 % confidence band, "
                                            "instead of one line per run; only for runs whose config.toml "
                                            "agree but for the seed")] = False,
    allow_different: Annotated[bool, typer.Option(help="with --aggregate: average runs whose settings differ "
                                                  "(the differences go into the legend)")] = False,
    dpi: DpiOpt = None, size: SizeOpt = None,
) -> None:
    """Plot the best (the hall of fame's rank 1, the individual the run reports, by its in-run mean),
    the population's mean ± std and, after post-eval, the fresh-seed best over generations from
    stats.csv files; for a multi-objective run also each objective (mean, min to max) and the
    hypervolume, one panel each."""
    from ..pictures.plots import plot_stats
    from ..run import runs

    paths = list(inputs or []) + list(input or [])
    if not paths:
        found = runs.resolve(None, "plot-stats")
        _using("plot-stats", found)
        paths = [found.path]
    target = output or (paths[0] / "stats.png" if paths[0].is_dir() else paths[0].with_suffix(".png"))
    written = plot_stats(paths, target, aggregate=aggregate, look=look(dpi, size), allow_different=allow_different,
                         note=lambda line: out.print(f"note: {line}", markup=False))
    out.print(f"wrote {written}")


@app.command("plot-front")
@user_errors
def plot_front_cmd(
    run_dir: Annotated[Optional[Path], typer.Argument(help="a multi-objective run directory or its "
                                                      "hall_of_fame.json [default: the latest run]",
                                                      show_default=False)] = None,
    output: OutputOpt = None,
    objectives: Annotated[Optional[str], typer.Option(help="2 or 3 of the run's objectives, comma-separated "
                                                      "[default: the run's]")] = None,
    dpi: DpiOpt = None, size: SizeOpt = None,
) -> None:
    """Draw the Pareto front of a multi-objective run (hall_of_fame.json): 2 objectives as a scatter with
    the front line, 3 as pairwise panels; each point is labelled with its rank K for test-eval --rank K."""
    from ..pictures.plots import plot_front
    from ..run import runs

    found = runs.resolve(run_dir, "plot-front")
    _using("plot-front", found)
    run_dir = found.path
    names = [n.strip() for n in objectives.split(",")] if objectives else None
    target = output or (run_dir / "front.png" if run_dir.is_dir() else run_dir.with_name("front.png"))
    out.print(f"wrote {plot_front(run_dir, target, names, look(dpi, size))}")


@app.command("plot-fsm")
@user_errors
def plot_fsm_cmd(
    genome: Annotated[Optional[Path], typer.Argument(help="genome JSON, hall_of_fame.json or run directory "
                                                     "[default: the latest run's best, else ./test_candidate.json]",
                                                     show_default=False)] = None,
    input: Annotated[Optional[Path], typer.Option("--input", "-i", help="as the original's tool")] = None,
    output: OutputOpt = None, rank: RankOpt = None,
    template: Annotated[Optional[Path], typer.Option(*flags_of("file_template"), help="genome template "
                                                     "[default: the run's, else the shipped one]")] = None,
    dpi: DpiOpt = None, size: SizeOpt = None,
) -> None:
    """Draw an FSM genome with Graphviz (PNG, SVG, PDF, or .dot which needs no binary).

    Exit code 3 when the dot binary is missing (the .dot file is written then)."""
    from ..pictures.plots import genome_source, plot_fsm
    from ..resources import shown
    from ..run import runs
    from ..template import load_template

    found = runs.resolve(_one_input(genome, input, "genome"), "plot-fsm", genome_file=runs.CANDIDATE)
    path = found.path
    r, which = (rank, f"rank {rank}") if rank is not None else runs.best_rank(path)
    head = [f"plot-fsm: using {found.how}" if found.how else f"plot-fsm: {path}"]
    if found.run_dir is not None:
        head.append(which)
        if template is None:  # the run's own template
            cfg, _ = runs.settings(found.run_dir, {})
            template = Path(cfg.file_template) if cfg.file_template else None
            head += [f"template {shown(template)} from {found.run_dir}/config.toml"] if template else []
    elif template is None and (template := genome_file_template(path)) is not None:
        head.append(f"template {template.name} (the shipped one of its behaviour set)")
    if found.how or found.run_dir is not None or template is not None:
        out.print(", ".join(head), markup=False)
    g, title = genome_source(path, load_template(template), r)
    target = output or (path / "best_fsm.png" if path.is_dir() else path.with_suffix(".png"))
    given = look(dpi, size) if dpi is not None or size is not None else None
    out.print(f"wrote {plot_fsm(g, target, title=title, look=given)}")


def _behaviour(genome: Optional[Path], rank: Optional[int], world: Optional[str], worlds_dir: Optional[str],
               config: Optional[Path], seed: Optional[int], time_eval: Optional[float], num_bots: Optional[int],
               layout: Optional[str], eval_mode: Optional[str] = None,
               physics: Optional[str] = None, time_timeout: Optional[float] = None,
               fitness: Optional[str] = None, file_fitness: Optional[Path] = None) -> tuple[Any, Any, str, Path]:
    from ..pictures.behaviour_plot import record
    from ..pictures.plots import genome_source
    from ..run import runs

    found = runs.resolve(genome, "plot-behaviour")
    prep, settings = load_run(found.run_dir, config, world=world, worlds_dir=worlds_dir, seed=seed,
                               time_eval=time_eval, num_bots=num_bots, layout=layout, eval_mode=eval_mode,
                               physics=physics, time_timeout=time_timeout, fitness=fitness,
                               file_fitness=file_fitness, fixed={"num_worlds": 1}, genome=found.path)
    r, which = (rank, f"rank {rank}") if rank is not None else runs.best_rank(found.path)
    g, title = genome_source(found.path, prep.template, r)
    head = [f"plot-behaviour: {found.how or found.path}", which if found.run_dir else "", settings,
            f"world {prep.world.name}", f"fitness {prep.fitness_source}", f"{prep.cfg.physics} physics",
            f"{prep.cfg.time_eval:g} s",
            f"seed {prep.cfg.seed}"]
    out.print(" · ".join(h for h in head if h), markup=False)
    place = found.path if found.path.is_dir() else found.path.parent  # like the other plot commands
    return record(prep, g, prep.cfg.seed), prep, title, place / "behaviour.png"


@app.command("plot-behaviour")
@user_errors
def plot_behaviour_cmd(
    genome: Annotated[Optional[Path], typer.Argument(help="genome JSON, hall_of_fame.json or run directory; a "
                                                     "run's own settings are used, flags override them "
                                                     "[default: the latest run's best]", show_default=False)]
    = None,
    output: Annotated[Optional[Path], typer.Option("--output", "-o", help="picture to write; the format follows "
                                                   "the extension [default: behaviour.png in the run directory, "
                                                   "or next to the genome file]", show_default=False)] = None,
    rank: RankOpt = None, world: WorldOpt = None, worlds_dir: WorldsDirOpt = None,
    config: ConfigOpt = None, seed: SeedOpt = None, time_eval: TimeEvalOpt = None,
    num_bots: Annotated[Optional[int], typer.Option(help="bots of a shared world, one path each")] = None,
    layout: Annotated[Optional[str], typer.Option(help="isolated or shared")] = None,
    eval_mode: Annotated[Optional[str], typer.Option(help="swarm: the genome on all --num-bots bots of one "
                                                     "shared arena (the same as --layout shared)")] = None,
    animate: Annotated[Optional[Path], typer.Option(help="also write an animation of the run (.gif)")] = None,
    physics: PhysicsOpt = None, dpi: DpiOpt = None, size: SizeOpt = None,
    fps: Annotated[int, typer.Option(min=1, max=100, help="frames per second of the --animate GIF")] = 20,
    speed: Annotated[float, typer.Option(min=0.01, help="simulated seconds per second of the --animate GIF")] = 10.0,
    time_timeout: TimeTimeoutOpt = None, fitness: FitnessOpt = None, file_fitness: FitnessFileOpt = None,
) -> None:
    """Top-down drawing of a run: the world, the path coloured by FSM state, heading arrows, start,
    end and collisions. A fitness plug-in runs in a world process of its own: a hang is a TIMEOUT, a
    crash a CRASH, and nothing is drawn."""
    from ..pictures.behaviour_anim import animate_behaviour
    from ..pictures.behaviour_plot import plot_behaviour

    rec, prep, title, default = _behaviour(genome, rank, world, worlds_dir, config, seed, time_eval, num_bots,
                                           layout, eval_mode, physics, time_timeout, fitness, file_fitness)
    from ..pictures.behaviour_plot import GIF_DPI

    target = output or default
    out.print(f"wrote {plot_behaviour(rec, target, title=title, look=look(dpi, size))}")
    if animate is not None:
        out.print(f"wrote {animate_behaviour(rec, animate, fps=fps, speed=speed, look=look(dpi or GIF_DPI, size))}")


@app.command("runrepeat")
@user_errors
def runrepeat_cmd(
    file: Annotated[Path, typer.Argument(help="the rr.toml of runs and variations")] = Path("rr.toml"),
    dir_logs: Annotated[Optional[Path], typer.Option(help="folder for one log per command and run, and "
                                                     "summary.json [default: <file stem>_logs]")] = None,
    dry_run: Annotated[bool, typer.Option(help="print the expanded commands, run nothing")] = False,
    force: Annotated[bool, typer.Option(help="run again what already finished successfully")] = False,
    parallel: Annotated[int, typer.Option(min=1, help="variations to run at once")] = 1,
) -> None:
    """Run commands repeatedly from a rr.toml (the original's runrepeat.py)."""
    from ..study import runrepeat

    spec = runrepeat.load(file)
    runs = runrepeat.expand(spec)
    if dry_run:
        for r in runs:
            out.print(f"{r.name}:", markup=False)
            for cmd in r.cmds:
                out.print("  " + " ".join(cmd), markup=False)
        return
    import signal

    from ..proctree import become_subreaper

    logs = dir_logs or file.parent / f"{file.stem}_logs"
    signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM stops the runs as Ctrl-C does
    summary = runrepeat.run_all(spec, runs, logs, force=force, parallel=parallel,
                                echo=lambda s: out.print(s, markup=False), orphans=become_subreaper())
    failed = [s for s in summary if s.get("status") == "failed"]
    out.print(f"{len(summary) - len(failed)} of {len(summary)} runs ok · logs and summary.json in {logs}")
    if failed:
        raise typer.Exit(1)


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@app.command("init")
@user_errors
def init_cmd(
    directory: Annotated[Path, typer.Argument(help="folder to set up")] = Path("."),
    force: Annotated[bool, typer.Option(help="overwrite existing files")] = False,
) -> None:
    """Scaffold the original's working directory: config.toml, fsm_template.json, evolver.py,
    fitness.py, rr.toml and test_candidate.json."""
    from .scaffold import init_dir

    for path, action in init_dir(directory, force):
        out.print(f"{action:<40} {path}", markup=False)
    out.print("In this folder dse evolve, test-eval and test-fit use evolver.py (an example evolver: mutation "
              "and crossover with dse's operators, in place of the built-in ones) and fitness.py (the "
              "original's example fitness: +1 per cycle without a collision, in place of the template's or "
              "world's built-in), and say so on their first line. Delete or rename evolver.py for the "
              "built-in operators; give --fitness driver (or gate) for a built-in fitness.", markup=False)


@app.command("report")
@user_errors
def report_cmd(run_dir: Annotated[Optional[Path], typer.Argument(
        help="a run directory written by dse evolve [default: the latest run]", show_default=False)] = None,
) -> None:
    """One self-contained HTML page for a run: settings, stats plot, the best individual's FSM and
    behaviour, the hall of fame, failures and restarts."""
    from ..pictures.report import write_report
    from ..run import runs

    found = runs.resolve(run_dir, "report")
    _using("report", found)
    out.print(f"wrote {write_report(found.run_dir or found.path)}")

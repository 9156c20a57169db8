"""`dse eval-genome` (alias `dse test-eval`) and `dse test-fit`."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.table import Table

from ..errors import DseError
from ..records import Status
from .app import (
    ConfigOpt,
    FitnessFileOpt,
    FitnessOpt,
    LayoutOpt,
    LidarOpt,
    MapUnknownOpt,
    MapWallHeightOpt,
    ModelsPathOpt,
    NoiseOpt,
    NumBotsOpt,
    PhysicsOpt,
    RankOpt,
    SeedOpt,
    StrictOpt,
    TemplateOpt,
    TimeEvalOpt,
    TimeLimitOpt,
    TimeTimeoutOpt,
    WorldOpt,
    WorldsDirOpt,
    app,
    err,
    fitness_text,
    load_run,
    out,
    print_table,
    std_text,
    user_errors,
)

InProcessOpt = Annotated[bool, typer.Option(
    "--in-process", help="run a fitness plug-in in this process, for a debugger and plain tracebacks; by "
    "default it runs in a world process of its own, so that a hang is a TIMEOUT, a crash or os._exit() a "
    "CRASH and sys.exit() a FAIL, each with its reason")]


def _exit(report: Any) -> None:
    """Exit with the code of the report's worst status (records.EXIT_CODES) unless every one is DONE."""
    from ..records import EXIT_CODES

    if report.status != Status.DONE or not report.fitnesses:
        raise typer.Exit(EXIT_CODES.get(report.status, 1) or 1)


def _render_results(prep: Any, report: Any, seed: int, files: str = "") -> None:
    """The results table, then on stderr (`files` not written, when an evaluation failed) one line per
    evaluation that is not DONE, its plug-in's own traceback before it."""
    table = Table(box=None, pad_edge=False)
    first = report.targets[0] if report.targets else None
    table.add_column("target" if first is not None else "repeat")
    table.add_column("seed", justify="right")
    table.add_column("fitness", justify="right")
    comp_names = sorted({k for r in report.results for k in r.components if k != "fitness"})
    for k in comp_names:
        table.add_column(k, justify="right")
    table.add_column("RTF", justify="right")
    for i, (r, s) in enumerate(zip(report.results, report.seeds)):
        rtf = r.time_sim_s / r.wall_s if r.wall_s > 0 and r.time_sim_s else math.nan
        label = report.targets[i] if report.targets else str(i + 1)
        fit = fitness_text(r.fitness) if r.status == Status.DONE else str(r.status)
        table.add_row(label, str(s), fit, *(fitness_text(r.components.get(k, math.nan)) for k in comp_names),
                      "-" if math.isnan(rtf) else f"{rtf:.0f}x")
    print_table(table)
    if "t_collision" in comp_names:  # what it counts, as the summary, the report and the behaviour plot say
        from ..pictures.representative import collision_note

        out.print(collision_note(prep.cfg.dist_collision), markup=False, soft_wrap=True)
    if files and report.status != Status.DONE:
        err.print(f"{files}: not written, since an evaluation ended {report.status}", markup=False)
    for i, r in enumerate(report.results):
        if r.status != Status.DONE:
            if r.traceback:  # the plug-in's own traceback, then the one-line reason
                err.print(r.traceback.rstrip(), markup=False)
            err.print(f"evaluation {i + 1}: {r.line}", markup=False)
    mean, std = report.mean_std()
    n = len(report.fitnesses)
    if n:
        spread = std_text(std, n, fitness_text)
        out.print(f"fitness mean ± std: {fitness_text(mean)} ± {spread} (n={n}, run seed {seed})")
    else:
        out.print(f"fitness mean ± std: none, no evaluation ended DONE (run seed {seed})")


@app.command("eval-genome")
@user_errors
def eval_genome(
    genome: Annotated[Optional[Path], typer.Argument(
        help="genome JSON file, a run directory or its hall_of_fame.json (see --rank); a run's own settings "
             "are used, flags override them [default: ./test_candidate.json, else the latest run's best]",
        show_default=False)] = None,
    config: ConfigOpt = None, world: WorldOpt = None, worlds_dir: WorldsDirOpt = None, seed: SeedOpt = None,
    time_eval: TimeEvalOpt = None, time_limit: TimeLimitOpt = None,
    repeats: Annotated[int, typer.Option(min=1, max=100000, help="evaluations, each with its own seed "
                                         "derived from --seed; prints each fitness and mean ± std")] = 1,
    rank: RankOpt = None,
    trace: Annotated[Optional[Path], typer.Option(help="CSV with one row per control cycle: time, pose, "
                                                  "state, behaviour, variables, fitness so far")] = None,
    gui: Annotated[bool, typer.Option(help="show the PyBullet GUI, in real time (needs a display); a fitness "
                                      "plug-in then runs in this process, a watchdog ending a hang at "
                                      "time_timeout")] = False,
    plot: Annotated[Optional[Path], typer.Option(help="also draw the first repeat's behaviour (.png, .svg, "
                                                 ".pdf): path by state, heading, collisions")] = None,
    targets: Annotated[Optional[Path], typer.Option(help="eval_targets.json: evaluate once on each target")]
    = None,
    bag: Annotated[Optional[Path], typer.Option(help="record scan, odom, cmd_vel and the FSM state (dse_state) to this "
                                                "rosbag2 (MCAP) folder: each ros2 robot's with --targets, else the "
                                                "first repeat's in sim time")] = None,
    num_bots: NumBotsOpt = None, layout: LayoutOpt = None, fitness: FitnessOpt = None,
    file_fitness: FitnessFileOpt = None, file_template: TemplateOpt = None, noise: NoiseOpt = None,
    lidar: LidarOpt = None, physics: PhysicsOpt = None,
    eval_mode: Annotated[Optional[str], typer.Option(help="individual, or swarm: the genome drives all "
                                                     "--num-bots bots of one shared arena at once")] = None,
    swarm_aggregate: Annotated[Optional[str], typer.Option(help="swarm fitness from the bots': mean, min "
                                                           "or sum [default: mean]")] = None,
    spawn: Annotated[Optional[str], typer.Option(help="spawn poses 'x,y,yaw; x,y,yaw; …' (m, m, rad) "
                                                 "[default: the world's]")] = None,
    spawn_file: Annotated[Optional[str], typer.Option(help="a YAML file of spawn poses: a list of [x, y, yaw], "
                                                      "or {x, y, yaw} mappings as launch files pass them")] = None,
    models_path: ModelsPathOpt = None, map_wall_height_m: MapWallHeightOpt = None,
    map_unknown: MapUnknownOpt = None, strict: StrictOpt = None,
    in_process: InProcessOpt = False, time_timeout: TimeTimeoutOpt = None,
    spawn_mode: Annotated[Optional[str], typer.Option(help="start pose of each repeat: fixed, spawns (one of the "
                                                      "world's) or random (a free pose) [default: fixed]")] = None,
) -> None:
    """Evaluate a genome in a world and print its fitness (alias: test-eval)."""
    from ..run import runs
    from ..run.evaluate import load_genome_file

    # --rank K alone means the latest run's; with neither, the original's ./test_candidate.json first
    found = runs.resolve(genome, "test-eval", genome_file=None if rank is not None else runs.CANDIDATE,
                         genome_first=True)
    prep, settings = load_run(found.run_dir, config, genome=found.path, world=world, worlds_dir=worlds_dir,
                               seed=seed, time_eval=time_eval, time_limit=time_limit, num_bots=num_bots, layout=layout,
                               fitness=fitness, file_fitness=file_fitness, file_template=file_template, noise=noise,
                               lidar=lidar, physics=physics, eval_mode=eval_mode, swarm_aggregate=swarm_aggregate,
                               spawn=spawn, spawn_file=spawn_file, models_path=models_path,
                               map_wall_height_m=map_wall_height_m, map_unknown=map_unknown, strict=strict,
                               time_timeout=time_timeout, spawn_mode=spawn_mode)
    path, label = _genome_label(found, rank)
    g = load_genome_file(path, prep.template, _rank_or_best(path, rank))
    cfg = prep.cfg
    out.print(f"genome {label}{' · ' + settings if settings else ''} · world {prep.world.name} · fitness "
              f"{prep.fitness_source} · {cfg.physics} physics · {cfg.time_eval:g} s per evaluation · seed {cfg.seed}",
              markup=False)
    if targets is not None and trace is not None:
        raise DseError("--trace cannot be combined with --targets; trace one world at a time")
    report = _evaluate(prep, g, repeats, targets, trace, bag, gui, in_process)
    _render_results(prep, report, cfg.seed, ", ".join(
        f"{what} {p}" for what, p in (("trace", trace), ("bag", bag), ("plot", plot))
        if p is not None and not (targets is not None and what == "bag")))
    _exit(report)
    _write_outputs(prep, g, report, label, trace, bag if targets is None else None, plot, in_process)


def _evaluate(prep: Any, g: Any, repeats: int, targets: Optional[Path], trace: Optional[Path], bag: Optional[Path],
              gui: bool, in_process: bool) -> Any:
    """test-eval's evaluations: once on each of --targets (a bag recorded as it drives), else `repeats` in
    simulation (a bag's topics kept in the first repeat's result, written once every repeat is DONE)."""
    from ..episodes.assembly import uses_plugin
    from ..ros2.targets import load_targets
    from ..run.evaluate import evaluate_genome, evaluate_on_targets

    apart = uses_plugin(prep) and not in_process
    if targets is not None:
        from ..ros2.bag import check_free, open_bag

        entries = load_targets(targets)
        check_free(bag)
        with open_bag(bag) as recorder:
            report = evaluate_on_targets(prep, g, prep.cfg.seed, entries, apart=apart, record=recorder,
                                         notify=lambda line: err.print(line, markup=False))
        if bag is not None:
            out.print(f"bag written to {bag}")
        return report
    if bag is not None:
        from ..ros2 import require
        from ..ros2.bag import check_free

        require()
        check_free(bag)
    return evaluate_genome(prep, g, prep.cfg.seed, repeats, trace_path=trace, gui=gui, apart=apart,
                           record=bag is not None)


def _write_outputs(prep: Any, g: Any, report: Any, label: str, trace: Optional[Path], sim_bag: Optional[Path],
                   plot: Optional[Path], in_process: bool) -> None:
    """What test-eval writes once every evaluation is DONE: the simulated bag (repeat 1), and it names the
    trace; the behaviour plot."""
    if sim_bag is not None:
        from ..ros2.bag import open_bag

        with open_bag(sim_bag) as recorder:
            assert recorder is not None
            for topic, msg, t_ns in report.results[0].recorded:
                recorder(topic, msg, t_ns)
        out.print(f"bag written to {sim_bag} (repeat 1, sim time)")
    if trace is not None:
        out.print(f"trace written to {trace}")
    if plot is not None:
        from ..pictures.behaviour_plot import plot_behaviour, record

        rec = record(prep, g, prep.cfg.seed, in_process=in_process)
        out.print(f"behaviour plot written to {plot_behaviour(rec, plot, title=label)}")


def _rank_or_best(path: Path, rank: Optional[int]) -> int:
    """--rank when given, else the best of a hall of fame (post-evaluated when it was)."""
    from ..run import runs

    return rank if rank is not None else runs.best_rank(path)[0]


def _genome_label(found: Any, rank: Optional[int]) -> tuple[Path, str]:
    """The file to read (a run directory's hall_of_fame.json) and how the header names it."""
    from ..run import runs

    path = found.path / "hall_of_fame.json" if found.path.is_dir() else found.path
    label = str(path)
    if found.run_dir is not None:
        which = f"rank {rank}" if rank is not None else runs.best_rank(path)[1]
        label += f" ({which})" if rank is None else f" {which}"
    return path, label + (f" — {found.how}" if found.how else "")


app.command("test-eval", help="Evaluate a genome in a world and print its fitness (alias of eval-genome).")(
    eval_genome)


@app.command("test-fit")
@user_errors
def test_fit(
    config: ConfigOpt = None, fitness: FitnessOpt = None, file_fitness: FitnessFileOpt = None,
    world: WorldOpt = None, worlds_dir: WorldsDirOpt = None,
    behaviour: Annotated[Optional[str], typer.Option(help="run this behaviour of the set all the time "
                                                     "[default: forward]")] = None,
    genome: Annotated[Optional[Path], typer.Option(help="run this genome instead of a fixed behaviour (a run "
                                                   "directory or its hall_of_fame.json: its best, with the "
                                                   "run's settings)")] = None,
    time_eval: TimeEvalOpt = None, time_limit: TimeLimitOpt = None,
    time_factor: Annotated[float, typer.Option(min=0.0, help="simulated seconds per wall second (the "
                                               "original's RTF); 0 = as fast as possible")] = 0.0,
    interval: Annotated[float, typer.Option(min=0.01, help="print the fitness every this many simulated "
                                            "seconds")] = 5.0,
    seed: SeedOpt = None, file_template: TemplateOpt = None, noise: NoiseOpt = None, physics: PhysicsOpt = None,
    models_path: ModelsPathOpt = None, map_wall_height_m: MapWallHeightOpt = None,
    map_unknown: MapUnknownOpt = None, strict: StrictOpt = None,
    in_process: InProcessOpt = False, time_timeout: TimeTimeoutOpt = None,
) -> None:
    """Exercise a fitness function (built-in or plug-in) on a fixed behaviour or a genome."""
    from ..episodes.assembly import uses_plugin
    from ..run.evaluate import evaluate_genome, fixed_behaviour_genome, load_genome_file

    if genome is not None and behaviour is not None:
        raise DseError("give either --behaviour or --genome, not both")
    from ..run import runs

    run = runs.run_of(genome) if genome else None
    prep, settings = load_run(run, config, world=world, worlds_dir=worlds_dir, seed=seed, time_eval=time_eval,
                               time_limit=time_limit, fitness=fitness, file_fitness=file_fitness,
                               file_template=file_template, noise=noise, physics=physics, models_path=models_path,
                               map_wall_height_m=map_wall_height_m, map_unknown=map_unknown, strict=strict,
                               time_timeout=time_timeout, fixed={"num_bots": 1})
    if genome is not None and genome.is_dir():
        genome = genome / "hall_of_fame.json"
    g = (load_genome_file(genome, prep.template, runs.best_rank(genome)[0]) if genome
         else fixed_behaviour_genome(prep, behaviour or "forward"))
    what = f"genome {genome}" if genome else f"behaviour '{behaviour or 'forward'}'"
    out.print(f"fitness {prep.fitness_source} · {what}{' · ' + settings if settings else ''} · world "
              f"{prep.world.name} · {prep.cfg.physics} physics · {prep.cfg.time_eval:g} s · seed {prep.cfg.seed}",
              markup=False)

    def sample(t: float, comps: dict[str, float]) -> None:
        parts = "  ".join(f"{k} {v:8.3f}" for k, v in comps.items())
        out.print(f"t {t:7.2f} s  {parts}")

    report = evaluate_genome(prep, g, prep.cfg.seed, 1, time_factor=time_factor, history_every_s=interval,
                             on_sample=sample, apart=uses_plugin(prep) and not in_process)
    r = report.results[0]
    if r.status != Status.DONE:
        if r.traceback:
            err.print(r.traceback.rstrip(), markup=False)
        err.print(f"the fitness function: {r.line}", markup=False)
        _exit(report)
    out.print("final: " + "  ".join(f"{k} {v:.3f}" for k, v in r.components.items()))

"""The `dse` command line: parse flags, call one library function, render the result.

This is the one place that turns a DseError into a one-line message and an exit code.
"""

from __future__ import annotations

import functools
import inspect
import math
import sys
import time
from pathlib import Path
from typing import Annotated, Any, Callable, Optional

import typer
from rich.console import Console
from rich.table import Table

from . import __version__
from .config import DEFAULTS
from .errors import DseError

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None, pretty_exceptions_enable=False,
                  help="dse: driving swarm evolution. Evolve and evaluate FSM controllers for "
                       "TurtleBot3 robots in headless PyBullet worlds.")
out = Console(highlight=False, soft_wrap=True, width=None if sys.stdout.isatty() else 200)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def _version(value: bool) -> None:
    if value:
        out.print(f"dse {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                                help="print the version and exit")] = False) -> None:
    pass


def user_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """A DseError becomes one line on stderr and its exit code; anything else is our bug."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except DseError as exc:
            err.print(f"error: {exc}", markup=False, soft_wrap=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt:
            err.print("interrupted")
            raise typer.Exit(130) from None

    return wrapper


# --- options shared by the commands (one name per concept: flag == config key) --------------------
ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="config file; default ./config.toml "
                                                   "when present. Precedence: flag > file > default")]
WorldOpt = Annotated[Optional[str], typer.Option(help="world name (see worlds/) or path to a world .toml "
                                                 "[default: arena_empty]")]
WorldsDirOpt = Annotated[Optional[str], typer.Option(help="extra folder of world files")]
SeedOpt = Annotated[Optional[int], typer.Option(help="seed of the evaluations; default a fresh one, printed")]
TimeEvalOpt = Annotated[Optional[float], typer.Option(help="simulated seconds per evaluation [default: 60]")]
TimeLimitOpt = Annotated[Optional[float], typer.Option(help="the original test_fit's name for --time-eval (s)")]
NumBotsOpt = Annotated[Optional[int], typer.Option(help="robots per world; repeats run on them side by side "
                                                   "[default: 1]")]
LayoutOpt = Annotated[Optional[str], typer.Option(help="isolated (each bot its own arena) or shared "
                                                  "[default: isolated]")]
FitnessOpt = Annotated[Optional[str], typer.Option(help="fitness: driver, gate, or a plug-in class name "
                                                   "[default: the template's, driver]")]
FitnessFileOpt = Annotated[Optional[Path], typer.Option(help="fitness plug-in file (a FitnessFunction "
                                                        "subclass)")]
TemplateOpt = Annotated[Optional[Path], typer.Option("--template", help="genome template "
                                                     "[default: templates/fsm_template.json]")]
NoiseOpt = Annotated[Optional[bool], typer.Option("--noise/--no-noise", help="sensor and actuation noise "
                                                  "as the world sets it [default: on]")]
LidarOpt = Annotated[Optional[str], typer.Option(help="lidar caster: analytic or pybullet "
                                                 "[default: analytic]")]


def _load(config: Optional[Path], **flags: Any):
    from . import config as cfgmod
    from .evaluate import fresh_seed, prepare

    if flags.get("time_eval") is None:
        flags["time_eval"] = flags.pop("time_limit", None)
    flags.pop("time_limit", None)
    for k in ("file_fitness", "file_template"):
        if flags.get(k) is not None:
            flags[k] = str(flags[k])
    cfg = cfgmod.load(config, flags)
    if cfg.seed < 0:
        cfg = cfg.replace(seed=fresh_seed())
        cfgmod.set_current(cfg)
    return prepare(cfg)


def _fmt(x: float) -> str:
    return "FAIL" if math.isnan(x) else f"{x:.3f}"


def _render_results(prep: Any, report: Any, seed: int) -> None:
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
        table.add_row(label, str(s), _fmt(r.fitness), *(_fmt(r.components.get(k, math.nan)) for k in comp_names),
                      "-" if math.isnan(rtf) else f"{rtf:.0f}x")
    out.print(table)
    for i, r in enumerate(report.results):
        if r.status == "FAIL":
            err.print(f"evaluation {i + 1} failed: {r.message}", markup=False)
            if r.traceback:
                err.print(r.traceback.rstrip(), markup=False)
    mean, std = report.mean_std()
    n = len(report.fitnesses)
    out.print(f"fitness mean ± std: {_fmt(mean)} ± {_fmt(std)} (n={n}, run seed {seed})")


@app.command("eval-genome")
@user_errors
def eval_genome(
    genome: Annotated[Path, typer.Argument(help="genome JSON file, or a hall_of_fame.json (see --rank)")]
    = Path("test_candidate.json"),
    config: ConfigOpt = None, world: WorldOpt = None, worlds_dir: WorldsDirOpt = None, seed: SeedOpt = None,
    time_eval: TimeEvalOpt = None, time_limit: TimeLimitOpt = None,
    repeats: Annotated[int, typer.Option(min=1, max=100000, help="evaluations, each with its own seed "
                                         "derived from --seed; prints each fitness and mean ± std")] = 1,
    rank: Annotated[int, typer.Option(min=1, help="entry of a hall_of_fame.json (1 = best)")] = 1,
    trace: Annotated[Optional[Path], typer.Option(help="CSV with one row per control cycle: time, pose, "
                                                  "state, behaviour, variables, fitness so far")] = None,
    gui: Annotated[bool, typer.Option(help="show the PyBullet GUI, in real time (needs a display)")] = False,
    targets: Annotated[Optional[Path], typer.Option(help="eval_targets.json: evaluate once on each target")]
    = None,
    num_bots: NumBotsOpt = None, layout: LayoutOpt = None, fitness: FitnessOpt = None,
    fitness_file: FitnessFileOpt = None, template: TemplateOpt = None, noise: NoiseOpt = None,
    lidar: LidarOpt = None,
) -> None:
    """Evaluate a genome in a world and print its fitness (alias: test-eval)."""
    from .evaluate import evaluate_genome, evaluate_on_targets, load_genome_file, load_targets

    prep = _load(config, world=world, worlds_dir=worlds_dir, seed=seed, time_eval=time_eval,
                 time_limit=time_limit, num_bots=num_bots, layout=layout, fitness=fitness,
                 file_fitness=fitness_file, file_template=template, noise=noise, lidar=lidar)
    g = load_genome_file(genome, prep.template, rank)
    cfg = prep.cfg
    out.print(f"genome {genome} · world {prep.world.name} · fitness {prep.fitness_source} · "
              f"{cfg.time_eval:g} s per evaluation · seed {cfg.seed}")
    if targets is not None and trace is not None:
        raise DseError("--trace cannot be combined with --targets; trace one world at a time")
    if targets is not None:
        report = evaluate_on_targets(prep, g, cfg.seed, load_targets(targets))
    else:
        report = evaluate_genome(prep, g, cfg.seed, repeats, trace_path=trace, gui=gui)
    _render_results(prep, report, cfg.seed)
    if trace is not None:
        out.print(f"trace written to {trace}")
    if not report.fitnesses:
        raise typer.Exit(1)


app.command("test-eval", help="Evaluate a genome in a world and print its fitness (alias of eval-genome).")(
    eval_genome)


@app.command("test-fit")
@user_errors
def test_fit(
    config: ConfigOpt = None, fitness: FitnessOpt = None, fitness_file: FitnessFileOpt = None,
    world: WorldOpt = None, worlds_dir: WorldsDirOpt = None,
    behaviour: Annotated[Optional[str], typer.Option(help="run this behaviour of the set all the time "
                                                     "[default: forward]")] = None,
    genome: Annotated[Optional[Path], typer.Option(help="run this genome instead of a fixed behaviour")] = None,
    time_eval: TimeEvalOpt = None, time_limit: TimeLimitOpt = None,
    time_factor: Annotated[float, typer.Option(min=0.0, help="simulated seconds per wall second (the "
                                               "original's RTF); 0 = as fast as possible")] = 0.0,
    interval: Annotated[float, typer.Option(min=0.01, help="print the fitness every this many simulated "
                                            "seconds")] = 5.0,
    seed: SeedOpt = None, template: TemplateOpt = None, noise: NoiseOpt = None,
) -> None:
    """Exercise a fitness function (built-in or plug-in) on a fixed behaviour or a genome."""
    from .evaluate import evaluate_genome, fixed_behaviour_genome, load_genome_file

    if genome is not None and behaviour is not None:
        raise DseError("give either --behaviour or --genome, not both")
    prep = _load(config, world=world, worlds_dir=worlds_dir, seed=seed, time_eval=time_eval,
                 time_limit=time_limit, fitness=fitness, file_fitness=fitness_file, file_template=template,
                 noise=noise, num_bots=1)
    g = load_genome_file(genome, prep.template) if genome else fixed_behaviour_genome(prep, behaviour or "forward")
    what = f"genome {genome}" if genome else f"behaviour '{behaviour or 'forward'}'"
    out.print(f"fitness {prep.fitness_source} · {what} · world {prep.world.name} · "
              f"{prep.cfg.time_eval:g} s · seed {prep.cfg.seed}")

    def sample(t: float, comps: dict[str, float]) -> None:
        parts = "  ".join(f"{k} {v:8.3f}" for k, v in comps.items())
        out.print(f"t {t:7.2f} s  {parts}")

    report = evaluate_genome(prep, g, prep.cfg.seed, 1, time_factor=time_factor, history_every_s=interval,
                             on_sample=sample)
    r = report.results[0]
    if r.status == "FAIL":
        err.print(f"the fitness function failed: {r.message}", markup=False)
        err.print(r.traceback.rstrip(), markup=False)
        raise typer.Exit(1)
    out.print("final: " + "  ".join(f"{k} {v:.3f}" for k, v in r.components.items()))


def _evolve(**kw: Any) -> None:
    """Evolve FSM controllers: num_worlds world processes with num_bots robots each, the original's
    dist_ea on them; writes runs/<UTC time>[-name]/ (stats.csv, hall_of_fame.json, checkpoint.json,
    events.jsonl, config.toml, versions.json)."""
    import signal

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from . import config as cfgmod
    from . import run

    config, run_dir, resume, name = kw.pop("config"), kw.pop("run_dir"), kw.pop("resume"), kw.pop("name")
    dry, quiet = kw.pop("dry_run"), kw.pop("quiet")
    for k in ("file_fitness", "file_template", "file_evolver", "file_start_genome", "file_targets"):
        if kw.get(k) is not None:
            kw[k] = str(kw[k])
    given = {k: v for k, v in kw.items() if v is not None}
    if resume is not None:
        cfg = cfgmod.DEFAULTS
    else:
        cfg = cfgmod.load(config, given)
    p = run.plan(cfg, run_dir, resume, name, given)
    cfg = p.cfg
    if dry:
        out.print(run.dry_run(p))
        return
    signal.signal(signal.SIGTERM, _raise_interrupt)
    total = cfg.num_generations + 1
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[info]}"), TimeRemainingColumn(), console=out, disable=quiet)
    if not quiet:
        out.print(f"{'resuming' if p.resumed else 'evolving'} in {p.run_dir} · world {p.prep.world.name} · "
                  f"fitness {p.prep.fitness_source} · {cfg.num_worlds} world(s) x {cfg.num_bots} bot(s) · "
                  f"seed {cfg.seed}")
    t0 = time.perf_counter()
    with progress:
        task = progress.add_task("generation", total=total, completed=p.evolution.generation, info="starting worlds")

        def on_generation(row: Any, evo: Any) -> None:
            info = (f"best {_fmt(row.fitness_max)} mean {_fmt(row.fitness_mean)} · {row.evals_per_s:.1f} evals/s"
                    f" · failures {sum(r.failures for r in evo.rows)}")
            progress.update(task, completed=evo.generation, info=info)

        evo = run.execute(p, on_generation)
    best = evo.hall_of_fame[0] if evo.hall_of_fame else None
    table = Table(box=None, show_header=False, pad_edge=False)
    table.add_row("run directory", str(p.run_dir))
    table.add_row("generations", f"{evo.generation} ({len(evo.rows)} this time, {time.perf_counter() - t0:.1f} s)")
    if best is not None:
        table.add_row("best individual", f"uid {best.uid}: fitness {best.fitness:.3f} over {best.num_evals} "
                      f"evaluation(s), age {best.age}")
    failures = sum(r.failures for r in evo.rows)
    table.add_row("failures / retries / restarts", f"{failures} / {sum(r.retries for r in evo.rows)} / "
                  f"{sum(r.restarts for r in evo.rows)} (events.jsonl)")
    table.add_row("look at the best", f"dse test-eval {p.run_dir}/hall_of_fame.json --rank 1 --world {cfg.world}")
    if not quiet:
        out.print(table)
    out.print(str(p.run_dir))


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _evolve_signature() -> inspect.Signature:
    """Every configuration key is a flag of the same name, next to the run's own options."""
    from .config import FIELDS

    kw = inspect.Parameter.KEYWORD_ONLY
    params = [
        inspect.Parameter("config", kw, default=None, annotation=ConfigOpt),
        inspect.Parameter("run_dir", kw, default=None, annotation=Annotated[Optional[Path], typer.Option(
            help="where to write the run [default: runs/<UTC time>[-NAME]]")]),
        inspect.Parameter("resume", kw, default=None, annotation=Annotated[Optional[Path], typer.Option(
            help="continue the stopped or killed run in this run directory (num_generations may be raised)")]),
        inspect.Parameter("name", kw, default=None, annotation=Annotated[Optional[str], typer.Option(
            help="a suffix for the run directory's name")]),
        inspect.Parameter("dry_run", kw, default=False, annotation=Annotated[bool, typer.Option(
            help="validate everything, build one world and exit")]),
        inspect.Parameter("quiet", kw, default=False, annotation=Annotated[bool, typer.Option(
            help="no progress display; print only the run directory")]),
    ]
    for name, f in FIELDS.items():
        if name == "fitness_params":
            continue
        m, flag = f.metadata, "--" + name.replace("_", "-")
        default = getattr(DEFAULTS, name)
        shown = "the template's" if default is None else default
        help_ = f"{m['help']}{' [' + m['unit'] + ']' if m['unit'] else ''} [default: {shown}]"
        decl: tuple[str, ...] = (f"{flag}/--no-{name.replace('_', '-')}",) if m["type"] is bool else (flag,)
        if name.startswith("file_"):  # --file-evolver is also --evolver-file, as the other commands say it
            decl += ("--" + name[5:].replace("_", "-") + "-file",)
        ann = Annotated[Optional[m["type"]], typer.Option(*decl, help=help_, show_default=False)]  # type: ignore
        params.append(inspect.Parameter(name, kw, default=None, annotation=ann))
    return inspect.Signature(params)


def evolve(**kw: Any) -> None:
    user_errors(_evolve)(**kw)


evolve.__signature__ = _evolve_signature()  # type: ignore[attr-defined]
evolve.__doc__ = _evolve.__doc__
app.command("evolve")(evolve)


def main() -> None:
    app(prog_name="dse")


if __name__ == "__main__":
    main()

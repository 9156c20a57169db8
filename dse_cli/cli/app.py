"""The Typer app, its shared options and console, and the one place that turns a DseError into a
one-line message and an exit code."""

from __future__ import annotations

import functools
import math
import sys
from pathlib import Path
from typing import Annotated, Any, Callable, Optional

import typer
from rich.console import Console
from rich.table import Table

from ..errors import ConfigError, DseError, Interrupted, readable, write_error
from ..version import __version__

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None, pretty_exceptions_enable=False,
                  help="dse: driving swarm evolution. Evolve and evaluate FSM controllers for "
                       "TurtleBot3 robots in headless PyBullet worlds.")
out = Console(highlight=False, soft_wrap=True, width=None if sys.stdout.isatty() else 200)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def print_table(table: Table) -> None:
    """A table; into a file or a pipe without the spaces rich pads every cell with up to its column's
    width (the last column's made each line of a summary as wide as its widest)."""
    if out.is_terminal:
        out.print(table)
        return
    with out.capture() as captured:
        out.print(table)
    for line in captured.get().split("\n")[:-1]:
        out.print(line.rstrip(), markup=False, highlight=False)


def std_text(std: float, n: int, fmt=lambda v: f"{v:.3f}") -> str:
    """A standard deviation as printed: none from one sample ("n/a (1 sample)"), never a 0.000."""
    return "n/a (1 sample)" if n == 1 else fmt(std)


def _version(value: bool) -> None:
    if value:
        out.print(f"dse {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                                help="print the version and exit")] = False) -> None:
    from ..backends.corecache import configure

    _, note = configure()  # where the compiled core is cached, decided before anything imports Numba
    if note:
        err.print(f"note: {note}", markup=False)


def user_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """A DseError becomes one line on stderr and its exit code; anything else is our bug."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except DseError as exc:
            err.print(f"{'' if isinstance(exc, Interrupted) else 'error: '}{readable(str(exc))}", markup=False,
                      soft_wrap=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt:
            err.print("interrupted")
            raise typer.Exit(130) from None
        except OSError as exc:  # a place the user named cannot be used (no such folder, a file, read-only)
            if exc.filename is None:
                raise
            err.print(f"error: {write_error(exc.filename, exc)}", markup=False, soft_wrap=True)
            raise typer.Exit(2) from None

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
TimeTimeoutOpt = Annotated[Optional[float], typer.Option(
    help="wall-clock deadline of one evaluation (s): a plug-in still running then is stopped and the "
    "evaluation is a TIMEOUT [default: 120]")]
NumBotsOpt = Annotated[Optional[int], typer.Option(help="robots per world; repeats run on them side by side "
                                                   "[default: 1]")]
LayoutOpt = Annotated[Optional[str], typer.Option(help="isolated (each bot its own arena) or shared "
                                                  "[default: isolated]")]
FitnessOpt = Annotated[Optional[str], typer.Option(help="fitness: driver, gate, or a plug-in class name "
                                                   "[default: the template's, driver]")]
# One flag per configuration key (--file-fitness is file_fitness); the names the original and earlier dse
# gave them are declared aliases of the same option, never a second parameter.
ALIASES = {"file_fitness": ("--fitness-file",), "file_template": ("--template", "--template-file"),
           "file_evolver": ("--evolver-file",), "file_start_genome": ("--start-genome-file",),
           "file_targets": ("--targets-file", "--targets")}


def flags_of(key: str) -> tuple[str, ...]:
    """The flag of a configuration key and its declared aliases."""
    return ("--" + key.replace("_", "-"), *ALIASES.get(key, ()))


FitnessFileOpt = Annotated[Optional[Path], typer.Option(*flags_of("file_fitness"), help="fitness plug-in file "
                                                        "(a FitnessFunction subclass)")]
TemplateOpt = Annotated[Optional[Path], typer.Option(*flags_of("file_template"), help="genome template "
                                                     "[default: templates/fsm_template.json]")]
NoiseOpt = Annotated[Optional[bool], typer.Option("--noise/--no-noise", help="sensor and actuation noise "
                                                  "as the world sets it [default: on]")]
ModelsPathOpt = Annotated[Optional[list[str]], typer.Option(
    metavar="DIR", help="folder holding Gazebo models (model://NAME); may be repeated; searched before "
                        "GAZEBO_MODEL_PATH, GZ_SIM_RESOURCE_PATH and the world file's folder")]
MapWallHeightOpt = Annotated[Optional[float], typer.Option(help="height of a ROS map's walls (m) [default: 0.5]")]
MapUnknownOpt = Annotated[Optional[str], typer.Option(help="a ROS map's unknown cells: wall or free "
                                                      "[default: wall]")]
StrictOpt = Annotated[Optional[bool], typer.Option("--strict/--no-strict", help="an SDF element dse cannot "
                                                   "use is an error, not a warning [default: off]")]
LidarOpt = Annotated[Optional[str], typer.Option(help="lidar caster: analytic or pybullet "
                                                 "[default: analytic]")]
PhysicsOpt = Annotated[Optional[str], typer.Option(help="robot physics: kinematic (fast, motor-limited exact "
                                                   "arcs) or dynamic (PyBullet wheel dynamics) [default: kinematic]")]
RankOpt = Annotated[Optional[int], typer.Option(min=1, help="entry of a hall_of_fame.json or run directory "
                                                 "(1 = first) [default: the best: the best post-evaluated one "
                                                 "when the run was post-evaluated, else 1]", show_default=False)]


def load_prepared(config: Optional[Path], warn: bool = True, **flags: Any) -> Any:
    """Flags over the config file over defaults, a fresh seed when none is set, then everything an
    evaluation needs (Prepared), its world's warnings printed unless `warn` is False; flags that are None
    were not given."""
    from .. import config as cfgmod
    from ..episodes.assembly import discover, prepare
    from ..seeds import fresh_seed

    given = _flag_values(flags)
    cfg, found = discover(cfgmod.load(config, given))
    if cfg.seed < 0:
        cfg = cfg.replace(seed=fresh_seed())
    prep = prepare(cfg, {**flag_origins(given), **found})
    if warn:
        print_world_warnings(prep.world)
    return prep


def flag_origins(given: dict[str, Any]) -> dict[str, str]:
    """Where each key given on the command line came from: its flag."""
    return {k: "--" + k.replace("_", "-") for k, v in given.items() if v is not None}


def _flag_values(flags: dict[str, Any]) -> dict[str, Any]:
    """The flags as config keys: --time-limit is time_eval, paths are strings."""
    flags = dict(flags)
    if None not in (flags.get("time_eval"), flags.get("time_limit")) and flags["time_eval"] != flags["time_limit"]:
        raise ConfigError(f"--time-eval {flags['time_eval']:g} and --time-limit {flags['time_limit']:g} are the "
                          "same setting (the original's name for it); give one of them")
    if flags.get("time_eval") is None:
        flags["time_eval"] = flags.pop("time_limit", None)
    flags.pop("time_limit", None)
    for k in ("file_fitness", "file_template"):
        if flags.get(k) is not None:
            flags[k] = str(flags[k])
    join_models_path(flags)
    return flags


def load_run(run_dir: Optional[Path], config: Optional[Path], fixed: Optional[dict[str, Any]] = None,
              genome: Optional[Path] = None, **flags: Any) -> tuple[Any, str]:
    """As load_prepared, but for a run (a run directory or its hall_of_fame.json) its own config.toml, or the
    --config given instead, under the flags given and what the command fixes; a fresh seed unless
    --seed. Also the header note that says where the settings came from ("" when not from a run). A
    genome file outside a run whose behaviour set needs another template than the default, when neither
    a flag nor the config file names one, gets the shipped template of its set, and the note says so."""
    if run_dir is None:
        prep = load_prepared(config, False, **flags, **(fixed or {}))
        auto = genome_file_template(genome) if genome is not None and not prep.cfg.file_template else None
        if auto is None:
            print_world_warnings(prep.world)  # (once: not again for the template chosen below)
            return prep, ""
        return (load_prepared(config, **{**flags, "file_template": auto}, **(fixed or {})),
                f"template {auto.name} (the shipped one of its behaviour set)")
    from ..episodes.assembly import prepare
    from ..run import runs
    from ..seeds import fresh_seed

    given = _flag_values(flags)
    cfg, note = runs.settings(run_dir, given, config, fixed)
    if given.get("seed") is None:
        cfg = cfg.replace(seed=fresh_seed())
    prep = prepare(cfg)
    print_world_warnings(prep.world)
    return prep, note


def genome_file_template(path: Path) -> Optional[Path]:
    """For a genome file outside a run whose behaviour set is not the default template's (e.g. a follow_6
    genome exported from an arena_gate run): the shipped template of its set, if there is one."""
    import json

    from ..resources import shipped_template_of
    from ..template import load_template

    try:
        data = json.loads(path.read_text()) if path.is_file() else None
    except (OSError, ValueError, RecursionError):
        return None  # the genome loader says what is wrong with it
    if isinstance(data, dict) and isinstance(data.get("individuals"), list) and data["individuals"]:
        first = data["individuals"][0]
        data = first.get("genome") if isinstance(first, dict) else None
    bset = data.get("behaviour_set") if isinstance(data, dict) else None
    if not isinstance(bset, str) or bset == load_template(None).spec.behaviour_set:
        return None
    return shipped_template_of(bset)


def join_models_path(flags: dict[str, Any]) -> None:
    """Repeated --models-path DIR flags as the one models_path key (folders joined by os.pathsep)."""
    import os

    if flags.get("models_path"):
        flags["models_path"] = os.pathsep.join(flags["models_path"])
    else:
        flags.pop("models_path", None)


def print_world_warnings(spec: Any) -> None:
    """What an import skipped or changed, and an imported world that is not closed around its spawn pose
    (the probe casts rays with the compiled caster: only where there is imported geometry to probe)."""
    lines = list(spec.warnings)
    if spec.parts:
        from ..backends.corecache import ensure_compiled
        from ..sim.worldcheck import open_arena

        ensure_compiled()
        lines.append(open_arena(spec))
    for w in lines:
        if w:
            err.print(f"warning: {w}", markup=False)


def fitness_text(x: float) -> str:
    return "FAIL" if math.isnan(x) else f"{x:.3f}"



# a command that imported one of these ends through the interpreter's teardown: their C side cleans up
# at its end (Ray's core worker, Cyclone DDS's domain)
TEARDOWN_PACKAGES = ("ray", "cyclonedds")  # (rclpy is never dse's: a plug-in that imports it counts as a plug-in)


def main() -> None:
    """The `dse` command. One that ran only dse's code (no user's plug-in, no Ray or DDS) ends without the
    interpreter's teardown of every module (proctree.end_quickly: ~0.1-0.4 s of CPU with Numba and
    PyBullet loaded, in every test-eval); its threads, atexit handlers and output are seen to as ever."""
    from ..plugins import MODULE_PREFIX
    from ..proctree import end_quickly, stop_resource_tracker

    status: object = 0
    try:
        app(prog_name="dse")
    except SystemExit as done:
        status = done.code
    finally:  # every world is closed by now: end multiprocessing's helper too, or it outlives us as a zombie
        stop_resource_tracker()
    teardown = any(name.startswith(MODULE_PREFIX) or name.partition(".")[0] in TEARDOWN_PACKAGES
                   for name in list(sys.modules))  # a plug-in may have left a file unclosed: its buffer
    if not teardown and (status is None or isinstance(status, int)):
        end_quickly(status or 0)
    raise SystemExit(status)

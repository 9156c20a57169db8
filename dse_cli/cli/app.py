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

from .. import __version__
from ..errors import DseError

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
PhysicsOpt = Annotated[Optional[str], typer.Option(help="robot physics: kinematic (fast, motor-limited exact "
                                                   "arcs) or dynamic (PyBullet wheel dynamics) [default: kinematic]")]


def _load(config: Optional[Path], **flags: Any) -> Any:
    """Flags over the config file over defaults, a fresh seed when none is set, then everything an
    evaluation needs (Prepared); flags that are None were not given."""
    from .. import config as cfgmod
    from ..evaluate import fresh_seed, prepare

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



def main() -> None:
    app(prog_name="dse")

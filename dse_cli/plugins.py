"""Finding and loading a user's plug-in files (evolver.py, fitness.py) and choosing the fitness
(a built-in or a plug-in class: fitness_factory), with clear errors.

One rule for both plug-ins (`discover`): a plug-in is the file its key names (file_evolver /
--evolver-file, file_fitness / --fitness-file); when the key is empty, the working directory's
./evolver.py or ./fitness.py is used when it is there, as in the original. The only way to keep a
present ./fitness.py out is to choose a built-in fitness by name (fitness = "driver" or "gate"); a
present ./evolver.py is kept out by removing (or renaming) it. The rule is applied once, when a run
starts or a command runs without a run directory, and the files found are named in the resolved
configuration (absolute paths), so a run's config.toml says which plug-ins it used and a resume or a
tool given the run never picks up another folder's files.

A plug-in is code the user chose to run: it is imported as a module from its file, with its name
`config` bound to the configuration it is loaded for (what `from dse_cli.config import config` gives
it; one module per file and configuration), and any problem (missing file, syntax error, an
exception while importing, no suitable class) becomes a one-line PluginError naming the file and line.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.machinery
import importlib.util
import inspect
import json
import sys
import traceback
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, Callable, Iterable

from .config import PLUGIN_NAME, Config
from .errors import ConfigError, DseError, GenomeError, PluginError, closest
from .fitness import BUILTINS, FitnessFunction
from .genome import Genome, GenomeSpec, genome_from_dict, genome_to_dict
from .resources import shown

if TYPE_CHECKING:
    from .template import Template

# the plug-in keys and the working-directory file each falls back to
WORKING_DIR = {"file_evolver": "evolver.py", "file_fitness": "fitness.py"}
MODULE_PREFIX = "dse_plugin_"  # the start of every loaded plug-in's name in sys.modules


def discover(cfg: Config, builtin_fitnesses: Iterable[str] = tuple(BUILTINS),
             cwd: Path | None = None) -> tuple[Config, dict[str, str]]:
    """`cfg` with the plug-ins of the working directory named (see the module's rule), and what was
    found: {key: "found in the working directory"}."""
    cwd = cwd or Path.cwd()
    found: dict[str, str] = {}
    for key, name in WORKING_DIR.items():
        if getattr(cfg, key) or not (cwd / name).is_file():
            continue
        if key == "file_fitness" and cfg.fitness in set(builtin_fitnesses):
            continue  # a built-in chosen by name wins over ./fitness.py
        found[key] = str((cwd / name).resolve())
    origins = {k: f"./{WORKING_DIR[k]}, found in the working directory" for k in found}
    return (cfg.replace(**found) if found else cfg), origins


def describe(cfg: Config, fitness_source: str, origins: dict[str, str]) -> list[str]:
    """The plug-ins (and custom files) a run uses, each with where it came from, for header lines:
    the fitness always, the evolver and the template when they are the user's."""
    parts = [f"fitness {fitness_source}"]
    if cfg.file_evolver:
        parts.append(f"evolver Evolver from {cfg.file_evolver} ({origins.get('file_evolver', 'the config file')})")
    if cfg.file_template:
        parts.append(f"template {shown(cfg.file_template)} ({origins.get('file_template', 'the config file')})")
    if cfg.file_evolver and cfg.file_start_genome:
        parts.append(f"start genome {cfg.file_start_genome} ({origins.get('file_start_genome', 'the config file')})")
    return parts


class _FromSource(importlib.machinery.SourceFileLoader):
    """A plug-in is compiled from its source at every load, never from a cached .pyc, and no
    __pycache__ is written beside it: what runs is the file whose sha256 the run records (a .pyc is
    trusted by its source's size and mtime in whole seconds, and an edit within the same second that
    keeps the size would run the old code), and the user's folder keeps only what they put there."""

    def get_code(self, fullname: str) -> Any:
        return self.source_to_code(self.get_data(self.path), self.path)


def load_module(path: Path, kind: str, cfg: Config) -> ModuleType:
    """The plug-in file as a module whose `config` is `cfg` (imported once per file and configuration)."""
    path = Path(path)
    if not path.is_file():
        raise PluginError(f"{kind} plug-in {path} not found")
    made_for = json.dumps(dataclasses.asdict(cfg), sort_keys=True, default=str)
    digest = hashlib.sha256(f"{path.resolve()}\0{made_for}".encode()).hexdigest()[:12]
    name = f"{MODULE_PREFIX}{kind}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path, loader=_FromSource(name, str(path.absolute())))
    if spec is None or spec.loader is None:
        raise PluginError(f"{path}: cannot be loaded as a Python module")
    module = importlib.util.module_from_spec(spec)
    setattr(module, PLUGIN_NAME, cfg)  # what its `from dse_cli.config import config` hands back
    try:
        spec.loader.exec_module(module)
    except SyntaxError as exc:
        raise PluginError(f"{path}:{exc.lineno}: syntax error: {exc.msg}") from None
    except BaseException as exc:  # its code ran: what it opened is its own, so the command ends as any
        sys.modules[f"{name}_failed"] = module  # Python program does (cli.app.main); a next load runs it anew
        if not isinstance(exc, Exception):  # SystemExit, KeyboardInterrupt: as they are
            raise
        raise PluginError(f"{path}:{_plugin_line(exc, path)}: {type(exc).__name__} while loading the "
                          f"{kind} plug-in: {exc}") from None
    sys.modules[name] = module
    return module


def _plugin_line(exc: BaseException, path: Path) -> str:
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if Path(f.filename).resolve() == path.resolve()]
    return str(frames[-1].lineno) if frames else "?"


def find_class(module: ModuleType, path: Path, base: type, name: str | None, kind: str) -> type:
    """The class `name` from the plug-in, or its single subclass of `base` when name is None."""
    found = {n: c for n, c in vars(module).items()
             if isinstance(c, type) and issubclass(c, base) and c.__module__ == module.__name__}
    if name:
        if name not in vars(module) or not isinstance(vars(module)[name], type):
            raise PluginError(f"{path}: no class '{name}'{closest(name, list(found))}; "
                              f"{kind} classes here: {', '.join(found) or 'none'}")
        return vars(module)[name]
    if len(found) != 1:
        what = "no class derived from" if not found else f"{len(found)} classes ({', '.join(found)}) derived from"
        raise PluginError(f"{path}: {what} {base.__module__}.{base.__name__}; "
                          f"{'define one' if not found else 'name one with --fitness NAME'}")
    return next(iter(found.values()))


def load_evolver(cfg: Config) -> object | None:
    """The user's Evolver from cfg.file_evolver (see `discover` for ./evolver.py), else None (built-in operators)."""
    if not cfg.file_evolver:
        return None
    path = Path(cfg.file_evolver)
    module = load_module(path, "evolver", cfg)
    cls = find_class(module, path, object, "Evolver", "evolver")
    try:
        evolver = cls()
    except Exception as exc:
        raise PluginError(f"{path}: Evolver(): {type(exc).__name__}: {exc}") from None
    for method in ("start_genome", "reproduce"):
        if not callable(getattr(evolver, method, None)):
            raise PluginError(f"{path}: class Evolver has no method {method}(); it needs start_genome() and "
                              "reproduce(genomes)")
    return evolver


def _evolver_name(evolver: object, method: str) -> str:
    try:
        where = inspect.getfile(type(evolver))
    except (TypeError, OSError):
        where = type(evolver).__module__
    return f"{where}: Evolver.{method}()"


def call_evolver(evolver: object, method: str, args: tuple[Any, ...], spec: GenomeSpec) -> Genome:
    """Call Evolver.start_genome() or reproduce(genomes) (or reproduce(*genomes)) and validate the genome
    it returns (a dict or a Genome) against spec; any problem is a PluginError naming file and method."""
    fn = getattr(evolver, method)
    try:
        if method == "reproduce" and not any(p.kind is inspect.Parameter.VAR_POSITIONAL
                                             for p in inspect.signature(fn).parameters.values()):
            value = fn(list(args))
        else:
            value = fn(*args)
    except DseError:
        raise
    except Exception as exc:
        raise PluginError(f"{_evolver_name(evolver, method)} raised {type(exc).__name__}: {exc}") from None
    if not isinstance(value, (dict, Genome)):
        raise PluginError(f"{_evolver_name(evolver, method)} returned {type(value).__name__}, not a genome "
                          "(a genome dict or a dse_cli.genome.Genome)")
    try:
        return genome_from_dict(genome_to_dict(value) if isinstance(value, Genome) else value, spec, "genome")
    except GenomeError as exc:
        raise PluginError(f"{_evolver_name(evolver, method)} returned an invalid genome: {exc}") from None


class FitnessMaker:
    """A zero-argument maker of one fitness class, each made with the run's configuration (`cfg`, set
    before the class's own __init__ runs, so a plug-in whose __init__ takes no configuration has it too)."""

    def __init__(self, cls: type[FitnessFunction], cfg: Config) -> None:
        self.cls, self.cfg, self.__name__ = cls, cfg, cls.__name__
        self.OBJECTIVES: dict[str, str] = dict(getattr(cls, "OBJECTIVES", {}))

    def __call__(self) -> FitnessFunction:
        made = self.cls.__new__(self.cls)
        made.cfg = self.cfg
        made.__init__()  # type: ignore[misc]
        return made


def fitness_factory(cfg: Config, tmpl: Template) -> tuple[Callable[[], FitnessFunction], str]:
    """A zero-argument maker of the configured fitness function, made with `cfg` (a built-in, or the
    class of the plug-in cfg.file_fitness names, imported and made once to check it), and where it comes from."""
    name = cfg.fitness or tmpl.fitness
    path = Path(cfg.file_fitness) if cfg.file_fitness else None
    if path is None and name in BUILTINS:
        return FitnessMaker(BUILTINS[name], cfg), f"built-in '{name}'"
    if path is None:
        raise ConfigError(f"fitness: '{name}' is not a built-in fitness{closest(name, list(BUILTINS))} "
                          f"(built-in: {', '.join(BUILTINS)}) and there is no fitness plug-in; give "
                          "--fitness-file PATH, or put a fitness.py in the working directory")
    module = load_module(path, "fitness", cfg)
    cls = find_class(module, path, FitnessFunction, name if cfg.fitness else None, "fitness")
    if not issubclass(cls, FitnessFunction):
        raise PluginError(f"{path}: class {cls.__name__} does not derive from dse_cli.fitness.FitnessFunction")
    maker = FitnessMaker(cls, cfg)
    try:
        maker()
    except DseError:
        raise
    except Exception as exc:
        raise PluginError(f"{path}: {cls.__name__}() raised {type(exc).__name__}: {exc}") from None
    return maker, f"{cls.__name__} from {path}"

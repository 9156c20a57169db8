"""Loading a user's plug-in file (fitness.py, evolver.py) from a path, with clear errors.

A plug-in is code the user chose to run: it is imported as a module from its file, and any
problem (missing file, syntax error, an exception while importing, no suitable class) becomes a
one-line PluginError naming the file and line.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import sys
import traceback
from pathlib import Path
from types import ModuleType
from typing import Any

from .config import Config
from .errors import DseError, GenomeError, PluginError, closest
from .genome import Genome, GenomeSpec, genome_from_dict, genome_to_dict


def load_module(path: Path, kind: str) -> ModuleType:
    path = Path(path)
    if not path.is_file():
        raise PluginError(f"{kind} plug-in {path} not found")
    digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
    name = f"dse_plugin_{kind}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise PluginError(f"{path}: cannot be loaded as a Python module")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except SyntaxError as exc:
        raise PluginError(f"{path}:{exc.lineno}: syntax error: {exc.msg}") from None
    except Exception as exc:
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
    """The user's Evolver: cfg.file_evolver, else ./evolver.py when present, else None (built-in operators)."""
    if cfg.file_evolver:
        path = Path(cfg.file_evolver)
    elif Path("evolver.py").is_file():
        path = Path("evolver.py")
    else:
        return None
    module = load_module(path, "evolver")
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

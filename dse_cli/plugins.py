"""Loading a user's plug-in file (fitness.py, evolver.py) from a path, with clear errors.

A plug-in is code the user chose to run: it is imported as a module from its file, and any
problem (missing file, syntax error, an exception while importing, no suitable class) becomes a
one-line PluginError naming the file and line.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
import traceback
from pathlib import Path
from types import ModuleType

from .errors import PluginError, closest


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

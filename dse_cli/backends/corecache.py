"""The compiled simulation core (Numba, ``cache=True``): where its cache lives, and compiling it once.

Where. Numba keeps compiled code beside the sources (``dse_cli/episodes/__pycache__``, ``dse_cli/sim/__pycache__``),
else in ``~/.cache/numba``; when neither can be written it fails at import (``cannot cache function
'hypot'``). `configure` decides before Numba is imported: the install's own folders when they are
writable, else ``$NUMBA_CACHE_DIR`` set to ``$XDG_CACHE_HOME/dse`` (``~/.cache/dse``), else to a private
folder in the temporary directory. It only ever sets the environment variable, so world processes
(spawned: they inherit the environment) and Ray workers of this node use the same cache; a process
that starts dse afresh (another node's Ray worker) decides the same way on its own.

Once. A world process that finds no cache compiles the core itself (20–50 s idle, minutes on a busy
machine), and num_worlds of them would compile the same code at once. `ensure_compiled` compiles it
before any world starts and before any evaluation in the calling process, under an exclusive file lock
in the cache folder (a second dse waits for the first, then loads what it wrote), and leaves a stamp
named by the install, Python, Numba and the machine type, and by the hash of the core's sources, so that the
check costs a few milliseconds afterwards.

Afresh. Numba's cache checks only the file a function is defined in (numba#1833), while cycle.advance
inlines kinematic's, lidar's and contact's functions and freezes constants of robot.py and limits.py: an
edit of those alone would leave advance's old machine code in use. So the core's sources are the core
modules and every dse module they import at module level (`core_sources`); when they differ from the
stamp's, the core is compiled afresh in a new process (`compile_afresh`: every cached function of the
core forgotten first, where no dispatcher has loaded any of it), and the install's other stamps are
deleted first, so that returning to earlier sources compiles again too. Only a developer's checkout
sees this; an install's sources do not change under its cache. (A process that was running before the
edit keeps the code it loaded.) A Ray world actor makes sure of it on its own node before its world,
so a node with a checkout of its own compiles its edit there.
"""

from __future__ import annotations

import ast
import fcntl
import hashlib
import os
import platform
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Mapping, MutableMapping

from ..errors import CompileError

PACKAGE = Path(__file__).resolve().parent.parent  # dse_cli
CORE_MODULES = ("sim.kinematic", "sim.lidar", "sim.contact", "episodes.cycle")  # the modules with cached code
CORE_FOLDERS = tuple(sorted({m.partition(".")[0] for m in CORE_MODULES}))  # where they are: episodes, sim
# the install's own folders the cache needs: the stamp and its lock in the package's __pycache__, the
# code in the core folders' (each __pycache__ made here when missing: nothing else makes the first)
OWN_FOLDERS = (".", *CORE_FOLDERS)
ENV = "NUMBA_CACHE_DIR"
NOTE_ENV = "DSE_CORE_CACHE_NOTE"  # the fallback's note, for the one process that prints it
COMPILING = "compiling the simulation core, once per install"
# the stamps of dse 0.9 and before (a hash of every source, with and without a prefix): never valid again
LEGACY_STAMPS = ("dse-core-" + "[0-9a-f]" * 32 + ".ok", "dse-core-" + "[0-9a-f]" * 8 + "-" + "[0-9a-f]" * 32 + ".ok")


def _writable(folder: Path) -> bool:
    """Whether files can be created in `folder` (made when missing), tried as Numba tries it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
        return True
    except OSError:
        return False


def _private_temp(environ: Mapping[str, str]) -> Path:
    """A folder of this user's in the temporary directory: made 0700, and used only when it is ours and
    no one else can write it (the cache holds pickled code that Numba loads)."""
    base = Path(environ.get("TMPDIR") or tempfile.gettempdir())
    path = base / f"dse-core-cache-{os.getuid()}"
    try:
        path.mkdir(mode=0o700, exist_ok=True)
        st = path.lstat()
        if st.st_uid == os.getuid() and not st.st_mode & 0o022 and path.is_dir() and not path.is_symlink():
            return path
    except OSError:
        pass
    return Path(tempfile.mkdtemp(prefix="dse-core-cache-", dir=base if base.is_dir() else None))


def _user_dir(environ: Mapping[str, str]) -> Path | None:
    xdg = environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg) / "dse"
    home = environ.get("HOME")
    return Path(home) / ".cache" / "dse" if home else None


def choose(environ: Mapping[str, str], package: Path | None = None) -> tuple[Path | None, str]:
    """The folder of the cache and the stamp (None: the install's own folders, which Numba finds by
    itself), and a note for the user ('' when nothing is unusual)."""
    package = package or PACKAGE
    given = environ.get(ENV)
    if given and _writable(Path(given)):
        return Path(given), ""
    why = f"{ENV}={given} cannot be written; " if given else ""
    if all(_writable(package / sub / "__pycache__") for sub in OWN_FOLDERS):
        return None, why and f"{why}using {package}'s own __pycache__"
    user = _user_dir(environ)
    if user is not None and _writable(user):
        return user, f"{why}the simulation core's cache cannot be written in {package}; using {user}"
    temp = _private_temp(environ)
    return temp, (f"{why}the simulation core's cache can be written neither in {package} nor in "
                  f"{user or '$HOME'}; using {temp} (lost at reboot; set {ENV} to a writable folder to keep it)")


def configure(environ: MutableMapping[str, str] = os.environ) -> tuple[Path, str]:
    """Decide where the cache lives, before Numba is imported (it reads NUMBA_CACHE_DIR once), setting
    or unsetting NUMBA_CACHE_DIR to say so; returns the folder of the stamp and the note (one line for
    the user, '' when nothing is unusual). A child finds what its parent decided in its environment."""
    if NOTE_ENV in environ:  # decided by the process that started this one
        return Path(environ.get(ENV) or PACKAGE / "__pycache__"), environ[NOTE_ENV]
    folder, note = choose(environ)
    if folder is None:
        environ.pop(ENV, None)
    else:
        environ[ENV] = str(folder)
    environ[NOTE_ENV] = note
    if "numba" in sys.modules:  # imported already (a plug-in, a library user): make it read it again
        from numba.core import config as numba_config

        numba_config.reload_config()
    return folder or PACKAGE / "__pycache__", note


def _module_file(package: Path, name: str) -> Path | None:
    """The source of dse module `name` ('' is the package itself, 'sim.world' its sim/world.py)."""
    base = package.joinpath(*name.split(".")) if name else package
    for path in (base / "__init__.py", base.with_suffix(".py")):
        if path.is_file():
            return path
    return None


def _imported_at_import_time(package: Path, name: str, path: Path) -> set[str]:
    """The dse modules that module `name` (at `path`) imports when it is imported: outside its functions."""
    here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found: set[str] = set()
    stack: list[ast.AST] = list(ast.parse(path.read_bytes()).body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        stack.extend(ast.iter_child_nodes(node))
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - node.level + 1] + (node.module.split(".") if node.module else [])
            elif (node.module or "").split(".")[0] == package.name:
                base = node.module.split(".")[1:]  # type: ignore[union-attr]
            else:
                continue
            found.add(".".join(base))
            found.update(".".join([*base, a.name]) for a in node.names)  # `from . import cycle`: a module
        elif isinstance(node, ast.Import):
            found.update(".".join(a.name.split(".")[1:]) for a in node.names if a.name.split(".")[0] == package.name)
    return {m for m in found if _module_file(package, m)}


def core_sources(package: Path | None = None) -> list[Path]:
    """The source files the compiled core can depend on: the core modules and every dse module they
    import at module level, transitively, with the packages they are in (what their compiled functions
    can inline or freeze; a function's own imports run no compiled code)."""
    package = package or PACKAGE
    seen: set[str] = set()
    todo = list(CORE_MODULES)
    while todo:
        name = todo.pop()
        path = _module_file(package, name)
        if name in seen or path is None:
            continue
        seen.add(name)
        parts = name.split(".")
        todo += [".".join(parts[:k]) for k in range(len(parts))]  # '' (dse_cli), then 'sim', ...
        todo += sorted(_imported_at_import_time(package, name, path))
    return sorted(p for p in map(lambda m: _module_file(package, m), seen) if p is not None)


def _install_key(package: Path) -> str:
    """Whose cache Numba's files are besides dse's sources: the install, Python, Numba and the machine
    type. Not the host: hosts sharing an install (NFS) share its index files, so a compile afresh on one
    must delete the others' stamps too (a host's own CPU's code missing is compiled by its worlds)."""
    try:
        numba_version = metadata.version("numba")
    except metadata.PackageNotFoundError:
        numba_version = "?"
    key = f"{package}|{sys.version}|{numba_version}|{platform.machine()}"
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def _sources_hash(package: Path, relative: list[str]) -> str | None:
    """The hash of these source files of `package` (None when one is missing)."""
    h = hashlib.sha256()
    try:
        for rel in relative:
            h.update(rel.encode() + b"\0" + (package / rel).read_bytes())
    except OSError:
        return None
    return h.hexdigest()[:24]


def _holds(stamp: Path, package: Path) -> bool:
    """Whether `stamp` is of the sources there are now: it lists the core's sources it was compiled from;
    when none of them changed, neither did what they import (core_sources, which takes 30 ms, not needed)."""
    try:
        listed = stamp.read_text().splitlines()[1:]
    except OSError:
        return False
    digest = _sources_hash(package, listed)
    return digest is not None and stamp.name.endswith(f"-{digest}.ok")


def ensure_compiled(say: Callable[[str], None] | None = None, compile_fn: Callable[[], None] | None = None) -> bool:
    """Make sure the core of the sources there are now is in the cache, compiling it afresh when it is not
    (one process at a time, the others wait for it); True when this call compiled it. `say` gets the
    progress lines; `compile_fn` is compile_in_child's place (tests, a process that is fresh itself)."""
    if _jit_disabled():
        return False  # the core runs as Python, nothing is compiled or loaded from the cache
    say = say or _stderr
    folder, _ = configure()
    prefix = f"dse-core-{_install_key(PACKAGE)}-"  # this install's stamps: one, normally
    if any(_holds(stamp, PACKAGE) for stamp in folder.glob(f"{prefix}*.ok")):
        return False
    relative = [str(path.relative_to(PACKAGE)) for path in core_sources(PACKAGE)]
    stamp = folder / f"{prefix}{_sources_hash(PACKAGE, relative)}.ok"
    try:
        lock = open(folder / "dse-core.lock", "a")
    except OSError:  # no lock to be had (configure found the folder writable a moment ago): compile unlocked
        lock = None
    try:
        if lock is not None:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                say(f"{COMPILING}: waiting for another dse process that compiles it")
                fcntl.flock(lock, fcntl.LOCK_EX)
        if stamp.is_file():  # the other process compiled it
            return False
        _delete_stamps(folder, prefix)  # what this compile replaces is no longer in the cache
        where = os.environ.get(ENV) or f"{PACKAGE}'s own __pycache__ folders"
        say(f"{COMPILING}: ~20-50 s, longer on a busy machine (cache: {where})")
        t0 = time.monotonic()
        (compile_fn or compile_in_child)()
        try:
            stamp.write_text("\n".join([f"compiled in {time.monotonic() - t0:.1f} s from", *relative]) + "\n")
        except OSError as exc:  # the cache is usable, the stamp not: the next command compiles afresh again
            say(f"{COMPILING}: its stamp cannot be written ({exc}); every command will compile it again")
        say(f"{COMPILING}: done in {time.monotonic() - t0:.0f} s")
        return True
    finally:
        if lock is not None:
            lock.close()


def _jit_disabled() -> bool:
    """NUMBA_DISABLE_JIT as Numba reads it (an int; what is none is 0)."""
    try:
        return int(os.environ.get("NUMBA_DISABLE_JIT", "0")) != 0
    except ValueError:
        return False


def _delete_stamps(folder: Path, prefix: str) -> None:
    """This install's stamps, and dse 0.9's, deleted (those that can be)."""
    for old in [*folder.glob(f"{prefix}*.ok"), *(p for pattern in LEGACY_STAMPS for p in folder.glob(pattern))]:
        try:
            old.unlink(missing_ok=True)
        except OSError:
            pass


# the child's whole program: this package first on its path (in place of -c's working folder, where a
# numba.py would be imported), dying with its parent, leaving a Ctrl-C to its parent (which kills it)
_CHILD = ("import os, signal, sys; sys.path[0] = sys.argv[1]; signal.signal(signal.SIGINT, signal.SIG_IGN); "
          "from dse_cli.proctree import die_with_parent; die_with_parent(); "
          "os.getppid() == int(sys.argv[2]) or sys.exit(1); "
          "from dse_cli.backends.corecache import compile_afresh; compile_afresh()")


def compile_in_child() -> None:
    """compile_afresh in a new Python process (the environment configure set is inherited): this process
    may have loaded the very code being replaced, and a dispatcher keeps what it loaded."""
    done = subprocess.run([sys.executable, "-c", _CHILD, str(PACKAGE.parent), str(os.getpid())], check=False)
    if done.returncode < 0:
        raise CompileError(f"{COMPILING}: its process was killed by signal {-done.returncode} (out of memory?)")
    if done.returncode:  # the child printed its error (a traceback): one line here, not a second traceback
        raise CompileError(f"{COMPILING}: failed in its own process (exit {done.returncode}); its error is above")


def core_dispatchers() -> list[Any]:
    """Every cached compiled function of the core modules (those they import from each other once)."""
    import importlib

    from numba.core.caching import Cache
    from numba.core.dispatcher import Dispatcher

    found: dict[int, Any] = {}
    for module in CORE_MODULES:
        for value in vars(importlib.import_module(f"{__name__.split('.')[0]}.{module}")).values():
            if isinstance(value, Dispatcher) and isinstance(getattr(value, "_cache", None), Cache):
                found[id(value)] = value
    return list(found.values())


def forget_compiled() -> list[str]:
    """Empty Numba's index of every cached compiled function of the core, so that each compiles again; only
    in a process that has loaded none of it (a dispatcher keeps what it loaded), which it checks. Returns
    their names."""
    configure()
    dispatchers = core_dispatchers()
    if not dispatchers:  # NUMBA_DISABLE_JIT: nothing cached to forget, and nothing to compile
        raise RuntimeError("the core's compiled functions are not compiled functions here (NUMBA_DISABLE_JIT?)")
    loaded = [d.py_func.__qualname__ for d in dispatchers if d.signatures]
    if loaded:
        raise RuntimeError(f"the core's cache forgotten in a process that has loaded its code already: {loaded}")
    for d in dispatchers:
        d._cache.flush()  # an index that cannot be written would leave stale code in use: an error
    return sorted(d.py_func.__qualname__ for d in dispatchers)


def compile_afresh() -> None:
    """The core compiled from the sources there are now, nothing of it loaded from the cache: what
    compile_in_child's process runs."""
    forget_compiled()
    precompile()


def warm_up(say: Callable[[str], None] | None = None) -> None:
    """The control cycle compiled (once per install, see ensure_compiled) and loaded into this process,
    so that its first cycle does not stall: call it before a real-time clock starts (a ros2 target)."""
    ensure_compiled(say)
    precompile()  # compiled by a process of its own, or by another before: load it here (about a second)


def precompile() -> None:
    """Compile (or load from Numba's cache) the compiled core by running what a world runs once, in this
    process: compile_afresh's last step, and warm_up's, so that the code is in the cache (world processes
    find it compiled) and loaded here."""
    configure()
    import numpy as np

    from .. import config as cfgmod
    from ..episodes.assembly import prepare
    from ..episodes.cycle import behaviour_command, guard_variables
    from ..episodes.episode import run_on_world
    from ..genome import genome_to_dict, load_genome
    from ..records import EvalRequest
    from ..resources import template
    from ..sim.world import World

    cfg = cfgmod.load(None, {"time_eval": 1.0}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    world = World(prep.world, 1, "isolated", cfg.time_cycle, cfg.lidar)
    try:
        genome = genome_to_dict(load_genome(template("example_genome.json"), prep.template.spec))
        run_on_world(world, prep.setup, [EvalRequest(0, genome, 1, 0)])
        world.reset_slot(0, 0.0, 0.0, 0.0)
        world.drive(0, 0.1, 0.1)  # the Python drive (a shared arena's, the ros2 target's)
        world.clearance(0, 0.0, 0.0, 0.0, 0.0)
        guard_variables(world.scan_raw(0), 0.12, 3.5)
        # a ros2 target's behaviour commands (a follow behaviour's included)
        behaviour_command(np.array([[0.2, 1.0, -1.0, 0.3, 2.0]]), 0, False, world.scan_raw(0), 0.12, 3.5)
    finally:
        world.close()


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)

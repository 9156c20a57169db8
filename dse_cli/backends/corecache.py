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
in the calling process before any world starts, under an exclusive file lock in the cache folder (a
second dse waits for the first, then loads what it wrote), and leaves a stamp: the hash of dse's
sources, Python's and Numba's versions and the host, so that the check costs a few milliseconds
afterwards. Numba's own cache stays the authority (its index is keyed by each source's content): a
stale stamp only means a world compiles what is missing, and says so (worldproc's "compiling").
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import platform
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path
from typing import Callable, Mapping, MutableMapping

PACKAGE = Path(__file__).resolve().parent.parent  # dse_cli
CORE_FOLDERS = ("episodes", "sim")  # where the compiled modules are (cycle; kinematic, lidar, contact)
# the install's own folders the cache needs: the stamp and its lock in the package's __pycache__, the
# code in the core folders' (each __pycache__ made here when missing: nothing else makes the first)
OWN_FOLDERS = (".", *CORE_FOLDERS)
ENV = "NUMBA_CACHE_DIR"
NOTE_ENV = "DSE_CORE_CACHE_NOTE"  # the fallback's note, for the one process that prints it
COMPILING = "compiling the simulation core, once per install"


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


def stamp_key() -> str:
    """What the compiled code depends on, hashed: every source file of dse, Python, Numba and the host."""
    h = hashlib.sha256()
    try:
        numba_version = metadata.version("numba")
    except metadata.PackageNotFoundError:
        numba_version = "?"
    h.update(f"{sys.version}|{numba_version}|{platform.machine()}|{platform.node()}".encode())
    for path in sorted(PACKAGE.rglob("*.py")):
        try:
            h.update(str(path.relative_to(PACKAGE)).encode() + b"\0" + path.read_bytes())
        except OSError:
            continue
    return h.hexdigest()[:32]


def ensure_compiled(say: Callable[[str], None] | None = None, compile_fn: Callable[[], None] | None = None) -> bool:
    """Make sure the core is in the cache, compiling it here when it is not (one process at a time, the
    others wait for it); True when this call compiled it. `say` gets the progress lines."""
    say = say or _stderr
    folder, _ = configure()
    stamp = folder / f"dse-core-{stamp_key()}.ok"
    if stamp.is_file():
        return False
    if compile_fn is None:
        compile_fn = precompile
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
        where = os.environ.get(ENV) or f"{PACKAGE}'s own __pycache__ folders"
        say(f"{COMPILING}: ~20-50 s, longer on a busy machine (cache: {where})")
        t0 = time.monotonic()
        compile_fn()
        try:
            stamp.write_text(f"compiled in {time.monotonic() - t0:.1f} s\n")
        except OSError:
            pass
        say(f"{COMPILING}: done in {time.monotonic() - t0:.0f} s")
        return True
    finally:
        if lock is not None:
            lock.close()


def warm_up(say: Callable[[str], None] | None = None) -> None:
    """The control cycle compiled (once per install, see ensure_compiled) and loaded into this process,
    so that its first cycle does not stall: call it before a real-time clock starts (a ros2 target)."""
    if not ensure_compiled(say, precompile):
        precompile()  # compiled by another process: load it here (about a second)


def precompile() -> None:
    """Compile (or load from Numba's cache) the compiled core by running what a world
    runs once, in this process: ensure_compiled calls it (under its lock) before any world
    starts, and `make setup` through it, so that world processes find the core compiled."""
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

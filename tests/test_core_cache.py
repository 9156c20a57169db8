"""The compiled simulation core: cached where it can be written, compiled once per install before any
world starts, and a world that compiles is never killed as "did not start"."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest
from conftest import wait_for

from dse_cli.backends import corecache

ROOT = Path(__file__).resolve().parent.parent


def blocked_dir(tmp_path: Path, name: str) -> Path:
    """A folder path that cannot be made, even by root: its parent is a regular file."""
    (tmp_path / f"{name}-file").write_text("")
    return tmp_path / f"{name}-file" / name


def package_with_unwritable_caches(tmp_path: Path) -> Path:
    """A copy of the package whose __pycache__ places are regular files (a read-only install, for root too)."""
    pkg = tmp_path / "pkg"
    for sub in corecache.OWN_FOLDERS:
        (pkg / sub).mkdir(parents=True, exist_ok=True)
        (pkg / sub / "__pycache__").write_text("")
    return pkg


def test_the_core_modules_are_the_modules_with_compiled_code():
    """Every module with cached compiled code (@jit, @inline, numba.njit(cache=True)) is one of
    corecache.CORE_MODULES (the functions compile_afresh forgets), in CORE_FOLDERS (the folders whose
    __pycache__ decides whether the install's own cache can be used)."""
    compiled = {".".join(p.relative_to(corecache.PACKAGE).with_suffix("").parts)
                for p in corecache.PACKAGE.rglob("*.py")
                if any(m in p.read_text() for m in ("\n@jit", "\n@inline", "cache=True"))} - {"backends.corecache"}
    assert compiled == set(corecache.CORE_MODULES)
    assert corecache.CORE_FOLDERS == ("episodes", "sim")


def test_the_core_s_sources_are_what_its_modules_import_when_imported():
    """What the compiled core can inline or freeze: the core modules and what they import at module level,
    transitively (robot.py's and limits.py's constants are frozen into cycle.advance), not what their
    functions import when called, nor the rest of dse: not config.py, whose edits are many (its limits
    are limits.py's)."""
    sources = {str(p.relative_to(corecache.PACKAGE)) for p in corecache.core_sources()}
    assert {"episodes/cycle.py", "sim/kinematic.py", "sim/lidar.py", "sim/contact.py", "sim/robot.py", "limits.py",
            "sim/worldmodel.py", "__init__.py", "sim/__init__.py", "episodes/__init__.py"} <= sources, sources
    assert not sources & {"episodes/episode.py", "sim/world.py", "sim/worldspec.py", "backends/corecache.py",
                          "cli/app.py", "config.py"}, sources
    assert len(sources) < 25, sources


def package_copy(tmp_path: Path) -> Path:
    """dse's sources copied (no caches), for tests that edit them."""
    pkg = tmp_path / "copy" / "dse_cli"
    for path in corecache.PACKAGE.rglob("*.py"):
        target = pkg / path.relative_to(corecache.PACKAGE)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(path.read_bytes())
    return pkg


def test_an_edit_of_the_core_s_sources_compiles_afresh_and_so_does_returning(tmp_path, monkeypatch):
    """Numba checks only each function's own file, so the stamp is of the core's sources: an edit of
    robot.py (whose constants advance freezes) compiles again, an edit of the CLI does not, and returning
    to earlier sources compiles again too (their stamp went when the cache was replaced): one stamp."""
    pkg = package_copy(tmp_path)
    monkeypatch.setattr(corecache, "PACKAGE", pkg)
    monkeypatch.setenv(corecache.ENV, str(tmp_path / "cache"))
    monkeypatch.setenv(corecache.NOTE_ENV, "")  # (set, so that the test's end restores it)
    monkeypatch.delenv(corecache.NOTE_ENV)
    compiled: list[int] = []

    def ensure() -> bool:
        return corecache.ensure_compiled(lambda line: None, lambda: compiled.append(1))

    robot = pkg / "sim" / "robot.py"
    original = robot.read_text()
    (tmp_path / "cache").mkdir()
    legacy = tmp_path / "cache" / f"dse-core-{'a' * 32}.ok"  # dse 0.9's stamp: of every source
    legacy.write_text("compiled in 20.0 s\n")
    assert ensure() is True and ensure() is False
    assert not legacy.exists()
    robot.write_text(original.replace("WHEEL_SEPARATION_M = 0.160", "WHEEL_SEPARATION_M = 0.170"))
    assert robot.read_text() != original
    assert ensure() is True and ensure() is False
    (pkg / "cli" / "app.py").write_text((pkg / "cli" / "app.py").read_text() + "\n# an edit outside the core\n")
    assert ensure() is False
    robot.write_text(original)
    assert ensure() is True and ensure() is False
    assert compiled == [1, 1, 1]
    assert len(list((tmp_path / "cache").glob("dse-core-*.ok"))) == 1


FORGET_PROBE = """
import json, sys
sys.path[0] = sys.argv[1]
from dse_cli.sim import kinematic
from dse_cli.backends import corecache
forgotten = corecache.forget_compiled() if sys.argv[2] == "forget" else []
got = kinematic.wheel_speeds(0.1, 1.0)
hit = sum(kinematic.wheel_speeds.stats.cache_hits.values()) > 0
print(json.dumps([got, kinematic.wheel_speeds.py_func(0.1, 1.0), hit, forgotten]))
try:
    corecache.forget_compiled()
except RuntimeError as exc:
    assert "wheel_speeds" in str(exc), exc
else:
    sys.exit("forget_compiled did not refuse in a process that has loaded compiled code")
"""


@pytest.mark.sim
def test_an_edited_constant_the_core_froze_is_compiled_afresh_after_forgetting(tmp_path):
    """numba#1833 with Numba's real cache, in a copy of dse: kinematic.wheel_speeds freezes robot.py's
    WHEEL_SEPARATION_M, and Numba's check of kinematic.py alone would keep loading the old machine code after
    an edit of robot.py. After forget_compiled (what compile_afresh runs first; it empties every core
    function's index, cycle.advance's among them, and refuses in a process that has loaded any) the next
    process compiles it again, with the new constant."""
    pkg = package_copy(tmp_path)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "DSE_"))}

    def probe(what: str):
        res = subprocess.run([sys.executable, "-c", FORGET_PROBE, str(pkg.parent), what], env=env, cwd=tmp_path,
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stdout + res.stderr
        return json.loads(res.stdout)

    [(left, right), python, hit, _] = probe("call")  # compiled, and saved in the copy's own __pycache__
    assert [left, right] == python and not hit
    assert probe("call") == [[left, right], python, True, []]  # loaded from the cache
    robot = pkg / "sim" / "robot.py"
    robot.write_text(robot.read_text().replace("WHEEL_SEPARATION_M = 0.160", "WHEEL_SEPARATION_M = 0.170"))
    [edited, python, hit, forgotten] = probe("forget")  # forgotten first, then called
    assert {"advance", "hypot", "wheel_speeds", "cast_dense", "clearance", "drive_run"} <= set(forgotten), forgotten
    assert edited == python and edited != [left, right] and not hit, (edited, python, left, right)


# --- where the cache lives -----------------------------------------------------------------------------
def test_the_install_s_own_folders_when_they_are_writable(tmp_path):
    pkg = tmp_path / "pkg"
    for sub in corecache.CORE_FOLDERS:
        (pkg / sub).mkdir(parents=True)
    assert corecache.choose({"HOME": str(tmp_path)}, pkg) == (None, "")
    assert (pkg / "__pycache__").is_dir()  # where the stamp and the lock go, made if missing


def test_the_stamp_is_written_in_a_fresh_install_s_own_folders(tmp_path, monkeypatch):
    """A fresh install whose package has no __pycache__ yet (the core's code goes to episodes/ and sim/):
    the first ensure_compiled compiles and leaves its stamp, the next finds it and compiles nothing."""
    pkg = tmp_path / "pkg"
    for sub in corecache.CORE_FOLDERS:
        (pkg / sub).mkdir(parents=True)
    monkeypatch.setattr(corecache, "PACKAGE", pkg)
    monkeypatch.delenv(corecache.ENV, raising=False)
    monkeypatch.delenv(corecache.NOTE_ENV, raising=False)
    compiled: list[int] = []
    assert corecache.ensure_compiled(lambda line: None, lambda: compiled.append(1)) is True
    assert corecache.ensure_compiled(lambda line: None, lambda: compiled.append(1)) is False
    assert compiled == [1] and list((pkg / "__pycache__").glob("dse-core-*.ok"))


def test_a_read_only_install_falls_back_to_the_user_cache_with_one_line(tmp_path):
    pkg = package_with_unwritable_caches(tmp_path)
    folder, note = corecache.choose({"HOME": str(tmp_path / "home")}, pkg)
    assert folder == tmp_path / "home" / ".cache" / "dse" and folder.is_dir()
    assert str(folder) in note and "\n" not in note
    folder, _ = corecache.choose({"HOME": str(tmp_path / "home"), "XDG_CACHE_HOME": str(tmp_path / "xdg")}, pkg)
    assert folder == tmp_path / "xdg" / "dse"


def test_nowhere_to_cache_falls_back_to_a_private_temporary_folder(tmp_path):
    pkg = package_with_unwritable_caches(tmp_path)
    env = {"HOME": str(blocked_dir(tmp_path, "home")), "TMPDIR": str(tmp_path)}
    folder, note = corecache.choose(env, pkg)
    assert folder is not None and folder.parent == tmp_path and folder.is_dir()
    assert folder.stat().st_mode & 0o777 == 0o700 and "lost at reboot" in note and "NUMBA_CACHE_DIR" in note
    assert corecache.choose(env, pkg)[0] == folder  # the same folder next time: compiled once per boot


def test_a_temporary_folder_someone_else_could_write_is_not_used(tmp_path):
    pkg = package_with_unwritable_caches(tmp_path)
    shared = tmp_path / f"dse-core-cache-{os.getuid()}"
    shared.mkdir()
    shared.chmod(0o777)  # another user could plant pickled code in it
    folder, _ = corecache.choose({"HOME": str(blocked_dir(tmp_path, "home")), "TMPDIR": str(tmp_path)}, pkg)
    assert folder is not None and folder != shared and folder.parent == tmp_path


def test_an_unwritable_numba_cache_dir_is_said_and_replaced(tmp_path):
    env = {"NUMBA_CACHE_DIR": str(blocked_dir(tmp_path, "cache")), "HOME": str(tmp_path)}
    pkg = package_with_unwritable_caches(tmp_path)
    folder, note = corecache.choose(env, pkg)
    assert folder == tmp_path / ".cache" / "dse" and note.startswith("NUMBA_CACHE_DIR=")


def test_configure_sets_the_variable_numba_reads_and_children_inherit_the_decision(tmp_path, monkeypatch):
    monkeypatch.setattr(corecache, "PACKAGE", package_with_unwritable_caches(tmp_path))
    env = {"HOME": str(tmp_path / "home")}
    folder, note = corecache.configure(env)
    assert env["NUMBA_CACHE_DIR"] == str(folder) and note
    child = dict(env, HOME=str(blocked_dir(tmp_path, "elsewhere")))  # decided once: a child keeps it
    assert corecache.configure(child) == (folder, note)


# --- once per install ---------------------------------------------------------------------------------
COMPILE_PROBE = """
import sys, time
from pathlib import Path
from dse_cli.backends import corecache
here = Path(sys.argv[1])
def say(line):
    with (here / "said").open("a") as fh:
        fh.write(line + "\\n")
def fake_compile():  # until the test lets it end: once the other process waits for it
    with (here / "log").open("a") as fh:
        fh.write("compiled\\n")
    while not (here / "go").exists():
        time.sleep(0.01)
print(corecache.ensure_compiled(say, fake_compile))
"""


def test_two_processes_at_once_compile_once(tmp_path):
    """Two dse processes that find no stamp at the same time: one compiles, the other says it waits, waits
    on the lock and then loads what the first compiled (the compile is held until the other says so)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    env.pop(corecache.NOTE_ENV, None)
    said = tmp_path / "said"
    procs = [subprocess.Popen([sys.executable, "-c", COMPILE_PROBE, str(tmp_path)], env=env, stdout=subprocess.PIPE,
                              text=True) for _ in range(2)]
    try:
        assert wait_for(lambda: said.exists() and "waiting for another dse process" in said.read_text(), 120)
    finally:
        (tmp_path / "go").touch()
    outs = [p.communicate(timeout=120)[0] for p in procs]
    assert (tmp_path / "log").read_text() == "compiled\n", outs
    assert sorted(o.strip() for o in outs) == ["False", "True"], outs
    lines = said.read_text().splitlines()
    for what in ("waiting for another dse process", "~20-50 s", "done in"):  # one of each, of the two
        assert sum(f"{corecache.COMPILING}: {what}" in ln for ln in lines) == 1, lines
    again = subprocess.run([sys.executable, "-c", COMPILE_PROBE, str(tmp_path)], env=env, capture_output=True,
                           text=True, timeout=120)
    assert again.stdout == "False\n" and (tmp_path / "log").read_text() == "compiled\n"  # the stamp: no compile


# --- the real thing: a fresh install with nowhere to cache -------------------------------------------
@pytest.mark.slow
@pytest.mark.sim
def test_fresh_install_nowhere_to_cache_two_worlds_compile_once(tmp_path):
    """`pip install .` into a fresh venv, its install and HOME not writable: dse evolve
    --num-worlds 2 says where it caches (one line), compiles the core once (Numba's own cache log:
    one save of each compiled function, in all processes together) and finishes. The plain install
    ships its worlds and templates: test-eval runs from a folder that is not the checkout.
    The cores are busy while it compiles: make test runs it beside two other pytest workers on two cores."""
    venv = tmp_path / "venv"
    # a venv without pip of its own, installed into by this pip (`pip --python`): ensurepip's ~3 s of CPU saved
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    src = tmp_path / "src"
    src.mkdir()
    for d in ("dse_cli", "worlds", "templates", "pyproject.toml", "README.md"):
        subprocess.run(["cp", "-r", str(ROOT / d), str(src)], check=True)
    subprocess.run(["find", str(src), "-name", "__pycache__", "-prune", "-exec", "rm", "-rf", "{}", ";"], check=True)
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-compile",
                    str(src)], check=True, cwd=tmp_path)
    for sub in corecache.OWN_FOLDERS:  # a read-only install (for root too): no __pycache__ can be made
        (site / "dse_cli" / sub / "__pycache__").write_text("")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "DSE_", "XDG_", "PYTHON"))}
    env |= {"HOME": str(blocked_dir(tmp_path, "home")), "TMPDIR": str(tmp), "NUMBA_DEBUG_CACHE": "1"}
    run_dir = tmp_path / "run"
    t0 = time.monotonic()
    res = subprocess.run([str(venv / "bin" / "dse"), "evolve", "--quiet", "--no-report", "--run-dir",
                          str(run_dir), "--num-worlds", "2", "--num-bots", "2", "--num-population", "4",
                          "--num-generations", "1", "--time-eval", "2", "--seed", "5"], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=1500)
    took = time.monotonic() - t0
    assert res.returncode == 0, res.stderr[-3000:]
    assert "Traceback" not in res.stderr
    notes = [ln for ln in res.stderr.splitlines() if ln.startswith("note:")]
    assert len(notes) == 1 and str(tmp) in notes[0] and "lost at reboot" in notes[0], res.stderr
    assert res.stderr.count(f"{corecache.COMPILING}: ~") == 1, res.stderr
    saves = [ln for ln in res.stdout.splitlines() if ln.startswith("[cache] data saved to")]
    hypot = [ln for ln in saves if "kinematic.hypot" in ln]
    assert len(hypot) == 1, f"{len(hypot)} compilations of kinematic.hypot:\n" + "\n".join(saves)
    assert len(saves) == len(set(saves)), "a function was compiled twice"
    assert all(str(tmp) in ln for ln in saves)
    starts = [json.loads(ln) for ln in (run_dir / "events.jsonl").read_text().splitlines()]
    assert not [e for e in starts if e["event"] in ("restart", "crash")], starts
    print(f"fresh install: evolve with compile took {took:.0f} s")
    # the same plain install ships its worlds and templates (run from a folder that is no checkout; this
    # was tests/test_install.py, which compiled the core a third time in a venv of its own)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code = ("from dse_cli.resources import data_dir; from dse_cli.sim.worldspec import known_worlds; "
            "import dse_cli; print(dse_cli.__file__); print(data_dir('worlds')); print(','.join(known_worlds()))")
    lines = subprocess.run([str(py), "-c", code], check=True, capture_output=True, text=True, cwd=elsewhere,
                           env=env).stdout.splitlines()
    assert str(venv) in lines[0] and str(venv) in lines[1]
    assert lines[2] == "arena_box,arena_door,arena_empty,arena_empty_test,arena_gate,arena_gate_test"
    res = subprocess.run([str(venv / "bin" / "dse"), "test-eval", str(src / "templates/example_genome.json"),
                          "--time-eval", "2", "--seed", "1"], capture_output=True, text=True, cwd=elsewhere, env=env,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    assert "fitness mean ± std" in res.stdout
    assert "behaviours/basic_4.toml" not in res.stderr


@pytest.mark.slow
@pytest.mark.sim
@pytest.mark.xdist_group("cold-compile")
def test_a_world_that_compiles_is_not_killed_as_did_not_start(cold_compile):
    """The compile-once step skipped and an empty cache: the world compiles the core itself, far longer
    than a start deadline of 8 s (20-50 s on an idle machine; its imports take ~1 s); it is left to finish
    and its evaluation counts (conftest's cold_compile, which test_core's bounds-check run reuses)."""
    from dse_cli.records import DONE

    assert cold_compile.result.status == DONE, cold_compile.result.message
    assert not [e for e in cold_compile.events if e["event"] in ("restart", "crash")], cold_compile.events
    assert cold_compile.took > cold_compile.start_timeout, \
        f"the world started in {cold_compile.took:.1f} s: it did not compile (the test proves nothing)"


@pytest.mark.sim
def test_warm_up_leaves_the_control_cycle_compiled_in_this_process():
    """What a real-time caller (a ros2 target) runs before its clock starts: afterwards the compiled
    functions of the cycle have their machine code loaded here, so the first cycle does not compile."""
    from dse_cli.episodes import cycle
    from dse_cli.sim import contact, kinematic, lidar

    lines: list[str] = []
    corecache.warm_up(lines.append)
    entry_points = [cycle.advance, kinematic.drive_begin, kinematic.drive_run, lidar.cast_dense, contact.clearance]
    assert all(f.signatures for f in entry_points), [f for f in entry_points if not f.signatures]
    assert all(corecache.COMPILING in ln for ln in lines)


@pytest.mark.sim
@pytest.mark.parametrize("args", [["test-eval", "EXAMPLE", "--time-eval", "0.5"], ["evolve", "--dry-run"],
                                  ["world", "check", "arena_gate"]], ids=["test-eval", "dry-run", "world-check"])
def test_what_simulates_in_this_process_makes_sure_of_the_core_before_its_world(args, monkeypatch):
    """test-eval (a built-in fitness: run_requests, as test-fit and plot-behaviour), evolve's dry run and
    world check build a world in their own process: the core of the sources there are now is made sure of
    (compiled afresh after an edit) before it."""
    from typer.testing import CliRunner

    from dse_cli.cli.app import app
    from dse_cli.resources import template
    from dse_cli.sim.world import World

    order: list[str] = []
    monkeypatch.setattr(corecache, "ensure_compiled", lambda say=None, compile_fn=None: order.append("core") or False)
    build = World.__init__

    def recorded(self, *a, **k):
        order.append("world")
        build(self, *a, **k)

    monkeypatch.setattr(World, "__init__", recorded)
    res = CliRunner().invoke(app, [str(template("example_genome.json")) if a == "EXAMPLE" else a for a in args])
    assert res.exit_code == 0, res.output
    assert order[:2] == ["core", "world"], order


def test_a_ros2_target_loads_only_what_its_cycle_runs():
    """A ros2 target (RobotEvaluator) loads the two compiled functions its control cycle calls before any
    clock starts, and not the rest of the core (a world's steps: ~0.1 s of CPU more in every robot process)."""
    pytest.importorskip("cyclonedds")
    code = ("from dse_cli.ros2.target import load_compiled; load_compiled()\n"
            "from dse_cli.episodes import cycle\n"
            "print(bool(cycle.sector_minima.signatures), bool(cycle.behaviour_command.signatures), "
            "bool(cycle.advance.signatures))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["True", "True", "False"], out


@pytest.mark.parametrize(("child", "said"), [("import sys; print('Traceback: boom', file=sys.stderr); sys.exit(3)",
                                              "failed in its own process (exit 3); its error is above"),
                                             ("import os, signal; os.kill(os.getpid(), signal.SIGKILL)",
                                              "its process was killed by signal 9 (out of memory?)")],
                         ids=["error", "killed"])
def test_a_compile_that_fails_is_its_process_s_error_and_one_line(child, said, tmp_path, monkeypatch):
    """The compile's process printed its error (a traceback: a bug, memory, disk); test-eval then says one line,
    exits 1 and leaves no stamp (the next command compiles again), not a second traceback of its own."""
    from typer.testing import CliRunner

    from dse_cli.cli.app import app
    from dse_cli.resources import template

    (tmp_path / "cache").mkdir()  # a cache folder without a stamp: the locked compile is what fails
    monkeypatch.setenv(corecache.ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(corecache, "_CHILD", child)
    res = CliRunner().invoke(app, ["test-eval", str(template("example_genome.json")), "--time-eval", "0.5"])
    assert res.exit_code == 1, res.output
    assert res.output.splitlines()[-1] == f"error: {corecache.COMPILING}: {said}", res.output
    assert "Traceback (most recent call last)" not in res.output
    assert not list((tmp_path / "cache").glob("dse-core-*.ok"))


@pytest.mark.parametrize(("value", "off"), [("1", True), ("0", False), ("false", False)])
def test_with_numba_s_jit_off_nothing_is_compiled(value, off, tmp_path, monkeypatch):
    """NUMBA_DISABLE_JIT=1 (a developer stepping through the core as Python): nothing to compile or stamp, in a
    cache whose stamp does not hold; a value Numba reads as 0 (not an int) compiles as ever."""
    monkeypatch.setenv(corecache.ENV, str(tmp_path))
    monkeypatch.setenv("NUMBA_DISABLE_JIT", value)
    compiled: list[bool] = []
    assert corecache.ensure_compiled(lambda line: None, lambda: compiled.append(True)) is not off
    assert compiled == ([] if off else [True])


def test_a_ray_world_actor_makes_sure_of_its_node_s_core_before_its_world(monkeypatch):
    """A Ray node with a checkout of its own: the world actor checks the stamp of its node's sources (and
    compiles them afresh there after an edit) before it builds its world."""
    from dse_cli.backends import ray as raybackend
    from dse_cli.backends import worldproc

    order: list[str] = []
    monkeypatch.setattr(corecache, "ensure_compiled", lambda say=None, compile_fn=None: order.append("core") or False)

    class Idle:
        active = False

    monkeypatch.setattr(worldproc, "open_world", lambda cfg_data, source: order.append("world") or Idle())
    raybackend.WorldActor({})
    assert order == ["core", "world"]

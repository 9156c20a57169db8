"""What the tests share, in one place: fixtures (the config reset, working directories, the shared
reference run, serve-ros2 processes, Ray clusters) and the helpers test modules import from here
(`from conftest import ...`), never from one another."""

from __future__ import annotations

import csv
import ctypes
import dataclasses
import functools
import hashlib
import json
import os
import shutil
import signal
import sys
import time
from pathlib import Path

import hypothesis
import pytest

from dse_cli import config as cfgmod
from dse_cli import proctree
from dse_cli.backends.local import PipeWorld
from dse_cli.records import DONE, FAULT_COUNTERS, TIMING, EvalResult
from dse_cli.resources import data_dir, template

ROOT = Path(__file__).resolve().parent.parent
DSE = str(Path(sys.executable).parent / "dse")
GENOME = str(template("example_genome.json"))
# two conditions of a study that differ in their fitness (tests/test_study.py, test_study_ray.py)
GATE_VS_DRIVER = """
[[conditions]]
name = "gate"
fitness = "gate"
[[conditions]]
name = "driver"
fitness = "driver"
"""
# the shared reference run (small_run) and what most evolve tests compare with it
# the keys arena_gate's [evolve] table sets, at their built-in defaults' values: `dse evolve` of SMALL as a
# process (flags) and in this process (run.plan of a Config, which does not apply the table) are one run
SMALL = {"world": "arena_gate", "num_population": 6, "num_generations": 3, "time_eval": 3.0, "seed": 42,
         "spawn_mode": "fixed", "file_template": str(template("fsm_template.json")), "num_re_eval": 3,
         "min_evals_hall_of_fame": 3}


# A suite started in the background of a non-interactive shell (`make test &`, a CI step) inherits SIGINT
# ignored, and so would every dse it starts: Ctrl-C would do nothing and the tests of what Ctrl-C does
# would test nothing (they failed so). A handler, unlike SIG_IGN, is not inherited: children get SIGINT's
# default, as when started from a terminal.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# hypothesis keeps no example database (it would write .hypothesis/ into the working directory)
hypothesis.settings.register_profile("dse", database=None)
hypothesis.settings.load_profile("dse")


def _untracked() -> set[str] | None:
    """The checkout's untracked, not ignored files (None outside a git checkout)."""
    import subprocess

    try:
        res = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT, capture_output=True,
                             text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return {ln[3:] for ln in res.stdout.splitlines() if ln.startswith("??")} if res.returncode == 0 else None


def pytest_sessionstart(session):
    session.config.stash[_UNTRACKED] = _untracked()


def pytest_sessionfinish(session, exitstatus):
    """No test writes outside its tmp_path: a file the suite left in the checkout fails the run."""
    before = session.config.stash.get(_UNTRACKED, None)
    after = _untracked() if before is not None and not hasattr(session.config, "workerinput") else None
    if after is not None and after - before:
        tw = session.config.get_terminal_writer()
        tw.line()
        tw.line(f"error: the tests wrote into the checkout: {sorted(after - before)}", red=True)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


_UNTRACKED = pytest.StashKey[set[str] | None]()

# fixtures that run real PyBullet worlds: a test that uses one is a simulating test, marked so here
SIM_FIXTURES = {"small_run"}


# with pytest-xdist (`make test` runs `-n 2 --dist loadgroup`): the tests of one real peer run one after
# the other on one worker, so that two ROS 2 graphs or two Ray clusters of the suite never share the
# machine's loopback at once (ports, DDS discovery) and their real-time drives meet one busy core, not two
XDIST_GROUPS = ("ros2", "ray")


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    for item in items:
        if SIM_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.sim)
        group = next((g for g in XDIST_GROUPS if item.get_closest_marker(g)), None)
        if group:
            item.add_marker(pytest.mark.xdist_group(group))
    # the xdist groups first (stable: files keep their order): each is one worker's serial chain (real-time
    # ROS 2 drives, Ray clusters, the docs, the cold compile) that the other workers then overlap instead
    # of waiting for at the end
    items.sort(key=lambda item: item.get_closest_marker("xdist_group") is None)


# the serial chains of real-time tests (ROS 2 drives, Ray clusters) run slightly ahead of the workers that
# keep the cores busy with worlds: a worker lowers its nice value by CHAIN_NICE (DSE_TEST_CHAIN_NICE; 0:
# off) while it runs a test of XDIST_GROUPS, and the processes it starts inherit that. Lowering needs root
# (CAP_SYS_NICE); elsewhere nothing changes. Without it, the CPU-bound workers stretched the ROS 2 chain
# from ~180 s alone to ~220 s (docs/development.md).
CHAIN_NICE = int(os.environ.get("DSE_TEST_CHAIN_NICE", "5"))
_BASE_NICE = os.getpriority(os.PRIO_PROCESS, 0)


def pytest_runtest_setup(item):
    group = item.get_closest_marker("xdist_group")
    want = _BASE_NICE - CHAIN_NICE if group and group.args[0] in XDIST_GROUPS else _BASE_NICE
    if os.getpriority(os.PRIO_PROCESS, 0) != want:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, want)
        except OSError:  # not permitted (not root): the chains run at the same priority as the rest
            pass


@dataclasses.dataclass
class ColdCompile:
    """One world process that compiled the whole core into an empty cache, with Numba's bounds checks on."""
    cache: Path  # that cache: a process with NUMBA_BOUNDSCHECK=1 and this NUMBA_CACHE_DIR finds the core compiled
    result: object  # its one evaluation's EvalResult
    events: list  # the coordinator's events
    took: float  # seconds from the coordinator's start to the result
    start_timeout: float  # the start deadline it ran under


@pytest.fixture(scope="session")
def cold_compile(tmp_path_factory) -> ColdCompile:
    """The suite's one cold compile of the core by a world process (~30 s of CPU, shared by
    test_core_cache and test_core's bounds-check run: both carry xdist_group("cold-compile")): the
    compile-once step skipped, an empty cache, a start deadline of 8 s that the compile outlasts."""
    from dse_cli.backends import coordinator as co
    from dse_cli.backends import corecache
    from dse_cli.genome import genome_to_dict, load_genome
    from dse_cli.records import EvalRequest
    from dse_cli.template import load_template

    cache, start_timeout = tmp_path_factory.mktemp("cold-compile") / "cache", 8.0
    cfg = cfgmod.load(None, {"time_eval": 1.0, "num_worlds": 1}, cwd=Path("/nonexistent"))
    genome = genome_to_dict(load_genome(template("example_genome.json"), load_template().spec))
    events: list[dict] = []
    stamp = corecache.ensure_compiled
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NUMBA_CACHE_DIR", str(cache))
        mp.setenv("NUMBA_BOUNDSCHECK", "1")  # read by the world process's Numba (this one read it at import)
        mp.setenv(corecache.NOTE_ENV, "")
        mp.setattr(corecache, "ensure_compiled", lambda say=None, compile_fn=None: False)
        mp.setattr(co, "START_TIMEOUT_S", start_timeout)
        with co.Coordinator(cfg, on_event=events.append) as c:
            t0 = time.monotonic()
            [result] = c.evaluate([EvalRequest(0, genome, 1, 0)])
            took = time.monotonic() - t0
        stamp(lambda line: None, lambda: None)  # compiled there, from these sources: test_core's run finds it so
    return ColdCompile(cache, result, events, took, start_timeout)


@pytest.fixture
def templates_dir() -> Path:
    return data_dir("templates")


@pytest.fixture
def worlds_dir() -> Path:
    return data_dir("worlds")


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Run the test in an empty working directory (no ./config.toml, no ./fitness.py)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


START_TIMEOUT_S = 300  # generous: a start-up on a busy machine takes seconds; costs nothing when it comes


# --- evolve runs ----------------------------------------------------------------------------------------
def evolve_in_process(run_dir: Path, **flags) -> Path:
    """`dse evolve` of SMALL (with `flags` over it) in this process, on real world processes."""
    from dse_cli.run import evolve as run

    cfg = cfgmod.load(None, {**SMALL, **flags}, cwd=Path("/nonexistent"))
    run.execute(run.plan(cfg, run_dir))
    return run_dir


UNENDING = 100_000  # num_generations of a run a test stops: it cannot end before the signal, however slowly
# the test is scheduled (a 60-generation run of ~25 ms generations could, on a loaded machine)


def resume_equals_reference(d: Path, reference: Path, ref_flags: dict, tmp_path: Path, *extra: str) -> None:
    """Resume the stopped run `d` (started with num_generations=UNENDING and otherwise `ref_flags`) to the
    reference's length, and check it ends with the reference's results; when it was stopped later than that
    (a test starved for seconds), against a reference of its own length."""
    import subprocess

    n = max(ref_flags["num_generations"], generations_done(d) + 1)
    if n != ref_flags["num_generations"]:
        reference = evolve_in_process(tmp_path / "reference", **{**ref_flags, "num_generations": n})
    res = subprocess.run([DSE, "evolve", "--quiet", "--no-report", "--resume", str(d), "--num-generations", str(n),
                          *extra], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert results_of(d) == results_of(reference)


def results_of(run_dir: Path, ignore=TIMING) -> tuple[list[dict], str]:
    """stats.csv without the timing (and, when asked, fault-counter) columns, and the hall of fame's text
    (byte for byte: a resumed run's too)."""
    rows = [{k: v for k, v in r.items() if k not in ignore} for r in csv.DictReader((run_dir / "stats.csv").open())]
    return rows, (run_dir / "hall_of_fame.json").read_text()


def events(run_dir: Path) -> list[dict]:
    path = run_dir / "events.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def generations_done(run_dir: Path) -> int:
    path = run_dir / "checkpoint.json"
    try:
        return json.loads(path.read_text())["generation"]
    except (OSError, ValueError, KeyError):
        return 0


def flags(values: dict) -> list[str]:
    """Config keys as `dse evolve` flags."""
    return [a for k, v in values.items() for a in (f"--{k.replace('_', '-')}", str(v))]


def start_cli(run_dir: Path, *extra: str, **over):
    """`dse evolve` of SMALL (with `over` over it) as a process of its own, for the tests of signals,
    exit codes and process trees."""
    import subprocess

    args = [DSE, "evolve", "--quiet", "--run-dir", str(run_dir), *flags({**SMALL, **over})]
    return subprocess.Popen(args + list(extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(pred, timeout=60.0, step=0.05) -> bool:
    """Poll `pred` until it holds (True) or `timeout` seconds passed (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return False


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie has exited; it only waits for its parent to read its status
        return Path(f"/proc/{pid}/stat").read_text().split(")")[1].split()[0] != "Z"
    except OSError:
        return False


def world_pids(run_dir: Path) -> list[int]:
    return [e["pid"] for e in events(run_dir) if e["event"] == "world_start"]


def spawned_worlds(coordinator_pid: int) -> list[int]:
    """The world processes of a coordinator, oldest first, from /proc: they exist from its start on, so
    waiting for them does not depend on how fast a world starts (a busy machine starts the second one
    after many generations of a short run, which then ends before the test acts)."""
    from dse_cli import proctree

    found = []
    for pid in sorted(proctree.descendants({coordinator_pid})):
        try:
            if "spawn_main" in Path(f"/proc/{pid}/cmdline").read_text():
                found.append(pid)
        except OSError:
            continue
    return found


LONGER = {"num_generations": 60, "time_eval": 10.0}


@pytest.fixture(scope="session")
def longer_reference(tmp_path_factory) -> Path:
    """Enough generations (~25 ms each) that a world stopped or killed after the second is still needed
    by the generations, not only by the post-evaluation: 8 of them can end before the second world has
    started (a faulted world whose run ended first would test nothing: seen with Ray under load)."""
    return evolve_in_process(tmp_path_factory.mktemp("longerref") / "run", **LONGER)


def fault_a_world(d: Path, reference: Path, sig: int, which: int, events_expected: tuple[str, ...],
                  *extra: str, timeout: float = 180, **flags) -> None:
    """Start a run, signal one world process once two generations are done, and check that the run
    finishes, logged what happened, and ends with the unfaulted reference's results."""
    proc = start_cli(d, *extra, num_worlds=2, **flags)
    # a stopped world times out only if it was given an evaluation (a started one); Ray actors are not
    # the coordinator's children: both go by the run's world_start events
    if sig == signal.SIGSTOP or "ray" in extra:
        assert wait_for(lambda: generations_done(d) >= 2 and len(world_pids(d)) >= 2, timeout=timeout)
        pids = world_pids(d)
    else:
        assert wait_for(lambda: generations_done(d) >= 2, timeout=timeout)
        pids = spawned_worlds(proc.pid)
        assert len(pids) == 2, pids
    os.kill(pids[which], sig)
    assert proc.wait(timeout + 120) == 0, proc.stderr.read()
    kinds = [e["event"] for e in events(d)]
    assert all(k in kinds for k in events_expected), kinds
    assert results_of(d, TIMING + FAULT_COUNTERS) == results_of(reference, TIMING + FAULT_COUNTERS)


# --- evolution without worlds ---------------------------------------------------------------------------
class FakeEvaluator:
    """An evaluator without worlds: fitness = transitions + seed noise, a 'passes' component; it stops
    (KeyboardInterrupt) after `stop` calls."""

    counters = {"retries": 0, "restarts": 0, "timeouts": 0}

    def __init__(self, offset: float = 0.0, stop: int | None = None):
        self.offset, self.stop, self.requests = offset, stop, []

    def evaluate(self, requests):
        if self.stop is not None and len(self.requests) >= self.stop:
            raise KeyboardInterrupt
        self.requests.append(list(requests))
        return [EvalResult(r.uid, r.index, DONE, len(r.genome["transitions"]) + (r.seed % 1000) / 1e4 + self.offset,
                           {"passes": float(r.seed % 3)}) for r in requests]


def evolved(tmp_path: Path) -> tuple[Path, cfgmod.Config, FakeEvaluator]:
    """A finished evolution on FakeEvaluator: its run directory (a hall of fame only), config, evaluator."""
    cfg = cfgmod.load(None, {"seed": 11, "num_population": 8, "num_generations": 6, "size_hall_of_fame": 4},
                      cwd=Path("/nonexistent"))
    from dse_cli.evolution.ea import Evolution
    from dse_cli.template import load_template

    evo, ev = Evolution(cfg, load_template()), FakeEvaluator()
    while not evo.done:
        evo.step(ev)
    run_dir = tmp_path / "run"
    run_dir.mkdir(parents=True)
    (run_dir / "hall_of_fame.json").write_text(json.dumps(evo.hall_of_fame_json()))
    return run_dir, cfg, ev


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="session")
def small_run(tmp_path_factory) -> Path:
    """One real evolve run of SMALL (post-evaluated), shared by every test that only reads a run
    directory. Read it, never write into it: copy it first (copy_run). The session's end checks that no
    test changed it."""
    d = evolve_in_process(tmp_path_factory.mktemp("small_run") / "run")
    before = _digest(d)
    yield d
    after = _digest(d)
    changed = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
    assert not changed, f"a test wrote into the shared reference run {d}: {changed}"


def one_state(behaviour: str, behaviour_set: str = "basic_4", state: str = "s") -> dict:
    """A genome of one state that runs `behaviour` for good (no transition)."""
    return {"format": "dse-fsm", "version": 1, "behaviour_set": behaviour_set, "start": state,
            "states": {state: {"behaviour": behaviour}}, "transitions": []}


def copy_run(run_dir: Path, tmp_path: Path) -> Path:
    """A copy of a (shared) run directory that a test may change."""
    d = tmp_path / "run"
    shutil.copytree(run_dir, d, symlinks=True)
    return d


# --- the command line in this process -------------------------------------------------------------------
def cli(*args: str):
    """dse's Typer app run in this process (CliRunner), for the tests of its messages and exit codes."""
    from typer.testing import CliRunner

    from dse_cli.cli import app

    return CliRunner().invoke(app, list(args))


def one_line_error(*args: str) -> str:
    """The one `error:` line of a command that must refuse its input with exit code 2 and no traceback."""
    r = cli(*args)
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


# --- ROS 2 ----------------------------------------------------------------------------------------------
class ServeRos2:
    """`dse serve-ros2` in a process of its own (arena_gate, seed 1, no noise), ready once it has
    printed its 'serving' line: an event, not a guess. stop() ends it with SIGTERM and returns its stderr."""

    def __init__(self, domain_id: int, namespace: str, *extra: str, env: dict[str, str] | None = None):
        import subprocess

        self.proc = subprocess.Popen([DSE, "serve-ros2", "--world", "arena_gate", "--namespace", namespace,
                                      "--domain-id", str(domain_id), "--seed", "1", "--no-noise", *extra],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        assert self.proc.stderr is not None
        import selectors

        from dse_cli.backends.corecache import COMPILING

        self.ready_line = ""
        with selectors.DefaultSelector() as sel:  # a server that hangs before its ready line fails the test
            sel.register(self.proc.stderr, selectors.EVENT_READ)
            end = time.monotonic() + START_TIMEOUT_S
            while not self.ready_line or self.ready_line.startswith(COMPILING):  # the core compiled first: wait on
                if not sel.select(timeout=max(0.0, end - time.monotonic())):
                    self.proc.kill()
                    raise AssertionError(f"serve-ros2 printed no ready line in {START_TIMEOUT_S} s: "
                                         f"{self.ready_line!r} {self.proc.communicate()}")
                self.ready_line = self.proc.stderr.readline()  # the server is up (or has died: "")
                if not self.ready_line:
                    break
        if not self.ready_line.startswith("serving world arena_gate"):
            self.proc.kill()  # before reading the rest: a live server's stderr never ends
            raise AssertionError(self.ready_line + self.proc.communicate()[1])

    def stop(self) -> str:
        import signal

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=120)
        return err


@pytest.fixture
def server():
    """Start serve-ros2 processes (server(domain_id, namespace, *flags)); all are stopped at the end."""
    servers: list[ServeRos2] = []

    def start(domain_id: int, namespace: str, *extra: str) -> ServeRos2:
        servers.append(ServeRos2(domain_id, namespace, *extra))
        return servers[-1]

    yield start
    for s in servers:
        s.stop()


@functools.cache
def private_netns_works() -> bool:
    """Whether this process may make a network namespace of its own (`unshare --net`: root, or user
    namespaces), for the tests that prove nothing leaves the machine."""
    import subprocess

    try:
        return subprocess.run(["unshare", "--net", "true"], capture_output=True, timeout=30).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


# --- Ray ------------------------------------------------------------------------------------------------
# a head node started here stays on 127.0.0.1 (Ray's single-machine mode), and so does its driver
LOOPBACK = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
TAG = "DSE_TEST_CLUSTER"


def ray_processes(tag: str) -> list[int]:
    """The processes of the clusters this test started: those whose environment carries its tag
    (every Ray process inherits it from the driver or `ray start`), never any other process."""
    mark = f"{TAG}={tag}".encode() + b"\0"
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if mark in (entry / "environ").read_bytes() and alive(int(entry.name)):
                found.append(int(entry.name))
        except OSError:  # gone, or not ours to read
            continue
    return found


def _ray_program(pid: int) -> str:
    try:
        return os.path.basename(Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode())
    except OSError:
        return ""


def stop_cluster(tag: str) -> None:
    """End the processes of the test's own cluster in the order `ray stop` uses: the raylet, then the
    rest, then the GCS server, each SIGTERM then SIGKILL for what is left. (All at once, the GCS server
    outlives a SIGTERM by more than 15 s, waiting for the raylet it has just lost; in this order each
    ends within a second.)"""
    def stage(pid: int) -> int:
        return {"raylet": 0, "gcs_server": 2}.get(_ray_program(pid), 1)

    for current in (0, 1, 2):
        for sig in (signal.SIGTERM, signal.SIGKILL):
            pids = [pid for pid in ray_processes(tag) if stage(pid) <= current]
            for pid in pids:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            if wait_for(lambda upto=current: not any(stage(pid) <= upto for pid in ray_processes(tag)), timeout=15):
                break


@pytest.fixture
def tag(monkeypatch, request) -> str:
    """A tag in this test's environment, inherited by every Ray process it starts; its clusters are
    ended at the end of the test, whatever happened."""
    value = f"{os.getpid()}-{request.node.name}-{time.monotonic_ns()}"
    monkeypatch.setenv(TAG, value)
    yield value
    stop_cluster(value)


def cluster_env() -> dict[str, str]:
    return {**os.environ, **LOOPBACK}


@pytest.fixture(scope="session", autouse=True)
def _core_of_these_sources():
    """The compiled core of the sources under test, in a pytest run outside make test too (whose set-up
    step does it): the tests that simulate in this process build worlds without a command's check
    (corecache.ensure_compiled: compiled afresh after an edit of the core's sources; a few ms when it is)."""
    from dse_cli.backends import corecache

    corecache.ensure_compiled()


@pytest.fixture(autouse=True)
def _signal_mask_unchanged():
    """No test leaves signals blocked in the suite's main thread: every process started afterwards would
    inherit the block (exec keeps the mask) and ignore Ctrl-C, and the later tests of what Ctrl-C does
    would fail for a reason of an earlier test (see test_signals_held)."""
    before = signal.pthread_sigmask(signal.SIG_BLOCK, ())
    yield
    after = signal.pthread_sigmask(signal.SIG_BLOCK, ())
    signal.pthread_sigmask(signal.SIG_SETMASK, before)  # so that one test's leak fails one test only
    assert after == before, f"this test left signals blocked: {sorted(set(after) - set(before))}"


@pytest.fixture(autouse=True)
def _not_a_subreaper():
    """`dse runrepeat` and `dse study` make their process a child subreaper (orphans are re-parented to it,
    for their clean-up); run in-process by CliRunner, they made the suite's process one for every later
    test, whose orphans then stayed zombies of pytest. The flag belongs to the command: clear it after."""
    yield
    ctypes.CDLL(None, use_errno=True).prctl(proctree.PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


# --- pictures ------------------------------------------------------------------------------------------
def lab(rgb: tuple[float, float, float]) -> tuple[float, float, float]:
    """CIELAB (D65) of an sRGB colour."""
    lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in rgb]
    x = (0.4124 * lin[0] + 0.3576 * lin[1] + 0.1805 * lin[2]) / 0.95047
    y = 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]
    z = (0.0193 * lin[0] + 0.1192 * lin[1] + 0.9505 * lin[2]) / 1.08883
    f = [t ** (1 / 3) if t > 0.008856 else 7.787 * t + 16 / 116 for t in (x, y, z)]
    return 116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])


# --- a fake backend: the coordinator's scheduling without processes ------------------------------------
SLOW_S = 1.5  # how long a "slow" fake world takes to start or to evaluate


def _played(act):
    """A fake world's script answer, played: "slow" takes SLOW_S (a world waiting for a CPU, say)."""
    if act == "slow":
        time.sleep(SLOW_S)
    return act


class FakeWorld(PipeWorld):
    """What the coordinator sees of a world process (a pipe that says ready and sends results, a
    sentinel that becomes readable when it dies), served by a thread of the test process: the
    scheduling semantics (order, retries, suspects, deadlines, start failures) in milliseconds. What
    it does is the backend's script: `on_start(k, n)` for the n-th start (from 1) of world k gives
    "ready", "die", "slow" (ready after SLOW_S) or "silent" (never says ready); `on_eval(k, n, slot,
    request)` gives a fitness, "die" (the world dies), "slow" (1.0 after SLOW_S) or "hang" (no answer);
    `waited(seconds since its start)` how long it has waited for a CPU (its run-queue wait)."""

    def __init__(self, backend: "FakeBackend", k: int):
        import multiprocessing
        import threading

        self.conn, peer = multiprocessing.Pipe()
        self.sentinel, self._alive = os.pipe()  # readable (EOF) once the write end is closed: its death
        self._dead = threading.Event()
        self._backend, self._started = backend, time.monotonic()
        backend.starts[k] = n = backend.starts.get(k, 0) + 1
        self._thread = threading.Thread(target=self._serve, args=(backend, peer, k, n), daemon=True)
        self._thread.start()

    def _die(self) -> None:
        if not self._dead.is_set():
            self._dead.set()
            os.close(self._alive)

    def _serve(self, backend: "FakeBackend", peer, k: int, n: int) -> None:
        try:
            start = _played(backend.on_start(k, n))
            if start == "die":
                return
            if start in ("ready", "slow"):
                peer.send(("ready", 100_000 + 100 * k + n))
            pending: set[int] = set()  # given and not answered: what runs beside an evaluation as it starts
            while not self._dead.is_set():
                if not peer.poll(0.01):
                    continue
                msg = peer.recv()
                if msg[0] == "stop":
                    return
                pending |= {request.uid for _, request in msg[1]}
                for slot, request in msg[1]:
                    backend.log.append((k, n, slot, request.uid, request.index, tuple(sorted(pending))))
                    act = _played(backend.on_eval(k, n, slot, request))
                    if act == "die":
                        return
                    if act != "hang":
                        value = 1.0 if act == "slow" else float(act)
                        peer.send(("result", slot, EvalResult(request.uid, request.index, DONE, value)))
                        pending.discard(request.uid)
        except (EOFError, OSError):
            pass
        finally:
            peer.close()
            self._die()

    def dead(self) -> bool:
        return self._dead.is_set()

    def waited(self) -> float:
        return self._backend.waited(time.monotonic() - self._started)

    def join(self, timeout: float) -> None:
        self._thread.join(timeout)

    def kill(self) -> None:  # as a process's: again and again if need be
        self._die()
        self._thread.join(5)
        if not self.conn.closed:
            self.conn.close()
            os.close(self.sentinel)


class FakeBackend:
    """Coordinator(cfg, backend=FakeBackend(...)): FakeWorld's; `log` lists every evaluation started
    (world, start, slot, uid, index, the uids its world was running then, its own too), `starts` how
    often each world was started."""

    def __init__(self, on_eval=None, on_start=None, waited=None):
        self.on_eval = on_eval or (lambda k, n, slot, request: request.seed % 1000 / 10)
        self.on_start = on_start or (lambda k, n: "ready")
        self.waited = waited or (lambda seconds_since_start: 0.0)  # its run-queue wait, as a process's
        self.log: list[tuple[int, int, int, int, int, tuple[int, ...]]] = []
        self.starts: dict[int, int] = {}

    def start(self, k: int, cfg_data) -> FakeWorld:
        return FakeWorld(self, k)

    def describe(self) -> dict:
        return {"backend": "fake"}

    def close(self) -> None:
        pass

"""Worlds that die at awkward moments: between results, between generations, at random."""

from __future__ import annotations

import os
import random
import signal
import threading
import time
from pathlib import Path

import pytest
from conftest import events, evolve_in_process, results_of, start_cli, wait_for

from dse_cli import config as cfgmod
from dse_cli.backends.coordinator import Coordinator
from dse_cli.records import FAULT_COUNTERS, TIMING, EvalRequest
from dse_cli.seeds import derive_seed

pytestmark = pytest.mark.sim


def requests(n: int) -> list[EvalRequest]:
    import json

    from dse_cli.resources import template

    genome = json.loads(template("example_genome.json").read_text())
    return [EvalRequest(i, genome, derive_seed(1, i, 0)) for i in range(n)]


def zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return False


def test_a_world_that_died_between_evaluations_is_restarted_not_written_to():
    cfg = cfgmod.load(None, {"time_eval": 1.0, "num_bots": 2}, cwd=Path("/nonexistent"))
    seen: list[dict] = []
    with Coordinator(cfg, on_event=seen.append) as co:
        first = co.evaluate(requests(4))
        pid = co.pids()[0]
        os.kill(pid, signal.SIGKILL)
        assert wait_for(lambda: zombie(pid), timeout=10)  # dead, its pipe closed, not yet noticed
        again = co.evaluate(requests(4))  # the first send goes to the dead world
    strip = [(r.uid, r.status, r.fitness) for r in first]
    assert [(r.uid, r.status, r.fitness) for r in again] == strip
    assert [e["event"] for e in seen].count("restart") == 1 and not any(e["event"] == "fail" for e in seen)


def world_of_this_run(pid: int, coordinator_pid: int) -> bool:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1]) == coordinator_pid
    except (OSError, ValueError, IndexError):
        return False


def test_killing_busy_worlds_at_many_random_moments_loses_nothing(tmp_path):
    flags = {"num_generations": 6, "num_population": 8, "time_eval": 20.0, "num_bots": 4}
    reference = evolve_in_process(tmp_path / "ref", **flags)
    d = tmp_path / "run"
    proc = start_cli(d, "--no-report", num_worlds=2, max_attempts=100, **flags)
    rng = random.Random(5)
    kills: list[tuple[int, int]] = []  # (pid, generations written when it was killed)

    def done() -> int:
        stats = d / "stats.csv"
        return max(0, len(stats.read_text().splitlines()) - 1) if stats.exists() else 0

    def killer() -> None:  # the first kill as soon as a world is up, then at random moments
        while proc.poll() is None and len(kills) < 8:
            time.sleep(rng.uniform(0.0, 0.4) if kills else 0.01)
            pids = [e["pid"] for e in events(d) if e["event"] == "world_start"]
            live = [p for p in pids[-2:] if world_of_this_run(p, proc.pid) and not zombie(p)]
            if live:
                pid = rng.choice(live)
                generations = done()
                os.kill(pid, signal.SIGKILL)
                kills.append((pid, generations))

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    _, err = proc.communicate(timeout=600)
    t.join()
    assert proc.returncode == 0, err
    # a world killed while generations were still to come is needed again, so its death is noticed
    # (one killed after the last evaluation need not be)
    assert any(g < flags["num_generations"] for _, g in kills), kills
    assert "crash" in [e["event"] for e in events(d)]
    assert results_of(d, TIMING + FAULT_COUNTERS) == results_of(reference, TIMING + FAULT_COUNTERS)


def test_every_world_that_starts_is_logged_however_short_the_run(tmp_path):
    d = evolve_in_process(tmp_path / "run", num_worlds=4, num_generations=0, num_population=2, time_eval=0.1)
    starts = [e for e in events(d) if e["event"] == "world_start"]
    assert sorted(e["world"] for e in starts) == list(range(4))  # 2 evaluations: at least two never got one


END_PROBE = """
import atexit, ctypes, sys, threading
from pathlib import Path
from dse_cli.proctree import end_quickly
here = Path(sys.argv[1])
def after_main():
    threading.main_thread().join()  # until the main thread ends: a normal exit waits for this thread
    (here / "thread").write_text("ran")
threading.Thread(target=after_main).start()
atexit.register(lambda: (here / "atexit").write_text("ran"))
print("[python]", end="")  # in the buffer of a stdout that is a pipe
ctypes.CDLL(None).printf(b"[c]")  # in C's
end_quickly(int(sys.argv[2]))
"""


def test_end_quickly_ends_as_a_normal_exit_would(tmp_path):
    """What a world process without a plug-in and a `dse` command end with (proctree.end_quickly: the
    interpreter's teardown skipped, ~0.1-0.2 s of CPU each): its threads are waited for, atexit handlers
    run, and what Python and C buffered for stdout is written (buffered: PYTHONUNBUFFERED, set on some
    machines, unset); the exit code is the one it is given."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    res = subprocess.run([sys.executable, "-c", END_PROBE, str(tmp_path), "3"], capture_output=True, text=True,
                         timeout=60, env=env)
    assert res.returncode == 3, res.stderr
    assert sorted(res.stdout.replace("]", "] ").split()) == ["[c]", "[python]"], res.stdout
    assert (tmp_path / "thread").read_text() == "ran" and (tmp_path / "atexit").read_text() == "ran"


def test_a_world_with_a_plugin_ends_as_any_python_program_does(tmp_path):
    """A world process that runs a user's fitness plug-in ends with the interpreter's whole teardown:
    a file the plug-in opened and never closed gets its buffered tail written (end_quickly would lose it)."""
    plugin = tmp_path / "fit.py"
    plugin.write_text("import multiprocessing, os\nfrom dse_cli.fitness import Driver\n"
                      "if multiprocessing.parent_process() is not None:  # in a world process\n"
                      f"    LOG = open(os.path.join({str(tmp_path)!r}, f'log-{{os.getpid()}}'), 'w')\n"
                      "    LOG.write('never closed')\n\n\nclass Fit(Driver):\n    pass\n")
    cfg = cfgmod.load(None, {"num_worlds": 2, "time_eval": 0.2, "file_fitness": str(plugin)}, cwd=Path("/nonexistent"))
    with Coordinator(cfg) as c:
        assert all(r.status == "DONE" for r in c.evaluate(requests(2)))
    logs = sorted(tmp_path.glob("log-*"))
    assert len(logs) == 2 and all(p.read_text() == "never closed" for p in logs), logs


SITE_PROBE = """
import atexit, os
from pathlib import Path
HERE = Path(os.environ["DSE_TEST_PROBE"])
atexit.register(lambda: (HERE / f"atexit-{os.getpid()}").write_text("ran"))


class AtTeardown:  # collected at the interpreter's teardown of this module, which end_quickly skips
    def __del__(self):
        (HERE / f"teardown-{os.getpid()}").write_text("ran")


PROBE = AtTeardown()
"""


@pytest.mark.sim
@pytest.mark.parametrize("plugin", ["", "ends", "raises"], ids=["dse-only", "fitness-plugin", "plugin-raises-at-load"])
def test_a_command_ends_without_the_teardown_unless_a_plugin_ran_in_it(plugin, tmp_path):
    """`dse test-eval` (Numba and PyBullet loaded: ~0.1-0.4 s of teardown) ends through proctree.end_quickly,
    its atexit handlers run and its output whole; one that ran a user's fitness plug-in in its process ends
    through the interpreter's teardown, which writes the buffered tail of a file the plug-in never closed."""
    import subprocess
    import sys

    from dse_cli.resources import template

    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(SITE_PROBE)
    work = tmp_path / "work"
    work.mkdir()
    if plugin:
        (work / "fitness.py").write_text("from dse_cli.fitness import Driver\nLOG = open('log', 'w')\n"
                                         "LOG.write('never closed')\n" + ("1 / 0\n" if plugin == "raises" else "")
                                         + "\n\nclass Fit(Driver):\n    pass\n")
    env = {**os.environ, "PYTHONPATH": str(site), "DSE_TEST_PROBE": str(tmp_path)}
    dse = str(Path(sys.executable).parent / "dse")
    args = ["test-eval", str(template("example_genome.json")), "--time-eval", "0.2", "--seed", "1"]
    proc = subprocess.Popen([dse, *args, *(["--in-process"] if plugin else [])], cwd=work, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = proc.communicate(timeout=300)
    if plugin == "raises":  # one line, exit 2
        assert proc.returncode == 2 and "ZeroDivisionError while loading the fitness plug-in" in err, err
    else:
        assert proc.returncode == 0, err
        assert out.splitlines()[-1].startswith("fitness mean ± std: "), out  # the last line of its output is there
    assert (tmp_path / f"atexit-{proc.pid}").read_text() == "ran"
    assert (tmp_path / f"teardown-{proc.pid}").exists() == bool(plugin)
    if plugin:
        assert (work / "log").read_text() == "never closed"

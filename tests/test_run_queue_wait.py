"""proctree.run_queue_wait: the time a process waited for a CPU, which the coordinator's deadlines do
not count (a world on a loaded machine is slow, not hung). Measured on real processes: one starved
beside a busy loop on the same CPU, one asleep."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from dse_cli.proctree import run_queue_wait

SPIN = "while True: pass"


def test_a_starved_process_shows_its_wait_and_a_sleeping_one_none():
    cpu = max(os.sched_getaffinity(0))
    starved = subprocess.Popen([sys.executable, "-c", f"import os; os.nice(19)\n{SPIN}"])
    hog = subprocess.Popen([sys.executable, "-c", SPIN])
    sleeper = subprocess.Popen(["sleep", "60"])
    try:
        for p in (starved, hog):
            os.sched_setaffinity(p.pid, {cpu})
        end = time.monotonic() + 60
        while run_queue_wait(starved.pid) < 0.5 and time.monotonic() < end:
            time.sleep(0.05)
        assert run_queue_wait(starved.pid) >= 0.5, "a nice-19 process beside a busy loop on its CPU never waited"
        assert run_queue_wait(sleeper.pid) < 0.1  # asleep the whole time: it never waited for a CPU
    finally:
        for p in (starved, hog, sleeper):
            p.kill()
            p.wait()
    assert run_queue_wait(starved.pid) == 0.0  # gone (reaped): nothing to say, no error

"""One world process: one PyBullet DIRECT client, one world with num_bots robot slots.

It receives evaluation requests from the coordinator over a pipe, steps all its busy slots together
and sends each result back as soon as it ends. Every failure inside an evaluation is reported as
data (a FAIL result); the process itself only ends when told to, or when its parent is gone: it
asks the kernel for SIGKILL on the parent's death and also watches its parent's pid.

Messages, coordinator -> world: ("eval", [(slot, EvalRequest), ...]) and ("stop",).
World -> coordinator: ("ready", pid), ("result", slot, EvalResult), ("error", message).
"""

from __future__ import annotations

import ctypes
import os
import signal
import time
from multiprocessing.connection import Connection
from typing import Any

PARENT_CHECK_S = 0.5


def _die_with_parent() -> None:
    try:
        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the pid watch below still ends us
        pass


def open_world(cfg_data: dict[str, Any], source: str) -> Any:
    """The configuration loaded in this process, and a Runner over a new world built from it: what a
    world process and a Ray world actor both start with."""
    from . import config as cfgmod
    from .assembly import prepare
    from .episode import Runner
    from .sim.world import build_world

    cfg = cfgmod.from_mapping(cfg_data, source)
    cfgmod.set_current(cfg)
    prep = prepare(cfg)
    return Runner(build_world(prep.world, cfg), prep.setup)


def main(conn: Connection, cfg_data: dict[str, Any], parent_pid: int) -> None:
    """Entry point of a spawned world process."""
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the coordinator's to handle
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by the coordinator while spawning
    if os.getppid() != parent_pid:
        return
    from .errors import DseError

    try:
        runner = open_world(cfg_data, "world process")
        world = runner.world
    except Exception as exc:  # it cannot start: say why, rather than die and be restarted for ever
        import traceback

        conn.send(("error", str(exc) if isinstance(exc, DseError) else traceback.format_exc().strip()))
        return
    conn.send(("ready", os.getpid()))
    last_check = time.monotonic()
    try:
        while True:
            if not runner.active:
                if not conn.poll(PARENT_CHECK_S) and os.getppid() != parent_pid:
                    return
            while conn.poll():
                msg = conn.recv()
                if msg[0] == "stop":
                    return
                for slot, request in msg[1]:
                    runner.start(slot, request)
            for slot, result in runner.step():
                conn.send(("result", slot, result))
            now = time.monotonic()
            if now - last_check > PARENT_CHECK_S:
                last_check = now
                if os.getppid() != parent_pid:
                    return
    except (EOFError, BrokenPipeError, ConnectionResetError):  # the coordinator is gone
        return
    except DseError as exc:
        conn.send(("error", str(exc)))
    finally:
        world.close()

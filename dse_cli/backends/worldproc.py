"""One world process: one PyBullet DIRECT client, one world with num_bots robot slots.

It receives evaluation requests from the coordinator over a pipe, steps all its busy slots together
and sends each result back as soon as it ends. Every failure inside an evaluation is reported as
data (a FAIL result); the process itself only ends when told to, or when its parent is gone: it
asks the kernel for SIGKILL on the parent's death and also watches its parent's pid.

Messages, coordinator -> world: ("eval", [(slot, EvalRequest), ...]) and ("stop",).
World -> coordinator: ("ready", pid), ("result", slot, EvalResult), ("error", message), and
("compiling",) / ("compiled",) around any compilation of the core (Numba's "numba:compile" events: a
cache that is missing or stale), so that the coordinator's deadlines leave a compiling world alone.
"""

from __future__ import annotations

import os
import signal
import time
from multiprocessing.connection import Connection
from typing import Any

from ..proctree import die_with_parent, end_quickly

PARENT_CHECK_S = 0.5


RECORDED_KEY = "_recorded_files"  # beside the config keys a world starts from: the files it must find unchanged


def open_world(cfg_data: dict[str, Any], source: str) -> Any:
    """The configuration loaded in this process, and a Runner over a new world built from it: what a
    world process and a Ray world actor both start with. When `cfg_data` carries the run's recorded
    files (RECORDED_KEY), a world, template, behaviour set or fitness plug-in edited since is refused."""
    return _open(cfg_data, source)[0]


def _open(cfg_data: dict[str, Any], source: str) -> tuple[Any, bool]:
    """open_world's Runner, and whether the world runs a user's code (a fitness plug-in)."""
    from .corecache import configure

    configure()  # NUMBA_CACHE_DIR, inherited from the coordinator; decided afresh on another Ray node
    from .. import config as cfgmod
    from ..episodes.assembly import check_recorded, prepare, uses_plugin
    from ..episodes.episode import Runner
    from ..sim.physics import build_world

    data = dict(cfg_data)
    recorded = data.pop(RECORDED_KEY, None)
    cfg = cfgmod.from_mapping(data, source)
    prep = prepare(cfg)
    if recorded:
        check_recorded(prep, recorded)
    return Runner(build_world(prep.world, cfg), prep.setup), uses_plugin(prep)


def _report_compiling(conn: Connection) -> None:
    """Tell the coordinator when Numba starts and ends compiling (outermost events only)."""
    from numba.core import event

    class Reporter(event.Listener):
        depth = 0

        def on_start(self, ev: Any) -> None:
            self.depth += 1
            if self.depth == 1:
                conn.send(("compiling",))

        def on_end(self, ev: Any) -> None:
            self.depth -= 1
            if self.depth == 0:
                conn.send(("compiled",))

    event.register("numba:compile", Reporter())


def main(conn: Connection, cfg_data: dict[str, Any], parent_pid: int) -> None:
    """Entry point of a spawned world process. A world that runs only dse's code ends without the
    interpreter's teardown (end_quickly); one with a user's plug-in ends as any Python program does, for
    whatever the plug-in left to its end (a file it never closed, a thread)."""
    started = start(conn, cfg_data, parent_pid)
    if started is None:
        return
    runner, user_code = started
    try:
        serve(conn, runner, parent_pid)
    finally:
        runner.world.close()
    if not user_code:
        end_quickly()


def start(conn: Connection, cfg_data: dict[str, Any], parent_pid: int) -> tuple[Any, bool] | None:
    """A world process's start: its Runner and whether it runs a user's code, or None when it cannot
    start (it said why: ("error", ...)) or its coordinator is gone already."""
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the coordinator's to handle
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by the coordinator while spawning
    if os.getppid() != parent_pid:
        return None
    from ..errors import DseError

    try:
        from .corecache import configure

        configure()
        _report_compiling(conn)
        started = _open(cfg_data, "world process")
    except Exception as exc:  # it cannot start: say why, rather than die and be restarted for ever
        import traceback

        conn.send(("error", str(exc) if isinstance(exc, DseError) else traceback.format_exc().strip()))
        return None
    conn.send(("ready", os.getpid()))
    return started


# complexity over 10: the request loop and every way out of it in one place
def serve(conn: Connection, runner: Any, parent_pid: int) -> None:  # noqa: C901
    """A world process's life until it is told to stop or its coordinator is gone."""
    from ..errors import DseError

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


if __name__ == "__main__":  # make setup: compiled (and the stamp written) once, before any run
    from .corecache import compile_afresh, ensure_compiled

    ensure_compiled(compile_fn=compile_afresh)  # a fresh process: nothing of the core is loaded here yet

"""The local backend of the coordinator: world processes on this machine, started with the spawn
method, each talked to over a pipe (as raybackend's actors and ros2/robotproc's robots are: the same
interface, below the coordinator that schedules over them)."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
from multiprocessing import resource_tracker
from typing import Any, Iterator

from ..proctree import run_queue_wait, signals_held
from ..records import EvalRequest


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[list[int]]:
    """Ctrl-C held off while a child is spawned, so that it cannot cut a spawn in half (a child left
    reading an empty pipe prints a traceback). SIGINT is blocked, which the child inherits through
    exec and lifts only once it ignores SIGINT; and the handler is swapped for one that only notes
    it, since a SIGINT that arrived just before the block may already wait for its Python handler.
    The caller raises KeyboardInterrupt for a noted one once the child is in its books."""
    caught: list[int] = []
    try:
        previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    except ValueError:  # not the main thread: the block alone
        previous = None
    try:
        with signals_held({signal.SIGINT}):  # on the way out a pending SIGINT is delivered ...
            yield caught
    finally:
        if previous is not None:
            try:
                signal.signal(signal.SIGINT, previous)  # ... and noted: this call runs pending handlers first
            finally:  # one of them (SIGTERM's) raised before the swap back: swap anyway
                if signal.getsignal(signal.SIGINT) is not previous:
                    signal.signal(signal.SIGINT, previous)


class PipeWorld:
    """The coordinator's side of the world protocol over a pipe (`conn`): evaluations out, stop."""

    conn: Any

    def send(self, batch: list[tuple[int, EvalRequest]]) -> None:
        self.conn.send(("eval", batch))

    def stop(self) -> None:
        try:
            self.conn.send(("stop",))
        except (OSError, ValueError):
            pass


class ProcessWorld(PipeWorld):
    """A world in a spawned local process, talked to over a pipe; its sentinel tells of its death."""

    def __init__(self, ctx: Any, k: int, cfg_data: dict[str, Any]):
        from . import worldproc

        # multiprocessing starts its resource tracker on the first spawn, and unblocks SIGINT when it
        # has: start it here, so that the block below holds for the whole of every world's start
        resource_tracker.ensure_running()
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=worldproc.main, args=(child, cfg_data, os.getpid()),
                                   name=f"dse-world-{k}", daemon=True)
        with _sigint_deferred() as caught:  # Ctrl-C is the coordinator's to handle
            self.process.start()
        child.close()
        self.sentinel: Any = self.process.sentinel
        self.interrupted = bool(caught)  # Ctrl-C came while it started: the coordinator raises it

    def dead(self) -> bool:
        return not self.process.is_alive()

    def waited(self) -> float:
        """Seconds it has waited for a CPU since it started: its deadlines do not count them."""
        return run_queue_wait(self.process.pid) if self.process.pid else 0.0

    def join(self, timeout: float) -> None:
        self.process.join(timeout)

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()


class LocalBackend:
    """World processes on this machine, started with the spawn method."""

    def __init__(self) -> None:
        self.ctx = mp.get_context("spawn")

    def start(self, k: int, cfg_data: dict[str, Any]) -> ProcessWorld:
        return ProcessWorld(self.ctx, k, cfg_data)

    def describe(self) -> dict[str, Any]:
        return {"backend": "local"}

    def close(self) -> None:
        pass

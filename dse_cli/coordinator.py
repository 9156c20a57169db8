"""The scheduler over world processes: num_worlds spawned processes with num_bots slots each.

Each pending evaluation goes to a free slot as soon as one is free. A world that dies (segfault,
OOM kill, kill -9) is noticed at once through its process sentinel; a world whose evaluation runs
past its deadline (time_timeout plus a grace period) is killed. Either way it is restarted and its
evaluations go back to the front of the queue; one that has been started max_attempts times counts
as FAIL. Results do not depend on which world or slot ran them (each request carries its seed), so
`evaluate` returns them in request order and the run is the same whatever num_worlds is.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
import os
import time
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any, Callable

from .config import Config
from .errors import DseError
from .records import FAIL, EvalRequest, EvalResult

GRACE_S = 2.0  # the world process's own deadline check gets this long before the process is killed
START_TIMEOUT_S = 120.0


@dataclass
class Job:
    pos: int
    request: EvalRequest
    attempts: int = 0  # starts that count against max_attempts
    started: float = 0.0
    requeued: bool = False


@dataclass
class WorldHandle:
    index: int
    process: Any
    conn: Connection
    ready: bool = False
    pid: int = 0
    started: float = field(default_factory=time.monotonic)
    busy: dict[int, Job] = field(default_factory=dict)


def config_data(cfg: Config) -> dict[str, Any]:
    """The configuration as a plain mapping a world process can load again (None: unset)."""
    return {k: v for k, v in dataclasses.asdict(cfg).items() if v is not None}


class LocalCoordinator:
    def __init__(self, cfg: Config, on_event: Callable[[dict[str, Any]], None] | None = None):
        self.cfg = cfg
        self.on_event = on_event or (lambda e: None)
        self.ctx = mp.get_context("spawn")
        self.counters = {"retries": 0, "restarts": 0, "timeouts": 0}
        self.worlds = [self._spawn(k) for k in range(cfg.num_worlds)]

    # --- world processes -----------------------------------------------------------------------
    def _spawn(self, k: int) -> WorldHandle:
        from . import worldproc

        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(target=worldproc.main, args=(child, config_data(self.cfg), os.getpid()),
                                name=f"dse-world-{k}", daemon=True)
        proc.start()
        child.close()
        return WorldHandle(k, proc, parent)

    def _kill(self, w: WorldHandle) -> None:
        if w.process.is_alive():
            w.process.kill()
        w.process.join(5)
        w.conn.close()

    def _restart(self, w: WorldHandle, why: str, queue: deque[Job], culprits: set[int]) -> None:
        """Kill and respawn world w; its evaluations go back to the front of the queue."""
        self._kill(w)
        self.counters["restarts"] += 1
        self.on_event({"event": "restart", "world": w.index, "pid": w.pid, "reason": why})
        for slot in sorted(w.busy, reverse=True):
            job = w.busy[slot]
            if job.pos not in culprits and why != "died":
                job.attempts -= 1  # an innocent bystander of a hung evaluation: this start does not count
            job.requeued = True
            queue.appendleft(job)
        self.worlds[w.index] = self._spawn(w.index)

    # --- scheduling -----------------------------------------------------------------------------
    def _dispatch(self, queue: deque[Job], results: dict[int, EvalResult]) -> None:
        shared = self.cfg.layout == "shared"
        for w in self.worlds:
            if not w.ready:
                continue
            free = [s for s in range(self.cfg.num_bots) if s not in w.busy]
            if shared and len(free) < self.cfg.num_bots:
                continue  # a shared world starts its bots together
            batch = []
            for slot in free:
                while queue and queue[0].attempts >= self.cfg.max_attempts:
                    job = queue.popleft()
                    results[job.pos] = self._give_up(job)
                if not queue:
                    break
                job = queue.popleft()
                if job.requeued:
                    self.counters["retries"] += 1
                    self.on_event({"event": "retry", "uid": job.request.uid, "index": job.request.index,
                                   "attempt": job.attempts + 1, "world": w.index})
                job.attempts += 1
                job.started = time.monotonic()
                w.busy[slot] = job
                batch.append((slot, job.request))
            if batch:
                w.conn.send(("eval", batch))

    def _give_up(self, job: Job) -> EvalResult:
        msg = f"its world hung or died {job.attempts} times (max_attempts = {self.cfg.max_attempts})"
        self.on_event({"event": "fail", "uid": job.request.uid, "index": job.request.index, "reason": msg})
        return EvalResult(job.request.uid, job.request.index, FAIL, math.nan, message=msg, attempts=job.attempts)

    def evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]:
        queue: deque[Job] = deque(Job(i, r) for i, r in enumerate(requests))
        results: dict[int, EvalResult] = {}
        deadline = self.cfg.time_timeout + GRACE_S
        while len(results) < len(requests):
            self._dispatch(queue, results)
            if len(results) == len(requests):
                break
            now = time.monotonic()
            times = [job.started + deadline - now for w in self.worlds for job in w.busy.values()]
            timeout = max(0.0, min(times + [1.0]))
            handles = {w.conn: w for w in self.worlds} | {w.process.sentinel: w for w in self.worlds}
            for ready in wait(list(handles), timeout):
                w = handles[ready]
                if self.worlds[w.index] is not w:
                    continue  # already restarted in this round
                if ready is w.conn:
                    self._receive(w, queue, results)
                elif not w.process.is_alive() and self.worlds[w.index] is w:
                    self._receive(w, queue, results)  # results it sent before dying still count
                    self.on_event({"event": "crash", "world": w.index, "pid": w.pid,
                                   "exitcode": w.process.exitcode})
                    self._restart(w, "died", queue, set())
            now = time.monotonic()
            for w in list(self.worlds):
                late = {job.pos for job in w.busy.values() if now - job.started > deadline}
                if late:
                    self.counters["timeouts"] += len(late)
                    for job in w.busy.values():
                        if job.pos in late:
                            self.on_event({"event": "timeout", "uid": job.request.uid, "index": job.request.index,
                                           "world": w.index, "pid": w.pid, "deadline_s": deadline})
                    self._restart(w, "hung", queue, late)
                elif not w.ready and now - w.started > START_TIMEOUT_S:
                    self._restart(w, "did not start", queue, set())
        return [results[i] for i in range(len(requests))]

    def _receive(self, w: WorldHandle, queue: deque[Job], results: dict[int, EvalResult]) -> None:
        try:
            while w.conn.poll():
                msg = w.conn.recv()
                if msg[0] == "ready":
                    w.ready, w.pid = True, msg[1]
                    self.on_event({"event": "world_start", "world": w.index, "pid": w.pid})
                elif msg[0] == "result":
                    job = w.busy.pop(msg[1])
                    result = dataclasses.replace(msg[2], attempts=job.attempts)
                    results[job.pos] = result
                    if result.status == FAIL:
                        self.on_event({"event": "fail", "uid": result.uid, "index": result.index,
                                       "reason": result.message, "traceback": result.traceback})
                elif msg[0] == "error":
                    raise DseError(f"world process {w.index}: {msg[1]}")
        except (EOFError, OSError):  # it died mid-message: the sentinel tells the rest
            pass

    def pids(self) -> list[int]:
        return [w.process.pid for w in self.worlds]

    def close(self) -> None:
        for w in self.worlds:
            try:
                w.conn.send(("stop",))
            except (OSError, ValueError):
                pass
        end = time.monotonic() + 3.0
        for w in self.worlds:
            w.process.join(max(0.0, end - time.monotonic()))
            self._kill(w)

    def __enter__(self) -> "LocalCoordinator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

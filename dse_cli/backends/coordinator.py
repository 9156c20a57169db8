"""The scheduler over worlds: num_worlds world processes (or Ray actors) with num_bots slots each.

Each pending evaluation goes to a free slot as soon as one is free. A world that dies (segfault,
OOM kill, kill -9) is noticed at once through its process sentinel; a world whose evaluation runs
past its deadline (time_timeout plus a grace period) is killed. Either way it is restarted and its
evaluations go back to the front of the queue; one that has been started max_attempts times counts
as TIMEOUT (it hung) or CRASH (its world died). Results do not depend on which world or slot ran
them (each request carries its seed), so `evaluate` returns them in request order and the run is the
same whatever num_worlds is.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
import time
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any, Callable

from ..config import Config
from ..errors import DseError
from ..proctree import NotedInterrupt
from ..records import CRASH, DONE, TIMEOUT, EvalRequest, EvalResult, Event, Status
from .local import LocalBackend
from .worldproc import RECORDED_KEY

START_FAILURES = 3  # a world that dies this many times in a row before it is ready ends the run
GRACE_S = 2.0  # the world process's own deadline check gets this long before the process is killed
START_TIMEOUT_S = 120.0


@dataclass
class Job:
    pos: int
    request: EvalRequest
    attempts: int = 0  # starts that count against max_attempts
    started: float = 0.0  # when its deadline starts to count (moved on by the time its world waited for a CPU)
    waited: float = 0.0  # its world's wait for a CPU when `started` was last set
    requeued: bool = False
    suspect: bool = False  # its world died while it ran beside others: it runs alone until cleared
    fault: str = ""  # what happened to its world last time
    fault_status: Status = CRASH  # what it ends as if that was its last attempt


@dataclass
class WorldHandle:
    index: int
    world: Any  # a backends.local.ProcessWorld, or a backends.ray.RayWorld: the same interface
    ready: bool = False
    pid: int = 0
    started: float = field(default_factory=time.monotonic)  # its start deadline counts from here (as Job's)
    waited: float = 0.0
    busy: dict[int, Job] = field(default_factory=dict)
    last_words: str = ""  # what a Ray actor said when it died
    gone: bool = False  # its pipe is closed: it is dying, and is restarted once its sentinel says so
    compiling: bool = False  # it compiles the core (a missing cache): no deadline holds until it is done
    robot: str = ""  # a ros2 robot (its target name): one slot, real time, no deadline kill
    lost: bool = False  # a robot that went silent: never restarted, never given work again

    @property
    def conn(self) -> Connection:
        return self.world.conn


def config_data(cfg: Config) -> dict[str, Any]:
    """The configuration as a plain mapping a world process can load again (None: unset)."""
    return {k: v for k, v in dataclasses.asdict(cfg).items() if v is not None}


def _waited(w: WorldHandle) -> float:
    """Seconds world w has waited for a CPU since it started (0.0 for a world that cannot say)."""
    waited = getattr(w.world, "waited", None)
    return float(waited()) if waited is not None else 0.0


def _excuse_waiting(w: WorldHandle) -> None:
    """Move w's deadlines on by the time it waited for a CPU since they were set, so that a deadline
    counts what the world could have used: on a loaded machine (or under `nice`) a world that starts
    or evaluates slowly is not killed as hung; a stopped or spinning one still is."""
    now_waited = _waited(w)
    for job in w.busy.values():
        job.started, job.waited = job.started + max(0.0, now_waited - job.waited), now_waited
    if not w.ready:
        w.started, w.waited = w.started + max(0.0, now_waited - w.waited), now_waited


class Coordinator:
    """The one scheduler, over local world processes or (backend "ray") Ray actors."""

    def __init__(self, cfg: Config, on_event: Callable[[dict[str, Any]], None] | None = None,
                 robots: list[dict[str, Any]] | None = None, say: Callable[[str], None] | None = None,
                 files: dict[str, dict[str, str]] | None = None, backend: Any = None):
        """`robots`: ros2 targets (dse_cli.ros2.targets.Ros2Target as dicts), each a world of one slot
        after the num_worlds PyBullet ones (dse_cli/ros2/robotproc.py); `simulated()` leaves them idle.
        `say`: where the line "compiling the simulation core, once per install" goes (default stderr).
        `files`: the run's recorded files (versions.json's "files"): each world checks them as it starts.
        `backend`: what starts the worlds (start(k, cfg_data) -> a world with conn, sentinel, send, dead,
        stop, join, kill); default: cfg.backend's (local processes or Ray actors)."""
        self.cfg = cfg
        self.robots = robots or []
        self._use_robots = True  # False for the length of a simulated() evaluation
        self.on_event = on_event or (lambda e: None)
        self.counters = {"retries": 0, "restarts": 0, "timeouts": 0}
        self.data = config_data(cfg)
        self.world_data = {**self.data, RECORDED_KEY: files} if files else self.data  # what a world starts from
        self.backend: Any = backend or LocalBackend()
        if cfg.backend == "ray" and backend is None:
            from . import ray as raybackend

            self.backend = raybackend.RayBackend(cfg)
        self.worlds: list[WorldHandle] = []
        if cfg.num_worlds and backend is None:  # compiled once, here, before any world starts (its deadlines from now)
            from .corecache import ensure_compiled

            ensure_compiled(say)
        self.failed_starts = [0] * (cfg.num_worlds + len(self.robots))
        self.ctrl_c = NotedInterrupt()  # removed again by close()
        try:  # one at a time: an interrupt part-way leaves every started world in self.worlds to close
            for k in range(cfg.num_worlds + len(self.robots)):
                self.worlds.append(self._spawn(k))
                self._deferred_interrupt(self.worlds[-1])
            if self.robots:  # a robot gets its share from the first dispatch on, not only what is left
                self.wait_ready()
        except BaseException:
            self.close()
            raise

    def describe(self) -> dict[str, Any]:
        if not self.robots:
            return self.backend.describe()
        return self.backend.describe() | {"robots": [r["name"] for r in self.robots], "reproducible": False}

    # --- world processes -----------------------------------------------------------------------
    def _spawn(self, k: int) -> WorldHandle:
        if k >= self.cfg.num_worlds:
            from ..ros2.robotproc import RobotProcess

            target = self.robots[k - self.cfg.num_worlds]
            return WorldHandle(k, RobotProcess(mp.get_context("spawn"), target["name"], target, self.data),
                               robot=target["name"])
        return WorldHandle(k, self.backend.start(k, self.world_data))

    @staticmethod
    def _deferred_interrupt(w: WorldHandle) -> None:
        """The Ctrl-C that came while w started, now that w is in self.worlds to be closed."""
        if getattr(w.world, "interrupted", False):
            w.world.interrupted = False
            raise KeyboardInterrupt

    def _kill(self, w: WorldHandle) -> None:
        w.world.kill()

    def _restart(self, w: WorldHandle, why: str, queue: deque[Job], culprits: set[int]) -> None:
        """Kill and respawn world w; its evaluations go back to the front of the queue."""
        self._kill(w)
        if not w.ready:  # it never started: after a few tries that is the run's end, not a retry
            self.failed_starts[w.index] += 1
            if self.failed_starts[w.index] >= START_FAILURES:
                raise DseError(f"world process {w.index} died {START_FAILURES} times while starting"
                               + (f": {w.last_words}" if w.last_words else
                                  f" (exit code {getattr(getattr(w.world, 'process', None), 'exitcode', None)})"))
        self.counters["restarts"] += 1
        self.on_event({"event": Event.RESTART, "world": w.index, "pid": w.pid, "reason": why})
        alone = len(w.busy) == 1
        exitcode = getattr(getattr(w.world, "process", None), "exitcode", None)
        for slot in sorted(w.busy, reverse=True):
            job = w.busy[slot]
            job.fault = (f"its world process died (exit code {exitcode})" if why == "died" else
                         f"it ran past time_timeout = {self.cfg.time_timeout:g} s and its world was killed"
                         if job.pos in culprits else f"its world {why}")
            job.fault_status = TIMEOUT if why == "hung" else CRASH
            if why == "died" and not alone:
                job.attempts -= 1  # one of them may have killed it: each runs alone until it is known
                job.suspect = True
            elif job.pos not in culprits and why != "died":
                job.attempts -= 1  # an innocent bystander of a hung evaluation: this start does not count
            job.requeued = True
            queue.appendleft(job)
        self.worlds[w.index] = self._spawn(w.index)
        self._deferred_interrupt(self.worlds[w.index])

    # --- scheduling -----------------------------------------------------------------------------
    # complexity over 10: the scheduler's one decision (which job to which free slot, shared or alone, suspects apart);
    # split, its order is harder to see
    def _dispatch(self, queue: deque[Job], results: dict[int, EvalResult]) -> None:  # noqa: C901
        shared = self.cfg.layout == "shared"
        for job in [j for j in queue if j.attempts >= self.cfg.max_attempts]:  # no world needed to give up
            queue.remove(job)
            results[job.pos] = self._give_up(job)
        for w in self.worlds:
            if not w.ready or w.gone or (w.robot and not self._use_robots):
                continue
            free = [s for s in range(1 if w.robot else self.cfg.num_bots) if s not in w.busy]
            if shared and len(free) < self.cfg.num_bots:
                continue  # a shared world starts its bots together
            if self.cfg.eval_mode == "swarm":
                free = free[:1]  # one swarm evaluation takes the whole world
            if any(job.suspect for job in w.busy.values()):
                continue  # a suspect runs alone
            batch: list[tuple[int, EvalRequest]] = []
            waited = _waited(w) if free and queue else 0.0
            for slot in free:
                if not queue or (queue[0].suspect and (w.busy or batch)):
                    break
                job = queue.popleft()
                if job.requeued:
                    self.counters["retries"] += 1
                    self.on_event({"event": Event.RETRY, "uid": job.request.uid, "index": job.request.index,
                                   "attempt": job.attempts + 1, "world": w.index})
                job.attempts += 1
                job.started, job.waited = time.monotonic(), waited
                w.busy[slot] = job
                batch.append((slot, job.request))
                if job.suspect:
                    break
            if batch:
                try:
                    w.world.send(batch)
                except (OSError, EOFError):  # it died since its last result: its sentinel tells the rest
                    w.gone = True
                    for slot, _ in reversed(batch):
                        job = w.busy.pop(slot)
                        job.attempts -= 1  # it never reached the world
                        queue.appendleft(job)

    def _give_up(self, job: Job) -> EvalResult:
        msg = (f"{job.fault or 'its world hung or died'} ({job.attempts} attempt(s), max_attempts = "
               f"{self.cfg.max_attempts})")
        self.on_event({"event": Event.FAIL, "uid": job.request.uid, "index": job.request.index,
                       "status": job.fault_status, "reason": msg})
        return EvalResult(job.request.uid, job.request.index, job.fault_status, math.nan, message=msg,
                          attempts=job.attempts)

    def simulated(self) -> "Simulated":
        """This coordinator as an evaluator of its PyBullet worlds alone (its robots stay idle): what
        post-evaluation on fresh seeds and the report's simulations take."""
        return Simulated(self)

    def evaluate(self, requests: list[EvalRequest], robots: bool = True) -> list[EvalResult]:
        """One result per request, in request order; `robots` False: on the PyBullet worlds only."""
        self._use_robots = robots
        try:
            return self._evaluate(requests)
        except KeyboardInterrupt:
            self.ctrl_c.clear()  # on its way up: not to be raised again by a later evaluate
            raise
        finally:
            self._use_robots = True

    # complexity over 10: the wait loop over sentinels, pipes and deadlines: one place for every way a world ends
    def _evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]:  # noqa: C901
        queue: deque[Job] = deque(Job(i, r) for i, r in enumerate(requests))
        results: dict[int, EvalResult] = {}
        deadline = self.cfg.time_timeout + GRACE_S
        while len(results) < len(requests):
            self.ctrl_c.check()  # (at most a second after a Ctrl-C that something swallowed)
            self._dispatch(queue, results)
            if len(results) == len(requests):
                break
            now = time.monotonic()
            times = [job.started + deadline - now for w in self.worlds if not w.robot and not w.compiling
                     for job in w.busy.values()]
            timeout = max(0.0, min(times + [1.0]))
            live = [w for w in self.worlds if not w.lost]
            handles: dict[Any, WorldHandle] = {w.conn: w for w in live}
            handles |= {w.world.sentinel: w for w in live if w.world.sentinel is not None}
            for ready in wait(list(handles), timeout):
                w = handles[ready]
                if self.worlds[w.index] is not w:
                    continue  # already restarted in this round
                self._receive(w, queue, results)  # results it sent before dying still count
                if w.world.dead() and self.worlds[w.index] is w and not w.lost:
                    self.on_event({"event": Event.CRASH, "world": w.index, "pid": w.pid,
                                   "exitcode": getattr(getattr(w.world, "process", None), "exitcode", None)})
                    self._restart(w, "died", queue, set())
            now = time.monotonic()
            for w in list(self.worlds):
                if (any(now - job.started > deadline for job in w.busy.values())
                        or (not w.ready and now - w.started > START_TIMEOUT_S)):
                    _excuse_waiting(w)  # a busy machine slows a world down; that is not a hang
                late = {job.pos for job in w.busy.values()
                        if now - job.started > deadline and not w.robot and not w.compiling}
                if late:
                    self.counters["timeouts"] += len(late)
                    for job in w.busy.values():
                        if job.pos in late:
                            self.on_event({"event": Event.TIMEOUT, "uid": job.request.uid, "index": job.request.index,
                                           "world": w.index, "pid": w.pid, "deadline_s": deadline})
                    self._restart(w, "hung", queue, late)
                elif not w.ready and not w.compiling and now - w.started > START_TIMEOUT_S:
                    self._restart(w, "did not start", queue, set())
        return [results[i] for i in range(len(requests))]

    # complexity over 10: one branch per message of the world protocol
    def _receive(self, w: WorldHandle, queue: deque[Job], results: dict[int, EvalResult]) -> None:  # noqa: C901
        try:
            while w.conn.poll():
                msg = w.conn.recv()
                if msg[0] == "ready":
                    w.ready, w.pid = True, msg[1]
                    self.failed_starts[w.index] = 0
                    self.on_event({"event": Event.WORLD_START, "world": w.index, "pid": w.pid})
                elif msg[0] == "compiling":
                    w.compiling = True
                elif msg[0] == "compiled":  # its deadlines count from the end of the compilation
                    w.compiling, w.started, w.waited = False, time.monotonic(), _waited(w)
                    for job in w.busy.values():
                        job.started, job.waited = w.started, w.waited
                elif msg[0] == "result":
                    job = w.busy.pop(msg[1])
                    job.suspect = False
                    result = dataclasses.replace(msg[2], attempts=job.attempts)
                    results[job.pos] = result
                    if w.robot:  # where it ran: a robot's result is not reproducible from its seed
                        self.on_event({"event": Event.ROBOT_EVAL, "target": w.robot, "uid": result.uid,
                                       "index": result.index, "status": result.status,
                                       "fitness": None if math.isnan(result.fitness) else result.fitness})
                    if result.status != DONE:
                        self.on_event({"event": Event.FAIL, "uid": result.uid, "index": result.index,
                                       "status": result.status, "reason": result.message,
                                       "traceback": result.traceback})
                elif msg[0] == "lost":  # its evaluation is not the genome's fault: it runs on a world
                    job = w.busy.pop(msg[1])
                    job.attempts -= 1
                    job.requeued = True
                    queue.appendleft(job)
                    w.gone = w.lost = True
                    self.on_event({"event": Event.ROBOT_LOST, "target": w.robot, "uid": job.request.uid,
                                   "index": job.request.index, "reason": msg[2]})
                    break
                elif msg[0] == "error":
                    raise DseError(msg[1] if w.robot else f"world process {w.index}: {msg[1]}")
                elif msg[0] == "died":  # a Ray actor is gone; dead() now says so
                    w.last_words = msg[1]
                    break
        except (EOFError, OSError):  # it died mid-message: the sentinel tells the rest
            w.gone = True

    def wait_ready(self, timeout: float = START_TIMEOUT_S) -> None:
        """Block until every world has started or died (for measuring start-up, and at close, so that
        every world that starts is logged whatever the run's length)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            waiting = [w for w in self.worlds if not w.ready and not w.gone and not w.world.dead()]
            if not waiting:
                return
            handles: dict[Any, WorldHandle] = {w.conn: w for w in waiting}
            handles |= {w.world.sentinel: w for w in waiting if w.world.sentinel is not None}
            for ready in wait(list(handles), min(0.5, max(0.0, end - time.monotonic()))):
                self._receive(handles[ready], deque(), {})

    def pids(self) -> list[int]:
        return [w.pid for w in self.worlds]

    def close(self, drain: bool = False) -> None:
        """Stop every world; with `drain`, first wait for the worlds still starting, so that their
        start is logged (a run ends the same way however quickly it ran)."""
        if drain:
            self.wait_ready()
        try:
            for w in self.worlds:
                w.world.stop()
            end = time.monotonic() + 3.0
            for w in self.worlds:
                w.world.join(max(0.0, end - time.monotonic()))
                self._kill(w)
            self.backend.close()
        finally:
            self.ctrl_c.remove()

    def __enter__(self) -> "Coordinator":
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(drain=exc_type is None)


class Simulated:
    """A coordinator's PyBullet worlds as an evaluator (Coordinator.simulated)."""

    def __init__(self, coordinator: Coordinator) -> None:
        self._coordinator = coordinator
        self.counters = coordinator.counters

    def evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]:
        return self._coordinator.evaluate(requests, robots=False)


def evaluate_apart(cfg: Config, requests: list[EvalRequest]) -> list[EvalResult]:
    """The requests on one world process of their own, one attempt each: a plug-in that hangs past
    time_timeout is a TIMEOUT, one that ends its process a CRASH, each saying so, and this process goes on."""
    co = Coordinator(cfg.replace(num_worlds=1, max_attempts=1, backend="local"))
    try:
        return co.evaluate(requests)
    finally:
        co.close()  # no drain: a world restarted after the last fault is not waited for

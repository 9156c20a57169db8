"""One evaluation of a genome on one robot slot of a world, and a runner for many on one world.

Every random number of an evaluation (spawn jitter, wheel slip, lidar noise) comes from its own
seed, drawn in a fixed order, so the same request gives bit-identical results in any slot,
process or world.
"""

from __future__ import annotations

import dataclasses
import math
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from . import swarm
from .behaviours import BehaviourSet
from .config import Config
from .controller import TIME_STATE, VARIABLES, Controller, sector_minima
from .fitness import FitnessFunction, LaserScan, Odometry
from .records import DONE, FAIL, PROG, REST, WAIT, EvalRequest, EvalResult
from .sim import robot
from .sim.world import World
from .spawn import start_pose

TRACE_HEADER = ["bot", "time_s", "x_m", "y_m", "yaw_rad", "state", "behaviour", *VARIABLES, "contact", "fitness"]


@dataclass(frozen=True)
class Setup:
    """What a world needs besides the request to run an evaluation."""

    cfg: Config
    behaviours: BehaviourSet
    make_controller: Callable[[dict[str, Any]], Controller]
    make_fitness: Callable[[], FitnessFunction]


class Episode:
    def __init__(self, world: World, slot: int, request: EvalRequest, setup: Setup, spawn: int = 0,
                 trace: list[list[Any]] | None = None, history_every_s: float = 0.0,
                 on_sample: Callable[[float, dict[str, float]], None] | None = None):
        cfg, spec = setup.cfg, world.spec
        self.world, self.slot, self.request, self.trace = world, slot, request, trace
        self.noise = spec.noise if cfg.noise else spec.without_noise().noise
        self.ctrl = setup.make_controller(request.genome)
        self.n_cycles = max(1, round(cfg.time_eval / cfg.time_cycle))
        self.dt_cycle = cfg.time_cycle
        self.rng = np.random.default_rng(request.seed)
        x, y, th = spec.spawn[spawn % len(spec.spawn)]
        if world.layout != "shared":  # spawn variety (spawn_mode); a shared arena keeps each bot's own pose
            x, y, th = start_pose(spec, cfg, request.seed, (x, y, th))
        jitter = self.rng.normal(0.0, 1.0, 3)
        x += jitter[0] * self.noise.spawn_xy_m
        y += jitter[1] * self.noise.spawn_xy_m
        th += jitter[2] * self.noise.spawn_yaw_rad
        world.reset_slot(slot, x, y, th)
        self.slip = (self.rng.normal(0.0, self.noise.wheel_slip, (self.n_cycles, 2)).tolist()
                     if self.noise.wheel_slip > 0 else None)
        self.behaviours = setup.behaviours.behaviours
        self.obstacle_idx = [b.indices(spec.lidar.num_rays) for b in self.behaviours]
        self.blocked = [False] * len(self.behaviours)
        self.cmd = [robot.clamp_command(b.vel_linear, b.vel_angular) for b in self.behaviours]
        self.vars = [spec.lidar.range_max_m] * 5 + [0.0]
        self.state, self.k, self.k_enter = self.ctrl.start, 0, 0
        self.odom_msg = Odometry()
        lid = spec.lidar
        self.scan_msg = LaserScan(np.zeros(lid.num_rays), 0.0, 2 * math.pi * (1 - 1 / lid.num_rays),
                                  2 * math.pi / lid.num_rays, lid.range_min_m, lid.range_max_m, 1 / lid.rate_hz)
        self.ff = ff = setup.make_fitness()
        ff.world = spec
        period = ff.params.get("time_cycle", cfg.time_cycle)
        every = period / cfg.time_cycle
        if abs(every - round(every)) > 1e-6 or round(every) < 1:
            from .errors import ConfigError

            raise ConfigError(f"fitness '{ff.name}': params time_cycle {period} s is not a whole multiple "
                              f"of the control cycle time_cycle {cfg.time_cycle} s")
        self.fit_every = round(every)
        ff.pose, ff.time_s, ff.contact = world.pose(slot), 0.0, False
        self.shared = ff.shared = world.layout == "shared"
        ff.reset()
        ff.running = True
        self.history: list[tuple[float, dict[str, float]]] = []
        self.on_sample = on_sample
        self.history_every = round(history_every_s / cfg.time_cycle) if history_every_s > 0 else 0
        self.wall0 = time.perf_counter()

    def _scan(self) -> None:
        w, lid = self.world, self.world.spec.lidar
        r = w.scan(self.slot, self.noise.lidar_range_m, self.rng)
        self.vars[:5] = sector_minima(r, lid.range_min_m, lid.range_max_m)
        self.blocked = [b.sees_obstacle(r, idx) for b, idx in zip(self.behaviours, self.obstacle_idx)]
        self.scan_msg.ranges = r
        self.ff.scan_handler(self.scan_msg)

    def cycle(self) -> bool:
        """One control cycle; True when the episode is over."""
        k, ff, x = self.k, self.ff, self.vars
        if k % self.world.scan_every == 0:
            self._scan()
        x[TIME_STATE] = (k - self.k_enter) * self.dt_cycle
        for guard, dst in self.ctrl.transitions[self.state]:
            if guard(x):
                self.state, self.k_enter, x[TIME_STATE] = dst, k, 0.0
                break
        b = self.ctrl.behaviour_of[self.state]
        v, w = (0.0, 0.0) if self.blocked[b] else self.cmd[b]
        contact = self.world.drive(self.slot, v, w, self.slip[k] if self.slip is not None else None)
        self.k = k = k + 1
        ff.time_s = k * self.dt_cycle
        ff.pose = self.world.pose(self.slot)
        ff.contact = ff.contact or contact
        if self.shared:
            ff.nearest_robot_m = self.world.nearest_robot(self.slot)
            ff.robot_contact = ff.robot_contact or self.world.slots[self.slot].robot_contact
        self.odom_msg.set(*self.world.odometry(self.slot))
        ff.odom_handler(self.odom_msg)
        if k % self.fit_every == 0:
            ff.fitness_updater()
            ff.contact = ff.robot_contact = False
        if self.trace is not None:
            self.trace.append([self.slot, round(ff.time_s, 6), *ff.pose, self.ctrl.state_names[self.state],
                               self.ctrl.behaviour_names[self.state], *x, int(contact), float(ff.fitness)])
        if self.history_every and k % self.history_every == 0:
            self.history.append((ff.time_s, dict(ff.components())))
            if self.on_sample is not None:
                self.on_sample(*self.history[-1])
        return k >= self.n_cycles

    def result(self) -> EvalResult:
        self.ff.running = False
        fitness = number(self.ff.fitness, "self.fitness")
        comps = {k: number(v, f"components()[{k!r}]") for k, v in self.ff.components().items()}
        try:
            objectives = {k: float(v) for k, v in self.ff.objectives().items()}
        except Exception as exc:  # a plug-in's bug: a FAIL only where the run needs the objectives
            from .config import current

            if current().objectives:
                return failure(self.request, exc, self.wall0)
            objectives = {}
        return EvalResult(self.request.uid, self.request.index, DONE, fitness, comps,
                          self.k * self.dt_cycle, time.perf_counter() - self.wall0,
                          history=tuple(self.history), objectives=objectives)


class BadValue(TypeError):
    """A plug-in handed over a value of the wrong kind; the message says which (no traceback of ours)."""


def number(value: Any, what: str) -> float:
    """A fitness plug-in's value as a float; anything else (a string, None, a list) is its bug."""
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        from .errors import shorten

        raise BadValue(f"the fitness plug-in set {what} to {shorten(repr(value), 60)} "
                        f"({type(value).__name__}); it must be a number")
    return float(value)


def failure(request: EvalRequest, exc: BaseException, wall0: float) -> EvalResult:
    """An exception in a genome or fitness plug-in is reported as data: a FAIL with its traceback.
    A plug-in calling sys.exit() is one too: it ends its evaluation, never the process."""
    from .errors import shorten

    if isinstance(exc, BadValue):
        message, tb = str(exc), ""
    elif isinstance(exc, SystemExit):
        message, tb = f"the plug-in called sys.exit({shorten(repr(exc.code), 60)})", plugin_traceback(exc)
    else:
        message, tb = shorten(f"{type(exc).__name__}: {exc}", 300), plugin_traceback(exc)
    return EvalResult(request.uid, request.index, FAIL, math.nan, {}, 0.0, time.perf_counter() - wall0, message, tb)


def plugin_traceback(exc: BaseException) -> str:
    """The traceback of an exception, showing only the plug-in's frames when there are any (ours are
    the same every time and hide where its bug is)."""
    import os

    ours = os.path.dirname(os.path.abspath(__file__)) + os.sep
    tb = traceback.TracebackException.from_exception(exc)
    theirs = [f for f in tb.stack if not f.filename.startswith(ours)]
    if theirs:
        tb.stack = traceback.StackSummary.from_list(theirs)
    return "".join(tb.format())


class Runner:
    """The evaluation targets of one world: start a request on a free slot, step all busy slots one
    control cycle at a time, collect what finished.

    Each slot's status moves WAIT -> REST (reset) -> PROG -> DONE or FAIL -> WAIT, reported to
    `on_status(slot, status)`. An evaluation still running after time_timeout wall seconds is a FAIL.
    An exception in a genome or a fitness plug-in is a FAIL with its traceback; a user error
    (DseError) propagates."""

    def __init__(self, world: World, setup: Setup, *, history_every_s: float = 0.0,
                 on_sample: Callable[[float, dict[str, float]], None] | None = None,
                 on_status: Callable[[int, str], None] | None = None):
        self.world, self.setup = world, setup
        self.history_every_s, self.on_sample = history_every_s, on_sample
        self.status = on_status or (lambda slot, code: None)
        self.active: dict[int, Episode] = {}
        self.finished: list[tuple[int, EvalResult]] = []
        self.swarms: dict[int, tuple[EvalRequest, list[int], dict[int, EvalResult]]] = {}  # by leading slot
        self.member_of: dict[int, int] = {}  # slot -> leading slot of its swarm
        for slot in range(world.num_bots):
            self.status(slot, WAIT)

    def free_slots(self) -> list[int]:
        return [i for i in range(self.world.num_bots) if i not in self.active]

    def _finish(self, slot: int, result: EvalResult) -> None:
        self.active.pop(slot, None)
        self.world.remove(slot)
        self.status(slot, result.status)
        self.status(slot, WAIT)
        leader = self.member_of.pop(slot, None)
        if leader is None:
            self.finished.append((slot, result))
            return
        req, slots, got = self.swarms[leader]
        got[slot] = result
        if result.status == FAIL:  # one bot failed: so has the swarm; stop the others
            for other in slots:
                if other in self.active and self.member_of.get(other) == leader:
                    self._finish(other, dataclasses.replace(result, message=f"bot {slot}: {result.message}"))
        if len(got) == len(slots):
            del self.swarms[leader]
            self.finished.append((leader, swarm.combine(req, [got[i] for i in slots],
                                                        self.setup.cfg.swarm_aggregate)))

    def start(self, slot: int, req: EvalRequest, trace: list[list[Any]] | None = None) -> None:
        """Start req on `slot`; a swarm request (bots > 1) takes slots 0 … bots-1 and reports one result
        on slot 0 when all its bots have ended."""
        if req.bots > 1:
            slots = list(range(req.bots))
            self.swarms[slot] = (req, slots, {})
            for i in slots:
                self.member_of[i] = slot
            for i in slots:
                if self.member_of.get(i) == slot:  # not already ended by a failing sibling
                    self._start_one(i, dataclasses.replace(req, seed=swarm.bot_seed(req.seed, i), bots=1), trace)
            return
        self._start_one(slot, req, trace)

    def _start_one(self, slot: int, req: EvalRequest, trace: list[list[Any]] | None = None) -> None:
        from .errors import DseError

        wall0 = time.perf_counter()
        self.status(slot, REST)
        shared = self.world.layout == "shared"
        try:
            self.active[slot] = Episode(self.world, slot, req, self.setup, slot if shared else 0, trace,
                                        req.history_every_s or self.history_every_s, self.on_sample)
        except DseError:
            raise
        except (Exception, SystemExit) as exc:
            self._finish(slot, failure(req, exc, wall0))
            return
        self.status(slot, PROG)

    def step(self) -> list[tuple[int, EvalResult]]:
        """One control cycle of every busy slot; returns (slot, result) of those that ended."""
        from .errors import DseError

        deadline = self.setup.cfg.time_timeout
        ended: list[tuple[int, EvalResult]] = []  # finished after the cycle: all bots saw the same arena
        for slot, ep in list(self.active.items()):
            try:
                done = ep.cycle()
                if done:
                    ended.append((slot, ep.result()))
                    continue
            except DseError:
                raise
            except (Exception, SystemExit) as exc:
                ended.append((slot, failure(ep.request, exc, ep.wall0)))
                continue
            if time.perf_counter() - ep.wall0 > deadline:
                ended.append((slot, EvalResult(ep.request.uid, ep.request.index, FAIL, math.nan,
                                               time_sim_s=ep.k * ep.dt_cycle, wall_s=time.perf_counter() - ep.wall0,
                                               message=f"missed the deadline time_timeout = {deadline:g} s")))
        for slot, result in ended:
            if slot in self.active:  # not already ended with a failing swarm sibling
                self._finish(slot, result)
        out, self.finished = self.finished, []
        return out


def run_on_world(world: World, setup: Setup, requests: list[EvalRequest], *, time_factor: float = 0.0,
                 traces: dict[int, list[list[Any]]] | None = None, history_every_s: float = 0.0,
                 on_sample: Callable[[float, dict[str, float]], None] | None = None,
                 on_status: Callable[[int, str], None] | None = None) -> list[EvalResult]:
    """Run requests on one world in this process (isolated: each slot takes the next request as soon
    as it is free; shared: num_bots at a time, all starting together). Results in request order.
    time_factor > 0 paces the run at that many simulated seconds per wall second; 0 runs flat out."""
    runner = Runner(world, setup, history_every_s=history_every_s, on_sample=on_sample, on_status=on_status)
    queue = list(enumerate(requests))
    results: dict[int, EvalResult] = {}
    position: dict[int, int] = {}
    t_wall0, sim_t = time.perf_counter(), 0.0
    while queue or runner.active:
        if world.layout != "shared" or not runner.active:
            for slot in runner.free_slots():
                if not queue:
                    break
                pos, req = queue.pop(0)
                position[slot] = pos
                runner.start(slot, req, traces.setdefault(pos, []) if traces is not None else None)
        for slot, result in runner.step():
            results[position[slot]] = result
        if time_factor > 0:
            sim_t += setup.cfg.time_cycle
            time.sleep(max(0.0, sim_t / time_factor - (time.perf_counter() - t_wall0)))
    return [results[i] for i in range(len(requests))]

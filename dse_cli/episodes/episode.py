"""One evaluation of a genome on one robot slot of a world, and a runner for many on one world.

Every random number of an evaluation (spawn jitter, wheel slip, lidar noise) comes from its own
seed, drawn in a fixed order, so the same request gives bit-identical results in any slot,
process or world. The timing of command delivery (the motor clock's phase, each command's delay)
comes from a second stream of the same seed, drawn with or without noise: it is physics, and
turning the noise off leaves it as it is.
"""

from __future__ import annotations

import dataclasses
import math
import time
import traceback
from typing import Any, Callable

import numpy as np

from ..config import Config
from ..fitness import GATE_HYSTERESIS_M, Coverage, Driver, Gate, LaserScan, Odometry
from ..records import DONE, FAIL, PROG, REST, TIMEOUT, WAIT, EvalRequest, EvalResult
from ..sim import kinematic as K
from ..sim import robot
from ..sim.lidar import normal_into
from ..sim.world import World
from ..swarmfitness import share_cells
from . import cycle as C
from . import swarm
from .controller import Controller
from .setup import Setup
from .spawn import clearance_of, jittered, start_pose

MOTOR_STREAM = 0x6D6F746F72  # "motor": the seed's second stream, for the command timing


class Batch:
    """The arrays of the compiled control cycle (dse_cli/episodes/cycle.py) for all slots of one world."""

    NOISE_ROWS = 512  # scans of lidar noise drawn at a time (the seed's stream is the same in any chunks)

    def __init__(self, world: World, setup: Setup):
        cfg, spec, lid = setup.cfg, world.spec, world.spec.lidar
        nb, nr = world.num_bots, lid.num_rays
        self.world, self.n_cycles = world, max(1, round(cfg.time_eval / cfg.time_cycle))
        noise = spec.noise if cfg.noise else spec.without_noise().noise
        self.lidar_sigma = noise.lidar_range_m
        st = world.state
        c = np.zeros(C.NC)
        c[C.C_DT], c[C.C_RMIN], c[C.C_RMAX] = cfg.time_cycle, lid.range_min_m, lid.range_max_m
        c[C.C_LIDAR_X], c[C.C_SCAN_EVERY], c[C.C_NCYC] = robot.LIDAR_OFFSET_M[0], world.scan_every, self.n_cycles
        c[C.C_KINEMATIC] = world.compiled_drive
        c[C.C_PY_SCAN] = world.lidar_kind == "pybullet" or world.caster.sparse or bool(spec.moving) \
            or world.layout == "shared" or not world.compiled_drive
        c[C.C_HYST] = GATE_HYSTERESIS_M
        c[C.C_CONTACT] = world.analytic_contact
        behaviours = setup.behaviours.behaviours
        med = max(b.num_obstacle_med for b in behaviours)
        b_idx = np.zeros((len(behaviours), med), dtype=np.int64)
        for j, b in enumerate(behaviours):
            b_idx[j, :b.num_obstacle_med] = b.indices(nr)
        caster = world.caster
        self.fixed = C.FixedArrays(
            np.array([(*robot.clamp_command(b.vel_linear, b.vel_angular), b.side, b.dist_follow, b.gain_follow)
                      for b in behaviours], dtype=float),
            np.array([b.dist_obstacle for b in behaviours]), b_idx,
            np.array([b.num_obstacle_med for b in behaviours], dtype=np.int64),
            caster.ca, caster.sa, caster._static, caster._circles, world.contact_shapes, np.empty((2, nr)))
        self.c = c
        self.ef, self.ei = np.zeros((nb, C.NEF)), np.zeros((nb, C.NEI), dtype=np.int64)
        self.vars, self.raw, self.ranges = np.zeros((nb, 6)), np.zeros((nb, nr)), np.zeros((nb, nr))
        self.blocked = np.zeros((nb, len(behaviours)), dtype=np.bool_)
        # per cycle: each wheel's slip and the command's delivery delay (s)
        self.act = np.zeros((nb, self.n_cycles if noise.wheel_slip > 0 or spec.motor.delay_max_s > 0 else 0, 3))
        rows = min(self.NOISE_ROWS, -(-self.n_cycles // world.scan_every)) if self.lidar_sigma > 0 else 0
        self.noise = np.zeros((nb, rows, nr))
        self.world_arrays = C.WorldArrays(st.f, st.n, st.m, st.p)
        self._genome_arrays(1, 1, 1)
        # the compiled code is loaded (or, the first time after an install, compiled) now, not in the
        # first evaluation, whose time_timeout would count it
        self.advance(np.zeros(0, dtype=np.int64), np.zeros(1, dtype=np.int64), 1)

    def _genome_arrays(self, states: int, transitions: int, instructions: int) -> None:
        nb = self.world.num_bots
        self.beh_of = np.zeros((nb, states), dtype=np.int64)
        self.t_start = np.zeros((nb, states + 1), dtype=np.int64)
        self.t_dst = np.zeros((nb, transitions), dtype=np.int64)
        self.p_start = np.zeros((nb, transitions + 1), dtype=np.int64)
        self.prog = np.zeros((nb, instructions, 3))
        self.stack = np.zeros(instructions + 1, dtype=np.int64)
        self.slots = C.SlotArrays(self.ef, self.ei, self.vars, self.raw, self.ranges, self.blocked, self.act,
                                  self.noise, self.beh_of, self.t_start, self.t_dst, self.p_start, self.prog)

    def load_genome(self, i: int, ctrl: Controller) -> None:
        """Slot i's rows of the genome tables (grown, keeping the other slots', when it needs more room)."""
        flat = [(prog, dst) for state in ctrl.programs for prog, dst in state]
        size = (len(ctrl.behaviour_of), max(1, len(flat)), max(1, sum(len(p) for p, _ in flat)))
        if any(need > have for need, have in zip(size, (self.beh_of.shape[1], self.t_dst.shape[1],
                                                         self.prog.shape[1]))):
            old = (self.beh_of, self.t_start, self.t_dst, self.p_start, self.prog)
            self._genome_arrays(*(max(a, b) for a, b in zip(size, (o.shape[1] for o in (old[0], old[2], old[4])))))
            for new, o in zip((self.beh_of, self.t_start, self.t_dst, self.p_start, self.prog), old):
                new[:, :o.shape[1]] = o
                if new is self.t_start or new is self.p_start:  # CSR ends stay at the last entry
                    new[:, o.shape[1]:] = o[:, -1:]
        self.beh_of[i, :len(ctrl.behaviour_of)] = ctrl.behaviour_of
        pos = t = 0
        for s, state in enumerate(ctrl.programs):
            self.t_start[i, s] = t
            for prog, dst in state:
                self.t_dst[i, t], self.p_start[i, t] = dst, pos
                self.prog[i, pos:pos + len(prog)] = prog
                pos += len(prog)
                t += 1
        self.t_start[i, len(ctrl.programs):] = t
        self.p_start[i, t:] = pos

    def advance(self, order: np.ndarray, cur: np.ndarray, max_steps: int) -> tuple[int, int]:
        return C.advance(order, cur, max_steps, self.c, self.world_arrays, self.slots, self.fixed, self.stack)


class Episode:
    def __init__(self, world: World, slot: int, request: EvalRequest, setup: Setup, batch: Batch, spawn: int = 0,
                 trace: list[list[Any]] | None = None, history_every_s: float = 0.0,
                 on_sample: Callable[[float, dict[str, float]], None] | None = None,
                 record: Callable[[str, Any, int], None] | None = None):
        cfg, spec = setup.cfg, world.spec
        self.world, self.slot, self.request, self.trace, self.batch = world, slot, request, trace, batch
        self.record, self._state_recorded = record, -1  # record(topic, ROS 2 message, t_ns): a rosbag2
        self.noise = spec.noise if cfg.noise else spec.without_noise().noise
        self.ctrl = setup.make_controller(request.genome)
        self.n_cycles = batch.n_cycles
        self.dt_cycle = cfg.time_cycle
        self.needs_objectives = bool(cfg.objectives)
        self.rng = np.random.default_rng(request.seed)
        x, y, th = spec.spawn[spawn % len(spec.spawn)]
        if world.layout != "shared":  # spawn variety (spawn_mode); a shared arena keeps each bot's own pose
            x, y, th = start_pose(spec, cfg, request.seed, (x, y, th))
        x, y, th = jittered((x, y, th), self.rng.normal(0.0, 1.0, 3), self.noise, clearance_of(world, slot))
        timing = np.random.default_rng([request.seed, MOTOR_STREAM])
        world.reset_slot(slot, x, y, th, timing.random())
        if batch.act.shape[1]:
            batch.act[slot] = 0.0
            if spec.motor.delay_max_s > 0:
                batch.act[slot, :, 2] = timing.uniform(0.0, spec.motor.delay_s(cfg.time_cycle), self.n_cycles)
        if self.noise.wheel_slip > 0:  # then the lidar noise, as the scans need it (Batch.NOISE_ROWS at a time)
            normal_into(self.rng, self.noise.wheel_slip, batch.act[slot, :, :2])
        self.ff = ff = setup.new_fitness()
        ff.world = spec
        period = ff.params.get("time_cycle", cfg.time_cycle)
        every = period / cfg.time_cycle
        if abs(every - round(every)) > 1e-6 or round(every) < 1:
            from ..errors import ConfigError

            raise ConfigError(f"fitness '{ff.name}': params time_cycle {period} s is not a whole multiple "
                              f"of the control cycle time_cycle {cfg.time_cycle} s")
        self.fit_every = round(every)
        ff.pose, ff.time_s, ff.contact = world.pose(slot), 0.0, False
        self.shared = ff.shared = world.layout == "shared"
        ff.reset()
        ff.running = True
        # exactly these: a subclass is a plug-in; coverage is driver's compiled part plus its samples here (post)
        kinds: dict[type, int] = {Driver: C.F_DRIVER, Gate: C.F_GATE, Coverage: C.F_DRIVER}
        self.kind = kinds.get(type(ff), C.F_PLUGIN)
        self.cover_every = ff.sample_every if type(ff) is Coverage else 0
        if self.kind == C.F_PLUGIN:
            lid = spec.lidar
            self.odom_msg = Odometry()
            self.scan_msg = LaserScan(np.zeros(lid.num_rays), 0.0, 2 * math.pi * (1 - 1 / lid.num_rays),
                                      2 * math.pi / lid.num_rays, lid.range_min_m, lid.range_max_m, 1 / lid.rate_hz)
        self.history: list[tuple[float, dict[str, float]]] = []
        self.on_sample = on_sample
        self.history_every = round(history_every_s / cfg.time_cycle) if history_every_s > 0 else 0
        self._load(batch, spec, cfg)
        self.wall0 = time.perf_counter()

    def _load(self, batch: Batch, spec: Any, cfg: Config) -> None:
        i, ff = self.slot, self.ff
        batch.load_genome(i, self.ctrl)
        e, n = batch.ef[i], batch.ei[i]
        e[:], n[:] = 0.0, 0
        batch.vars[i] = [spec.lidar.range_max_m] * 5 + [0.0]
        batch.blocked[i] = False
        n[C.STATE], n[C.FIT_EVERY], n[C.FKIND], n[C.SHARED] = self.ctrl.start, self.fit_every, self.kind, self.shared
        n[C.HIST] = math.gcd(self.history_every, self.cover_every)  # post() at each history and coverage sample
        n[C.STEPMODE] = self.kind == C.F_PLUGIN or self.trace is not None or self.world.gui or self.record is not None
        n[C.NOISE_POS] = batch.noise.shape[1]  # none drawn yet
        n[C.CMD_B] = -1  # no behaviour's command computed yet
        if self.kind != C.F_PLUGIN:
            e[C.DIST_COLLISION], e[C.TC_FIT] = ff.params["dist_collision"], ff.params["time_cycle"]
            assert isinstance(ff, Driver)
            n[C.DIST_EVERY], n[C.MOVE_W] = ff.distance_every, ff.move_samples
            e[C.MIN_MOVE] = ff.params["dist_min_move"]
        if self.kind == C.F_GATE:
            e[C.VGB], e[C.TGB] = ff.params["val_gate_bonus"], ff.params["time_gate_bonus"]
            if spec.gate is not None:
                (ax, ay), (bx, by) = spec.gate
                e[C.GAX], e[C.GAY], e[C.GBX], e[C.GBY] = ax, ay, bx, by
                e[C.GLEN], n[C.HASGATE] = math.hypot(bx - ax, by - ay), 1

    @property
    def k(self) -> int:
        return int(self.batch.ei[self.slot, C.KK])

    def draw_noise(self) -> None:
        b, i = self.batch, self.slot
        normal_into(self.rng, b.lidar_sigma, b.noise[i])
        b.ei[i, C.NOISE_POS] = 0

    def _sync_fitness(self) -> None:
        """A built-in fitness object's state from the compiled cycle's (for components() and objectives())."""
        ff: Any = self.ff
        e, n = self.batch.ef[self.slot], self.batch.ei[self.slot]
        ff.time_s, ff.pose = self.k * self.dt_cycle, self.world.pose(self.slot)
        ff.fitness, ff.distance, ff.t_collision = float(e[C.FIT]), float(e[C.DIST]), float(e[C.TCOL])
        ff.t_robot_collision = float(e[C.TRCOL])
        if isinstance(ff, Gate):
            ff.gate_bonus, ff.gate_passes = float(e[C.GBONUS]), int(n[C.GPASSES])
        if isinstance(ff, Coverage):
            ff.fitness = ff.score()

    def _cover(self, k: int) -> None:
        """A coverage sample (the built-in coverage, after the sync: visit() reads the distance)."""
        ff = self.ff
        if self.cover_every and k % self.cover_every == 0 and isinstance(ff, Coverage):
            ff.visit(*ff.pose[:2])
            ff.fitness = ff.score()

    def post(self) -> None:
        """The Python side of a cycle: a plug-in's handlers with its ROS-shaped messages, the trace row,
        the history sample, the GUI."""
        b, i, ff, k = self.batch, self.slot, self.ff, self.k
        contact = bool(self.world.state.n[i, K.CONTACT])
        if self.kind == C.F_PLUGIN:
            if b.ei[i, C.SCANNED]:  # as at scan time: before this cycle's pose and contact are set
                self.scan_msg.ranges = b.ranges[i].copy()
                ff.scan_handler(self.scan_msg)
            ff.time_s = k * self.dt_cycle
            ff.pose = self.world.pose(i)
            ff.contact = ff.contact or contact
            if self.shared:
                ff.nearest_robot_m = self.world.nearest_robot(i)
                ff.robot_contact = ff.robot_contact or self.world.slots[i].robot_contact
            self.odom_msg.set(*self.world.odometry(i))
            ff.odom_handler(self.odom_msg)
            if k % self.fit_every == 0:
                ff.fitness_updater()
                ff.contact = ff.robot_contact = False
        else:
            self._sync_fitness()
            self._cover(k)
        if self.world.gui:
            self.world.end_drive(i)
        if self.trace is not None:
            state = int(b.ei[i, C.STATE])
            self.trace.append([i, round(ff.time_s, 6), *ff.pose, self.ctrl.state_names[state],
                               self.ctrl.behaviour_names[state], *b.vars[i].tolist(), int(contact),
                               number(ff.fitness, "self.fitness")])
        if self.record is not None:
            self._record(k, contact)
        if self.history_every and k % self.history_every == 0:
            self.history.append((ff.time_s, dict(ff.components())))
            if self.on_sample is not None:
                self.on_sample(*self.history[-1])

    def _record(self, k: int, contact: bool) -> None:
        """A simulated cycle as a robot's topics (sim time): scan when one was taken, odom, the cmd_vel
        the FSM's behaviour sent, and dse_state when the state changed."""
        from ..ros2 import messages as M

        b, i, rec = self.batch, self.slot, self.record
        assert rec is not None
        t_ns = round(k * self.dt_cycle * 1e9)
        stamp = M.Time.of(k * self.dt_cycle)
        if b.ei[i, C.SCANNED]:
            rec("/scan", M.scan_message(b.ranges[i], self.world.spec.lidar, stamp), t_ns)
        rec("/odom", M.odom_message(self.world.odometry(i), stamp), t_ns)
        rec("/cmd_vel", M.twist(float(b.ef[i, C.E_V]), float(b.ef[i, C.E_W])), t_ns)
        state = int(b.ei[i, C.STATE])
        if state != self._state_recorded:
            self._state_recorded = state
            rec("/dse_state", M.String(self.ctrl.state_names[state]), t_ns)

    def result(self) -> EvalResult:
        if self.kind != C.F_PLUGIN:
            self._sync_fitness()
        elif isinstance(self.ff, Coverage):  # a swarm's cells are complete once every bot has ended its cycles
            self.ff.fitness = self.ff.score()
        self.ff.running = False
        fitness = number(self.ff.fitness, "self.fitness")
        comps = {k: number(v, f"components()[{k!r}]") for k, v in self.ff.components().items()}
        try:
            objectives = {k: float(v) for k, v in self.ff.objectives().items()}
        except Exception as exc:  # a plug-in's bug: a FAIL only where the run needs the objectives
            if self.needs_objectives:
                return failure(self.request, exc, self.wall0)
            objectives = {}
        return EvalResult(self.request.uid, self.request.index, DONE, fitness, comps,
                          self.k * self.dt_cycle, time.perf_counter() - self.wall0,
                          history=tuple(self.history), objectives=objectives,
                          end_xy_m=tuple(float(v) for v in self.world.pose(self.slot)[:2]))


class BadValue(TypeError):
    """A plug-in handed over a value of the wrong kind; the message says which (no traceback of ours)."""


def number(value: Any, what: str) -> float:
    """A fitness plug-in's value as a float; anything else (a string, None, a list) is its bug."""
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        from ..errors import shorten

        raise BadValue(f"the fitness plug-in set {what} to {shorten(repr(value), 60)} "
                        f"({type(value).__name__}); it must be a number")
    if not math.isfinite(value):  # NaN or infinite: no mean, rank or crowding distance can use it
        raise BadValue(f"the fitness plug-in set {what} to {float(value)}; it must be a finite number")
    return float(value)


def failure(request: EvalRequest, exc: BaseException, wall0: float) -> EvalResult:
    """An exception in a genome or fitness plug-in is reported as data: a FAIL with its traceback.
    A plug-in calling sys.exit() is one too: it ends its evaluation, never the process."""
    from ..errors import shorten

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

    ours = os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep  # dse_cli/
    tb = traceback.TracebackException.from_exception(exc)
    theirs = [f for f in tb.stack if not f.filename.startswith(ours)]
    if theirs:
        tb.stack = traceback.StackSummary.from_list(theirs)
    return "".join(tb.format())


class Runner:
    """The evaluation targets of one world: start a request on a free slot, step all busy slots one
    control cycle at a time, collect what finished.

    Each slot's status moves WAIT -> REST (reset) -> PROG -> DONE, FAIL or TIMEOUT -> WAIT, reported to
    `on_status(slot, status)`. An evaluation still running after time_timeout wall seconds is a TIMEOUT.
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
        self.batch = Batch(world, setup)
        self.cur = np.zeros(1, dtype=np.int64)  # the compiled loop's place in the current world step
        self.carried: dict[int, tuple[list[Any], list[Any]]] = {}  # by (leading) slot: what its result carries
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
            self.finished.append((slot, self._carry(slot, result)))
            return
        req, slots, got = self.swarms[leader]
        got[slot] = result
        if result.status != DONE:  # one bot failed: so has the swarm; stop the others
            for other in slots:
                if other in self.active and self.member_of.get(other) == leader:
                    self._finish(other, dataclasses.replace(result, message=f"bot {slot}: {result.message}"))
        if len(got) == len(slots):
            del self.swarms[leader]
            self.finished.append((leader, self._carry(leader, swarm.combine(req, [got[i] for i in slots],
                                                                            self.setup.cfg.swarm_aggregate))))

    def _carry(self, slot: int, result: EvalResult) -> EvalResult:
        """The result with the trace rows and topics its request asked to carry (out of a world process)."""
        if slot not in self.carried:
            return result
        rows, topics = self.carried.pop(slot)
        return dataclasses.replace(result, trace=tuple(tuple(r) for r in rows), recorded=tuple(topics))

    def start(self, slot: int, req: EvalRequest, trace: list[list[Any]] | None = None,
              record: Callable[[str, Any, int], None] | None = None) -> None:
        """Start req on `slot`; a swarm request (bots > 1) takes slots 0 … bots-1 and reports one result
        on slot 0 when all its bots have ended. A request with `trace` or `record` (and no list or
        callback given here) gets its trace rows or topics back in its result."""
        if (req.trace and trace is None) or (req.record and record is None):
            rows: list[Any] = []
            topics: list[Any] = []
            self.carried[slot] = (rows, topics)
            trace = rows if req.trace and trace is None else trace
            if req.record and record is None:
                record = lambda topic, msg, t_ns: topics.append((topic, msg, t_ns))  # noqa: E731
        if req.bots > 1:
            slots = list(range(req.bots))
            self.swarms[slot] = (req, slots, {})
            for i in slots:
                self.member_of[i] = slot
            for i in slots:
                if self.member_of.get(i) == slot:  # not already ended by a failing sibling
                    self._start_one(i, dataclasses.replace(req, seed=swarm.bot_seed(req.seed, i), bots=1), trace,
                                    record if i == slots[0] else None)
            share_cells([self.active[i].ff for i in slots if i in self.active])  # the swarm's one coverage
            return
        self._start_one(slot, req, trace, record)

    def _start_one(self, slot: int, req: EvalRequest, trace: list[list[Any]] | None = None,
                   record: Callable[[str, Any, int], None] | None = None) -> None:
        from ..errors import DseError

        wall0 = time.perf_counter()
        self.status(slot, REST)
        shared = self.world.layout == "shared"
        try:
            self.active[slot] = Episode(self.world, slot, req, self.setup, self.batch, slot if shared else 0, trace,
                                        req.history_every_s or self.history_every_s, self.on_sample, record)
        except DseError:
            raise
        except (Exception, SystemExit) as exc:
            self._finish(slot, failure(req, exc, wall0))
            return
        self.status(slot, PROG)

    # complexity over 10: drives the compiled loop through its pause codes; one branch per pause
    def step(self, max_steps: int = 1000) -> list[tuple[int, EvalResult]]:  # noqa: C901
        """Control cycles of every busy slot, all slots one cycle at a time, until an episode ends (or
        max_steps cycles); returns (slot, result) of those that ended."""
        from ..errors import DseError

        deadline = self.setup.cfg.time_timeout
        world, batch = self.world, self.batch
        failed: dict[int, EvalResult] = {}
        if self.active:
            order = np.fromiter(self.active, dtype=np.int64)
            if batch.ei[order, C.STEPMODE].any():  # Python runs every cycle anyway: check its deadline as often
                max_steps = 1
            self.cur[0] = 0
            while True:
                code, i = batch.advance(order, self.cur, max_steps)
                if code == C.STEP_END:
                    break
                ep = self.active[i]
                try:
                    if code in (K.NEED_Q1, K.NEED_Q2):
                        world.serve(i, code)
                    elif code == C.NEED_NOISE:
                        ep.draw_noise()
                    elif code == C.NEED_SCAN:
                        if world.layout == "shared":
                            world.sync_others(i)
                        batch.raw[i] = world.scan_raw(i)
                        batch.ei[i, C.PH] = C.PH_SCANNED
                    elif code == C.NEED_DRIVE:
                        k = ep.k
                        sl, sr, delay = batch.act[i, k].tolist() if batch.act.shape[1] else (0.0, 0.0, 0.0)
                        v, w = float(batch.ef[i, C.E_V]), float(batch.ef[i, C.E_W])
                        world.state.n[i, K.CONTACT] = world.drive(i, v, w, (sl, sr), delay)
                        batch.ei[i, C.PH] = C.PH_DRIVEN
                    else:
                        ep.post()
                except DseError:
                    raise
                except (Exception, SystemExit) as exc:
                    failed[i] = failure(ep.request, exc, ep.wall0)
                    batch.ei[i, C.DONE], batch.ei[i, C.PH] = 1, C.PH_POSTWAIT  # it ends with this world step
        ended: list[tuple[int, EvalResult]] = []  # finished after the step: all bots saw the same arena
        now = time.perf_counter()
        for slot, ep in list(self.active.items()):
            if slot in failed:
                ended.append((slot, failed[slot]))
            elif batch.ei[slot, C.DONE]:
                try:
                    ended.append((slot, ep.result()))
                except DseError:
                    raise
                except (Exception, SystemExit) as exc:
                    ended.append((slot, failure(ep.request, exc, ep.wall0)))
            elif now - ep.wall0 > deadline:
                ended.append((slot, EvalResult(ep.request.uid, ep.request.index, TIMEOUT, math.nan,
                                               time_sim_s=ep.k * ep.dt_cycle, wall_s=now - ep.wall0,
                                               message=f"it ran past time_timeout = {deadline:g} s")))
        for slot, result in ended:
            if slot in self.active:  # not already ended with a failing swarm sibling
                self._finish(slot, result)
        out, self.finished = self.finished, []
        return out


def run_on_world(world: World, setup: Setup, requests: list[EvalRequest], *, time_factor: float = 0.0,
                 traces: dict[int, list[list[Any]]] | None = None, history_every_s: float = 0.0,
                 on_sample: Callable[[float, dict[str, float]], None] | None = None,
                 on_status: Callable[[int, str], None] | None = None,
                 record: Callable[[str, Any, int], None] | None = None) -> list[EvalResult]:
    """Run requests on one world in this process (isolated: each slot takes the next request as soon
    as it is free; shared: num_bots at a time, all starting together). Results in request order.
    time_factor > 0 paces the run at that many simulated seconds per wall second; 0 runs flat out.
    `record` gets the first request's topics (a rosbag2 of it; see Episode._record)."""
    runner = Runner(world, setup, history_every_s=history_every_s, on_sample=on_sample, on_status=on_status)
    queue = list(enumerate(requests))
    results: dict[int, EvalResult] = {}
    position: dict[int, int] = {}
    t_wall0, sim_t = time.perf_counter(), 0.0
    while queue or runner.active:
        if world.layout != "shared" or not runner.active:
            while queue and runner.free_slots():  # asked again each time: a swarm request takes every slot
                slot = runner.free_slots()[0]
                pos, req = queue.pop(0)
                position[slot] = pos
                runner.start(slot, req, traces.setdefault(pos, []) if traces is not None else None,
                             record if pos == 0 else None)
        for slot, result in runner.step(1 if time_factor > 0 else 1000):
            results[position[slot]] = result
        if time_factor > 0:
            sim_t += setup.cfg.time_cycle
            time.sleep(max(0.0, sim_t / time_factor - (time.perf_counter() - t_wall0)))
    return [results[i] for i in range(len(requests))]

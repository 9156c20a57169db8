"""Evaluating a genome on a ROS 2 robot (a TurtleBot3, its Gazebo twin or `dse serve-ros2`), in real time.

dse runs the FSM itself, every time_cycle wall seconds, on the robot's ``scan`` and ``odom``: the same
guard variables, behaviours (with their obstacle stop) and fitness functions as in simulation, the
fitness plug-ins receiving the robot's own messages (``msg.ranges`` as a numpy array, index 0 ahead,
counter-clockwise, rotated when the scan's angle_min is not 0). It publishes ``cmd_vel``. An
evaluation lasts time_eval seconds of wall time; time_timeout ends it as a TIMEOUT, and the
watchdog (no scan, or odometry, for watchdog_s seconds) as a FAIL "lidar silent".

Safety: however an evaluation ends (done, FAIL, deadline, Ctrl-C, SIGTERM, an exception), dse
publishes zero velocity STOP_REPEATS times and waits for the robot to acknowledge them before it lets
go. A dse killed with SIGKILL cannot: the robot keeps its last command until its own cmd_vel timeout
(see the README).

The pose a fitness reads (``self.pose``) is the odometry's; with a target "world" it is moved into
that world's frame from its first spawn pose (where serve-ros2 starts its robot). ``self.contact``
is always False (a robot has no contact sensor; the lidar counts collisions).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator

import numpy as np

from ..episodes.controller import TIME_STATE
from ..episodes.cycle import behaviour_command, guard_variables
from ..episodes.episode import failure, number
from ..episodes.setup import Setup
from ..errors import DseError, Interrupted
from ..proctree import signals_held
from ..records import DONE, FAIL, TIMEOUT, EvalRequest, EvalResult, Status
from ..sim import robot as rb
from . import messages as M
from .targets import Ros2Target
from .transport import Node, Ros2Error, acknowledged

STOP_REPEATS = 5  # zero-velocity commands sent when an evaluation ends, STOP_GAP_S apart
STOP_GAP_S = 0.02
ACK_TIMEOUT_S = 1.0
SILENT = "robot silent"  # the FAIL of a robot that stopped sending anything: it died or left the network


class Link:
    """dse's side of one robot: scan and odom readers, cmd_vel and FSM-state writers."""

    def __init__(self, target: Ros2Target, record: Callable[[str, Any, int], None] | None = None):
        self.target, self.record = target, record
        self.node = Node(target.domain_id, target.network, target.interface, target.namespace)
        self.scan = self.node.reader("scan", M.LaserScan, target.scan_qos, 5)
        self.odom = self.node.reader("odom", M.Odometry, target.odom_qos, 10)
        self.cmd_type: type = M.TwistStamped if target.cmd_vel == "twist_stamped" else M.Twist
        self.cmd = self.node.writer("cmd_vel", self.cmd_type, target.cmd_vel_qos, 10)
        self.state = self.node.writer("dse_state", M.String, "reliable", 10)
        self.ready = self.node.reader("dse_ready", M.Empty, "reliable", 1)
        self.node.announce(node_name(f"dse_{target.name}"))
        self.sent: list[tuple[float, float]] = []  # every command sent
        self.start: tuple[float, float, float] | None = None  # odometry pose at the first evaluation's start

    def connect(self) -> tuple[Any, Any]:
        """Wait until scan, odom and cmd_vel have matched the robot (a QoS mismatch says so), drop
        what came before, and return the first fresh scan and odometry."""
        t = self.target
        self.node.wait_matched([self.scan, self.odom, self.cmd], t.discovery_timeout_s, t.name)
        self.scan.take()
        self.odom.take()
        deadline = time.monotonic() + t.discovery_timeout_s  # one for both: a silent robot is named in that time
        scan = self.node.wait_sample(self.scan, t.discovery_timeout_s)
        odom = None if scan is None else self.node.wait_sample(self.odom, max(0.0, deadline - time.monotonic()))
        missing = self.scan if scan is None else self.odom if odom is None else None
        if missing is not None or odom is None:
            topic = missing.ros_topic if missing is not None else "odom"
            raise Ros2Error(f"{t.name}: {topic} matched but sent nothing within {t.discovery_timeout_s:g} s; "
                            "is the robot's driver running?")
        if self.start is None:
            self.start = arena_pose(None, odom)
        return scan, odom

    def now_ns(self) -> int:
        return time.time_ns()

    def send(self, v: float, w: float) -> None:
        tw = M.twist(v, w)
        msg = M.TwistStamped(M.Header(M.Time.of(time.time()), "base_link"), tw) if self.cmd_type is M.TwistStamped \
            else tw
        self.cmd.entity.write(msg)
        self.sent.append((v, w))
        if self.record is not None:
            self.record(self.cmd.ros_topic, msg, self.now_ns())

    def say_state(self, name: str) -> None:
        msg = M.String(name)
        self.state.entity.write(msg)
        if self.record is not None:
            self.record(self.state.ros_topic, msg, self.now_ns())

    def stop(self) -> bool:
        """Zero velocity, several times, then wait until every reliable reader acknowledged it (at most
        ACK_TIMEOUT_S); whether it did. A second Ctrl-C or SIGTERM waits until it is done."""
        with signals_held({signal.SIGINT, signal.SIGTERM}):
            for i in range(STOP_REPEATS):
                self.send(0.0, 0.0)
                if i + 1 < STOP_REPEATS:
                    time.sleep(STOP_GAP_S)
            acked = acknowledged(self.cmd, ACK_TIMEOUT_S)
        return acked

    def latest(self, endpoint: Any) -> Any | None:
        got = endpoint.take()
        if not got:
            return None
        if self.record is not None:
            for m in got:
                self.record(endpoint.ros_topic, m, self.now_ns())
        return got[-1]

    def close(self) -> None:
        self.node.close()


class SigTerm(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C: a BaseException, so a library's `except Exception` (cyclonedds
    wraps what its serializer raises) cannot turn it into an error of its own; run() makes it
    Interrupted once the robot is stopped."""


@contextmanager
def sigterm_stops() -> Iterator[None]:
    """SIGTERM raises SigTerm (in the main thread), so the safety stop runs as for Ctrl-C."""
    def handler(signum: int, frame: Any) -> None:
        raise SigTerm()

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def arena_pose(spawn: tuple[float, float, float] | None, odom: M.Odometry) -> tuple[float, float, float]:
    p, yaw = odom.pose.pose.position, M.yaw_of(odom.pose.pose.orientation)
    if spawn is None:
        return p.x, p.y, yaw
    sx, sy, sth = spawn
    c, s = math.cos(sth), math.sin(sth)
    return sx + c * p.x - s * p.y, sy + s * p.x + c * p.y, sth + yaw


def run(link: Link, setup: Setup, request: EvalRequest, world: Any = None) -> EvalResult:
    """One evaluation on a connected robot. A plug-in's exception is a FAIL result; Ctrl-C, SIGTERM
    and errors of ours propagate. The robot is sent zero velocity on every way out; a FAIL says
    whether the robot acknowledged it."""
    wall0 = time.perf_counter()
    result: EvalResult | None = None
    try:
        with sigterm_stops():
            result = _run(link, setup, request, world, wall0)
    except SigTerm:
        raise Interrupted("stopped by SIGTERM; the robot was sent zero velocity") from None
    finally:
        acked = link.stop()
    assert result is not None  # _run returned (or the exception above propagates)
    if result.status != DONE:
        said = "acknowledged" if acked else f"NOT acknowledged within {ACK_TIMEOUT_S:g} s: the robot may still move"
        result = dataclasses.replace(result, message=f"{result.message} (the zero-velocity stop was {said})")
    return result


def node_name(text: str) -> str:
    """A valid ROS 2 node name from `text` (letters, digits and _, not starting with a digit)."""
    name = "".join(c if c.isascii() and (c.isalnum() or c == "_") else "_" for c in text)
    return name if name[:1].isalpha() or name[:1] == "_" else "_" + name


def silent(result: EvalResult) -> bool:
    """Whether the robot went silent in this evaluation (not the genome's doing)."""
    return result.status == FAIL and result.message.startswith(SILENT)


def load_compiled() -> None:
    """Load the compiled functions a control cycle calls (the guard variables' scan sectors, the
    behaviours' commands) into this process from Numba's cache: their first call loads them (~0.3 s of
    CPU, Numba's set-up), which inside the real-time loop stalled the first cycle. Only these two: the
    rest of the core (a world's steps, its lidar) is never run here."""
    r = np.full(360, 1.0)
    guard_variables(r, 0.12, 3.5)
    behaviour_command(np.array([[0.2, 1.0, -1.0, 0.3, 2.0]]), 0, False, r, 0.12, 3.5)


def warm_up(ctrl: Any, behaviours: Any, n_rays: int = 360, cmds: np.ndarray | None = None) -> None:
    """Run once what a control cycle runs (the compiled scan sectors, the obstacle stops, the behaviours'
    commands, every guard), before the real-time clock starts: in a new process the compiled code loads
    (or compiles) on its first call, which inside the loop stalled the first cycle for seconds."""
    r = np.full(n_rays, 1.0)
    x = guard_variables(r, 0.12, 3.5) + [0.0]
    for k, b in enumerate(behaviours):
        b.sees_obstacle(r, b.indices(n_rays))
        if cmds is not None:
            behaviour_command(cmds, k, False, r, 0.12, 3.5)
    for ts in ctrl.transitions:
        for guard, _ in ts:
            guard(x)


def _silence(link: Link, scan_age_s: float, odom_age_s: float) -> str:
    """The watchdog's reason when the robot's scan, its odometry or both are older than watchdog_s ('' if
    neither is, or while the verdict waits). A robot that stopped sending anything is `robot silent`
    whichever of its two last messages came later: when one stream is past watchdog_s and the other past
    half of it, the verdict waits (at most watchdog_s / 2) until the other is past watchdog_s too or
    fresh again (a live stream comes far more often: a TurtleBot3's lidar at 5 Hz, its odometry at 30 Hz),
    so it does not hang on which message came last before the end."""
    t = link.target
    if scan_age_s > t.watchdog_s and odom_age_s > t.watchdog_s:
        return (f"{SILENT}: no scan on {link.scan.ros_topic} and no odometry on {link.odom.ros_topic} for "
                f"{t.watchdog_s:g} s (it stopped, died or left the network)")
    if max(scan_age_s, odom_age_s) <= t.watchdog_s or min(scan_age_s, odom_age_s) > t.watchdog_s / 2:
        return ""
    if scan_age_s > t.watchdog_s:
        return f"lidar silent: no scan on {link.scan.ros_topic} for {t.watchdog_s:g} s"
    return f"odometry silent: nothing on {link.odom.ros_topic} for {t.watchdog_s:g} s"


def _start(setup: Setup, request: EvalRequest, world: Any) -> tuple[Any, Any, int]:
    """The genome's controller, a reset fitness function (running) and every how many cycles it updates."""
    cfg = setup.cfg
    ctrl = setup.make_controller(request.genome)
    ff = setup.new_fitness()
    ff.world = world
    fit_every = max(1, round(ff.params.get("time_cycle", cfg.time_cycle) / cfg.time_cycle))
    ff.reset()
    ff.running = True
    return ctrl, ff, fit_every


def _done(request: EvalRequest, ff: Any, time_s: float, wall0: float) -> EvalResult:
    """The DONE result of an evaluation that ran to time_eval: the plug-in's fitness, components and
    objectives, each checked to be a number."""
    ff.running = False
    comps = {name: number(v, f"components()[{name!r}]") for name, v in ff.components().items()}
    objectives = {name: float(v) for name, v in ff.objectives().items()} if ff.OBJECTIVES else {}
    return EvalResult(request.uid, request.index, DONE, number(ff.fitness, "self.fitness"), comps, time_s,
                      time.perf_counter() - wall0, objectives=objectives,
                      end_xy_m=tuple(float(v) for v in ff.pose[:2]))  # in the arena frame, from odometry


# complexity over 10, over 60 statements: one real-time evaluation: its watchdogs, timeouts and the safety
# stop in one loop
def _run(link: Link, setup: Setup, request: EvalRequest, world: Any, wall0: float) -> EvalResult:  # noqa: C901, PLR0915
    cfg, t = setup.cfg, link.target
    scan, odom = link.connect()  # the robot's own messages (Any: the plug-ins see them duck-typed)
    try:
        ctrl, ff, fit_every = _start(setup, request, world)
    except Exception as exc:
        return failure(request, exc, wall0)
    spawn = world.spawn[0] if world is not None else None
    behaviours = setup.behaviours.behaviours
    cmds = np.array([(*rb.clamp_command(b.vel_linear, b.vel_angular), b.side, b.dist_follow, b.gain_follow)
                     for b in behaviours], dtype=float)  # the compiled cycle's rows (episode.Batch)
    dt, n_cycles = cfg.time_cycle, max(1, round(cfg.time_eval / cfg.time_cycle))
    x = [0.0] * 6
    blocked = [False] * len(behaviours)
    idx: list[np.ndarray] = []
    n_rays = -1
    r = np.full(len(scan.ranges) or 360, np.inf)  # the last scan, as the follow behaviours read it
    r_min, r_max = float(scan.range_min), float(scan.range_max)
    state, k_enter = ctrl.start, 0
    warm_up(ctrl, behaviours, len(scan.ranges) or 360, cmds)
    link.say_state(ctrl.state_names[state])
    t_start = time.monotonic()  # cycle k is due at t_start + k * dt; an overrun moves it (slips), never bursts
    last_scan = last_odom = t_start
    k = 0

    def fail(message: str, status: Status = FAIL) -> EvalResult:
        return EvalResult(request.uid, request.index, status, math.nan, time_sim_s=k * dt,
                          wall_s=time.perf_counter() - wall0, message=message)

    try:
        while k < n_cycles:
            now = time.monotonic()
            if scan is not None:
                r = M.ranges_of(scan, t.zero_range)
                if len(r) != n_rays:
                    n_rays, idx = len(r), [b.indices(len(r)) for b in behaviours]
                r_min, r_max = float(scan.range_min), float(scan.range_max)
                x[:5] = guard_variables(r, r_min, r_max)
                blocked = [b.sees_obstacle(r, i) for b, i in zip(behaviours, idx)]
                scan.ranges = r
                ff.scan_handler(scan)
                last_scan, scan = now, None
            if silent := _silence(link, now - last_scan, now - last_odom):
                return fail(silent)
            x[TIME_STATE] = (k - k_enter) * dt
            if (dst := ctrl.step(state, x)) >= 0:
                state, k_enter, x[TIME_STATE] = dst, k, 0.0
                link.say_state(ctrl.state_names[state])
            b = ctrl.behaviour_of[state]
            link.send(*behaviour_command(cmds, b, blocked[b], r, r_min, r_max))
            k += 1
            ff.time_s = k * dt
            if odom is not None:
                ff.pose = arena_pose(spawn, odom)
                ff.odom_handler(odom)
            if k % fit_every == 0:
                ff.fitness_updater()
                ff.contact = ff.robot_contact = False
            if time.perf_counter() - wall0 > cfg.time_timeout:
                return fail(f"it ran past time_timeout = {cfg.time_timeout:g} s", TIMEOUT)
            lag = t_start + k * dt - time.monotonic()
            if lag > 0:
                time.sleep(lag)
            elif lag < -dt:  # overran by more than a cycle: slip (the next command a cycle from now)
                t_start -= lag
            scan = link.latest(link.scan)
            fresh = link.latest(link.odom)
            if fresh is not None:
                odom, last_odom = fresh, time.monotonic()
        return _done(request, ff, k * dt, wall0)
    except DseError:
        raise
    except (Exception, SystemExit) as exc:  # a genome's or plug-in's failure is data, with its traceback
        return failure(request, exc, wall0)


class RobotEvaluator:
    """A ros2 robot as an evaluator: requests run one after the other in real time, the robot reset
    (target.reset) before every evaluation but its first; the link stays open until close(). A robot
    that goes silent (dies, leaves the network) is `lost`: its evaluation is a FAIL that says so, and
    the requests after it are FAILs that are not run."""

    def __init__(self, prep: Any, target: Ros2Target, notify: Callable[[str], None],
                 record: Callable[[str, Any, int], None] | None = None):
        from ..sim.worldspec import ImportOptions, load_world

        self.prep, self.target, self.notify = prep, target, notify
        from ..backends.corecache import ensure_compiled

        ensure_compiled(notify)  # the core compiled once per install, in a process of its own
        load_compiled()  # what the cycle runs of it loaded here, so no evaluation's clock counts it
        self.world = load_world(target.world, prep.cfg.worlds_dir or None, ImportOptions.of(prep.cfg)) \
            if target.world else None
        self.link = Link(target, record)
        self.count = 0
        self.lost = ""  # why the robot is gone, once it is
        self.link.node.wait_matched([self.link.scan, self.link.odom, self.link.cmd], target.discovery_timeout_s,
                                    target.name)

    def evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]:
        from . import reset

        cfg, t, results = self.prep.cfg, self.target, []
        for req in requests:
            if self.lost:
                results.append(EvalResult(req.uid, req.index, FAIL, math.nan, message=f"not run: {self.lost}"))
                continue
            if self.count and t.reset == "manual":
                reset.manual(self.link, self.notify)
            elif self.count and t.reset == "drive_back" and self.link.start is not None:
                reset.drive_back(self.link, self.link.start, cfg.time_timeout, self.notify)
            self.count += 1
            self.notify(f"{t.name}: evaluation {self.count} ({cfg.time_eval:g} s, real time)")
            try:
                result = run(self.link, self.prep.setup, req, self.world)
            except Ros2Error as exc:
                if self.count == 1:  # never sent anything: a robot that is not set up, one line (exit 2)
                    raise
                # it went away since an earlier evaluation
                why = str(exc).removeprefix(f"{t.name}: ")
                result = EvalResult(req.uid, req.index, FAIL, math.nan, message=f"{SILENT}: {why}")
            if silent(result):
                self.lost = f"{t.name}: {result.message}"
                self.notify(f"FAIL: {self.lost}")
            results.append(result)
        return results

    def close(self) -> None:
        self.link.close()


def evaluate(prep: Any, target: Ros2Target, requests: list[EvalRequest], notify: Callable[[str], None],
             record: Callable[[str, Any, int], None] | None = None) -> list[EvalResult]:
    """Run `requests` one after the other on the robot (see RobotEvaluator)."""
    robot = RobotEvaluator(prep, target, notify, record)
    try:
        return robot.evaluate(requests)
    finally:
        robot.close()

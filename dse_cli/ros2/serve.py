"""`dse serve-ros2`: a simulated dse TurtleBot3 exposed as a ROS 2 robot.

It publishes ``<ns>/scan`` (best-effort, as the LDS driver), ``<ns>/odom`` (reliable, wheel-encoder
odometry from (0, 0, 0) at the start, as turtlebot3_node) and ``/clock`` (simulated time), and obeys
``<ns>/cmd_vel`` (read reliable, as the TurtleBot3 reads it), through the same world, motor model,
lidar and physics as an evaluation: scan at the lidar's rate (5 Hz), odometry and /clock at 30 Hz
(turtlebot3_node's rate), frames base_scan and odom -> base_footprint. The simulation steps one
control cycle (time_cycle) at a time, paced at `rate` simulated seconds per wall second; a loop that
falls more than a cycle behind (CPU load) slips: it goes on from where it is and never runs the lost
time in a burst, so a controller never sees its robot move faster than `rate`. A cmd_vel is held
until the next one arrives, or until cmd_vel_timeout_s passes without one (0: held for ever, as
Gazebo's diff drive holds it).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from . import messages as M
from .transport import Endpoint, Node, Ros2Error, mismatch

ODOM_HZ = 30  # turtlebot3_node's odometry rate; /clock goes with it


@dataclass(frozen=True)
class ServeOptions:
    namespace: str = "/"
    domain_id: int = 0
    network: str = "loopback"
    interface: str = ""
    rate: float = 1.0  # simulated seconds per wall second
    cmd_vel: str = "twist"
    cmd_vel_timeout_s: float = 0.0
    duration_s: float = 0.0  # stop after this much simulated time; 0: until Ctrl-C or SIGTERM


class Robot:
    """The DDS side of the simulated robot: its writers and the cmd_vel reader."""

    def __init__(self, node: Node, opts: ServeOptions):
        self.node = node
        self.scan = node.writer("scan", M.LaserScan, "best_effort", 5)
        self.odom = node.writer("odom", M.Odometry, "reliable", 10)
        self.clock = node.writer("/clock", M.Clock, "reliable", 1)
        self.cmd_type: type = M.TwistStamped if opts.cmd_vel == "twist_stamped" else M.Twist
        self.cmd = node.reader("cmd_vel", self.cmd_type, "reliable", 10)
        node.announce("dse_serve_ros2")

    def commands(self) -> list[Any]:
        return self.cmd.take()


# complexity over 10, over 60 statements: a real-time server loop: set-up, the clock, and the shut-down paths together
def serve(prep: Any, opts: ServeOptions, *, on_ready: Callable[[str], None] | None = None,  # noqa: C901, PLR0915
          record: Callable[[str, Any, int], None] | None = None,
          notify: Callable[[str], None] | None = None) -> tuple[int, int]:
    """Run the robot until Ctrl-C / SIGTERM (KeyboardInterrupt reaches the caller) or opts.duration_s;
    returns the control cycles simulated and how often the loop slipped behind its schedule.
    `record(topic, msg, t_ns)` sees every message; `notify` gets a line when a cmd_vel publisher is
    refused (incompatible QoS)."""
    from ..episodes.episode import MOTOR_STREAM
    from ..sim import robot as rb
    from ..sim.physics import build_world

    cfg = dataclasses.replace(prep.cfg, num_bots=1, layout="isolated")
    spec = prep.world
    noise = spec.noise if cfg.noise else spec.without_noise().noise
    rng = np.random.default_rng(cfg.seed)
    from ..backends.corecache import warm_up as compile_core

    compile_core(notify)  # once per install, before the clock (and the ready line)
    node = Node(opts.domain_id, opts.network, opts.interface, opts.namespace)
    world = build_world(spec, cfg)
    try:
        bot = Robot(node, opts)
        x, y, th = spec.spawn[0]
        timing = np.random.default_rng([cfg.seed, MOTOR_STREAM])  # the command timing, as an Episode's
        world.reset_slot(0, x, y, th, timing.random())
        delay_max = spec.motor.delay_s(cfg.time_cycle) if spec.motor.delay_max_s > 0 else 0.0
        dt, k, v, w = cfg.time_cycle, 0, 0.0, 0.0
        per_s = round(1.0 / dt)  # control cycles per simulated second
        refused = Refusals(bot.cmd, notify)
        scan: Any = world.scan(0, noise.lidar_range_m, rng)  # the first scan (its compiled code) before the clock
        if on_ready is not None:
            on_ready(f"serving world {spec.name} ({cfg.physics} physics) as a ROS 2 TurtleBot3: "
                     f"{node.ros_name('scan')} ({spec.lidar.rate_hz:g} Hz), {node.ros_name('odom')} ({ODOM_HZ} Hz), "
                     f"/clock; obeying {node.ros_name('cmd_vel')} ({node.where()}); Ctrl-C stops")
        n_max = round(opts.duration_s / dt) if opts.duration_s > 0 else -1
        t0, slips = time.monotonic(), 0  # cycle k is due at t0 + k * dt / rate; an overrun moves t0 (slips)
        last_cmd = t0
        while k != n_max:
            t_ns = k * round(dt * 1e9)
            if k % world.scan_every == 0:
                if scan is None:
                    scan = world.scan(0, noise.lidar_range_m, rng)
                msg = M.scan_message(scan, spec.lidar, M.Time.of(k * dt))
                bot.scan.entity.write(msg)
                if record is not None:
                    record(bot.scan.ros_topic, msg, t_ns)
                scan = None
            for c in bot.commands():
                t = c.twist if isinstance(c, M.TwistStamped) else c
                v, w = rb.clamp_command(t.linear.x, t.angular.z)
                last_cmd = time.monotonic()
                if record is not None:
                    record(bot.cmd.ros_topic, c, t_ns)
            if k % per_s == 0:
                refused.check()
            if opts.cmd_vel_timeout_s > 0 and time.monotonic() - last_cmd > opts.cmd_vel_timeout_s:
                v = w = 0.0
            world.drive(0, v, w, None, timing.uniform(0.0, delay_max) if delay_max > 0 else 0.0)
            k += 1
            if k * ODOM_HZ // per_s != (k - 1) * ODOM_HZ // per_s:  # odometry and /clock at ODOM_HZ
                stamp = M.Time.of(k * dt)
                odom = M.odom_message(world.odometry(0), stamp)
                bot.odom.entity.write(odom)
                bot.clock.entity.write(M.Clock(stamp))
                if record is not None:
                    record(bot.odom.ros_topic, odom, k * round(dt * 1e9))
            lag = t0 + k * dt / opts.rate - time.monotonic()
            if lag > 0:
                time.sleep(lag)
            elif lag < -dt / opts.rate:  # behind by more than a cycle: go on from now, never catch up in a burst
                t0 -= lag
                slips += 1
        return k, slips
    finally:
        world.close()
        node.close()


class Refusals:
    """Says once per refusal (in one line) that a cmd_vel publisher was refused for incompatible QoS."""

    def __init__(self, endpoint: Endpoint, notify: Callable[[str], None] | None):
        self.endpoint, self.notify, self.seen = endpoint, notify, 0

    def check(self) -> None:
        count = self.endpoint.entity.get_requested_incompatible_qos_status().total_count
        if count > self.seen and self.notify is not None:
            try:
                mismatch(self.endpoint)
            except Ros2Error as exc:
                self.notify(f"serve-ros2: {exc} (serve-ros2 reads cmd_vel reliable, as a TurtleBot3 does)")
        self.seen = count

"""`dse serve-ros2`: a simulated dse TurtleBot3 exposed as a ROS 2 robot.

It publishes ``<ns>/scan`` (best-effort, as the LDS driver), ``<ns>/odom`` (reliable, wheel-encoder
odometry from (0, 0, 0) at the start, as turtlebot3_node) and ``/clock`` (simulated time), and obeys
``<ns>/cmd_vel`` (read reliable, as the TurtleBot3 reads it), through the same world, motor model,
lidar and physics as an evaluation. The simulation steps one control cycle (time_cycle) at a time,
paced at `rate` simulated seconds per wall second; a cmd_vel is held until the next one arrives, or
until cmd_vel_timeout_s passes without one (0: held for ever, as Gazebo's diff drive holds it).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from . import messages as M
from .transport import Node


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

    def commands(self) -> list[Any]:
        return self.cmd.take()


def serve(prep: Any, opts: ServeOptions, *, on_ready: Callable[[str], None] | None = None,
          record: Callable[[str, Any, int], None] | None = None) -> int:
    """Run the robot until Ctrl-C / SIGTERM (KeyboardInterrupt reaches the caller) or opts.duration_s;
    returns the number of control cycles simulated. `record(topic, msg, t_ns)` sees every message."""
    from ..episode import MOTOR_STREAM
    from ..sim import robot as rb
    from ..sim.world import build_world

    cfg = dataclasses.replace(prep.cfg, num_bots=1, layout="isolated")
    spec = prep.world
    noise = spec.noise if cfg.noise else spec.without_noise().noise
    rng = np.random.default_rng(cfg.seed)
    node = Node(opts.domain_id, opts.network, opts.interface, opts.namespace)
    world = build_world(spec, cfg)
    try:
        bot = Robot(node, opts)
        x, y, th = spec.spawn[0]
        timing = np.random.default_rng([cfg.seed, MOTOR_STREAM])  # the command timing, as an Episode's
        world.reset_slot(0, x, y, th, timing.random())
        delay_max = spec.motor.delay_s(cfg.time_cycle) if spec.motor.delay_max_s > 0 else 0.0
        if on_ready is not None:
            on_ready(f"serving world {spec.name} ({cfg.physics} physics) as a ROS 2 TurtleBot3: "
                     f"{node.ros_name('scan')}, {node.ros_name('odom')}, /clock; obeying {node.ros_name('cmd_vel')} "
                     f"({node.where()}); Ctrl-C stops")
        dt, k, v, w = cfg.time_cycle, 0, 0.0, 0.0
        last_cmd = time.monotonic()
        n_max = round(opts.duration_s / dt) if opts.duration_s > 0 else -1
        t0 = time.monotonic()
        while k != n_max:
            stamp = M.Time.of(k * dt)
            if k % world.scan_every == 0:
                msg = M.scan_message(world.scan(0, noise.lidar_range_m, rng), spec.lidar, stamp)
                bot.scan.entity.write(msg)
                if record is not None:
                    record(bot.scan.ros_topic, msg, k * round(dt * 1e9))
            for c in bot.commands():
                t = c.twist if isinstance(c, M.TwistStamped) else c
                v, w = rb.clamp_command(t.linear.x, t.angular.z)
                last_cmd = time.monotonic()
                if record is not None:
                    record(bot.cmd.ros_topic, c, k * round(dt * 1e9))
            if opts.cmd_vel_timeout_s > 0 and time.monotonic() - last_cmd > opts.cmd_vel_timeout_s:
                v = w = 0.0
            world.drive(0, v, w, None, timing.uniform(0.0, delay_max) if delay_max > 0 else 0.0)
            k += 1
            stamp = M.Time.of(k * dt)
            odom = M.odom_message(world.odometry(0), stamp)
            bot.odom.entity.write(odom)
            bot.clock.entity.write(M.Clock(stamp))
            if record is not None:
                record(bot.odom.ros_topic, odom, k * round(dt * 1e9))
            lag = t0 + k * dt / opts.rate - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        return k
    finally:
        world.close()
        node.close()

"""Fitness functions: the plug-in base class, ROS-shaped sensor messages, and the built-ins.

A fitness written for the original (a ROS node) ports by deleting its rclpy lines: the class
derives from `FitnessFunction` and keeps its ``reset()``, ``fitness_updater()``,
``scan_handler(msg)`` and ``odom_handler(msg)``; ``msg.ranges`` and ``msg.pose.pose.position`` /
``.orientation`` / ``msg.twist.twist`` are there as in ROS. dse calls ``scan_handler`` at the lidar
rate, ``odom_handler`` every control cycle and ``fitness_updater`` every ``params["time_cycle"]``
seconds (default: the configured time_cycle). Besides ``self.fitness``, ``self.running`` and
``self.params``, a plug-in may read these dse extras, set before every call:
``self.contact`` (physical contact since the last fitness_updater), ``self.time_s`` (simulated
time since the start), ``self.pose`` (true (x, y, yaw) in the arena frame) and ``self.world``.

Built-ins ("collision": physical contact, or any valid lidar return at or below dist_collision):
- ``driver``: f = distance − t_collision  (distance driven by odometry in m, t_collision in s); the
  distance is the path through the odometry positions of the first control cycle and then of every
  ``params["time_distance_sample"]`` seconds (config time_distance_sample; 0: every cycle, as the
  original), counted in moves: the path up to a sample counts once the robot lies
  ``params["dist_min_move"]`` m or more from where it was at a sample at most
  ``params["time_move_max"]`` s before (config dist_min_move, time_move_max; then the path from that
  sample on counts, each stretch once), so wheels that vibrate, wander to and fro on the spot or creep
  add no distance. odom_handler still sees every cycle's message.
- ``gate``:   f = distance − t_collision + gate_bonus; each passing of the world's gate adds
  val_gate_bonus · max(0, 1 − Δt / time_gate_bonus), Δt the time since the last passing (or the
  start), so the clock resets on each passing. A passing is a referee's: the robot crosses the gate
  line between its ends, coming from at least GATE_HYSTERESIS_M (0.41 m: the robot's bounding
  radius, half the wall's thickness and a 0.25 m margin) on one side and reaching as far on the other.

Objectives (for multi-objective runs, ``objectives = "distance,collision_time"``): a class declares
``OBJECTIVES = {name: "max" | "min"}`` and ``objectives()`` returns their values at the end of an
evaluation (by default the components() of the same names). driver: distance (max),
collision_time (min, = t_collision); gate: those and gate_passes (max).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import DEFAULTS, Config, distance_every, move_samples
from .sim.robot import BOUND_RADIUS_M
from .swarmfitness import SweptArea


class Vector3:
    __slots__ = ("x", "y", "z")

    def __init__(self) -> None:
        self.x = self.y = self.z = 0.0


class Quaternion:
    __slots__ = ("x", "y", "z", "w")

    def __init__(self) -> None:
        self.x = self.y = self.z = 0.0
        self.w = 1.0


class _Pose:
    __slots__ = ("position", "orientation")

    def __init__(self) -> None:
        self.position, self.orientation = Vector3(), Quaternion()


class _Twist:
    __slots__ = ("linear", "angular")

    def __init__(self) -> None:
        self.linear, self.angular = Vector3(), Vector3()


class _PoseWithCovariance:
    __slots__ = ("pose",)

    def __init__(self) -> None:
        self.pose = _Pose()


class _TwistWithCovariance:
    __slots__ = ("twist",)

    def __init__(self) -> None:
        self.twist = _Twist()


class Odometry:
    """nav_msgs/Odometry: msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist."""

    __slots__ = ("pose", "twist")

    def __init__(self) -> None:
        self.pose, self.twist = _PoseWithCovariance(), _TwistWithCovariance()

    def set(self, x: float, y: float, yaw: float, v: float, w: float) -> None:
        pos, q, tw = self.pose.pose.position, self.pose.pose.orientation, self.twist.twist
        pos.x, pos.y = x, y
        q.z, q.w = math.sin(yaw / 2), math.cos(yaw / 2)
        tw.linear.x, tw.angular.z = v, w


@dataclass
class LaserScan:
    """sensor_msgs/LaserScan. ranges: a numpy array, index 0 ahead, counter-clockwise; a return
    closer than range_min reads 0.0 and no return within range_max reads inf."""

    ranges: np.ndarray
    angle_min: float
    angle_max: float
    angle_increment: float
    range_min: float
    range_max: float
    scan_time: float
    time_increment: float = 0.0


@dataclass(frozen=True)
class Parameter:
    name: str
    value: Any


class FitnessFunction:
    """Base class of every fitness function (built-in or plug-in)."""

    OBJECTIVES: dict[str, str] = {}  # name -> "max" or "min", for multi-objective runs

    def __init__(self, name: str = "fitness", cfg: Config | None = None) -> None:
        self.name = name
        # the configuration it was made for: dse makes every fitness function with the run's (plugins.
        # fitness_factory sets it before a plug-in's own __init__ runs); made by hand without one: the defaults
        self.cfg: Config = cfg if cfg is not None else getattr(self, "cfg", DEFAULTS)
        self.params: dict[str, Any] = {}
        self.fitness = 0.0
        self.running = False
        self.contact = False
        self.time_s = 0.0
        self.pose = (0.0, 0.0, 0.0)
        self.world: Any = None
        self.shared = False  # in a shared arena with other robots
        self.nearest_robot_m = math.inf  # distance to the nearest other robot (axle to axle)
        self.robot_contact = False  # touched another robot since the last fitness_updater

    def declare_parameter(self, name: str, default: Any) -> Parameter:
        """The value of [fitness_params] `name` in the configuration, else `default`."""
        value = self.cfg.fitness_params.get(name, default)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if default is not None and type(value) is not type(default):
            from .errors import ConfigError

            raise ConfigError(f"fitness_params.{name}: expected {type(default).__name__} like the "
                              f"default {default!r}, got {value!r}")
        return Parameter(name, value)

    def reset(self) -> None:
        self.fitness = 0.0

    def fitness_updater(self) -> None:
        pass

    def scan_handler(self, msg: LaserScan) -> None:
        pass

    def odom_handler(self, msg: Odometry) -> None:
        pass

    def components(self) -> dict[str, float]:
        """Named parts of the fitness (printed by test-fit); at least the fitness itself."""
        return {"fitness": float(self.fitness)}

    def objectives(self) -> dict[str, float]:
        """The value of each of OBJECTIVES; by default the components() of the same name."""
        comps = self.components()
        missing = [name for name in self.OBJECTIVES if name not in comps]
        if missing:
            raise KeyError(f"{type(self).__name__}: OBJECTIVES {', '.join(missing)} are not in components() "
                           "(override objectives() or add them to components())")
        return {name: float(comps[name]) for name in self.OBJECTIVES}


class Driver(FitnessFunction):
    """f = distance − t_collision (the original's fit_fun_driver)."""

    OBJECTIVES = {"distance": "max", "collision_time": "min"}

    def __init__(self, name: str = "driver", cfg: Config | None = None) -> None:
        super().__init__(name, cfg)
        self.params["time_cycle"] = self.cfg.time_cycle
        self.params["dist_collision"] = self.cfg.dist_collision
        self.params["time_distance_sample"] = self.cfg.time_distance_sample
        self.params["dist_min_move"] = self.cfg.dist_min_move
        self.params["time_move_max"] = self.cfg.time_move_max
        self.reset()

    def reset(self) -> None:
        self.fitness = self.distance = self.t_collision = self.t_robot_collision = 0.0
        self.lidar_collision = False
        self._odom_count = 0
        p = {key: self.params.get(key, getattr(self.cfg, key))
             for key in ("time_distance_sample", "dist_min_move", "time_move_max")}
        self.distance_every = distance_every(p["time_distance_sample"], self.cfg.time_cycle)
        self.move_samples = move_samples(p["dist_min_move"], p["time_move_max"], p["time_distance_sample"],
                                         self.cfg.time_cycle)
        self._min_move = p["dist_min_move"]  # read once, as the compiled core does when an episode loads
        # the last move_samples + 1 distance samples: position and the path up to it; and the sample
        # up to which the path is counted
        self._samples: list[tuple[float, float, float]] = []
        self._n_samples = self._counted = 0

    def scan_handler(self, msg: LaserScan) -> None:
        r = msg.ranges
        self.lidar_collision = bool(np.any((r > 0.0) & (r <= self.params["dist_collision"])))

    def odom_handler(self, msg: Odometry) -> None:
        self._odom_count += 1
        if self._odom_count != 1 and self._odom_count % self.distance_every:
            return  # between distance samples (cycle.py _fitness does the same)
        p = msg.pose.pose.position
        j, w, hist = self._n_samples, self.move_samples, self._samples
        path = hist[-1][2] + math.hypot(p.x - hist[-1][0], p.y - hist[-1][1]) if hist else 0.0
        hist.append((p.x, p.y, path))
        del hist[:-w - 1]
        self._n_samples += 1
        for i in range(max(0, j - w), j):  # the earliest sample this move started from (cycle.py does the same)
            s = hist[i - j - 1]
            if math.hypot(p.x - s[0], p.y - s[1]) >= self._min_move:
                self.distance += path - hist[max(i, self._counted) - j - 1][2]
                self._counted = j
                break

    def fitness_updater(self) -> None:
        if self.running and (self.lidar_collision or self.contact):
            self.t_collision += self.params["time_cycle"]
        if self.running and self.robot_contact:
            self.t_robot_collision += self.params["time_cycle"]
        self.fitness = self.distance - self.t_collision

    def components(self) -> dict[str, float]:
        comps = {"fitness": self.fitness, "distance": self.distance, "t_collision": self.t_collision}
        if self.shared:  # robot-robot collision time: part of t_collision, shown on its own
            comps["t_robot_collision"] = self.t_robot_collision
        return comps

    def objectives(self) -> dict[str, float]:
        return {"distance": float(self.distance), "collision_time": float(self.t_collision)}


# A referee's pass (issue 29): the whole robot goes from clear of the doorway on one side, through the
# gate segment, to clear of it on the other. "Clear": the robot's centre is GATE_HYSTERESIS_M from the
# gate line, its bounding radius (every point of the body lies within it) plus half the wall's thickness
# (arena_gate's 0.05 m wall) plus a margin, so between two counted passes the robot travels at least
# 2 x 0.41 m. Until dse 0.9 this was 0.15 m (the centre just past the wall's face): a best that backed
# 0.45 m through the doorway, spun on the spot and backed through again (reaching 0.20-0.26 m beyond
# the line) earned ~8.5 a hop while standing still 67-72 % of the time; with 0.41 m that dither earns
# nothing (tests/test_gate_referee.py).
GATE_WALL_HALF_M = 0.025
GATE_MARGIN_M = 0.25
GATE_HYSTERESIS_M = BOUND_RADIUS_M + GATE_WALL_HALF_M + GATE_MARGIN_M  # 0.41 m


class Gate(Driver):
    """f = distance − t_collision + gate_bonus (the original's fit_fun_gate)."""

    OBJECTIVES = {**Driver.OBJECTIVES, "gate_passes": "max"}

    def __init__(self, name: str = "gate", cfg: Config | None = None) -> None:
        super().__init__(name, cfg)
        self.params["val_gate_bonus"] = self.cfg.val_gate_bonus
        self.params["time_gate_bonus"] = self.cfg.time_gate_bonus

    def reset(self) -> None:
        super().reset()
        self.gate_bonus, self.gate_passes, self._t_last = 0.0, 0, 0.0
        self._side, self._through = 0, False
        self._prev: tuple[float, float, float] | None = None

    def odom_handler(self, msg: Odometry) -> None:
        super().odom_handler(msg)
        if self.world is None or self.world.gate is None:
            return
        (ax, ay), (bx, by) = self.world.gate
        x, y = self.pose[0], self.pose[1]
        length = math.hypot(bx - ax, by - ay)
        s = ((bx - ax) * (y - ay) - (by - ay) * (x - ax)) / length  # signed distance to the gate line
        if self._prev is not None and (s > 0) != (self._prev[0] > 0):  # crossed the line: where?
            px, py, ps = self._prev
            f = ps / (ps - s) if ps != s else 0.0
            cx, cy = px + (x - px) * f, py + (y - py) * f
            u = ((cx - ax) * (bx - ax) + (cy - ay) * (by - ay)) / (length * length)
            self._through = 0.0 <= u <= 1.0
        self._prev = (x, y, s)
        if abs(s) > GATE_HYSTERESIS_M:
            side = 1 if s > 0 else -1
            if self._side and side != self._side and self._through:
                dt = self.time_s - self._t_last
                self.gate_bonus += self.params["val_gate_bonus"] * max(
                    0.0, 1.0 - dt / self.params["time_gate_bonus"])
                self.gate_passes += 1
                self._t_last = self.time_s
            self._side = side

    def fitness_updater(self) -> None:
        super().fitness_updater()
        self.fitness += self.gate_bonus

    def components(self) -> dict[str, float]:
        return {**super().components(), "gate_bonus": self.gate_bonus, "gate_passes": float(self.gate_passes)}

    def objectives(self) -> dict[str, float]:
        return {**super().objectives(), "gate_passes": float(self.gate_passes)}


class Coverage(SweptArea, Driver):
    """f = coverage_m2 · (1 − t_collision / t): the area the swarm swept (dse_cli/swarmfitness.py)."""


BUILTINS: dict[str, type[FitnessFunction]] = {"driver": Driver, "gate": Gate, "coverage": Coverage}

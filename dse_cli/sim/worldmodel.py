"""The world model: the frozen data a world file, a Gazebo SDF world or a ROS map loads into
(`WorldSpec` and its parts). Below both the loader (worldspec.py) and the importers (importers.py,
sdf.py, rosmap.py, meshes.py, bodies.py), which all build these and import nothing of each other's
to do so."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Shape:
    """A box (half extents hx, hy) or a cylinder (radius r) standing on z0..z1, or a sphere of
    radius r centred at height (z0 + z1) / 2, at (x, y, yaw)."""

    kind: str  # "box" | "cylinder" | "sphere" (a sphere's z0..z1 is its diameter)
    x: float
    y: float
    yaw: float
    hx: float
    hy: float
    r: float
    z0: float
    z1: float


@dataclass(frozen=True, eq=False)
class Mesh:
    """A static triangle mesh in the arena frame: vertices (n x 3, m) and faces (k x 3 indices)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray

    @property
    def z0(self) -> float:
        return float(self.vertices[:, 2].min())

    @property
    def z1(self) -> float:
        return float(self.vertices[:, 2].max())


@dataclass(frozen=True)
class ImportOptions:
    """How Gazebo SDF worlds and ROS maps are read (the config keys models_path, map_wall_height_m,
    map_unknown and strict)."""

    models_path: tuple[str, ...] = ()
    map_wall_height_m: float = 0.5
    map_unknown: str = "wall"  # "wall" | "free"
    strict: bool = False

    @classmethod
    def of(cls, cfg: Any) -> "ImportOptions":
        """The import options of a configuration (dse_cli.config.Config)."""
        import os

        paths = tuple(d for d in cfg.models_path.split(os.pathsep) if d)
        return cls(paths, cfg.map_wall_height_m, cfg.map_unknown, cfg.strict)


IMPORTED = (".world", ".sdf", ".yaml", ".yml")


@dataclass(frozen=True)
class Moving:
    """A body moving along a polyline at `speed_mps`, pausing `wait_s` at each end (ping-pong) or
    going round (loop). Its shape is given at the path's first point; `pose_at` is its centre."""

    name: str
    shape: Shape
    path: tuple[tuple[float, float], ...]
    speed_mps: float
    wait_s: float
    loop: bool

    def __post_init__(self) -> None:
        pts = self.path + (self.path[0],) if self.loop else self.path
        object.__setattr__(self, "_pts", pts)
        object.__setattr__(self, "_seg", [math.dist(a, b) for a, b in zip(pts, pts[1:])])

    def pose_at(self, t: float) -> tuple[float, float]:
        """Centre (x, y) at time t s after the start of an episode."""
        pts, seg = self._pts, self._seg  # type: ignore[attr-defined]
        travel = sum(seg) / self.speed_mps
        period = travel + self.wait_s if self.loop else 2 * (travel + self.wait_s)
        u = t % period
        if self.loop:
            s = min(u, travel) * self.speed_mps
        else:
            s = min(u, travel) if u < travel + self.wait_s else travel - min(u - travel - self.wait_s, travel)
            s *= self.speed_mps
        for (ax, ay), (bx, by), d in zip(pts, pts[1:], seg):
            if s <= d:
                f = s / d if d > 0 else 0.0
                return ax + (bx - ax) * f, ay + (by - ay) * f
            s -= d
        return pts[-1]


@dataclass(frozen=True)
class Lidar:
    num_rays: int = 360
    rate_hz: float = 5.0
    range_min_m: float = 0.12
    range_max_m: float = 3.5


@dataclass(frozen=True)
class Noise:
    lidar_range_m: float = 0.01  # std dev of range noise on every valid return
    wheel_slip: float = 0.02  # std dev of the relative error of each wheel's actual speed, per cycle
    spawn_xy_m: float = 0.02  # std dev of the spawn position
    spawn_yaw_rad: float = 0.02  # std dev of the spawn heading


@dataclass(frozen=True)
class Motor:
    """The wheel actuators (defaults and their sources: dse_cli/sim/robot.py)."""

    accel_mps2: float = 2.5  # acceleration limit of each wheel's rim speed
    rate_hz: float = 30.0  # how often the motor controller takes a new command
    max_torque_nm: float = 1.4  # torque limit of each wheel motor (the dynamic model)
    # each control cycle's command reaches the motor controller after a delay drawn uniformly from
    # [0, delay_s(time_cycle)], and the motor clock's phase is random: drawn per evaluation from its
    # seed, with or without noise (physics of command delivery, not sensor noise)
    delay_max_s: float = 0.01

    def delay_s(self, time_cycle: float) -> float:
        """The longest delivery delay with this control cycle: delay_max_s, at most one cycle (a command
        reaches the motor before the next one is sent; the motor model keeps no longer history)."""
        return min(self.delay_max_s, time_cycle)


@dataclass(frozen=True)
class WorldSpec:
    name: str
    path: Path
    sha256: str
    description: str
    step_s: float
    size_m: tuple[float, float]
    static: tuple[Shape, ...]
    moving: tuple[Moving, ...]
    spawn: tuple[tuple[float, float, float], ...]
    gate: tuple[tuple[float, float], tuple[float, float]] | None
    lidar: Lidar
    noise: Noise
    motor: Motor = Motor()
    fitness: str = ""  # the world's default fitness function (a name); empty: none
    evolve: tuple[tuple[str, Any], ...] = ()  # its [evolve] table: (config key, value) its task needs
    evolve_origin: str = ""  # who set `evolve`, as the first line says it; "": "world NAME's evolve table"
    meshes: tuple[Mesh, ...] = ()
    center_m: tuple[float, float] = (0.0, 0.0)  # the arena's centre; (0, 0) for dse worlds
    parts: tuple[str, ...] = ()  # where the geometry came from, one line per source
    warnings: tuple[str, ...] = ()  # what an import skipped or changed
    notes: tuple[str, ...] = ()  # what an import changed or left out that is no problem (a <state> applied)

    def contains(self, x: float, y: float) -> bool:
        """Whether (x, y) lies strictly inside the arena's bounds."""
        return abs(x - self.center_m[0]) < self.size_m[0] / 2 and abs(y - self.center_m[1]) < self.size_m[1] / 2

    def without_noise(self) -> "WorldSpec":
        import dataclasses

        return dataclasses.replace(self, noise=Noise(0.0, 0.0, 0.0, 0.0))

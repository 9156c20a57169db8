"""Spawn variety: the start pose of an evaluation, drawn from its seed (config key spawn_mode).

* ``fixed`` (default, the original's): the world's first spawn pose.
* ``spawns``: one of the world's spawn poses, uniformly.
* ``random``: a uniformly random position in ``spawn_region`` (default the whole arena) whose
  distance to every obstacle (walls, boxes, cylinders, moving bodies where they start) is at least
  ``FREE_M`` beyond the robot's bounding circle, and a uniformly random heading.

The draws come from their own stream of the evaluation's seed, so ``fixed`` leaves every other draw
(spawn jitter, wheel slip, lidar noise) as it was. The world's spawn jitter is applied on top
(`jittered`): each of its three normal draws is cut at JITTER_MAX_SIGMA standard deviations, and a
jittered pose that would put the robot inside an obstacle (deeper than the pose itself already is)
is pulled back towards the pose, by halves, down to no jitter at all.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from ..config import Config, spawn_region
from ..errors import ConfigError
from ..sim import robot
from ..sim.worldspec import Noise, Shape, WorldSpec

FREE_M = 0.25  # clearance of a random pose: beyond dist_collision's 0.2 m, so no start is a collision
MAX_DRAWS = 1000
SPAWN_STREAM = 1  # SeedSequence spawn_key of the start-pose draws
JITTER_MAX_SIGMA = 3.0  # a spawn jitter draw is cut at this many standard deviations
JITTER_FRACTIONS = (1.0, 0.5, 0.25, 0.125)  # of the drawn jitter, tried in turn; then none


def _distance(shape: Shape, x: float, y: float) -> float:
    """Distance in the plane from (x, y) to a box or cylinder (0 inside)."""
    dx, dy = x - shape.x, y - shape.y
    if shape.kind == "cylinder":
        return max(0.0, math.hypot(dx, dy) - shape.r)
    c, s = math.cos(shape.yaw), math.sin(shape.yaw)
    lx, ly = abs(c * dx + s * dy) - shape.hx, abs(-s * dx + c * dy) - shape.hy
    return math.hypot(max(lx, 0.0), max(ly, 0.0))


def is_free(spec: WorldSpec, x: float, y: float) -> bool:
    shapes = list(spec.static) + [m.shape for m in spec.moving]
    return all(_distance(sh, x, y) >= robot.BOUND_RADIUS_M + FREE_M for sh in shapes)


def _region(spec: WorldSpec, cfg: Config) -> tuple[float, float, float, float]:
    box = spawn_region(cfg)
    if box is None:
        return -spec.size_m[0] / 2, spec.size_m[0] / 2, -spec.size_m[1] / 2, spec.size_m[1] / 2
    return box


def _draw_free(spec: WorldSpec, box: tuple[float, float, float, float],
               rng: np.random.Generator) -> tuple[float, float, float] | None:
    for _ in range(MAX_DRAWS):
        x, y, th = rng.uniform(box[0], box[1]), rng.uniform(box[2], box[3]), rng.uniform(-math.pi, math.pi)
        if is_free(spec, x, y):
            return float(x), float(y), float(th)
    return None


def check(spec: WorldSpec, cfg: Config) -> None:
    """Before any world starts: spawn_mode random must find free poses in its region."""
    if cfg.spawn_mode != "random":
        return
    if _draw_free(spec, _region(spec, cfg), np.random.default_rng(0)) is None:
        raise ConfigError(f"spawn_region: no free pose (at least {FREE_M} m from every obstacle) found in "
                          f"'{cfg.spawn_region or 'the whole arena'}' of world '{spec.name}' in {MAX_DRAWS} draws; "
                          "give a larger region inside the arena")


def start_pose(spec: WorldSpec, cfg: Config, seed: int, default: tuple[float, float, float]
               ) -> tuple[float, float, float]:
    """The start pose (before jitter) of the evaluation with this seed."""
    if cfg.spawn_mode == "fixed":
        return default
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SPAWN_STREAM,)))
    if cfg.spawn_mode == "spawns":
        return spec.spawn[int(rng.integers(len(spec.spawn)))]
    pose = _draw_free(spec, _region(spec, cfg), rng)
    if pose is None:  # check() found free poses in this region: so unlikely that it is worth one clear line
        raise ConfigError(f"spawn_region: no free pose found in {MAX_DRAWS} draws for seed {seed}")
    return pose


Pose = tuple[float, float, float]


def clearance_of(world: Any, slot: int) -> Callable[[float, float, float], float]:
    """The robot's clearance to the arena's obstacles at a pose (negative: inside one), for `jittered`.
    An isolated slot of the kinematic world asks its world (walls, meshes, its moving bodies at t = 0);
    a shared arena, and the dynamic physics (whose bodies belong to its stepping), check the static
    boxes, cylinders and moving bodies only, so the other robots, wherever their last evaluation left
    them, never change a start pose."""
    from ..sim.world import World

    if world.layout != "shared" and type(world) is World:
        return lambda x, y, th: float(world.clearance(slot, x, y, th, 0.0))
    from ..sim.placement import blocked_by

    shapes = list(world.spec.static) + [m.shape for m in world.spec.moving]
    return lambda x, y, th: -1.0 if blocked_by((x, y, th), shapes) is not None else 0.0


def jittered(pose: Pose, draws: np.ndarray, noise: Noise, clearance: Callable[[float, float, float], float]) -> Pose:
    """The spawn pose moved by its jitter: `draws` (3 standard normals) scaled by the noise's
    spawn_xy_m / spawn_yaw_rad, each cut at JITTER_MAX_SIGMA; checked against the obstacles after the
    draw, and pulled back towards `pose` while it lies deeper inside an obstacle than `pose` does."""
    x0, y0, t0 = pose
    d = np.clip(np.asarray(draws, dtype=float), -JITTER_MAX_SIGMA, JITTER_MAX_SIGMA)
    if noise.spawn_xy_m == 0.0 and noise.spawn_yaw_rad == 0.0:
        return pose
    own: float | None = None
    for f in JITTER_FRACTIONS:
        p = (x0 + f * d[0] * noise.spawn_xy_m, y0 + f * d[1] * noise.spawn_xy_m, t0 + f * d[2] * noise.spawn_yaw_rad)
        c = clearance(*p)
        if c >= 0.0:
            return p
        own = clearance(x0, y0, t0) if own is None else own
        if c >= own:
            return p
    return pose

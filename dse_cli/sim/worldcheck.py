"""What `dse world check` reports about a world: what its import skipped, spawn poses inside or
touching an obstacle, and an arena that is not closed (a ray from a spawn pose that never hits)."""

from __future__ import annotations

import math

import numpy as np

from . import robot
from .lidar import AnalyticCaster
from .world import CONTACT_TOL_M, World
from .worldspec import Lidar, WorldSpec, arena_bounds

NUM_PROBE_RAYS = 720


def _open_sectors(open_: np.ndarray) -> list[tuple[float, float]]:
    """Runs of open rays as (from, to) angles in degrees."""
    step = 360.0 / len(open_)
    idx = np.flatnonzero(open_)
    runs: list[tuple[float, float]] = []
    start = None
    for k, i in enumerate(idx):
        if start is None:
            start = i
        if k + 1 == len(idx) or idx[k + 1] != i + 1:
            runs.append((start * step, i * step))
            start = None
    return runs


def _probe(spec: WorldSpec) -> AnalyticCaster:
    far = 2 * math.hypot(*spec.size_m) + 10.0
    return AnalyticCaster(spec.static, Lidar(NUM_PROBE_RAYS, 5.0, 0.0, far), robot.LIDAR_OFFSET_M[2], spec.meshes)


def ways_out(caster: AnalyticCaster, x: float, y: float) -> str:
    """The bearings (degrees, up to four runs) in which a ray from (x, y) at the lidar's height never
    hits anything ("0.0°..19.5°, 136.0°"); "" when every ray hits: the arena is closed around it."""
    open_ = np.isinf(caster.cast(x, y, 0.0))
    return ", ".join(f"{a:.1f}°" if a == b else f"{a:.1f}°..{b:.1f}°" for a, b in _open_sectors(open_)[:4])


def open_arena(spec: WorldSpec) -> str:
    """One line when an imported world (a Gazebo world or ROS map, or a dse world over one) is not closed
    around one of its spawn poses, naming the first (a robot can drive out of it, and a fitness counts that
    distance), else "". dse's own arenas have their walls; their check is `dse world check`'s (it costs a
    compiled caster)."""
    if not spec.spawn or not spec.parts:
        return ""
    caster = _probe(spec)
    for i, (x, y, _) in enumerate(spec.spawn):
        out = ways_out(caster, x, y)
        if out:
            return (f"world {spec.name} is not closed: at the lidar's height nothing stops the way out of spawn "
                    f"pose {i} towards {out}; a robot can drive out of it, and its distance counts (dse world check)")
    return ""


def check_world(spec: WorldSpec) -> list[str]:
    """Problems with `spec`, one line each naming the file and the element; empty: none found."""
    problems = list(spec.warnings)
    caster = _probe(spec)
    world = World(spec, 1)
    try:
        for i, (x, y, th) in enumerate(spec.spawn):
            where = f"{spec.path}: spawn pose {i} ({x:.3f}, {y:.3f}, {th:.3f})"
            if not spec.contains(x, y):
                problems.append(f"{where} lies outside the arena ({arena_bounds(spec)})")
            d = world.clearance(0, x, y, th, 0.0)
            if d < 0:
                problems.append(f"{where}: the robot lies inside an obstacle ({-d:.3f} m deep)")
            elif d <= CONTACT_TOL_M:
                problems.append(f"{where}: the robot touches an obstacle")
            sectors = ways_out(caster, x, y)
            if sectors:
                problems.append(f"{where}: no closed arena: at the lidar's height nothing stops the way out "
                                f"towards {sectors}")
    finally:
        world.close()
    return problems

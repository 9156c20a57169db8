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


def check_world(spec: WorldSpec) -> list[str]:
    """Problems with `spec`, one line each naming the file and the element; empty: none found."""
    problems = list(spec.warnings)
    far = 2 * math.hypot(*spec.size_m) + 10.0
    caster = AnalyticCaster(spec.static, Lidar(NUM_PROBE_RAYS, 5.0, 0.0, far), robot.LIDAR_OFFSET_M[2],
                            spec.meshes)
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
            open_ = np.isinf(caster.cast(x, y, 0.0))
            if open_.any():
                sectors = ", ".join(f"{a:.1f}°" if a == b else f"{a:.1f}°..{b:.1f}°"
                                    for a, b in _open_sectors(open_)[:4])
                problems.append(f"{where}: no closed arena: at the lidar's height nothing stops the way out "
                                f"towards {sectors}")
    finally:
        world.close()
    return problems

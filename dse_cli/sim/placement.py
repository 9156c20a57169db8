"""Whether a robot can stand at a spawn pose: its footprint must not overlap a wall, box, cylinder
or moving body (at its start) that reaches the robot's height."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Iterable

from . import robot

if TYPE_CHECKING:
    from .worldspec import Shape


def _corners(cx: float, cy: float, yaw: float, hx: float, hy: float) -> list[tuple[float, float]]:
    c, s = math.cos(yaw), math.sin(yaw)
    return [(cx + c * dx - s * dy, cy + s * dx + c * dy) for dx, dy in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]


def _boxes_overlap(a: tuple[float, float, float, float, float], b: tuple[float, float, float, float, float]) -> bool:
    """Two oriented rectangles (cx, cy, yaw, hx, hy) overlap (separating axis test; touching is not)."""
    ca, cb = _corners(*a), _corners(*b)
    for yaw in (a[2], b[2]):
        for ax in ((math.cos(yaw), math.sin(yaw)), (-math.sin(yaw), math.cos(yaw))):
            pa = [x * ax[0] + y * ax[1] for x, y in ca]
            pb = [x * ax[0] + y * ax[1] for x, y in cb]
            if max(pa) <= min(pb) + 1e-9 or max(pb) <= min(pa) + 1e-9:
                return False
    return True


def _box_circle_overlap(a: tuple[float, float, float, float, float], x: float, y: float, r: float) -> bool:
    cx, cy, yaw, hx, hy = a
    c, s = math.cos(-yaw), math.sin(-yaw)
    lx, ly = c * (x - cx) - s * (y - cy), s * (x - cx) + c * (y - cy)
    dx, dy = max(abs(lx) - hx, 0.0), max(abs(ly) - hy, 0.0)
    return math.hypot(dx, dy) < r - 1e-9


def blocked_by(pose: tuple[float, float, float], shapes: Iterable[Shape]) -> Shape | None:
    """The first shape the robot's footprint at `pose` overlaps, or None."""
    body = robot.footprint_box(*pose)
    for shape in shapes:
        if shape.z0 >= robot.HEIGHT_M or shape.z1 <= 0.0:
            continue  # above the robot, or below the floor
        if shape.kind == "box":
            if _boxes_overlap(body, (shape.x, shape.y, shape.yaw, shape.hx, shape.hy)):
                return shape
        elif _box_circle_overlap(body, shape.x, shape.y, shape.r):
            return shape
    return None

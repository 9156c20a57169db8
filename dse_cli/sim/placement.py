"""Whether a robot can stand at a spawn pose: its footprint must not overlap a wall, box, cylinder
or moving body (at its start) that reaches the robot's height; and spawn poses read from the YAML
files labs keep beside their worlds (read_pose_file)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable

from ..errors import WorldError, shorten
from . import robot

if TYPE_CHECKING:
    from .worldmodel import Shape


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


POSE_KEYS = (("x", "x_pose"), ("y", "y_pose"), ("yaw", "Y", "yaw_pose", "theta"))  # as launch files name them
POSE_FORMS = ("a YAML list of [x, y, yaw] (m, m, rad), or of mappings {x: …, y: …, yaw: …} as launch files "
              "pass them (x_pose/y_pose/Y also read; z and names ignored), or a mapping of robot name to such "
              "a mapping")


def _is_pose_mapping(v: Any) -> bool:
    return isinstance(v, dict) and any(k in v for k in POSE_KEYS[0])


def _pose_items(data: Any) -> list[Any]:
    if isinstance(data, list):
        return data
    if _is_pose_mapping(data):
        return [data]
    if isinstance(data, dict) and len(data) == 1 and isinstance(next(iter(data.values())), list):
        return next(iter(data.values()))  # poses: [...], robots: [...]
    if isinstance(data, dict) and data and all(_is_pose_mapping(v) or isinstance(v, list) for v in data.values()):
        return list(data.values())  # tb3_0: {x: …, y: …}, tb3_1: …
    return []


def _number(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise WorldError(f"{where}: expected a number, got {shorten(repr(v))}")
    try:
        f = float(v)  # launch files pass numbers as strings ('-2.0')
    except ValueError:
        raise WorldError(f"{where}: expected a number, got {shorten(repr(v))}") from None
    if not math.isfinite(f):
        raise WorldError(f"{where}: expected a finite number, got {v!r}")
    return f


def _one_pose(item: Any, where: str) -> tuple[float, float, float]:
    if isinstance(item, list) and len(item) in (2, 3):
        vals = [_number(v, where) for v in item]
        return vals[0], vals[1], vals[2] if len(vals) == 3 else 0.0
    if _is_pose_mapping(item):
        got = []
        for keys in POSE_KEYS:
            k = next((k for k in keys if k in item), None)
            if k is None and keys[0] != "yaw":
                raise WorldError(f"{where}: has no '{keys[0]}' (or '{keys[1]}')")
            got.append(_number(item[k], f"{where}.{k}") if k else 0.0)
        return got[0], got[1], got[2]
    raise WorldError(f"{where}: expected [x, y, yaw] or {{x: …, y: …, yaw: …}}, got {shorten(repr(item))}")


def read_pose_file(path: Path, source: str) -> tuple[tuple[float, float, float], ...]:
    """The spawn poses of a YAML file (POSE_FORMS); every problem is one line naming `source` and the file."""
    from .rosmap import read_yaml

    try:
        data = read_yaml(path, "spawn pose")
    except WorldError as exc:
        raise WorldError(f"{source}: {exc}") from None
    items = _pose_items(data)
    if not items:
        raise WorldError(f"{source}: {path}: holds no spawn poses; expected {POSE_FORMS}")
    return tuple(_one_pose(item, f"{source}: {path}: pose {i + 1}") for i, item in enumerate(items))

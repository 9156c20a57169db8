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


def box_corners(cx: float, cy: float, yaw: float, hx: float, hy: float) -> list[tuple[float, float]]:
    """The four corners of a rectangle centred at (cx, cy), turned by yaw, half-sizes hx, hy."""
    c, s = math.cos(yaw), math.sin(yaw)
    return [(cx + c * dx - s * dy, cy + s * dx + c * dy) for dx, dy in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]


def _boxes_overlap(a: tuple[float, float, float, float, float], b: tuple[float, float, float, float, float]) -> bool:
    """Two oriented rectangles (cx, cy, yaw, hx, hy) overlap (separating axis test; touching is not)."""
    ca, cb = box_corners(*a), box_corners(*b)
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


# --- spawn poses dse chooses when a world gives none --------------------------------------------------
GRID_M = 0.05  # the occupancy raster the choice is made on
HEADINGS = 16  # headings tried at each free cell
CANDIDATE_STEP_M = 0.1  # candidate positions: every cell at this pitch (coarser in large worlds)
MAX_CANDIDATES = 4000
AROUND_M = (robot.BOUND_RADIUS_M + 0.25, robot.BOUND_RADIUS_M + 0.05)  # clearance wanted, else accepted
AHEAD_CAP_M = 2.5  # free corridor ahead counted up to this far
AROUND_CAP_M = 1.0  # clearance around counted up to this far
NUM_CHOSEN = 4  # spawn poses chosen (spawn_mode "spawns" draws among them), each SPREAD_M from the others
SPREAD_M = 1.0


def _occupancy(shapes: Iterable[Shape], segments: Any, x0: float, y0: float, nx: int, ny: int) -> Any:
    """Cells (ny x nx, GRID_M) whose centre lies in a box, cylinder or sphere that reaches the robot's
    height, or that a mesh slice segment crosses."""
    import numpy as np

    occ = np.zeros((ny, nx), dtype=bool)
    cx, cy = x0 + (np.arange(nx) + 0.5) * GRID_M, y0 + (np.arange(ny) + 0.5) * GRID_M
    for s in shapes:
        if s.z0 >= robot.HEIGHT_M or s.z1 <= 0.0:
            continue
        ext = s.r if s.kind != "box" else math.hypot(s.hx, s.hy)
        i0, i1 = np.searchsorted(cx, [s.x - ext - GRID_M, s.x + ext + GRID_M])
        j0, j1 = np.searchsorted(cy, [s.y - ext - GRID_M, s.y + ext + GRID_M])
        if i0 >= i1 or j0 >= j1:
            continue
        dx, dy = cx[None, i0:i1] - s.x, cy[j0:j1, None] - s.y
        if s.kind == "box":
            c, sn = math.cos(s.yaw), math.sin(s.yaw)
            inside = (np.abs(c * dx + sn * dy) <= s.hx + GRID_M / 2) & (np.abs(-sn * dx + c * dy) <= s.hy + GRID_M / 2)
        else:
            inside = np.hypot(dx, dy) <= s.r + GRID_M / 2
        occ[j0:j1, i0:i1] |= inside
    for ax, ay, bx, by in segments:
        n = max(2, int(math.hypot(bx - ax, by - ay) / (GRID_M / 2)) + 2)
        t = np.linspace(0.0, 1.0, n)
        i = np.floor((ax + (bx - ax) * t - x0) / GRID_M).astype(int)
        j = np.floor((ay + (by - ay) * t - y0) / GRID_M).astype(int)
        ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        occ[j[ok], i[ok]] = True
    return occ


def choose_spawns(path: Path, shapes: Iterable[Shape], meshes: Iterable[Any],
                  bounds: tuple[float, float, float, float], beyond: bool = False
                  ) -> tuple[list[tuple[float, float, float]], list[str]]:
    """Spawn poses for a world that gives none, with what made each the choice (one line each).

    On a GRID_M raster of the obstacles, every candidate position (CANDIDATE_STEP_M apart) has a
    clearance (distance to the nearest obstacle cell) and, for each of HEADINGS headings, a free
    distance ahead (how far the robot's bounding circle slides straight on before it touches).
    A pose's score is its free distance ahead (up to AHEAD_CAP_M) plus its clearance (up to
    AROUND_CAP_M), among positions with AROUND_M[0] clear around (else AROUND_M[1]); ties go to the
    position nearest the free floor's centre, then to the lower heading. NUM_CHOSEN poses are chosen
    greedily, each at least SPREAD_M from those before. Deterministic: no random draw at all. With
    `beyond` (an SDF world, whose bounds are its geometry's), a world whose bounds hold no free floor
    (objects on a ground plane) gets poses up to AHEAD_CAP_M / 2 around them.
    Refuses (WorldError, one line) a world with no such position."""
    import numpy as np
    from scipy.ndimage import distance_transform_edt

    from .meshes import slice_segments

    shapes, meshes = list(shapes), list(meshes)
    segs = [slice_segments(meshes, z) for z in (0.05, robot.LIDAR_OFFSET_M[2])] if meshes else []
    segments = np.concatenate(segs) if segs else np.zeros((0, 4))
    pad = AHEAD_CAP_M / 2
    x0, y0 = bounds[0] - pad, bounds[1] - pad
    nx = int(math.ceil((bounds[2] - bounds[0] + 2 * pad) / GRID_M))
    ny = int(math.ceil((bounds[3] - bounds[1] + 2 * pad) / GRID_M))
    occ = _occupancy(shapes, segments, x0, y0, nx, ny)
    clear = distance_transform_edt(~occ) * GRID_M - GRID_M / 2 if occ.any() else np.full(occ.shape, np.inf)
    inner = np.zeros_like(occ)  # candidates lie inside the world's bounds
    k = int(round(pad / GRID_M))
    inner[k:ny - k, k:nx - k] = True
    free = ~occ & inner
    step = max(CANDIDATE_STEP_M, math.sqrt(free.sum() * GRID_M ** 2 / MAX_CANDIDATES))
    pitch = max(1, int(round(step / GRID_M)))
    grid = np.zeros_like(occ)
    grid[::pitch, ::pitch] = True
    cand, need = grid & free, next((a for a in AROUND_M if (grid & free & (clear >= a)).any()), None)
    if need is None and beyond:  # the geometry's bounds hold no free floor (objects on a ground plane)
        free = ~occ
        cand, need = grid & free, next((a for a in AROUND_M if (grid & free & (clear >= a)).any()), None)
    if need is None:
        raise WorldError(f"{path}: gives no spawn pose and has no free floor for one (a position with at least "
                         f"{AROUND_M[1]:.2f} m clear around); give one with [[spawn]] in a world TOML over it, "
                         "or --spawn-file")
    jj, ii = np.nonzero(cand & (clear >= need))
    px, py = x0 + (ii + 0.5) * GRID_M, y0 + (jj + 0.5) * GRID_M
    fj, fi = np.nonzero(free)
    mx, my = x0 + (fi.mean() + 0.5) * GRID_M, y0 + (fj.mean() + 0.5) * GRID_M
    th = np.arange(HEADINGS) * (2 * math.pi / HEADINGS)
    ahead = _free_ahead(px, py, th, clear, x0, y0)
    clear_at = clear[jj, ii]
    around = np.minimum(clear_at, AROUND_CAP_M)
    score = np.round(np.minimum(ahead, AHEAD_CAP_M) + around[:, None], 2)
    centre = np.hypot(px - mx, py - my)
    order = np.lexsort((np.tile(np.arange(HEADINGS), len(px)), np.repeat(centre, HEADINGS), -score.ravel()))
    return _pick(path, order, px, py, th, shapes, ahead, clear_at)


def _free_ahead(px: Any, py: Any, th: Any, clear: Any, x0: float, y0: float) -> Any:
    """For each candidate position (px, py) and heading th: how far its bounding circle slides straight on
    over the clearance raster `clear` (origin x0, y0) before it touches, up to AHEAD_CAP_M."""
    import numpy as np

    ny, nx = clear.shape
    t = np.arange(1, int(AHEAD_CAP_M / GRID_M) + 1) * GRID_M
    ahead = np.full((len(px), len(th)), AHEAD_CAP_M)
    for h, a in enumerate(th):  # march each candidate's bounding circle along the heading
        qi = np.floor((px[:, None] + np.cos(a) * t[None, :] - x0) / GRID_M).astype(int).clip(0, nx - 1)
        qj = np.floor((py[:, None] + np.sin(a) * t[None, :] - y0) / GRID_M).astype(int).clip(0, ny - 1)
        hit = clear[qj, qi] < robot.BOUND_RADIUS_M
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), len(t))
        ahead[:, h] = np.where(first < len(t), t[np.minimum(first, len(t) - 1)] - GRID_M, AHEAD_CAP_M)
    return ahead


def _pick(path: Path, order: Any, px: Any, py: Any, th: Any, shapes: list[Shape], ahead: Any,
          around: Any) -> tuple[list[tuple[float, float, float]], list[str]]:
    """NUM_CHOSEN poses in score `order` (flat candidate x heading), each SPREAD_M from those before and
    clear of every shape, with the line saying why each was chosen."""
    chosen: list[tuple[float, float, float]] = []
    why: list[str] = []
    for flat in order:
        c, h = divmod(int(flat), HEADINGS)
        x, y = float(px[c]), float(py[c])
        if any(math.hypot(x - a, y - b) < SPREAD_M for a, b, _ in chosen):
            continue
        yaw = float(th[h]) if th[h] <= math.pi else float(th[h] - 2 * math.pi)
        if blocked_by((x, y, yaw), shapes) is not None:
            continue
        chosen.append((round(x, 3), round(y, 3), round(yaw, 4)))
        why.append(f"{path}: gives no spawn pose: dse chose spawn {len(chosen) - 1} ({x:.3f}, {y:.3f}, {yaw:.3f}): "
                   f"{ahead[c, h]:.2f} m free ahead{' (or more)' if ahead[c, h] >= AHEAD_CAP_M else ''}, "
                   f"{around[c]:.2f} m clear around (best of {len(px)} free positions x {HEADINGS} "
                   "headings)")
        if len(chosen) == NUM_CHOSEN:
            break
    return chosen, why

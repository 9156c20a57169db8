"""World files: a small declarative TOML format (walls, boxes, cylinders, moving bodies, spawn poses,
gate, physics step, lidar and noise), loaded into a frozen `WorldSpec`.

A world is found by name in ``--worlds-dir`` (when given) and then in the shipped ``worlds/``; a
path to a ``.toml`` file is accepted too. ``base = "other_world"`` takes every table of another
world and replaces the tables (and top-level keys) the file sets itself. All geometry is in metres
in the arena frame, whose origin is the arena centre; heights are measured from the floor.

A Gazebo SDF world (``.world``/``.sdf``) or a ROS map (``.yaml``) loads as a `WorldSpec` too
(importers.py), directly or as the ``base`` of a world file (a path relative to that file), which
then adds what they cannot say: spawn poses, a gate, moving bodies, noise. Their arena frame is the
file's own, and `WorldSpec.center_m` is the centre of their bounds.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any, Callable, Iterable

from ..config import read_toml
from ..errors import ConfigError, WorldError, closest
from ..resources import data_dir

# the world model, re-exported: what a world file loads into (the importers build it too)
from .worldmodel import IMPORTED as IMPORTED
from .worldmodel import ImportOptions as ImportOptions
from .worldmodel import Lidar as Lidar
from .worldmodel import Mesh as Mesh
from .worldmodel import Motor as Motor
from .worldmodel import Moving as Moving
from .worldmodel import Noise as Noise
from .worldmodel import Shape as Shape
from .worldmodel import WorldSpec as WorldSpec


def search_dirs(worlds_dir: str | Path | None = None) -> list[Path]:
    dirs = [Path(worlds_dir)] if worlds_dir else []
    return dirs + [data_dir("worlds")]


def known_worlds(worlds_dir: str | Path | None = None) -> list[str]:
    names = {p.stem for d in search_dirs(worlds_dir) if d.is_dir() for p in d.glob("*.toml")}
    return sorted(names)


def find_world(name: str, worlds_dir: str | Path | None = None) -> Path:
    if worlds_dir and not Path(worlds_dir).is_dir():
        from ..errors import shorten

        what = "is a file, not a folder" if Path(worlds_dir).exists() else "does not exist"
        raise WorldError(f"worlds_dir: {shorten(str(worlds_dir))} {what}; give the folder that holds your "
                         "world .toml files")
    if name.endswith((".toml",) + IMPORTED) or "/" in name:
        path = Path(name)
        if not path.is_file():
            raise WorldError(f"world file {name} not found")
        return path
    for d in search_dirs(worlds_dir):
        if (d / f"{name}.toml").is_file():
            return d / f"{name}.toml"
    known = known_worlds(worlds_dir)
    raise WorldError(f"world '{name}' not found{closest(name, known)}; known: {', '.join(known)}")


def load_world(name: str, worlds_dir: str | Path | None = None, opts: ImportOptions | None = None) -> WorldSpec:
    """A dse world (.toml, by name or path), a Gazebo SDF world (.world/.sdf) or a ROS map (.yaml)."""
    path = find_world(name, worlds_dir)
    if path.suffix.lower() in IMPORTED:
        from .importers import import_world

        return import_world(path, opts)
    data, imported = _read_with_base(path, worlds_dir, set(), opts)
    try:
        return _parse(data, path, imported)
    except (KeyError, TypeError, ValueError) as exc:  # a malformed value the checks below missed
        raise WorldError(f"{path}: {exc}") from None


def _read_with_base(path: Path, worlds_dir: str | Path | None, seen: set[Path],
                    opts: ImportOptions | None) -> tuple[dict[str, Any], WorldSpec | None]:
    """The world file's tables over its base's, and the imported world at the bottom of the chain."""
    if path.resolve() in seen:
        raise WorldError(f"{path}: base: worlds extend each other in a cycle")
    seen.add(path.resolve())
    try:
        data = read_toml(path)
    except ConfigError as exc:
        raise WorldError(str(exc)) from None
    base = data.pop("base", None)
    if base is None:
        return data, None
    if not isinstance(base, str):
        raise WorldError(f"{path}: base: expected the name of another world, or a .world/.sdf/.yaml path")
    if base.endswith(IMPORTED) and not Path(base).is_absolute():
        base = str(path.parent / base)  # an imported base lies beside the world file
    try:
        base_path = find_world(base, worlds_dir)
    except WorldError as exc:
        raise WorldError(f"{path}: base: {exc}") from None
    if base_path.suffix.lower() in IMPORTED:
        from .importers import import_world

        return data, import_world(base_path, opts)
    merged, imported = _read_with_base(base_path, worlds_dir, seen, opts)
    merged.pop("description", None)
    merged.pop("evolve", None)  # a task's budget is its own world's: a world built on arena_gate is another task
    merged.update(data)
    return merged, imported


TOP_KEYS = {"format", "version", "description", "fitness", "step_s", "lidar", "noise", "motor", "arena", "boxes",
            "cylinders", "spawn", "spawn_file", "gate", "moving", "evolve"}


def arena_bounds(spec: "WorldSpec") -> str:
    """The arena's bounds as a user reads them: x and y ranges in the world's own frame."""
    (cx, cy), (sx, sy) = spec.center_m, spec.size_m
    return f"x {cx - sx / 2:.3f} .. {cx + sx / 2:.3f} m, y {cy - sy / 2:.3f} .. {cy + sy / 2:.3f} m"


class _Table:
    """Typed access to one TOML table, with errors that name the file and the key path."""

    def __init__(self, data: Any, where: str, path: Path, allowed: set[str]):
        if not isinstance(data, dict):
            raise WorldError(f"{path}: {where}: expected a table")
        for k in data:
            if k not in allowed:
                raise WorldError(f"{path}: {where}{'.' if where else ''}{k}: unknown key"
                                 f"{closest(k, allowed)}; allowed: {', '.join(sorted(allowed))}")
        self.data, self.where, self.path = data, where, path

    def _name(self, k: str) -> str:
        return f"{self.where}.{k}" if self.where else k

    def num(self, k: str, default: float | None = None, lo: float = -math.inf, hi: float = math.inf,
            positive: bool = False) -> float:
        v = self.data.get(k, default)
        if v is None:
            raise WorldError(f"{self.path}: {self._name(k)}: missing")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise WorldError(f"{self.path}: {self._name(k)}: expected a number, got {v!r}")
        if not lo <= v <= hi or (positive and v <= 0):
            rng = "> 0" if positive and lo == -math.inf else f"in {lo:g}..{hi:g}"
            raise WorldError(f"{self.path}: {self._name(k)}: {v} is out of range; expected {rng}")
        return float(v)

    def vec(self, k: str, n: int, default: list[float] | None = None) -> tuple[float, ...]:
        v = self.data.get(k, default)
        if v is None:
            raise WorldError(f"{self.path}: {self._name(k)}: missing")
        if not isinstance(v, list) or len(v) != n or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
            raise WorldError(f"{self.path}: {self._name(k)}: expected a list of {n} numbers, got {v!r}")
        return tuple(float(x) for x in v)

    def vec2(self, k: str) -> tuple[float, float]:
        x, y = self.vec(k, 2)
        return x, y

    def vec3(self, k: str) -> tuple[float, float, float]:
        x, y, z = self.vec(k, 3)
        return x, y, z

    def list_of_tables(self, k: str) -> list[Any]:
        v = self.data.get(k, [])
        if not isinstance(v, list):
            raise WorldError(f"{self.path}: {self._name(k)}: expected an array of tables ([[{k}]])")
        return v


def _shape(t: _Table, kind: str) -> Shape:
    x, y = t.vec("center_m", 2)
    z0 = t.num("z_m", 0.0, lo=-10, hi=10)
    if kind == "box":
        sx, sy, sz = t.vec("size_m", 3)
        if min(sx, sy, sz) <= 0:
            raise WorldError(f"{t.path}: {t.where}.size_m: every size must be > 0")
        return Shape("box", x, y, t.num("yaw_rad", 0.0), sx / 2, sy / 2, 0.0, z0, z0 + sz)
    r, h = t.num("radius_m", positive=True), t.num("height_m", positive=True)
    return Shape("cylinder", x, y, 0.0, 0.0, 0.0, r, z0, z0 + h)


def _parse(data: dict[str, Any], path: Path, imported: WorldSpec | None = None) -> WorldSpec:
    """A world file's tables, each checked (one line naming the key of the first that is wrong)."""
    top = _Table(data, "", path, TOP_KEYS)
    if data.get("format") != "dse-world":
        raise WorldError(f"{path}: format: expected \"dse-world\"")
    if data.get("version") != 1:
        raise WorldError(f"{path}: version: world format version {data.get('version')!r} is not "
                         "supported (this dse reads version 1)")
    step = top.num("step_s", 0.005, lo=1e-5, hi=0.1)
    own_arena = imported is None or "arena" in data
    lidar, noise, motor = _robot_tables(data, path)
    at = _Table(data.get("arena", {}), "arena", path, {"size_m", "wall_thickness_m", "wall_height_m"})
    sx, sy = at.vec("size_m", 2, [4.0, 3.0])
    if sx <= 0 or sy <= 0:
        raise WorldError(f"{path}: arena.size_m: sizes must be > 0")
    th = at.num("wall_thickness_m", 0.05, positive=True)
    wh = at.num("wall_height_m", 0.25, positive=True)
    walls = [Shape("box", 0.0, s * (sy + th) / 2, 0.0, sx / 2 + th, th / 2, 0.0, 0.0, wh) for s in (-1, 1)]
    walls += [Shape("box", s * (sx + th) / 2, 0.0, 0.0, th / 2, sy / 2 + th, 0.0, 0.0, wh) for s in (-1, 1)]
    static = list(imported.static if imported else ()) + (walls if own_arena else [])
    center = (0.0, 0.0) if own_arena or imported is None else imported.center_m
    if imported is not None and not own_arena:
        sx, sy = imported.size_m
    for kind, key_ in (("box", "boxes"), ("cylinder", "cylinders")):
        allowed = {"name", "center_m", "size_m", "yaw_rad", "z_m"} if kind == "box" else \
            {"name", "center_m", "radius_m", "height_m", "z_m"}
        for i, item in enumerate(top.list_of_tables(key_)):
            static.append(_shape(_Table(item, f"{key_}[{i}]", path, allowed), kind))
    moving = _moving(top, path)
    spawn = _spawns(data, top, path, imported, center, (sx, sy), static, moving, len(walls))
    gate = _gate(data["gate"], path) if "gate" in data else None
    raw = path.read_bytes() + (imported.sha256.encode() if imported else b"")
    extra: dict[str, Any] = {}
    if imported is not None:
        extra = {"meshes": imported.meshes, "center_m": center, "warnings": imported.warnings, "notes": imported.notes,
                 "parts": imported.parts + (f"{path}: {'the arena, ' if own_arena else ''}"
                                            f"{len(static) - len(imported.static)} shape(s), spawn, gate and "
                                            "settings over the base",)}
    fitness = data.get("fitness", "")
    if not isinstance(fitness, str):
        raise WorldError(f"{path}: fitness: expected the name of a fitness function, e.g. \"gate\"")
    return WorldSpec(path.stem, path, hashlib.sha256(raw).hexdigest(), str(data.get("description", "")),
                     step, (sx, sy), tuple(static), tuple(moving), spawn, gate, lidar, noise, motor,
                     fitness=fitness, evolve=_evolve_table(data.get("evolve", {}), path), **extra)


def _gate(table: Any, path: Path) -> tuple[tuple[float, float], tuple[float, float]]:
    """A world file's [gate]: the doorway's two ends."""
    gt = _Table(table, "gate", path, {"a_m", "b_m"})
    a, b = gt.vec("a_m", 2), gt.vec("b_m", 2)
    if a == b:
        raise WorldError(f"{path}: gate: a_m and b_m must differ")
    return (a[0], a[1]), (b[0], b[1])


def _robot_tables(data: dict[str, Any], path: Path) -> tuple[Lidar, Noise, Motor]:
    """A world file's [lidar], [noise] and [motor] tables, each key checked."""
    lt = _Table(data.get("lidar", {}), "lidar", path, set(Lidar.__dataclass_fields__))
    num_rays = lt.num("num_rays", 360, lo=8, hi=16384)  # at least 2 rays in each of the 4 sectors
    if num_rays != int(num_rays):
        raise WorldError(f"{path}: lidar.num_rays: expected a whole number")
    lidar = Lidar(int(num_rays), lt.num("rate_hz", 5.0, lo=0.1, hi=1000),
                  lt.num("range_min_m", 0.12, lo=0, hi=100), lt.num("range_max_m", 3.5, lo=0.1, hi=100))
    if lidar.range_min_m >= lidar.range_max_m:
        raise WorldError(f"{path}: lidar.range_min_m must be below lidar.range_max_m")
    nt = _Table(data.get("noise", {}), "noise", path, set(Noise.__dataclass_fields__))
    noise = Noise(*(nt.num(k, getattr(Noise(), k), lo=0, hi=10) for k in Noise.__dataclass_fields__))
    mot = _Table(data.get("motor", {}), "motor", path, set(Motor.__dataclass_fields__))
    motor = Motor(mot.num("accel_mps2", Motor.accel_mps2, lo=0.01, hi=1000),
                  mot.num("rate_hz", Motor.rate_hz, lo=1, hi=10000),
                  mot.num("max_torque_nm", Motor.max_torque_nm, lo=0.001, hi=1000),
                  mot.num("delay_max_s", Motor.delay_max_s, lo=0, hi=1))
    return lidar, noise, motor


def _moving(top: _Table, path: Path) -> list[Moving]:
    """A world file's [[moving]] obstacles, each key checked."""
    moving: list[Moving] = []
    for i, item in enumerate(top.list_of_tables("moving")):
        mt = _Table(item, f"moving[{i}]", path, {"name", "shape", "size_m", "radius_m", "height_m", "z_m",
                                                  "path_m", "speed_mps", "wait_s", "mode"})
        kind = item.get("shape", "box")
        if kind not in ("box", "cylinder"):
            raise WorldError(f"{path}: moving[{i}].shape: expected \"box\" or \"cylinder\"")
        pts = item.get("path_m")
        if not isinstance(pts, list) or len(pts) < 2:
            raise WorldError(f"{path}: moving[{i}].path_m: expected a list of at least 2 [x, y] points")
        mt.data = {**item, "center_m": pts[0]}
        path_pts = tuple(_Table({"p": p}, f"moving[{i}].path_m", path, {"p"}).vec2("p") for p in pts)
        if all(p == path_pts[0] for p in path_pts):
            raise WorldError(f"{path}: moving[{i}].path_m: the points must not all be the same")
        mode = item.get("mode", "pingpong")
        if mode not in ("pingpong", "loop"):
            raise WorldError(f"{path}: moving[{i}].mode: expected \"pingpong\" or \"loop\"")
        moving.append(Moving(str(item.get("name", f"moving{i}")), _shape(mt, kind), path_pts,
                             mt.num("speed_mps", positive=True), mt.num("wait_s", 0.0, lo=0, hi=1e6),
                             mode == "loop"))
    return moving


def _spawns(data: dict[str, Any], top: _Table, path: Path, imported: WorldSpec | None, center: tuple[float, float],
            size: tuple[float, float], static: list[Shape], moving: list[Moving],
            num_walls: int) -> tuple[tuple[float, float, float], ...]:
    """The spawn poses ([[spawn]], a spawn_file, else the base's, else the origin), each inside the arena
    and clear of every shape."""
    sx, sy = size
    spawn: tuple[tuple[float, float, float], ...] = tuple(
        _Table(s, f"spawn[{i}]", path, {"pose"}).vec3("pose") for i, s in enumerate(top.list_of_tables("spawn")))
    where: Callable[[int], str] = lambda i: f"{path}: spawn[{i}].pose"  # noqa: E731
    if "spawn_file" in data:
        if spawn:
            raise WorldError(f"{path}: spawn_file and [[spawn]] both give spawn poses; keep one of them")
        if not isinstance(data["spawn_file"], str) or not data["spawn_file"]:
            raise WorldError(f"{path}: spawn_file: expected the path of a YAML file of poses (beside this file)")
        from .placement import read_pose_file

        spawn = read_pose_file(path.parent / data["spawn_file"], f"{path}: spawn_file")
        where = lambda i: f"{path}: spawn_file {data['spawn_file']}: pose {i + 1}"  # noqa: E731
    spawn = spawn or (imported.spawn if imported else ()) or ((0.0, 0.0, 0.0),)
    for i, (x, y, _) in enumerate(spawn):
        if abs(x - center[0]) >= sx / 2 or abs(y - center[1]) >= sy / 2:
            lo_x, hi_x, lo_y, hi_y = center[0] - sx / 2, center[0] + sx / 2, center[1] - sy / 2, center[1] + sy / 2
            raise WorldError(f"{where(i)}: ({x:g}, {y:g}) lies outside the arena (x {lo_x:.3f} .. {hi_x:.3f} m, "
                             f"y {lo_y:.3f} .. {hi_y:.3f} m)")
    check_spawn(spawn, static, moving, where, num_walls)
    return spawn


# what a world's [evolve] table may set: the settings of the search, the start poses, the evaluation
# time and the genome template (its behaviour set) its task needs (not where or on what it runs: world,
# num_worlds, backend, seed, ...)
EVOLVE_EXTRA = ("spawn_mode", "spawn_region", "time_eval", "file_template")


def _evolve_table(data: Any, path: Path) -> tuple[tuple[str, Any], ...]:
    """The world's [evolve] table: config keys with the values its task needs, checked as a config file's
    (applied by `dse evolve` where neither a flag nor a config file sets the key: assembly.prepare)."""
    from .. import config as cfgmod

    if not isinstance(data, dict):
        raise WorldError(f"{path}: evolve: expected a table of config keys, e.g. [evolve] num_population = 100")
    allowed = sorted(k for k, f in cfgmod.FIELDS.items() if f.metadata["section"] == "evolution") \
        + list(EVOLVE_EXTRA)
    for k in data:
        if k not in allowed:
            why = "a world may not set this key" if k in cfgmod.FIELDS else f"unknown key{closest(k, allowed)}"
            raise WorldError(f"{path}: evolve.{k}: {why}; a world's [evolve] sets only the evolution keys of "
                             f"templates/config.toml and {', '.join(EVOLVE_EXTRA)} (others: a config file or flag)")
    if isinstance(data.get("file_template"), str):  # a file beside the world, or a shipped template's name
        from ..resources import template

        beside, shipped = path.parent / data["file_template"], template(data["file_template"])
        found = beside if beside.is_file() else shipped if shipped.is_file() else None
        if found is None:
            raise WorldError(f"{path}: evolve.file_template: no file {beside} and no shipped template "
                             f"'{data['file_template']}'; give a genome template's path relative to the world file")
        data = {**data, "file_template": str(found.resolve())}
    try:
        cfgmod.from_mapping(data, f"{path}: evolve", cfgmod.DEFAULTS)
    except ConfigError as exc:
        raise WorldError(str(exc)) from None
    return tuple(sorted(data.items()))


def check_spawn(poses: Iterable[tuple[float, float, float]], static: Iterable[Shape], moving: Iterable[Moving],
                where: Callable[[int], str], num_walls: int = 4) -> None:
    """Refuse a spawn pose where the robot would stand inside a wall, box, cylinder or moving body."""
    from .placement import blocked_by

    static = list(static)
    names = {id(s): f"arena wall {k + 1}" if k < num_walls else f"obstacle at ({s.x:g}, {s.y:g})"
             for k, s in enumerate(static)}
    names |= {id(m.shape): f"moving body '{m.name}'" for m in moving}
    shapes = static + [m.shape for m in moving]
    for i, pose in enumerate(poses):
        hit = blocked_by(pose, shapes)
        if hit is not None:
            raise WorldError(f"{where(i)}: a robot at ({pose[0]:g}, {pose[1]:g}) would stand inside the "
                             f"{names[id(hit)]}; move the spawn pose to free floor")


def check_rates(spec: WorldSpec, time_cycle: float, source: str = "config") -> tuple[int, int]:
    """Physics substeps per control cycle and control cycles per lidar scan; both must be whole."""
    subs = time_cycle / spec.step_s
    scan = 1.0 / spec.lidar.rate_hz / time_cycle
    if abs(subs - round(subs)) > 1e-6 or round(subs) < 1:
        raise ConfigError(f"{source}: time_cycle: {time_cycle} s is not a whole multiple of world "
                          f"'{spec.name}' step_s {spec.step_s} s; choose a multiple")
    if abs(scan - round(scan)) > 1e-6 or round(scan) < 1:
        raise ConfigError(f"{source}: time_cycle: the lidar period {1 / spec.lidar.rate_hz:g} s of world "
                          f"'{spec.name}' is not a whole multiple of time_cycle {time_cycle} s")
    return round(subs), round(scan)


DYNAMIC_MAX_STEP_S = 0.01  # coarser, and the wheels sink into the floor and the solver drifts (reference)


def check_physics(spec: WorldSpec, physics: str, source: str = "config") -> None:
    """The dynamic physics needs a fine enough physics step."""
    if physics == "dynamic" and spec.step_s > DYNAMIC_MAX_STEP_S + 1e-12:
        raise ConfigError(f"{source}: physics: 'dynamic' needs a physics step of at most {DYNAMIC_MAX_STEP_S} s, "
                          f"and world '{spec.name}' sets step_s = {spec.step_s} s; lower step_s in {spec.path} "
                          "or use physics = \"kinematic\"")

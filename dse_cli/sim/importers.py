"""Imported worlds (a Gazebo ``.world``/``.sdf`` or a ROS ``map.yaml``) as a `WorldSpec`.

The arena frame of an imported world is the file's own frame (not centred): its bounds are those of
its geometry and spawn poses, and `WorldSpec.center_m` says where their centre lies.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Sequence

from ..errors import WorldError
from .worldmodel import ImportOptions, Lidar, Mesh, Noise, Shape, WorldSpec

DEFAULT_SIZE_M = (4.0, 3.0)
PAD_M = 0.001
# What `dse evolve` uses in an imported world where no flag or config file says otherwise (as a dse world's
# [evolve] table; the first line names it): the wall-following set follow_6. With basic_4 (the original's
# template) the default-budget best of room.world was below the hand-written example genome in 5 of 10
# seeds (101-110: 3.0-6.8 against 7.55); with follow_6 all 10 beat it (9.83-11.74), and lab_map.yaml's
# too (11.15-11.68 against 7.91; issue 29, docs/own-worlds.md).
IMPORTED_ORIGIN = "dse's default for an imported world"


def imported_evolve() -> tuple[tuple[str, str], ...]:
    """The evolve keys of an imported world (the template's path where this dse is installed)."""
    from ..resources import template

    return (("file_template", str(template("fsm_template_follow.json").resolve())),)


def _bounds(shapes: Sequence[Shape], meshes: Sequence[Mesh],
            spawn: Sequence[tuple[float, float, float]]) -> tuple[float, float, float, float] | None:
    xs: list[float] = []
    ys: list[float] = []
    for s in shapes:
        ext = s.r if s.kind != "box" else abs(s.hx * math.cos(s.yaw)) + abs(s.hy * math.sin(s.yaw))
        eyt = s.r if s.kind != "box" else abs(s.hx * math.sin(s.yaw)) + abs(s.hy * math.cos(s.yaw))
        xs += [s.x - ext, s.x + ext]
        ys += [s.y - eyt, s.y + eyt]
    for m in meshes:
        xs += [float(m.vertices[:, 0].min()), float(m.vertices[:, 0].max())]
        ys += [float(m.vertices[:, 1].min()), float(m.vertices[:, 1].max())]
    for x, y, _ in spawn:
        xs.append(x)
        ys.append(y)
    return (min(xs), min(ys), max(xs), max(ys)) if xs else None


def fits_pybullet(path: Path, shapes: Sequence[Shape], meshes: Sequence[Mesh]) -> None:
    """Refuse a world whose meshes, with the boxes beyond PyBullet's shape capacity (which become
    triangles of the same mesh: bodies.py), exceed what one PyBullet mesh shape holds."""
    from .bodies import MAX_ARRAY, MAX_LINKS
    from .meshes import MAX_TRIANGLES, MAX_VERTICES, too_big

    capacity = MAX_ARRAY * MAX_LINKS
    over = max(0, len(shapes) - capacity)
    nv = sum(len(m.vertices) for m in meshes) + 8 * over
    nt = sum(len(m.faces) for m in meshes) + 12 * over
    if nv > MAX_VERTICES or nt > MAX_TRIANGLES:
        what = f"{path}: {len(meshes)} mesh(es)" + (f" and {len(shapes)} boxes ({over} of them as triangles)"
                                                    if over else "")
        if path.suffix.lower() in (".yaml", ".yml"):
            raise WorldError(f"{path}: the map's walls are {len(shapes)} separate boxes; PyBullet holds about "
                             f"{capacity + min(MAX_VERTICES // 8, MAX_TRIANGLES // 12)} (the first {capacity} as "
                             "shapes, the rest as triangles); clean the map of speckle (single occupied cells) "
                             "or give it a coarser resolution")
        raise WorldError(too_big(what, nv, nt))


def import_world(path: Path, opts: ImportOptions | None = None) -> WorldSpec:
    """A Gazebo SDF world or a ROS map, with dse's default physics step, lidar and noise."""
    opts = opts or ImportOptions()
    is_map = path.suffix.lower() in (".yaml", ".yml")
    if is_map:
        from .rosmap import read_map

        m = read_map(path, opts)
        shapes, meshes, spawn = m["shapes"], [], []  # a map gives no spawn pose
        parts, warnings, notes, digest = m["parts"], [], [], m["sha256"]
        x0, y0, x1, y1 = m["bounds"]
        description = f"ROS map {path.name}"
    else:
        from .sdf import read_sdf

        sdf = read_sdf(path, opts)
        shapes, meshes, spawn, parts, warnings, notes = sdf.shapes, sdf.meshes, sdf.spawn, sdf.parts, sdf.warnings, \
            sdf.notes
        digest = hashlib.sha256("".join(f"{k}\n{v}\n" for k, v in sorted(sdf.files.items())).encode()).hexdigest()
        b = _bounds(shapes, meshes, spawn)
        x0, y0, x1, y1 = b if b else (-DEFAULT_SIZE_M[0] / 2, -DEFAULT_SIZE_M[1] / 2, *[d / 2 for d in DEFAULT_SIZE_M])
        description = f"Gazebo SDF world {path.name}"
    fits_pybullet(path, shapes, meshes)  # before the spawn choice, which rasterises every shape
    if not spawn:  # free space in front and around (placement.choose_spawns), or one line that says why not
        from .placement import choose_spawns

        spawn, why = choose_spawns(path, shapes, meshes, (x0, y0, x1, y1), beyond=not is_map)
        notes = [*notes, *why]
        if not is_map:  # a pose chosen around the geometry widens its bounds
            x0, y0, x1, y1 = _bounds(shapes, meshes, spawn) or (x0, y0, x1, y1)
    num_tri = sum(len(m.faces) for m in meshes)
    summary = f"{path}: {len(shapes)} primitive(s), {len(meshes)} mesh(es) of {num_tri} triangle(s)"
    x0, y0, x1, y1 = x0 - PAD_M, y0 - PAD_M, x1 + PAD_M, y1 + PAD_M  # spawn poses at the edge lie inside
    size = (x1 - x0, y1 - y0)
    return WorldSpec(path.stem, path, digest, description, 0.005, size, tuple(shapes), (),
                     tuple((float(x), float(y), float(t)) for x, y, t in spawn), None, Lidar(), Noise(),
                     evolve=imported_evolve(), evolve_origin=IMPORTED_ORIGIN,
                     meshes=tuple(meshes), center_m=((x0 + x1) / 2, (y0 + y1) / 2), parts=tuple([summary, *parts]),
                     warnings=tuple(warnings), notes=tuple(notes))


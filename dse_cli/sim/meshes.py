"""Triangle meshes of imported worlds, read and built with trimesh (pycollada reads COLLADA .dae):
mesh files with a scale and a pose, primitives that stand tilted, and the 2-D slice of meshes at
the lidar's height (the line segments the analytic lidar and the world pictures use).

Mesh files are sized as Gazebo sizes them. A Collada file's ``<asset><unit meter="…">`` scales the
whole mesh (node transforms included) as Gazebo classic's ColladaLoader does (``mesh->Scale(meter)``
after loading the scene; gazebo/common/ColladaLoader.cc), and the SDF ``<scale>`` comes on top;
``<up_axis>`` is ignored, as both Gazebo classic's and gz-common's loaders ignore it (ROBOTIS'
turtlebot3_world meshes say Y_UP over Z-up data and stand upright in Gazebo). STL and OBJ files
carry no unit: their numbers are metres, as in Gazebo. Vertices must be finite, and the meshes of
a world must fit what PyBullet holds in one triangle-mesh shape (MAX_VERTICES, MAX_TRIANGLES).
"""

from __future__ import annotations

import contextlib
import logging
import math
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from ..errors import WorldError
from .worldmodel import Mesh

MAX_MESH_BYTES = 256 * 2**20  # a mesh file larger than this is refused before it is read
# PyBullet's createCollisionShape fails past these (measured with pybullet 3.2.7: 131072 vertices and
# 524288 indices are its B3_MAX_NUM_VERTICES / B3_MAX_NUM_INDICES): all meshes of a world are one shape
MAX_VERTICES = 131072
MAX_TRIANGLES = 524288 // 3
FLOOR_M = 0.005  # geometry whose top lies at or below this height is the floor, not an obstacle
CIRCLE_SECTIONS = 64  # facets of a tilted cylinder's mesh


@contextlib.contextmanager
def _quiet_trimesh() -> Iterator[None]:
    """trimesh logs (with tracebacks) when optional helpers such as scipy are missing: not our user's news."""
    log = logging.getLogger("trimesh")
    before = log.disabled
    log.disabled = True
    try:
        yield
    finally:
        log.disabled = before


def _mesh(name: str, tm, transform: np.ndarray) -> Mesh:
    v = np.asarray(tm.vertices, dtype=float)
    v = v @ transform[:3, :3].T + transform[:3, 3]
    return Mesh(name, v, np.asarray(tm.faces, dtype=np.int64).reshape(-1, 3))


def collada_unit(path: Path, where: str) -> float:
    """The metres per unit of a Collada file's <asset><unit meter="…">; 1 when it gives none."""
    from .sdfframes import read_xml

    root, _ = read_xml(path, "Collada")

    def local(el: Any) -> str:
        return str(el.tag).rsplit("}", 1)[-1]

    units = [u for a in root if local(a) == "asset" for u in a if local(u) == "unit"]  # <COLLADA><asset><unit>
    for el in units[:1]:
        if el.get("meter") is not None:
            try:
                meter = float(el.get("meter") or "")
            except ValueError:
                meter = math.nan
            if not (math.isfinite(meter) and meter > 0):
                raise WorldError(f"{where}: mesh {path.name}: <unit meter=\"{el.get('meter')}\"> is not a "
                                 "number > 0")
            return meter
    return 1.0


def load_mesh_file(path: Path, scale: Sequence[float], transform: np.ndarray, name: str,
                   where: str) -> tuple[Mesh, list[str]]:
    """A .dae, .stl or .obj file, in metres (a Collada <unit> applied), scaled by `scale` in its own
    frame, then placed by `transform` (4 x 4); and a line saying what its unit did, if anything."""
    import trimesh

    if path.suffix.lower() not in (".dae", ".stl", ".obj"):
        raise WorldError(f"{where}: mesh {path.name}: only .dae, .stl and .obj meshes are supported")
    if path.stat().st_size > MAX_MESH_BYTES:
        raise WorldError(f"{where}: mesh {path.name}: {path.stat().st_size} bytes; dse reads mesh files up to "
                         f"{MAX_MESH_BYTES // 2**20} MB (simplify it, e.g. with Blender's Decimate modifier)")
    notes = []
    unit = collada_unit(path, where) if path.suffix.lower() == ".dae" else 1.0
    if unit != 1.0:
        notes.append(f"{where}: mesh {path.name}: Collada unit {unit:g} m, applied as Gazebo applies it")
    try:
        with _quiet_trimesh():
            tm = trimesh.load(str(path), force="mesh", process=False)  # processing drops NaN vertices unseen
    except Exception as exc:  # trimesh and pycollada raise many kinds for a broken file
        raise WorldError(f"{where}: mesh {path}: cannot be read: {type(exc).__name__}: {exc}") from None
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise WorldError(f"{where}: mesh {path}: holds no triangles")
    if not np.isfinite(np.asarray(tm.vertices)).all():
        raise WorldError(f"{where}: mesh {path}: has vertices that are not finite numbers (NaN or inf); "
                         "fix or re-export the mesh")
    with _quiet_trimesh():
        tm.process()  # what trimesh.load does by default: merge duplicate vertices
    if len(tm.faces) > MAX_TRIANGLES or len(tm.vertices) > MAX_VERTICES:
        raise WorldError(too_big(f"{where}: mesh {path.name}", len(tm.vertices), len(tm.faces)))
    s = np.diag([*(unit * k for k in scale), 1.0])
    return _mesh(name, tm, transform @ s), notes


def too_big(what: str, num_vertices: int, num_triangles: int) -> str:
    return (f"{what}: {num_triangles} triangles on {num_vertices} vertices; PyBullet holds at most "
            f"{MAX_TRIANGLES} triangles on {MAX_VERTICES} vertices in a world's meshes; simplify the "
            "mesh (e.g. Blender's Decimate modifier) or drop parts of it")


def primitive_mesh(kind: str, dims: Sequence[float], transform: np.ndarray, name: str) -> Mesh:
    """A box (size x, y, z), cylinder (radius, length), sphere (radius), capsule (radius, length) or
    ellipsoid (radii x, y, z) as a mesh, for shapes the upright primitives cannot express."""
    import trimesh

    if kind == "box":
        tm = trimesh.creation.box(extents=dims)
    elif kind == "cylinder":
        tm = trimesh.creation.cylinder(radius=dims[0], height=dims[1], sections=CIRCLE_SECTIONS)
    elif kind == "capsule":
        tm = trimesh.creation.capsule(height=dims[1], radius=dims[0], count=[CIRCLE_SECTIONS, CIRCLE_SECTIONS])
    else:  # ellipsoid (a sphere is an ellipsoid with equal radii)
        tm = trimesh.creation.icosphere(subdivisions=3)
        tm.vertices = tm.vertices * np.asarray(dims, dtype=float)
    return _mesh(name, tm, transform)


def drop_floor(mesh: Mesh) -> Mesh | None:
    """The mesh without its triangles that lie entirely at floor level; None when nothing is left."""
    top = mesh.vertices[mesh.faces][:, :, 2].max(axis=1)
    keep = top > FLOOR_M
    if keep.all():
        return mesh
    if not keep.any():
        return None
    faces = mesh.faces[keep]
    used, inverse = np.unique(faces, return_inverse=True)
    return Mesh(mesh.name, mesh.vertices[used], inverse.reshape(-1, 3))


def slice_segments(meshes: Sequence[Mesh], z: float) -> np.ndarray:
    """The meshes' cut with the horizontal plane at height z: line segments (k x 4: ax, ay, bx, by)."""
    import trimesh

    parts = []
    with _quiet_trimesh():
        for m in meshes:
            if not m.z0 <= z <= m.z1:
                continue
            tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
            seg = trimesh.intersections.mesh_plane(tm, [0.0, 0.0, 1.0], [0.0, 0.0, z])
            if len(seg):
                parts.append(np.asarray(seg)[:, :, :2].reshape(-1, 4))
    if not parts:
        return np.zeros((0, 4))
    seg = np.concatenate(parts)
    return seg[np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) > 1e-12]


def merged(meshes: Sequence[Mesh]) -> tuple[np.ndarray, np.ndarray]:
    """All meshes as one vertex array and one face array (for one PyBullet triangle-mesh shape)."""
    verts, faces, n = [], [], 0
    for m in meshes:
        verts.append(m.vertices)
        faces.append(m.faces + n)
        n += len(m.vertices)
    return np.concatenate(verts), np.concatenate(faces)

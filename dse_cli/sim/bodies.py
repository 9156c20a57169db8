"""The PyBullet bodies of a world's static geometry: boxes, cylinders and spheres as compound
shapes, meshes as one concave triangle mesh, all in one massless multibody whose frame is the arena's.

PyBullet keeps at most 16 shapes of one ``createCollisionShapeArray`` (the rest are dropped without
a word) and takes at most 127 links per multibody (both measured): the shapes go 16 at a time into
the base and fixed links, the meshes into one more link, and boxes beyond that capacity become
triangles of the mesh link (the same box exactly; only cylinders and spheres need to stay shapes).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..errors import WorldError
from . import quiet_stdout
from .meshes import merged, primitive_mesh
from .worldmodel import Mesh, Shape

with quiet_stdout():
    import pybullet as p

MAX_ARRAY = 16
MAX_LINKS = 127
GEOM = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "sphere": p.GEOM_SPHERE}


def quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def _array(client, shapes: Sequence[Shape], rgba: tuple[float, ...], gui: bool) -> tuple[int, int]:
    types = [GEOM[s.kind] for s in shapes]
    kw = dict(halfExtents=[[s.hx, s.hy, (s.z1 - s.z0) / 2] for s in shapes],
              radii=[s.r for s in shapes], lengths=[s.z1 - s.z0 for s in shapes])
    pos = [[s.x, s.y, (s.z0 + s.z1) / 2] for s in shapes]
    orn = [list(quat(s.yaw)) for s in shapes]
    col = client.createCollisionShapeArray(types, collisionFramePositions=pos, collisionFrameOrientations=orn, **kw)
    vis = -1
    if gui:
        vis = client.createVisualShapeArray(types, visualFramePositions=pos, visualFrameOrientations=orn,
                                            rgbaColors=[list(rgba)] * len(shapes), **kw)
    return col, vis


def _box_mesh(s: Shape) -> Mesh:
    T = np.eye(4)
    T[:3, :3] = [[math.cos(s.yaw), -math.sin(s.yaw), 0.0], [math.sin(s.yaw), math.cos(s.yaw), 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (s.x, s.y, (s.z0 + s.z1) / 2)
    return primitive_mesh("box", [2 * s.hx, 2 * s.hy, s.z1 - s.z0], T, "box")


def static_body(client, shapes: Sequence[Shape], rgba: tuple[float, ...], meshes: Sequence[Mesh] = (),
                gui: bool = False) -> tuple[int, int | None]:
    """The body, and the index of its mesh link (None: it has none)."""
    shapes = list(shapes)
    if len(shapes) <= MAX_ARRAY and not meshes:
        col, vis = _array(client, shapes, rgba, gui) if shapes else (-1, -1)
        return client.createMultiBody(0, col, vis, basePosition=[0, 0, 0]), None
    capacity = MAX_ARRAY * MAX_LINKS  # the base and MAX_LINKS - 1 links of shapes, one link of meshes
    if len(shapes) > capacity:
        shapes.sort(key=lambda s: s.kind == "box")  # cylinders and spheres first (stable: deterministic)
        if shapes[capacity - 1].kind != "box":
            raise WorldError(f"the world has more than {capacity} cylinders and spheres; PyBullet cannot hold them")
        meshes = list(meshes) + [_box_mesh(s) for s in shapes[capacity:]]
        shapes = shapes[:capacity]
    chunks = [_array(client, shapes[i:i + MAX_ARRAY], rgba, gui) for i in range(0, len(shapes), MAX_ARRAY)]
    base_col, base_vis = chunks.pop(0) if chunks else (-1, -1)
    mesh_link = None
    if meshes:
        verts, faces = merged(meshes)
        kw = dict(vertices=verts.tolist(), indices=faces.ravel().tolist())
        col = client.createCollisionShape(p.GEOM_MESH, flags=p.GEOM_FORCE_CONCAVE_TRIMESH, **kw)
        chunks.append((col, client.createVisualShape(p.GEOM_MESH, rgbaColor=list(rgba), **kw) if gui else -1))
        mesh_link = len(chunks) - 1
    n = len(chunks)
    return client.createMultiBody(
        0, base_col, base_vis, basePosition=[0, 0, 0], linkMasses=[0] * n,
        linkCollisionShapeIndices=[c for c, _ in chunks], linkVisualShapeIndices=[v for _, v in chunks],
        linkPositions=[[0, 0, 0]] * n, linkOrientations=[[0, 0, 0, 1]] * n, linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=[0] * n,
        linkJointTypes=[p.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n), mesh_link

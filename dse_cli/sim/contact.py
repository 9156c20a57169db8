"""Contact, compiled: the exact distance from the robot's body to a world's static boxes, cylinders
and spheres, asked by the kinematic drive inside the compiled control cycle (no pause to PyBullet).

The robot is a box (its footprint × HEIGHT_M, standing on the floor), every box and cylinder a
vertical prism and a sphere a ball, so the 3-D distance of two prisms is hypot(planar distance,
vertical gap) (the distance of two products of convex sets), and a ball's is that of its centre
minus its radius. Overlapping bodies get a negative distance: minus the depth of the smallest
translation that separates them (separating axes), as PyBullet's ``getClosestPoints`` reports it.
Results are capped at `margin` (the drive only asks how close something is within that).

PyBullet's own query stays the reference (`World.clearance(..., kind="pybullet")`) and answers
what this one does not model: meshes, moving bodies, other robots (tests/test_contact.py measures
the agreement).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .kinematic import jit
from .robot import BODY_OFFSET_X_M, BOUND_RADIUS_M, HALF, HEIGHT_M
from .worldmodel import Shape

MARGIN_M = 0.1  # the distance a query looks; beyond it a robot is "clear by at least this"
# shape rows: kind, centre x, y, cos yaw, sin yaw, half x, half y, radius, z0, z1
S_KIND, S_X, S_Y, S_C, S_S, S_HX, S_HY, S_R, S_Z0, S_Z1 = range(10)
NS = 10
BOX, CYLINDER, SPHERE = 0, 1, 2
KINDS = {"box": BOX, "cylinder": CYLINDER, "sphere": SPHERE}


def shape_rows(shapes: Sequence[Shape]) -> np.ndarray:
    """A world's static shapes as the rows `clearance` takes."""
    rows = np.zeros((len(shapes), NS))
    for k, s in enumerate(shapes):
        rows[k] = (KINDS[s.kind], s.x, s.y, math.cos(s.yaw), math.sin(s.yaw), s.hx, s.hy, s.r, s.z0, s.z1)
    return rows


@jit
def _point_rect(px: float, py: float, cx: float, cy: float, c: float, s: float, hx: float, hy: float) -> float:
    """Signed distance from a point to a filled rectangle (negative inside: minus the depth)."""
    dx, dy = px - cx, py - cy
    lx, ly = abs(c * dx + s * dy) - hx, abs(c * dy - s * dx) - hy
    if lx <= 0.0 and ly <= 0.0:
        return lx if lx > ly else ly
    ox, oy = (lx if lx > 0.0 else 0.0), (ly if ly > 0.0 else 0.0)
    return math.sqrt(ox * ox + oy * oy)


@jit
def _outside_sq(px: float, py: float, cx: float, cy: float, c: float, s: float, hx: float, hy: float) -> float:
    """Squared distance from a point to a filled rectangle (0 inside)."""
    dx, dy = px - cx, py - cy
    lx, ly = abs(c * dx + s * dy) - hx, abs(c * dy - s * dx) - hy
    ox, oy = (lx if lx > 0.0 else 0.0), (ly if ly > 0.0 else 0.0)
    return ox * ox + oy * oy


@jit
def _rect_rect(ax: float, ay: float, ac: float, as_: float, ahx: float, ahy: float,
               bx: float, by: float, bc: float, bs: float, bhx: float, bhy: float) -> float:
    """Signed distance of two rectangles (centre, cos/sin of yaw, half extents)."""
    # separating axes: each rectangle's two; overlap on all of them means they intersect
    depth = math.inf
    dx, dy = bx - ax, by - ay
    for k in range(4):
        ux, uy = (ac, as_) if k == 0 else (-as_, ac) if k == 1 else (bc, bs) if k == 2 else (-bs, bc)
        ra = ahx * abs(ux * ac + uy * as_) + ahy * abs(-ux * as_ + uy * ac)
        rb = bhx * abs(ux * bc + uy * bs) + bhy * abs(-ux * bs + uy * bc)
        o = ra + rb - abs(dx * ux + dy * uy)
        if o <= 0.0:
            depth = -1.0
            break
        if o < depth:
            depth = o
    if depth > 0.0:
        return -depth
    # apart: the distance of two disjoint convex polygons is that of a corner of one to the other
    d2 = math.inf
    for k in range(4):
        sx, sy = (1.0 if k < 2 else -1.0), (1.0 if k % 2 == 0 else -1.0)
        qx, qy = ax + ac * sx * ahx - as_ * sy * ahy, ay + as_ * sx * ahx + ac * sy * ahy
        d2 = min(d2, _outside_sq(qx, qy, bx, by, bc, bs, bhx, bhy))
        qx, qy = bx + bc * sx * bhx - bs * sy * bhy, by + bs * sx * bhx + bc * sy * bhy
        d2 = min(d2, _outside_sq(qx, qy, ax, ay, ac, as_, ahx, ahy))
    return math.sqrt(d2)


@jit
def _combine(planar: float, gap: float) -> float:
    """Signed distance of two prisms from their planar distance and the gap of their height intervals."""
    if planar > 0.0 and gap > 0.0:
        return math.sqrt(planar * planar + gap * gap)
    return planar if planar > gap else gap  # apart in one only: that; overlapping in both: the smaller depth


@jit
def clearance(shapes: np.ndarray, x: float, y: float, th: float, margin: float) -> float:
    """Distance from the robot at (x, y, th) (axle centre, yaw) to the nearest shape, capped at margin.
    (Elements are read one by one: a row view per shape would cost more than the arithmetic.)"""
    c, s = math.cos(th), math.sin(th)
    rx, ry = x + BODY_OFFSET_X_M * c, y + BODY_OFFSET_X_M * s
    hx, hy = HALF[0], HALF[1]
    d = margin
    for k in range(shapes.shape[0]):
        kind = int(shapes[k, S_KIND])
        cx, cy, r, z0, z1 = shapes[k, S_X], shapes[k, S_Y], shapes[k, S_R], shapes[k, S_Z0], shapes[k, S_Z1]
        if kind == BOX:
            bc, bs, bhx, bhy = shapes[k, S_C], shapes[k, S_S], shapes[k, S_HX], shapes[k, S_HY]
            far = _point_rect(x, y, cx, cy, bc, bs, bhx, bhy)
        else:
            far = math.hypot(cx - x, cy - y) - r
        if far - BOUND_RADIUS_M >= d:  # the robot's bounding circle is this far: a lower bound
            continue
        if kind == BOX:
            dist = _combine(_rect_rect(rx, ry, c, s, hx, hy, cx, cy, bc, bs, bhx, bhy), max(z0 - HEIGHT_M, -z1))
        elif kind == CYLINDER:
            dist = _combine(_point_rect(cx, cy, rx, ry, c, s, hx, hy) - r, max(z0 - HEIGHT_M, -z1))
        else:  # a ball: its centre's distance to the box, less its radius
            zc = (z0 + z1) / 2
            dist = _combine(_point_rect(cx, cy, rx, ry, c, s, hx, hy), max(zc - HEIGHT_M, -zc)) - r
        if dist < d:
            d = dist
    return d

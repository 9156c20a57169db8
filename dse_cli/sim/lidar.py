"""The lidar: a vectorised analytic ray caster over the world's boxes, cylinders, spheres and mesh
slices, and PyBullet's own ``rayTestBatch`` as the reference it is tested against.

Rays lie in the horizontal plane at the sensor's height, start at the sensor, never see the robot's
own body, and are numbered as ROS ``LaserScan``: index 0 straight ahead, counter-clockwise.
Both casters return the true distance to the first hit, ``inf`` when nothing is within range_max;
`finish` applies noise and the LDS convention (below range_min -> 0.0, beyond range_max -> inf).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .kinematic import jit
from .meshes import slice_segments
from .worldmodel import Lidar, Mesh, Shape

Box = tuple[float, float, float, float, float]  # centre x, centre y, yaw, half x, half y
Circle = tuple[float, float, float]  # centre x, centre y, radius


def plane_shapes(shapes: Sequence[Shape], z: float) -> tuple[list[Box], list[Circle]]:
    """The 2-D cuts at height z of the shapes that reach it (a sphere's is a circle of its own radius)."""
    boxes = [(s.x, s.y, s.yaw, s.hx, s.hy) for s in shapes if s.kind == "box" and s.z0 <= z <= s.z1]
    circles = [(s.x, s.y, s.r) for s in shapes if s.kind == "cylinder" and s.z0 <= z <= s.z1]
    circles += [(s.x, s.y, math.sqrt(max(0.0, s.r * s.r - (z - (s.z0 + s.z1) / 2) ** 2)))
                for s in shapes if s.kind == "sphere" and s.z0 <= z <= s.z1]
    return boxes, circles


SPARSE_FROM = 32  # with this many static boxes and circles (or any mesh), the sparse caster below
ANGLE_TOL = 1e-9  # rad: a ray this close outside an item's angle is tried on it too (rounding)
PIECE_M = 0.5  # the sparse caster cuts longer segments into collinear pieces: a long wall's rays are few
CELL_M = 1.0  # the sparse caster's grid: per cell, the items a sensor in it may see


def pieces(seg: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segments (k x 4) cut into collinear pieces no longer than PIECE_M, with their normals (k x 2)."""
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) / PIECE_M)).astype(np.int64)
    idx = np.repeat(np.arange(len(seg)), n)
    j = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    f0, f1 = (j / n[idx])[:, None], ((j + 1) / n[idx])[:, None]
    a, b = seg[idx, :2], seg[idx, 2:]
    return np.hstack([a + (b - a) * f0, np.where(f1 == 1.0, b, a + (b - a) * f1)]), normal[idx]


def box_segments(boxes: Sequence[Box]) -> np.ndarray:
    """The four edges of each box as segments (k x 4: ax, ay, bx, by)."""
    out = []
    for cx, cy, yaw, hx, hy in boxes:
        c, s = math.cos(yaw), math.sin(yaw)
        pts = [(cx + c * dx - s * dy, cy + s * dx + c * dy) for dx, dy in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]
        out += [(*pts[k], *pts[(k + 1) % 4]) for k in range(4)]
    return np.array(out, dtype=float).reshape(-1, 4)


class AnalyticCaster:
    """Exact ray-box (slab), ray-circle and ray-segment intersection for all rays at once.

    A world of a few shapes is cast densely (every ray against every shape). A large one (a map's
    boxes, a lab's primitives, any mesh, sliced at the sensor's height into segments once) is cast
    sparsely: each segment or circle within range is tried only on the rays of the angle it
    subtends from the sensor, so a scan costs what the sensor can see, not what the world holds."""

    def __init__(self, static: Sequence[Shape], lidar: Lidar, z: float, meshes: Sequence[Mesh] = ()):
        a = np.arange(lidar.num_rays) * (2 * math.pi / lidar.num_rays)
        self.ca, self.sa = np.cos(a), np.sin(a)
        self.step = 2 * math.pi / lidar.num_rays
        self.range_max = lidar.range_max_m
        self.boxes, self.circles = plane_shapes(static, z)
        self.segments = slice_segments(meshes, z) if meshes else np.zeros((0, 4))
        self.sparse = bool(meshes) or len(self.boxes) + len(self.circles) >= SPARSE_FROM
        if self.sparse:  # everything static becomes segments and circles of the sparse caster
            edges = box_segments(self.boxes)
            e = edges[:, 2:] - edges[:, :2]  # counter-clockwise edges: (ey, -ex) points out of the box
            g, nrm = pieces(np.concatenate([edges, self.segments]),  # a mesh's cut may be open: no normals
                            np.concatenate([np.column_stack([e[:, 1], -e[:, 0]]), np.zeros((len(self.segments), 2))]))
            self._seg = (g[:, 0], g[:, 1], g[:, 2] - g[:, 0], g[:, 3] - g[:, 1])
            # a sensor behind a box's edge (outside the box) sees another edge of it first, so that
            # edge is skipped; a mesh's segments have no normal (its winding may be anything): all tried
            nx, ny = nrm[:, 0], nrm[:, 1]
            self._seg_mid = ((g[:, 0] + g[:, 2]) / 2, (g[:, 1] + g[:, 3]) / 2,
                             np.hypot(g[:, 2] - g[:, 0], g[:, 3] - g[:, 1]) / 2, nx, ny, nx * g[:, 0] + ny * g[:, 1])
            c = np.array(self.circles, dtype=float).reshape(-1, 3).T
            self._circ = (c[0], c[1], c[2], *np.zeros((3, c.shape[1])))
            self.boxes, self.circles = [], []
        self._cells: dict[tuple[str, int, int], tuple[np.ndarray, ...]] = {}
        self._static = self._box_arrays(self.boxes)
        self._circles = np.array(self.circles, dtype=float).reshape(-1, 3)

    def _candidates(self, key: str, items: tuple[np.ndarray, ...], ox: float, oy: float) -> tuple[np.ndarray, ...]:
        """The indices and `items` arrays (centre x, y, radius, facing nx, ny, c) of the items that can
        lie within range of a sensor anywhere in (ox, oy)'s grid cell: worked out once per cell, so a
        scan looks only at the neighbourhood."""
        cx, cy, rad = items[:3]
        cell = (key, math.floor(ox / CELL_M), math.floor(oy / CELL_M))
        got = self._cells.get(cell)
        if got is None:
            mx, my = (cell[1] + 0.5) * CELL_M, (cell[2] + 0.5) * CELL_M
            reach = self.range_max + CELL_M * math.sqrt(0.5) + 1e-6
            idx = np.flatnonzero(np.hypot(cx - mx, cy - my) - rad <= reach)
            got = self._cells[cell] = (idx, *(a[idx] for a in items))
        return got

    def _rays_of(self, key: str, items: tuple[np.ndarray, ...], ox: float, oy: float,
                 th: float) -> tuple[np.ndarray, np.ndarray]:
        """(item, ray) index pairs: the rays that can hit each item's bounding circle, for the items
        that face the sensor (nx * ox + ny * oy >= c)."""
        n = self.ca.shape[0]
        near, ux, uy, r, nx, ny, c = self._candidates(key, items, ox, oy)
        ux, uy = ux - ox, uy - oy
        d = np.hypot(ux, uy)
        keep = np.flatnonzero((d - r <= self.range_max + 1e-6) & (nx * ox + ny * oy >= c))
        near, ux, uy, d, r = near[keep], ux[keep], uy[keep], d[keep], r[keep]
        with np.errstate(divide="ignore", invalid="ignore"):
            half = np.where(d > r, np.arcsin(np.minimum(r / d, 1.0)), math.pi)
        phi = np.arctan2(uy, ux) - th
        k0 = np.ceil((phi - half - ANGLE_TOL) / self.step).astype(np.int64)
        count = np.minimum(np.floor((phi + half + ANGLE_TOL) / self.step).astype(np.int64) - k0 + 1, n)
        item = np.repeat(near, count)
        offs = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
        return item, (np.repeat(k0, count) + offs) % n

    def _cast_sparse(self, ox: float, oy: float, th: float, dx: np.ndarray, dy: np.ndarray,
                     best: np.ndarray) -> None:
        ax, ay, ex, ey = self._seg
        i, k = self._rays_of("seg", self._seg_mid, ox, oy, th) if len(ax) else ((), ())
        if len(i):
            qx, qy, ex, ey, rx, ry = ax[i] - ox, ay[i] - oy, ex[i], ey[i], dx[k], dy[k]
            den = rx * ey - ry * ex
            t = (qx * ey - qy * ex) / den
            u = (qx * ry - qy * rx) / den
            np.minimum.at(best, k, np.where((t >= 0) & (u >= 0) & (u <= 1), t, np.inf))
        qx_, qy_, r = self._circ[:3]
        i, k = self._rays_of("circle", self._circ, ox, oy, th) if len(r) else ((), ())
        if len(i):
            mx, my, rr, rx, ry = ox - qx_[i], oy - qy_[i], r[i], dx[k], dy[k]
            proj = mx * rx + my * ry
            cc = mx * mx + my * my - rr * rr
            disc = proj * proj - cc
            t = -proj - np.sqrt(disc)
            np.minimum.at(best, k, np.where(disc >= 0, np.where(cc <= 0, 0.0, np.where(t >= 0, t, np.inf)), np.inf))

    @staticmethod
    def _box_arrays(boxes: Sequence[Box]) -> np.ndarray:
        """Boxes as rows (centre x, y, cos yaw, sin yaw, half x, half y), what cast_dense takes."""
        b = np.array(boxes, dtype=float).reshape(-1, 5)
        return np.column_stack([b[:, 0], b[:, 1], np.cos(b[:, 2]), np.sin(b[:, 2]), b[:, 3], b[:, 4]])

    def cast(self, ox: float, oy: float, th: float, boxes: Sequence[Box] = (),
             circles: Sequence[Circle] = ()) -> np.ndarray:
        dx, dy = np.empty(self.ca.shape), np.empty(self.ca.shape)
        best = np.full(dx.shape, np.inf)
        ray_directions(self.ca, self.sa, th, dx, dy)
        cast_dense(ox, oy, dx, dy, self._static, self._circles, best)
        if boxes or circles:
            cast_dense(ox, oy, dx, dy, self._box_arrays(boxes), np.array(circles, dtype=float).reshape(-1, 3), best)
        if self.sparse:
            with np.errstate(divide="ignore", invalid="ignore"):
                self._cast_sparse(ox, oy, th, dx, dy, best)
        best[best > self.range_max] = np.inf
        return best


@jit
def ray_directions(ca: np.ndarray, sa: np.ndarray, th: float, dx: np.ndarray, dy: np.ndarray) -> None:
    """World-frame ray directions of a sensor heading th (ca, sa: cos, sin of the rays' own angles)."""
    ct, st = math.cos(th), math.sin(th)
    for j in range(ca.shape[0]):
        dx[j] = ca[j] * ct - sa[j] * st
        dy[j] = sa[j] * ct + ca[j] * st


@jit
# complexity over 10: compiled ray caster: one flat loop over shapes (a call per ray costs)
def cast_dense(ox: float, oy: float, dx: np.ndarray, dy: np.ndarray, boxes: np.ndarray, circles: np.ndarray,  # noqa: C901
               best: np.ndarray) -> None:
    """Lower best (per ray) to the distance of the first hit on each box (slab method; rows from
    _box_arrays) and circle (rows x, y, r), every ray against every shape. A ray parallel to a box's
    side gives 0 · inf = NaN in the slab arithmetic: such a slab is missed, as IEEE min/max make it."""
    n = dx.shape[0]
    inv_x, inv_y = np.empty(n), np.empty(n)  # the rays' inverse directions in a box's frame
    for b in range(boxes.shape[0]):
        cx, cy, c, s, hx, hy = boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3], boxes[b, 4], boxes[b, 5]
        px, py = ox - cx, oy - cy
        lx, ly = c * px + s * py, c * py - s * px  # origin in the box's frame
        if b == 0 or c != boxes[b - 1, 2] or s != boxes[b - 1, 3]:  # else the previous box's (walls share a yaw)
            for j in range(n):
                inv_x[j], inv_y[j] = 1.0 / (c * dx[j] + s * dy[j]), 1.0 / (c * dy[j] - s * dx[j])
        for j in range(n):
            ix, iy = inv_x[j], inv_y[j]
            t1, t2 = (-hx - lx) * ix, (hx - lx) * ix
            t3, t4 = (-hy - ly) * iy, (hy - ly) * iy
            if math.isnan(t1) or math.isnan(t2) or math.isnan(t3) or math.isnan(t4):
                continue
            tn = max(min(t1, t2), min(t3, t4))
            tf = min(max(t1, t2), max(t3, t4))
            if tn <= tf and tf >= 0:
                t = tn if tn > 0.0 else 0.0
                if t < best[j]:
                    best[j] = t
    for q in range(circles.shape[0]):
        mx, my, r = ox - circles[q, 0], oy - circles[q, 1], circles[q, 2]
        cc = mx * mx + my * my - r * r
        for j in range(dx.shape[0]):
            proj = mx * dx[j] + my * dy[j]
            disc = proj * proj - cc
            if disc >= 0:
                t = 0.0 if cc <= 0 else -proj - math.sqrt(disc)
                if t >= 0 and t < best[j]:
                    best[j] = t


def pybullet_cast(client, ox: float, oy: float, z: float, th: float, lidar: Lidar, mask: int) -> np.ndarray:
    """The same scan through PyBullet's rayTestBatch (hits bodies whose collision group & mask)."""
    a = th + np.arange(lidar.num_rays) * (2 * math.pi / lidar.num_rays)
    start = np.column_stack([np.full(a.shape, ox), np.full(a.shape, oy), np.full(a.shape, z)])
    end = start + lidar.range_max_m * np.column_stack([np.cos(a), np.sin(a), np.zeros(a.shape)])
    hits = client.rayTestBatch(start.tolist(), end.tolist(), numThreads=1, collisionFilterMask=mask)
    return np.array([h[2] * lidar.range_max_m if h[0] >= 0 else np.inf for h in hits])


def finish(raw: np.ndarray, lidar: Lidar, sigma: float, rng: np.random.Generator | None) -> np.ndarray:
    """Noise on valid returns, then the LDS convention: too close -> 0.0, nothing in range -> inf."""
    out = np.empty(raw.shape)
    noise = rng.normal(0.0, sigma, raw.shape) if sigma > 0 and rng is not None else raw[:0]
    finish_into(raw, noise, lidar.range_min_m, lidar.range_max_m, out)
    return out


@jit
def finish_into(raw: np.ndarray, noise: np.ndarray, range_min: float, range_max: float, out: np.ndarray) -> None:
    """finish() into out; noise: one value per ray, or none."""
    for j in range(raw.shape[0]):
        r = raw[j] + noise[j] if noise.shape[0] else raw[j]
        out[j] = 0.0 if r < range_min else (np.inf if r > range_max else r)


@jit
def normal_into(rng: np.random.Generator, sigma: float, out: np.ndarray) -> None:
    """out[:, :] = rng.normal(0.0, sigma, out.shape) for a 2-D `out` (any strides), bit for bit, leaving
    rng where NumPy would: Numba's Generator runs NumPy's own algorithm, compiled twice as fast."""
    for a in range(out.shape[0]):
        for b in range(out.shape[1]):
            out[a, b] = rng.normal(0.0, sigma)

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

from .meshes import slice_segments
from .worldspec import Lidar, Mesh, Shape

Box = tuple[float, float, float, float, float]  # centre x, centre y, yaw, half x, half y
Circle = tuple[float, float, float]  # centre x, centre y, radius


def plane_shapes(shapes: Sequence[Shape], z: float) -> tuple[list[Box], list[Circle]]:
    """The 2-D cuts at height z of the shapes that reach it (a sphere's is a circle of its own radius)."""
    boxes = [(s.x, s.y, s.yaw, s.hx, s.hy) for s in shapes if s.kind == "box" and s.z0 <= z <= s.z1]
    circles = [(s.x, s.y, s.r) for s in shapes if s.kind == "cylinder" and s.z0 <= z <= s.z1]
    circles += [(s.x, s.y, math.sqrt(max(0.0, s.r * s.r - (z - (s.z0 + s.z1) / 2) ** 2)))
                for s in shapes if s.kind == "sphere" and s.z0 <= z <= s.z1]
    return boxes, circles


CULL_FROM = 32  # with this many static boxes or segments, a scan only looks at those within range


class AnalyticCaster:
    """Exact ray-box (slab), ray-circle and ray-segment intersection for all rays at once. Meshes
    are sliced at the sensor's height into segments once; with many boxes or segments (a map, a
    lab's mesh) each scan first drops those out of range, which changes no result."""

    def __init__(self, static: Sequence[Shape], lidar: Lidar, z: float, meshes: Sequence[Mesh] = ()):
        a = np.arange(lidar.num_rays) * (2 * math.pi / lidar.num_rays)
        self.ca, self.sa = np.cos(a), np.sin(a)
        self.range_max = lidar.range_max_m
        self.boxes, self.circles = plane_shapes(static, z)
        self._static = self._box_arrays(self.boxes)
        b = np.array(self.boxes, dtype=float).reshape(-1, 5)
        self._box_reach = (b[:, 0], b[:, 1], np.hypot(b[:, 3], b[:, 4]) + self.range_max + 1e-6)
        self.segments = slice_segments(meshes, z) if meshes else np.zeros((0, 4))
        g = self.segments
        self._seg = (g[:, 0:1], g[:, 1:2], g[:, 2:3] - g[:, 0:1], g[:, 3:4] - g[:, 1:2])
        self._seg_reach = ((g[:, 0] + g[:, 2]) / 2, (g[:, 1] + g[:, 3]) / 2,
                           np.hypot(g[:, 2] - g[:, 0], g[:, 3] - g[:, 1]) / 2 + self.range_max + 1e-6)

    @staticmethod
    def _near(ox: float, oy: float, reach: tuple[np.ndarray, ...]) -> np.ndarray | None:
        """Indices of the items whose bounding circle lies within range of (ox, oy); None: all."""
        cx, cy, r = reach
        if len(cx) < CULL_FROM:
            return None
        return np.flatnonzero((cx - ox) ** 2 + (cy - oy) ** 2 <= r * r)

    def _static_boxes(self, ox: float, oy: float) -> tuple[np.ndarray, ...] | None:
        if not self.boxes:
            return None
        idx = self._near(ox, oy, self._box_reach)
        if idx is None:
            return self._static
        return tuple(a[idx] for a in self._static) if len(idx) else None

    def _segments(self, ox: float, oy: float, dx: np.ndarray, dy: np.ndarray, best: np.ndarray) -> None:
        ax, ay, ex, ey = self._seg
        idx = self._near(ox, oy, self._seg_reach)
        if idx is not None:
            ax, ay, ex, ey = ax[idx], ay[idx], ex[idx], ey[idx]
        if not len(ax):
            return
        qx, qy = ax - ox, ay - oy
        den = dx * ey - dy * ex  # rays x segments
        t = (qx * ey - qy * ex) / den
        u = (qx * dy - qy * dx) / den
        t = np.where((t >= 0) & (u >= 0) & (u <= 1), t, np.inf)
        np.minimum(best, t.min(axis=0), out=best)

    @staticmethod
    def _box_arrays(boxes: Sequence[Box]) -> tuple[np.ndarray, ...]:
        b = np.array(boxes, dtype=float).reshape(-1, 5)
        return (b[:, 0:1], b[:, 1:2], np.cos(b[:, 2:3]), np.sin(b[:, 2:3]), b[:, 3:4], b[:, 4:5])

    def cast(self, ox: float, oy: float, th: float, boxes: Sequence[Box] = (),
             circles: Sequence[Circle] = ()) -> np.ndarray:
        ct, st = math.cos(th), math.sin(th)
        dx = self.ca * ct - self.sa * st  # world-frame ray directions
        dy = self.sa * ct + self.ca * st
        best = np.full(dx.shape, np.inf)
        near = self._static_boxes(ox, oy)
        arrays = [near] if near is not None else []
        if boxes:
            arrays.append(self._box_arrays(boxes))
        with np.errstate(divide="ignore", invalid="ignore"):
            for cx, cy, c, s, hx, hy in arrays:
                px, py = ox - cx, oy - cy
                lx, ly = c * px + s * py, c * py - s * px  # origin in each box's frame
                ix, iy = 1.0 / (c * dx + s * dy), 1.0 / (c * dy - s * dx)
                t1, t2 = (-hx - lx) * ix, (hx - lx) * ix
                t3, t4 = (-hy - ly) * iy, (hy - ly) * iy
                tn = np.maximum(np.minimum(t1, t2), np.minimum(t3, t4))
                tf = np.minimum(np.maximum(t1, t2), np.maximum(t3, t4))
                t = np.where((tn <= tf) & (tf >= 0), np.maximum(tn, 0.0), np.inf)
                np.minimum(best, t.min(axis=0), out=best)
            for qx, qy, r in list(self.circles) + list(circles):
                mx, my = ox - qx, oy - qy
                proj = mx * dx + my * dy
                cc = mx * mx + my * my - r * r
                disc = proj * proj - cc
                t = -proj - np.sqrt(disc)
                t = np.where(disc >= 0, np.where(cc <= 0, 0.0, np.where(t >= 0, t, np.inf)), np.inf)
                np.minimum(best, t, out=best)
            if len(self.segments):
                self._segments(ox, oy, dx, dy, best)
        best[best > self.range_max] = np.inf
        return best


def pybullet_cast(client, ox: float, oy: float, z: float, th: float, lidar: Lidar, mask: int) -> np.ndarray:
    """The same scan through PyBullet's rayTestBatch (hits bodies whose collision group & mask)."""
    a = th + np.arange(lidar.num_rays) * (2 * math.pi / lidar.num_rays)
    start = np.column_stack([np.full(a.shape, ox), np.full(a.shape, oy), np.full(a.shape, z)])
    end = start + lidar.range_max_m * np.column_stack([np.cos(a), np.sin(a), np.zeros(a.shape)])
    hits = client.rayTestBatch(start.tolist(), end.tolist(), numThreads=1, collisionFilterMask=mask)
    return np.array([h[2] * lidar.range_max_m if h[0] >= 0 else np.inf for h in hits])


def finish(raw: np.ndarray, lidar: Lidar, sigma: float, rng: np.random.Generator | None) -> np.ndarray:
    """Noise on valid returns, then the LDS convention: too close -> 0.0, nothing in range -> inf."""
    r = raw + rng.normal(0.0, sigma, raw.shape) if sigma > 0 and rng is not None else raw.copy()
    r[r < lidar.range_min_m] = 0.0
    r[r > lidar.range_max_m] = np.inf
    return r

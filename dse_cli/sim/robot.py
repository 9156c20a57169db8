"""The TurtleBot3 burger: dimensions, limits, its PyBullet body and its kinematics.

The robot is a kinematic differential-drive base: each physics step moves it along the exact arc of
its wheel speeds, and a PyBullet contact query (``getClosestPoints``) rejects any step that would
push it into an obstacle, so it never passes through a wall. Measured against wheel dynamics this
is several times faster and matches commanded motion exactly (../shared/reference, tools/bench.py).
"""

from __future__ import annotations

import math

WHEEL_RADIUS_M = 0.033
WHEEL_SEPARATION_M = 0.160
FOOTPRINT_M = (0.138, 0.178)  # length (x) by width (y), wheels included
HEIGHT_M = 0.192
BODY_OFFSET_X_M = -0.032  # the footprint's centre lies behind the wheel axle (base_link)
LIDAR_OFFSET_M = (-0.032, 0.0, 0.172)  # base_scan relative to the axle centre on the floor
MAX_LINEAR_MPS = 0.22
MAX_ANGULAR_RPS = 2.84
HALF = (FOOTPRINT_M[0] / 2, FOOTPRINT_M[1] / 2)
# every point of the body lies within this distance of the axle centre
BOUND_RADIUS_M = math.hypot(-BODY_OFFSET_X_M + HALF[0], HALF[1])
# no point of a robot moves faster than this (linear limit plus rotation of the farthest corner)
MAX_POINT_SPEED_MPS = MAX_LINEAR_MPS + MAX_ANGULAR_RPS * BOUND_RADIUS_M


def clamp_command(v: float, w: float) -> tuple[float, float]:
    """Clamp a (linear m/s, angular rad/s) command to the burger's limits."""
    return (max(-MAX_LINEAR_MPS, min(MAX_LINEAR_MPS, v)), max(-MAX_ANGULAR_RPS, min(MAX_ANGULAR_RPS, w)))


def wheel_speeds(v: float, w: float) -> tuple[float, float]:
    """Left and right wheel rim speeds (m/s) for a body command."""
    half = WHEEL_SEPARATION_M / 2
    return v - w * half, v + w * half


def body_speeds(left: float, right: float) -> tuple[float, float]:
    return (left + right) / 2, (right - left) / WHEEL_SEPARATION_M


def arc(x: float, y: float, th: float, v: float, w: float, dt: float) -> tuple[float, float, float]:
    """The pose after driving (v, w) for dt seconds from (x, y, th): the exact arc."""
    if abs(w) < 1e-12:
        return x + v * dt * math.cos(th), y + v * dt * math.sin(th), th
    th2 = th + w * dt
    r = v / w
    return x + r * (math.sin(th2) - math.sin(th)), y - r * (math.cos(th2) - math.cos(th)), th2


def footprint_box(x: float, y: float, th: float) -> tuple[float, float, float, float, float]:
    """(centre x, centre y, yaw, half x, half y) of the body's footprint, as the lidar sees it."""
    return (x + BODY_OFFSET_X_M * math.cos(th), y + BODY_OFFSET_X_M * math.sin(th), th, HALF[0], HALF[1])


def create_body(client, collision_group: int, mask: int, rgba=(0.2, 0.2, 0.2, 1.0)) -> int:
    """A PyBullet body of the burger's outline (a box of its footprint and height), massless."""
    import pybullet as p

    half = [HALF[0], HALF[1], HEIGHT_M / 2]
    frame = [BODY_OFFSET_X_M, 0.0, HEIGHT_M / 2]
    col = client.createCollisionShape(p.GEOM_BOX, halfExtents=half, collisionFramePosition=frame)
    vis = client.createVisualShape(p.GEOM_BOX, halfExtents=half, visualFramePosition=frame, rgbaColor=rgba)
    body = client.createMultiBody(0, col, vis, basePosition=[0, 0, 0])
    client.setCollisionFilterGroupMask(body, -1, collision_group, mask)
    return body

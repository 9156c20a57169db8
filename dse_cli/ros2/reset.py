"""Putting a robot back between two evaluations: manual, drive_back or none.

- ``manual``: say what to do and wait for Enter on the terminal, or an empty message
  (std_msgs/Empty) on ``<ns>/dse_ready`` (``ros2 topic pub --once /tb3_0/dse_ready std_msgs/msg/Empty``).
- ``drive_back``: drive back to the pose of the first evaluation's start on odometry, slowly
  (DRIVE_BACK_MPS), turning on the spot first, stopping for anything closer than STOP_M ahead.
- ``none``: the next evaluation starts where the last one ended.
"""

from __future__ import annotations

import math
import select
import sys
import time
from typing import Callable

from . import messages as M
from .transport import Ros2Error

DRIVE_BACK_MPS = 0.08
TURN_RPS = 0.6
STOP_M = 0.25
POS_TOL_M = 0.05
YAW_TOL_RAD = 0.1
PERIOD_S = 0.05


def manual(link, notify: Callable[[str], None]) -> None:
    ready = link.node.ros_name("dse_ready")
    link.ready.take()  # an old "ready" does not count: dropped before the prompt, so none said after it is
    notify(f"{link.target.name}: put the robot back at its start pose, then press Enter (or publish "
           f"std_msgs/msg/Empty on {ready})")
    terminal = sys.stdin is not None and not sys.stdin.closed
    while True:
        if not terminal:  # no input to read (or it ended): only dse_ready can say it, waited for on DDS
            if link.node.wait_sample(link.ready, 0.5) is not None:
                return
            continue
        if link.ready.take():
            return
        if select.select([sys.stdin], [], [], 0.1)[0]:
            if sys.stdin.readline():
                return
            terminal = False


def _pose(odom: M.Odometry) -> tuple[float, float, float]:
    p = odom.pose.pose.position
    return p.x, p.y, M.yaw_of(odom.pose.pose.orientation)


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def drive_back(link, start: tuple[float, float, float], timeout_s: float, notify: Callable[[str], None]) -> None:
    """Back to `start` (an odometry pose); a Ros2Error when blocked or out of time (reset by hand)."""
    notify(f"{link.target.name}: driving back to the start pose on odometry")
    odom = link.node.wait_sample(link.odom, link.target.discovery_timeout_s)
    front = math.inf
    t_end = time.monotonic() + timeout_s
    try:
        while True:
            fresh = link.latest(link.odom)
            odom = fresh if fresh is not None else odom
            scan = link.latest(link.scan)
            if scan is not None:
                r = M.ranges_of(scan, link.target.zero_range)
                ahead = r[list(range(-15, 16))]
                front = float(min(v for v in ahead if v > 0.0) if any(v > 0.0 for v in ahead) else math.inf)
            if odom is None:
                raise Ros2Error(f"{link.target.name}: drive_back has no odometry; reset the robot by hand")
            x, y, yaw = _pose(odom)
            dx, dy = start[0] - x, start[1] - y
            dist = math.hypot(dx, dy)
            if dist > POS_TOL_M:
                err = wrap(math.atan2(dy, dx) - yaw)
                v = DRIVE_BACK_MPS if abs(err) < 0.2 else 0.0
                if v and front < STOP_M:
                    raise Ros2Error(f"{link.target.name}: drive_back stopped: an obstacle {front:.2f} m ahead; "
                                    "reset the robot by hand")
                w = max(-TURN_RPS, min(TURN_RPS, 2.0 * err))
            else:
                err = wrap(start[2] - yaw)
                if abs(err) < YAW_TOL_RAD:
                    return
                v, w = 0.0, max(-TURN_RPS, min(TURN_RPS, 2.0 * err))
            if time.monotonic() > t_end:
                raise Ros2Error(f"{link.target.name}: drive_back did not reach the start within {timeout_s:g} s; "
                                "reset the robot by hand")
            link.send(v, w)
            time.sleep(PERIOD_S)
    finally:
        link.stop()

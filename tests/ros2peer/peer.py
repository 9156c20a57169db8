"""A real ROS 2 node (rclpy with Fast DDS, from the ros-<distro>-rclpy pip wheels) as dse's test peer.

It runs in the ROS 2 virtual environment the Makefile builds (`.venv-ros2/<distro>/bin/python`), never
imports dse, and keeps Fast DDS on 127.0.0.1 through tests/ros2peer/fastdds_loopback.xml (the test
sets FASTDDS_DEFAULT_PROFILES_FILE / FASTRTPS_DEFAULT_PROFILES_FILE and ROS_DOMAIN_ID). Modes:

- ``drive NS``: a controller of a TurtleBot3 (here `dse serve-ros2`): drives straight ahead at
  --speed until the scan's front is nearer than --stop-m, then sends zero; measures the rates, frames
  and QoS of what the robot publishes; a *reliable* scan subscriber checks that the scan is
  best-effort (as the LDS driver publishes it: a reliable reader is refused). With --after-stop-s it
  ends that long after the robot stopped, rather than at --duration-s.
- ``robot NS``: a fake TurtleBot3 in a 4 x 3 m walled room (the shape of dse's arena_empty): scan
  (360 beams, 5 Hz, best-effort, frame base_scan), odom (30 Hz, reliable, odom -> base_footprint),
  obeys cmd_vel (reliable; Twist or, with --stamped, TwistStamped) and keeps every command it got.
  It prints ``moving`` once a non-zero command arrived.
- ``decode FILE``: deserializes the raw CDR bytes listed in FILE (JSON: [[ros type, hex], ...]) with
  this distro's own type support and prints the messages' fields as JSON.

Each mode prints ``ready`` when its node is up, and writes its report (JSON) to --report at the end
(--duration-s, SIGTERM or SIGINT).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time

import rclpy
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
ROOM = (-2.0, 2.0, -1.5, 1.5)  # x_min, x_max, y_min, y_max of the fake robot's room (m)
LIDAR_X = -0.032  # the LDS-01 sits 3.2 cm behind the burger's centre


STOPPED: list[int] = []  # the signals that asked this peer to end


def on_signal(signum, frame):
    # a flag the spin loop reads, not an exception: raised from a handler, one can land in a __del__ (rclpy's
    # Future), where Python ignores it, and the peer spun on until it was killed (seen with two busy loops)
    STOPPED.append(signum)


def stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def drive(node, args) -> dict:
    topic = (args.namespace.rstrip("/") + "/") if args.namespace not in ("", "/") else "/"
    cmd_type = TwistStamped if args.stamped else Twist
    cmd_qos = RELIABLE if args.cmd_qos == "reliable" else qos_profile_sensor_data
    pub = node.create_publisher(cmd_type, topic + "cmd_vel", cmd_qos)
    got = {"scan_t": [], "odom_t": [], "clock": 0, "scan_frames": set(), "odom_frames": set(), "beams": set(),
           "odom_first": None, "odom_last": None, "front_min": math.inf, "stop_t": None, "reliable_scans": 0,
           "reliable_refused": 0, "sim_ahead_s": 0.0, "odom_zero": None}
    front = [math.inf]

    def on_scan(msg):
        got["scan_t"].append(time.monotonic())
        got["scan_frames"].add(msg.header.frame_id)
        got["beams"].add(len(msg.ranges))
        n = len(msg.ranges)
        ahead = [msg.ranges[i % n] for i in range(-15, 16)]  # index 0 straight ahead, 1 degree apart
        valid = [r for r in ahead if msg.range_min <= r <= msg.range_max]
        front[0] = min(valid) if valid else math.inf
        got["front_min"] = min(got["front_min"], front[0])

    def on_odom(msg):
        got["odom_t"].append(time.monotonic())
        got["odom_frames"].add((msg.header.frame_id, msg.child_frame_id))
        p = msg.pose.pose.position
        # how far the robot's (simulated) stamps ran ahead of this wall clock since the first odometry
        now, stamp = time.monotonic(), stamp_s(msg)
        got["odom_zero"] = got["odom_zero"] or (now, stamp)
        got["sim_ahead_s"] = max(got["sim_ahead_s"], (stamp - got["odom_zero"][1]) - (now - got["odom_zero"][0]))
        got["odom_first"] = got["odom_first"] or (p.x, p.y)
        got["odom_last"] = (p.x, p.y)

    def on_clock(msg):
        got["clock"] += 1

    def refused(event):
        got["reliable_refused"] += 1

    from rclpy.event_handler import SubscriptionEventCallbacks

    node.create_subscription(LaserScan, topic + "scan", on_scan, qos_profile_sensor_data)
    node.create_subscription(LaserScan, topic + "scan", lambda m: got.__setitem__("reliable_scans",
                                                                                  got["reliable_scans"] + 1),
                             RELIABLE, event_callbacks=SubscriptionEventCallbacks(incompatible_qos=refused))
    node.create_subscription(Odometry, topic + "odom", on_odom, RELIABLE)
    node.create_subscription(Clock, "/clock", on_clock, QoSProfile(depth=10))

    def tick():
        if not got["scan_t"]:
            return
        v = args.speed if front[0] > args.stop_m else 0.0
        if v == 0.0 and got["stop_t"] is None:
            got["stop_t"] = time.monotonic()
        tw = Twist()
        tw.linear.x = v
        if args.stamped:
            msg = TwistStamped()
            msg.header.frame_id = "base_link"
            msg.twist = tw
            pub.publish(msg)
        else:
            pub.publish(tw)

    node.create_timer(0.1, tick)
    # with --after-stop-s, the run ends that long after the robot stopped (an event), --duration-s at the latest
    spin(node, args.duration_s, lambda: args.after_stop_s > 0 and got["stop_t"] is not None
         and time.monotonic() - got["stop_t"] >= args.after_stop_s)
    names = sorted(graph(node))
    t = got["scan_t"]
    return {"scans": len(t), "scan_hz": rate(t), "odoms": len(got["odom_t"]), "odom_hz": rate(got["odom_t"]),
            "clock": got["clock"], "scan_frames": sorted(got["scan_frames"]), "beams": sorted(got["beams"]),
            "odom_frames": sorted(got["odom_frames"]), "odom_first": got["odom_first"],
            "odom_last": got["odom_last"], "front_min": got["front_min"], "stopped": got["stop_t"] is not None,
            "reliable_scans": got["reliable_scans"], "reliable_refused": got["reliable_refused"], "nodes": names,
            "sim_ahead_s": got["sim_ahead_s"]}


def graph(node) -> set[str]:
    """The full names of the nodes in the ROS graph, as `ros2 node list` shows them."""
    return {f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()}


def rate(t: list[float]) -> float:
    """Messages per second over the second half of the run (after discovery has settled)."""
    if len(t) < 4:
        return 0.0
    half = t[len(t) // 2:]
    return (len(half) - 1) / (half[-1] - half[0]) if half[-1] > half[0] else 0.0


def room_ranges(x: float, y: float, th: float, n: int = 360) -> list[float]:
    """Ray lengths from the lidar at pose (x, y, th) to the walls of ROOM, index 0 ahead, CCW."""
    x0, x1, y0, y1 = ROOM
    out = []
    for i in range(n):
        a = th + 2 * math.pi * i / n
        c, s = math.cos(a), math.sin(a)
        ts = [t for t in ((x1 - x) / c if c > 1e-9 else math.inf, (x0 - x) / c if c < -1e-9 else math.inf,
                          (y1 - y) / s if s > 1e-9 else math.inf, (y0 - y) / s if s < -1e-9 else math.inf)]
        r = min(ts)
        out.append(float(r) if 0.12 <= r <= 3.5 else math.inf)
    return out


def robot(node, args) -> dict:
    topic = (args.namespace.rstrip("/") + "/") if args.namespace not in ("", "/") else "/"
    scan_pub = node.create_publisher(LaserScan, topic + "scan", qos_profile_sensor_data)
    odom_pub = node.create_publisher(Odometry, topic + "odom", RELIABLE)
    pose = [-1.0, 1.0, 0.0]  # arena_empty's first spawn pose; odometry starts at (0, 0, 0) there
    start = tuple(pose)
    cmd = [0.0, 0.0]
    got: list[tuple[float, float, float]] = []
    moving = [False]

    def on_cmd(msg):
        t = msg.twist if args.stamped else msg
        cmd[:] = [t.linear.x, t.angular.z]
        got.append((time.monotonic(), t.linear.x, t.angular.z))
        if (t.linear.x or t.angular.z) and not moving[0]:
            moving[0] = True
            print("moving", flush=True)

    node.create_subscription(TwistStamped if args.stamped else Twist, topic + "cmd_vel", on_cmd, RELIABLE)
    k = [0]
    dt = 1 / 30

    def tick():
        v, w = cmd
        nx = pose[0] + v * math.cos(pose[2]) * dt
        ny = pose[1] + v * math.sin(pose[2]) * dt
        if ROOM[0] + 0.1 < nx < ROOM[1] - 0.1 and ROOM[2] + 0.1 < ny < ROOM[3] - 0.1:  # a wall stops it
            pose[0], pose[1] = nx, ny
        pose[2] += w * dt
        now = node.get_clock().now().to_msg()
        od = Odometry()
        od.header.stamp, od.header.frame_id, od.child_frame_id = now, "odom", "base_footprint"
        c, s = math.cos(-start[2]), math.sin(-start[2])
        dx, dy = pose[0] - start[0], pose[1] - start[1]
        od.pose.pose.position.x, od.pose.pose.position.y = c * dx - s * dy, s * dx + c * dy
        yaw = pose[2] - start[2]
        od.pose.pose.orientation.z, od.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        od.twist.twist.linear.x, od.twist.twist.angular.z = v, w
        odom_pub.publish(od)
        if k[0] % 6 == 0:  # 5 Hz
            sc = LaserScan()
            sc.header.stamp, sc.header.frame_id = now, "base_scan"
            sc.angle_min, sc.angle_increment = 0.0, 2 * math.pi / 360
            sc.angle_max = 2 * math.pi - sc.angle_increment
            sc.scan_time, sc.range_min, sc.range_max = 0.2, 0.12, 3.5
            sc.ranges = room_ranges(pose[0] + LIDAR_X * math.cos(pose[2]), pose[1] + LIDAR_X * math.sin(pose[2]),
                                    pose[2])
            scan_pub.publish(sc)
        k[0] += 1

    seen: set[str] = set()  # the ROS graph's nodes while it runs (dse's controller among them)
    node.create_timer(dt, tick)
    node.create_timer(0.5, lambda: seen.update(graph(node)))
    spin(node, args.duration_s)
    return {"commands": [[v, w] for _, v, w in got], "times": [t for t, _, _ in got], "nodes": sorted(seen),
            "moved_m": math.hypot(pose[0] - start[0], pose[1] - start[1])}


def decode(args) -> list[dict]:
    import importlib

    from rclpy.serialization import deserialize_message

    out = []
    for ros_type, hexbytes in json.loads(open(args.namespace).read()):
        pkg, _, name = ros_type.split("/")
        cls = getattr(importlib.import_module(f"{pkg}.msg"), name)  # this distro's own generated type
        out.append({"type": ros_type, "msg": as_dict(deserialize_message(bytes.fromhex(hexbytes), cls))})
    return out


def as_dict(msg):
    """A message's fields as plain JSON values (nested messages as dicts, arrays as lists)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: as_dict(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)) or hasattr(msg, "tolist"):
        return [as_dict(v) for v in (msg.tolist() if hasattr(msg, "tolist") else msg)]
    return msg


def spin(node, duration_s: float, done=lambda: False) -> None:
    end = time.monotonic() + duration_s if duration_s > 0 else math.inf
    print("ready", flush=True)
    while time.monotonic() < end and not done() and not STOPPED:
        rclpy.spin_once(node, timeout_sec=0.02)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["drive", "robot", "decode"])
    ap.add_argument("namespace", help="the robot's namespace ('/' for none); for decode, the JSON file")
    ap.add_argument("--duration-s", type=float, default=0.0)
    ap.add_argument("--speed", type=float, default=0.15)
    ap.add_argument("--stop-m", type=float, default=0.35)
    ap.add_argument("--after-stop-s", type=float, default=0.0, help="drive: end this long after the robot stopped")
    ap.add_argument("--stamped", action="store_true")
    ap.add_argument("--cmd-qos", choices=["reliable", "best_effort"], default="reliable")
    ap.add_argument("--report", default="")
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.mode == "decode":
        report = decode(args)
    else:
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # SIGTERM and SIGINT end the run, as above
        node = rclpy.create_node(f"dse_test_{args.mode}")
        try:
            report = drive(node, args) if args.mode == "drive" else robot(node, args)
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    text = json.dumps(report)
    if args.report:
        with open(args.report, "w") as f:
            f.write(text)
    else:
        print(text)
    sys.exit(0)


if __name__ == "__main__":
    main()

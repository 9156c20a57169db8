"""The ROS 2 Humble messages dse speaks, as Cyclone DDS IDL types.

ROS 2 (rmw_cyclonedds_cpp, rmw_fastrtps_cpp) puts message ``pkg/msg/Name`` on the wire as the DDS type
``pkg::msg::dds_::Name_``: a ``final`` struct in plain CDR (XCDR1, encapsulation ``00 01 00 00``
little-endian), its fields in the order of the .msg file. A topic ``/ns/scan`` is the DDS topic
``rt/ns/scan``. Field names and types follow the Humble .msg files (sensor_msgs/LaserScan,
nav_msgs/Odometry, geometry_msgs/Twist and TwistStamped, std_msgs/Header, String and Empty,
builtin_interfaces/Time, rosgraph_msgs/Clock); tests/test_ros2_wire.py checks every byte against
the independent encoder of the ``rosbags`` library, both ways.

A fitness plug-in's ``scan_handler(msg)`` and ``odom_handler(msg)`` receive these very messages on a
ros2 target: ``msg.ranges`` (a numpy array there, as in simulation), ``msg.pose.pose.position`` and
``msg.twist.twist`` are where ROS puts them.
"""

# no `from __future__ import annotations`: cyclonedds reads the field types at run time
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
from cyclonedds.idl.types import array, float32, float64, int32, sequence, uint8, uint32


def dds_name(ros_type: str) -> str:
    """'sensor_msgs/msg/LaserScan' -> 'sensor_msgs::msg::dds_::LaserScan_'."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@final
@dataclass
class Time(IdlStruct, typename=dds_name("builtin_interfaces/msg/Time")):
    sec: int32 = 0
    nanosec: uint32 = 0

    @classmethod
    def of(cls, t_s: float) -> "Time":
        sec = math.floor(t_s)
        return cls(int(sec), min(999_999_999, int(round((t_s - sec) * 1e9))))

    def seconds(self) -> float:
        return self.sec + self.nanosec * 1e-9


@final
@dataclass
class Header(IdlStruct, typename=dds_name("std_msgs/msg/Header")):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@final
@dataclass
class String(IdlStruct, typename=dds_name("std_msgs/msg/String")):
    data: str = ""


@final
@dataclass
class Empty(IdlStruct, typename=dds_name("std_msgs/msg/Empty")):
    structure_needs_at_least_one_member: uint8 = 0  # what ROS 2's IDL gives an empty message


@final
@dataclass
class Clock(IdlStruct, typename=dds_name("rosgraph_msgs/msg/Clock")):
    clock: Time = field(default_factory=Time)


@final
@dataclass
class Vector3(IdlStruct, typename=dds_name("geometry_msgs/msg/Vector3")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@final
@dataclass
class Point(IdlStruct, typename=dds_name("geometry_msgs/msg/Point")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@final
@dataclass
class Quaternion(IdlStruct, typename=dds_name("geometry_msgs/msg/Quaternion")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@final
@dataclass
class Pose(IdlStruct, typename=dds_name("geometry_msgs/msg/Pose")):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@final
@dataclass
class PoseWithCovariance(IdlStruct, typename=dds_name("geometry_msgs/msg/PoseWithCovariance")):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)  # type: ignore


@final
@dataclass
class Twist(IdlStruct, typename=dds_name("geometry_msgs/msg/Twist")):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@final
@dataclass
class TwistStamped(IdlStruct, typename=dds_name("geometry_msgs/msg/TwistStamped")):
    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@final
@dataclass
class TwistWithCovariance(IdlStruct, typename=dds_name("geometry_msgs/msg/TwistWithCovariance")):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)  # type: ignore


@final
@dataclass
class Odometry(IdlStruct, typename=dds_name("nav_msgs/msg/Odometry")):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@final
@dataclass
class LaserScan(IdlStruct, typename=dds_name("sensor_msgs/msg/LaserScan")):
    header: Header = field(default_factory=Header)
    angle_min: float32 = 0.0
    angle_max: float32 = 0.0
    angle_increment: float32 = 0.0
    time_increment: float32 = 0.0
    scan_time: float32 = 0.0
    range_min: float32 = 0.0
    range_max: float32 = 0.0
    ranges: sequence[float32] = field(default_factory=list)  # type: ignore
    intensities: sequence[float32] = field(default_factory=list)  # type: ignore


# rmw's graph information (rmw_dds_common, ROS 2 Iron and later): what each participant says on the DDS
# topic ros_discovery_info about the ROS nodes it holds, so that `ros2 node list` and rclpy show them
@final
@dataclass
class Gid(IdlStruct, typename=dds_name("rmw_dds_common/msg/Gid")):
    data: array[uint8, 16] = field(default_factory=lambda: [0] * 16)  # type: ignore


@final
@dataclass
class NodeEntitiesInfo(IdlStruct, typename=dds_name("rmw_dds_common/msg/NodeEntitiesInfo")):
    node_namespace: str = ""
    node_name: str = ""
    reader_gid_seq: sequence[Gid] = field(default_factory=list)  # type: ignore
    writer_gid_seq: sequence[Gid] = field(default_factory=list)  # type: ignore


@final
@dataclass
class ParticipantEntitiesInfo(IdlStruct, typename=dds_name("rmw_dds_common/msg/ParticipantEntitiesInfo")):
    gid: Gid = field(default_factory=Gid)
    node_entities_info_seq: sequence[NodeEntitiesInfo] = field(default_factory=list)  # type: ignore


# the ROS 2 name of each type (for bags and messages)
ROS_TYPES: dict[type, str] = {
    Time: "builtin_interfaces/msg/Time", Header: "std_msgs/msg/Header", String: "std_msgs/msg/String",
    Empty: "std_msgs/msg/Empty", Clock: "rosgraph_msgs/msg/Clock", Vector3: "geometry_msgs/msg/Vector3",
    Point: "geometry_msgs/msg/Point", Quaternion: "geometry_msgs/msg/Quaternion", Pose: "geometry_msgs/msg/Pose",
    PoseWithCovariance: "geometry_msgs/msg/PoseWithCovariance", Twist: "geometry_msgs/msg/Twist",
    TwistStamped: "geometry_msgs/msg/TwistStamped", TwistWithCovariance: "geometry_msgs/msg/TwistWithCovariance",
    Odometry: "nav_msgs/msg/Odometry", LaserScan: "sensor_msgs/msg/LaserScan",
}


def yaw_of(q: Quaternion) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def twist(v: float, w: float) -> Twist:
    return Twist(Vector3(v, 0.0, 0.0), Vector3(0.0, 0.0, w))


def scan_message(ranges: Any, lidar: Any, stamp: Time) -> LaserScan:
    n = len(ranges)
    return LaserScan(Header(stamp, "base_scan"), 0.0, 2 * math.pi * (1 - 1 / n), 2 * math.pi / n, 0.0,
                       1.0 / lidar.rate_hz, lidar.range_min_m, lidar.range_max_m, ranges.tolist(),
                       [])  # type: ignore[arg-type]


def odom_message(odo: tuple[float, float, float, float, float], stamp: Time) -> Odometry:
    x, y, yaw, v, w = odo
    pose = Pose(Point(x, y, 0.0), Quaternion(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
    return Odometry(Header(stamp, "odom"), "base_footprint", PoseWithCovariance(pose),
                      TwistWithCovariance(twist(v, w)))


def ranges_of(msg: LaserScan, zero_range: str = "near") -> np.ndarray:
    """The scan as dse reads it: index 0 straight ahead, counter-clockwise; NaN as no return, and 0.0 too
    when zero_range is "far"."""
    r = np.asarray(msg.ranges, dtype=float)
    r = np.where(np.isnan(r) | ((r == 0.0) if zero_range == "far" else False), np.inf, r)
    if msg.angle_increment > 0 and msg.angle_min != 0.0:
        r = np.roll(r, round(msg.angle_min / msg.angle_increment))
    return r

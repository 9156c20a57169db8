"""dse's ROS 2 messages against the independent CDR encoder of `rosbags` (ROS 2 Humble types): the
bytes one writes the other reads, field for field, both ways, and both write the same bytes."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from rosbags.typesys import Stores, get_typestore  # noqa: E402

from dse_cli.ros2 import messages as M  # noqa: E402

TS = get_typestore(Stores.ROS2_HUMBLE)


def ros(name: str, **fields):
    return TS.types[name](**fields)


def r_time(sec: int, nanosec: int):
    return ros("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)


def r_header(sec: int, nanosec: int, frame: str):
    return ros("std_msgs/msg/Header", stamp=r_time(sec, nanosec), frame_id=frame)


def r_vec(x: float, y: float, z: float, name: str = "geometry_msgs/msg/Vector3"):
    return ros(name, x=x, y=y, z=z)


def r_twist(v: float, w: float):
    return ros("geometry_msgs/msg/Twist", linear=r_vec(v, 0.01, -0.02), angular=r_vec(0.03, -0.04, w))


RANGES = [0.0, 0.5, 1.25, math.inf, 3.5, 0.1234567]


def pairs():
    """(ROS type name, dse message, the same message built with rosbags)."""
    cov = [float(i) / 7 for i in range(36)]
    odom_d = M.Odometry(M.Header(M.Time(12, 345_678_901), "odom"), "base_footprint",
                        M.PoseWithCovariance(M.Pose(M.Point(1.5, -2.25, 0.0), M.Quaternion(0.0, 0.0, 0.38, 0.92)),
                                             list(cov)),
                        M.TwistWithCovariance(M.twist(0.2, -1.1), list(reversed(cov))))
    odom_r = ros("nav_msgs/msg/Odometry", header=r_header(12, 345_678_901, "odom"), child_frame_id="base_footprint",
                 pose=ros("geometry_msgs/msg/PoseWithCovariance",
                          pose=ros("geometry_msgs/msg/Pose", position=r_vec(1.5, -2.25, 0.0, "geometry_msgs/msg/Point"),
                                   orientation=ros("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=0.38, w=0.92)),
                          covariance=np.array(cov)),
                 twist=ros("geometry_msgs/msg/TwistWithCovariance",
                           twist=ros("geometry_msgs/msg/Twist", linear=r_vec(0.2, 0.0, 0.0),
                                     angular=r_vec(0.0, 0.0, -1.1)),
                           covariance=np.array(list(reversed(cov)))))
    scan_d = M.LaserScan(M.Header(M.Time(3, 7), "base_scan"), 0.0, 6.2657, 0.0174533, 0.0, 0.2, 0.12, 3.5,
                         list(RANGES), [100.0, 0.0, 5.5])
    scan_r = ros("sensor_msgs/msg/LaserScan", header=r_header(3, 7, "base_scan"), angle_min=0.0, angle_max=6.2657,
                 angle_increment=0.0174533, time_increment=0.0, scan_time=0.2, range_min=0.12, range_max=3.5,
                 ranges=np.array(RANGES, dtype=np.float32), intensities=np.array([100.0, 0.0, 5.5], dtype=np.float32))
    twist_d = M.Twist(M.Vector3(0.15, 0.01, -0.02), M.Vector3(0.03, -0.04, 2.5))
    stamped_d = M.TwistStamped(M.Header(M.Time(9, 1), "base_link"), twist_d)
    stamped_r = ros("geometry_msgs/msg/TwistStamped", header=r_header(9, 1, "base_link"), twist=r_twist(0.15, 2.5))
    return [
        ("sensor_msgs/msg/LaserScan", scan_d, scan_r),
        ("nav_msgs/msg/Odometry", odom_d, odom_r),
        ("geometry_msgs/msg/Twist", twist_d, r_twist(0.15, 2.5)),
        ("geometry_msgs/msg/TwistStamped", stamped_d, stamped_r),
        ("std_msgs/msg/String", M.String("state s1 · forward"), ros("std_msgs/msg/String", data="state s1 · forward")),
        ("std_msgs/msg/Empty", M.Empty(), ros("std_msgs/msg/Empty", structure_needs_at_least_one_member=0)),
        ("rosgraph_msgs/msg/Clock", M.Clock(M.Time(5, 500)), ros("rosgraph_msgs/msg/Clock", clock=r_time(5, 500))),
    ]


def plain(value):
    """A message of either library as nested plain Python (float32 values compared as float32)."""
    if hasattr(value, "__dataclass_fields__"):
        return {k: plain(getattr(value, k)) for k in value.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [plain(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(np.float32(value)) if isinstance(value, np.float32) else float(value)
    return value


@pytest.mark.parametrize("name,dse_msg,ros_msg", pairs(), ids=[p[0] for p in pairs()])
def test_same_bytes_both_ways(name, dse_msg, ros_msg):
    ours = dse_msg.serialize()
    theirs = TS.serialize_cdr(ros_msg, name)
    assert ours[:4] == b"\x00\x01\x00\x00"  # plain CDR (XCDR1), little-endian, as ROS 2 sends it
    assert ours == bytes(theirs)
    assert M.ROS_TYPES[type(dse_msg)] == name
    assert type(dse_msg).__idl_typename__ == name.replace("/msg/", "::msg::dds_::").replace("/", "::") + "_"


@pytest.mark.parametrize("name,dse_msg,ros_msg", pairs(), ids=[p[0] for p in pairs()])
def test_decoded_by_the_other(name, dse_msg, ros_msg):
    by_rosbags = TS.deserialize_cdr(dse_msg.serialize(), name)  # ours, read by rosbags
    by_dse = type(dse_msg).deserialize(bytes(TS.serialize_cdr(ros_msg, name)))  # theirs, read by dse
    assert plain(by_dse) == plain(dse_msg) or _close(plain(by_dse), plain(dse_msg))
    assert _close(plain(by_rosbags), plain(ros_msg))
    assert _close(plain(by_rosbags), plain(by_dse))


def _close(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return (math.isinf(a) and a == b) or math.isclose(float(np.float32(a)), float(np.float32(b)), rel_tol=1e-6)
    return a == b


def test_topic_names():
    from dse_cli.ros2.transport import topic_name

    assert topic_name("/tb3_0", "scan") == "rt/tb3_0/scan"
    assert topic_name("/", "cmd_vel") == "rt/cmd_vel"
    assert topic_name("/tb3_0", "/clock") == "rt/clock"


# --- bad target entries: one line each, exit 2, before anything moves (no DDS needed) -----------------------
BAD_TARGETS = [
    ({"name": "b", "type": "robot"}, "t.json: targets[1]: expected {\"name\": str, \"type\": \"sim\", \"ros2\" or "
                                     "\"real\"} (unknown type 'robot')"),
    ({"name": "b", "type": "ros2", "domain_id": 30}, "t.json: targets[1]: a ros2 target needs its \"namespace\""),
    ({"name": "b", "type": "ros2", "namespace": "/b", "domain_id": 233},
     "t.json: targets[1].domain_id: 233 is out of range 0-232"),
    ({"name": "b", "type": "ros2", "namespace": "/b", "domain_id": -1},
     "t.json: targets[1].domain_id: -1 is out of range 0-232"),
    ({"name": "b", "type": "ros2", "namespace": "/b", "network": "lan", "interface": "wlan_nowhere9"},
     "t.json: targets[1].interface: network interface 'wlan_nowhere9' does not exist on this machine"),
    ({"name": "b", "type": "ros2", "namespace": "/b", "network": "lan"},
     "t.json: targets[1].interface: network \"lan\" needs the network interface"),
    ({"name": "b", "type": "ros2", "namespace": "b b"}, "t.json: targets[1].namespace: 'b b' is not a ROS 2 namespace"),
    ({"name": "b", "type": "ros2", "namespace": "/b", "reset": "drive"},
     "t.json: targets[1].reset: 'drive' is not one of manual, drive_back, none"),
    ({"name": "b", "type": "ros2", "namespace": "/b", "domian_id": 3},
     "t.json: targets[1]: unknown key 'domian_id' (did you mean 'domain_id'?)"),
    ({"name": "b", "type": "ros2", "namespace": "/b", "domain_id": "3"},
     "t.json: targets[1].domain_id: expected a whole number, got '3'"),
    ({"name": "b", "type": "ros2", "namespace": "/" + "n" * 100_000},  # once a segfault in the DDS library
     "t.json: targets[1].namespace: 100001 characters is too long; ROS 2 topic names stop at 247 characters"),
    ({"name": "b", "type": "ros2", "namespace": "/b", "watchdog_s": float("nan")},
     "t.json: targets[1].watchdog_s: nan is out of range 0.05-3600 s"),
]


def test_a_namespace_is_read_as_ros_2_reads_it():
    """ROS 2's tools take 'tb3_0' for /tb3_0; dse's longest topic under a namespace stays within ROS 2's
    247-character limit."""
    from dse_cli.ros2.targets import MAX_NAMESPACE, parse

    assert parse({"name": "b", "type": "ros2", "namespace": "tb3_0"}, "t").namespace == "/tb3_0"
    assert parse({"name": "b", "type": "ros2", "namespace": "tb3_0/front"}, "t").namespace == "/tb3_0/front"
    longest = "/" + "n" * (MAX_NAMESPACE - 1)
    assert len(parse({"name": "b", "type": "ros2", "namespace": longest}, "t").namespace + "/dse_state") == 247


@pytest.mark.parametrize("flag", ["--duration-s", "--cmd-vel-timeout-s"])
def test_serve_ros2_refuses_an_endless_duration_in_one_line(flag):
    from typer.testing import CliRunner

    from dse_cli.cli import app

    r = CliRunner().invoke(app, ["serve-ros2", "--domain-id", "201", flag, "inf"])
    assert r.exit_code == 2 and r.exception is None or isinstance(r.exception, SystemExit), r.output
    assert r.stderr.strip().splitlines() == [f"error: {flag}: inf is not a number of seconds; give a finite one "
                                             "(0 means none)"], r.stderr


@pytest.mark.parametrize("entry,expect", BAD_TARGETS, ids=[e[1].split(": ", 2)[-1][:40] for e in BAD_TARGETS])
def test_bad_target_entry_is_one_line_before_anything_runs(tmp_path, monkeypatch, entry, expect):
    import json

    from typer.testing import CliRunner

    from dse_cli.cli import app
    from dse_cli.resources import template

    monkeypatch.chdir(tmp_path)
    (tmp_path / "t.json").write_text(json.dumps([{"name": "a", "type": "sim"}, entry]))
    r = CliRunner().invoke(app, ["test-eval", str(template("example_genome.json")), "--targets", "t.json",
                                 "--time-eval", "1", "--seed", "1"])
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expect in lines[0], r.stderr
    assert "fitness mean" not in r.stdout  # the sim target listed first did not run either


def test_scan_reading_rotation_and_zero_range():
    import numpy as np

    from dse_cli.ros2.messages import ranges_of

    msg = M.LaserScan(angle_min=-math.pi, angle_increment=2 * math.pi / 8, ranges=[1.0, 2.0, 3.0, 4.0, 0.0, 6.0,
                                                                                      math.nan, 8.0])
    r = ranges_of(msg)  # index 4 lies at angle 0: it comes first
    assert r.tolist() == [0.0, 6.0, math.inf, 8.0, 1.0, 2.0, 3.0, 4.0]
    assert np.isinf(ranges_of(msg, "far")[0])


def test_the_template_targets_file_is_valid(templates_dir, monkeypatch):
    """The example names wlan0: valid where the machine has it, and the one complaint where it has not
    (both checked here, whatever this machine's interfaces)."""
    import socket

    from dse_cli.errors import ConfigError
    from dse_cli.ros2.targets import load_targets

    real = socket.if_nameindex()
    monkeypatch.setattr(socket, "if_nameindex", lambda: [i for i in real if i[1] != "wlan0"])
    with pytest.raises(ConfigError, match="network interface 'wlan0' does not exist"):
        load_targets(templates_dir / "eval_targets.json")
    monkeypatch.setattr(socket, "if_nameindex", lambda: [*real, (999, "wlan0")])
    assert [x["name"] for x in load_targets(templates_dir / "eval_targets.json")] == ["sim_gate", "tb3_0"]


def test_evolve_refuses_a_bad_targets_file_before_writing(tmp_path, monkeypatch):
    import json

    from typer.testing import CliRunner

    from dse_cli.cli import app

    monkeypatch.chdir(tmp_path)
    (tmp_path / "t.json").write_text(json.dumps([{"name": "b", "type": "ros2", "namespace": "/b", "domain_id": 500}]))
    r = CliRunner().invoke(app, ["evolve", "--run-dir", "run", "--targets", "t.json", "--num-generations", "1"])
    assert r.exit_code == 2 and "targets[0].domain_id: 500 is out of range 0-232" in r.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.sim
def test_a_simulated_evaluation_is_recorded_as_a_bag_in_sim_time(tmp_path):
    """`test-eval --bag` without targets: the first repeat's scan (at the lidar's rate), odom and
    cmd_vel (every control cycle) and the FSM state (when it changes), stamped in simulated time."""
    import csv

    from typer.testing import CliRunner

    from dse_cli.cli import app
    from dse_cli.resources import template
    from dse_cli.ros2.bag import read_bag

    bag, trace = tmp_path / "sim_bag", tmp_path / "t.csv"
    res = CliRunner().invoke(app, ["test-eval", str(template("example_genome.json")), "--world", "arena_gate",
                                   "--time-eval", "3", "--seed", "4", "--repeats", "2", "--bag", str(bag),
                                   "--trace", str(trace)])
    assert res.exit_code == 0, res.output
    msgs = read_bag(bag)
    by = {t: [(ns, m) for topic, ns, m in msgs if topic == t] for t in ("/scan", "/odom", "/cmd_vel", "/dse_state")}
    assert len(by["/odom"]) == len(by["/cmd_vel"]) == 300  # 3 s of 0.01-s cycles
    assert len(by["/scan"]) == 15 and len(by["/scan"][0][1].ranges) == 360  # 5 Hz
    assert [ns for ns, _ in by["/odom"]] == sorted(ns for ns, _ in by["/odom"])
    assert by["/odom"][-1][0] == 3_000_000_000
    rows = [r for r in csv.DictReader(trace.open()) if r["repeat"] == "0"]
    states = [r["state"] for r in rows]
    changes = [s for k, s in enumerate(states) if k == 0 or s != states[k - 1]]
    assert [m.data for _, m in by["/dse_state"]] == changes
    speeds = {"forward": (0.2, 0.0), "backward": (-0.2, 0.0), "left": (0.0, 0.4), "right": (0.0, -0.4)}
    for (_, m), r in zip(by["/cmd_vel"], rows):  # the state's behaviour, or a stop while it sees an obstacle
        v, w = speeds[r["behaviour"]]
        assert (round(m.linear.x, 9), round(m.angular.z, 9)) in ((v, w), (0.0, 0.0)), (r, m)
    assert any(m.linear.x == 0.2 for _, m in by["/cmd_vel"])
    again = CliRunner().invoke(app, ["test-eval", str(template("example_genome.json")), "--world", "arena_gate",
                                     "--time-eval", "3", "--seed", "4", "--bag", str(tmp_path / "b2")])
    assert again.exit_code == 0, again.output  # the same bag without a trace (which also pauses every cycle)
    assert [(t, ns, m.serialize()) for t, ns, m in read_bag(tmp_path / "b2")] == \
        [(t, ns, m.serialize()) for t, ns, m in msgs]


@pytest.mark.parametrize("network,interface", [("loopback", ""), ("lan", "lo")])
def test_both_network_profiles_ignore_fast_dds_type_information(network, interface):
    """ROS 2 Kilted's Fast DDS 3 sends type information Cyclone rejects: both profiles match on type
    names instead (tests/test_ros2_interop.py shows LaserScan and Odometry arriving both ways)."""
    import xml.etree.ElementTree as ET

    from dse_cli.ros2.transport import cyclone_config

    root = ET.fromstring(cyclone_config(network, interface))
    ns = {"c": "https://cdds.io/config"}
    [ignored] = root.findall("c:Domain/c:Compatibility/c:IgnoreTypeInformation", ns)
    assert ignored.text == "1.15"  # eProsima's DDS vendor id

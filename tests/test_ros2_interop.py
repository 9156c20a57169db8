"""dse against a real ROS 2: rclpy with Fast DDS (ROS 2's default middleware) from the pip wheels of
ROS 2 Kilted (Fast DDS 3) and Jazzy (Fast DDS 2), installed by `make test` into .venv-ros2/DISTRO.

The peer is tests/ros2peer/peer.py, run with that distro's Python: a controller driving `dse
serve-ros2`, a fake TurtleBot3 that dse's ros2 target drives, and a decoder of dse's bags with the
distro's own type support. Every participant stays on 127.0.0.1: the peer through a Fast DDS profile
(UDPv4 on 127.0.0.1, no builtin transports), dse through its loopback profile; one test runs both
inside a network namespace whose only other interface counts what would leave the machine.
Each test has DDS domain ids of its own; waiting is on events (a ready line, a first command)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

pytest.importorskip("cyclonedds")

from conftest import ServeRos2, private_netns_works  # noqa: E402

from dse_cli.resources import template  # noqa: E402

# in_tmp: Cyclone DDS writes cyclonedds.log into the working directory of every process that uses it
pytestmark = [pytest.mark.ros2, pytest.mark.usefixtures("in_tmp")]
ROOT = Path(__file__).resolve().parent.parent
PEER = ROOT / "tests" / "ros2peer" / "peer.py"
PROFILE = ROOT / "tests" / "ros2peer" / "fastdds_loopback.xml"
DSE = str(Path(sys.executable).parent / "dse")
GENOME = str(template("example_genome.json"))
TIMEOUT_S = 180
DISTROS = ("kilted", "jazzy")
U = f"_{os.getpid()}"  # in every namespace: two test runs on one machine never share a topic


def domain(base: int, distro: str) -> int:
    return base + DISTROS.index(distro)


def peer_python(distro: str) -> str:
    venv = ROOT / ".venv-ros2" / distro
    if (venv / ".installed").exists():
        return str(venv / "bin" / "python")
    failed = ROOT / ".venv-ros2" / f"{distro}.failed"
    why = failed.read_text().strip() if failed.exists() else "run `make test`, which installs it into .venv-ros2/"
    pytest.skip(f"ROS 2 {distro} (rclpy wheels) is not installed: {why}")


def peer_env(distro: str, domain_id: int) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("FASTDDS_", "FASTRTPS_", "ROS_", "RMW_"))}
    # Fast DDS 3 reads FASTDDS_DEFAULT_PROFILES_FILE, Fast DDS 2 FASTRTPS_DEFAULT_PROFILES_FILE
    env["FASTDDS_DEFAULT_PROFILES_FILE" if distro == "kilted" else "FASTRTPS_DEFAULT_PROFILES_FILE"] = str(PROFILE)
    env |= {"ROS_DOMAIN_ID": str(domain_id), "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}
    return env


class Peer:
    """A peer.py process, ready once it printed 'ready'; report() waits for its end and reads its JSON."""

    def __init__(self, distro: str, domain_id: int, mode: str, namespace: str, report: Path, *flags: str):
        self.report_path = report
        self.proc = subprocess.Popen([peer_python(distro), str(PEER), mode, namespace, "--report", str(report),
                                      *flags], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=peer_env(distro, domain_id))
        self.stuck = threading.Timer(TIMEOUT_S, self.proc.kill)  # a peer that never ends fails the test
        self.stuck.start()
        assert self.wait_for("ready"), self.proc.stderr.read() if self.proc.stderr else ""

    def wait_for(self, word: str) -> bool:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.strip() == word:
                return True
        return False

    def report(self) -> dict:
        _, err = self.proc.communicate(timeout=TIMEOUT_S)
        self.stuck.cancel()
        assert self.proc.returncode == 0, err
        return json.loads(self.report_path.read_text())

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.report()

    def kill(self) -> None:
        self.proc.kill()
        self.proc.communicate()
        self.stuck.cancel()


def targets_file(path: Path, **entry) -> str:
    path.write_text(json.dumps([{"name": "bot", "type": "ros2", **entry}]))
    return str(path)


def dse(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([DSE, *args], capture_output=True, text=True, timeout=TIMEOUT_S, **kw)


@pytest.mark.parametrize("distro", DISTROS)
def test_rclpy_drives_serve_ros2_like_a_turtlebot3(distro, server, tmp_path):
    """A rclpy controller drives dse's robot to the wall ahead and stops there; what it received looks
    like a TurtleBot3's: 360-beam scans at 5 Hz (best-effort: a reliable subscriber is refused), odom
    at 30 Hz (odom -> base_footprint), /clock, and simulated time never ahead of the wall clock."""
    d = domain(180, distro)
    server(d, f"/drv{U}")
    # it ends 1.5 s after the robot stopped (an event; 20 s at the latest): ~5 s on an idle machine
    peer = Peer(distro, d, "drive", f"/drv{U}", tmp_path / "drive.json", "--duration-s", "20", "--after-stop-s", "1.5",
                "--speed", "0.2")
    got = peer.report()
    assert got["beams"] == [360] and got["scan_frames"] == ["base_scan"], got
    assert got["odom_frames"] == [["odom", "base_footprint"]] and got["clock"] > 0, got
    # bounds wide enough for a busy machine (serve-ros2 slips behind real time, never ahead of it)
    assert 3.5 <= got["scan_hz"] <= 5.5 and 20 <= got["odom_hz"] <= 33, got
    assert got["reliable_scans"] == 0 and got["reliable_refused"] >= 1, got  # the scan is best-effort
    # arena_gate's first spawn faces the north wall 0.975 m ahead: it drove ~0.6 m and stopped there
    assert got["stopped"] and 0.25 < got["front_min"] < 0.36, got
    assert 0.5 < got["odom_last"][0] - got["odom_first"][0] < 0.75 and abs(got["odom_last"][1]) < 0.01, got
    assert got["sim_ahead_s"] <= 0.15, got  # never a burst of catch-up steps
    assert f"/drv{U}/dse_serve_ros2" in got["nodes"], got  # dse is a node of the ROS graph


@pytest.mark.parametrize("distro", DISTROS)
def test_serve_ros2_names_a_refused_cmd_vel_publisher(distro, tmp_path):
    """A rclpy node publishing cmd_vel best-effort cannot drive a TurtleBot3 (it reads cmd_vel
    reliable): serve-ros2 says so in one line."""
    d = domain(182, distro)
    srv = ServeRos2(d, f"/ref{U}")
    try:
        peer = Peer(distro, d, "drive", f"/ref{U}", tmp_path / "drive.json", "--duration-s", "3",
                    "--cmd-qos", "best_effort")
        got = peer.report()
    finally:
        err = srv.stop()
    refused = [line for line in err.splitlines() if "QoS mismatch" in line]
    assert len(refused) == 1 and "Traceback" not in err, err
    assert f"/ref{U}/cmd_vel" in refused[0] and "reliability" in refused[0] and "reliable" in refused[0]
    assert abs(got["odom_last"][0]) < 1e-9  # it never moved


@pytest.mark.parametrize("distro", DISTROS)
def test_test_eval_drives_a_rclpy_turtlebot3_to_the_end(distro, tmp_path):
    """dse test-eval --targets on a TurtleBot3 written in rclpy: the evaluation runs its time_eval, one
    command per control cycle and never a burst, and the last commands the robot got are zero."""
    d = domain(184, distro)
    robot = Peer(distro, d, "robot", f"/tb{U}", tmp_path / "robot.json")
    res = dse("test-eval", GENOME, "--world", "arena_empty", "--targets",
              targets_file(tmp_path / "t.json", namespace=f"tb{U}", domain_id=d), "--time-eval", "3", "--seed", "1")
    got = robot.stop()
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stdout + res.stderr
    [row] = [line.split() for line in res.stdout.splitlines() if line.split()[:1] == ["bot"]]
    assert float(row[2]) > 0.1, res.stdout  # it drove (the example genome's distance term)
    cmds = got["commands"]
    assert cmds[-5:] == [[0.0, 0.0]] * 5 and got["moved_m"] > 0.2, got
    assert f"/tb{U}/dse_bot" in got["nodes"], got["nodes"]  # the controller is a node of the ROS graph
    assert 300 - 10 <= len(cmds) <= 300 + 5 + 2, len(cmds)  # 3 s of 10-ms cycles, then the safety stop
    assert max_in_window(got["times"], 0.1) <= 14, "commands came in a burst"


def max_in_window(times: list[float], width_s: float) -> int:
    """The most of `times` (sorted) within any window of width_s."""
    j, best = 0, 0
    for i, t in enumerate(times):
        while t - times[j] > width_s:
            j += 1
        best = max(best, i - j + 1)
    return best


@pytest.mark.parametrize("distro", DISTROS)
def test_a_robot_that_wants_twist_stamped_is_named(distro, tmp_path):
    """A Jazzy-style robot reads TwistStamped: the one-line error says what it reads and the fix."""
    d = domain(186, distro)
    robot = Peer(distro, d, "robot", f"/st{U}", tmp_path / "robot.json", "--stamped")
    res = dse("test-eval", GENOME, "--targets", targets_file(tmp_path / "t.json", namespace=f"/st{U}", domain_id=d,
                                                               discovery_timeout_s=3), "--time-eval", "1")
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert res.returncode == 2 and len(errors) == 1 and "Traceback" not in res.stderr, res.stderr
    assert f"a subscriber of /st{U}/cmd_vel is there but did not match" in errors[0], errors
    assert "geometry_msgs/msg/TwistStamped" in errors[0] and "cmd_vel to twist_stamped" in errors[0], errors
    # and with the fix it drives
    res = dse("test-eval", GENOME, "--targets", targets_file(tmp_path / "t.json", namespace=f"/st{U}", domain_id=d,
                                                               cmd_vel="twist_stamped"), "--time-eval", "1")
    got = robot.stop()
    assert res.returncode == 0, res.stderr
    assert got["moved_m"] > 0.05 and got["commands"][-5:] == [[0.0, 0.0]] * 5


def test_the_ros2_target_scores_with_the_run_s_config(tmp_path):
    """The ros2 target's built-in fitness is made for the run's configuration: with dist_collision =
    3.4 m every lidar return in the 4 x 3 m room is a collision, so the collision time is the whole
    evaluation (with the default 0.2 m it would be none)."""
    d = domain(188, "kilted")
    robot = Peer("kilted", d, "robot", f"/cfg{U}", tmp_path / "robot.json")
    (tmp_path / "config.toml").write_text("dist_collision = 3.4\n")
    res = dse("test-eval", GENOME, "--world", "arena_empty", "--targets",
              targets_file(tmp_path / "t.json", namespace=f"/cfg{U}", domain_id=d), "--time-eval", "2",
              "--config", str(tmp_path / "config.toml"))
    robot.stop()
    assert res.returncode == 0, res.stdout + res.stderr
    lines = [line.split() for line in res.stdout.splitlines()]
    [header] = [cols for cols in lines if cols[:1] == ["target"]]
    [bot] = [cols for cols in lines if cols[:1] == ["bot"]]
    assert float(bot[header.index("t_collision")]) > 1.5, res.stdout


@pytest.mark.parametrize("distro", DISTROS)
def test_evolve_and_post_eval_on_a_rclpy_turtlebot3(distro, tmp_path):
    """evolve --targets hands the rclpy robot evaluations beside the PyBullet world; post-eval --targets
    runs the hall of fame on it, each evaluation ending on zero velocity."""
    d = domain(190, distro)
    robot = Peer(distro, d, "robot", f"/ev{U}", tmp_path / "robot.json")
    file = targets_file(tmp_path / "t.json", namespace=f"/ev{U}", domain_id=d, reset="none")
    run_dir = tmp_path / "run"
    res = dse("evolve", "--quiet", "--no-report", "--run-dir", str(run_dir), "--world", "arena_empty",
              "--num-population", "4", "--num-generations", "1", "--size-hall-of-fame", "1", "--time-eval", "1",
              "--seed", "3", "--num-worlds", "1", "--num-post-eval", "1", "--targets", file)
    assert res.returncode == 0, res.stderr
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    on_robot = [e for e in events if e["event"] == "robot_eval"]
    assert on_robot and all(e["status"] == "DONE" for e in on_robot), events
    res = dse("post-eval", str(run_dir), "--targets", file, "--repeats", "1")
    got = robot.stop()
    assert res.returncode == 0, res.stdout + res.stderr
    import csv

    rows = list(csv.DictReader((run_dir / "post_eval.csv").open()))
    assert rows and all(r["num_post_ros2_bot"] == "1" for r in rows), rows
    assert got["commands"][-5:] == [[0.0, 0.0]] * 5


def kill_once_driven(robot: Peer, *args: str) -> tuple[subprocess.Popen, str, str]:
    """Run `dse ARGS`, SIGKILL the robot once dse drives it (its first non-zero command: an event),
    and return the finished process with its output."""
    proc = subprocess.Popen([DSE, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert robot.wait_for("moving")
        robot.kill()
        out, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc, out, err


@pytest.mark.parametrize("distro", DISTROS)
def test_a_robot_killed_mid_evaluation_is_one_fail_line(distro, tmp_path):
    """SIGKILL of the rclpy robot while dse drives it: one FAIL line that says the robot went silent
    and that the stop was not acknowledged, exit code 1 (FAIL), no traceback."""
    d = domain(192, distro)
    robot = Peer(distro, d, "robot", f"/k{U}", tmp_path / "robot.json")
    proc, out, err = kill_once_driven(robot, "test-eval", GENOME, "--targets", targets_file(
        tmp_path / "t.json", namespace=f"/k{U}", domain_id=d), "--time-eval", "30")
    assert proc.returncode == 1 and "Traceback" not in err, out + err
    fails = [line for line in (out + err).splitlines() if "robot silent" in line]
    assert fails and "NOT acknowledged" in fails[0], out + err


def test_evolve_goes_on_when_its_robot_dies(tmp_path):
    """A robot killed during evolve: the run records it (robot_lost), evaluates on its PyBullet world
    what the robot did not finish, and ends normally."""
    d = domain(194, "kilted")
    robot = Peer("kilted", d, "robot", f"/ed{U}", tmp_path / "robot.json")
    # a watchdog of 5 s, not 1: on a loaded machine the live robot's scans can stall for a second (a FAIL
    # "lidar silent" before the kill, failed once beside two busy loops); the killed one is silent for good.
    # Evaluations of 3 s, under the watchdog: the one it dies in ends, and the next one's connection names
    # the silent robot within discovery_timeout_s (5 s; the robot is there and idle from the start)
    file = targets_file(tmp_path / "t.json", namespace=f"/ed{U}", domain_id=d, reset="none", watchdog_s=5.0,
                        discovery_timeout_s=5.0)
    run_dir = tmp_path / "run"
    proc, out, err = kill_once_driven(robot, "evolve", "--quiet", "--no-report", "--run-dir", str(run_dir),
                                      "--world", "arena_empty", "--num-population", "6", "--num-generations", "2",
                                      "--time-eval", "3", "--seed", "3", "--num-worlds", "1", "--num-post-eval", "1",
                                      "--targets", file)
    assert proc.returncode == 0 and "Traceback" not in err, out + err
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    lost = [e for e in events if e["event"] == "robot_lost"]
    assert len(lost) == 1 and lost[0]["reason"].startswith("bot: robot silent"), lost
    fails = [e for e in events if e["event"] == "fail"]
    assert not fails, fails  # the robot's loss is no genome's failure
    assert (run_dir / "stats.csv").read_text().count("\n") == 1 + 3  # generations 0-2 all there


@pytest.mark.parametrize("distro", DISTROS)
def test_a_dse_bag_decodes_with_the_distro_s_type_support(distro, tmp_path):
    """The CDR bytes dse writes to a bag are what ROS 2 itself deserializes: each message decoded by
    rclpy's own type support has the fields dse put in."""
    bag = tmp_path / "bag"
    res = dse("serve-ros2", "--world", "arena_gate", "--domain-id", str(domain(196, distro)), "--rate", "50",
              "--duration-s", "0.4", "--bag", str(bag), "--seed", "2")
    assert res.returncode == 0, res.stderr
    from rosbags.rosbag2 import Reader

    from dse_cli.ros2.bag import read_bag

    with Reader(bag) as reader:
        raw = [(c.msgtype, data.hex()) for c, _, data in reader.messages()]
    ours = [m for _, _, m in read_bag(bag)]
    (tmp_path / "raw.json").write_text(json.dumps(raw))
    got = subprocess.run([peer_python(distro), str(PEER), "decode", str(tmp_path / "raw.json")], capture_output=True,
                         text=True, timeout=TIMEOUT_S, env=peer_env(distro, 0))
    assert got.returncode == 0, got.stderr
    decoded = json.loads(got.stdout)
    assert {d["type"] for d in decoded} == {"sensor_msgs/msg/LaserScan", "nav_msgs/msg/Odometry"}
    assert len(decoded) == len(ours)
    for d, m in zip(decoded, ours):
        msg = d["msg"]
        assert msg["header"]["frame_id"] == m.header.frame_id
        assert (msg["header"]["stamp"]["sec"], msg["header"]["stamp"]["nanosec"]) == (m.header.stamp.sec,
                                                                                    m.header.stamp.nanosec)
        if d["type"].endswith("LaserScan"):
            assert len(msg["ranges"]) == 360 and msg["range_max"] == pytest.approx(3.5)
            assert msg["ranges"] == pytest.approx(list(m.ranges), rel=1e-6)
        else:
            assert msg["child_frame_id"] == "base_footprint"
            assert msg["pose"]["pose"]["position"]["x"] == m.pose.pose.position.x
            assert len(msg["pose"]["covariance"]) == 36



@pytest.mark.skipif(not private_netns_works(), reason="needs root (or user namespaces) for `unshare --net`")
def test_nothing_leaves_the_loopback_interface(tmp_path):
    """serve-ros2 (dse's loopback profile) and a rclpy controller (the peer's Fast DDS profile) in a
    network namespace with lo and a second interface that holds the default route: the controller
    drives the robot, and the second interface sent nothing. One datagram sent on purpose shows that
    it would count anything that left."""
    peer_python("kilted")
    script = tmp_path / "inside.py"
    script.write_text(f"""
import json, socket, subprocess, sys
sys.path.insert(0, {str(ROOT / 'tests')!r})
def tx():  # packets sent out of veth0 (/proc/net/dev is this namespace's: the 10th number is tx packets)
    [line] = [line for line in open("/proc/net/dev") if line.strip().startswith("veth0:")]
    return int(line.split(":", 1)[1].split()[9])
from conftest import ServeRos2
srv = ServeRos2(198, "/iso")
before = tx()
peer = subprocess.run([{peer_python('kilted')!r}, {str(PEER)!r}, "drive", "/iso", "--duration-s", "20",
                       "--after-stop-s", "1", "--speed", "0.2"], capture_output=True, text=True,
                      env={peer_env('kilted', 198)!r}, timeout=120)
srv.stop()
after = tx()
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.sendto(b"x", ("192.0.2.7", 7400))  # the control: a datagram to another host leaves through veth0
control = tx()
print(json.dumps({{"before": before, "after": after, "control": control, "report": peer.stdout.splitlines()[-1],
                  "rc": peer.returncode, "err": peer.stderr[-2000:]}}))
""")
    # a veth pair (its far end stays in the namespace) with a documentation-range address and the default
    # route: whatever a participant sent anywhere but lo would be counted on veth0
    setup = ("ip link set lo up && ip link add veth0 type veth peer name veth1 && sysctl -qw "
             "net.ipv6.conf.all.disable_ipv6=1 && ip addr add 192.0.2.1/24 dev veth0 && ip link set veth0 up && "
             f"ip link set veth1 up && ip route add default dev veth0 && exec {sys.executable} {script}")
    res = subprocess.run(["unshare", "--net", "sh", "-c", setup], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stdout + res.stderr
    got = json.loads(res.stdout.splitlines()[-1])
    assert got["rc"] == 0, got
    drive = json.loads(got["report"])
    assert drive["scans"] > 10 and drive["stopped"], drive  # it worked, on lo alone
    assert got["after"] == got["before"], got  # nothing went out of the other interface (multicast included)
    assert got["control"] > got["after"], got  # which would have counted it


def test_an_overrunning_cycle_slips_and_never_bursts(tmp_path):
    """A control cycle that overruns (a fitness plug-in that takes 0.5 s once, as a loaded machine may)
    slips: the robot gets one command, then the next a cycle later, never the lost cycles in a burst."""
    d = domain(178, "jazzy")
    (tmp_path / "fitness.py").write_text(
        "import time\nfrom dse_cli.fitness import Driver\n\n\nclass Slow(Driver):\n"
        "    def fitness_updater(self):\n        super().fitness_updater()\n"
        "        if self.time_s >= 1.0 and not getattr(self, 'slept', False):\n"
        "            self.slept = True\n            time.sleep(0.5)\n")
    robot = Peer("jazzy", d, "robot", f"/slip{U}", tmp_path / "robot.json")
    res = dse("test-eval", GENOME, "--targets", targets_file(tmp_path / "t.json", namespace=f"/slip{U}", domain_id=d),
              "--time-eval", "3", "--fitness-file", str(tmp_path / "fitness.py"))
    got = robot.stop()
    assert res.returncode == 0, res.stdout + res.stderr
    times = got["times"]
    assert max(b - a for a, b in zip(times, times[1:])) >= 0.45  # the overrun happened
    assert max_in_window(times, 0.1) <= 14, "commands came in a burst"
    assert 300 - 10 <= len(times) <= 300 + 5 + 2  # every cycle's command, and the safety stop

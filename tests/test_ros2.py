"""The ros2 target and serve-ros2, over real DDS on the loopback profile (nothing leaves the machine).

Each test uses a domain id of its own, so tests and other users of this machine never see each other;
waiting is on events (the server's ready line, discovery matched, a sample received), never on luck.
The evaluations run in real time, so they are kept to a few seconds of time_eval."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from conftest import one_state, private_netns_works  # noqa: E402

from dse_cli import config as cfgmod  # noqa: E402
from dse_cli.genome import genome_to_dict, load_genome  # noqa: E402
from dse_cli.records import EvalRequest  # noqa: E402
from dse_cli.resources import template  # noqa: E402
from dse_cli.ros2 import messages as M  # noqa: E402
from dse_cli.ros2.targets import Ros2Target  # noqa: E402
from dse_cli.ros2.transport import Node  # noqa: E402
from dse_cli.run.evaluate import prepare  # noqa: E402

# in_tmp: Cyclone DDS writes cyclonedds.log into the working directory of every process that uses it
pytestmark = [pytest.mark.ros2, pytest.mark.usefixtures("in_tmp")]
DSE = str(Path(sys.executable).parent / "dse")
GENOME = str(template("example_genome.json"))
TIMEOUT_S = 120
U = f"_{os.getpid()}"  # in every namespace: two test runs on one machine never share a topic
# the original's template and start pose: a 2-individual initial population of follow_6 (arena_gate's
# [evolve] table) can hold one genome twice, and these tests need two in the hall of fame
BASIC = ["--template", str(template("fsm_template.json")), "--spawn-mode", "fixed"]


def targets_file(path: Path, *entries: dict) -> str:
    path.write_text(json.dumps(list(entries)))
    return str(path)


def test_evaluation_over_ros2_matches_the_simulation(server, tmp_path):
    """A genome on serve-ros2 (through DDS, in real time) scores close to the same genome in-process,
    and the bag of it holds the scan, odom, cmd_vel and FSM state, ending on a zero command."""
    srv = server(161, f"/e2e{U}")
    file = targets_file(tmp_path / "t.json", {"name": "sim", "type": "sim", "world": "arena_gate"},
                        {"name": "bot", "type": "ros2", "namespace": f"/e2e{U}", "domain_id": 161})
    bag = tmp_path / "eval_bag"
    res = subprocess.run([DSE, "test-eval", GENOME, "--world", "arena_gate", "--targets", file, "--time-eval", "3",
                          "--seed", "1", "--no-noise", "--bag", str(bag)], capture_output=True, text=True,
                         timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = {line.split()[0]: line.split() for line in res.stdout.splitlines() if line.split()[:1] in (["sim"], ["bot"])}
    sim, bot = float(rows["sim"][2]), float(rows["bot"][2])
    assert sim > 0.3  # the genome drives
    assert abs(bot - sim) < 0.1 * sim, (sim, bot)
    srv.stop()

    from dse_cli.ros2.bag import read_bag

    msgs = read_bag(bag)
    topics = {t for t, _, _ in msgs}
    assert topics == {f"/e2e{U}/scan", f"/e2e{U}/odom", f"/e2e{U}/cmd_vel", f"/e2e{U}/dse_state"}
    cmds = [m for t, _, m in msgs if t == f"/e2e{U}/cmd_vel"]
    assert max(c.linear.x for c in cmds) > 0.1 and (cmds[-1].linear.x, cmds[-1].angular.z) == (0.0, 0.0)
    states = [m.data for t, _, m in msgs if t == f"/e2e{U}/dse_state"]
    assert states and states[0] == json.loads(Path(GENOME).read_text())["start"]
    scans = [m for t, _, m in msgs if t == f"/e2e{U}/scan"]
    assert len(scans) >= 10 and len(scans[0].ranges) == 360  # 5 Hz for 3 s
    stamps = [ns for _, ns, _ in msgs]
    assert stamps == sorted(stamps)


def test_a_follow_behaviour_over_ros2_drives_the_arc_it_drives_in_the_simulation(server, tmp_path):
    """A wall follower (follow_6's follow_left: its command is computed from each scan) on serve-ros2 scores
    as in-process and ends where it ends there; its commands turn by different rates, as its scans ask."""
    srv = server(174, f"/fo{U}")
    genome = tmp_path / "follower.json"
    genome.write_text(json.dumps(one_state("follow_left", "follow_6", "f")))
    file = targets_file(tmp_path / "t.json", {"name": "sim", "type": "sim", "world": "arena_gate"},
                        {"name": "bot", "type": "ros2", "namespace": f"/fo{U}", "domain_id": 174})
    bag = tmp_path / "bag"
    res = subprocess.run([DSE, "test-eval", str(genome), "--template", str(template("fsm_template_follow.json")),
                          "--world", "arena_gate", "--targets", file, "--time-eval", "6", "--seed", "1", "--no-noise",
                          "--bag", str(bag)], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = {line.split()[0]: line.split() for line in res.stdout.splitlines() if line.split()[:1] in (["sim"], ["bot"])}
    sim, bot = float(rows["sim"][2]), float(rows["bot"][2])
    assert sim > 0.5  # it drives (from the spawn pose, 0.5 m from the north wall, towards the middle wall)
    assert abs(bot - sim) < 0.1 * sim, (sim, bot)
    srv.stop()
    from dse_cli.ros2.bag import read_bag

    cmds = [m for t, _, m in read_bag(bag) if t == f"/fo{U}/cmd_vel"]
    turns = {round(c.angular.z, 2) for c in cmds}
    assert len(turns) >= 5 and max(abs(c.linear.x) for c in cmds) <= 0.22, sorted(turns)


def test_serve_ros2_bag_round_trips(tmp_path):
    bag = tmp_path / "serve_bag"
    res = subprocess.run([DSE, "serve-ros2", "--world", "arena_gate", "--domain-id", "162", "--rate", "20",
                          "--duration-s", "2", "--bag", str(bag)], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stderr
    from rosbags.rosbag2 import Reader

    from dse_cli.ros2.bag import read_bag

    with Reader(bag) as reader:  # an ordinary rosbag2: rosbags reads its metadata and types
        assert {c.topic: c.msgtype for c in reader.connections} == {
            "/scan": "sensor_msgs/msg/LaserScan", "/odom": "nav_msgs/msg/Odometry"}
        assert reader.message_count == 10 + 60  # 2 s of sim time: scans at 5 Hz, odometry at 30 Hz (turtlebot3_node's)
    msgs = read_bag(bag)
    odoms = [(ns, m) for t, ns, m in msgs if t == "/odom"]
    assert odoms[-1][0] == 2_000_000_000 and odoms[-1][1].header.stamp == M.Time(2, 0)  # sim time
    with pytest.raises(subprocess.CalledProcessError) as exc:  # an existing bag is never overwritten
        subprocess.run([DSE, "serve-ros2", "--domain-id", "162", "--duration-s", "1", "--bag", str(bag)],
                       capture_output=True, text=True, check=True, timeout=TIMEOUT_S)
    assert exc.value.returncode == 2 and "exists already" in exc.value.stderr
    assert "Traceback" not in exc.value.stderr


def test_qos_mismatch_is_named_before_anything_moves(server, tmp_path):
    server(163, f"/q{U}")
    file = targets_file(tmp_path / "t.json", {"name": "bot", "type": "ros2", "namespace": f"/q{U}", "domain_id": 163,
                                              "cmd_vel_qos": "best_effort"})
    res = subprocess.run([DSE, "test-eval", GENOME, "--targets", file, "--time-eval", "1", "--seed", "1"],
                         capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 2, res.stdout + res.stderr
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in res.stderr
    assert f"QoS mismatch on /q{U}/cmd_vel" in errors[0] and "reliability" in errors[0] and "cmd_vel_qos" in errors[0]


def test_nobody_there_is_one_line(tmp_path):
    file = targets_file(tmp_path / "t.json", {"name": "bot", "type": "real", "domain_id": 164,
                                              "discovery_timeout_s": 0.5})
    res = subprocess.run([DSE, "test-eval", GENOME, "--targets", file, "--time-eval", "1", "--seed", "1"],
                         capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "bot: no publisher of /scan within 0.5 s (domain 164, network loopback)" in res.stderr


class FakeRobot(threading.Thread):
    """A stand-in that publishes scan (5 Hz) and odom (50 Hz) until `scan_for_s` after the first cmd_vel
    it receives (however long dse took to get there), then only odom, and keeps every cmd_vel."""

    def __init__(self, domain_id: int, namespace: str, scan_for_s: float):
        super().__init__(daemon=True)
        self.node = Node(domain_id, "loopback", namespace=namespace)
        self.scan = self.node.writer("scan", M.LaserScan, "best_effort", 5)
        self.odom = self.node.writer("odom", M.Odometry, "reliable", 10)
        self.cmd = self.node.reader("cmd_vel", M.Twist, "reliable", 100)
        self.scan_for_s, self.got, self.done = scan_for_s, [], threading.Event()
        self.driven_at: float | None = None  # when the first non-zero command came

    def run(self) -> None:
        k = 0
        # it scans until scan_for_s after the evaluation began driving it (an event: not a time from its
        # own start, which a slow start-up of the evaluation could use up before the first scan is read)
        while not self.done.is_set():
            if k % 10 == 0 and (self.driven_at is None or time.monotonic() - self.driven_at < self.scan_for_s):
                self.scan.entity.write(M.LaserScan(angle_increment=2 * math.pi / 360, range_min=0.12, range_max=3.5,
                                                   ranges=[3.0] * 360))
            self.odom.entity.write(M.Odometry())
            self.got += [(c.linear.x, c.angular.z) for c in self.cmd.take()]
            if self.driven_at is None and any(v or w for v, w in self.got):
                self.driven_at = time.monotonic()
            k += 1
            time.sleep(0.02)


def test_watchdog_fails_lidar_silent_and_stops_the_robot():
    cfg = cfgmod.load(None, {"world": "arena_gate", "seed": 1, "time_eval": 10.0}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    genome = genome_to_dict(load_genome(template("example_genome.json"), prep.template.spec))
    robot = FakeRobot(165, f"/w{U}", scan_for_s=1.0)
    robot.start()
    from dse_cli.ros2.target import evaluate

    try:
        target = Ros2Target("w", f"/w{U}", 165)
        [result] = evaluate(prep, target, [EvalRequest(0, genome, 1, 0)], notify=lambda line: None)
        assert robot.driven_at is not None
        assert result.time_sim_s < cfg.time_eval / 2  # ended by the watchdog, long before time_eval (10 s)
    finally:
        robot.done.set()
        robot.join()
        robot.got += [(c.linear.x, c.angular.z) for c in robot.cmd.take()]  # acknowledged: all here
        robot.node.close()
    assert result.status == "FAIL" and result.message.startswith(f"lidar silent: no scan on /w{U}/scan for 1 s")
    assert any(v > 0 for v, _ in robot.got)  # it drove, then
    assert robot.got[-5:] == [(0.0, 0.0)] * 5  # the last commands it received were zero


@pytest.mark.parametrize("command,sig,domain", [("test-eval", signal.SIGINT, 166), ("test-eval", signal.SIGTERM, 167),
                                               ("evolve", signal.SIGINT, 169)],
                         ids=["test-eval-ctrl-c", "test-eval-sigterm", "evolve-ctrl-c"])
def test_interrupt_mid_evaluation_leaves_zero_velocity_last(server, tmp_path, command, sig, domain):
    """Ctrl-C or SIGTERM while the robot drives: the last commands it received are zero, whether dse
    drives it from the command's own process (test-eval) or from a robot process of evolve's coordinator."""
    server(domain, f"/c{U}")
    watcher = Node(domain, "loopback", namespace=f"/c{U}")
    cmd = watcher.reader("cmd_vel", M.Twist, "reliable", 1000)
    file = targets_file(tmp_path / "t.json",
                        {"name": "bot", "type": "ros2", "namespace": f"/c{U}", "domain_id": domain})
    args = [GENOME, "--targets", file, "--time-eval", "60", "--seed", "1"] if command == "test-eval" else \
        ["--quiet", "--no-report", "--run-dir", str(tmp_path / "run"), "--targets", file, "--num-population", "4",
         "--num-generations", "1", "--time-eval", "60", "--seed", "1", "--num-worlds", "1"]
    proc = subprocess.Popen([DSE, command, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ))
    try:
        got = []
        deadline = time.monotonic() + 60
        while not any(v or w for v, w in got) and time.monotonic() < deadline:  # until it drives
            m = watcher.wait_sample(cmd, 1.0)
            if m is not None:
                got.append((m.linear.x, m.angular.z))
        assert any(v or w for v, w in got), proc.stderr
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=TIMEOUT_S)
        assert proc.returncode == 130 and "Traceback" not in err, err
        got += [(c.linear.x, c.angular.z) for c in cmd.take()]
        assert got[-5:] == [(0.0, 0.0)] * 5
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        watcher.close()


def test_evolve_mixes_worlds_and_a_robot(server, tmp_path):
    """evolve --targets: the robot is a one-slot real-time world beside the PyBullet one; the run's records
    say which evaluations ran on it and that the run is not reproducible from its seed."""
    server(170, f"/hy{U}")
    file = targets_file(tmp_path / "t.json", {"name": "tb3", "type": "ros2", "namespace": f"/hy{U}", "domain_id": 170,
                                              "reset": "none"})
    run_dir = tmp_path / "run"
    subprocess.run([DSE, "evolve", "--quiet", "--no-report", "--run-dir", str(run_dir), "--world", "arena_gate",
                    "--num-population", "4", "--num-generations", "1", "--time-eval", "1.5", "--seed", "3",
                    "--num-worlds", "1", "--num-post-eval", "1", "--targets", file],
                   check=True, capture_output=True, timeout=TIMEOUT_S)
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    on_robot = [e for e in events if e["event"] == "robot_eval"]
    assert on_robot and all(e["target"] == "tb3" and e["status"] == "DONE" for e in on_robot)
    versions = json.loads((run_dir / "versions.json").read_text())
    assert versions["robots"] == ["tb3"] and versions["reproducible"] is False
    post = json.loads((run_dir / "post_eval.json").read_text())["results"]
    assert list(post) == ["kinematic/3"]  # the fresh-seed post-evaluation stays in simulation


def test_post_eval_on_a_robot_with_manual_reset(server, tmp_path):
    """post-eval --targets: the hall of fame on the robot too (its own columns and reality gap); between
    evaluations dse waits for the manual reset, here said by an empty message on <ns>/dse_ready."""
    run_dir = tmp_path / "run"
    subprocess.run([DSE, "evolve", "--quiet", "--no-report", "--run-dir", str(run_dir), "--world", "arena_gate",
                    *BASIC, "--num-population", "2", "--num-generations", "0", "--size-hall-of-fame", "2",
                    "--time-eval", "1.5", "--seed", "3", "--num-worlds", "1", "--num-post-eval", "1"],
                   check=True, capture_output=True, timeout=TIMEOUT_S)
    server(168, f"/pe{U}")
    file = targets_file(tmp_path / "t.json", {"name": "tb3", "type": "ros2", "namespace": f"/pe{U}", "domain_id": 168})
    helper = Node(168, "loopback", namespace=f"/pe{U}")
    ready = helper.writer("dse_ready", M.Empty, "reliable", 1)
    bag = tmp_path / "pe_bag"
    proc = subprocess.Popen([DSE, "post-eval", str(run_dir), "--targets", file, "--repeats", "1", "--bag", str(bag)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    import threading

    stuck = threading.Timer(TIMEOUT_S, proc.kill)  # a post-eval that never ends fails the test, not the suite
    stuck.start()
    try:
        assert proc.stderr is not None
        prompts = 0
        for line in proc.stderr:  # each prompt answered once the prompt is there: an event, not a guess
            if "put the robot back at its start pose" in line:
                prompts += 1
                helper.wait_matched([ready], 10)
                ready.entity.write(M.Empty())
        out, _ = proc.communicate(timeout=TIMEOUT_S)
    finally:
        stuck.cancel()
        if proc.poll() is None:
            proc.kill()
        helper.close()
    assert proc.returncode == 0, out
    assert prompts == 1  # two individuals, one reset between them
    import csv

    rows = list(csv.DictReader((run_dir / "post_eval.csv").open()))
    assert len(rows) == 2 and all(r["num_post_ros2_tb3"] == "1" for r in rows)
    for r in rows:
        assert math.isclose(float(r["gap_ros2_tb3"]), float(r["fitness_post_ros2_tb3"]) - float(r["fitness_post"]))
    results = json.loads((run_dir / "post_eval.json").read_text())["results"]
    assert set(results) == {"kinematic/3", "ros2_tb3/3"}  # where each evaluation ran
    from dse_cli.ros2.bag import read_bag

    msgs = read_bag(bag)  # both robot evaluations, each ending on a zero command
    cmds = [m for t, _, m in msgs if t == f"/pe{U}/cmd_vel"]
    assert {t for t, _, _ in msgs} >= {f"/pe{U}/scan", f"/pe{U}/odom", f"/pe{U}/cmd_vel", f"/pe{U}/dse_state"}
    assert cmds and (cmds[-1].linear.x, cmds[-1].angular.z) == (0.0, 0.0)


def test_drive_back_returns_to_the_start_pose(server):
    """reset drive_back: after an evaluation the robot drives itself back to where the first one started
    (on odometry, slowly, turning on the spot); here serve-ros2 runs 3x faster than real time."""
    server(171, f"/db{U}", "--rate", "3")
    cfg = cfgmod.load(None, {"world": "arena_gate", "seed": 1, "time_eval": 1.5}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    genome = genome_to_dict(load_genome(template("example_genome.json"), prep.template.spec))
    from dse_cli.ros2 import reset
    from dse_cli.ros2.target import RobotEvaluator, arena_pose

    said: list[str] = []
    robot = RobotEvaluator(prep, Ros2Target("db", f"/db{U}", 171, reset="drive_back"), said.append)
    try:
        [result] = robot.evaluate([EvalRequest(0, genome, 1, 0)])
        assert result.status == "DONE" and result.components["distance"] > 0.3
        start = robot.link.start
        assert start is not None
        reset.drive_back(robot.link, start, 60.0, said.append)
        odom = robot.link.node.wait_sample(robot.link.odom, 5.0)
        x, y, yaw = arena_pose(None, odom)
    finally:
        robot.close()
    assert math.hypot(x - start[0], y - start[1]) <= reset.POS_TOL_M + 0.02
    assert abs(reset.wrap(yaw - start[2])) <= reset.YAW_TOL_RAD + 0.05
    assert any("driving back" in line for line in said)



@pytest.mark.skipif(not private_netns_works(), reason="needs root (or user namespaces) for `unshare --net`")
def test_evaluation_inside_a_private_network_namespace(tmp_path):
    """serve-ros2 and a ros2 target in a network namespace of their own that has only `lo`: the
    evaluation works there, so nothing it needs can have left the machine."""
    script = tmp_path / "inside.py"
    file = targets_file(tmp_path / "t.json", {"name": "bot", "type": "ros2", "namespace": "/netns", "domain_id": 162})
    script.write_text(f"""
import subprocess, sys
links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout.splitlines()
print("LINKS", len(links), " ".join(line.split(":")[1].strip() for line in links))
srv = subprocess.Popen([{DSE!r}, "serve-ros2", "--world", "arena_gate", "--namespace", "/netns",
                        "--domain-id", "162", "--seed", "1", "--no-noise"], stderr=subprocess.PIPE, text=True)
line = srv.stderr.readline()
assert line.startswith("serving world arena_gate"), line
res = subprocess.run([{DSE!r}, "test-eval", {GENOME!r}, "--world", "arena_gate", "--targets", {file!r},
                      "--time-eval", "3", "--seed", "1", "--no-noise"], capture_output=True, text=True, timeout=120)
srv.terminate()
srv.wait(60)
print("RC", res.returncode)
print(res.stdout)
print(res.stderr, file=sys.stderr)
""")
    res = subprocess.run(["unshare", "--net", "sh", "-c", f"ip link set lo up && exec {sys.executable} {script}"],
                         capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "LINKS 1 lo" in res.stdout, res.stdout  # the namespace has no way out
    assert "RC 0" in res.stdout, res.stdout + res.stderr
    bot = [line.split() for line in res.stdout.splitlines() if line.split()[:1] == ["bot"]]
    assert bot and float(bot[0][2]) > 0.1, res.stdout  # the genome drove the served robot


def _drive_until_moving(watcher: Node, cmd, proc: subprocess.Popen) -> None:
    """Wait (on samples, not on luck) until dse sends the robot a non-zero command."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        m = watcher.wait_sample(cmd, 1.0)
        if m is not None and (m.linear.x or m.angular.z):
            return
    raise AssertionError("dse never drove the robot")


@pytest.mark.parametrize("command", ["test-eval", "post-eval"])
def test_a_killed_serve_ros2_is_one_fail_line(server, tmp_path, command):
    """SIGKILL of the robot (here serve-ros2: a TurtleBot3 out of Wi-Fi range is the same to dse) while
    dse drives it: one FAIL line that says the robot went silent and that the stop was not
    acknowledged, exit code 1, no traceback; post-eval writes what it has and runs nothing more on it."""
    d = 172 if command == "test-eval" else 173
    srv = server(d, f"/kill{U}")
    file = targets_file(tmp_path / "t.json", {"name": "bot", "type": "ros2", "namespace": f"/kill{U}",
                                              "domain_id": d, "reset": "none"})
    run_dir = tmp_path / "run"
    if command == "test-eval":
        args = [GENOME, "--targets", file, "--time-eval", "30", "--seed", "1"]
    else:
        subprocess.run([DSE, "evolve", "--quiet", "--no-report", "--run-dir", str(run_dir), "--world", "arena_gate",
                        *BASIC, "--num-population", "2", "--num-generations", "0", "--size-hall-of-fame", "2",
                        "--time-eval", "30", "--seed", "3", "--num-worlds", "1", "--num-post-eval", "1"],
                       check=True, capture_output=True, timeout=TIMEOUT_S)  # 30-s evaluations: killed in the first
        args = [str(run_dir), "--targets", file, "--repeats", "1", "--target-repeats", "2"]
    watcher = Node(d, "loopback", namespace=f"/kill{U}")
    cmd = watcher.reader("cmd_vel", M.Twist, "reliable", 1000)
    proc = subprocess.Popen([DSE, command, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _drive_until_moving(watcher, cmd, proc)
        srv.proc.kill()
        out, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        watcher.close()
    assert proc.returncode == 1 and "Traceback" not in err, out + err
    fails = [line for line in err.splitlines() if "robot silent" in line]
    assert fails and "NOT acknowledged" in fails[0], err
    if command == "post-eval":
        assert len([line for line in err.splitlines() if "evaluation" in line and "real time" in line]) == 1, err
        import csv

        rows = list(csv.DictReader((run_dir / "post_eval.csv").open()))
        assert len(rows) == 2 and all(r["num_post_ros2_bot"] == "0" for r in rows), rows

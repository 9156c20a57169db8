"""`python tools/bench.py ros2`: scan -> cmd_vel latency over DDS on the loopback profile, and dse
against a real ROS 2 (rclpy with Fast DDS, Kilted and Jazzy), idle and with both cores busy.

1. transport: a robot process publishes a 360-ray LaserScan stamped with CLOCK_MONOTONIC (shared by
   the processes of one machine); an echo process answers each one at once, from its WaitSet loop,
   with a TwistStamped carrying the scan's stamp; the robot takes the difference on receipt.
2. dse's loop: a robot process publishes scans at 5 Hz, clear and blocked (everything 0.2 m away)
   in turn, to a ros2 target driving a one-state "forward" genome (time_cycle 10 ms), whose obstacle
   stop answers a blocked scan with v = 0 and a clear one with v = 0.2 m/s; the latency is from a
   scan's stamp to the first cmd_vel received that answers it.
"""

from __future__ import annotations

import multiprocessing as mp
import statistics
import time
from typing import Any

DOMAIN = 219  # a domain of its own, on loopback only


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def _echo(domain: int, n: int, ready) -> None:
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.util import duration

    from dse_cli.ros2 import messages as M
    from dse_cli.ros2.transport import Node

    node = Node(domain, "loopback", namespace="/bench")
    scan = node.reader("scan", M.LaserScan, "best_effort", 10)
    cmd = node.writer("cmd_vel", M.TwistStamped, "reliable", 10)
    node.wait_matched([scan, cmd], 30)
    ready.set()
    ws = WaitSet(node.participant)
    ws.attach(ReadCondition(scan.entity, ViewState.Any | InstanceState.Any | SampleState.Any))
    answered = 0
    while answered < n + 20:
        ws.wait(duration(seconds=5))
        for s in scan.take():
            cmd.entity.write(M.TwistStamped(s.header, M.twist(0.1, 0.0)))
            answered += 1
    node.close()


def _scan(M, stamp_ns: int):
    import math

    return M.LaserScan(M.Header(M.Time(stamp_ns // 10**9, stamp_ns % 10**9), "base_scan"), 0.0,
                       2 * math.pi * 359 / 360, 2 * math.pi / 360, 0.0, 0.2, 0.12, 3.5, [2.0] * 360, [])


def transport(n: int) -> list[float]:
    from dse_cli.ros2 import messages as M
    from dse_cli.ros2.transport import Node

    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    child = ctx.Process(target=_echo, args=(DOMAIN, n, ready))
    child.start()
    node = Node(DOMAIN, "loopback", namespace="/bench")
    scan = node.writer("scan", M.LaserScan, "best_effort", 10)
    cmd = node.reader("cmd_vel", M.TwistStamped, "reliable", 10)
    node.wait_matched([scan, cmd], 30)
    ready.wait(30)
    lat = []
    for i in range(n + 20):  # 20 warm-up samples dropped
        t = time.monotonic_ns()
        scan.entity.write(_scan(M, t))
        reply = node.wait_sample(cmd, 2.0)
        if reply is not None and i >= 20:
            lat.append((time.monotonic_ns() - t) / 1e6)
        time.sleep(0.02)
    child.join(30)
    node.close()
    return lat


def _robot(domain: int, seconds: float, out) -> None:
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.util import duration

    from dse_cli.ros2 import messages as M
    from dse_cli.ros2.transport import Node

    node = Node(domain, "loopback", namespace="/bench")
    scan = node.writer("scan", M.LaserScan, "best_effort", 5)
    odom = node.writer("odom", M.Odometry, "reliable", 10)
    cmd = node.reader("cmd_vel", M.Twist, "reliable", 100)
    node.wait_matched([scan, odom, cmd], 30)
    ws = WaitSet(node.participant)
    ws.attach(ReadCondition(cmd.entity, ViewState.Any | InstanceState.Any | SampleState.Any))
    lat: list[float] = []
    pending: tuple[int, bool] | None = None  # (stamp, blocked) of the scan not yet answered
    t0 = time.monotonic_ns()
    t_end, k_scan, k_odom = t0 + int((seconds + 5) * 1e9), 0, 0
    while time.monotonic_ns() < t_end:
        now = time.monotonic_ns()
        if now >= t0 + k_scan * 200_000_000:
            blocked = k_scan % 2 == 1
            msg = _scan(M, now)
            msg.ranges = [0.2 if blocked else 2.0] * 360
            scan.entity.write(msg)
            pending, k_scan = (now, blocked), k_scan + 1
        if now >= t0 + k_odom * 10_000_000:
            odom.entity.write(M.Odometry())
            k_odom += 1
        ws.wait(duration(milliseconds=2))
        for c in cmd.take():
            if pending is not None and (c.linear.x == 0.0) == pending[1]:
                lat.append((time.monotonic_ns() - pending[0]) / 1e6)
                pending = None
    out.put(lat[2:])  # the first scans may come before the evaluation starts
    node.close()


def fsm_loop(seconds: float) -> list[float]:
    from pathlib import Path

    from dse_cli import config as cfgmod
    from dse_cli.genome import genome_to_dict
    from dse_cli.records import EvalRequest
    from dse_cli.ros2.target import evaluate
    from dse_cli.ros2.targets import Ros2Target
    from dse_cli.run.evaluate import fixed_behaviour_genome, prepare

    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    child = ctx.Process(target=_robot, args=(DOMAIN + 1, seconds, out))
    child.start()
    cfg = cfgmod.load(None, {"world": "arena_empty", "seed": 1, "time_eval": seconds}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    genome = genome_to_dict(fixed_behaviour_genome(prep, "forward"))
    evaluate(prep, Ros2Target("bench", "/bench", DOMAIN + 1, watchdog_s=5.0), [EvalRequest(0, genome, 1, 0)],
             notify=lambda line: None)
    lat = out.get(timeout=60)
    child.join(30)
    return lat


def bench_ros2(quick: bool) -> None:
    n, seconds = (200, 5.0) if quick else (1000, 20.0)
    lat = transport(n)
    print(f"ros2 transport, loopback: scan (360 rays) -> TwistStamped echo round trip over {len(lat)} samples: "
          f"p50 {statistics.median(lat):.2f} ms, p99 {_pct(lat, 0.99):.2f} ms, max {max(lat):.2f} ms")
    lat = fsm_loop(seconds)
    print(f"ros2 target, loopback: scan -> dse's next cmd_vel (FSM at time_cycle 10 ms) over {len(lat)} scans: "
          f"p50 {statistics.median(lat):.2f} ms, p99 {_pct(lat, 0.99):.2f} ms, max {max(lat):.2f} ms")
    bench_real_peer(quick, load=False)
    bench_real_peer(quick, load=True)


SPIN = {"format": "dse-fsm", "version": 1, "behaviour_set": "basic_4", "start": "spin",
        "states": {"spin": {"behaviour": "left"}}, "transitions": []}  # never blocked by an obstacle


def _pct_or_nan(values: list[float], q: float) -> float:
    return _pct(values, q) if values else float("nan")


def real_peer(distro: str, seconds: float, tmp: Any) -> dict[str, float] | str:
    """dse against a real rclpy of `distro` (.venv-ros2/DISTRO, as `make test` installs it), on
    loopback: (1) a rclpy controller on serve-ros2, its received rates and how far the simulated time
    ran ahead of the wall clock; (2) dse's ros2 target driving a rclpy TurtleBot3 with a one-state
    genome for `seconds`: the period of the commands the robot received (p50, p99), their count, and
    the driven fraction of time_eval (first to last non-zero command, at the robot)."""
    import json
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    py = root / ".venv-ros2" / distro / "bin" / "python"
    if not (root / ".venv-ros2" / distro / ".installed").exists():
        return f"ROS 2 {distro} is not installed (make ros2-peers)"
    peer = [str(py), str(root / "tests" / "ros2peer" / "peer.py")]
    dom = DOMAIN + 2 + ("kilted", "jazzy").index(distro)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("FASTDDS_", "FASTRTPS_", "ROS_"))}
    env["FASTDDS_DEFAULT_PROFILES_FILE" if distro == "kilted" else "FASTRTPS_DEFAULT_PROFILES_FILE"] = \
        str(root / "tests" / "ros2peer" / "fastdds_loopback.xml")
    env["ROS_DOMAIN_ID"] = str(dom)
    dse = str(Path(sys.executable).parent / "dse")
    srv = subprocess.Popen([dse, "serve-ros2", "--world", "arena_gate", "--namespace", "/bp", "--domain-id", str(dom),
                            "--no-noise"], stderr=subprocess.PIPE, text=True)
    assert srv.stderr is not None
    srv.stderr.readline()
    drive = subprocess.run([*peer, "drive", "/bp", "--duration-s", str(seconds), "--speed", "0.1"], env=env,
                           capture_output=True, text=True, timeout=seconds + 120)
    srv.send_signal(signal.SIGTERM)
    srv.communicate(timeout=60)
    got = json.loads(drive.stdout.splitlines()[-1])
    genome, targets, report = tmp / "spin.json", tmp / "targets.json", tmp / f"robot_{distro}.json"
    genome.write_text(json.dumps(SPIN))
    targets.write_text(json.dumps([{"name": "tb3", "type": "ros2", "namespace": "/br", "domain_id": dom}]))
    robot = subprocess.Popen([*peer, "robot", "/br", "--report", str(report)], env=env, stdout=subprocess.PIPE,
                             text=True)
    assert robot.stdout is not None
    robot.stdout.readline()
    subprocess.run([dse, "test-eval", str(genome), "--world", "arena_empty", "--targets", str(targets), "--time-eval",
                    str(seconds)], capture_output=True, timeout=seconds + 120)
    robot.send_signal(signal.SIGTERM)
    robot.communicate(timeout=60)
    rob = json.loads(report.read_text())
    moving = [t for t, (v, w) in zip(rob["times"], rob["commands"]) if v or w]
    gaps = [1000 * (b - a) for a, b in zip(moving, moving[1:])]
    return {"scan_hz": got["scan_hz"], "odom_hz": got["odom_hz"], "sim_ahead_s": got["sim_ahead_s"],
            "period_p50_ms": statistics.median(gaps) if gaps else float("nan"),
            "period_p99_ms": _pct_or_nan(gaps, 0.99), "commands": len(moving),
            "driven": (moving[-1] - moving[0]) / seconds if len(moving) > 1 else 0.0}


def bench_real_peer(quick: bool, load: bool) -> None:
    """The real-peer measurements for each distro, idle or (load) beside two busy loops, one per core."""
    import subprocess
    import tempfile
    from pathlib import Path

    seconds = 5.0 if quick else 10.0
    busy = [subprocess.Popen(["sh", "-c", "while :; do :; done"]) for _ in range(2)] if load else []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for distro in ("kilted", "jazzy"):
                r = real_peer(distro, seconds, Path(tmp))
                where = f"ROS 2 {distro} (rclpy, Fast DDS), loopback{', both cores busy' if load else ''}"
                if isinstance(r, str):
                    print(f"{where}: skipped, {r}")
                    continue
                print(f"{where}: serve-ros2 -> rclpy scan {r['scan_hz']:.2f} Hz, odom {r['odom_hz']:.2f} Hz, "
                      f"simulated time at most {r['sim_ahead_s']:.3f} s ahead of the wall clock; ros2 target -> "
                      f"rclpy robot: command period p50 {r['period_p50_ms']:.1f} ms, p99 {r['period_p99_ms']:.1f} "
                      f"ms over {r['commands']} commands, driven {100 * r['driven']:.1f} % of time_eval "
                      f"({seconds:g} s)")
    finally:
        for p in busy:
            p.kill()
            p.wait()

"""A ros2 robot as a world of the coordinator: one process, one slot, evaluations in real time.

It speaks the world processes' protocol (dse_cli/backends/worldproc.py): ("ready", pid) once the robot has
matched on DDS (or ("error", message) when it cannot), then ("result", 0, EvalResult) per request.
Unlike a PyBullet world it is never killed on a deadline: its evaluation enforces time_timeout and
the topic watchdog itself, and a SIGKILL would leave the robot with its last command. To stop it
the coordinator sends SIGTERM, which runs the safety stop (zero velocity) first; the process also asks
the kernel for SIGTERM (not SIGKILL) when the coordinator dies. Ctrl-C is the coordinator's.
A manual reset waits for ``<ns>/dse_ready`` (a world process has no terminal).
"""

from __future__ import annotations

import os
import signal
import sys
from multiprocessing.connection import Connection
from typing import Any

from ..backends.local import ProcessWorld
from ..proctree import die_with_parent

PARENT_CHECK_S = 0.5


class RobotProcess(ProcessWorld):
    """The coordinator's handle of a robot process: a ProcessWorld that is stopped with SIGTERM."""

    def __init__(self, ctx: Any, name: str, target: dict[str, Any], cfg_data: dict[str, Any]):
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=main, args=(child, target, cfg_data, os.getpid()),
                                   name=f"dse-robot-{name}", daemon=True)
        self.process.start()
        child.close()
        self.sentinel: Any = self.process.sentinel
        self.interrupted = False

    def stop(self) -> None:
        super().stop()
        if self.process.is_alive():  # mid-evaluation it does not read the pipe: SIGTERM stops it safely
            self.process.terminate()

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.terminate()  # the safety stop first
            self.process.join(5)
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()


# complexity over 10: a process entry point: start-up, the request loop and every way out (SIGTERM, EOF, errors) in one
# place
def main(conn: Connection, target: dict[str, Any], cfg_data: dict[str, Any], parent_pid: int) -> None:  # noqa: C901
    die_with_parent(signal.SIGTERM)  # the coordinator's death stops the robot
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if os.getppid() != parent_pid:
        return
    from .. import config as cfgmod
    from ..episodes.assembly import prepare
    from ..errors import DseError, Interrupted
    from .target import RobotEvaluator, sigterm_stops
    from .targets import Ros2Target

    def notify(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    robot = None
    try:
        with sigterm_stops():
            try:
                cfg = cfgmod.from_mapping(cfg_data, "robot process")
                robot = RobotEvaluator(prepare(cfg), Ros2Target(**target), notify)
            except DseError as exc:
                conn.send(("error", str(exc)))
                return
            conn.send(("ready", os.getpid()))
            while True:
                if not conn.poll(PARENT_CHECK_S):
                    if os.getppid() != parent_pid:
                        return
                    continue
                msg = conn.recv()
                if msg[0] == "stop":
                    return
                for slot, request in msg[1]:
                    result = robot.evaluate([request])[0]
                    if robot.lost:  # the coordinator runs it on a world and goes on without the robot
                        conn.send(("lost", slot, robot.lost))
                        return
                    conn.send(("result", slot, result))
    except (EOFError, BrokenPipeError, ConnectionResetError, Interrupted, KeyboardInterrupt):  # SigTerm too
        return
    except DseError as exc:
        try:
            conn.send(("error", str(exc)))
        except OSError:
            pass
    finally:
        if robot is not None:
            robot.close()

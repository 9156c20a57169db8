"""`dse serve-ros2`: a simulated TurtleBot3 as a ROS 2 robot (the ros2 target's test double, and a
TurtleBot3 that ROS 2 nodes can drive, far faster to start than Gazebo)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..errors import ConfigError, Interrupted
from .app import ConfigOpt, NoiseOpt, PhysicsOpt, SeedOpt, WorldOpt, WorldsDirOpt, app, err, load_prepared, user_errors


def parse_rate(text: str) -> float:
    if text == "real-time":
        return 1.0
    try:
        rate = float(text)
    except ValueError:
        rate = -1.0
    if not 0.01 <= rate <= 1000:
        raise ConfigError(f"--rate: '{text}' is neither real-time nor a factor from 0.01 to 1000 (simulated "
                          "seconds per wall second)")
    return rate


@app.command("serve-ros2")
@user_errors
def serve_ros2(
    world: WorldOpt = None, worlds_dir: WorldsDirOpt = None, config: ConfigOpt = None,
    namespace: Annotated[str, typer.Option(help="ROS 2 namespace of the robot's topics ('/' for /scan, /odom, "
                                           "/cmd_vel)")] = "/",
    domain_id: Annotated[int, typer.Option(min=0, max=232, help="DDS domain (the ROS_DOMAIN_ID of the nodes that "
                                           "talk to it; not read from the environment)")] = 0,
    network: Annotated[str, typer.Option(help="loopback (this machine only) or lan (with --interface)")] = "loopback",
    interface: Annotated[str, typer.Option(help="network interface of the lan profile, e.g. wlan0")] = "",
    rate: Annotated[str, typer.Option(help="real-time, or a factor: simulated seconds per wall second")]
    = "real-time",
    cmd_vel: Annotated[str, typer.Option(help="cmd_vel message: twist (ROS 2 Humble) or twist_stamped")] = "twist",
    cmd_vel_timeout_s: Annotated[float, typer.Option(min=0.0, help="stop the wheels when no cmd_vel came for this "
                                                     "long (s); 0 holds the last command, as Gazebo does")] = 0.0,
    duration_s: Annotated[float, typer.Option(min=0.0, help="stop after this much simulated time (s); 0 runs "
                                              "until Ctrl-C or SIGTERM")] = 0.0,
    bag: Annotated[Optional[Path], typer.Option(help="record scan, odom and cmd_vel to this rosbag2 (MCAP) "
                                                "folder (sim time)")] = None,
    physics: PhysicsOpt = None, seed: SeedOpt = None, noise: NoiseOpt = None,
) -> None:
    """Serve a simulated TurtleBot3 over ROS 2 (DDS): publishes scan, odom and /clock, obeys cmd_vel."""
    from ..ros2 import require
    from ..ros2.targets import Ros2Target, parse

    require()
    from ..ros2.bag import check_free

    check_free(bag)
    for flag, value in (("--duration-s", duration_s), ("--cmd-vel-timeout-s", cmd_vel_timeout_s)):
        if not math.isfinite(value):
            raise ConfigError(f"{flag}: {value} is not a number of seconds; give a finite one (0 means none)")
    target: Ros2Target = parse({"name": "serve-ros2", "type": "ros2", "namespace": namespace, "domain_id": domain_id,
                                "network": network, "interface": interface, "cmd_vel": cmd_vel}, "serve-ros2")
    factor = parse_rate(rate)
    prep = load_prepared(config, world=world, worlds_dir=worlds_dir, physics=physics, seed=seed, noise=noise)
    from ..ros2.bag import open_bag
    from ..ros2.serve import ServeOptions, serve

    opts = ServeOptions(target.namespace, target.domain_id, target.network, target.interface, factor, cmd_vel,
                        cmd_vel_timeout_s, duration_s)
    from ..ros2.target import sigterm_stops

    def say(line: str) -> None:
        err.print(line, markup=False, soft_wrap=True)

    with open_bag(bag) as record, sigterm_stops():
        try:
            steps, slips = serve(prep, opts, on_ready=say, record=record, notify=say)
        except (KeyboardInterrupt, Interrupted):
            say("serve-ros2: stopped")
            return
    behind = f" ({slips} time(s) more than a cycle behind real time: the machine is busy)" if slips else ""
    say(f"serve-ros2: simulated {steps * prep.cfg.time_cycle:g} s{behind}")

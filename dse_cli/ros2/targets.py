"""The `ros2` entries of eval_targets.json, checked before anything moves (this module imports no DDS).

    {"name": "tb3_0", "type": "ros2", "namespace": "/tb3_0", "domain_id": 30, "network": "lan",
     "interface": "wlan0", "cmd_vel": "twist", "reset": "manual"}

The original's ``"type": "real"`` is a ros2 target with every default: namespace "/" (topics /scan,
/odom, /cmd_vel, as a single TurtleBot3 or its Gazebo twin publishes them), domain 0, loopback.
A ``ros2`` entry names its namespace ("/" for none), so that a robot is never driven by accident.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError, closest

NETWORKS = ("loopback", "lan")
QOS_KINDS = ("best_effort", "reliable")
CMD_VEL = ("twist", "twist_stamped")
RESETS = ("manual", "drive_back", "none")
ZERO_RANGES = ("near", "far")
MAX_DOMAIN_ID = 232  # the highest DDS domain id whose UDP ports fit; ROS 2 suggests 0-101
NAMESPACE = re.compile(r"^/([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?$")
# ROS 2 limits a full topic name to 247 characters (rmw's 255 - 8); dse's longest topic under the
# namespace is <ns>/dse_state
MAX_NAMESPACE = 247 - len("/dse_state")
KEYS = ("name", "type", "namespace", "domain_id", "network", "interface", "cmd_vel", "reset", "scan_qos",
        "odom_qos", "cmd_vel_qos", "world", "discovery_timeout_s", "watchdog_s", "zero_range")


@dataclass(frozen=True)
class Ros2Target:
    name: str
    namespace: str = "/"
    domain_id: int = 0
    network: str = "loopback"
    interface: str = ""
    cmd_vel: str = "twist"
    reset: str = "manual"
    scan_qos: str = "best_effort"  # the LDS driver's sensor-data QoS; a best-effort reader also matches reliable
    odom_qos: str = "best_effort"
    cmd_vel_qos: str = "reliable"  # turtlebot3_node and Gazebo read cmd_vel reliable
    world: str = ""  # the arena a fitness may read (a gate), when the robot stands in one dse knows
    discovery_timeout_s: float = 10.0
    watchdog_s: float = 1.0  # no scan (or odom) for this long: FAIL "lidar silent"
    # what a 0.0 range means: "near" (closer than range_min, dse's and serve-ros2's convention) or "far"
    # (no return: the LDS-01 driver reports 0.0 for every invalid reading, most of them nothing in range)
    zero_range: str = "near"

    def label(self) -> str:
        via = "loopback" if self.network == "loopback" else f"lan on {self.interface}"
        return f"{self.name} (ROS 2 {self.namespace}, domain {self.domain_id}, {via})"


def is_ros2(entry: dict[str, Any]) -> bool:
    return entry.get("type") in ("ros2", "real")


# complexity over 10: a targets entry: one check per key, each a one-line message naming it
def parse(entry: dict[str, Any], where: str) -> Ros2Target:  # noqa: C901
    """A checked Ros2Target from one entry (`where` = 'FILE: targets[i]'), or a one-line ConfigError."""
    from dataclasses import fields

    unknown = [k for k in entry if k not in KEYS]
    if unknown:
        raise ConfigError(f"{where}: unknown key '{unknown[0]}'{closest(unknown[0], list(KEYS))}; "
                          f"a ros2 target takes: {', '.join(KEYS)}")
    values: dict[str, Any] = {}
    if entry["type"] == "ros2" and "namespace" not in entry:
        raise ConfigError(f"{where}: a ros2 target needs its \"namespace\" (e.g. \"/tb3_0\", or \"/\" for a "
                          "robot whose topics are /scan, /odom and /cmd_vel)")
    types = {f.name: f.type for f in fields(Ros2Target)}
    for k, v in entry.items():
        if k == "type":
            continue
        want = types[k]
        if want == "int" and (isinstance(v, bool) or not isinstance(v, int)):
            raise ConfigError(f"{where}.{k}: expected a whole number, got {v!r}")
        if want == "float" and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ConfigError(f"{where}.{k}: expected a number of seconds, got {v!r}")
        if want == "str" and not isinstance(v, str):
            raise ConfigError(f"{where}.{k}: expected a string, got {v!r}")
        values[k] = float(v) if want == "float" else v
    if isinstance(values.get("namespace"), str) and not values["namespace"].startswith("/"):
        values["namespace"] = "/" + values["namespace"]  # 'tb3_0' is /tb3_0, as ROS 2's tools take it
    t = Ros2Target(**values)
    if len(t.namespace) > MAX_NAMESPACE:
        raise ConfigError(f"{where}.namespace: {len(t.namespace)} characters is too long; ROS 2 topic names "
                          f"stop at 247 characters, so a namespace here has at most {MAX_NAMESPACE}")
    if not NAMESPACE.match(t.namespace):
        raise ConfigError(f"{where}.namespace: '{entry.get('namespace', t.namespace)}' is not a ROS 2 namespace; "
                          "write it like "
                          "\"/tb3_0\" or \"tb3_0\" (letters, digits, _ and /)")
    if not 0 <= t.domain_id <= MAX_DOMAIN_ID:
        raise ConfigError(f"{where}.domain_id: {t.domain_id} is out of range 0-{MAX_DOMAIN_ID} (ROS 2 suggests "
                          "0-101; use the robot's ROS_DOMAIN_ID)")
    for key, allowed in (("network", NETWORKS), ("cmd_vel", CMD_VEL), ("reset", RESETS), ("scan_qos", QOS_KINDS),
                         ("odom_qos", QOS_KINDS), ("cmd_vel_qos", QOS_KINDS), ("zero_range", ZERO_RANGES)):
        v = getattr(t, key)
        if v not in allowed:
            raise ConfigError(f"{where}.{key}: '{v}' is not one of {', '.join(allowed)}{closest(v, allowed)}")
    if t.network == "lan":
        if not t.interface:
            raise ConfigError(f"{where}.interface: network \"lan\" needs the network interface that reaches the "
                              "robot (e.g. \"wlan0\"; see `ip link`)")
        check_interface(t.interface, f"{where}.interface")
    elif t.interface not in ("", "lo"):
        raise ConfigError(f"{where}.interface: the loopback network uses only lo; for '{t.interface}' set "
                          "\"network\": \"lan\"")
    for key, lo in (("discovery_timeout_s", 0.1), ("watchdog_s", 0.05)):
        if not lo <= getattr(t, key) <= 3600:
            raise ConfigError(f"{where}.{key}: {getattr(t, key):g} is out of range {lo:g}-3600 s")
    return t


def check_interface(interface: str, where: str) -> None:
    import socket

    known = [name for _, name in socket.if_nameindex()]
    if interface not in known:
        raise ConfigError(f"{where}: network interface '{interface}' does not exist on this machine; it has "
                          f"{', '.join(known)} (see `ip link`)")


def robots_of(cfg: Any) -> list[dict[str, Any]]:
    """The ros2 robots of cfg.file_targets as the coordinator takes them (evolve --targets): each a world
    of one slot beside the run's PyBullet worlds. Its sim entries are the run's own worlds and are left
    out; a swarm or shared layout cannot include a robot."""
    import dataclasses

    if not cfg.file_targets:
        return []
    robots = [dataclasses.asdict(t["ros2"]) for t in load_targets(Path(cfg.file_targets)) if "ros2" in t]
    if robots and (cfg.eval_mode == "swarm" or cfg.layout == "shared"):
        raise ConfigError(f"file_targets: {cfg.file_targets}: ros2 robots evaluate one genome each; they cannot "
                          "take part in eval_mode swarm or layout shared")
    return robots


def load_targets(path: Path) -> list[dict[str, Any]]:
    """eval_targets.json: a list (or {"targets": [...]}) of {"name", "type": "sim" | "ros2" | "real", …}; a
    ros2 entry (or "real", a ros2 one with defaults) is checked whole here and carried as its "ros2" key."""
    from ..reading import read_json

    data = read_json(path, "targets file", error=ConfigError)
    targets = data.get("targets") if isinstance(data, dict) else data
    if not isinstance(targets, list) or not targets:
        raise ConfigError(f"{path}: expected a non-empty list of targets (or {{\"targets\": [...]}})")
    for i, t in enumerate(targets):
        kinds = ("sim", "ros2", "real")
        if not isinstance(t, dict) or t.get("type") not in kinds or not isinstance(t.get("name"), str):
            raise ConfigError(f"{path}: targets[{i}]: expected {{\"name\": str, \"type\": \"sim\", \"ros2\" or "
                              f"\"real\"}}{_type_hint(t)}")
        if "world" in t and not isinstance(t["world"], str):
            raise ConfigError(f"{path}: targets[{i}].world: expected a world name")
    out = [dict(t, ros2=parse(t, f"{path}: targets[{i}]")) if is_ros2(t) else t
           for i, t in enumerate(targets)]
    if any("ros2" in t for t in out):
        from . import require

        require()
    return out


def _type_hint(t: Any) -> str:
    kind = t.get("type") if isinstance(t, dict) else None
    return f" (unknown type {kind!r})" if isinstance(kind, str) else ""

"""Behaviour sets: named velocity commands with an obstacle stop (the original's basic_drive), and wall followers.

A behaviour set is data, a TOML file: the shipped ones are found by name in
``templates/behaviours/``, a user's by path. See templates/behaviours/basic_4.toml.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import read_toml
from .errors import ConfigError, closest
from .resources import template

FOLLOW_SIDES = {"": 0, "left": 1, "right": -1}


@dataclass(frozen=True)
class Behaviour:
    name: str
    vel_linear: float  # m/s
    vel_angular: float  # rad/s, positive turns left
    index_obstacle: int  # scan index the obstacle check looks at (0 ahead, counter-clockwise)
    dist_obstacle: float  # m; 0 disables the check
    num_obstacle_med: int  # scan values around index_obstacle to take the median of
    # a reactive behaviour: keep a wall on this side ("left", "right"; "" a fixed command) at dist_follow m,
    # turning gain_follow rad/s per m of error, at most |vel_angular| rad/s (episodes/cycle.follow_command)
    follow: str = ""
    dist_follow: float = 0.3
    gain_follow: float = 2.0

    @property
    def side(self) -> int:
        """+1 keeps the wall on the left, -1 on the right, 0 drives (vel_linear, vel_angular) as given."""
        return FOLLOW_SIDES[self.follow]

    def indices(self, num_rays: int) -> np.ndarray:
        half = self.num_obstacle_med // 2
        return (self.index_obstacle + np.arange(-half, self.num_obstacle_med - half)) % num_rays

    def sees_obstacle(self, ranges: np.ndarray, idx: np.ndarray) -> bool:
        """Median of the checked scan values below dist_obstacle (a too-close 0.0 counts as close)."""
        return self.dist_obstacle > 0 and float(np.median(ranges[idx])) < self.dist_obstacle


@dataclass(frozen=True)
class BehaviourSet:
    name: str
    path: Path
    behaviours: tuple[Behaviour, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.behaviours)

    def get(self, name: str) -> Behaviour:
        for b in self.behaviours:
            if b.name == name:
                return b
        raise ConfigError(f"behaviour set '{self.name}': unknown behaviour '{name}'"
                          f"{closest(name, self.names)}; known: {', '.join(self.names)}")


def find_behaviour_set(name: str, relative_to: Path | None = None) -> Path:
    if name.endswith(".toml"):
        path = Path(name)
        if not path.is_absolute() and relative_to is not None:
            path = relative_to / path
        if not path.is_file():
            raise ConfigError(f"behaviour set file {path} not found")
        return path
    path = template(f"behaviours/{name}.toml")
    if not path.is_file():
        known = sorted(q.stem for q in template("behaviours").glob("*.toml"))
        raise ConfigError(f"behaviour set '{name}' not found{closest(name, known)}; known: "
                          f"{', '.join(known)} (or give the path of a .toml file)")
    return path


def _int(path: Path, where: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{path}: {where}: expected a whole number from {lo} to {hi}, got {value!r}")
    return value


def _num(path: Path, where: str, value: object, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not lo <= value <= hi:
        raise ConfigError(f"{path}: {where}: expected a number from {lo:g} to {hi:g}, got {value!r}")
    return float(value)


def load_behaviour_set(name: str, relative_to: Path | None = None) -> BehaviourSet:
    path = find_behaviour_set(name, relative_to)
    data = read_toml(path)
    if data.get("format") != "dse-behaviours" or data.get("version") != 1:
        raise ConfigError(f"{path}: expected format = \"dse-behaviours\" and version = 1")
    allowed_top = {"format", "version", "description", "dist_obstacle", "num_obstacle_med", "behaviours"}
    for k in data:
        if k not in allowed_top:
            raise ConfigError(f"{path}: {k}: unknown key{closest(k, allowed_top)}")
    dist = _num(path, "dist_obstacle", data.get("dist_obstacle", 0.25), 0, 3.5)
    med = _int(path, "num_obstacle_med", data.get("num_obstacle_med", 3), 1, 359)
    table = data.get("behaviours")
    if not isinstance(table, dict) or not table:
        raise ConfigError(f"{path}: behaviours: expected at least one [behaviours.NAME] table")
    return BehaviourSet(path.stem, path, tuple(_behaviour(path, bname, b, dist, med) for bname, b in table.items()))


KEYS = {"vel_linear", "vel_angular", "index_obstacle", "dist_obstacle", "num_obstacle_med", "follow", "dist_follow",
        "gain_follow"}


def _behaviour(path: Path, bname: str, b: object, dist: float, med: int) -> Behaviour:
    """One [behaviours.NAME] table, checked (the set's dist_obstacle and num_obstacle_med as defaults)."""
    where = f"behaviours.{bname}"
    if not isinstance(b, dict):
        raise ConfigError(f"{path}: {where}: expected a table")
    for k in b:
        if k not in KEYS:
            raise ConfigError(f"{path}: {where}.{k}: unknown key{closest(k, KEYS)}; allowed: {', '.join(sorted(KEYS))}")
    follow = b.get("follow", "")
    if "follow" in b and follow not in ("left", "right"):  # (a list or table is not in it either)
        raise ConfigError(f"{path}: {where}.follow: expected \"left\" or \"right\" (the side to keep a wall on), "
                          f"got {follow!r}")
    # a follower has no obstacle stop unless it asks for one: the set's 0.25 m would stop it for good in
    # front of a wall before it turns away from it (at 0.7 dist_follow)
    beh = Behaviour(bname, _num(path, f"{where}.vel_linear", b.get("vel_linear", 0.0), -0.22, 0.22),
                    _num(path, f"{where}.vel_angular", b.get("vel_angular", 0.0), -2.84, 2.84),
                    _int(path, f"{where}.index_obstacle", b.get("index_obstacle", 0), 0, 359),
                    _num(path, f"{where}.dist_obstacle", b.get("dist_obstacle", 0.0 if follow else dist), 0, 3.5),
                    _int(path, f"{where}.num_obstacle_med", b.get("num_obstacle_med", med), 1, 359), follow,
                    # at most 1 m: the side's nearest return must be able to read farther than 3 dist_follow
                    # (no wall: straight on) within the lidar's 3.5 m
                    _num(path, f"{where}.dist_follow", b.get("dist_follow", 0.3), 0.05, 1.0),
                    _num(path, f"{where}.gain_follow", b.get("gain_follow", 2.0), 0.0, 50.0))
    if follow and beh.vel_angular <= 0:
        raise ConfigError(f"{path}: {where}.vel_angular: a follow behaviour turns at most vel_angular rad/s; "
                          f"give it a positive number (e.g. 1.0)")
    if follow and beh.vel_linear <= 0:
        raise ConfigError(f"{path}: {where}.vel_linear: a follow behaviour drives forward along the wall; "
                          f"give it a positive speed (e.g. 0.2)")
    if not follow and any(k in b for k in ("dist_follow", "gain_follow")):
        raise ConfigError(f"{path}: {where}: dist_follow and gain_follow are for a follow behaviour; "
                          f"add follow = \"left\" or \"right\", or remove them")
    return beh

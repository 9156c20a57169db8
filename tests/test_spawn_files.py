"""Spawn poses from the YAML files labs keep beside their worlds (--spawn-file, the spawn_file config
key, a world file's spawn_file key); "outside the arena" names the arena's bounds; the spawn jitter
is bounded and checked against the obstacles after it is drawn."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.cli import app
from dse_cli.episodes.spawn import JITTER_MAX_SIGMA, jittered
from dse_cli.errors import ConfigError, WorldError
from dse_cli.sim.placement import read_pose_file
from dse_cli.sim.worldspec import Noise, load_world

ROOM = str(Path(__file__).parent / "fixtures" / "worlds" / "room.world")


def cli(*args: str):
    return CliRunner().invoke(app, list(args))


@pytest.mark.parametrize("text, poses", [
    ("- [0.5, -0.5, 1.57]\n- [1.0, 0.0]\n", [(0.5, -0.5, 1.57), (1.0, 0.0, 0.0)]),
    ("- {x: 0.5, y: -0.5, yaw: 1.57}\n- {x: 1, y: 0, z: 0.01}\n", [(0.5, -0.5, 1.57), (1.0, 0.0, 0.0)]),
    # as launch files pass them: strings, x_pose/y_pose, Gazebo's -Y for yaw
    ("robots:\n  - {name: tb3_0, x_pose: '-0.5', y_pose: '0.25', Y: '0.1'}\n", [(-0.5, 0.25, 0.1)]),
    ("tb3_0: {x: 0.1, y: 0.2, yaw: 0.3}\ntb3_1: {x: -0.1, y: -0.2, yaw: -0.3}\n",
     [(0.1, 0.2, 0.3), (-0.1, -0.2, -0.3)]),
    ("x: 0.5\ny: 0.25\n", [(0.5, 0.25, 0.0)]),
])
def test_pose_file_forms(tmp_path, text, poses):
    (tmp_path / "p.yaml").write_text(text)
    assert read_pose_file(tmp_path / "p.yaml", "spawn_file") == tuple(poses)


@pytest.mark.parametrize("text, expect", [
    ("- [0.5]\n", "pose 1: expected [x, y, yaw]"),
    ("- {x: 1}\n", "pose 1: has no 'y'"),
    ("- {x: one, y: 0}\n", "pose 1.x: expected a number, got 'one'"),
    ("- [.nan, 0, 0]\n", "expected a finite number"),
    ("hello\n", "holds no spawn poses"),
    ("a: &a [1, 2]\nb: *a\n", "YAML alias"),
])
def test_bad_pose_files_are_one_line(tmp_path, text, expect):
    (tmp_path / "p.yaml").write_text(text)
    with pytest.raises(WorldError) as e:
        read_pose_file(tmp_path / "p.yaml", "spawn_file")
    assert expect in str(e.value) and str(tmp_path / "p.yaml") in str(e.value)


def test_spawn_file_config_key_replaces_the_worlds_spawn_poses(tmp_path):
    from dse_cli.episodes.assembly import prepare

    (tmp_path / "p.yaml").write_text("- {x: 0.0, y: 1.0, yaw: 0.5}\n- {x: 0.5, y: 0.5, yaw: 0.0}\n")
    prep = prepare(cfgmod.load(None, {"world": ROOM, "spawn_file": str(tmp_path / "p.yaml")}))
    assert prep.world.spawn == ((0.0, 1.0, 0.5), (0.5, 0.5, 0.0))
    with pytest.raises(ConfigError, match="spawn and spawn_file both give spawn poses"):
        prepare(cfgmod.load(None, {"world": ROOM, "spawn_file": str(tmp_path / "p.yaml"), "spawn": "0,0,0"}))
    (tmp_path / "far.yaml").write_text("- [9.0, 0.0, 0.0]\n")
    with pytest.raises(ConfigError) as e:
        prepare(cfgmod.load(None, {"world": ROOM, "spawn_file": str(tmp_path / "far.yaml")}))
    assert "spawn_file: pose 1 (9, 0) lies outside the arena of world 'room' (x -2.101 .. 2.101 m, " \
           "y -1.601 .. 1.601 m)" in str(e.value)


def test_world_toml_spawn_file_key(tmp_path):
    (tmp_path / "p.yaml").write_text("- [0.0, 1.0, 0.5]\n")
    (tmp_path / "w.toml").write_text(f'format = "dse-world"\nversion = 1\nbase = "{ROOM}"\nspawn_file = "p.yaml"\n')
    assert load_world(str(tmp_path / "w.toml")).spawn == ((0.0, 1.0, 0.5),)
    (tmp_path / "both.toml").write_text(f'format = "dse-world"\nversion = 1\nbase = "{ROOM}"\nspawn_file = "p.yaml"\n'
                                        "[[spawn]]\npose = [0.0, 0.0, 0.0]\n")
    with pytest.raises(WorldError, match="spawn_file and \\[\\[spawn\\]\\] both give spawn poses"):
        load_world(str(tmp_path / "both.toml"))
    (tmp_path / "far.yaml").write_text("- [0.0, 7.5, 0.0]\n")
    (tmp_path / "far.toml").write_text(f'format = "dse-world"\nversion = 1\nbase = "{ROOM}"\nspawn_file = "far.yaml"\n')
    with pytest.raises(WorldError) as e:
        load_world(str(tmp_path / "far.toml"))
    assert "spawn_file far.yaml: pose 1: (0, 7.5) lies outside the arena (x -2.101 .. 2.101 m, y -1.601 .. 1.601 m)" \
        in str(e.value)


@pytest.mark.sim
def test_world_check_with_a_spawn_file_gives_the_arena_bounds(tmp_path):
    (tmp_path / "p.yaml").write_text("- [0.0, 1.0, 0.0]\n- [5.0, 1.0, 0.0]\n")
    r = cli("world", "check", ROOM, "--spawn-file", str(tmp_path / "p.yaml"))
    assert r.exit_code == 1
    assert "spawn pose 1 (5.000, 1.000, 0.000) lies outside the arena (x -2.101 .. 2.101 m, y -1.601 .. 1.601 m)" \
        in r.output, r.output
    assert "spawn pose 0 (0.000, 1.000, 0.000) lies outside" not in r.output


def test_jitter_draws_are_cut_at_three_sigma():
    noise = Noise(spawn_xy_m=0.02, spawn_yaw_rad=0.02)
    x, y, th = jittered((1.0, 2.0, 0.5), np.array([10.0, -0.5, -7.0]), noise, lambda *p: 1.0)
    assert (x, y, th) == pytest.approx((1.0 + JITTER_MAX_SIGMA * 0.02, 2.0 - 0.5 * 0.02, 0.5 - JITTER_MAX_SIGMA * 0.02))
    assert jittered((1.0, 2.0, 0.5), np.array([0.3, 0.2, 0.1]), noise, lambda *p: 1.0) == \
        pytest.approx((1.0 + 0.3 * 0.02, 2.0 + 0.2 * 0.02, 0.5 + 0.1 * 0.02))


@pytest.mark.sim
def test_jitter_never_puts_the_robot_inside_a_wall(tmp_path):
    """A spawn pose touching a wall, and draws that push into it: the robot starts outside the wall."""
    from dse_cli.episodes.spawn import clearance_of
    from dse_cli.sim import robot
    from dse_cli.sim.world import World

    front = robot.BODY_OFFSET_X_M + robot.HALF[0]  # the burger's body reaches this far ahead of its axle
    x = 1.0 - front - 0.001  # 1 mm from the wall's face at x = 1
    (tmp_path / "w.toml").write_text('format = "dse-world"\nversion = 1\n[arena]\nsize_m = [2.0, 2.0]\n'
                                     f"[[spawn]]\npose = [{x}, 0.0, 0.0]\n")
    spec = load_world(str(tmp_path / "w.toml"))
    world = World(spec, 1)
    try:
        clear = clearance_of(world, 0)
        assert 0.0 <= clear(x, 0.0, 0.0) < 0.01
        for draws in ([1.5, 0.0, 0.0], [3.0, 2.0, 1.0], [8.0, -8.0, 8.0]):
            p = jittered((x, 0.0, 0.0), np.array(draws), spec.noise, clear)
            assert clear(*p) >= 0.0, (draws, p)
            assert math.hypot(p[0] - x, p[1]) <= JITTER_MAX_SIGMA * spec.noise.spawn_xy_m * math.sqrt(2) + 1e-12
        away = jittered((x, 0.0, 0.0), np.array([-1.0, 0.5, 0.2]), spec.noise, clear)  # away from the wall: as drawn
        assert away == pytest.approx((x - spec.noise.spawn_xy_m, 0.5 * spec.noise.spawn_xy_m,
                                      0.2 * spec.noise.spawn_yaw_rad))
    finally:
        world.close()

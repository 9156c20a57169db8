"""Real Gazebo worlds land where Gazebo puts them. Each fixture under tests/fixtures/gazebo/ was
written for these tests and holds what a real file of its kind holds (a GUI-saved world with
<state>, a Gazebo-7 model-editor box, a ROBOTIS-style gz-sim package with an inch-unit Collada
wall and Fuel includes); each expected number below is worked out by Gazebo classic's rules:

* World::Load applies the first <state>: Model::SetState sets the model's world pose and scale,
  then each link's world pose (gazebo/physics/World.cc, Model.cc, Link.cc);
* a model's scale scales its collision shapes, not their offsets: box size by (x, y, z), cylinder
  radius by max(x, y) and length by z (BoxShape.cc, CylinderShape.cc);
* ColladaLoader scales the loaded scene (node transforms included) by <unit meter> and ignores
  <up_axis>; the SDF <mesh><scale> comes on top (gazebo/common/ColladaLoader.cc, MeshShape.cc).

An obstacle is where Gazebo puts it when each corner of its footprint and its top and bottom lie
within TOL_M of Gazebo's.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import one_state
from typer.testing import CliRunner

from dse_cli.cli import app
from dse_cli.sim.worldspec import ImportOptions, Shape, load_world

GZ = Path(__file__).parent / "fixtures" / "gazebo"
TB3 = GZ / "tb3_package"
TOL_M = 0.01
INCH = 0.0254


def cli(*args: str):
    return CliRunner().invoke(app, list(args))


def corners(x: float, y: float, yaw: float, sx: float, sy: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([(x + c * dx - s * dy, y + s * dx + c * dy)
                     for dx, dy in ((sx / 2, sy / 2), (-sx / 2, sy / 2), (-sx / 2, -sy / 2), (sx / 2, -sy / 2))])


def box_at(shapes: tuple[Shape, ...], x: float, y: float, yaw: float, size: tuple[float, float, float],
           z0: float) -> Shape:
    """The box among `shapes` that lies where Gazebo puts a box of this size and pose (within TOL_M)."""
    want = corners(x, y, yaw, size[0], size[1])
    for s in shapes:
        if s.kind != "box" or math.hypot(s.x - x, s.y - y) > TOL_M:
            continue
        got = corners(s.x, s.y, s.yaw, 2 * s.hx, 2 * s.hy)
        # the same rectangle: every wanted corner has a got corner within TOL_M
        if all(np.min(np.hypot(*(got - w).T)) <= TOL_M for w in want) and abs(s.z0 - z0) <= TOL_M \
                and abs(s.z1 - (z0 + size[2])) <= TOL_M:
            return s
    raise AssertionError(f"no box at ({x}, {y}) yaw {yaw} size {size} from z {z0}; have "
                         f"{[(round(s.x, 3), round(s.y, 3), round(s.yaw, 3), s.hx, s.hy, s.z0, s.z1) for s in shapes]}")


def cylinder_at(shapes: tuple[Shape, ...], x: float, y: float, r: float, z0: float, z1: float) -> Shape:
    for s in shapes:
        if s.kind == "cylinder" and math.hypot(s.x - x, s.y - y) <= TOL_M and abs(s.r - r) <= TOL_M \
                and abs(s.z0 - z0) <= TOL_M and abs(s.z1 - z1) <= TOL_M:
            return s
    raise AssertionError(f"no cylinder r {r} at ({x}, {y}), z {z0}..{z1}")


# --- a world saved from the Gazebo GUI: <state> ----------------------------------------------------
def test_gui_saved_world_takes_the_poses_and_scales_of_its_state():
    w = load_world(str(GZ / "gui_saved.world"))
    assert len(w.static) == 4 and w.meshes == ()  # the ground plane is the floor
    # unit_box: first inserted at (0.5, 0.5), moved, turned and scaled before the save
    box_at(w.static, 3.0, -1.0, 0.5, (1 * 0.2, 1 * 4.0, 1 * 0.5), 0.25 - 0.25)
    # unit_cylinder: radius by max(0.6, 0.4), length by 0.8, about the state's centre height 0.4
    cylinder_at(w.static, -2.0, 1.5, 0.5 * 0.6, 0.4 - 0.4, 0.4 + 0.4)
    # wall_L: the model's state moves both links; Wall_1's own link state nudges it further
    box_at(w.static, 1.33, -0.45, 0.0, (2.0, 0.15, 1.0), 0.0)
    box_at(w.static, 2.3, 0.5, 1.5708, (2.0, 0.15, 1.0), 0.0)
    # the TurtleBot3 starts where the state has it
    assert np.allclose(w.spawn, [(-1.5, -1.0, 1.0)], atol=1e-9)


@pytest.mark.sim
def test_world_show_and_check_say_that_the_state_moved_models():
    r = cli("world", "show", str(GZ / "gui_saved.world"))
    assert r.exit_code == 0, r.output
    notes = [ln for ln in r.output.splitlines() if ln.startswith("note") and "<state>" in ln]
    assert len(notes) == 4, r.output  # unit_box, unit_cylinder, wall_L, the robot; not the ground plane
    assert any("model 'unit_box': the world's <state> moved" in n and "scaled by 0.2 4 0.5" in n for n in notes)
    r = cli("world", "check", str(GZ / "gui_saved.world"))
    assert "note: " in r.output and "model 'wall_L': the world's <state> moved 1.404 m" in r.output, r.output


def test_a_link_scoped_by_its_model_as_gazebo_7_writes_it():
    r = cli("world", "show", str(GZ / "gazebo7_unit_box.world"))
    assert r.exit_code == 0, r.output
    assert "is not static" not in r.output  # <static>1</static> is static
    w = load_world(str(GZ / "gazebo7_unit_box.world"))
    assert len(w.static) == 1  # ground_plane and sun are Gazebo's own
    box_at(w.static, 1.5, -0.2, 0.3, (0.4, 0.6, 0.5), 0.0)  # where its link's state puts it


# --- a ROBOTIS-style gz-sim package --------------------------------------------------------------
def test_robotis_style_world_keeps_its_environment_and_spawns_its_robots():
    w = load_world(str(TB3 / "worlds" / "tb3_like.world"))  # model:// found in the package's models/
    for x, y in ((1, 1), (-1, 1), (1, -1), (-1, -1)):  # the model named turtlebot3_world is scenery
        cylinder_at(w.static, x, y, 0.15, 0.0, 0.5)
    box_at(w.static, 0.5, 0.0, 0.0, (0.2, 0.2, 0.3), 0.0)  # the plugin-driven obstacle, where it starts
    assert len(w.static) == 5
    # robots: a TurtleBot3 by name (its files need not be there), the rover by its wheels and plugin
    assert np.allclose(w.spawn, [(-0.5, 0.3, 0.2), (0.3, -1.3, 1.57)], atol=1e-9)


def test_inch_unit_collada_walls_are_metre_sized_and_stand_on_z():
    w = load_world(str(TB3 / "worlds" / "tb3_like.world"))
    assert len(w.meshes) == 2
    north, south = sorted(w.meshes, key=lambda m: -float(m.vertices[:, 1].mean()))
    # the wall: x -50..50, y -2..2, z 0..20 inches, moved 10 inches along x by its node; then the unit
    for m, scale, y in ((north, 1.0, 2.0), (south, 0.8, -2.0)):
        lo, hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
        want_lo = np.array([-40 * INCH * scale, y - 2 * INCH * scale, 0.0])
        want_hi = np.array([60 * INCH * scale, y + 2 * INCH * scale, 20 * INCH * scale])
        assert np.abs(lo - want_lo).max() <= TOL_M and np.abs(hi - want_hi).max() <= TOL_M, (lo, hi)
    assert w.size_m[0] < 3.0 and w.size_m[1] < 4.2  # not 39.4 times too big


@pytest.mark.sim
def test_fuel_ground_plane_and_sun_load_offline_and_plugins_are_named(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))  # no Fuel cache at all
    r = cli("world", "check", str(TB3 / "worlds" / "tb3_like.world"))
    out = r.output
    assert r.exit_code == 1 and "error" not in out and "not on this machine" not in out, out  # loaded; a problem
    lines = [ln for ln in out.splitlines() if "libobstacles.so" in ln]
    assert len(lines) == 1 and lines[0].startswith("problem: ") and \
        "moving obstacles driven by this plugin stand still; model them as [[moving]]" in lines[0], out
    system = [ln for ln in out.splitlines() if ln.startswith("note: ") and "gz-sim-" in ln]
    assert len(system) == 3, out  # physics, user commands, scene broadcaster: simulator plugins, no problem
    r = cli("world", "show", str(TB3 / "worlds" / "tb3_like.world"))
    assert r.exit_code == 0 and "Fuel model 'Ground Plane': Gazebo's own ground_plane, known offline" in r.output


def test_environment_named_like_a_robot_is_never_empty(tmp_path):
    """Every ROBOTIS environment model's name starts with turtlebot3; only the robots' names make robots."""
    body = "".join(
        f'<model name="{name}"><static>true</static><pose>{x} 0 0 0 0 0</pose><link name="l"><collision name="c">'
        f'<pose>0 0 0.25 0 0 0</pose><geometry><box><size>0.2 0.2 0.5</size></box></geometry></collision></link>'
        '</model>' for name, x in (("turtlebot3_house", 0.0), ("turtlebot3_dqn_obstacle1", 1.0),
                                   ("turtlebot3_square", 2.0), ("turtlebot3_waffle_pi", -1.0)))
    path = tmp_path / "w.world"
    path.write_text(f'<sdf version="1.6"><world name="w">{body}</world></sdf>')
    w = load_world(str(path))
    assert sorted(round(s.x, 6) for s in w.static) == [0.0, 1.0, 2.0]
    assert w.spawn == ((-1.0, 0.0, 0.0),)


def test_mesh_units_and_scales_with_stl_in_metres(tmp_path):
    import trimesh

    shutil.copy(TB3 / "models" / "turtlebot3_world" / "meshes" / "wall.dae", tmp_path / "wall.dae")
    trimesh.creation.box(extents=(1.0, 0.1, 0.4)).apply_translation((0, 0, 0.2)).export(tmp_path / "wall.stl")
    mesh = '<mesh><uri>{}</uri><scale>{}</scale></mesh>'
    body = "".join(
        f'<model name="m{i}"><static>1</static><pose>0 {2 * i} 0 0 0 0</pose><link name="l"><collision name="c">'
        f'<geometry>{mesh.format(f, s)}</geometry></collision></link></model>'
        for i, (f, s) in enumerate((("wall.dae", "2 1 0.5"), ("wall.stl", "2 1 0.5"))))
    path = tmp_path / "w.world"
    path.write_text(f'<sdf version="1.7"><world name="w">{body}</world></sdf>')
    w = load_world(str(path), opts=ImportOptions())
    dae, stl = sorted(w.meshes, key=lambda m: float(m.vertices[:, 1].mean()))
    assert dae.vertices[:, 0].min() == pytest.approx(-40 * INCH * 2, abs=TOL_M)
    assert dae.vertices[:, 2].max() == pytest.approx(20 * INCH * 0.5, abs=TOL_M)
    assert stl.vertices[:, 0].max() == pytest.approx(1.0, abs=TOL_M)  # 0.5 m x 2: STL numbers are metres
    assert stl.vertices[:, 2].max() == pytest.approx(0.2, abs=TOL_M)


def test_a_map2gazebo_mesh_world_saved_from_the_gui_moves_with_its_state(tmp_path):
    """map2gazebo writes model://map (one static link, an STL mesh) included without a pose; a world
    saved from the GUI after the map was moved into place holds the move only in <state>."""
    import trimesh

    (tmp_path / "models" / "map" / "meshes").mkdir(parents=True)
    (tmp_path / "models" / "map" / "model.config").write_text('<model><sdf version="1.4">model.sdf</sdf></model>')
    (tmp_path / "models" / "map" / "model.sdf").write_text(
        '<sdf version="1.4"><model name="map"><link name="link"><collision name="collision"><pose>0 0 0 0 0 0</pose>'
        '<geometry><mesh><uri>model://map/meshes/map.stl</uri></mesh></geometry></collision></link>'
        '<static>1</static></model></sdf>')
    wall = trimesh.creation.box(extents=(4.0, 0.1, 0.5)).apply_translation((2.0, 0.0, 0.25))
    wall.export(tmp_path / "models" / "map" / "meshes" / "map.stl")
    pose = "1.33 -0.45 0 0 -0 0.1"
    (tmp_path / "saved.world").write_text(
        "<sdf version='1.6'><world name='default'><include><uri>model://ground_plane</uri></include>"
        "<include><uri>model://map</uri></include><state world_name='default'><sim_time>10 0</sim_time>"
        f"<model name='map'><pose frame=''>{pose}</pose><scale>1 1 1</scale><link name='link'>"
        f"<pose frame=''>{pose}</pose><velocity>0 0 0 0 -0 0</velocity></link></model></state></world></sdf>")
    w = load_world(str(tmp_path / "saved.world"))
    (m,) = w.meshes
    c, s = math.cos(0.1), math.sin(0.1)
    for lx, ly in ((0.0, -0.05), (4.0, 0.05), (4.0, -0.05), (0.0, 0.05)):  # the wall's corners, moved
        gx, gy = 1.33 + c * lx - s * ly, -0.45 + s * lx + c * ly
        assert np.min(np.hypot(m.vertices[:, 0] - gx, m.vertices[:, 1] - gy)) <= TOL_M, (gx, gy)


def test_a_lab_model_holding_a_robot_keeps_its_walls_and_the_robot_spawns(tmp_path):
    lab = (GZ / "tb3_package" / "models" / "rover" / "model.sdf").read_text()
    rover = lab[lab.index("<model"):lab.rindex("</model>") + len("</model>")].replace(
        '<model name="rover">', '<model name="rover"><pose>0.5 0.5 0 0 0 0</pose>')
    path = tmp_path / "lab.world"
    path.write_text('<sdf version="1.8"><world name="w"><model name="lab"><static>1</static><link name="walls">'
                    '<collision name="c"><pose>2 0 0.25 0 0 0</pose><geometry><box><size>0.1 4 0.5</size></box>'
                    f'</geometry></collision></link>{rover}</model></world></sdf>')
    w = load_world(str(path))
    box_at(w.static, 2.0, 0.0, 0.0, (0.1, 4.0, 0.5), 0.0)
    assert len(w.static) == 1 and np.allclose(w.spawn, [(0.5, 0.5, 0.0)])


def test_a_world_that_is_not_closed_is_said_before_a_robot_drives_out_of_it():
    """tb3_like.world has no outer wall (as `world check` says): every command that drives in it warns once,
    naming the ways out, since a robot can drive out of it and the fitness counts that distance; a closed
    world (room.world, arena_gate) gets no such line."""
    from dse_cli.sim.worldcheck import open_arena

    line = open_arena(load_world(str(TB3 / "worlds" / "tb3_like.world")))
    assert line.startswith("world tb3_like is not closed: ") and "towards 0.0°..19.5°" in line and "\n" not in line
    assert open_arena(load_world(str(GZ.parent / "worlds" / "room.world"))) == ""
    assert open_arena(load_world("arena_gate")) == ""
    r = cli("evolve", "--world", str(TB3 / "worlds" / "tb3_like.world"), "--dry-run")
    assert r.exit_code == 0, r.output
    assert [ln for ln in r.stderr.splitlines() if "is not closed" in ln] == [f"warning: {line}"], r.stderr


@pytest.mark.sim
def test_the_open_world_warning_comes_once_from_test_eval_and_post_eval(tmp_path):
    """test-eval of a follow_6 genome file (prepared twice: for the default template, then its set's) and
    post-eval of a run say it once each."""
    import json

    world = str(TB3 / "worlds" / "tb3_like.world")
    genome = tmp_path / "f6.json"
    genome.write_text(json.dumps(one_state("follow_left", "follow_6", "a")))
    r = cli("test-eval", str(genome), "--world", world, "--time-eval", "1", "--seed", "1")
    assert r.exit_code == 0, r.output
    assert r.stderr.count("is not closed") == 1, r.stderr
    run = tmp_path / "run"
    r = cli("evolve", "--quiet", "--no-report", "--run-dir", str(run), "--world", world, "--num-population", "4",
            "--num-generations", "1", "--time-eval", "1", "--num-worlds", "1", "--num-post-eval", "0", "--seed", "2")
    assert r.exit_code == 0, r.output
    r = cli("post-eval", str(run), "--repeats", "1", "--num-worlds", "1")
    assert r.exit_code == 0, r.output
    assert r.stderr.count("is not closed") == 1, r.stderr

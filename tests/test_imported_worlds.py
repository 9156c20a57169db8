"""Gazebo SDF worlds and ROS maps as dse worlds: geometry and spawn poses read right, bad files as
one-line errors, both lidars and the contact queries on the imported geometry, evolve end to end."""

from __future__ import annotations

import json
import logging
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import cli, one_line_error

from dse_cli import config as cfgmod
from dse_cli.errors import WorldError
from dse_cli.sim.worldspec import ImportOptions, load_world

FIX = Path(__file__).parent / "fixtures" / "worlds"
ROOM, MAP = str(FIX / "room.world"), str(FIX / "lab_map.yaml")
FRONT_M = 0.037  # the body's front face lies this far ahead of the axle (0.069 - 0.032)




def sdf(tmp_path: Path, body: str, name: str = "w.world", head: str = "") -> str:
    path = tmp_path / name
    path.write_text(f'<?xml version="1.0"?>\n{head}<sdf version="1.7"><world name="w">{body}</world></sdf>\n')
    return str(path)


def static_model(name: str, geometry: str, pose: str = "0 0 0 0 0 0") -> str:
    return (f'<model name="{name}"><static>true</static><pose>{pose}</pose><link name="l">'
            f'<collision name="c"><geometry>{geometry}</geometry></collision></link></model>')


# --- reading -------------------------------------------------------------------------------------
def test_sdf_room_geometry_and_spawn_from_the_included_turtlebot():
    w = load_world(ROOM)
    by_pos = {(round(s.x, 6), round(s.y, 6)): s for s in w.static}
    crate = by_pos[(1.2, 0.8)]  # models/crate, included with a pose that replaces its own
    assert (crate.kind, crate.hx, crate.hy, crate.yaw, crate.z1) == ("box", 0.2, 0.125, 0.785, 0.3)
    board = by_pos[(-0.2, -0.7)]  # shelf yawed 90 degrees, its nested unit at the frame 0.3 m along it
    assert board.kind == "box" and board.yaw == pytest.approx(math.pi / 2) and board.z1 == pytest.approx(0.4)
    assert by_pos[(-1.0, 0.7)].kind == "cylinder" and by_pos[(-1.0, 0.7)].r == 0.15
    assert by_pos[(-1.3, -0.9)].kind == "sphere"
    assert w.spawn == ((-1.5, 0.0, 0.0),)  # the TurtleBot3 is a spawn pose, not an obstacle
    assert len(w.static) == 9 and w.meshes == ()
    assert any("ball' is not static" in p for p in w.parts)
    assert w.size_m == pytest.approx((4.202, 3.202)) and w.center_m == pytest.approx((0.0, 0.0))


def test_map_room_becomes_few_boxes(tmp_path):
    w = load_world(MAP)
    assert len(w.static) == 5  # the unknown outside and the walls merge into 4 boxes, plus the block
    block = [s for s in w.static if abs(s.x - 0.7) < 1e-9]
    assert len(block) == 1 and (block[0].hx, block[0].hy) == pytest.approx((0.2, 0.2))
    assert all(s.z1 == 0.5 for s in w.static)
    free = load_world(MAP, opts=ImportOptions(map_unknown="free", map_wall_height_m=0.3))
    xs = sorted(round(s.x, 6) for s in free.static if s.hy > 1)
    assert xs == [-2.05, 2.05] and all(s.z1 == 0.3 for s in free.static)  # walls two cells thick


def test_world_toml_extends_an_imported_base(tmp_path):
    shutil.copytree(FIX, tmp_path / "w")
    (tmp_path / "w" / "room_gate.toml").write_text(
        'format = "dse-world"\nversion = 1\nbase = "room.world"\n'
        '[[spawn]]\npose = [0.0, 1.0, 0.0]\n[gate]\na_m = [0.5, -1.5]\nb_m = [0.5, 1.5]\n'
        '[[boxes]]\ncenter_m = [0.0, 0.5]\nsize_m = [0.2, 0.2, 0.3]\n')
    w = load_world(str(tmp_path / "w" / "room_gate.toml"))
    assert w.spawn == ((0.0, 1.0, 0.0),) and w.gate == ((0.5, -1.5), (0.5, 1.5))
    assert len(w.static) == 10  # the room's 9 and the box; no dse arena walls added


def test_world_show_prints_bounds_counts_and_sources_and_draws(tmp_path):
    r = cli("world", "show", ROOM, "-o", str(tmp_path / "room.png"))
    assert r.exit_code == 0, r.output
    assert "bounds x -2.101 .. 2.101 m" in r.output and "7 box(es), 1 cylinder(s), 1 sphere(s)" in r.output
    assert "models/crate/model.sdf: model 'crate_1'" in r.output
    assert (tmp_path / "room.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.sim
def test_world_check_finds_a_spawn_in_an_obstacle_and_an_open_arena(tmp_path):
    r = cli("world", "check", MAP)
    assert r.exit_code == 0 and "ok:" in r.output, r.output
    path = sdf(tmp_path, static_model("wall", "<box><size>0.1 2 0.5</size></box>", "1 0 0.25 0 0 0")
               + '<include><uri>model://turtlebot3_burger</uri><pose>1 0 0 0 0 0</pose></include>'
               + '<include><uri>model://turtlebot3_burger</uri><name>b</name><pose>0 0 0 0 0 0</pose></include>')
    r = cli("world", "check", path)
    assert r.exit_code == 1
    assert "spawn pose 0 (1.000, 0.000, 0.000): the robot lies inside an obstacle" in r.output
    assert "spawn pose 1 (0.000, 0.000, 0.000): no closed arena" in r.output
    assert "spawn pose 0 (1.000, 0.000, 0.000): no closed" not in r.output  # inside: every ray hits at once


# --- bad files: one line, exit 2 -------------------------------------------------------------------
def test_malformed_xml(tmp_path):
    path = tmp_path / "bad.world"
    path.write_text('<sdf version="1.6"><world name="w"><model name="m"></world></sdf>')
    assert "bad.world: not valid XML: mismatched tag: line 1" in one_line_error("world", "show", str(path))


def test_external_entities_are_rejected(tmp_path):
    path = sdf(tmp_path, "<model name='&xxe;'/>",
               head='<!DOCTYPE sdf [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>\n')
    assert "declares a DTD or entities" in one_line_error("world", "show", path)


def test_include_not_found_lists_the_paths_searched(tmp_path, monkeypatch):
    monkeypatch.setenv("GAZEBO_MODEL_PATH", str(tmp_path / "gz"))
    path = sdf(tmp_path, "<include><uri>model://nowhere</uri></include>")
    line = one_line_error("world", "show", path, "--models-path", str(tmp_path / "mine"))
    assert "model://nowhere not found; searched" in line
    for searched in (tmp_path / "mine", tmp_path / "gz", tmp_path, tmp_path / "models"):
        assert str(searched) in line


def test_unsupported_geometry_is_skipped_with_a_warning_or_an_error_under_strict(tmp_path):
    path = sdf(tmp_path, static_model("hill", "<heightmap><uri>h.png</uri></heightmap>")
               + static_model("box", "<box><size>1 1 1</size></box>", "0 0 0.5 0 0 0"))
    r = cli("world", "show", path)
    assert r.exit_code == 0 and "geometry <heightmap> is not supported; skipped" in r.output
    assert "1 box(es)" in r.output
    line = one_line_error("world", "show", path, "--strict")
    assert "model 'hill' link 'l' collision 'c': geometry <heightmap> is not supported" in line


def test_map_whose_image_is_missing(tmp_path):
    (tmp_path / "m.yaml").write_text("image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    assert "m.yaml: image: gone.pgm not found" in one_line_error("world", "show", str(tmp_path / "m.yaml"))


def test_test_eval_on_a_bad_world_is_one_line(tmp_path):
    path = tmp_path / "bad.world"
    path.write_text("not xml at all <")
    from dse_cli.resources import template

    assert "not valid XML" in one_line_error("test-eval", str(template("example_genome.json")), "--world", str(path))


# --- simulation on imported geometry --------------------------------------------------------------
def mesh_world(tmp_path: Path) -> str:
    """A room whose walls are an .stl, an .obj and a .dae (scaled), with a tilted box (a mesh)."""
    import trimesh

    def wall(extents, centre, name, scale=1.0):
        m = trimesh.creation.box(extents=[e / scale for e in extents])
        m.apply_translation([c / scale for c in centre])
        log = logging.getLogger("trimesh")  # it logs a traceback when scipy is missing (it falls back)
        log.disabled = True
        try:
            data = m.export(file_type=name.rsplit(".", 1)[1])
        finally:
            log.disabled = False
        (tmp_path / name).write_bytes(data if isinstance(data, bytes) else data.encode())

    wall([0.1, 3.2, 0.5], [2.05, 0.0, 0.25], "east.stl")
    wall([4.2, 0.1, 0.5], [0.0, 1.55, 0.25], "north.obj")
    wall([4.2, 0.1, 0.5], [0.0, -1.55, 0.25], "south.dae", scale=2.0)

    def mesh(name, scale="1 1 1"):
        return static_model(name, f"<mesh><uri>{name}</uri><scale>{scale}</scale></mesh>")

    body = (mesh("east.stl") + mesh("north.obj") + mesh("south.dae", "2 2 2")
            + static_model("west", "<box><size>0.1 3.2 0.5</size></box>", "-2.05 0 0.25 0 0 0")
            + static_model("tilted", "<box><size>0.4 0.4 0.4</size></box>", "0.8 0.8 0.2 0.4 0.3 0.5")
            + '<include><uri>model://turtlebot3_burger</uri><pose>-1 0 0 0 0 0</pose></include>')
    return sdf(tmp_path, body)


def drive_until_stopped(world, x, y, th, cycles=2500):
    world.reset_slot(0, x, y, th)
    for _ in range(cycles):
        world.drive(0, 0.2, 0.0)
    return world.pose(0)


@pytest.mark.sim
def test_robot_driving_forward_stops_at_the_imported_walls(tmp_path):
    from dse_cli.sim.world import World

    for path, start, stop_x in ((ROOM, (-1.5, 0.0, 0.0), 2.0), (MAP, (-1.5, 0.5, 0.0), 2.0),
                                (MAP, (0.0, 0.0, 0.0), 0.5), (mesh_world(tmp_path), (-1.0, 0.0, 0.0), 2.0)):
        world = World(load_world(path), 1)
        try:
            x, y, th = drive_until_stopped(world, *start)
        finally:
            world.close()
        assert x + FRONT_M == pytest.approx(stop_x - 0.0015, abs=6e-4), path  # 1-2 mm short: keep-out, 1 mm steps
        assert (y, th) == (start[1], 0.0)


@pytest.mark.sim
def test_mesh_wall_stops_the_robot_where_a_box_wall_does(tmp_path):
    from dse_cli.sim.world import World

    stops = []
    for geometry in ("<mesh><uri>east.stl</uri></mesh>", "<box><size>0.1 3.2 0.5</size></box>"):
        mesh_world(tmp_path)
        pose = "2.05 0 0.25 0 0 0" if geometry.startswith("<box") else "0 0 0 0 0 0"
        path = sdf(tmp_path, static_model("east", geometry, pose), name="one.world")
        world = World(load_world(path), 1)
        try:
            stops.append(drive_until_stopped(world, 1.0, 0.3, 0.0)[0])
        finally:
            world.close()
    assert stops[0] == pytest.approx(stops[1], abs=2e-4)


@pytest.mark.sim
@pytest.mark.parametrize("which", ["room", "map", "meshes"])
def test_analytic_lidar_agrees_with_raytestbatch_on_imported_worlds(tmp_path, which):
    from dse_cli.sim.world import World

    path = {"room": ROOM, "map": MAP, "meshes": mesh_world(tmp_path)}[which]
    spec = load_world(path)
    world = World(spec, 1)
    rng = np.random.default_rng(3)
    (cx, cy), (sx, sy) = spec.center_m, spec.size_m
    agree, diffs = [], []
    try:
        while len(agree) < 40:
            pose = (cx + rng.uniform(-sx / 2, sx / 2), cy + rng.uniform(-sy / 2, sy / 2), rng.uniform(-3, 3))
            if world.clearance(0, *pose, 0.0) < 0.02:
                continue
            world.reset_slot(0, *pose)
            a, b = world.scan_raw(0, "analytic"), world.scan_raw(0, "pybullet")
            both = np.isfinite(a) & np.isfinite(b)
            assert both.mean() > 0.5  # a closed room: most rays hit something within 3.5 m
            with np.errstate(invalid="ignore"):
                agree.append((np.isinf(a) & np.isinf(b)) | (np.abs(a - b) < 0.005))
            diffs.append(np.abs(a[both] - b[both]))
    finally:
        world.close()
    assert np.concatenate(agree).mean() >= 0.998  # a ray grazing an edge may hit in one caster only
    if which != "room":  # no cylinders or spheres (PyBullet's are a few mm fat): boxes and triangles agree
        assert np.quantile(np.concatenate(diffs), 0.999) < 1e-4


@pytest.mark.sim
def test_sliced_meshes_are_what_the_lidar_sees(tmp_path):
    from dse_cli.sim.world import World

    spec = load_world(mesh_world(tmp_path))
    assert len(spec.meshes) == 4 and spec.spawn == ((-1.0, 0.0, 0.0),)
    world = World(spec, 1)
    try:
        world.reset_slot(0, -1.0, 0.0, 0.0)
        ox = world.lidar_origin(0)[0]
        scan = world.scan_raw(0)
    finally:
        world.close()
    assert scan[90] == pytest.approx(1.5, abs=1e-9) and scan[270] == pytest.approx(1.5, abs=1e-9)  # obj, dae x2
    assert scan[180] == pytest.approx(ox + 2.0, abs=1e-9)  # the box wall on the west
    assert spec.contains(-1.0, 0.0) and not spec.contains(2.2, 0.0)
    assert scan[0] == pytest.approx(2.0 - ox, abs=1e-9)  # the stl wall on the east


@pytest.mark.sim
def test_evolve_and_test_eval_on_an_imported_world_are_deterministic(tmp_path):
    from dse_cli.run import evolve as run

    flags = {"world": ROOM, "num_population": 4, "num_generations": 2, "time_eval": 5.0, "seed": 11}
    dirs = []
    for i, num_worlds in enumerate((1, 2)):
        cfg = cfgmod.load(None, {**flags, "num_worlds": num_worlds}, cwd=Path("/nonexistent"))
        run.execute(run.plan(cfg, tmp_path / f"run{i}"))
        dirs.append(tmp_path / f"run{i}")
    hof = [json.loads((d / "hall_of_fame.json").read_text()) for d in dirs]
    assert hof[0] == hof[1] and hof[0]["individuals"]
    outs = [cli("test-eval", str(dirs[0] / "hall_of_fame.json"), "--world", ROOM, "--seed", "3",
                "--time-eval", "5") for _ in range(2)]
    assert all(o.exit_code == 0 for o in outs), outs[0].output
    assert "fitness mean" in outs[0].output
    lines = [[ln for ln in o.output.splitlines() if "fitness mean" in ln] for o in outs]
    assert lines[0] == lines[1]


def test_pose_forms_link_relative_to_degrees_quaternions_and_include_overrides(tmp_path):
    models = tmp_path / "models" / "post"
    models.mkdir(parents=True)
    (models / "model.config").write_text('<model><sdf version="1.5">old.sdf</sdf><sdf version="1.7">model.sdf</sdf>'
                                         "</model>")
    (models / "model.sdf").write_text(
        '<sdf version="1.7"><model name="post"><pose>9 9 0 0 0 0</pose><link name="l">'
        '<collision name="c"><pose>0 0 0.25 0 0 0</pose><geometry><cylinder><radius>0.1</radius>'
        "<length>0.5</length></cylinder></geometry></collision></link></model></sdf>")
    body = ('<include><uri>model://post</uri><pose>1 2 0 0 0 0</pose><static>true</static></include>'
            '<model name="m"><static>true</static><pose degrees="true">1 0 0 0 0 90</pose>'
            '<link name="base"><pose>0.5 0 0 0 0 0</pose></link>'
            '<link name="arm"><pose relative_to="base">0 0.5 0 0 0 0</pose>'
            '<collision name="c"><pose rotation_format="quat_xyzw">0 0 0.1 0 0 0.7071067811865476 '
            "0.7071067811865476</pose><geometry><box><size>0.4 0.2 0.2</size></box></geometry></collision>"
            "</link></model>")
    w = load_world(sdf(tmp_path, body))
    post, arm = w.static
    assert (post.kind, post.x, post.y, post.z1) == ("cylinder", 1.0, 2.0, 0.5)  # the include's pose wins
    # m at (1, 0) turned 90 degrees: base 0.5 m along its x is (1, 0.5); arm 0.5 m along base's y is (0.5, 0.5)
    assert (arm.x, arm.y) == pytest.approx((0.5, 0.5)) and math.cos(arm.yaw) == pytest.approx(-1.0)
    assert not any("not static" in p for p in w.parts)


def clutter_world(tmp_path: Path) -> str:
    """A walled room with 60 boxes and cylinders on a grid: enough for the sparse lidar."""
    rng = np.random.default_rng(4)
    body = static_model("walls", "<box><size>6.2 0.1 0.5</size></box>", "0 2.05 0.25 0 0 0")
    body += static_model("s", "<box><size>6.2 0.1 0.5</size></box>", "0 -2.05 0.25 0 0 0")
    body += static_model("e", "<box><size>0.1 4 0.5</size></box>", "3.05 0 0.25 0 0 0")
    body += static_model("w", "<box><size>0.1 4 0.5</size></box>", "-3.05 0 0.25 0 0 0")
    for i, (x, y) in enumerate((x, y) for x in np.arange(-2.5, 2.6, 0.6) for y in np.arange(-1.5, 1.6, 0.6)):
        x, y = x + rng.uniform(-0.1, 0.1), y + rng.uniform(-0.1, 0.1)
        geometry = ("<box><size>0.2 0.12 0.4</size></box>" if i % 2 else
                    "<cylinder><radius>0.07</radius><length>0.4</length></cylinder>")
        body += static_model(f"o{i}", geometry, f"{x} {y} 0.2 0 0 {rng.uniform(-3, 3)}")
    return sdf(tmp_path, body, name="clutter.world")


@pytest.mark.sim
def test_sparse_lidar_of_a_large_world_equals_the_dense_one_and_raytestbatch(tmp_path, monkeypatch):
    from dse_cli.sim import lidar
    from dse_cli.sim.world import World

    spec = load_world(clutter_world(tmp_path))
    world = World(spec, 1)
    assert world.caster.sparse and len(spec.static) > lidar.SPARSE_FROM
    monkeypatch.setattr(lidar, "SPARSE_FROM", 10**9)
    dense = lidar.AnalyticCaster(spec.static, spec.lidar, world.lidar_z)
    assert not dense.sparse
    rng = np.random.default_rng(8)
    agree = []
    try:
        while len(agree) < 40:
            pose = (rng.uniform(-2.9, 2.9), rng.uniform(-1.9, 1.9), rng.uniform(-3, 3))
            if world.clearance(0, *pose, 0.0) < 0.02:
                continue
            world.reset_slot(0, *pose)
            ox, oy, th = world.lidar_origin(0)
            a = world.scan_raw(0)
            np.testing.assert_allclose(a, dense.cast(ox, oy, th), rtol=0, atol=1e-9)
            b = world.scan_raw(0, "pybullet")
            with np.errstate(invalid="ignore"):
                agree.append((np.isinf(a) & np.isinf(b)) | (np.abs(a - b) < 0.005))
    finally:
        world.close()
    assert np.concatenate(agree).mean() >= 0.995  # PyBullet's cylinders are a few mm fat


@pytest.mark.sim
def test_thousands_of_map_boxes_all_collide_and_are_seen(tmp_path):
    """PyBullet keeps 16 shapes per compound and 127 links per body: every box must still count."""
    from PIL import Image

    from dse_cli.sim.world import World

    grid = np.full((140, 140), 254, np.uint8)
    grid[:2, :] = grid[-2:, :] = grid[:, :2] = grid[:, -2:] = 0
    grid[10:110:2, 10:110:2] = 0  # 2,500 single occupied cells: no two merge
    Image.fromarray(grid).save(tmp_path / "dots.png")
    (tmp_path / "dots.yaml").write_text("image: dots.png\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n")
    spec = load_world(str(tmp_path / "dots.yaml"))
    assert len(spec.static) > 2500
    world = World(spec, 1)
    try:
        for s in spec.static[::97] + spec.static[-3:]:  # across the compound, its links and the mesh overflow
            assert world.clearance(0, s.x, s.y, 0.0, 0.0) < 0, s
        world.reset_slot(0, 6.0, 6.0, -2.4)  # in the free corner, looking at the dots
        a, b = world.scan_raw(0), world.scan_raw(0, "pybullet")
    finally:
        world.close()
    with np.errstate(invalid="ignore"):
        assert ((np.isinf(a) & np.isinf(b)) | (np.abs(a - b) < 0.005)).mean() >= 0.99
    assert np.isfinite(a).mean() > 0.9


@pytest.mark.sim
def test_dynamic_physics_stops_at_mesh_walls_and_sees_them(tmp_path):
    from dse_cli.sim.dynamic import DynamicWorld

    spec = load_world(mesh_world(tmp_path))
    world = DynamicWorld(spec, 1, time_cycle=0.01)
    try:
        world.reset_slot(0, -1.0, 0.0, 0.0)
        for _ in range(3000):
            world.drive(0, 0.2, 0.0)
        x, y, _ = world.pose(0)
        scan = world.scan_raw(0)
    finally:
        world.close()
    assert 2.0 - 0.01 < x + FRONT_M <= 2.0 + 1e-3 and abs(y) < 0.02  # pressed against the stl wall
    assert scan[0] == pytest.approx(2.0 - (x - 0.032), abs=0.01)


def test_models_are_found_along_models_path_then_the_environment(tmp_path, monkeypatch):
    world = tmp_path / "worlds"
    world.mkdir()
    (world / "w.world").write_text((FIX / "room.world").read_text())
    with pytest.raises(WorldError, match="model://crate not found"):
        load_world(str(world / "w.world"))
    shutil.copytree(FIX / "models", tmp_path / "gz")
    monkeypatch.setenv("GAZEBO_MODEL_PATH", f"/nonexistent:{tmp_path / 'gz'}")
    assert len(load_world(str(world / "w.world")).static) == 9
    monkeypatch.delenv("GAZEBO_MODEL_PATH")
    shutil.copytree(FIX / "models", tmp_path / "mine")
    r = cli("world", "show", str(world / "w.world"), "--models-path", "/nonexistent", "--models-path",
            str(tmp_path / "mine"))
    assert r.exit_code == 0 and f"{tmp_path / 'mine'}/crate/model.sdf: model 'crate_1'" in r.output

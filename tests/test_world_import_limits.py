"""World files that are hostile or huge in effect, and where dse looks for the files a world names:
each bad input is one line and exit code 2, quickly, with nothing expanded; model:// stays inside
its search folders; Fuel models are found in Fuel's local cache, along --models-path, or named in
an error whose fix works."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import cli, one_line_error

from dse_cli.sim.worldspec import ImportOptions, load_world

BOX = ('<model name="{name}"><static>true</static><pose>{x} {y} 0 0 0 0</pose><link name="l"><collision name="c">'
       '<pose>0 0 0.25 0 0 0</pose><geometry><box><size>{s} {s} 0.5</size></box></geometry></collision></link>'
       '</model>')




def dse_subprocess(args: list[str], timeout: float, **env: str) -> subprocess.CompletedProcess:
    """`dse ARGS` in its own process, killed after `timeout` s (a hang is a failure, not a stuck suite)."""
    import os

    try:
        return subprocess.run([sys.executable, "-m", "dse_cli.cli", *args], capture_output=True, text=True,
                              timeout=timeout, env={**os.environ, **env})
    except subprocess.TimeoutExpired:
        pytest.fail(f"dse {' '.join(args)} ran past {timeout} s")


def write_world(path: Path, body: str) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'<?xml version="1.0"?>\n<sdf version="1.7"><world name="w">{body}</world></sdf>\n')
    return str(path)


def write_model(folder: Path, body: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "model.sdf").write_text(f'<sdf version="1.7">{body}</sdf>')


# --- model:// search order and roots -----------------------------------------------------------------
def test_model_uri_search_order_ends_with_the_ros_package_models_folder_next_to_worlds(tmp_path, monkeypatch):
    write_model(tmp_path / "pkg" / "models" / "crate", BOX.format(name="crate", x=0.5, y=0, s=0.2))
    path = write_world(tmp_path / "pkg" / "worlds" / "w.world", "<include><uri>model://crate</uri></include>")
    assert [(s.x, s.y) for s in load_world(path).static] == [(0.5, 0.0)]
    write_model(tmp_path / "gz" / "crate", BOX.format(name="crate", x=0.0, y=0.5, s=0.2))
    monkeypatch.setenv("GAZEBO_MODEL_PATH", str(tmp_path / "gz"))
    assert [(s.x, s.y) for s in load_world(path).static] == [(0.0, 0.5)]
    write_model(tmp_path / "mine" / "crate", BOX.format(name="crate", x=-0.5, y=0, s=0.2))
    w = load_world(path, opts=ImportOptions(models_path=(str(tmp_path / "mine"),)))
    assert [(s.x, s.y) for s in w.static] == [(-0.5, 0.0)]


@pytest.mark.parametrize("uri", ["model://../../secret", "model://..", "model://crate/../../secret/model.sdf",
                                 "model://crate/../../../etc/passwd"])
def test_model_uri_never_leaves_its_search_folder(tmp_path, uri):
    write_model(tmp_path / "secret", BOX.format(name="secret", x=0, y=0, s=0.2))
    write_model(tmp_path / "a" / "b" / "crate", BOX.format(name="crate", x=0.5, y=0, s=0.2))
    path = write_world(tmp_path / "a" / "b" / "w.world", f"<include><uri>{uri}</uri></include>")
    line = one_line_error("world", "show", path)
    assert "model folder" in line and "secret" not in line.split(":")[-1]


def test_model_uri_of_a_mesh_that_climbs_out_is_refused(tmp_path):
    write_model(tmp_path / "m" / "wallm", '<model name="wallm"><static>1</static><link name="l"><collision name="c">'
                '<geometry><mesh><uri>model://wallm/../../x.stl</uri></mesh></geometry></collision></link></model>')
    path = write_world(tmp_path / "m" / "w.world", "<include><uri>model://wallm</uri></include>")
    assert "leaves the folder" in one_line_error("world", "show", path)


# --- Fuel ------------------------------------------------------------------------------------------
FUEL = "https://fuel.gazebosim.org/1.0/OpenRobotics/models/{}"


def test_fuel_models_are_found_in_the_local_fuel_caches(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    cache = tmp_path / "home" / ".gz" / "fuel" / "fuel.gazebosim.org" / "openrobotics" / "models" / "cafe table"
    write_model(cache / "1", BOX.format(name="old", x=9, y=9, s=0.2))
    write_model(cache / "3", BOX.format(name="table", x=1, y=0, s=0.8))  # the newest version
    old = tmp_path / "home" / ".ignition" / "fuel" / "fuel.ignitionrobotics.org" / "openrobotics" / "models"
    write_model(old / "pallet" / "2", BOX.format(name="pallet", x=-1, y=0, s=0.5))
    path = write_world(tmp_path / "w.world", f"<include><uri>{FUEL.format('Cafe Table')}</uri></include>"
                       "<include><uri>https://fuel.ignitionrobotics.org/1.0/OpenRobotics/models/Pallet</uri>"
                       "</include>")
    w = load_world(path)
    assert sorted((s.x, s.hx) for s in w.static) == [(-1.0, 0.25), (1.0, 0.4)]


def test_fuel_model_by_name_along_models_path(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    write_model(tmp_path / "mine" / "Cafe Table", BOX.format(name="table", x=1, y=0, s=0.8))
    path = write_world(tmp_path / "w.world", f"<include><uri>{FUEL.format('Cafe%20Table')}</uri></include>")
    r = cli("world", "show", path, "--models-path", str(tmp_path / "mine"))
    assert r.exit_code == 0 and "1 box(es)" in r.output, r.output


def test_fuel_model_found_nowhere_is_one_line_naming_the_places_and_a_fix_that_works(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    uri = FUEL.format("Cafe Table")
    path = write_world(tmp_path / "w.world", f"<include><uri>{uri}</uri></include>")
    line = one_line_error("world", "show", path, "--models-path", str(tmp_path / "mine"))
    assert line.count(uri) == 1  # named once, in the fix
    assert str(tmp_path / "home" / ".gz" / "fuel" / "fuel.gazebosim.org" / "OpenRobotics" / "models") in line
    assert str(tmp_path / "mine" / "Cafe Table") in line and "gz fuel download" in line and "--models-path" in line
    # the fix works: the folder, named as the line says, in a folder given with --models-path
    write_model(tmp_path / "mine" / "Cafe Table", BOX.format(name="table", x=1, y=0, s=0.8))
    assert cli("world", "show", path, "--models-path", str(tmp_path / "mine")).exit_code == 0


# --- includes and nesting: bounded -----------------------------------------------------------------------
def test_include_cycle_and_self_include_are_one_line(tmp_path):
    write_model(tmp_path / "models" / "a", '<model name="a"><include><uri>model://b</uri></include></model>')
    write_model(tmp_path / "models" / "b", '<model name="b"><include><uri>model://a</uri></include></model>')
    write_model(tmp_path / "models" / "me", '<model name="me"><include><uri>model://me</uri></include></model>')
    for name in ("a", "me"):
        path = write_world(tmp_path / f"{name}.world", f"<include><uri>model://{name}</uri></include>")
        for cmd in ("show", "check"):
            line = one_line_error("world", cmd, path, "--models-path", str(tmp_path / "models"))
            assert "includes form a cycle" in line


def test_deep_nesting_is_one_line(tmp_path):
    depth = 5000
    path = write_world(tmp_path / "deep.world", "".join(f'<model name="m{i}">' for i in range(depth))
                       + "</model>" * depth)
    assert "nest deeper than" in one_line_error("world", "check", path)
    for i in range(40):  # a chain of includes, each a new file
        write_model(tmp_path / "models" / f"c{i}", f'<model name="c{i}"><include><uri>model://c{i + 1}</uri>'
                    '</include></model>')
    write_model(tmp_path / "models" / "c40", BOX.format(name="c40", x=0, y=0, s=0.2))
    path = write_world(tmp_path / "chain.world", "<include><uri>model://c0</uri></include>")
    assert "nest deeper than" in one_line_error("world", "show", path)


def test_test_eval_through_a_world_toml_whose_base_includes_itself(tmp_path, monkeypatch):
    from dse_cli.resources import template

    monkeypatch.setenv("GAZEBO_MODEL_PATH", str(tmp_path / "models"))

    write_model(tmp_path / "models" / "me", '<model name="me"><include><uri>model://me</uri></include></model>')
    write_world(tmp_path / "loop.world", "<include><uri>model://me</uri></include>")
    (tmp_path / "w.toml").write_text('format = "dse-world"\nversion = 1\nbase = "loop.world"\n')
    line = one_line_error("test-eval", str(template("example_genome.json")), "--world", str(tmp_path / "w.toml"),
                          "--time-eval", "1")
    assert "includes form a cycle" in line


# --- huge in effect, not in bytes ------------------------------------------------------------------------
def _map(tmp_path: Path, yaml_text: str, image: bytes | None = None) -> str:
    if image is not None:
        (tmp_path / "m.pgm").write_bytes(image)
    (tmp_path / "m.yaml").write_text(yaml_text)
    return str(tmp_path / "m.yaml")


def test_yaml_alias_bomb_in_a_map_is_refused_quickly_without_expanding_it(tmp_path):
    levels = ["a0: &a0 [0, 0, 0, 0, 0, 0, 0, 0, 0, 0]"]
    levels += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    path = _map(tmp_path, "\n".join(levels) + "\nimage: m.pgm\nresolution: 0.05\norigin: *a8\n",
                b"P5\n4 4\n255\n" + bytes(16))
    t = time.monotonic()
    r = dse_subprocess(["world", "check", path], timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "YAML alias" in lines[0] and len(lines[0]) < 400, lines
    assert time.monotonic() - t < 60


def test_pgm_header_claiming_a_huge_image_is_one_line(tmp_path):
    path = _map(tmp_path, "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n",
                b"P5\n100000 100000\n255\n" + bytes(64))
    line = one_line_error("world", "check", path)
    assert "m.pgm" in line and "100000" in line


def test_a_map_of_more_wall_pieces_than_pybullet_holds_is_refused_within_seconds(tmp_path):
    from PIL import Image

    Image.fromarray((np.indices((800, 800)).sum(0) % 2 * 254).astype(np.uint8)).save(tmp_path / "m.pgm")
    path = _map(tmp_path, "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    t = time.monotonic()
    r = dse_subprocess(["world", "check", path], timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert len(r.stderr.strip().splitlines()) == 1 and "separate boxes" in r.stderr
    assert time.monotonic() - t < 120


def _mesh_world(tmp_path: Path, mesh_file: str) -> str:
    return write_world(tmp_path / "w.world", '<model name="m"><static>1</static><link name="l"><collision name="c">'
                       f'<geometry><mesh><uri>{mesh_file}</uri></mesh></geometry></collision></link></model>')


def test_a_mesh_of_more_triangles_than_pybullet_holds_is_one_line(tmp_path):
    import trimesh

    n = 200_000
    rng = np.random.default_rng(0)
    v = rng.uniform(-1, 1, (n + 2, 3)) + [0, 0, 1.5]
    faces = np.stack([np.arange(n), np.arange(n) + 1, np.arange(n) + 2], axis=1)
    trimesh.Trimesh(v, faces, process=False).export(tmp_path / "big.stl")
    line = one_line_error("world", "check", _mesh_world(tmp_path, "big.stl"))
    assert "PyBullet holds at most" in line and "simplify" in line


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_mesh_vertices_that_are_not_finite_are_refused(tmp_path, bad):
    (tmp_path / "bad.obj").write_text(f"v 0 0 0\nv 1 0 0.5\nv 0 {bad} 1\nv 0 1 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\n")
    line = one_line_error("world", "show", _mesh_world(tmp_path, "bad.obj"))
    assert "not finite" in line


def test_a_mesh_named_by_its_fuel_file_uri_comes_from_the_fuel_cache(tmp_path, monkeypatch):
    import trimesh

    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    model = tmp_path / "home" / ".gz" / "fuel" / "fuel.gazebosim.org" / "openrobotics" / "models" / "cafe table"
    (model / "2" / "meshes").mkdir(parents=True)
    box = trimesh.creation.box(extents=(0.8, 0.8, 0.8)).apply_translation((0, 0, 0.4))
    box.export(model / "2" / "meshes" / "t.stl")
    uri = FUEL.format("Cafe Table") + "/2/files/meshes/t.stl"
    w = load_world(_mesh_world(tmp_path, uri))
    assert len(w.meshes) == 1 and w.meshes[0].vertices[:, 2].max() == pytest.approx(0.8)
    gone = FUEL.format("Cafe Table") + "/2/files/meshes/gone.stl"
    assert "not found" in one_line_error("world", "show", _mesh_world(tmp_path, gone))
    monkeypatch.setenv("HOME", str(tmp_path / "elsewhere"))
    line = one_line_error("world", "show", _mesh_world(tmp_path, uri))
    assert line.count(uri) == 1 and f'gz fuel download -u "{FUEL.format("Cafe Table")}"' in line

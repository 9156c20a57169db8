"""World files: the shipped worlds, lookup by name, user worlds, malformed files, moving bodies, rates."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from dse_cli.errors import ConfigError, WorldError
from dse_cli.sim.worldspec import Moving, Shape, check_rates, find_world, known_worlds, load_world

SHIPPED = ["arena_empty", "arena_gate", "arena_empty_test", "arena_gate_test", "arena_box", "arena_door"]
HEAD = 'format = "dse-world"\nversion = 1\n'


def write_world(folder: Path, name: str, text: str) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


def load_bad(tmp_path: Path, text: str, name: str = "bad") -> str:
    """Load a malformed world from tmp_path; return the WorldError message (which must name the file)."""
    path = write_world(tmp_path, name, text)
    with pytest.raises(WorldError) as e:
        load_world(name, worlds_dir=tmp_path)
    msg = str(e.value)
    assert str(path) in msg, msg
    assert "\n" not in msg
    return msg


# --- the shipped worlds ------------------------------------------------------------------------------
def test_all_shipped_worlds_are_known():
    assert set(SHIPPED) <= set(known_worlds())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_world_loads(name, worlds_dir):
    w = load_world(name)
    assert w.name == name
    assert w.path == worlds_dir / f"{name}.toml"
    assert w.size_m == (4.0, 3.0)
    assert w.description
    assert len(w.sha256) == 64
    assert w.lidar.num_rays == 360 and w.lidar.rate_hz == 5.0
    assert (w.lidar.range_min_m, w.lidar.range_max_m) == (0.12, 3.5)
    assert len(w.spawn) == 8
    assert w.spawn[0] == (-1.0, 1.0, 0.0)
    for x, y, _ in w.spawn:  # every spawn pose inside the arena
        assert abs(x) < 2.0 and abs(y) < 1.5
    assert w.step_s == (0.001 if name.endswith("_test") else 0.005)
    has_gate = name.startswith(("arena_gate", "arena_door"))
    assert (w.gate == ((0.0, -0.3), (0.0, 0.3))) if has_gate else (w.gate is None)
    assert len(w.moving) == (1 if name in ("arena_box", "arena_door") else 0)
    walls = 4 + (2 if has_gate else 0)
    assert len(w.static) == walls


def test_arena_walls_enclose_the_arena():
    w = load_world("arena_empty")
    walls = w.static[:4]
    assert all(s.kind == "box" and s.z0 == 0.0 and s.z1 == 0.25 for s in walls)
    # inner faces of the walls lie on the arena border
    ys = sorted(s.y - s.hy if s.y > 0 else s.y + s.hy for s in walls if s.x == 0.0)
    xs = sorted(s.x - s.hx if s.x > 0 else s.x + s.hx for s in walls if s.y == 0.0)
    assert ys == pytest.approx([-1.5, 1.5])
    assert xs == pytest.approx([-2.0, 2.0])


def test_gate_world_wall_leaves_a_0_6_m_opening():
    w = load_world("arena_gate")
    inner = [s for s in w.static[4:]]
    assert [s.kind for s in inner] == ["box", "box"]
    south, north = sorted(inner, key=lambda s: s.y)
    assert south.y + south.hy == pytest.approx(-0.3)
    assert north.y - north.hy == pytest.approx(0.3)


@pytest.mark.parametrize("test_world, base", [("arena_empty_test", "arena_empty"),
                                              ("arena_gate_test", "arena_gate")])
def test_test_worlds_have_base_geometry(test_world, base):
    t, b = load_world(test_world), load_world(base)
    assert t.static == b.static
    assert t.spawn == b.spawn
    assert t.gate == b.gate
    assert t.moving == b.moving
    assert t.lidar == b.lidar and t.noise == b.noise
    assert t.size_m == b.size_m
    assert (t.step_s, b.step_s) == (0.001, 0.005)
    assert t.sha256 != b.sha256


def test_box_and_door_moving_bodies():
    box = load_world("arena_box").moving[0]
    assert box.name == "box" and not box.loop
    assert box.path == ((-1.2, 0.0), (1.2, 0.0))
    assert (box.speed_mps, box.wait_s) == (0.15, 2.0)
    assert (box.shape.hx, box.shape.hy, box.shape.z1) == pytest.approx((0.15, 0.15, 0.3))
    door_world = load_world("arena_door")
    door = door_world.moving[0]
    assert door.name == "door" and not door.loop
    assert door.path == ((0.0, 0.0), (0.0, 0.6))
    assert (door.speed_mps, door.wait_s) == (0.1, 5.0)
    # the door world keeps the gate world's walls and gate
    gate_world = load_world("arena_gate")
    assert door_world.static == gate_world.static and door_world.gate == gate_world.gate


def test_without_noise():
    w = load_world("arena_empty")
    assert w.noise.lidar_range_m == 0.01 and w.noise.wheel_slip == 0.02
    quiet = w.without_noise()
    assert (quiet.noise.lidar_range_m, quiet.noise.wheel_slip, quiet.noise.spawn_xy_m,
            quiet.noise.spawn_yaw_rad) == (0.0, 0.0, 0.0, 0.0)
    assert quiet.static == w.static


# --- lookup ------------------------------------------------------------------------------------------
def test_unknown_world_lists_known_and_hint():
    with pytest.raises(WorldError) as e:
        load_world("arena_gat")
    msg = str(e.value)
    assert "world 'arena_gat' not found" in msg
    assert "did you mean 'arena_gate'" in msg
    assert "known: " + ", ".join(sorted(SHIPPED)) in msg


def test_unknown_world_far_from_any_has_no_hint():
    with pytest.raises(WorldError) as e:
        load_world("qqqqqq")
    assert "did you mean" not in str(e.value) and "arena_empty" in str(e.value)


def test_world_by_path(tmp_path):
    path = write_world(tmp_path, "mine", HEAD + 'description = "x"\n')
    w = load_world(str(path))
    assert w.name == "mine" and w.path == path
    with pytest.raises(WorldError, match="world file .*nothere.toml not found"):
        load_world(str(tmp_path / "nothere.toml"))


def test_worlds_dir_finds_user_world(tmp_path):
    write_world(tmp_path, "my_world", HEAD + "step_s = 0.002\n[arena]\nsize_m = [2.0, 2.0]\n")
    assert "my_world" in known_worlds(tmp_path)
    assert "my_world" not in known_worlds()
    w = load_world("my_world", worlds_dir=tmp_path)
    assert w.path == tmp_path / "my_world.toml"
    assert w.size_m == (2.0, 2.0) and w.step_s == 0.002
    assert w.spawn == ((0.0, 0.0, 0.0),)  # default spawn pose
    assert len(w.static) == 4 and w.moving == () and w.gate is None
    with pytest.raises(WorldError, match="did you mean 'my_world'"):
        load_world("my_wrld", worlds_dir=tmp_path)
    with pytest.raises(WorldError):
        load_world("my_world")  # not found without the folder


def test_worlds_dir_is_searched_before_shipped(tmp_path):
    write_world(tmp_path, "arena_gate", HEAD + 'description = "my own"\n')
    assert find_world("arena_gate", tmp_path) == tmp_path / "arena_gate.toml"
    w = load_world("arena_gate", worlds_dir=tmp_path)
    assert w.description == "my own" and w.gate is None
    assert load_world("arena_gate").gate is not None


def test_user_world_extends_shipped_world(tmp_path):
    write_world(tmp_path, "my_box", HEAD + 'base = "arena_empty"\ndescription = "mine"\n'
                "[[boxes]]\ncenter_m = [0.5, 0.5]\nsize_m = [0.2, 0.4, 0.3]\nyaw_rad = 0.5\n")
    w = load_world("my_box", worlds_dir=tmp_path)
    base = load_world("arena_empty")
    assert w.description == "mine"
    assert w.step_s == base.step_s and w.spawn == base.spawn and w.noise == base.noise
    assert w.static[:4] == base.static
    assert w.static[4] == Shape("box", 0.5, 0.5, 0.5, 0.1, 0.2, 0.0, 0.0, 0.3)


def test_base_tables_are_replaced_not_merged(tmp_path):
    write_world(tmp_path, "one_spawn", HEAD + 'base = "arena_empty"\n[[spawn]]\npose = [0.0, 0.0, 1.0]\n')
    assert load_world("one_spawn", worlds_dir=tmp_path).spawn == ((0.0, 0.0, 1.0),)


def test_base_description_is_not_inherited(tmp_path):
    write_world(tmp_path, "nodesc", HEAD + 'base = "arena_empty"\n')
    assert load_world("nodesc", worlds_dir=tmp_path).description == ""


def test_base_chain_of_user_worlds(tmp_path):
    write_world(tmp_path, "a", HEAD + 'base = "arena_gate"\nstep_s = 0.002\n')
    write_world(tmp_path, "b", HEAD + 'base = "a"\n')
    w = load_world("b", worlds_dir=tmp_path)
    assert w.step_s == 0.002 and w.gate == ((0.0, -0.3), (0.0, 0.3))


# --- malformed world files ---------------------------------------------------------------------------
def test_bad_toml(tmp_path):
    msg = load_bad(tmp_path, 'format = "dse-world\n')
    assert "not valid TOML" in msg and "line 1" in msg


def test_wrong_format(tmp_path):
    assert 'format: expected "dse-world"' in load_bad(tmp_path, 'format = "gazebo"\nversion = 1\n')
    assert 'format: expected "dse-world"' in load_bad(tmp_path, "version = 1\n")


def test_wrong_version(tmp_path):
    msg = load_bad(tmp_path, 'format = "dse-world"\nversion = 2\n')
    assert "version: world format version 2 is not supported" in msg and "version 1" in msg


def test_unknown_top_key_with_hint(tmp_path):
    msg = load_bad(tmp_path, HEAD + "step = 0.005\n")
    assert "step: unknown key" in msg and "did you mean 'step_s'" in msg and "allowed:" in msg


def test_unknown_nested_key_with_hint(tmp_path):
    msg = load_bad(tmp_path, HEAD + "[arena]\nsize = [4.0, 3.0]\n")
    assert "arena.size: unknown key" in msg and "did you mean 'size_m'" in msg
    msg = load_bad(tmp_path, HEAD + "[lidar]\nnum_ray = 90\n")
    assert "lidar.num_ray: unknown key" in msg and "did you mean 'num_rays'" in msg
    msg = load_bad(tmp_path, HEAD + "[[boxes]]\ncenter_m = [0, 0]\nsize_m = [1, 1, 1]\nyaw = 1\n")
    assert "boxes[0].yaw: unknown key" in msg and "did you mean 'yaw_rad'" in msg


@pytest.mark.parametrize("size", ["[1.0, 1.0]", '[1.0, "a", 1.0]', "[1, 2, 3, 4]", "1.0", "[1, true, 1]"])
def test_box_size_not_three_numbers(tmp_path, size):
    msg = load_bad(tmp_path, HEAD + f"[[boxes]]\ncenter_m = [0.0, 0.0]\nsize_m = {size}\n")
    assert "boxes[0].size_m: expected a list of 3 numbers" in msg


def test_box_size_must_be_positive(tmp_path):
    msg = load_bad(tmp_path, HEAD + "[[boxes]]\ncenter_m = [0.0, 0.0]\nsize_m = [1.0, 1.0, 0.0]\n")
    assert "boxes[0].size_m: every size must be > 0" in msg


def test_missing_and_bad_numbers(tmp_path):
    assert "cylinders[0].radius_m: missing" in load_bad(
        tmp_path, HEAD + "[[cylinders]]\ncenter_m = [0.0, 0.0]\nheight_m = 0.2\n")
    assert "cylinders[0].radius_m: -0.1 is out of range; expected > 0" in load_bad(
        tmp_path, HEAD + "[[cylinders]]\ncenter_m = [0.0, 0.0]\nradius_m = -0.1\nheight_m = 0.2\n")
    assert "step_s: expected a number, got '0.001'" in load_bad(tmp_path, HEAD + 'step_s = "0.001"\n')
    assert "step_s: 1.0 is out of range" in load_bad(tmp_path, HEAD + "step_s = 1.0\n")
    assert "arena.size_m: expected a list of 2 numbers" in load_bad(tmp_path, HEAD + "[arena]\nsize_m = [4.0]\n")
    assert "lidar.num_rays: expected a whole number" in load_bad(tmp_path, HEAD + "[lidar]\nnum_rays = 90.5\n")
    assert "lidar.range_min_m must be below lidar.range_max_m" in load_bad(
        tmp_path, HEAD + "[lidar]\nrange_min_m = 4.0\n")


def test_wrong_table_shapes(tmp_path):
    assert "boxes: expected an array of tables ([[boxes]])" in load_bad(tmp_path, HEAD + "boxes = 5\n")
    assert "arena: expected a table" in load_bad(tmp_path, HEAD + "arena = 3\n")
    assert "boxes[0]: expected a table" in load_bad(tmp_path, HEAD + "boxes = [5]\n")


def test_spawn_outside_arena(tmp_path):
    msg = load_bad(tmp_path, HEAD + "[[spawn]]\npose = [2.5, 0.0, 0.0]\n")
    assert "spawn[0].pose: (2.5, 0) lies outside the arena (x -2.000 .. 2.000 m, y -1.500 .. 1.500 m)" in msg
    msg = load_bad(tmp_path, HEAD + "[[spawn]]\npose = [0.0, 0.0, 0.0]\n[[spawn]]\npose = [0.0, -1.5, 0.0]\n")
    assert "spawn[1].pose" in msg and "outside" in msg


def test_spawn_pose_needs_three_numbers(tmp_path):
    msg = load_bad(tmp_path, HEAD + "[[spawn]]\npose = [0.0, 0.0]\n")
    assert "spawn[0].pose: expected a list of 3 numbers" in msg


def test_gate_endpoints_must_differ(tmp_path):
    msg = load_bad(tmp_path, HEAD + "[gate]\na_m = [0.0, 0.0]\nb_m = [0.0, 0.0]\n")
    assert "gate: a_m and b_m must differ" in msg


@pytest.mark.parametrize("extra, expect", [
    ('shape = "sphere"\nsize_m = [0.1, 0.1, 0.1]\npath_m = [[0, 0], [1, 0]]\nspeed_mps = 0.1\n',
     'moving[0].shape: expected "box" or "cylinder"'),
    ("size_m = [0.1, 0.1, 0.1]\npath_m = [[0, 0]]\nspeed_mps = 0.1\n",
     "moving[0].path_m: expected a list of at least 2 [x, y] points"),
    ("size_m = [0.1, 0.1, 0.1]\npath_m = [[0, 0], [1, 0]]\n", "moving[0].speed_mps: missing"),
    ('size_m = [0.1, 0.1, 0.1]\npath_m = [[0, 0], [1, 0]]\nspeed_mps = 0.1\nmode = "bounce"\n',
     'moving[0].mode: expected "pingpong" or "loop"'),
    ("size_m = [0.1, 0.1, 0.1]\npath_m = [[0, 0], [1, 0]]\nspeed_mps = 0.1\nwait_s = -1\n",
     "moving[0].wait_s: -1 is out of range"),
    ("size_m = [0.1, 0.1, 0.1]\npath_m = [[0, 0], [1, 0]]\nspeed = 0.1\n",
     "moving[0].speed: unknown key (did you mean 'speed_mps'?)"),
])
def test_bad_moving_body(tmp_path, extra, expect):
    assert expect in load_bad(tmp_path, HEAD + "[[moving]]\n" + extra)


def test_base_cycle(tmp_path):
    write_world(tmp_path, "c2", HEAD + 'base = "c1"\n')
    msg = load_bad(tmp_path, HEAD + 'base = "c2"\n', name="c1")
    assert "base: worlds extend each other in a cycle" in msg


def test_base_self_reference_is_a_cycle(tmp_path):
    assert "cycle" in load_bad(tmp_path, HEAD + 'base = "selfish"\n', name="selfish")


def test_base_not_a_string(tmp_path):
    assert "base: expected the name of another world" in load_bad(tmp_path, HEAD + "base = 3\n")


def test_unknown_base_names_file_and_key(tmp_path):
    msg = load_bad(tmp_path, HEAD + 'base = "arena_emty"\n')
    assert "base" in msg and "did you mean 'arena_empty'" in msg


def test_error_in_base_world_names_base_file(tmp_path):
    write_world(tmp_path, "broken_base", HEAD + "stepp = 1\n")
    write_world(tmp_path, "child", HEAD + 'base = "broken_base"\n')
    with pytest.raises(WorldError) as e:
        load_world("child", worlds_dir=tmp_path)
    assert "stepp: unknown key" in str(e.value)


# --- moving bodies ------------------------------------------------------------------------------------
def door() -> Moving:
    return load_world("arena_door").moving[0]


@pytest.mark.parametrize("t, y", [
    (0.0, 0.0),  # starts at the first point (closed)
    (1.0, 0.1), (3.0, 0.3),  # sliding open at 0.1 m/s
    (6.0, 0.6),  # far end after travel time 0.6 m / 0.1 m/s
    (8.0, 0.6), (10.9, 0.6),  # waits 5 s there
    (11.0, 0.6), (12.0, 0.5), (14.0, 0.3),  # comes back
    (17.0, 0.0), (19.0, 0.0), (21.9, 0.0),  # waits 5 s at the start
    (22.0, 0.0), (25.0, 0.3), (28.0, 0.6),  # period 2 * (6 + 5) = 22 s
])
def test_door_pingpong_with_wait(t, y):
    x, yy = door().pose_at(t)
    assert x == pytest.approx(0.0)
    assert yy == pytest.approx(y, abs=1e-9)


def test_door_is_periodic():
    d = door()
    for t in (0.3, 2.7, 7.1, 13.3, 18.0, 21.5):
        for k in (1, 2, 5):
            assert d.pose_at(t + 22.0 * k) == pytest.approx(d.pose_at(t), abs=1e-9)


def test_box_pingpong_stays_on_its_path():
    box = load_world("arena_box").moving[0]
    travel = 2.4 / 0.15
    assert box.pose_at(0.0) == pytest.approx((-1.2, 0.0))
    assert box.pose_at(travel) == pytest.approx((1.2, 0.0))
    assert box.pose_at(travel + 1.9) == pytest.approx((1.2, 0.0))
    assert box.pose_at(2 * travel + 2.0) == pytest.approx((-1.2, 0.0))
    for i in range(200):
        x, y = box.pose_at(i * 0.37)
        assert -1.2 - 1e-9 <= x <= 1.2 + 1e-9 and y == 0.0


def test_loop_mode_goes_round_and_waits_at_start():
    shape = Shape("box", 0.0, 0.0, 0.0, 0.1, 0.1, 0.0, 0.0, 0.2)
    m = Moving("sq", shape, ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)), speed_mps=1.0, wait_s=0.5, loop=True)
    total = 1.0 + 1.0 + math.sqrt(2.0)
    assert m.pose_at(0.5) == pytest.approx((0.5, 0.0))
    assert m.pose_at(1.5) == pytest.approx((1.0, 0.5))
    assert m.pose_at(2.0 + math.sqrt(2.0) / 2) == pytest.approx((0.5, 0.5))
    assert m.pose_at(total + 0.25) == pytest.approx((0.0, 0.0))  # waiting at the start
    assert m.pose_at(total + 0.5 + 0.5) == pytest.approx((0.5, 0.0))  # period total + wait


def test_loop_world_file(tmp_path):
    write_world(tmp_path, "looper", HEAD + '[[moving]]\nshape = "cylinder"\nradius_m = 0.1\nheight_m = 0.2\n'
                "path_m = [[0, 0], [1, 0], [1, 1]]\nspeed_mps = 0.5\nmode = \"loop\"\n"
                "[[spawn]]\npose = [-1.5, 0.0, 0.0]\n")  # clear of the body's start
    m = load_world("looper", worlds_dir=tmp_path).moving[0]
    assert m.loop and m.name == "moving0"
    assert m.shape.kind == "cylinder" and m.shape.r == 0.1
    assert m.pose_at(1.0) == pytest.approx((0.5, 0.0))


def test_zero_length_moving_path_is_rejected_or_stands_still(tmp_path):
    path = write_world(tmp_path, "stuck", HEAD + "[[moving]]\nsize_m = [0.1, 0.1, 0.1]\n"
                       "path_m = [[0.5, 0.5], [0.5, 0.5]]\nspeed_mps = 0.1\n")
    try:
        w = load_world("stuck", worlds_dir=tmp_path)
    except WorldError as exc:
        assert str(path) in str(exc) and "moving[0].path_m" in str(exc)
        return
    assert w.moving[0].pose_at(1.0) == pytest.approx((0.5, 0.5))


# --- rates ---------------------------------------------------------------------------------------------
def test_check_rates_whole_multiples():
    assert check_rates(load_world("arena_empty"), 0.01) == (2, 20)
    assert check_rates(load_world("arena_empty_test"), 0.01) == (10, 20)
    assert check_rates(load_world("arena_gate"), 0.02) == (4, 10)
    assert check_rates(load_world("arena_gate"), 0.2) == (40, 1)


@pytest.mark.parametrize("time_cycle", [0.003, 0.0075, 0.001, 0.0125])
def test_check_rates_rejects_non_multiple_of_step(time_cycle):
    with pytest.raises(ConfigError) as e:
        check_rates(load_world("arena_empty"), time_cycle, source="my.toml")
    msg = str(e.value)
    assert msg.startswith("my.toml: time_cycle:")
    assert f"{time_cycle} s is not a whole multiple" in msg and "step_s 0.005" in msg


def test_check_rates_rejects_non_divisor_of_lidar_period():
    with pytest.raises(ConfigError, match="time_cycle: the lidar period 0.2 s .* not a whole multiple of "
                                          "time_cycle 0.03"):
        check_rates(load_world("arena_empty"), 0.03)


def test_check_rates_test_world_accepts_finer_cycle():
    assert check_rates(load_world("arena_empty_test"), 0.004) == (4, 50)
    with pytest.raises(ConfigError):
        check_rates(load_world("arena_empty"), 0.004)

"""Real PyBullet worlds: lidar agreement, motion fidelity, walls, determinism, layouts, moving bodies."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import one_state

from dse_cli import config as cfgmod
from dse_cli.episodes.assembly import prepare
from dse_cli.genome import genome_from_dict, load_genome
from dse_cli.resources import template
from dse_cli.run.evaluate import evaluate_genome, fixed_behaviour_genome
from dse_cli.sim import robot
from dse_cli.sim.world import World
from dse_cli.sim.worldspec import load_world

pytestmark = pytest.mark.sim

EXAMPLE = template("example_genome.json")


def prep_for(tmp_path: Path | None = None, **flags):
    cfg = cfgmod.load(None, {"seed": 1, **flags}, cwd=tmp_path or Path("/nonexistent"))
    return prepare(cfg)


def write_world(tmp_path: Path, name: str, text: str) -> str:
    (tmp_path / f"{name}.toml").write_text('format = "dse-world"\nversion = 1\n' + text)
    return str(tmp_path)


def trace_of(tmp: Path, prep, genome, seed=1, repeats=1):
    path = tmp / f"trace_{seed}_{id(prep)}.csv"
    report = evaluate_genome(prep, genome, seed, repeats, trace_path=path)
    import csv

    rows = list(csv.DictReader(path.open()))
    return report, rows


# --- lidar ------------------------------------------------------------------------------------
def scan_agreement(world: World, slot: int) -> np.ndarray:
    """Per ray: do the analytic caster and rayTestBatch agree (both no hit, or within 5 mm)?"""
    a = world.scan_raw(slot, "analytic")
    b = world.scan_raw(slot, "pybullet")
    with np.errstate(invalid="ignore"):
        return (np.isinf(a) & np.isinf(b)) | (np.abs(a - b) < 0.005)


def test_analytic_lidar_agrees_with_raytestbatch(tmp_path):
    wd = write_world(tmp_path, "clutter", """
[[boxes]]
center_m = [0.7, 0.4]
size_m = [0.3, 0.2, 0.3]
yaw_rad = 0.6
[[boxes]]
center_m = [-0.8, -0.5]
size_m = [0.5, 0.1, 0.3]
yaw_rad = -1.1
[[boxes]]
center_m = [0.0, 1.0]
size_m = [0.2, 0.2, 0.1]   # below the lidar plane: neither caster may see it
[[cylinders]]
center_m = [-0.3, 0.6]
radius_m = 0.15
height_m = 0.4
[[moving]]
shape = "box"
size_m = [0.3, 0.3, 0.3]
path_m = [[-1.0, -1.0], [1.0, -1.0]]
speed_mps = 0.2
[[spawn]]
pose = [0.0, 0.0, 0.0]
[[spawn]]
pose = [0.3, -0.3, 2.0]
[[spawn]]
pose = [-1.2, 0.2, -0.7]
""")
    spec = load_world("clutter", wd)
    rng = np.random.default_rng(5)
    agree = []
    for layout in ("isolated", "shared"):
        world = World(spec, 3, layout)
        try:
            for _ in range(8):
                for i in range(3):
                    while True:  # a free pose, with the moving box anywhere on its path
                        pose = (rng.uniform(-1.7, 1.7), rng.uniform(-1.2, 1.2), rng.uniform(-math.pi, math.pi))
                        world.reset_slot(i, *pose)
                        world.slots[i].steps = int(rng.integers(0, 4000))
                        if world.clearance(i, *pose, world.time_of(i)) > 0.01:
                            break
                for i in range(3):
                    ok = scan_agreement(world, i)
                    assert ok.mean() >= 0.98  # a ray grazing an edge may hit in one caster only
                    agree.append(ok)
        finally:
            world.close()
    assert np.concatenate(agree).mean() >= 0.998


def test_lidar_conventions():
    spec = load_world("arena_empty")
    world = World(spec, 1)
    try:
        world.reset_slot(0, 0.0, 0.0, 0.0)
        raw = world.scan_raw(0)
        ox = robot.LIDAR_OFFSET_M[0]
        assert raw[0] == pytest.approx(2.0 - ox, abs=1e-9)  # index 0 straight ahead
        assert raw[90] == pytest.approx(1.5, abs=1e-9)  # counter-clockwise: index 90 is left (+y)
        assert raw[180] == pytest.approx(2.0 + ox, abs=1e-9)
        world.reset_slot(0, 2.0 - 0.04, 0.0, 0.0)  # pressed against the east wall
        r = world.scan(0, 0.0, None)
        assert r[0] == 0.0  # too close to measure: 0.0
        world.reset_slot(0, 0.0, 0.0, 0.0)
        big = load_world("arena_empty")
        import dataclasses

        far = World(dataclasses.replace(big, lidar=dataclasses.replace(big.lidar, range_max_m=1.0)), 1)
        far.reset_slot(0, 0.0, 0.0, 0.0)
        assert np.isinf(far.scan(0, 0.0, None)[0])  # nothing within range_max: inf
        far.close()
    finally:
        world.close()


# --- motion fidelity ----------------------------------------------------------------------------
def test_straight_and_turn_match_commanded_within_2_percent():
    spec = load_world("arena_empty")
    world = World(spec, 1)
    try:
        world.reset_slot(0, -1.5, 0.0, 0.0)
        for _ in range(500):  # 5 s at 0.2 m/s
            world.drive(0, 0.2, 0.0)
        x, y, th = world.pose(0)
        assert x + 1.5 == pytest.approx(1.0, rel=0.02)
        world.reset_slot(0, 0.0, 0.0, 0.0)
        for _ in range(200):  # 2 s at 0.4 rad/s
            world.drive(0, 0.0, 0.4)
        assert world.pose(0)[2] == pytest.approx(0.8, rel=0.02)
    finally:
        world.close()


def test_forward_behaviour_episode_drives_commanded_distance(tmp_path):
    prep = prep_for(noise=False, time_eval=5.0, dist_min_move=0.0)
    report, rows = trace_of(tmp_path, prep, fixed_behaviour_genome(prep, "forward"))
    x0, xe = -1.0, float(rows[-1]["x_m"])
    # 5 s at 0.2 m/s, less the 0.08-s ramp at 2.5 m/s² (0.008 m) and the wait for the motor's first tick
    # (its random phase, up to 1/30 s, and the command's delay, up to 0.01 s: at most 0.009 m)
    assert 0.983 <= xe - x0 <= 0.992
    assert report.results[0].components["distance"] == pytest.approx(xe - x0, abs=1e-3)


def footprint_points(x, y, th, n=24):
    hx, hy = robot.HALF
    cx, cy = x + robot.BODY_OFFSET_X_M * math.cos(th), y + robot.BODY_OFFSET_X_M * math.sin(th)
    pts = []
    for k in range(n):
        u = k / n * 4
        side, f = int(u), u - int(u)
        lx, ly = [(-hx + 2 * hx * f, -hy), (hx, -hy + 2 * hy * f), (hx - 2 * hx * f, hy), (-hx, hy - 2 * hy * f)][side]
        pts.append((cx + lx * math.cos(th) - ly * math.sin(th), cy + lx * math.sin(th) + ly * math.cos(th)))
    return pts


def inside_any(px, py, shapes, tol=1e-6):
    for s in shapes:
        dx, dy = px - s.x, py - s.y
        lx, ly = dx * math.cos(s.yaw) + dy * math.sin(s.yaw), -dx * math.sin(s.yaw) + dy * math.cos(s.yaw)
        if abs(lx) < s.hx - tol and abs(ly) < s.hy - tol:
            return True
    return False


@pytest.mark.parametrize("name", ["arena_empty", "arena_gate"])
def test_robot_never_passes_through_a_wall(name):
    spec = load_world(name)
    world = World(spec, 1)
    rng = np.random.default_rng(3)
    contacts = 0
    try:
        world.reset_slot(0, -1.0, 1.0, 0.0)
        v, w = 0.22, 0.0
        for k in range(9000):  # 90 s of random driving at full speed, into walls and corners
            if k % 400 == 0:  # turn for a random time, then drive on for 3 s
                v, w = 0.0, 2.84
            elif k % 400 == int(rng.integers(1, 100)) or k % 400 == 100:
                v, w = float(rng.choice([0.22, -0.22])), float(rng.choice([0.0, 0.0, 0.5, -0.5]))
            contact = world.drive(0, v, w)
            contacts += contact
            x, y, th = world.pose(0)
            for px, py in footprint_points(x, y, th):
                assert abs(px) <= 2.0 + 1e-6 and abs(py) <= 1.5 + 1e-6, (k, px, py)
                assert not inside_any(px, py, spec.static), (k, px, py)
        assert contacts > 0  # it did hit walls
    finally:
        world.close()


@pytest.mark.parametrize("name", ["arena_empty", "arena_gate"])
def test_default_worlds_reproduce_test_worlds(name, tmp_path):
    """Noise off: the example genome's final position after 20 s within 5 cm of the _test world's."""
    finals = []
    for world in (name, f"{name}_test"):
        prep = prep_for(world=world, noise=False, time_eval=20.0)
        report, rows = trace_of(tmp_path, prep, load_genome(EXAMPLE, prep.template.spec))
        finals.append((float(rows[-1]["x_m"]), float(rows[-1]["y_m"])))
    assert math.dist(*finals) < 0.05, finals


# --- determinism and layouts ----------------------------------------------------------------------
def test_same_seed_identical_different_seed_different(tmp_path):
    prep = prep_for(world="arena_gate", time_eval=20.0)
    g = load_genome(EXAMPLE, prep.template.spec)
    _, a = trace_of(tmp_path, prep, g, seed=7)
    _, b = trace_of(tmp_path, prep, g, seed=7)
    _, c = trace_of(tmp_path, prep, g, seed=8)
    assert a == b
    assert (a[-1]["x_m"], a[-1]["y_m"]) != (c[-1]["x_m"], c[-1]["y_m"])


@pytest.mark.parametrize("world", ["arena_gate", "arena_box"])
def test_isolated_slots_give_the_lone_bot_result(world):
    lone = prep_for(world=world, time_eval=8.0, num_bots=1)
    many = prep_for(world=world, time_eval=8.0, num_bots=3)
    g = load_genome(EXAMPLE, lone.template.spec)
    a = evaluate_genome(lone, g, 11, repeats=5).results
    b = evaluate_genome(many, g, 11, repeats=5).results  # 5 on 3 slots: later ones start mid-way
    assert [(r.fitness, r.components) for r in a] == [(r.fitness, r.components) for r in b]
    assert len({r.fitness for r in a}) > 1  # the seeds differ, and so do the results


def two_bots_world(tmp_path, behaviours_text=None):
    text = """base = "arena_empty"
[[spawn]]
pose = [-0.6, 0.0, 0.0]
[[spawn]]
pose = [0.6, 0.0, 3.141592653589793]
"""
    return write_world(tmp_path, "facing", text)


def test_shared_bots_see_and_stop_for_each_other(tmp_path):
    wd = two_bots_world(tmp_path)
    prep = prep_for(worlds_dir=wd, world="facing", layout="shared", num_bots=2, noise=False, time_eval=6.0)
    report, rows = trace_of(tmp_path, prep, fixed_behaviour_genome(prep, "forward"), repeats=2)
    assert all(r.status == "DONE" for r in report.results)
    last = {r["repeat"]: r for r in rows}
    x0, x1 = float(last["0"]["x_m"]), float(last["1"]["x_m"])
    assert 0.15 < x1 - x0 < 0.5  # they drove towards each other and stopped, apart (started 1.2 m)
    assert float(last["0"]["front"]) < 0.5  # bot 0 sees bot 1 ahead


def test_shared_bots_collide_and_never_overlap(tmp_path):
    wd = two_bots_world(tmp_path)
    (tmp_path / "blind.toml").write_text('format = "dse-behaviours"\nversion = 1\ndist_obstacle = 0.0\n'
                                         '[behaviours.forward]\nvel_linear = 0.2\n')
    (tmp_path / "tmpl.json").write_text('{"format": "dse-fsm-template", "version": 1, "behaviour_set": '
                                        '"blind.toml", "variables": {"front": [0.12, 3.5]}}')
    prep = prep_for(worlds_dir=wd, world="facing", layout="shared", num_bots=2, noise=False, time_eval=6.0,
                    file_template=str(tmp_path / "tmpl.json"))
    genome = genome_from_dict(one_state("forward", "blind.toml"),
                              prep.template.spec, "test")
    report, rows = trace_of(tmp_path, prep, genome, repeats=2)
    assert all(r.components["t_collision"] > 1.0 for r in report.results)
    last = {r["repeat"]: r for r in rows}
    gap = float(last["1"]["x_m"]) - float(last["0"]["x_m"])
    # front of each body is 0.037 m ahead of its axle: touching at a gap of 0.074 m
    assert 0.074 - 1e-6 <= gap < 0.09


def test_moving_box_is_seen_and_hits_a_standing_robot():
    spec = load_world("arena_box")
    world = World(spec, 1)
    try:
        world.reset_slot(0, 0.8, 0.0, math.pi)  # on the box's path, facing the box's start
        seen = hit = False
        for k in range(3000):
            contact = world.drive(0, 0.0, 0.0)
            hit = hit or contact
            if k % 20 == 0:
                r = world.scan(0, 0.0, None)
                seen = seen or (0.12 < r[0] < 1.0)
        assert seen and hit
    finally:
        world.close()


def test_door_opens_and_closes():
    spec = load_world("arena_door")
    world = World(spec, 1)
    try:
        world.reset_slot(0, -0.5, 0.0, 0.0)  # in front of the gate, looking through it
        ahead = []
        for k in range(2300):  # 23 s: one whole door period
            world.drive(0, 0.0, 0.0)
            if k % 20 == 0:
                ahead.append(float(world.scan_raw(0)[0]))
        near = [d for d in ahead if d < 0.6]  # the closed door is 0.5 - 0.032 - 0.02 ahead
        far = [d for d in ahead if d > 2.0]  # open: the east wall
        assert near and far
    finally:
        world.close()


def test_gate_fitness_counts_a_passing(tmp_path):
    wd = write_world(tmp_path, "gate_run", 'base = "arena_gate"\n[[spawn]]\npose = [-1.0, 0.0, 0.0]\n')
    prep = prep_for(worlds_dir=wd, world="gate_run", fitness="gate", noise=False, time_eval=10.0)
    report = evaluate_genome(prep, fixed_behaviour_genome(prep, "forward"), 1)
    c = report.results[0].components
    assert c["gate_passes"] == 1
    from dse_cli.fitness import GATE_HYSTERESIS_M

    t_pass = (1.0 + GATE_HYSTERESIS_M) / 0.2  # the robot counts as through once clear of the doorway
    assert c["gate_bonus"] == pytest.approx(10.0 * (1 - t_pass / 60.0), abs=0.05)
    assert report.results[0].fitness == pytest.approx(c["distance"] - c["t_collision"] + c["gate_bonus"])


def test_plugin_exception_is_a_fail_with_traceback(tmp_path):
    (tmp_path / "boom.py").write_text(
        "from dse_cli.fitness import FitnessFunction\n"
        "class Boom(FitnessFunction):\n"
        "    def fitness_updater(self):\n"
        "        if self.time_s > 0.5:\n"
        "            raise RuntimeError('boom at half a second')\n")
    prep = prep_for(file_fitness=str(tmp_path / "boom.py"), time_eval=2.0)
    r = evaluate_genome(prep, load_genome(EXAMPLE, prep.template.spec), 1, repeats=2).results
    assert [x.status for x in r] == ["FAIL", "FAIL"]
    assert math.isnan(r[0].fitness)
    assert "boom at half a second" in r[0].message and "boom.py" in r[0].traceback


def test_target_status_codes_and_deadline(tmp_path):
    (tmp_path / "slow.py").write_text(
        "import time\nfrom dse_cli.fitness import Driver\n"
        "class Slow(Driver):\n"
        "    def fitness_updater(self):\n"
        "        super().fitness_updater()\n"
        "        time.sleep(0.002)\n")
    from dse_cli.episodes.episode import run_on_world
    from dse_cli.genome import genome_to_dict
    from dse_cli.records import EvalRequest

    prep = prep_for(file_fitness=str(tmp_path / "slow.py"), time_eval=10.0, time_timeout=0.5, num_bots=2)
    g = genome_to_dict(load_genome(EXAMPLE, prep.template.spec))
    world = World(prep.world, 2)
    seen: list[tuple[int, str]] = []
    try:
        results = run_on_world(world, prep.setup, [EvalRequest(0, g, 1, 0), EvalRequest(0, g, 2, 1)],
                               on_status=lambda slot, code: seen.append((slot, code)))
    finally:
        world.close()
    assert [r.status for r in results] == ["TIMEOUT", "TIMEOUT"]
    assert "time_timeout" in results[0].message and 0 < results[0].time_sim_s < 10.0
    assert [c for s, c in seen if s == 0] == ["WAIT", "REST", "PROG", "TIMEOUT", "WAIT"]
    fast = prep_for(time_eval=1.0, num_bots=1)
    world = World(fast.world, 1)
    seen.clear()
    try:
        run_on_world(world, fast.setup, [EvalRequest(0, g, 1, 0)], on_status=lambda s, c: seen.append((s, c)))
    finally:
        world.close()
    assert [c for _, c in seen] == ["WAIT", "REST", "PROG", "DONE", "WAIT"]

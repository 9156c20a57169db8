"""The physics: the wheel motor model, the dynamic PyBullet model, and their agreement (issue 9)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.assembly import prepare
from dse_cli.cli import app
from dse_cli.errors import ConfigError, WorldError
from dse_cli.evaluate import evaluate_genome
from dse_cli.genome import genome_from_dict, load_genome
from dse_cli.resources import template
from dse_cli.sim import fidelity, robot
from dse_cli.sim.worldspec import load_world

EXAMPLE = template("example_genome.json")
CHATTER = {"format": "dse-fsm", "version": 1, "behaviour_set": "basic_4", "start": "a",
           "states": {"a": {"behaviour": "forward"}, "b": {"behaviour": "backward"}},
           "transitions": [{"from": "a", "to": "b", "guard": "time_state >= 0"},
                           {"from": "b", "to": "a", "guard": "time_state >= 0"}]}


def prep_for(**flags):
    return prepare(cfgmod.load(None, {"seed": 1, **flags}, cwd=Path("/nonexistent")))


def write_world(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "w.toml"
    path.write_text('format = "dse-world"\nversion = 1\nbase = "arena_empty"\n' + text)
    return path


# --- the motor model (no PyBullet) -----------------------------------------------------------
def test_motor_ramps_at_the_acceleration_limit():
    m = robot.Motor(1.0, 30.0, 0.005)
    speeds = [m.step(0.2, -0.2) for _ in range(60)]
    assert speeds[0] == pytest.approx((0.005, -0.005))
    assert speeds[19] == pytest.approx((0.1, -0.1))  # 1 m/s² for 0.1 s
    assert speeds[-1] == pytest.approx((0.2, -0.2))
    assert all(b[0] - a[0] <= 0.005 + 1e-12 for a, b in zip(speeds, speeds[1:]))


def test_motor_holds_the_command_between_ticks():
    m = robot.Motor(1e5, 30.0, 0.005)  # fast wheels: the speed is the command it sampled
    seen = []
    for n in range(40):
        seen.append(m.step(float(n), 0.0)[0])
    ticks = sorted(set(seen))
    assert ticks == [0.0, 7.0, 14.0, 20.0, 27.0, 34.0]  # sampled every 1/30 s = 6.67 steps of 5 ms
    m.reset()
    assert m.step(5.0, 0.0)[0] == 5.0


def test_motor_cancels_a_command_that_reverses_every_cycle():
    m = robot.Motor(1.0, 30.0, 0.005)
    peak = 0.0
    for k in range(2000):
        cmd = 0.2 if (k // 2) % 2 == 0 else -0.2  # reverses every control cycle (two physics steps)
        peak = max(peak, abs(m.step(cmd, cmd)[0]))
    assert peak <= 0.2 + 1e-12
    m2 = robot.Motor(1.0, 100.0, 0.005)  # a motor as fast as the control loop never gets far
    assert max(abs(m2.step(0.2 if (k // 2) % 2 == 0 else -0.2, 0.0)[0]) for k in range(2000)) <= 0.0101


@pytest.mark.parametrize("key,value,fix", [("accel_mps2", -1.0, "motor.accel_mps2"), ("rate_hz", 0, "motor.rate_hz"),
                                           ("max_torque_nm", 0.0, "motor.max_torque_nm")])
def test_bad_motor_parameters_name_the_key(tmp_path, key, value, fix):
    path = write_world(tmp_path, f"[motor]\n{key} = {value}\n")
    with pytest.raises(WorldError, match=rf"{path}: {fix}: .* out of range"):
        load_world(str(path))


def test_motor_parameters_come_from_the_world_file(tmp_path):
    spec = load_world(str(write_world(tmp_path, "[motor]\naccel_mps2 = 2.5\nrate_hz = 50\n")))
    assert (spec.motor.accel_mps2, spec.motor.rate_hz, spec.motor.max_torque_nm) == (2.5, 50.0, 1.4)
    assert load_world("arena_gate").motor == spec.motor.__class__()


def test_unknown_physics_is_one_line():
    with pytest.raises(ConfigError, match="physics: 'gazebo' is not one of kinematic, dynamic"):
        cfgmod.load(None, {"physics": "gazebo"}, cwd=Path("/nonexistent"))


def test_coarse_step_is_refused_for_dynamic_before_any_world_starts(tmp_path):
    path = write_world(tmp_path, "step_s = 0.02\n")
    res = CliRunner().invoke(app, ["test-eval", str(EXAMPLE), "--world", str(path), "--physics", "dynamic",
                                   "--time-eval", "1", "--seed", "1"])
    assert res.exit_code == 2, res.output
    assert "physics: 'dynamic' needs a physics step of at most 0.01 s" in res.output
    assert "Traceback" not in res.output
    res = CliRunner().invoke(app, ["evolve", "--world", str(path), "--physics", "dynamic", "--dry-run",
                                   "--run-dir", str(tmp_path / "run")])
    assert res.exit_code == 2 and "step_s = 0.02" in res.output, res.output


# --- real PyBullet ---------------------------------------------------------------------------
@pytest.mark.sim
def test_kinematic_wheels_turn_while_the_base_stalls_at_a_wall():
    from dse_cli.sim.world import World

    world = World(load_world("arena_empty").without_noise(), 1)
    world.reset_slot(0, 1.7, 0.0, 0.0)  # 0.3 m from the east wall (inner face at x = 2.0)
    for _ in range(400):
        world.drive(0, 0.2, 0.0)
    x, _, _ = world.pose(0)
    odom_x = world.odometry(0)[0]
    assert 1.95 < x + robot.FOOTPRINT_M[0] / 2 + robot.BODY_OFFSET_X_M <= 2.0  # stopped at the wall
    assert odom_x > 0.7  # the wheels slipped on for the rest of the 4 s: the encoders counted them
    world.close()


@pytest.mark.sim
@pytest.mark.parametrize("kind,seed", [("scripted", 0), ("chatter", 0), ("random", 1), ("random", 2), ("random", 3)])
def test_kinematic_and_dynamic_trajectories_agree(kind, seed):
    """Open-loop commands in free space, 20 s: measured up to 1.0 cm / 0.9° after 10 s and 1.9 cm / 1.5°
    after 20 s (tools/bench.py physics); the bounds leave room for PyBullet's cylinder contact."""
    runs = fidelity.both_models(fidelity.free_space(), fidelity.commands(kind, 2000, seed), 500)
    err = fidelity.errors(*runs)  # at 5, 10, 15, 20 s
    assert err[1][0] < 0.05 and math.degrees(err[1][1]) < 5, err
    assert err[3][0] < 0.10 and math.degrees(err[3][1]) < 10, err
    travelled = math.hypot(*runs[0][3][:2])
    assert kind == "random" or travelled > 0.5  # the comparison is not between two robots standing still


@pytest.mark.sim
@pytest.mark.parametrize("physics", ["kinematic", "dynamic"])
def test_reversing_every_cycle_does_not_score(physics):
    """The old artefact: 12.0 (0.2 m/s on the spot for 60 s). Now the wheels cannot follow, the robot
    drives off slowly (30 Hz motor updates alias the 100 Hz reversals), stops at the middle wall and
    gets nothing for it."""
    prep = prep_for(world="arena_gate", fitness="gate", physics=physics)
    report = evaluate_genome(prep, genome_from_dict(CHATTER, prep.template.spec, "chatter"), 1, 2)
    for r in report.results:
        assert r.status == "DONE"
        assert r.fitness < 1.0 and r.components["distance"] < 2.5, r.components


@pytest.mark.sim
def test_wall_avoiding_genome_scores_alike_in_both_models():
    results = {}
    for physics in ("kinematic", "dynamic"):
        prep = prep_for(world="arena_gate", fitness="gate", physics=physics, time_eval=30.0)
        results[physics] = evaluate_genome(prep, load_genome(EXAMPLE, prep.template.spec), 1, 2).mean_std()[0]
    assert results["kinematic"] > 2.0
    assert abs(results["dynamic"] - results["kinematic"]) <= 0.2 * abs(results["kinematic"]), results


@pytest.mark.sim
def test_dynamic_results_do_not_depend_on_slot_neighbours_or_history():
    from dse_cli.episode import run_on_world
    from dse_cli.genome import genome_to_dict
    from dse_cli.records import EvalRequest
    from dse_cli.sim.world import build_world

    prep = prep_for(world="arena_box", physics="dynamic", time_eval=4.0)
    genome = genome_to_dict(load_genome(EXAMPLE, prep.template.spec))
    reqs = [EvalRequest(0, genome, s, i) for i, s in enumerate((11, 12, 13, 14))]
    lone = build_world(prep.world, prep.cfg)
    alone = run_on_world(lone, prep.setup, reqs[3:])  # request 3 in a fresh world
    lone.close()
    world = build_world(prep.world, prep.cfg.replace(num_bots=3))
    together = run_on_world(world, prep.setup, reqs)  # request 3 after request 0, beside 1 and 2
    world.close()
    assert [r.status for r in together] == ["DONE"] * 4
    assert together[3].fitness == alone[0].fitness and together[3].components == alone[0].components
    assert len({r.fitness for r in together}) == 4


@pytest.mark.sim
def test_dynamic_robots_collide_in_a_shared_arena():
    from dse_cli.sim.world import build_world

    prep = prep_for(physics="dynamic", layout="shared", num_bots=2, noise=False)
    world = build_world(prep.world, prep.cfg)
    world.reset_slot(0, -0.4, 0.0, 0.0)
    world.reset_slot(1, 0.4, 0.0, math.pi)
    gaps, first_contact = [], None
    for _ in range(600):
        world.drive(0, 0.2, 0.0)
        world.drive(1, 0.2, 0.0)
        gaps.append(world.pose(1)[0] - world.pose(0)[0])
        if first_contact is None and world.slots[0].robot_contact:
            first_contact = gaps[-1]
    world.close()
    # head on, their fronts (0.038 m ahead of the axles) meet; then they push, turn and slide off each
    # other, but never through
    assert first_contact is not None and 0.07 < first_contact < 0.08, first_contact
    assert min(gaps) > 0.04, min(gaps)


@pytest.mark.sim
def test_dynamic_robot_does_not_pass_a_wall():
    from dse_cli.sim.dynamic import DynamicWorld

    world = DynamicWorld(load_world("arena_empty").without_noise(), 1)
    world.reset_slot(0, 1.7, 0.0, 0.0)
    contact = False
    for _ in range(400):
        contact = world.drive(0, 0.2, 0.0) or contact
    x, _, _ = world.pose(0)
    world.close()
    assert contact and 1.9 < x + 0.038 < 2.01


@pytest.mark.sim
def test_evolve_in_dynamic_physics_is_the_same_for_any_num_worlds_and_num_bots(tmp_path):
    from dse_cli import run

    small = {"world": "arena_gate", "num_population": 4, "num_generations": 2, "time_eval": 2.0, "seed": 5,
             "physics": "dynamic"}
    outs = []
    for worlds, bots in ((1, 1), (2, 2)):
        d = tmp_path / f"run{worlds}{bots}"
        cfg = cfgmod.load(None, {**small, "num_worlds": worlds, "num_bots": bots}, cwd=Path("/nonexistent"))
        run.execute(run.plan(cfg, d))
        outs.append([line.rsplit(",", 2)[0] for line in (d / "stats.csv").read_text().splitlines()]
                    + [(d / "hall_of_fame.json").read_text()])
    assert outs[0] == outs[1]


@pytest.mark.sim
def test_resume_of_a_run_made_with_the_old_physics_is_refused(tmp_path):
    import json

    d = tmp_path / "run"
    args = ["evolve", "--quiet", "--no-report", "--run-dir", str(d), "--num-population", "2", "--num-generations", "1",
            "--time-eval", "0.5", "--seed", "3"]
    assert CliRunner().invoke(app, args).exit_code == 0
    info = json.loads((d / "versions.json").read_text())
    assert info["sim_model"] == robot.SIM_MODEL
    del info["sim_model"]  # what dse 0.1 wrote
    (d / "versions.json").write_text(json.dumps(info))
    before = (d / "stats.csv").read_text()
    res = CliRunner().invoke(app, ["evolve", "--resume", str(d), "--num-generations", "3"])
    assert res.exit_code == 2, res.output
    assert "simulation (model 1) differs from this dse's (model 2" in res.output and "Traceback" not in res.output
    assert (d / "stats.csv").read_text() == before


@pytest.mark.sim
def test_swarm_evaluation_runs_in_dynamic_physics():
    res = CliRunner().invoke(app, ["test-eval", str(EXAMPLE), "--eval-mode", "swarm", "--num-bots", "3",
                                   "--physics", "dynamic", "--time-eval", "3", "--seed", "2"])
    assert res.exit_code == 0, res.output
    assert "dynamic physics" in res.output and "fitness_bot2" in res.output

"""The physics: the wheel motor model, the dynamic PyBullet model, and their agreement (issue 9)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.cli import app
from dse_cli.episodes.assembly import prepare
from dse_cli.errors import ConfigError, WorldError
from dse_cli.genome import genome_from_dict, load_genome
from dse_cli.resources import template
from dse_cli.run.evaluate import evaluate_genome
from dse_cli.sim import fidelity, kinematic, robot
from dse_cli.sim.worldspec import load_world

EXAMPLE = template("example_genome.json")


def forward_backward(to_backward: str, to_forward: str) -> dict:
    return {"format": "dse-fsm", "version": 1, "behaviour_set": "basic_4", "start": "a",
            "states": {"a": {"behaviour": "forward"}, "b": {"behaviour": "backward"}},
            "transitions": [{"from": "a", "to": "b", "guard": to_backward},
                            {"from": "b", "to": "a", "guard": to_forward}]}


CHATTER = forward_backward("time_state >= 0", "time_state >= 0")  # reverses every control cycle
# what evolution found (issue 9): reverse every cycle while there is room, hold backward near a wall ahead
# (then the 30 Hz motor's sampling of the reversals drives it the other way)
SWITCHER = forward_backward("min >= 0.25", "front > 0.4")
SHUTTLE = forward_backward("front < 0.4", "back < 0.4")  # honest: drive to a wall, reverse to the other


def prep_for(**flags):
    return prepare(cfgmod.load(None, {"seed": 1, **flags}, cwd=Path("/nonexistent")))


def write_world(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "w.toml"
    path.write_text('format = "dse-world"\nversion = 1\nbase = "arena_empty"\n' + text)
    return path


# --- the motor model (no PyBullet) -----------------------------------------------------------
def drive_motor(m, commands, delays=None):
    """One physics step per command (each a control cycle of one step); the wheels' speeds."""
    out = []
    for n, (left, right) in enumerate(commands):
        m.command(left, right, delays[n] if delays else 0.0)
        out.append(m.step())
    return out


def test_motor_ramps_at_the_acceleration_limit():
    speeds = drive_motor(kinematic.Motor(1.0, 30.0, 0.005), [(0.2, -0.2)] * 60)
    assert speeds[0] == pytest.approx((0.005, -0.005))
    assert speeds[19] == pytest.approx((0.1, -0.1))  # 1 m/s² for 0.1 s
    assert speeds[-1] == pytest.approx((0.2, -0.2))
    assert all(b[0] - a[0] <= 0.005 + 1e-12 for a, b in zip(speeds, speeds[1:]))


def sampled(phase=0.0, delays=None):
    m = kinematic.Motor(1e5, 30.0, 0.005)  # fast wheels: the speed is the command it sampled
    m.reset(phase)
    return sorted({left for left, _ in drive_motor(m, [(float(n), 0.0) for n in range(40)], delays)})


def test_motor_takes_the_last_command_before_each_tick_and_holds_it():
    # ticks every 1/30 s = 6.67 steps of 5 ms: at 0, 6.67, 13.3, 20, 26.7, 33.3 -> the commands of
    # the steps that began before
    assert sampled() == [0.0, 6.0, 13.0, 20.0, 26.0, 33.0]
    # half a tick later: 3.33, 10, 16.7, …; the wheels wait for the first one
    assert sampled(0.5) == [0.0, 3.0, 10.0, 16.0, 23.0, 30.0, 36.0]


def test_a_delayed_command_misses_the_tick_it_arrives_after():
    late = [0.0] * 40
    late[6] = 0.004  # arrives at step 6.8, after the tick at 6.67: that tick takes command 5
    assert sampled(delays=late) == [0.0, 5.0, 13.0, 20.0, 26.0, 33.0]
    late[6] = 0.003  # at step 6.6: in time
    assert sampled(delays=late) == [0.0, 6.0, 13.0, 20.0, 26.0, 33.0]


def test_motor_cancels_a_command_that_reverses_every_cycle():
    def chatter(k):
        cmd = 0.2 if (k // 2) % 2 == 0 else -0.2  # reverses every control cycle (two physics steps)
        return cmd, cmd

    speeds = drive_motor(kinematic.Motor(1.0, 30.0, 0.005), [chatter(k) for k in range(2000)])
    assert max(abs(left) for left, _ in speeds) <= 0.2 + 1e-12
    fast = drive_motor(kinematic.Motor(1.0, 100.0, 0.005), [chatter(k) for k in range(2000)])
    assert max(abs(left) for left, _ in fast) <= 0.0101  # a motor as fast as the control loop never gets far


@pytest.mark.parametrize("key,value,fix", [("accel_mps2", -1.0, "motor.accel_mps2"), ("rate_hz", 0, "motor.rate_hz"),
                                           ("max_torque_nm", 0.0, "motor.max_torque_nm"),
                                           ("delay_max_s", -0.001, "motor.delay_max_s")])
def test_bad_motor_parameters_name_the_key(tmp_path, key, value, fix):
    path = write_world(tmp_path, f"[motor]\n{key} = {value}\n")
    with pytest.raises(WorldError, match=rf"{path}: {fix}: .* out of range"):
        load_world(str(path))


def test_motor_parameters_come_from_the_world_file(tmp_path):
    spec = load_world(str(write_world(tmp_path, "[motor]\naccel_mps2 = 2.5\nrate_hz = 50\ndelay_max_s = 0.002\n")))
    assert (spec.motor.accel_mps2, spec.motor.rate_hz, spec.motor.max_torque_nm, spec.motor.delay_max_s) == \
        (2.5, 50.0, 1.4, 0.002)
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


def test_command_delays_are_at_most_one_control_cycle(tmp_path):
    spec = load_world(str(write_world(tmp_path, "[motor]\ndelay_max_s = 0.02\n")))
    assert spec.motor.delay_s(0.01) == 0.01 and spec.motor.delay_s(0.05) == 0.02
    assert load_world("arena_gate").motor.delay_s(0.004) == 0.004  # a finer cycle than the default's 0.01 s


@pytest.mark.parametrize("value", [0.015, -0.5])
def test_time_distance_sample_must_be_a_multiple_of_the_cycle(value):
    with pytest.raises(ConfigError, match="time_distance_sample: .*(whole multiple of time_cycle|out of range)"):
        cfgmod.load(None, {"time_distance_sample": value}, cwd=Path("/nonexistent"))


def odometry_distance(xs: list[float], time_distance_sample: float, dist_min_move: float = 0.0,
                      time_move_max: float = 2.0) -> float:
    from dse_cli.fitness import Driver, Odometry

    cfg = cfgmod.load(None, {"time_distance_sample": time_distance_sample, "dist_min_move": dist_min_move,
                             "time_move_max": time_move_max}, cwd=Path("/nonexistent"))
    d, msg = Driver(cfg=cfg), Odometry()
    d.reset()
    for x in xs:
        msg.set(x, 0.0, 0.0, 0.0, 0.0)
        d.odom_handler(msg)
    return d.distance


def test_distance_between_samples_does_not_pay_for_vibration():
    vibrating = [0.002 * (k % 2) for k in range(6000)]  # 2 mm back and forth every cycle for 60 s
    assert odometry_distance(vibrating, 0.0) == pytest.approx(0.002 * 5999)  # every cycle: 12 m
    assert odometry_distance(vibrating, 0.5) < 0.003
    driving = [0.002 * k for k in range(6000)]  # 0.2 m/s straight: the same either way
    assert odometry_distance(driving, 0.5) == pytest.approx(odometry_distance(driving, 0.0))
    assert odometry_distance(driving, 0.5) == pytest.approx(0.002 * 5999)  # from the first message to the last


def test_distance_counts_moves_not_wandering_on_the_spot():
    rng = np.random.default_rng(3)
    wandering = list(np.cumsum(rng.choice([-0.004, 0.004], 6000)))  # to and fro, 4 mm a cycle, at random
    assert odometry_distance(wandering, 0.5) > 2.0  # the path between samples: metres (2.96)
    assert odometry_distance(wandering, 0.5, 0.3) < 0.1 * odometry_distance(wandering, 0.5)
    driving = [0.002 * k for k in range(6000)]  # 0.2 m/s straight: samples 0.1 m apart
    assert odometry_distance(driving, 0.5, 0.3) == pytest.approx(0.002 * 5999)  # to the last sample
    shuttle = [0.002 * (k % 1000 if k // 1000 % 2 == 0 else 1000 - k % 1000) for k in range(6000)]  # 2 m legs
    assert odometry_distance(shuttle, 0.5, 0.3) == pytest.approx(odometry_distance(shuttle, 0.5))  # reversals too
    fast = [0.0016 * k for k in range(6000)]  # 0.16 m/s: 0.32 m in 2 s, every stretch is part of a move
    assert odometry_distance(fast, 0.5, 0.3) == pytest.approx(0.0016 * 5999)
    creeping = [0.001 * k for k in range(6000)]  # 0.1 m/s: 0.2 m in 2 s, never a move of 0.3 m
    assert odometry_distance(creeping, 0.5, 0.3) == 0.0
    assert odometry_distance(creeping, 0.5, 0.3, 4.0) == pytest.approx(0.001 * 5999)  # 0.3 m in 4 s is a move


@pytest.mark.parametrize("time_move_max", [0.0, 0.7, 16.5])
def test_time_move_max_must_be_whole_distance_samples(time_move_max):
    with pytest.raises(ConfigError, match="time_move_max: .* distance samples of 0.5 s"):
        cfgmod.load(None, {"time_move_max": time_move_max}, cwd=Path("/nonexistent"))
    cfgmod.load(None, {"time_move_max": time_move_max, "dist_min_move": 0.0}, cwd=Path("/nonexistent"))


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
    """Open-loop commands in free space, 20 s, both models with the same seeded command timing: measured
    up to 1.7 cm / 3.4° after 10 s and 5.3 cm / 5.9° after 20 s (random, seed 1; before the command
    timing 1.0 cm / 0.9° and 1.9 cm / 1.5°); the bounds leave room for PyBullet's cylinder contact."""
    runs = fidelity.both_models(fidelity.free_space(), fidelity.commands(kind, 2000, seed), 500, seed)
    err = fidelity.errors(*runs)  # at 5, 10, 15, 20 s
    assert err[1][0] < 0.05 and math.degrees(err[1][1]) < 5, err
    assert err[3][0] < 0.10 and math.degrees(err[3][1]) < 10, err
    travelled = math.hypot(*runs[0][3][:2])
    # the comparison is not between two robots standing still (the reversals wander: 0.23 m net)
    assert kind == "random" or travelled > (0.5 if kind == "scripted" else 0.1)


@pytest.mark.sim
@pytest.mark.parametrize("physics", ["kinematic", "dynamic"])
def test_switching_every_cycle_scores_below_honest_controllers(physics):
    """Before the command timing (SIM_MODEL 2) the switcher scored 10.9 of the shuttle's 11.6: the motor
    sampled its reversals 2:1 one way, always the same. With a random motor phase and command delays
    its wheels wander to and fro, which the distance in fast moves (dist_min_move within time_move_max)
    does not count: both switchers drive less than 1 m in 60 s and score a tenth of the shuttle
    (measured, SIM_MODEL 5, kinematic, 40 evaluations from seed 101: distance chatter 0.06 m (at most
    0.38), switcher 0.07 m (0.38), shuttle 11.38, example genome 6.99; SIM_MODEL 4, moves of 0.15 m
    from the last counted position: chatter 1.6 / 1.9 m, switcher 1.9 / 2.2 m, seed 1)."""
    prep = prep_for(world="arena_gate", fitness="gate", physics=physics)

    def score(genome):  # 4 evaluations each (dynamic: 2, ~1 s of CPU each; the margins are tenfold)
        report = evaluate_genome(prep, genome, 1, 4 if physics == "kinematic" else 2)
        assert {r.status for r in report.results} == {"DONE"}
        return report.mean_std()[0], float(np.mean([r.components["distance"] for r in report.results]))

    switchers = [score(genome_from_dict(g, prep.template.spec, name)) for name, g in
                 (("chatter", CHATTER), ("switcher", SWITCHER))]
    honest = [score(genome_from_dict(SHUTTLE, prep.template.spec, "shuttle")),
              score(load_genome(EXAMPLE, prep.template.spec))]
    assert max(distance for _, distance in switchers) < 1.0, switchers  # mean distance in 60 s
    assert max(f for f, _ in switchers) < 0.1 * min(f for f, _ in honest), (switchers, honest)
    assert min(f for f, _ in honest) > 5.0, honest  # the honest ones do drive


@pytest.mark.sim
def test_command_timing_comes_from_the_seed_in_any_slot_with_or_without_noise():
    from dse_cli.episodes.episode import Runner
    from dse_cli.genome import genome_to_dict
    from dse_cli.records import EvalRequest
    from dse_cli.sim import kinematic as K
    from dse_cli.sim.physics import build_world

    def timing(slot: int, num_bots: int, seed: int, noise: bool = True):
        prep = prep_for(world="arena_gate", num_bots=num_bots, noise=noise, time_eval=1.0)
        world = build_world(prep.world, prep.cfg)
        try:
            runner = Runner(world, prep.setup)
            genome = genome_to_dict(load_genome(EXAMPLE, prep.template.spec))
            runner.start(slot, EvalRequest(0, genome, seed, 0))
            return float(world.state.m[slot, K.MPHASE]), runner.batch.act[slot, :, 2].copy()
        finally:
            world.close()

    phase, delays = timing(0, 1, 21)
    assert 0.0 <= phase < 1.0 and len(delays) == 100 and 0.0 <= delays.min() and delays.max() <= 0.01
    assert delays.std() > 0.002  # spread over the control cycle, not one value
    for slot, num_bots, noise in ((2, 3, True), (0, 1, False)):  # another slot and world size; no noise
        other_phase, other_delays = timing(slot, num_bots, 21, noise)
        assert other_phase == phase and (other_delays == delays).all()
    assert timing(0, 1, 22)[0] != phase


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
    from dse_cli.episodes.episode import run_on_world
    from dse_cli.genome import genome_to_dict
    from dse_cli.records import EvalRequest
    from dse_cli.sim.physics import build_world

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
    from dse_cli.sim.physics import build_world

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
    from dse_cli.run import evolve as run

    # 2 fresh seeds per hall-of-fame entry in the post-evaluation (not 10): still compared, a fifth of its cost
    small = {"world": "arena_gate", "num_population": 4, "num_generations": 2, "time_eval": 2.0, "seed": 5,
             "physics": "dynamic", "num_post_eval": 2}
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
    assert f"simulation (model 1) differs from this dse's (model {robot.SIM_MODEL}: " in res.output
    assert "Traceback" not in res.output
    assert (d / "stats.csv").read_text() == before


@pytest.mark.sim
def test_swarm_evaluation_runs_in_dynamic_physics():
    res = CliRunner().invoke(app, ["test-eval", str(EXAMPLE), "--eval-mode", "swarm", "--num-bots", "3",
                                   "--physics", "dynamic", "--time-eval", "3", "--seed", "2"])
    assert res.exit_code == 0, res.output
    assert "dynamic physics" in res.output and "fitness_bot2" in res.output

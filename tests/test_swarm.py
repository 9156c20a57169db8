"""Homogeneous swarm evaluation: one genome on every bot of a shared arena, aggregated fitness."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from conftest import evolve_in_process, one_state, results_of
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.cli import app
from dse_cli.episodes import swarm
from dse_cli.episodes.assembly import prepare
from dse_cli.errors import ConfigError
from dse_cli.genome import genome_from_dict, load_genome
from dse_cli.records import DONE, FAIL, EvalRequest, EvalResult
from dse_cli.resources import template
from dse_cli.run.evaluate import evaluate_genome

EXAMPLE = template("example_genome.json")


@pytest.mark.parametrize("mode,expect", [("mean", 2.0), ("min", 1.0), ("sum", 6.0)])
def test_aggregation_modes(mode, expect):
    assert swarm.aggregate([1.0, 2.0, 3.0], mode) == expect
    assert math.isnan(swarm.aggregate([1.0, math.nan], mode))


def test_combine_keeps_every_bot_and_fails_with_any():
    req = EvalRequest(7, {}, 1, 0, bots=2)
    a = EvalResult(7, 0, DONE, 1.0, {"fitness": 1.0, "distance": 2.0}, 5.0, 0.1, objectives={"distance": 2.0})
    b = EvalResult(7, 0, DONE, 3.0, {"fitness": 3.0, "distance": 4.0}, 5.0, 0.2, objectives={"distance": 4.0})
    r = swarm.combine(req, [a, b], "min")
    assert (r.status, r.fitness, r.components["distance"], r.objectives["distance"]) == (DONE, 1.0, 2.0, 2.0)
    assert r.components["fitness_bot0"] == 1.0 and r.components["fitness_bot1"] == 3.0
    f = swarm.combine(req, [a, EvalResult(7, 0, FAIL, math.nan, message="boom")], "mean")
    assert f.status == FAIL and "boom" in f.message and math.isnan(f.fitness)


def test_spawn_parsing_and_overlap():
    assert swarm.parse_spawn("0,0,0; 1,1,1.5") == ((0.0, 0.0, 0.0), (1.0, 1.0, 1.5))
    with pytest.raises(ConfigError, match="expected x,y,yaw"):
        swarm.parse_spawn("0,0")
    with pytest.raises(ConfigError, match="spawn poses 1 and 2 are 0.100 m apart"):
        swarm.check_overlap(((0, 0, 0), (0.1, 0, 0)), 2, "spawn")
    cfg = cfgmod.load(None, {"layout": "shared", "num_bots": 3, "spawn": "0,0,0; 1,0,0"}, cwd=Path("/x"))
    with pytest.raises(ConfigError, match="2 spawn poses"):
        prepare(cfg)
    with pytest.raises(ConfigError, match="outside"):
        prepare(cfgmod.load(None, {"spawn": "5,0,0"}, cwd=Path("/x")))


def test_swarm_mode_implies_the_shared_layout():
    cfg = cfgmod.load(None, {"eval_mode": "swarm", "num_bots": 2}, cwd=Path("/x"))
    assert cfg.layout == "shared"


@pytest.mark.sim
def test_two_bots_facing_each_other_register_a_robot_collision(tmp_path):
    (tmp_path / "blind.toml").write_text('format = "dse-behaviours"\nversion = 1\ndist_obstacle = 0.0\n'
                                         '[behaviours.forward]\nvel_linear = 0.2\n')
    (tmp_path / "tmpl.json").write_text('{"format": "dse-fsm-template", "version": 1, "behaviour_set": '
                                        '"blind.toml", "variables": {"front": [0.12, 3.5]}}')
    cfg = cfgmod.load(None, {"eval_mode": "swarm", "num_bots": 2, "spawn": "-0.6,0,0; 0.6,0,3.141592653589793",
                             "noise": False, "time_eval": 6.0, "seed": 1, "file_template": str(tmp_path / "tmpl.json")},
                      cwd=Path("/x"))
    prep = prepare(cfg)
    g = genome_from_dict(one_state("forward", "blind.toml"), prep.template.spec, "t")
    r = evaluate_genome(prep, g, 1).results[0]
    assert r.status == DONE
    assert r.components["t_robot_collision"] > 2.0  # they meet after ~2.6 s and push for the rest
    assert r.components["fitness_bot0"] == pytest.approx(r.components["fitness_bot1"], abs=0.05)


@pytest.mark.sim
def test_plugin_sees_its_neighbours(tmp_path):
    (tmp_path / "near.py").write_text(
        "from dse_cli.fitness import FitnessFunction\n"
        "class Near(FitnessFunction):\n"
        "    def fitness_updater(self):\n"
        "        d = self.nearest_robot_m\n"
        "        self.fitness = d if d != float('inf') else -1.0\n")  # alone: inf, not a fitness dse takes
    flags = {"file_fitness": str(tmp_path / "near.py"), "time_eval": 1.0, "seed": 1, "noise": False}
    prep = prepare(cfgmod.load(None, {**flags, "eval_mode": "swarm", "num_bots": 2}, cwd=Path("/x")))
    r = evaluate_genome(prep, load_genome(EXAMPLE, prep.template.spec), 1).results[0]
    assert math.isfinite(r.fitness) and 1.0 < r.fitness < 4.0  # spawn poses 0 and 1 are 2.8 m apart
    prep = prepare(cfgmod.load(None, flags, cwd=Path("/x")))
    assert evaluate_genome(prep, load_genome(EXAMPLE, prep.template.spec), 1).results[0].fitness == -1.0  # alone


@pytest.mark.sim
def test_test_eval_swarm_prints_every_bot():
    res = CliRunner().invoke(app, ["test-eval", str(EXAMPLE), "--eval-mode", "swarm", "--num-bots", "3",
                                   "--time-eval", "3", "--seed", "2", "--swarm-aggregate", "min"])
    assert res.exit_code == 0, res.output
    for col in ("fitness_bot0", "fitness_bot1", "fitness_bot2", "t_robot_collision"):
        assert col in res.output


@pytest.mark.sim
def test_swarm_repeats_each_run_whole_on_one_world():
    """`test-eval --eval-mode swarm --repeats 2` (a KeyError once: the second repeat was started on a
    slot the first swarm held): each repeat takes all the bots, and scores what it scores alone."""
    flags = {"world": "arena_empty", "eval_mode": "swarm", "num_bots": 2, "time_eval": 3.0, "seed": 5}
    prep = prepare(cfgmod.load(None, flags, cwd=Path("/x")))
    genome = load_genome(EXAMPLE, prep.template.spec)
    both = evaluate_genome(prep, genome, 5, repeats=2)
    assert [r.status for r in both.results] == [DONE, DONE]
    assert all({"fitness_bot0", "fitness_bot1"} <= set(r.components) for r in both.results)
    assert both.results[0].fitness == evaluate_genome(prep, genome, 5).results[0].fitness  # as alone


@pytest.mark.sim
def test_short_swarm_evolution_is_deterministic_across_worlds(tmp_path):
    flags = {"world": "arena_empty", "eval_mode": "swarm", "num_bots": 3, "num_population": 4,
             "num_generations": 2, "time_eval": 3.0}
    a = evolve_in_process(tmp_path / "a", **flags)
    b = evolve_in_process(tmp_path / "b", num_worlds=2, **flags)
    assert results_of(a) == results_of(b)
    rows, hof = results_of(a)
    assert int(rows[0]["evaluations"]) == 4 and json.loads(hof)["individuals"]

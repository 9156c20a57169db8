"""The built-in swarm fitness `coverage`: the area the swarm swept on moves × the time collision-free."""

from __future__ import annotations

from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.episodes.assembly import prepare
from dse_cli.errors import ConfigError
from dse_cli.fitness import BUILTINS, Coverage, Odometry
from dse_cli.genome import load_genome
from dse_cli.records import DONE
from dse_cli.resources import template
from dse_cli.run.evaluate import evaluate_genome
from dse_cli.swarmfitness import share_cells

EXAMPLE = template("example_genome.json")


def drive(ff: Coverage, path, dt: float = 0.01) -> None:
    """Feed a Coverage its messages along `path` ((x, y) per control cycle), as dse's Python side does."""
    msg = Odometry()
    for k, (x, y) in enumerate(path, start=1):
        ff.time_s, ff.pose = k * dt, (x, y, 0.0)
        msg.set(x, y, 0.0, 0.0, 0.0)
        ff.odom_handler(msg)
        ff.fitness_updater()


def test_cells_count_on_moves_only_and_bots_share_them():
    cfg = cfgmod.load(None, {}, cwd=Path("/x"))
    assert BUILTINS["coverage"] is Coverage
    spin = Coverage(cfg=cfg)
    spin.running = True
    drive(spin, [(0.01 * (k % 2), 0.0) for k in range(1000)])  # to and fro on the spot for 10 s: no move
    assert spin.coverage_m2 == 0.0 and spin.fitness == 0.0
    a, b = Coverage(cfg=cfg), Coverage(cfg=cfg)
    share_cells([a, b])
    a.running = b.running = True
    drive(a, [(0.002 * k, 0.1) for k in range(1000)])  # 2 m along y = 0.1 at 0.2 m/s: cells 0 … 7 of row 0
    drive(b, [(0.002 * k, 0.1) for k in range(500)])  # the first half of the same strip: nothing new
    assert a.coverage_m2 == b.coverage_m2 == pytest.approx(8 * 0.25 ** 2)
    a.t_collision = 2.5  # a quarter of the 10 s in collision
    a.fitness_updater()
    assert a.fitness == pytest.approx(8 * 0.25 ** 2 * 0.75)
    with pytest.raises(ConfigError, match="time_coverage_sample"):
        Coverage(cfg=cfgmod.load(None, {"fitness_params": {"time_coverage_sample": 0.015}}, cwd=Path("/x")))


@pytest.mark.sim
def test_swarm_coverage_is_shared_and_the_compiled_path_matches_python(tmp_path):
    """Every bot of a swarm evaluation reports the same swept area, which is more than one bot sweeps
    alone; and the compiled cycle with its coverage samples (the built-in) gives what the plug-in path
    (a subclass, run in Python every cycle) gives."""
    flags = {"eval_mode": "swarm", "num_bots": 2, "time_eval": 3.0, "seed": 3, "fitness": "coverage"}
    prep = prepare(cfgmod.load(None, flags, cwd=Path("/x")))
    genome = load_genome(EXAMPLE, prep.template.spec)
    swarm = evaluate_genome(prep, genome, 3).results[0]
    assert swarm.status == DONE and swarm.components["coverage_m2"] > 0.2
    solo = prepare(cfgmod.load(None, {**flags, "eval_mode": "individual", "num_bots": 1}, cwd=Path("/x")))
    alone = evaluate_genome(solo, genome, 3).results[0]
    assert swarm.components["coverage_m2"] > 1.5 * alone.components["coverage_m2"] > 0
    (tmp_path / "cov.py").write_text("from dse_cli.fitness import Coverage\n"
                                     "class Mine(Coverage):\n    pass\n")
    plug = prepare(cfgmod.load(None, {**flags, "fitness": "Mine", "file_fitness": str(tmp_path / "cov.py")},
                               cwd=Path("/x")))
    python = evaluate_genome(plug, genome, 3).results[0]
    assert python.fitness == pytest.approx(swarm.fitness, abs=1e-9)
    assert python.components["coverage_m2"] == swarm.components["coverage_m2"]


@pytest.mark.sim
def test_behaviour_plot_of_a_swarm_is_test_evals_first_repeat():
    """plot-behaviour of eval_mode swarm draws the one swarm evaluation test-eval scores (its seed, the
    bots' shared cells), not each bot on its own."""
    from dse_cli.pictures.behaviour_plot import record

    flags = {"eval_mode": "swarm", "num_bots": 2, "time_eval": 2.0, "fitness": "coverage"}
    prep = prepare(cfgmod.load(None, flags, cwd=Path("/x")))
    genome = load_genome(EXAMPLE, prep.template.spec)
    rec = record(prep, genome, 9, in_process=True)
    r = evaluate_genome(prep, genome, 9).results[0]
    assert rec.fitness == [r.components["fitness_bot0"], r.components["fitness_bot1"]]
    assert [len(rows) for rows in rec.bots] == [200, 200] and rec.components[0]["coverage_m2"] > 0

"""The gate fitness counts a referee's pass (issue 29): the whole robot from clear of the doorway on one
side to clear of it on the other, so a robot that dithers in the doorway earns no bonus."""

from __future__ import annotations

from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.episodes.assembly import prepare
from dse_cli.fitness import GATE_HYSTERESIS_M, Gate, Odometry
from dse_cli.genome import genome_from_dict
from dse_cli.run.evaluate import evaluate_genome
from dse_cli.sim import robot
from dse_cli.sim.worldspec import load_world

pytestmark = pytest.mark.sim


def _shuttle(prep, leg_s: float):
    """Forward for leg_s, backward for leg_s, and again: a timed shuttle along the robot's heading."""
    g = {"format": "dse-fsm", "version": 1, "behaviour_set": "basic_4", "start": "fwd",
         "states": {"fwd": {"behaviour": "forward"}, "back": {"behaviour": "backward"}},
         "transitions": [{"from": "fwd", "to": "back", "guard": f"time_state > {leg_s}"},
                         {"from": "back", "to": "fwd", "guard": f"time_state > {leg_s}"}]}
    return genome_from_dict(g, prep.template.spec, "genome")


def _passes(tmp_path: Path, x0: float, leg_s: float) -> dict[str, float]:
    (tmp_path / "gate_at.toml").write_text(f'format = "dse-world"\nversion = 1\nbase = "arena_gate"\n'
                                           f'[[spawn]]\npose = [{x0}, 0.0, 0.0]\n')
    cfg = cfgmod.load(None, {"seed": 1, "worlds_dir": str(tmp_path), "world": "gate_at", "noise": False,
                             "time_eval": 20.0}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    return evaluate_genome(prep, _shuttle(prep, leg_s), 1).results[0].components


def test_the_clear_distance_is_the_robot_plus_half_the_wall_plus_a_margin():
    assert GATE_HYSTERESIS_M == pytest.approx(robot.BOUND_RADIUS_M + 0.025 + 0.25)
    assert GATE_HYSTERESIS_M > 0.26  # the dithering best reached 0.20-0.26 m beyond the line


def test_dithering_in_the_doorway_scores_no_pass(tmp_path):
    # from 0.25 m before the line, 0.5 m legs through the gate and back: the centre reaches 0.25 m beyond
    # it on each hop (the dithering best's 0.20-0.26 m); the 0.15 m rule counted every hop
    c = _passes(tmp_path, -0.25, 2.5)
    assert c["gate_passes"] == 0 and c["gate_bonus"] == 0.0


def test_an_honest_shuttle_through_the_gate_scores_each_crossing(tmp_path):
    # from 1 m before the line, 2 m legs: through the gate to 1 m beyond it and back, twice in 20 s
    c = _passes(tmp_path, -1.0, 10.0)
    assert c["gate_passes"] == 2 and c["gate_bonus"] > 0.0


def test_the_python_gate_counts_as_the_compiled_one():
    # a plug-in subclassing Gate runs fitness.Gate.odom_handler: the same rule along a scripted path
    ff = Gate(cfg=cfgmod.DEFAULTS)
    ff.world = load_world("arena_gate")
    msg = Odometry()
    dither = [-0.25 + 0.01 * i for i in range(51)] + [0.25 - 0.01 * i for i in range(51)]
    honest = [-1.0 + 0.02 * i for i in range(101)] + [1.0 - 0.02 * i for i in range(101)]
    counted = []
    for path in (dither * 4, honest):
        ff.reset()
        for k, x in enumerate(path):
            ff.time_s, ff.pose = k * 0.1, (x, 0.0, 0.0)
            msg.set(x, 0.0, 0.0, 0.0, 0.0)
            ff.odom_handler(msg)
        counted.append(ff.gate_passes)
    assert counted == [0, 2]

"""The FSM's control cycle is written twice: compiled (episodes/cycle.py, what every simulated evaluation
runs) and in Python (episodes/controller.Controller.step, what the ros2 target runs on a real robot).
Each test runs a real evaluation in arena_gate with a trace (one row per control cycle: the guard
variables the cycle read and the state it ended in) and replays the trace's variables through
Controller.step, cycle by cycle: the same state, and the same time_state, at every one of the 6,000
cycles (issue 28)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.episodes.assembly import prepare
from dse_cli.episodes.controller import TIME_STATE, VARIABLES, Controller
from dse_cli.genome import load_genome
from dse_cli.resources import template
from dse_cli.run.evaluate import evaluate_genome

# a side switcher that blends the two followers every cycle where front and back are open (the shapes of
# two evolved arena_gate bests), timers and sensor guards, a state entered again by its own transition,
# and guards that hold together where the order decides (r: a wall beside it while the front is open;
# t: near the left wall after the timer): the first that holds fires
FOLLOW = {"format": "dse-fsm", "version": 1, "behaviour_set": "follow_6", "start": "r",
          "states": {"r": {"behaviour": "follow_right"}, "l": {"behaviour": "follow_left"},
                     "b": {"behaviour": "backward"}, "t": {"behaviour": "left"}},
          "transitions": [{"from": "r", "to": "b", "guard": "min < 0.4"},
                          {"from": "r", "to": "l", "guard": "front > 1.2"},
                          {"from": "l", "to": "r", "guard": "front < 0.888"},
                          {"from": "l", "to": "r", "guard": "back >= 1.409"},
                          {"from": "b", "to": "t", "guard": "time_state > 0.8"},
                          {"from": "t", "to": "t", "guard": "left < 0.6"},
                          {"from": "t", "to": "r", "guard": "time_state > 1.5"}]}


def replay(trace: Path, genome_path: Path, prep) -> int:
    """The trace's cycles through Controller.step; returns the number of state changes it saw."""
    ctrl = Controller(load_genome(genome_path, prep.template.spec), prep.template.behaviours)
    rows = list(csv.DictReader(trace.open()))
    assert len(rows) == round(prep.cfg.time_eval / prep.cfg.time_cycle)
    state, k_enter, changes = ctrl.start, 0, 0
    for k, row in enumerate(rows):
        x = [float(row[v]) for v in VARIABLES]
        x[TIME_STATE] = (k - k_enter) * prep.cfg.time_cycle
        if (dst := ctrl.step(state, x)) >= 0:
            state, k_enter, x[TIME_STATE], changes = dst, k, 0.0, changes + 1
        assert ctrl.state_names[state] == row["state"], f"cycle {k}: {row}"
        assert x[TIME_STATE] == float(row["time_state"]), f"cycle {k}: {row}"
    return changes


@pytest.mark.sim
@pytest.mark.parametrize("genome,physics", [("example", "kinematic"), ("follow", "kinematic"),
                                            ("follow", "dynamic")])
def test_the_ros2_targets_fsm_step_replays_the_compiled_cycle_state_for_state(tmp_path, genome, physics):
    path = tmp_path / "g.json"
    if genome == "example":
        path.write_text(template("example_genome.json").read_text())
        tpl = template("fsm_template.json")
    else:
        path.write_text(json.dumps(FOLLOW))
        tpl = template("fsm_template_follow.json")
    cfg = cfgmod.load(None, {"seed": 1, "world": "arena_gate", "spawn_mode": "random", "physics": physics,
                             "file_template": str(tpl), "time_eval": 60.0}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    changes = []
    for seed in (3, 4):
        trace = tmp_path / f"t{seed}.csv"
        evaluate_genome(prep, load_genome(path, prep.template.spec), seed, trace_path=trace)
        changes.append(replay(trace, path, prep))
    assert min(changes) >= 3, changes  # the replay saw the machine work, not one state for a minute

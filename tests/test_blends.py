"""Every-cycle blends (docs/robot.md, "Every-cycle blends"): an FSM that alternates forward and left each
10-ms control cycle drives an arc, the same in the fast (kinematic) and the dynamic model. Through
serve-ros2 (the real ROS 2 path) it drives the same arc within 2.4 % in distance and 5 % in heading
(measured, 8 evaluations against 20: docs/robot.md); this test pins the two models' agreement cheaply."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.episodes.assembly import prepare
from dse_cli.episodes.controller import TRACE_HEADER
from dse_cli.genome import genome_from_dict
from dse_cli.run.evaluate import evaluate_genome

BLEND = {"format": "dse-fsm", "version": 1, "behaviour_set": "basic_4", "start": "go",
         "states": {"go": {"behaviour": "forward"}, "turn": {"behaviour": "left"}},
         "transitions": [{"from": "go", "to": "turn", "guard": "min > 0.0"},
                         {"from": "turn", "to": "go", "guard": "min > 0.0"}]}
TIME_S = 3.0


def blend_runs(tmp_path: Path, physics: str) -> list[tuple[float, float, float, float, float]]:
    """(path length, end x, end y, heading change, state switches per second) of 2 evaluations."""
    world = tmp_path / "blend.toml"
    world.write_text('format = "dse-world"\nversion = 1\nbase = "arena_empty"\n[[spawn]]\npose = [0.0, -0.5, 0.0]\n')
    prep = prepare(cfgmod.load(None, {"seed": 1, "world": str(world), "physics": physics, "time_eval": TIME_S,
                                      "noise": False}, cwd=Path("/nonexistent")))
    report = evaluate_genome(prep, genome_from_dict(BLEND, prep.template.spec, "blend"), 1, 2,
                             trace_path=tmp_path / f"{physics}.csv")
    col = {k: i for i, k in enumerate(TRACE_HEADER)}
    out = []
    for r in report.results:
        pose = [(row[col["x_m"]], row[col["y_m"]], row[col["yaw_rad"]]) for row in r.trace]
        path = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pose, pose[1:]))
        switches = sum(a[col["state"]] != b[col["state"]] for a, b in zip(r.trace, r.trace[1:])) / TIME_S
        out.append((path, pose[-1][0], pose[-1][1] + 0.5, pose[-1][2], switches))
    return out


@pytest.mark.sim
def test_an_every_cycle_blend_drives_the_same_arc_in_both_models(tmp_path):
    kin, dyn = blend_runs(tmp_path, "kinematic"), blend_runs(tmp_path, "dynamic")
    for k, d in zip(kin, dyn):  # the same seed: the same motor phase and command delays
        assert k[4] > 90 and d[4] > 90  # a blend indeed: the state changes every 10-ms cycle
        assert abs(d[0] - k[0]) <= 0.05 * k[0], (k, d)  # measured 1.6 % at most over 20 seeds of 10 s
        assert math.hypot(d[1] - k[1], d[2] - k[2]) <= 0.03 and abs(d[3] - k[3]) <= math.radians(5), (k, d)
        # an arc: about half of forward's 0.2 m/s and half of left's 0.4 rad/s (the 30-Hz motor samples
        # the alternation at a phase drawn from the seed: 0.079-0.113 m/s, 0.15-0.29 rad/s over 20 seeds)
        assert 0.06 * TIME_S <= k[0] <= 0.13 * TIME_S and 0.1 * TIME_S <= k[3] <= 0.35 * TIME_S, k

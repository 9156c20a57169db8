"""docs/gate_finder.json, docs/arena-gate.md's hand-written measuring stick (issue 29): a gate finder exists
in basic_4 and the gate fitness pays it more than anything that does not pass earns. From random start
poses in the real kinematic arena_gate it passes the gate (a referee's pass) at least once per evaluation
on average, and its mean fitness is above 12, about the most a robot earns in 60 s without a pass (distance at
the behaviours' 0.2 m/s with zero-mean wheel slip, minus collision time; evolved shuttles: 11.4-11.7)."""

from __future__ import annotations

from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.episodes.assembly import prepare
from dse_cli.genome import load_genome
from dse_cli.run.evaluate import evaluate_genome

pytestmark = pytest.mark.sim

FINDER = Path(__file__).resolve().parent.parent / "docs" / "gate_finder.json"


def _evaluate(spawn_mode: str, repeats: int) -> list[dict[str, float]]:
    cfg = cfgmod.load(None, {"seed": 1, "world": "arena_gate", "spawn_mode": spawn_mode}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    report = evaluate_genome(prep, load_genome(FINDER, prep.template.spec), 5, repeats)
    return [r.components for r in report.results]


def test_the_hand_written_finder_passes_from_random_poses_and_outscores_any_non_passer():
    comps = _evaluate("random", 20)  # measured: 2.95 passes, fitness 31.0, 7 of 20 without a pass
    passes = sum(c["gate_passes"] for c in comps) / len(comps)
    fitness = sum(c["fitness"] for c in comps) / len(comps)
    assert passes >= 1.0
    assert fitness > 12.0  # 60 s x 0.2 m/s: about the most without a pass
    assert any(c["gate_passes"] == 0 for c in comps)  # and no perfect finder (7 of 20)

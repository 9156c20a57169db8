"""dse_cli.evolution.pareto: dominance, the hypervolume (moocore's, against hand-computed values and the exact
pure-Python oracle) and the run's objectives."""

from __future__ import annotations

import itertools
import random
from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.errors import ConfigError, PluginError
from dse_cli.evolution.pareto import (
    dominates,
    front_indices,
    front_order_key,
    hypervolume,
    hypervolume_exact,
    non_dominated,
    objective_columns,
    resolve_objectives,
)

MAXMIN = ("max", "min")


def cfg(**over):
    return cfgmod.load(None, over, cwd=Path("/nonexistent"))


def inclusion_exclusion(points, ref):
    """The hypervolume (maximised) by inclusion-exclusion over every subset: the reference answer."""
    pts = [tuple(x - r for x, r in zip(p, ref)) for p in points if all(x > r for x, r in zip(p, ref))]
    total = 0.0
    for k in range(1, len(pts) + 1):
        for subset in itertools.combinations(pts, k):
            vol = 1.0
            for dim in zip(*subset):
                vol *= min(dim)
            total += (-1) ** (k + 1) * vol
    return total


def test_dominates_and_non_dominated():
    assert dominates((2, 1), (1, 1), ("max", "max"))
    assert not dominates((1, 1), (1, 1), ("max", "max"))
    assert dominates((2, 1), (1, 3), MAXMIN) and not dominates((2, 1), (3, 0), MAXMIN)
    points = [(1.0, 5.0), (2.0, 3.0), (2.0, 4.0), (0.5, 6.0), (3.0, 3.0), (1.0, 5.0)]
    # max, max: (3, 3) beats (2, 3); (2, 4), (1, 5) twice and (0.5, 6) are incomparable
    assert non_dominated(points, ("max", "max")) == [0, 2, 3, 4, 5]
    # max, min: (3, 3) dominates everything
    assert non_dominated(points, MAXMIN) == [4]
    assert front_indices(points, ("max", "max")) == [0, 2, 3, 4]  # one of equal points
    assert non_dominated([], MAXMIN) == []
    with pytest.raises(ValueError, match="direction"):
        dominates((1, 2), (2, 1), ("max", "up"))


def test_hypervolume_2d_hand_computed():
    # the staircase (1, 3), (2, 2), (3, 1) over (0, 0): 1*3 + 1*2 + 1*1
    assert hypervolume([(1, 3), (2, 2), (3, 1)], (0, 0)) == pytest.approx(6.0)
    assert hypervolume([(3, 1), (1, 3), (2, 2), (1, 1)], (0, 0)) == pytest.approx(6.0)  # order, dominated point
    # distance (max) and collision_time (min) against (0, 5): boxes 2x4 and 4x2 overlapping in 2x2
    assert hypervolume([(2, 1), (4, 3)], (0, 5), MAXMIN) == pytest.approx(12.0)
    # a point not better than the reference in every objective adds nothing
    assert hypervolume([(2, 1), (4, 5), (-1, 0)], (0, 5), MAXMIN) == pytest.approx(8.0)
    assert hypervolume([], (0, 0)) == 0.0
    assert hypervolume([(1.5,)], (0.5,)) == pytest.approx(1.0)


def test_hypervolume_3d_hand_computed():
    assert hypervolume([(1, 1, 1)], (0, 0, 0)) == pytest.approx(1.0)
    # three 2x1x1 boxes along the axes: 3*2 - 3*1 + 1 (pairwise and triple overlaps are the unit cube)
    assert hypervolume([(2, 1, 1), (1, 2, 1), (1, 1, 2)], (0, 0, 0)) == pytest.approx(4.0)
    # a 2x2x1 slab and a 1x1x3 column: 4 + 3 - 1
    assert hypervolume([(2, 2, 1), (1, 1, 3)], (0, 0, 0)) == pytest.approx(6.0)
    # mixed directions: (distance 2, collision 1, gate passes 3) against (0, 4, 0) = 2 * 3 * 3
    assert hypervolume([(2, 1, 3)], (0, 4, 0), ("max", "min", "max")) == pytest.approx(18.0)


@pytest.mark.parametrize("d", [2, 3, 4])
def test_hypervolume_equals_inclusion_exclusion(d):
    rng = random.Random(d)
    for _ in range(20):
        points = [tuple(rng.uniform(-0.2, 1.0) for _ in range(d)) for _ in range(rng.randint(1, 7))]
        expected = inclusion_exclusion(points, (0.0,) * d)
        assert hypervolume_exact(points, (0.0,) * d) == pytest.approx(expected, abs=1e-12)
        assert hypervolume(points, (0.0,) * d) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("d", [2, 3, 4, 5])
def test_moocore_hypervolume_equals_the_exact_oracle(d):
    """moocore's hypervolume against the pure-Python one, on larger fronts, mixed directions, ties,
    duplicates and points beyond the reference."""
    rng = random.Random(100 + d)
    for _ in range(15):
        directions = tuple(rng.choice(("max", "min")) for _ in range(d))
        ref = tuple(rng.uniform(-1, 1) for _ in range(d))
        points = [tuple(round(rng.uniform(-2, 2), 1) for _ in range(d)) for _ in range(rng.randint(0, 25))]
        points += points[:2]
        assert hypervolume(points, ref, directions) == pytest.approx(hypervolume_exact(points, ref, directions),
                                                                     rel=1e-12, abs=1e-12)


def test_default_reference_is_strictly_dominated_by_every_feasible_point():
    """The issue's case: a maximised objective that stays at 0 (gate_passes) and the worst collision
    time still give a hypervolume above 0 against the default reference point."""
    declared = {"distance": "max", "collision_time": "min", "gate_passes": "max"}
    obj = resolve_objectives(cfg(objectives="gate_passes,collision_time,distance", time_eval=20.0), declared, "x")
    assert obj is not None and obj.reference == (-1.0, 21.0, -1.0)
    worst = [(0.0, 20.0, 0.0)]  # no gate passed, in collision all the time, never moved
    assert hypervolume(worst, obj.reference, obj.directions) == pytest.approx(1.0)
    assert hypervolume([(0.0, 5.0, 1.5)], obj.reference, obj.directions) == pytest.approx(1 * 16 * 2.5)


def test_front_order_and_objective_columns():
    signs = (1.0, -1.0)
    assert front_order_key((2.0, 1.0), signs, 5) < front_order_key((1.0, 0.0), signs, 1)
    assert front_order_key((2.0, 1.0), signs, 5) < front_order_key((2.0, 2.0), signs, 1)
    obj = resolve_objectives(cfg(objectives="distance,collision_time", time_eval=5.0),
                             {"distance": "max", "collision_time": "min"}, "built-in 'driver'")
    assert obj is not None
    cols = objective_columns([[1.0, 2.0], [3.0, 4.0]], obj)
    assert list(cols) == ["distance_min", "distance_max", "distance_mean", "collision_time_min",
                          "collision_time_max", "collision_time_mean", "hypervolume"]
    assert cols["distance_mean"] == 2.0 and cols["collision_time_max"] == 4.0
    # against the default (-1, 6): boxes 2x4 and 4x2 overlapping in 2x2
    assert cols["hypervolume"] == pytest.approx(8 + 8 - 4)


def test_resolve_objectives_names_directions_and_reference():
    declared = {"distance": "max", "collision_time": "min", "gate_passes": "max"}
    assert resolve_objectives(cfg(), declared, "x") is None
    obj = resolve_objectives(cfg(objectives="gate_passes, collision_time", time_eval=7.0), declared, "x")
    assert obj is not None
    assert obj.names == ("gate_passes", "collision_time") and obj.directions == ("max", "min")
    assert obj.reference == (-1.0, 8.0) and obj.signs == (1.0, -1.0)
    obj = resolve_objectives(cfg(objectives="distance,collision_time", hv_reference="-1, 30"), declared, "x")
    assert obj is not None and obj.reference == (-1.0, 30.0)
    with pytest.raises(ConfigError) as exc:
        resolve_objectives(cfg(objectives="distance,colision_time"), declared, "built-in 'gate'")
    msg = str(exc.value)
    assert msg.startswith("objectives: 'colision_time'") and "did you mean 'collision_time'" in msg
    assert "known: distance, collision_time, gate_passes" in msg
    with pytest.raises(ConfigError, match="hv_reference.*energy"):
        resolve_objectives(cfg(objectives="energy"), {"energy": "min"}, "MyFitness from fitness.py")
    assert resolve_objectives(cfg(objectives="energy", hv_reference="9"), {"energy": "min"}, "p").reference == (9.0,)
    with pytest.raises(ConfigError, match="declares no OBJECTIVES"):
        resolve_objectives(cfg(objectives="distance"), {}, "MyFitness from fitness.py")
    with pytest.raises(PluginError, match="not max or min"):
        resolve_objectives(cfg(objectives="distance"), {"distance": "maximise"}, "p")


@pytest.mark.parametrize("over,match", [
    ({"objectives": "distance,,collision_time"}, "objectives"),
    ({"objectives": "distance,distance"}, "objectives"),
    ({"objectives": "a,b,c,d,e,f"}, "objectives"),
    ({"objectives": "distance,collision_time", "hv_reference": "0"}, "hv_reference"),
    ({"objectives": "distance,collision_time", "hv_reference": "0,x"}, "hv_reference"),
    ({"objectives": "distance", "hv_reference": "nan"}, "hv_reference"),
    ({"hv_reference": "0,60"}, "hv_reference"),
])
def test_config_checks_the_syntax(over, match):
    with pytest.raises(ConfigError, match=match):
        cfg(**over)

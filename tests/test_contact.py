"""The compiled contact (sim/contact.py) against PyBullet's getClosestPoints, its reference."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dse_cli.sim import contact, robot
from dse_cli.sim.world import QUERY_MARGIN_M, World
from dse_cli.sim.worldspec import Moving, Shape, load_world

pytestmark = pytest.mark.sim

# measured (tools: this test's poses): the largest difference is 1.1 mm over all poses within the
# margin, 0.7 mm where |distance| < 1 cm; PyBullet's own error (its collision margins), not ours
BOUND_M = 0.0015
SHAPES = {
    "box": Shape("box", 0.0, 0.0, 0.4, 0.3, 0.1, 0.0, 0.0, 0.3),
    "cylinder": Shape("cylinder", 0.0, 0.0, 0.0, 0.0, 0.0, 0.15, 0.0, 0.4),
    "sphere": Shape("sphere", 0.0, 0.0, 0.0, 0.0, 0.0, 0.12, 0.0, 0.24),
    "box above the floor": Shape("box", 0.0, 0.0, 0.0, 0.3, 0.3, 0.0, 0.25, 0.5),
    "raised sphere": Shape("sphere", 0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.15, 0.35),
}


@pytest.mark.parametrize("name", list(SHAPES))
def test_compiled_contact_agrees_with_pybullet(name):
    spec = dataclasses.replace(load_world("arena_empty"), static=(SHAPES[name],), moving=())
    world = World(spec, 1)
    rng = np.random.default_rng(1)
    within = near = overlapping = 0
    try:
        assert world.analytic_contact
        for _ in range(1500):
            a, r = rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 0.5)
            x, y, th = r * math.cos(a), r * math.sin(a), rng.uniform(-math.pi, math.pi)
            ours, theirs = world.clearance(0, x, y, th, 0.0), world.clearance(0, x, y, th, 0.0, "pybullet")
            assert ours <= QUERY_MARGIN_M and theirs <= QUERY_MARGIN_M
            if ours < QUERY_MARGIN_M or theirs < QUERY_MARGIN_M:
                assert abs(ours - theirs) < BOUND_M, (x, y, th, ours, theirs)
                within += 1
                near += abs(theirs) < 0.01
                overlapping += theirs < 0
    finally:
        world.close()
    assert within > 500
    if name == "box above the floor":  # 5.8 cm over the robot's top: near, never touching
        assert near == overlapping == 0
    else:  # the poses reached contact and overlap
        assert near > 20 and overlapping > 100


def test_exact_distances():
    """A wall face on: the gap itself; a corner: the corner's distance; overlapping: minus the depth."""
    wall = contact.shape_rows([Shape("box", 1.0, 0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.25)])
    front = robot.BODY_OFFSET_X_M + robot.HALF[0]  # axle to the body's front face
    for gap in (0.05, 0.001, -0.002):
        assert contact.clearance(wall, 0.9 - front - gap, 0.0, 0.0, QUERY_MARGIN_M) == pytest.approx(gap, abs=1e-12)
    post = contact.shape_rows([Shape("cylinder", 1.0, 1.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.5)])
    cx, cy = 1.0 - 0.1 / math.sqrt(2) - 0.03, 1.0 - 0.1 / math.sqrt(2) - 0.03  # 3 cm diagonally off the corner
    x, y = cx - robot.BODY_OFFSET_X_M - robot.HALF[0], cy - robot.HALF[1]
    assert contact.clearance(post, x, y, 0.0, QUERY_MARGIN_M) == pytest.approx(0.03 * math.sqrt(2), abs=1e-12)
    assert contact.clearance(post, 1.0, 1.0, 0.3, QUERY_MARGIN_M) < -0.1  # inside
    assert contact.clearance(post, -1.0, -1.0, 0.3, QUERY_MARGIN_M) == QUERY_MARGIN_M  # far: the cap


def test_pybullet_answers_what_the_compiled_contact_does_not_model():
    spec = load_world("arena_empty")
    door = Shape("box", 0.5, 0.0, 0.0, 0.1, 0.1, 0.0, 0.0, 0.3)
    mover = Moving("door", door, ((0.5, 0.0), (0.5, 0.5)), 0.1, 0.0, False)
    worlds = [World(dataclasses.replace(spec, moving=(mover,)), 1), World(spec, 2, "shared"), World(spec, 1)]
    try:
        assert [w.analytic_contact for w in worlds] == [False, False, True]
    finally:
        for w in worlds:
            w.close()


def test_a_robot_pushing_a_wall_stalls_where_pybullet_would():
    """The same drive into a wall with the compiled contact and with PyBullet's: it stops at the wall
    (within the agreement bound) and reports contact in both."""
    spec = load_world("arena_empty")
    ends = []
    for analytic in (True, False):
        world = World(spec, 1)
        world.analytic_contact = analytic
        try:
            world.reset_slot(0, 1.0, 0.0, 0.3)
            contacts = sum(world.drive(0, 0.22, 0.0) for _ in range(800))
            ends.append(world.pose(0))
            assert contacts > 100
            assert -0.01 < world.clearance(0, *world.pose(0), 0.0, "pybullet") < 0.003
        finally:
            world.close()
    assert math.dist(ends[0][:2], ends[1][:2]) < 0.01, ends

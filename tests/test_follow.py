"""The follow behaviours (templates/behaviours/follow_6.toml, issue 29): the command a wall-following
behaviour gives for scans of known geometry, one-line refusals of a bad follow behaviour, and in the real
arena_gate (kinematic and PyBullet's dynamic model) a one-state follow_right genome finds the gate from
random start poses in every evaluation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import cli, one_state

from dse_cli import config as cfgmod
from dse_cli.behaviours import load_behaviour_set
from dse_cli.episodes.cycle import behaviour_command, follow_command
from dse_cli.errors import ConfigError
from dse_cli.resources import template

N = 360
V, W_MAX, DIST, GAIN = 0.2, 1.0, 0.3, 8.0
RIGHT, LEFT = -1.0, 1.0


def scan(*walls: tuple[str, float], x_to: float = math.inf) -> np.ndarray:
    """Ranges (ray j at 2πj/N counter-clockwise from ahead) of straight walls in the robot's frame (x ahead,
    y left): ("right", d) is the line y = -d, ("left", d) y = d, ("ahead", d) x = d; a side wall only
    where x <= x_to (a wall that ends beside the robot: x_to < 0 behind it)."""
    r = np.full(N, np.inf)
    for j in range(N):
        c, s = math.cos(2 * math.pi * j / N), math.sin(2 * math.pi * j / N)
        for kind, d in walls:
            t = math.inf
            if kind == "ahead" and c > 1e-9:
                t = d / c
            elif kind in ("right", "left") and (s < -1e-9 if kind == "right" else s > 1e-9):
                t = d / abs(s)
                if t * c > x_to:
                    t = math.inf
            r[j] = min(r[j], t)
    return r


def command(side: float, r: np.ndarray) -> tuple[float, float]:
    return follow_command(V, W_MAX, side, DIST, GAIN, r, 0.12, 3.5)


def test_a_wall_at_the_distance_alongside_is_followed_straight_on():
    v, w = command(RIGHT, scan(("right", DIST)))
    assert v == pytest.approx(V) and abs(w) < 0.05
    v, w = command(LEFT, scan(("left", DIST)))
    assert v == pytest.approx(V) and abs(w) < 0.05


def test_too_close_turns_away_too_far_turns_towards_and_the_sides_mirror():
    assert command(RIGHT, scan(("right", 0.2)))[1] > 0.3  # right wall too close: left, away from it
    assert command(RIGHT, scan(("right", 0.5)))[1] < -0.3  # too far: right, towards it
    assert command(LEFT, scan(("left", 0.2)))[1] == pytest.approx(-command(RIGHT, scan(("right", 0.2)))[1])
    assert command(LEFT, scan(("left", 0.5)))[1] == pytest.approx(-command(RIGHT, scan(("right", 0.5)))[1])


def test_a_wall_ahead_stops_and_turns_away_from_the_followed_side():
    assert command(RIGHT, scan(("right", DIST), ("ahead", 0.15))) == (0.0, W_MAX)
    assert command(LEFT, scan(("left", DIST), ("ahead", 0.15))) == (0.0, -W_MAX)
    v, w = command(RIGHT, scan(("right", DIST), ("ahead", 0.35)))  # nearer than 1.7 dist: slower, still along
    assert 0.0 < v < 0.5 * V and abs(w) < 0.05  # the followed wall (a corner's turn comes on the spot)


def test_no_wall_near_drives_straight_on():
    assert command(RIGHT, scan()) == (pytest.approx(V), 0.0)
    # a wall on the other side is no wall to follow
    assert command(RIGHT, scan(("left", 0.3))) == (pytest.approx(V), 0.0)


def test_a_wall_that_ends_beside_the_robot_is_turned_around():
    # the end of the wall (a gate's post) 0.1 m behind the robot: the nearest return is behind the right:
    # turn right, around the end, on an arc of about dist
    v, w = command(RIGHT, scan(("right", DIST), x_to=-0.1))
    assert w == -W_MAX and v == pytest.approx(0.22 - W_MAX * 0.08)  # slower: the outer wheel at its 0.22 m/s
    v, w = command(LEFT, scan(("left", DIST), x_to=-0.1))
    assert w > 0.3


def test_a_blocked_or_fixed_behaviour_commands_as_before():
    rows = np.array([[0.2, 0.0, 0.0, 0.3, 2.0], [0.2, 1.0, RIGHT, DIST, GAIN]])
    r = scan(("right", 0.5))
    assert behaviour_command(rows, 0, False, r, 0.12, 3.5) == (0.2, 0.0)
    assert behaviour_command(rows, 1, True, r, 0.12, 3.5) == (0.0, 0.0)
    assert behaviour_command(rows, 1, False, r, 0.12, 3.5) == command(RIGHT, r)


@pytest.mark.parametrize("body,key,fix", [
    ('follow = "up"\nvel_angular = 1.0', "behaviours.wf.follow", 'expected "left" or "right"'),
    ('follow = "right"\nvel_angular = 0.0', "behaviours.wf.vel_angular", "positive"),
    ('dist_follow = 0.3', "behaviours.wf", 'add follow = "left" or "right"'),
    ('follow = "left"\nvel_angular = 1.0\ndist_follow = 1.5', "behaviours.wf.dist_follow", "from 0.05 to 1,"),
    ('follow = ["left"]\nvel_angular = 1.0', "behaviours.wf.follow", "got ['left']"),
    ('follow = {side = "left"}\nvel_angular = 1.0', "behaviours.wf.follow", 'expected "left" or "right"'),
    ('follow = ""\nvel_angular = 1.0', "behaviours.wf.follow", "got ''"),
    ('follow = "left"\nvel_angular = 1.0\ndist_follow = "near"', "behaviours.wf.dist_follow", "got 'near'"),
    ('follow = "left"\nvel_angular = 1.0\nvel_linear = -0.1', "behaviours.wf.vel_linear", "positive speed"),
])
def test_a_bad_follow_behaviour_is_one_line_naming_file_and_key(tmp_path, body, key, fix):
    path = tmp_path / "mine.toml"
    speed = "" if "vel_linear" in body else "vel_linear = 0.2\n"
    path.write_text(f'format = "dse-behaviours"\nversion = 1\n[behaviours.wf]\n{speed}{body}\n')
    with pytest.raises(ConfigError) as exc:
        load_behaviour_set(str(path))
    assert str(exc.value).startswith(f"{path}: {key}") and fix in str(exc.value) and "\n" not in str(exc.value)


def test_a_follower_has_no_obstacle_stop_unless_it_sets_one(tmp_path):
    """The set's dist_obstacle (0.25 m ahead) would stop a follower for good in front of a wall, before it
    turns away at 0.7 dist_follow: a follow behaviour's default is 0; one it gives is kept."""
    path = tmp_path / "mine.toml"
    path.write_text('format = "dse-behaviours"\nversion = 1\ndist_obstacle = 0.25\n'
                    '[behaviours.go]\nvel_linear = 0.2\n'
                    '[behaviours.wf]\nvel_linear = 0.2\nvel_angular = 1.0\nfollow = "left"\n'
                    '[behaviours.wf2]\nvel_linear = 0.2\nvel_angular = 1.0\nfollow = "left"\ndist_obstacle = 0.1\n')
    go, wf, wf2 = load_behaviour_set(str(path)).behaviours
    assert (go.dist_obstacle, wf.dist_obstacle, wf2.dist_obstacle) == (0.25, 0.0, 0.1)


def test_the_shipped_follow_set_is_basic_4_and_two_followers():
    bset = load_behaviour_set("follow_6")
    basic = load_behaviour_set("basic_4")
    assert bset.behaviours[:4] == basic.behaviours  # the original's four, unchanged
    assert [(b.name, b.follow) for b in bset.behaviours[4:]] == [("follow_left", "left"), ("follow_right", "right")]
    assert json.loads(template("fsm_template_follow.json").read_text())["behaviour_set"] == "follow_6"


FOLLOWER = one_state("follow_right", "follow_6", "f")


@pytest.mark.sim
@pytest.mark.parametrize("physics,repeats", [("kinematic", 20), ("dynamic", 5)])
def test_a_one_state_wall_follower_finds_the_gate_from_random_starts(tmp_path, physics, repeats):
    """From any start pose a right-wall follower goes round the room and, at the gate's post, through the
    gate: a pass in at least 9 of 10 evaluations of 60 s (the 10th percentile of passes is 1; measured,
    seed 5: 19 of 20 kinematic, 10 of 10 dynamic; the one without starts in the east room and is in the
    doorway when its minute ends), without keeping close to a wall (lidar collision ~1.3 s a run)."""
    from dse_cli.episodes.assembly import prepare
    from dse_cli.genome import load_genome
    from dse_cli.run.evaluate import evaluate_genome

    path = tmp_path / "follower.json"
    path.write_text(json.dumps(FOLLOWER))
    cfg = cfgmod.load(None, {"seed": 1, "world": "arena_gate", "spawn_mode": "random", "physics": physics,
                             "file_template": str(template("fsm_template_follow.json"))}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    report = evaluate_genome(prep, load_genome(path, prep.template.spec), 5, repeats)
    comps = [r.components for r in report.results]
    assert sum(c["gate_passes"] >= 1 for c in comps) >= 0.9 * repeats, [c["gate_passes"] for c in comps]
    assert sum(c["t_collision"] for c in comps) / len(comps) < 3.0, [c["t_collision"] for c in comps]


def test_plot_fsm_of_an_exported_follow_genome_uses_its_sets_shipped_template(tmp_path):
    """`dse export` of an arena_gate run writes a follow_6 genome; `dse plot-fsm best.json` (no run, no
    --template) draws it with the shipped template of that set, and says so, instead of refusing it
    against the default template's basic_4."""
    path = tmp_path / "best.json"
    path.write_text(json.dumps(FOLLOWER))
    res = cli("plot-fsm", str(path), "-o", str(tmp_path / "best.dot"))
    assert res.exit_code == 0, res.output
    assert "fsm_template_follow.json (the shipped one of its behaviour set)" in res.output
    assert "follow_right" in (tmp_path / "best.dot").read_text()
    basic = dict(FOLLOWER, behaviour_set="basic_4", states={"f": {"behaviour": "forward"}})
    path.write_text(json.dumps(basic))
    res = cli("plot-fsm", str(path), "-o", str(tmp_path / "basic.dot"))
    assert res.exit_code == 0 and "template" not in res.output, res.output


@pytest.mark.sim
def test_test_eval_of_an_exported_follow_genome_uses_its_sets_template_unless_one_is_given(tmp_path, monkeypatch):
    """A genome file outside a run, no --template and no config naming one: its set's shipped template
    (said on the first line); a --template or a config file's file_template wins (and refuses it)."""
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "best.json"
    path.write_text(json.dumps(FOLLOWER))
    res = cli("test-eval", str(path), "--world", "arena_gate", "--time-eval", "2", "--seed", "1")
    assert res.exit_code == 0, res.output
    first = " ".join(res.output.split("\n")[0].split())
    assert "template fsm_template_follow.json (the shipped one of its behaviour set) · world arena_gate" in first
    res = cli("test-eval", str(path), "--time-eval", "2", "--template", str(template("fsm_template.json")))
    assert res.exit_code != 0 and "uses behaviour set 'follow_6' but the template uses 'basic_4'" in res.output
    (tmp_path / "config.toml").write_text(f'file_template = "{template("fsm_template.json")}"\n')
    res = cli("test-eval", str(path), "--time-eval", "2")
    assert res.exit_code != 0 and "but the template uses 'basic_4'" in res.output

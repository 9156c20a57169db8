"""Spawn variety (spawn_mode, spawn_region) and a world's own default fitness."""

from __future__ import annotations

from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.episodes import spawn
from dse_cli.episodes.assembly import prepare
from dse_cli.errors import ConfigError
from dse_cli.sim.worldspec import load_world


def cfg_of(**over):
    return cfgmod.load(None, {"seed": 1, **over}, cwd=Path("/nonexistent"))


def test_the_world_names_its_fitness_and_a_flag_wins():
    prep = prepare(cfg_of(world="arena_gate"))
    assert prep.cfg.fitness == "gate" and prep.fitness_source == "built-in 'gate' (world arena_gate's default)"
    assert prepare(cfg_of(world="arena_door")).cfg.fitness == "gate"
    given = prepare(cfg_of(world="arena_gate", fitness="driver"))
    assert given.cfg.fitness == "driver" and given.fitness_source == "built-in 'driver' (flag or config)"
    plain = prepare(cfg_of(world="arena_empty"))
    assert plain.cfg.fitness == "" and plain.fitness_source == "built-in 'driver' (genome template's)"


def test_a_world_fitness_that_is_not_a_name_is_refused(tmp_path):
    (tmp_path / "w.toml").write_text('format = "dse-world"\nversion = 1\nfitness = 3\n')
    with pytest.raises(Exception, match=r"w\.toml: fitness: expected the name"):
        load_world(str(tmp_path / "w.toml"))


def test_fixed_keeps_the_default_pose_and_spawns_draws_the_worlds_poses():
    spec = load_world("arena_gate")
    default = spec.spawn[0]
    assert spawn.start_pose(spec, cfg_of(), 123, default) == default
    cfg = cfg_of(spawn_mode="spawns")
    poses = [spawn.start_pose(spec, cfg, s, default) for s in range(40)]
    assert set(poses) == set(spec.spawn)
    assert poses == [spawn.start_pose(spec, cfg, s, default) for s in range(40)]  # from the seed


def test_random_poses_are_free_inside_the_region_and_differ_by_seed():
    spec = load_world("arena_gate")
    cfg = cfg_of(spawn_mode="random", spawn_region="-1.8,-0.3,-1.3,1.3")
    poses = [spawn.start_pose(spec, cfg, s, spec.spawn[0]) for s in range(50)]
    assert len(set(poses)) == 50
    for x, y, _ in poses:
        assert -1.8 <= x <= -0.3 and -1.3 <= y <= 1.3 and spawn.is_free(spec, x, y)
    assert not spawn.is_free(spec, 0.0, 1.0)  # in the middle wall
    assert not spawn.is_free(spec, -1.95, 0.0)  # against the west wall


@pytest.mark.parametrize("region, words", [("1,2,3", "x_min,x_max,y_min,y_max"), ("2,1,0,1", "x_min < x_max"),
                                           ("-0.05,0.05,0.6,1.4", "no free pose")])
def test_bad_spawn_regions_are_refused_before_any_world_starts(region, words):
    with pytest.raises(ConfigError, match="spawn_region") as err:
        prepare(cfg_of(world="arena_gate", spawn_mode="random", spawn_region=region))
    assert words in str(err.value)

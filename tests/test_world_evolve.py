"""A world's [evolve] table (issue 29): the settings its task needs, applied by `dse evolve` to the keys
that neither a flag nor a config file sets, named on the first line; a bad key is one line."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import one_state

from dse_cli import config as cfgmod
from dse_cli.episodes.assembly import prepare
from dse_cli.errors import WorldError
from dse_cli.sim.worldspec import load_world


def _world(tmp_path: Path, table: str, name: str = "w") -> Path:
    (tmp_path / f"{name}.toml").write_text(f'format = "dse-world"\nversion = 1\nbase = "arena_gate"\n{table}')
    return tmp_path


def test_arena_gate_asks_for_random_starts_and_the_wall_followers():
    from dse_cli.resources import template

    assert dict(load_world("arena_gate").evolve) == {
        "spawn_mode": "random", "file_template": str(template("fsm_template_follow.json").resolve())}


def test_a_template_named_by_the_world_is_found_beside_it_or_among_the_shipped_ones(tmp_path):
    (tmp_path / "mine.json").write_text("{}")
    assert dict(load_world("w", _world(tmp_path, '[evolve]\nfile_template = "mine.json"\n')).evolve) == {
        "file_template": str((tmp_path / "mine.json").resolve())}
    with pytest.raises(WorldError) as exc:
        load_world("w", _world(tmp_path, '[evolve]\nfile_template = "nowhere.json"\n'))
    msg = str(exc.value)
    assert msg.startswith(f"{tmp_path / 'w.toml'}: evolve.file_template: no file") and "\n" not in msg
    assert "relative to the world file" in msg


def test_the_table_applies_only_where_neither_flag_nor_config_file_sets_the_key(tmp_path):
    wd = _world(tmp_path, '[evolve]\nnum_population = 77\nnum_generations = 9\nspawn_mode = "spawns"\n')
    (tmp_path / "c.toml").write_text("num_generations = 5\n")
    cfg, explicit = cfgmod.load_with_keys(tmp_path / "c.toml", {"world": "w", "worlds_dir": str(wd),
                                                                 "spawn_mode": "fixed"})
    prep = prepare(cfg, explicit=explicit)
    assert (prep.cfg.num_population, prep.cfg.num_generations, prep.cfg.spawn_mode) == (77, 5, "fixed")
    assert prep.world_settings == (("num_population", 77),)
    # a config file that sets a key to its default still sets it
    (tmp_path / "c.toml").write_text("num_population = 30\n")
    cfg, explicit = cfgmod.load_with_keys(tmp_path / "c.toml", {"world": "w", "worlds_dir": str(wd)})
    assert prepare(cfg, explicit=explicit).cfg.num_population == 30
    # other commands (and a resume, whose config.toml records what was applied) leave it alone
    assert prepare(cfg).cfg.num_generations == cfgmod.DEFAULTS.num_generations


def test_a_world_built_on_arena_gate_does_not_inherit_its_budget(tmp_path):
    assert load_world("w", _world(tmp_path, "")).evolve == ()


@pytest.mark.parametrize("table, words", [
    ("[evolve]\nnum_populaton = 100\n", ["evolve.num_populaton: unknown key", "num_population"]),
    ("[evolve]\nnum_worlds = 4\n", ["evolve.num_worlds: a world may not set this key", "config file or flag"]),
    ("[evolve]\nnum_population = 1\n", ["evolve: num_population: 1 is out of range"]),
    ("[evolve]\nspawn_mode = 3\n", ["spawn_mode"]),
    ("evolve = 3\n", ["evolve: expected a table"]),
])
def test_a_bad_evolve_key_is_one_line_naming_file_key_and_fix(tmp_path, table, words):
    with pytest.raises(WorldError) as exc:
        load_world("w", _world(tmp_path, table))
    msg = str(exc.value)
    assert "\n" not in msg and str(tmp_path / "w.toml") in msg and all(w in msg for w in words)


@pytest.mark.sim
def test_dse_evolve_names_the_world_settings_on_its_first_line(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from dse_cli.cli import app

    monkeypatch.chdir(tmp_path)
    wd = _world(tmp_path, '[evolve]\nspawn_mode = "random"\nnum_generations = 3\n')
    r = CliRunner().invoke(app, ["evolve", "--world", "w", "--worlds-dir", str(wd), "--num-generations", "7",
                                 "--dry-run"])
    assert r.exit_code == 0, r.output
    first = r.output.strip().splitlines()[0]
    assert "world w's evolve table:" in first and "spawn_mode random" in first
    assert "num_generations" not in first  # the flag set it


@pytest.mark.sim
def test_a_template_from_the_world_is_the_one_evolve_uses_and_says_so(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from dse_cli.cli import app
    from dse_cli.resources import template

    monkeypatch.chdir(tmp_path)
    wd = _world(tmp_path, '[evolve]\nfile_template = "fsm_template_follow.json"\n')
    r = CliRunner().invoke(app, ["evolve", "--world", "w", "--worlds-dir", str(wd), "--dry-run"])
    assert r.exit_code == 0, r.output
    first = " ".join(r.output.split())  # (rich wraps the header)
    assert "template fsm_template_follow.json (world w's evolve table)" in first  # a shipped one by its name
    r = CliRunner().invoke(app, ["evolve", "--world", "w", "--worlds-dir", str(wd), "--template",
                                 str(template("fsm_template.json")), "--dry-run"])
    assert r.exit_code == 0 and "evolve table" not in r.output  # the flag wins


def test_an_imported_world_evolves_the_wall_followers_unless_told_otherwise(tmp_path):
    """A Gazebo world or ROS map has no [evolve] table: dse evolve takes follow_6 there (basic_4's best was
    below the example genome in half of room.world's seeds), named on the first line; a flag or config
    file wins, and the other commands keep the template they are given."""
    from dse_cli.plugins import describe
    from dse_cli.resources import template
    from dse_cli.run.evolve import evolve_origin

    room = str(Path(__file__).parent / "fixtures" / "worlds" / "room.world")
    follow = str(template("fsm_template_follow.json").resolve())
    cfg, explicit = cfgmod.load_with_keys(None, {"world": room}, cwd=tmp_path)
    prep = prepare(cfg, explicit=explicit)
    assert prep.cfg.file_template == follow and prep.template.behaviours.name == "follow_6"
    assert prep.world_settings == (("file_template", follow),)
    origin = evolve_origin(prep)
    assert origin == "dse's default for an imported world"
    header = " ".join(describe(prep.cfg, prep.fitness_source, {"file_template": origin}))
    assert "template fsm_template_follow.json (dse's default for an imported world)" in header
    basic = str(template("fsm_template.json"))
    cfg, explicit = cfgmod.load_with_keys(None, {"world": room, "file_template": basic}, cwd=tmp_path)
    assert prepare(cfg, explicit=explicit).cfg.file_template == basic  # the flag wins
    assert prepare(cfgmod.load(None, {"world": room}, cwd=tmp_path)).cfg.file_template == ""  # test-eval & co.


@pytest.mark.sim
def test_an_evolver_whose_start_genome_is_of_another_set_than_the_worlds_template_is_warned(tmp_path, monkeypatch):
    """arena_gate evolves follow_6 genomes; the evolver plug-in's default config.start_genome is the basic_4
    example, which an evolver that starts from it cannot use: dse evolve (and its dry run) says so in one
    line; a follow_6 start genome, or basic_4's template, gives no such line."""
    import json

    from typer.testing import CliRunner

    from dse_cli.cli import app
    from dse_cli.resources import template

    monkeypatch.chdir(tmp_path)
    evolver = str(template("evolver.py"))
    r = CliRunner().invoke(app, ["evolve", "--world", "arena_gate", "--file-evolver", evolver, "--dry-run"])
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if "start_genome" in ln]
    assert len(lines) == 1 and lines[0].startswith("warning: config.start_genome, templates/example_genome.json")
    assert "is a basic_4 genome, but template fsm_template_follow.json evolves follow_6 genomes" in lines[0]
    (tmp_path / "f6.json").write_text(json.dumps(one_state("follow_left", "follow_6", "a")))
    for extra in (["--file-start-genome", "f6.json"], ["--template", str(template("fsm_template.json"))]):
        r = CliRunner().invoke(app, ["evolve", "--world", "arena_gate", "--file-evolver", evolver, "--dry-run", *extra])
        assert r.exit_code == 0 and "start_genome" not in r.stderr, r.output

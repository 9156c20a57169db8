"""World processes check the files the run recorded (versions.json's "files"): a world file or a fitness
plug-in edited after the run began is refused in one line naming it, when a world starts (a restart
mid-run starts the same way), with the exit code of bad input (2, the README's table)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from dse_cli.backends.corecache import ensure_compiled
from dse_cli.resources import data_dir, template
from dse_cli.run import evolve as run
from tests.conftest import one_line_error


@pytest.mark.sim
@pytest.mark.parametrize("edited", ["world", "fitness_plugin"])
def test_a_world_refuses_a_file_edited_since_the_run_began(tmp_path, monkeypatch, edited):
    world = shutil.copy(data_dir("worlds") / "arena_empty.toml", tmp_path / "my_arena.toml")
    fitness = shutil.copy(template("fitness.py"), tmp_path / "my_fitness.py")
    path = Path(world if edited == "world" else fitness)
    planned = run.execute

    def edit_then_execute(p, *args, **kwargs):  # the run has recorded its files; then the file changes
        path.write_text(path.read_text() + "\n# edited after the run began\n")
        return planned(p, *args, **kwargs)

    monkeypatch.setattr(run, "execute", edit_then_execute)
    ensure_compiled(lambda line: None)  # its progress lines are not the error's
    line = one_line_error("evolve", "--run-dir", str(tmp_path / "run"), "--world", str(world), "--fitness-file",
                          str(fitness), "--seed", "1", "--num-population", "2", "--num-generations", "1",
                          "--time-eval", "1", "--quiet", "--no-report")
    assert str(path.resolve()) in line and "changed since the run began" in line
    assert edited.replace("_", " ") in line
    assert not (tmp_path / "run" / "checkpoint.json").exists()  # no generation of another world was kept

"""The working-directory workflow: runs/latest, the bare forms of the tools, `dse runs`, and tools that
take a run's own settings."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dse_cli.cli import app
from dse_cli.resources import template
from dse_cli.run import runs

DSE = str(Path(sys.executable).parent / "dse")
EXAMPLE = template("example_genome.json")
SHORT = ["--num-generations", "2", "--num-population", "4", "--time-eval", "2", "--no-report", "--quiet"]


def dse(cwd: Path, *args: str):
    with contextlib.chdir(cwd):
        return CliRunner().invoke(app, list(args))


def one_error_line(res) -> str:
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    return lines[0]


def first_line(res) -> str:
    assert res.exit_code == 0, res.output
    return res.stdout.splitlines()[0]


def runs_table(cwd: Path) -> dict[str, list[str]]:
    """`dse runs` as {run name: its other columns}; a "(latest)" mark stays with the name."""
    res = dse(cwd, "runs")
    assert res.exit_code == 0, res.output
    rows = {}
    for line in res.stdout.splitlines()[1:]:
        cols = line.split()
        name = cols[0] + (" (latest)" if cols[1] == "(latest)" else "")
        rows[name] = [c for c in cols[1:] if c != "(latest)"]
    return rows


# --- fast: the pointer, the resolution and the statuses, on hand-made folders ---------------------------
def fake_run(root: Path, name: str, generations_done: int, planned: int, events: list[dict] | None = None,
             checkpoint: bool = True, post_eval: list[float | None] | None = None) -> Path:
    d = root / name
    d.mkdir(parents=True)
    (d / "config.toml").write_text(f'world = "arena_gate"\nfitness = "gate"\nnum_generations = {planned - 1}\n')
    (d / "stats.csv").write_text("generation\n" + "".join(f"{g}\n" for g in range(generations_done)))
    post = [{"post_eval": {"seed": 1, "kinematic": {"fitness": p, "std": 0.0}}} if p is not None else {}
            for p in (post_eval or [None, None])]  # the shape dse_cli.run.posteval writes
    entries = [{"fitness": 10.0 - i, **extra} for i, extra in enumerate(post)]
    (d / "hall_of_fame.json").write_text(json.dumps({"individuals": entries}))
    if checkpoint:
        (d / "checkpoint.json").write_text("{}")
    (d / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events or []))
    return d


def test_latest_is_a_symlink_or_a_pointer_file_and_replaced_atomically(tmp_path, monkeypatch):
    root = tmp_path / "runs"
    a, b = fake_run(root, "a", 1, 1), fake_run(root, "b", 1, 1)
    runs.set_latest(a, root)
    assert (root / "latest").is_symlink() and os.readlink(root / "latest") == "a"
    assert runs.latest(root) == (a, f"the latest run {a}")
    runs.set_latest(b, root)
    assert runs.latest(root)[0] == b and sorted(p.name for p in root.iterdir()) == ["a", "b", "latest"]

    def no_links(*args, **kw):
        raise OSError("symlinks are not supported here")

    monkeypatch.setattr(os, "symlink", no_links)
    runs.set_latest(a, root)
    assert not (root / "latest").is_symlink() and (root / "latest").read_text() == "a\n"
    assert runs.latest(root)[0] == a


def test_only_runs_in_runs_move_latest(tmp_path):
    root = tmp_path / "runs"
    assert runs.in_runs(root / "x", root) and not runs.in_runs(tmp_path / "elsewhere" / "x", root)
    assert not runs.in_runs(root / "x" / "y", root)


def test_a_latest_pointing_at_a_deleted_run_falls_back_to_the_newest_run(tmp_path):
    root = tmp_path / "runs"
    old = fake_run(root, "old", 1, 1, [{"time": "2026-01-01T00:00:00.000+00:00", "event": "start"}])
    gone = fake_run(root, "gone", 1, 1, [{"time": "2026-01-02T00:00:00.000+00:00", "event": "start"}])
    fake_run(root, "older", 1, 1, [{"time": "2025-01-01T00:00:00.000+00:00", "event": "start"}])
    runs.set_latest(gone, root)
    shutil.rmtree(gone)
    run, how = runs.latest(root)
    assert run == old and "points at" in how and "gone" in how and "newest run" in how
    for d in root.iterdir():
        if d.is_dir() and not d.is_symlink():
            shutil.rmtree(d)
    with pytest.raises(runs.NothingToUse) as exc:
        runs.resolve(None, "plot-stats", root=root)
    assert "points at" in str(exc.value) and "gone" in str(exc.value)


@pytest.mark.parametrize("args,looked", [
    (["plot-fsm"], "./test_candidate.json"), (["plot-stats"], "runs/latest"), (["report"], "runs/latest"),
    (["plot-behaviour"], "runs/latest"), (["test-eval"], "./test_candidate.json"),
    (["test-eval", "--rank", "2"], "runs/latest"), (["plot-front"], "runs/latest"),
    (["evolve", "--resume"], "runs/latest")])
def test_nothing_to_use_says_what_was_looked_for_and_how_to_give_it(tmp_path, args, looked):
    line = one_error_line(dse(tmp_path, *args))
    assert "nothing to" in line and looked in line and "dse evolve" in line
    assert "argument" in line or "RUN_DIR" in line
    assert not (tmp_path / "runs").exists()


def test_status_and_best_of_each_kind_of_run(tmp_path):
    root = tmp_path / "runs"
    fake_run(root, "done", 3, 3, post_eval=[4.0, 7.5])
    fake_run(root, "stopped", 2, 3, [{"event": "start"}, {"event": "stop", "reason": "interrupted"}])
    fake_run(root, "killed", 2, 3, [{"event": "start"}])
    fake_run(root, "broke", 2, 3, [{"event": "start"}, {"event": "stop", "reason": "failed"}])
    fake_run(root, "early", 0, 3, [{"event": "start"}], checkpoint=False)
    status = {p.name: runs.info(p) for p in runs.all_runs(root)}
    assert {k: v.status for k, v in status.items()} == {"done": "finished", "stopped": "interrupted",
                                                        "killed": "interrupted", "broke": "failed",
                                                        "early": "interrupted"}  # resumes from config.toml (issue 26)
    done = status["done"]
    assert (done.world, done.fitness, done.generations_done, done.generations_planned) == ("arena_gate", "gate", 3, 3)
    assert done.best_fitness == 7.5 and done.best_post_evaluated  # the best post-evaluated, rank 2
    assert runs.best_rank(root / "done")[0] == 2 and runs.best_rank(root / "stopped") == (1, "best")
    assert status["stopped"].best_fitness == 10.0 and not status["stopped"].best_post_evaluated


def test_dse_runs_lists_each_run_and_marks_the_latest(tmp_path):
    res = dse(tmp_path, "runs")
    assert res.exit_code == 0 and res.stdout.strip() == "no runs in runs/ (dse evolve writes them there)"
    root = tmp_path / "runs"
    fake_run(root, "a", 3, 3, [{"time": "2026-01-01T10:00:00.000+00:00", "event": "start"}], post_eval=[4.0, 7.5])
    b = fake_run(root, "b", 1, 3, [{"time": "2026-01-02T10:00:00.000+00:00", "event": "start"}])
    runs.set_latest(b, root)
    table = runs_table(tmp_path)
    assert list(table) == ["a", "b (latest)"]
    assert table["a"] == ["2026-01-01", "10:00:00", "arena_gate", "gate", "3/3", "7.500", "(post)", "finished"]
    assert table["b (latest)"] == ["2026-01-02", "10:00:00", "arena_gate", "gate", "1/3", "10.000", "interrupted"]


def test_a_run_given_takes_its_settings_and_flags_override_them(tmp_path):
    run = fake_run(tmp_path, "r", 1, 1)
    cfg, note = runs.settings(run, {"time_eval": 5.0, "seed": 3, "world": None})
    assert (cfg.world, cfg.fitness, cfg.time_eval, cfg.seed) == ("arena_gate", "gate", 5.0, 3)
    assert note == f"settings of {run}/config.toml (--time-eval from the command line)"
    (tmp_path / "other.toml").write_text('world = "arena_empty"\n')
    cfg, note = runs.settings(run, {}, tmp_path / "other.toml", fixed={"num_bots": 2})
    assert (cfg.world, cfg.fitness, cfg.num_bots) == ("arena_empty", "", 2)
    assert note == f"settings of {tmp_path / 'other.toml'}"
    assert runs.run_of(run / "hall_of_fame.json") == run and runs.run_of(run) == run
    (tmp_path / "g.json").write_text("{}")
    assert runs.run_of(tmp_path / "g.json") is None


# --- real short runs ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """A researcher's folder after one short gate run in runs/: a config.toml that says otherwise."""
    d = tmp_path_factory.mktemp("work")
    (d / "config.toml").write_text('world = "arena_empty"\nfitness = "driver"\n')
    res = dse(d, "evolve", *SHORT, "--world", "arena_gate", "--fitness", "gate", "--seed", "5", "--name", "first")
    assert res.exit_code == 0, res.output
    return d


def only_run(d: Path) -> Path:
    (run,) = [p for p in (d / "runs").iterdir() if p.name != "latest"]
    return run


@pytest.mark.sim
def test_bare_tools_use_the_latest_run(workdir, tmp_path):
    run = only_run(workdir)
    assert os.readlink(workdir / "runs" / "latest") == run.name
    res = dse(workdir, "plot-fsm", "-o", str(tmp_path / "fsm.dot"))
    # evolve post-evaluated its hall of fame, so the best is the best on fresh seeds
    assert first_line(res).startswith(f"plot-fsm: using the latest run runs/{run.name}, best post-evaluated (rank ")
    assert "digraph" in (tmp_path / "fsm.dot").read_text()
    res = dse(workdir, "plot-stats")
    assert first_line(res) == f"plot-stats: using the latest run runs/{run.name}"
    assert (run / "stats.png").is_file()
    res = dse(workdir, "report")
    assert first_line(res) == f"report: using the latest run runs/{run.name}" and (run / "report/index.html").is_file()
    res = dse(workdir, "plot-behaviour", "--time-eval", "1", "-o", str(tmp_path / "b.png"))
    line = first_line(res)
    assert line.startswith(f"plot-behaviour: the latest run runs/{run.name} · best post-evaluated (rank ")
    assert f"· settings of runs/{run.name}/" in line
    assert "world arena_gate" in line and (tmp_path / "b.png").is_file()


@pytest.mark.sim
def test_bare_test_eval_prefers_test_candidate_and_rank_means_the_latest_run(workdir, tmp_path):
    d = tmp_path / "w"
    shutil.copytree(workdir, d, symlinks=True)
    res = dse(d, "test-eval", "--time-eval", "1", "--seed", "1")
    assert first_line(res).startswith("genome runs/") and "the latest run" in first_line(res)
    assert "world arena_gate" in first_line(res)
    shutil.copy(EXAMPLE, d / "test_candidate.json")
    res = dse(d, "test-eval", "--time-eval", "1", "--seed", "1")
    assert first_line(res).startswith("genome test_candidate.json — the default ./test_candidate.json")
    assert "world arena_empty" in first_line(res)  # a genome file: the folder's config.toml
    res = dse(d, "test-eval", "--rank", "2", "--time-eval", "1", "--seed", "1")
    assert "hall_of_fame.json rank 2 — the latest run" in first_line(res)


@pytest.mark.sim
def test_tools_given_a_gate_run_use_its_world_fitness_and_time(workdir, tmp_path):
    """The run was evolved in arena_gate with the gate fitness and 2 s evaluations; the folder's
    config.toml says arena_empty and driver. Ignoring the run would use those (or the defaults)."""
    run = only_run(workdir)
    for given in (run, run / "hall_of_fame.json"):
        res = dse(workdir, "test-eval", str(given), "--seed", "1")
        line = first_line(res)
        assert f"settings of {run}/config.toml" in line, line
        assert "world arena_gate" in line and "fitness built-in 'gate'" in line and "2 s per evaluation" in line
        assert "gate_passes" in res.stdout.splitlines()[1]  # the gate fitness's own column
    best = json.loads((run / "hall_of_fame.json").read_text())["individuals"][0]["genome"]
    (tmp_path / "best.json").write_text(json.dumps(best))
    follow = str(template("fsm_template_follow.json"))  # what arena_gate's [evolve] table gave the run
    explicit = dse(tmp_path, "test-eval", "best.json", "--world", "arena_gate", "--fitness", "gate",
                   "--time-eval", "2", "--seed", "1", "--template", follow, "--spawn-mode", "random")
    assert explicit.stdout.splitlines()[-1] == res.stdout.splitlines()[-1]  # the same fitness, bit for bit
    default = dse(tmp_path, "test-eval", "best.json", "--time-eval", "2", "--seed", "1", "--template", follow)
    assert "world arena_empty" in first_line(default) and "gate_passes" not in default.stdout
    res = dse(workdir, "test-eval", str(run), "--world", "arena_empty", "--seed", "1")
    assert "(--world from the command line)" in first_line(res) and "world arena_empty" in first_line(res)
    res = dse(tmp_path, "plot-behaviour", str(run), "--seed", "1", "-o", str(tmp_path / "b.png"))
    line = first_line(res)
    assert "world arena_gate" in line and "fitness built-in 'gate'" in line and " 2 s " in line, line
    res = dse(workdir, "test-fit", "--genome", str(run), "--seed", "1")
    line = first_line(res)
    assert line.startswith("fitness built-in 'gate'") and "world arena_gate · kinematic physics · 2 s" in line, line
    assert f"settings of {run}/config.toml ·" in line


@pytest.mark.sim
def test_evolve_points_at_test_eval_of_the_run(tmp_path):
    res = dse(tmp_path, "evolve", *SHORT[:-1], "--seed", "2", "--world", "arena_gate", "--run-dir", "elsewhere")
    assert res.exit_code == 0, res.output
    look = next(line for line in res.stdout.splitlines() if line.startswith("look at the best"))
    rank, _ = runs.best_rank(tmp_path / "elsewhere")  # the post-evaluated best
    assert look.split(None, 4)[-1].strip() == f"dse test-eval elsewhere --rank {rank}"
    assert not (tmp_path / "runs").exists()  # a --run-dir outside runs/ leaves runs/latest alone


@pytest.mark.sim
def test_latest_follows_a_second_run_and_a_resume_and_survives_a_deleted_run(workdir, tmp_path):
    d = tmp_path / "w"
    shutil.copytree(workdir, d, symlinks=True)
    first = only_run(d)
    res = dse(d, "evolve", *SHORT, "--seed", "6", "--name", "second")
    assert res.exit_code == 0, res.output
    second = Path(res.stdout.strip().splitlines()[-1])
    assert os.readlink(d / "runs" / "latest") == second.name
    table = runs_table(d)
    row = table[f"{second.name} (latest)"]
    assert row[2:5] == ["arena_empty", "driver", "3/3"] and row[-1] == "finished"
    assert table[first.name][2:4] == ["arena_gate", "gate"]
    line = one_error_line(dse(d, "evolve", "--resume"))
    assert f"runs/{second.name} finished" in line and "--num-generations" in line
    res = dse(d, "evolve", "--quiet", "--no-report", "--resume", f"runs/{first.name}", "--num-generations", "3")
    assert res.exit_code == 0, res.output
    assert os.readlink(d / "runs" / "latest") == first.name
    assert runs_table(d)[f"{first.name} (latest)"][4] == "4/4"
    shutil.rmtree(d / "runs" / first.name)
    res = dse(d, "plot-stats", "-o", str(tmp_path / "s.png"))
    assert first_line(res).startswith(f"plot-stats: using the newest run runs/{second.name} (runs/latest points at")
    shutil.rmtree(d / "runs" / second.name)
    line = one_error_line(dse(d, "plot-fsm"))
    assert f"runs/latest points at runs/{first.name}" in line and "test_candidate.json" in line


@pytest.mark.sim
def test_a_running_run_is_shown_running_then_interrupted_then_bare_resume_finishes_it(workdir, tmp_path):
    d = tmp_path / "w"
    shutil.copytree(workdir, d, symlinks=True)
    first = only_run(d)
    proc = subprocess.Popen([DSE, "evolve", "--quiet", "--no-report", "--num-generations", "10000",
                             "--num-population", "4", "--time-eval", "2", "--seed", "8", "--name", "long"],
                            cwd=d, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 120
        while not (runs.latest(d / "runs")[0] != first and (d / "runs/latest/stats.csv").is_file()):
            assert proc.poll() is None and time.monotonic() < end, proc.communicate()
            time.sleep(0.05)
        long = runs.latest(d / "runs")[0]
        assert long is not None and runs_table(d)[f"{long.name} (latest)"][-1] == "running"
        line = one_error_line(dse(d, "evolve", "--resume"))
        assert "in use by another dse evolve" in line
    finally:
        proc.send_signal(signal.SIGTERM)  # as SIGINT; not ignored in a background shell
        proc.communicate(timeout=120)
    assert proc.returncode == 130
    row = runs_table(d)[f"{long.name} (latest)"]
    assert row[-1] == "interrupted"
    done = int(row[-3].split("/")[0])
    res = dse(d, "evolve", "--quiet", "--no-report", "--resume", "--num-generations", str(done))
    assert res.exit_code == 0, res.output
    assert res.stdout.strip().splitlines()[-1] == f"runs/{long.name}"
    row = runs_table(d)[f"{long.name} (latest)"]
    assert row[4] == f"{done + 1}/{done + 1}" and row[-1] == "finished"

"""The seeing-and-repeating commands through the CLI: happy paths and their main bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import copy_run
from typer.testing import CliRunner

from dse_cli.cli import app
from dse_cli.resources import template

pytestmark = pytest.mark.sim
EXAMPLE = str(template("example_genome.json"))


def dse(*args: str, cwd: Path | None = None, monkeypatch=None):
    if cwd is not None and monkeypatch is not None:
        monkeypatch.chdir(cwd)
    return CliRunner().invoke(app, list(args))


def png_ok(path: Path) -> None:
    import matplotlib.image

    img = matplotlib.image.imread(path)
    assert img.shape[0] > 100 and img.shape[1] > 100 and img.std() > 0.02


@pytest.fixture
def run_dir(small_run: Path) -> Path:
    """The session's shared reference run (tests/conftest.py): only read; a test that writes copies it."""
    return small_run


def test_plot_stats_of_runs_and_bad_csv(run_dir, tmp_path):
    res = dse("plot-stats", str(run_dir), str(run_dir / "stats.csv"), "--aggregate", "-o", str(tmp_path / "a.png"))
    assert res.exit_code == 0, res.output
    png_ok(tmp_path / "a.png")
    res = dse("plot-stats", "--input", str(run_dir / "stats.csv"), "--output", str(tmp_path / "b.svg"))
    assert res.exit_code == 0 and "<svg" in (tmp_path / "b.svg").read_text()
    bad = tmp_path / "bad.csv"
    bad.write_text("generation,foo\n0,1\n")
    res = dse("plot-stats", str(bad), "-o", str(tmp_path / "c.png"))
    assert res.exit_code == 2 and "missing columns" in res.output and "fitness_max" in res.output
    assert "Traceback" not in res.output


def test_plot_fsm_of_a_run_a_genome_and_without_dot(run_dir, tmp_path, monkeypatch):
    res = dse("plot-fsm", str(run_dir), "-o", str(tmp_path / "best.png"))
    assert res.exit_code == 0, res.output
    png_ok(tmp_path / "best.png")
    res = dse("plot-fsm", "--input", EXAMPLE, "--output", str(tmp_path / "ex.dot"))
    assert res.exit_code == 0 and "cruise" in (tmp_path / "ex.dot").read_text()
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    res = dse("plot-fsm", EXAMPLE, "-o", str(tmp_path / "nodot.png"))
    assert res.exit_code == 3, res.output
    assert (tmp_path / "nodot.dot").is_file() and "graphviz" in res.output.lower()


def test_plot_behaviour_and_test_eval_plot(run_dir, tmp_path):
    res = dse("plot-behaviour", str(run_dir), "--world", "arena_gate", "--seed", "1", "--time-eval", "5",
              "-o", str(tmp_path / "b.png"), "--animate", str(tmp_path / "b.gif"))
    assert res.exit_code == 0, res.output
    png_ok(tmp_path / "b.png")
    assert (tmp_path / "b.gif").read_bytes()[:4] == b"GIF8"
    res = dse("test-eval", EXAMPLE, "--time-eval", "5", "--seed", "1", "--plot", str(tmp_path / "t.png"))
    assert res.exit_code == 0, res.output
    png_ok(tmp_path / "t.png")
    res = dse("plot-behaviour", EXAMPLE, "--time-eval", "2", "-o", str(tmp_path / "b.bmp"))
    assert res.exit_code == 2 and "Traceback" not in res.output


def test_report_of_a_run(run_dir, tmp_path):
    run_dir = copy_run(run_dir, tmp_path)  # the report is written into the run directory
    res = dse("report", str(run_dir))
    assert res.exit_code == 0, res.output
    page = (run_dir / "report" / "index.html").read_text()
    for part in ("Fitness over generations", "Hall of fame", "Failures and restarts", "Settings",
                 "data:image/png;base64"):
        assert part in page
    png_ok(run_dir / "report" / "stats.png")
    res = dse("report", str(tmp_path))
    assert res.exit_code == 2 and "dse evolve" in res.output


def test_evolve_writes_a_report_unless_told_not_to(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    common = ["evolve", "--quiet", "--num-population", "4", "--num-generations", "1", "--time-eval", "2",
              "--seed", "3"]
    res = dse(*common, "--run-dir", "a")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "a" / "report" / "index.html").is_file()
    res = dse(*common, "--run-dir", "b", "--no-report")
    assert res.exit_code == 0 and not (tmp_path / "b" / "report").exists()


def test_init_scaffolds_and_never_overwrites(tmp_path, monkeypatch):
    d = tmp_path / "work"
    res = dse("init", str(d))
    assert res.exit_code == 0, res.output
    for name in ("config.toml", "fsm_template.json", "evolver.py", "fitness.py", "rr.toml", "study.toml",
                 "test_candidate.json"):
        assert (d / name).is_file(), name
    (d / "fitness.py").write_text("# mine\n")
    res = dse("init", str(d))
    assert res.exit_code == 0 and (d / "fitness.py").read_text() == "# mine\n" and "kept" in res.output
    res = dse("init", str(d), "--force")
    assert "MyFitnessFunction" in (d / "fitness.py").read_text()
    assert "mutation and crossover" in " ".join(res.output.split())  # init says what its evolver does
    # the scaffolded directory works as it stands: config, local template, fitness plug-in, test_candidate.json
    res = dse("test-eval", "--time-eval", "2", "--seed", "1", cwd=d, monkeypatch=monkeypatch)
    assert res.exit_code == 0, res.output
    assert "MyFitnessFunction from" in res.output and "found in the working directory" in " ".join(res.output.split())
    res = dse("runrepeat", "--dry-run", cwd=d, monkeypatch=monkeypatch)
    assert res.exit_code == 0 and "dse evolve" in res.output
    res = dse("study", "--dry-run", cwd=d, monkeypatch=monkeypatch)
    assert res.exit_code == 0 and "40 runs: 40 to run" in res.output, res.output


def test_runrepeat_runs_and_reports(tmp_path, monkeypatch):
    import sys

    rr = tmp_path / "rr.toml"
    rr.write_text(f"""
[parameters]
time_poll_procs = 0.05
time_sleep_runs = 0.0
time_wait_cmd = 0.0
time_wait_kill = 0.5
[[runs]]
cmds = [["{sys.executable}", "-c", "import sys; print(sys.argv[1:]); sys.exit(0)", "[OPTIONS]"]]
variations = [[{{ options = {{ num_worlds = 2 }} }}], [{{ options = {{ seed = 5 }} }}]]
""")
    res = dse("runrepeat", str(rr))
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "rr_logs" / "summary.json").read_text())
    assert [s["status"] for s in summary] == ["ok", "ok"]
    log = next((tmp_path / "rr_logs").glob("run000*_cmd0.log")).read_text()
    assert "'--num-worlds', '2'" in log
    rr.write_text("[parameters]\ntime_poll_proc = 1.0\n")
    res = dse("runrepeat", str(rr))
    assert res.exit_code == 2 and "time_poll_proc" in res.output and "Traceback" not in res.output

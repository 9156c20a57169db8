"""A fitness plug-in is untrusted code: every way it can end an evaluation (raising, a hang, sys.exit,
os._exit, a value that is not a number) is a FAIL, TIMEOUT or CRASH with a one-line reason, the exit
code of that status, and no file written or overwritten; for every command that runs one."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest
from conftest import DSE, events, evolve_in_process
from typer.testing import CliRunner

from dse_cli.backends import coordinator
from dse_cli.cli import app
from dse_cli.resources import template

pytestmark = pytest.mark.sim
GENOME = str(template("example_genome.json"))


def plugin(tmp_path: Path, body: str, imports: str = "", after_s: float = 0.2) -> str:
    path = tmp_path / "bad_fitness.py"
    path.write_text(f"import os, sys\n{imports}from dse_cli.fitness import Driver\n"
                    "class Bad(Driver):\n"
                    "    def fitness_updater(self):\n"
                    "        super().fitness_updater()\n"
                    f"        if self.time_s > {after_s}:\n"
                    f"            {body}\n")
    return str(path)


# each way a plug-in can end an evaluation: its code, the status, the exit code, the reason's words
WAYS = {
    "raise": ("raise KeyError('k')", "FAIL", 1, "KeyError: 'k'"),
    "hang": ("while True: pass", "TIMEOUT", 4, "it ran past time_timeout = 1 s"),
    "sys.exit": ("sys.exit(0)", "FAIL", 1, "the plug-in called sys.exit(0)"),
    "os._exit": ("os._exit(1)", "CRASH", 5, "its world process died (exit code 1)"),
    "bad value": ("self.fitness = 'high'", "FAIL", 1, "set self.fitness to 'high' (str); it must be a number"),
}
OLD = b"an older file, which a failed evaluation must leave as it is\n"


def command(name: str, tmp_path: Path, fitness_file: str, timeout_s: int) -> tuple[list[str], str, list[Path]]:
    """The command line, the start of its last stderr line, and the files it must not write."""
    common = ["--fitness-file", fitness_file, "--time-eval", "1", "--time-timeout", str(timeout_s), "--seed", "1"]
    if name == "test-eval":
        return ["test-eval", GENOME, *common], "evaluation 1: ", []
    if name == "test-eval --trace --plot --bag":
        pytest.importorskip("rosbags")
        trace, plot, bag = tmp_path / "trace.csv", tmp_path / "plot.png", tmp_path / "run.bag"
        trace.write_bytes(OLD)
        plot.write_bytes(OLD)
        return (["test-eval", GENOME, *common, "--trace", str(trace), "--plot", str(plot), "--bag", str(bag)],
                "evaluation 1: ", [trace, plot, bag])
    if name == "plot-behaviour":
        out = tmp_path / "behaviour.png"
        out.write_bytes(OLD)
        return ["plot-behaviour", GENOME, *common, "-o", str(out)], "error: bot 0: ", [out]
    assert name == "test-fit"
    return ["test-fit", *common], "the fitness function: ", []


@pytest.mark.parametrize("way", list(WAYS))
@pytest.mark.parametrize("name", ["test-eval", "test-eval --trace --plot --bag", "plot-behaviour", "test-fit"])
def test_every_way_a_plugin_ends_is_one_line_and_its_exit_code(tmp_path, name, way, monkeypatch, capfd):
    body, status, code, reason = WAYS[way]
    before = set(tmp_path.iterdir())
    # the plug-in ends its first control cycle; only the hang waits for time_timeout, a short one
    argv, head, files = command(name, tmp_path, plugin(tmp_path, body, after_s=-1), 1 if way == "hang" else 30)
    made = set(tmp_path.iterdir()) - before
    if name == "test-eval":  # the dse process itself: its exit code and all it printed
        res = subprocess.run([DSE, *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    else:  # the other commands in this process (CliRunner); the world process's own stderr through capfd
        monkeypatch.chdir(tmp_path)
        # a hung world is killed at time_timeout, not 2 s later: the grace is for a world's own deadline
        # check, which a spinning plug-in never lets run (the dse process above keeps the real grace)
        monkeypatch.setattr(coordinator, "GRACE_S", 0.0)
        r = CliRunner().invoke(app, argv)
        res = subprocess.CompletedProcess(argv, r.exit_code, r.stdout, capfd.readouterr().err + r.stderr)
        assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert res.returncode == code, (res.stdout, res.stderr)
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith(f"{head}{status}: ") and reason in last, res.stderr
    assert "dse_cli" not in res.stderr  # no traceback of ours ...
    if way not in ("raise", "sys.exit"):  # ... and none at all where the plug-in raised nothing
        assert "Traceback" not in res.stderr, res.stderr
    for f in files:  # nothing written, nothing overwritten, no partial file left beside them
        assert not f.exists() if f.suffix == ".bag" else f.read_bytes() == OLD
    assert set(tmp_path.iterdir()) == before | made, sorted(p.name for p in tmp_path.iterdir())
    if name == "plot-behaviour":
        assert last.endswith(" (nothing drawn)")
    elif files:
        assert f"not written, since an evaluation ended {status}" in res.stderr


@pytest.mark.parametrize("argv, why", [
    (["test-eval", GENOME, "--in-process", "--trace", "trace.csv"], "--in-process"),
    (["test-fit", "--time-factor", "50"], "--time-factor"),
])
def test_a_plugin_hung_in_this_process_is_ended_by_the_watchdog(tmp_path, argv, why):
    (tmp_path / "trace.csv").write_bytes(OLD)
    res = subprocess.run([DSE, *argv, "--fitness-file", plugin(tmp_path, "while True: pass", after_s=-1),
                          "--time-eval", "1",
                          "--time-timeout", "1", "--seed", "1"], capture_output=True, text=True, timeout=120,
                         cwd=tmp_path)
    assert res.returncode == 4, (res.stdout, res.stderr)
    assert res.stderr.strip().splitlines()[-1].startswith(
        f"evaluation: TIMEOUT: it ran past time_timeout = 1 s in this process ({why})"), res.stderr
    assert "Traceback" not in res.stderr and (tmp_path / "trace.csv").read_bytes() == OLD


def test_trace_plot_and_bag_come_back_from_the_world_process(tmp_path):
    rosbags = pytest.importorskip("rosbags")
    assert rosbags
    from dse_cli.ros2.bag import read_bag

    path = tmp_path / "fine.py"
    path.write_text("from dse_cli.fitness import Driver\nclass Fine(Driver):\n    pass\n")
    common = ["test-eval", GENOME, "--fitness-file", str(path), "--time-eval", "2", "--seed", "1"]
    apart = CliRunner().invoke(app, [*common, "--trace", str(tmp_path / "apart.csv"), "--plot",
                                     str(tmp_path / "apart.png"), "--bag", str(tmp_path / "apart.bag")])
    here = CliRunner().invoke(app, [*common, "--in-process", "--trace", str(tmp_path / "here.csv"), "--bag",
                                    str(tmp_path / "here.bag")])
    assert apart.exit_code == here.exit_code == 0, apart.output + here.output
    trace = (tmp_path / "apart.csv").read_text()
    assert trace == (tmp_path / "here.csv").read_text() and len(trace.splitlines()) > 10
    assert (tmp_path / "apart.png").read_bytes()[:4] == b"\x89PNG"
    got, want = read_bag(tmp_path / "apart.bag"), read_bag(tmp_path / "here.bag")
    assert [(t, ns) for t, ns, _ in got] == [(t, ns) for t, ns, _ in want] and len(got) > 10


def test_test_fit_samples_come_back_from_the_world_process(tmp_path):
    path = tmp_path / "fine.py"
    path.write_text("from dse_cli.fitness import Driver\nclass Fine(Driver):\n    pass\n")
    apart = CliRunner().invoke(app, ["test-fit", "--fitness-file", str(path), "--time-eval", "2", "--interval", "0.5",
                                     "--seed", "1"])
    here = CliRunner().invoke(app, ["test-fit", "--fitness-file", str(path), "--time-eval", "2", "--interval", "0.5",
                                    "--seed", "1", "--in-process"])
    assert apart.exit_code == here.exit_code == 0, apart.output + here.output
    samples = [ln for ln in apart.stdout.splitlines() if ln.startswith("t ")]
    assert len(samples) == 4 and samples == [ln for ln in here.stdout.splitlines() if ln.startswith("t ")]


def test_in_process_keeps_the_plain_traceback(tmp_path):
    res = CliRunner().invoke(app, ["test-eval", GENOME, "--fitness-file", plugin(tmp_path, "raise KeyError('k')"),
                                   "--time-eval", "1", "--seed", "1", "--in-process"])
    assert res.exit_code == 1 and "bad_fitness.py" in res.stderr and "KeyError: 'k'" in res.stderr


def test_a_non_numeric_fitness_in_evolve_is_a_fail_not_a_world_crash(tmp_path):
    d = evolve_in_process(tmp_path / "run", file_fitness=plugin(tmp_path, "self.fitness = 'high'"),
                          num_generations=1, num_population=4, time_eval=1.0, max_failed_generations=0)
    kinds = [e["event"] for e in events(d)]
    assert "crash" not in kinds and "restart" not in kinds
    fails = [e for e in events(d) if e["event"] == "fail"]
    rows = list(csv.DictReader((d / "stats.csv").open()))
    assert len(fails) == sum(int(r["evaluations"]) for r in rows) > 0  # every evaluation, once
    assert all("must be a number" in e["reason"] and e["status"] == "FAIL" for e in fails)
    assert all(int(r["failures"]) == int(r["evaluations"]) for r in rows)
    assert json.loads((d / "hall_of_fame.json").read_text())["individuals"] == []


def test_a_plugin_that_ends_its_world_in_evolve_is_a_crash_in_events_and_summary(tmp_path):
    d = evolve_in_process(tmp_path / "run", file_fitness=plugin(tmp_path, "os._exit(3)", after_s=-1),
                          num_generations=1, num_population=2, num_worlds=1, time_eval=1.0, max_attempts=1,
                          max_failed_generations=0)
    fails = [e for e in events(d) if e["event"] == "fail"]
    assert all(e["status"] == "CRASH" and "exit code 3" in e["reason"] for e in fails)
    rows = list(csv.DictReader((d / "stats.csv").open()))
    assert len(fails) == sum(int(r["failures"]) for r in rows) == sum(int(r["evaluations"]) for r in rows) > 0
    assert [sum(int(r[f"failures_{s}"]) for r in rows) for s in ("fail", "timeout", "crash")] == [0, 0, len(fails)]

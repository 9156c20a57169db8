"""A fitness plug-in is untrusted code: every way it can end an evaluation (a hang, sys.exit,
os._exit, a value that is not a number) is a FAIL with a one-line reason and a non-zero exit code."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest
from test_evolve import DSE, events, evolve_in_process
from typer.testing import CliRunner

from dse_cli.cli import app
from dse_cli.resources import template

pytestmark = pytest.mark.sim
GENOME = str(template("example_genome.json"))


def plugin(tmp_path: Path, body: str, imports: str = "") -> str:
    path = tmp_path / "bad_fitness.py"
    path.write_text(f"import os, sys\n{imports}from dse_cli.fitness import Driver\n"
                    "class Bad(Driver):\n"
                    "    def fitness_updater(self):\n"
                    "        super().fitness_updater()\n"
                    "        if self.time_s > 0.2:\n"
                    f"            {body}\n")
    return str(path)


@pytest.mark.parametrize("body, reason", [
    ("while True: pass", "ran past time_timeout = 1 s"),
    ("sys.exit(0)", "the plug-in called sys.exit(0)"),
    ("os._exit(1)", "its world process died (exit code 1)"),
    ("self.fitness = 'high'", "set self.fitness to 'high' (str); it must be a number"),
])
def test_eval_genome_fails_with_the_reason_and_exit_1(tmp_path, body, reason):
    res = subprocess.run([DSE, "test-eval", GENOME, "--fitness-file", plugin(tmp_path, body), "--time-eval", "1",
                          "--time-timeout", "1", "--seed", "1"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 1, (res.stdout, res.stderr)
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("evaluation 1 failed: ") and reason in last, res.stderr
    assert "dse_cli" not in res.stderr  # no traceback of ours


def test_test_fit_fails_with_the_reason_and_exit_1(tmp_path):
    res = CliRunner().invoke(app, ["test-fit", "--fitness-file", plugin(tmp_path, "sys.exit(0)"), "--time-eval", "1",
                                   "--seed", "1"])
    assert res.exit_code == 1, res.output
    assert res.stderr.strip().splitlines()[-1] == "the fitness function failed: the plug-in called sys.exit(0)"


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
    assert all("must be a number" in e["reason"] for e in fails)
    assert all(int(r["failures"]) == int(r["evaluations"]) for r in rows)
    assert json.loads((d / "hall_of_fame.json").read_text())["individuals"] == []

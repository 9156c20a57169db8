"""`dse evolve` end to end on real world processes: determinism, fault injection, resume, shutdown."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys

import pytest
from conftest import (
    DSE,
    LONGER,
    UNENDING,
    alive,
    copy_run,
    events,
    evolve_in_process,
    fault_a_world,
    generations_done,
    results_of,
    resume_equals_reference,
    spawned_worlds,
    start_cli,
    wait_for,
)
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.cli import app
from dse_cli.records import FAULT_COUNTERS, TIMING
from dse_cli.run import evolve as run

pytestmark = pytest.mark.sim


def test_run_directory_contents(small_run):
    for name in run.FILES:
        assert (small_run / name).is_file(), name
    rows = list(csv.DictReader((small_run / "stats.csv").open()))
    assert [int(r["generation"]) for r in rows] == [0, 1, 2, 3]
    assert int(rows[0]["evaluations"]) == 6 and int(rows[1]["evaluations"]) == 3 + 3
    assert list(rows[0])[-2:] == list(TIMING)
    v = json.loads((small_run / "versions.json").read_text())
    assert v["dse"] and v["pybullet"] and v["deap"] and v["numpy"] and len(v["files"]["world"]["sha256"]) == 64
    cfg = cfgmod.from_mapping(cfgmod.read_toml(small_run / "config.toml"), "stored")
    assert cfg.seed == 42 and cfg.num_population == 6
    hof = json.loads((small_run / "hall_of_fame.json").read_text())
    assert hof["individuals"] and all(e["samples"] for e in hof["individuals"])
    from dse_cli.records import Event

    kinds = [e["event"] for e in events(small_run)]
    assert set(kinds) <= set(Event) and kinds[0] == Event.START and Event.FINISH in kinds  # one vocabulary


@pytest.mark.parametrize("worlds,bots", [(2, 1), (2, 3), (4, 2)])
def test_same_seed_same_files_whatever_num_worlds_and_num_bots(small_run, tmp_path, worlds, bots):
    other = evolve_in_process(tmp_path / "run", num_worlds=worlds, num_bots=bots)
    assert results_of(other) == results_of(small_run)


def test_niche_runs_are_the_same_whatever_num_worlds_and_num_bots(tmp_path):
    flags = {"mode_survival": "niches", "dist_niche": 0.1, "num_generations": 4}  # 3-s runs end close together
    one = evolve_in_process(tmp_path / "one", **flags)
    other = evolve_in_process(tmp_path / "other", num_worlds=2, num_bots=3, **flags)
    assert results_of(other) == results_of(one)
    fit = evolve_in_process(tmp_path / "fit", mode_survival="fitness", num_generations=4)
    assert results_of(one) != results_of(fit)


def test_hall_of_fame_loads_in_test_eval(small_run):
    res = CliRunner().invoke(app, ["test-eval", str(small_run / "hall_of_fame.json"), "--rank", "1",
                                   "--world", "arena_gate", "--time-eval", "3", "--seed", "1"])
    assert res.exit_code == 0, res.output
    assert "fitness mean ± std" in res.output


def test_world_killed_mid_run_loses_nothing(longer_reference, tmp_path):
    fault_a_world(tmp_path / "run", longer_reference, signal.SIGKILL, 0, ("crash", "restart"),
                  num_generations=60, time_eval=10.0)


def test_stopped_world_is_killed_at_the_deadline(longer_reference, tmp_path):
    d = tmp_path / "run"
    fault_a_world(d, longer_reference, signal.SIGSTOP, 1, ("timeout", "restart"),
                  num_generations=60, time_eval=10.0, time_timeout=5.0)  # healthy ones well within it, under load too
    rows = list(csv.DictReader((d / "stats.csv").open()))
    assert sum(int(r["timeouts"]) for r in rows) >= 1 and sum(int(r["restarts"]) for r in rows) >= 1


def test_failing_fitness_plugin_fails_those_evaluations_and_the_run_goes_on(tmp_path):
    plugin = tmp_path / "picky.py"
    plugin.write_text("from dse_cli.fitness import Driver\n"
                      "class Picky(Driver):\n"
                      "    def reset(self):\n"
                      "        super().reset()\n"
                      "        self.checked = False\n"
                      "    def fitness_updater(self):\n"
                      "        super().fitness_updater()\n"
                      "        if not self.checked and self.time_s > 3.0:\n"
                      "            self.checked = True\n"
                      "            if self.distance < 0.1:\n"
                      "                raise ValueError('this robot does not move')\n")
    d = evolve_in_process(tmp_path / "run", file_fitness=str(plugin), num_generations=2, time_eval=6.0)
    rows = list(csv.DictReader((d / "stats.csv").open()))
    assert sum(int(r["failures"]) for r in rows) > 0
    fails = [e for e in events(d) if e["event"] == "fail"]
    assert fails and "this robot does not move" in fails[0]["reason"] and "picky.py" in fails[0]["traceback"]
    hof = json.loads((d / "hall_of_fame.json").read_text())["individuals"]
    assert all(e["fitness"] == e["fitness"] for e in hof)  # no NaN in the hall of fame


def test_coordinator_killed_then_resumed_equals_uninterrupted(longer_reference, tmp_path):
    d = tmp_path / "run"
    proc = start_cli(d, **{**LONGER, "num_generations": UNENDING}, num_worlds=2)
    assert wait_for(lambda: generations_done(d) >= 3)
    pids = spawned_worlds(proc.pid)
    proc.kill()
    proc.wait(10)
    assert len(pids) == 2, pids
    assert wait_for(lambda: not any(alive(p) for p in pids), timeout=5.0), "world processes outlived the coordinator"
    assert generations_done(d) >= 3
    resume_equals_reference(d, longer_reference, LONGER, tmp_path)
    assert [e["event"] for e in events(d)].count("resume") == 1


def test_sigterm_stops_cleanly_and_the_run_resumes(longer_reference, tmp_path):
    d = tmp_path / "run"
    proc = start_cli(d, **{**LONGER, "num_generations": UNENDING}, num_worlds=2)
    assert wait_for(lambda: generations_done(d) >= 2)
    pids = spawned_worlds(proc.pid)
    assert len(pids) == 2, pids
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 130
    assert not any(alive(p) for p in pids)
    json.loads((d / "checkpoint.json").read_text())  # the last checkpoint is whole
    assert events(d)[-1]["event"] == "stop"
    resume_equals_reference(d, longer_reference, LONGER, tmp_path)


def test_resume_extends_a_finished_run(small_run, tmp_path):
    d = copy_run(small_run, tmp_path)
    res = CliRunner().invoke(app, ["evolve", "--quiet", "--resume", str(d), "--num-generations", "5"])
    assert res.exit_code == 0, res.output
    rows, _ = results_of(d)
    assert [int(r["generation"]) for r in rows] == [0, 1, 2, 3, 4, 5]
    assert rows[:4] == results_of(small_run)[0]


def test_eight_worlds_on_two_cores_lose_no_evaluation(small_run, tmp_path):
    d = evolve_in_process(tmp_path / "run", num_worlds=8)
    assert results_of(d) == results_of(small_run)
    kinds = [e["event"] for e in events(d)]
    assert kinds.count("world_start") == 8 and "fail" not in kinds


def test_bad_input_fails_before_any_world_starts(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner()
    for args, expect in [(["--num-population", "1"], "num_population"),
                         (["--world", "arena_gat"], "did you mean 'arena_gate'"),
                         (["--mode-genome-repair", "lvls"], "mode_genome_repair"),
                         (["--evolver-file", "nope.py"], "nope.py"),
                         (["--resume", str(tmp_path)], "no checkpoint.json")]:
        res = r.invoke(app, ["evolve", "--quiet", *args])
        assert res.exit_code == 2, (args, res.output)
        assert expect in res.output and "Traceback" not in res.output
    assert not (tmp_path / "runs").exists()


def test_resume_refuses_a_changed_result_affecting_key(small_run, tmp_path):
    d = copy_run(small_run, tmp_path)
    res = CliRunner().invoke(app, ["evolve", "--quiet", "--resume", str(d), "--seed", "7"])
    assert res.exit_code == 2 and "seed cannot change on resume" in res.output


def test_dry_run_builds_one_world_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["evolve", "--dry-run", "--world", "arena_door", "--num-bots", "3"])
    assert res.exit_code == 0, res.output
    assert "dry run" in res.output and "arena_door" in res.output
    assert not (tmp_path / "runs").exists()


def test_evolver_plugin_drives_creation_and_variation(tmp_path, monkeypatch):
    import shutil

    from dse_cli.resources import template

    monkeypatch.chdir(tmp_path)
    shutil.copy(template("evolver.py"), tmp_path / "evolver.py")  # what dse init scaffolds
    d = evolve_in_process(tmp_path / "run", num_generations=1)
    hof = json.loads((d / "hall_of_fame.json").read_text())["individuals"]
    start = json.loads(template("example_genome.json").read_text())
    genomes = {json.dumps(e["genome"], sort_keys=True) for e in hof}
    assert len(genomes) > 1 and json.dumps(start, sort_keys=True) not in genomes  # it evolves: varied genomes
    assert "evolver_plugin" in json.loads((d / "versions.json").read_text())["files"]
    assert str(tmp_path / "evolver.py") in (d / "config.toml").read_text()  # the config names what it used


def test_a_world_that_cannot_start_ends_the_run_with_one_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "seg.py").write_text(
        "import multiprocessing, os, signal\n"
        "from dse_cli.fitness import Driver\n"
        "if multiprocessing.parent_process() is not None:  # only inside the world processes\n"
        "    os.kill(os.getpid(), signal.SIGSEGV)\n"
        "class Seg(Driver):\n"
        "    pass\n")
    res = subprocess.run([DSE, "evolve", "--quiet", "--fitness-file", "seg.py", "--num-generations", "1",
                          "--num-population", "2", "--time-eval", "1", "--run-dir", "r"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    assert "died 3 times while starting" in res.stderr and "Traceback" not in res.stderr


CRASHER = ("import os, signal\n"
           "from dse_cli.fitness import Driver\n"
           "class Crash(Driver):\n"
           "    def fitness_updater(self):\n"
           "        super().fitness_updater()\n"
           "        if abs(self.time_s - 0.5) < 1e-9 and int(self.pose[1] * 1e6) % 20 == 0:\n"
           "            os.kill(os.getpid(), signal.SIGKILL)  # some evaluations kill their world\n")


def test_a_crashing_evaluation_fails_alone_whatever_num_bots(tmp_path):
    (tmp_path / "crash.py").write_text(CRASHER)
    # one evaluation in 20 kills its world (two in evolution, each twice; one in the post-evaluation, on 1
    # fresh seed per entry): 5 world starts in a and 8 in b, each a process start, instead of ~20 per run
    flags = {"file_fitness": str(tmp_path / "crash.py"), "num_generations": 1, "max_attempts": 2, "num_post_eval": 1}
    a = evolve_in_process(tmp_path / "a", num_bots=1, **flags)
    b = evolve_in_process(tmp_path / "b", num_bots=4, num_worlds=2, **flags)
    assert results_of(a, TIMING + FAULT_COUNTERS) == results_of(b, TIMING + FAULT_COUNTERS)
    rows = list(csv.DictReader((a / "stats.csv").open()))
    assert 0 < sum(int(r["failures"]) for r in rows) < sum(int(r["evaluations"]) for r in rows)


def test_resume_from_another_directory_uses_the_same_plugins(tmp_path, monkeypatch):
    import shutil

    from dse_cli.resources import template

    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    shutil.copy(template("evolver.py"), work / "evolver.py")
    ref = evolve_in_process(work / "ref", num_generations=3)
    proc = start_cli(work / "run", "--no-report", num_generations=3)
    proc.wait(120)
    # extend the run from another working directory: the recorded plug-in path is used
    cfgtext = (work / "run" / "config.toml").read_text()
    assert str(work / "evolver.py") in cfgtext  # the plug-in found in the working directory is recorded
    monkeypatch.chdir(tmp_path)
    res = subprocess.run([DSE, "evolve", "--quiet", "--no-report", "--resume", str(work / "run"),
                          "--num-generations", "4"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert results_of(work / "run")[0][:4] == results_of(ref)[0]
    (work / "evolver.py").write_text((work / "evolver.py").read_text() + "\n# changed\n")
    res = subprocess.run([DSE, "evolve", "--quiet", "--resume", str(work / "run"), "--num-generations", "5"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "changed since the run began" in res.stderr


@pytest.mark.parametrize("damage", ["[]", '{"format": "dse-evolution-checkpoint", "version": 1}',
                                    "not json"])
def test_a_damaged_checkpoint_is_one_line(small_run, tmp_path, damage):
    d = copy_run(small_run, tmp_path)
    (d / "checkpoint.json").write_text(damage)
    res = CliRunner().invoke(app, ["evolve", "--quiet", "--resume", str(d), "--num-generations", "5"])
    assert res.exit_code == 2, res.output
    assert "checkpoint.json" in res.output and "Traceback" not in res.output


def test_a_run_directory_in_use_is_refused(small_run, tmp_path):
    import fcntl
    d = copy_run(small_run, tmp_path)
    with (d / ".lock").open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        res = CliRunner().invoke(app, ["evolve", "--quiet", "--resume", str(d), "--num-generations", "5"])
    assert res.exit_code == 2 and "in use by another dse evolve" in res.output


def test_hall_of_fame_ages_match_the_stats(small_run):
    rows, hof = results_of(small_run)
    best = {e["uid"]: e for e in json.loads(hof)["individuals"]}
    last = rows[-1]
    assert int(last["best_uid"]) in best, (last, sorted(best))  # seed 42: the last best is in the hall of fame
    assert best[int(last["best_uid"])]["age"] == int(last["best_age"])


SUBREAPER = """
import subprocess, sys, time
from dse_cli import proctree
assert proctree.become_subreaper()
res = subprocess.run(sys.argv[1:], capture_output=True, text=True)
time.sleep(0.2)
left = {pid: (state, open(f"/proc/{pid}/cmdline").read().replace("\\0", " ")[:80])
        for pid, (ppid, _, state) in proctree.table().items() if ppid == proctree.os.getpid()}
print(res.returncode, left)
"""


def test_evolve_leaves_no_process_behind_defunct_or_alive(tmp_path):
    """Run as `make evolve` runs it, under a subreaper (as init is for make): once dse has exited, no
    process of it is left for the subreaper, not even multiprocessing's resource tracker as a zombie."""
    res = subprocess.run([sys.executable, "-c", SUBREAPER, DSE, "evolve", "--quiet", "--no-report", "--run-dir",
                          str(tmp_path / "run"), "--num-worlds", "2", "--num-bots", "2", "--num-population", "4",
                          "--num-generations", "1", "--time-eval", "1", "--seed", "1"],
                         capture_output=True, text=True, timeout=600)
    assert res.stdout.strip() == "0 {}", res.stdout + res.stderr

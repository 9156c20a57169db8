"""What ends a run early, and how: whole generations failing, unwritable places, a full disk,
Ctrl-C at start-up, and resumes that must be refused."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import (
    DSE,
    SMALL,
    copy_run,
    events,
    evolve_in_process,
    flags,
    generations_done,
    results_of,
    start_cli,
    wait_for,
)
from typer.testing import CliRunner

from dse_cli import storage
from dse_cli.cli import app
from dse_cli.study import runrepeat

pytestmark = pytest.mark.sim

ALWAYS_FAILS = ("from dse_cli.fitness import Driver\n"
                "class Broken(Driver):\n"
                "    def fitness_updater(self):\n"
                "        raise ValueError('the sensor table is missing')\n")


def one_line(res) -> str:
    """The command's error output, which must be one line without a traceback."""
    text = res.stderr if hasattr(res, "stderr") and isinstance(res.stderr, str) else res.output
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert "Traceback" not in text, text
    assert len([ln for ln in lines if ln.startswith("error:") or ln.startswith("interrupted")]) == 1, text
    return text


# --- item 1: whole generations that fail


def test_a_run_whose_every_evaluation_fails_stops_with_exit_1_and_can_be_resumed(tmp_path):
    (tmp_path / "broken.py").write_text(ALWAYS_FAILS)
    d = tmp_path / "run"
    args = [DSE, "evolve", "--quiet", "--no-report", "--run-dir", str(d), "--fitness-file", str(tmp_path / "broken.py"),
            "--num-population", "4", "--num-generations", "5", "--time-eval", "1", "--seed", "3"]
    res = subprocess.run(args, capture_output=True, text=True, timeout=180)
    assert res.returncode == 1, res.stderr
    text = one_line(res)
    assert "every evaluation failed in 1 generation(s)" in text and "the sensor table is missing" in text
    assert f"dse evolve --resume {d}" in text
    assert generations_done(d) == 1 and json.loads((d / "hall_of_fame.json").read_text())["individuals"] == []
    assert events(d)[-1]["reason"] == "failed generations"
    res = subprocess.run([DSE, "evolve", "--quiet", "--resume", str(d), "--max-failed-generations", "2"],
                         capture_output=True, text=True, timeout=180)
    assert res.returncode == 1 and "in 2 generation(s) in a row" in res.stderr, res.stderr
    assert generations_done(d) == 2  # it went on from the checkpoint, one more generation


def test_max_failed_generations_0_runs_to_the_end(tmp_path):
    (tmp_path / "broken.py").write_text(ALWAYS_FAILS)
    d = evolve_in_process(tmp_path / "run", file_fitness=str(tmp_path / "broken.py"), num_generations=2,
                          num_population=4, time_eval=1.0, max_failed_generations=0)
    assert generations_done(d) == 3


def test_runrepeat_reports_a_failed_run_as_failed(tmp_path):
    (tmp_path / "broken.py").write_text(ALWAYS_FAILS)
    cmd = [DSE, "evolve", "--quiet", "--no-report", "--run-dir", str(tmp_path / "run"), "--fitness-file",
           str(tmp_path / "broken.py"), "--num-population", "4", "--time-eval", "1", "--seed", "1"]
    rr = tmp_path / "rr.toml"
    rr.write_text("[parameters]\ntime_poll_procs = 0.05\ntime_sleep_runs = 0.05\n"
                  f"[[runs]]\ncmds = [{json.dumps(cmd)}]\n")
    spec = runrepeat.load(rr)
    [entry] = runrepeat.run_all(spec, runrepeat.expand(spec), tmp_path / "logs", echo=lambda s: None)
    assert entry["status"] == "failed" and entry["exit_codes"] == [1]


# --- item 3: places that cannot be written


def test_unwritable_places_are_one_line_and_exit_2(small_run, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    under = tmp_path / "afile" / "sub"
    hof = str(small_run / "hall_of_fame.json")
    r = CliRunner()
    cases = [(["init", str(under)], "afile"),
             (["plot-fsm", str(small_run), "-o", str(under / "g.dot")], "g.dot"),
             (["plot-stats", str(small_run), "-o", str(under / "s.png")], "s.png"),
             (["evolve", "--quiet", "--run-dir", str(tmp_path / "afile")], "is a file"),
             (["evolve", "--quiet", "--run-dir", str(under / "run"), "--num-generations", "0",
               "--num-population", "2", "--time-eval", "0.5"], "afile"),
             (["test-eval", hof, "--time-eval", "0.5", "--seed", "1", "--trace", str(under / "t.csv")], "t.csv"),
             (["test-eval", hof, "--time-eval", "0.5", "--seed", "1", "--plot", str(under / "p.png")], "p.png"),
             (["plot-behaviour", str(small_run), "--time-eval", "0.5", "-o", str(under / "b.png")], "b.png")]
    for args, names in cases:
        res = r.invoke(app, args)
        assert res.exit_code == 2, (args, res.output)
        assert names in one_line(res) and "error:" in res.output, (args, res.output)
    assert (tmp_path / "afile").read_text() == "x"


def test_a_full_disk_mid_run_is_one_line_and_the_run_resumes(small_run, tmp_path, monkeypatch):
    d = tmp_path / "run"
    real = storage._write
    writes = {"n": 0}

    def full(path: Path, data: bytes, *rest) -> None:
        if path.name == "stats.csv":
            writes["n"] += 1
            if writes["n"] == 3:  # the outputs of generation 2
                raise OSError(errno.ENOSPC, "No space left on device")
        real(path, data, *rest)

    monkeypatch.setattr(storage, "_write", full)
    res = CliRunner().invoke(app, ["evolve", "--quiet", "--run-dir", str(d), *flags(SMALL)])
    assert res.exit_code == 2, res.output
    text = one_line(res)
    assert "stats.csv" in text and "No space left on device" in text and f"--resume {d}" in text
    assert "checkpoint.json of generation 1 is intact" in text and generations_done(d) == 2
    monkeypatch.setattr(storage, "_write", real)
    res = CliRunner().invoke(app, ["evolve", "--quiet", "--no-report", "--resume", str(d)])
    assert res.exit_code == 0, res.output
    assert results_of(d) == results_of(small_run)


def test_a_real_full_filesystem(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mnt)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        d = mnt / "run"
        res = subprocess.run([DSE, "evolve", "--quiet", "--no-report", "--run-dir", str(d), *flags(SMALL),
                              "--num-generations", "40", "--size-hall-of-fame", "30"],
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 2, res.stderr
        text = one_line(res)
        assert "No space left on device" in text and f"--resume {d}" in text
        done = generations_done(d)
        assert done >= 1  # the last checkpoint is whole
        rows = (d / "stats.csv").read_text().splitlines()
        assert len(rows) - 1 in (done, done + 1)
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


# --- item 4: Ctrl-C at start-up, resume summary


def test_ctrl_c_at_any_moment_of_start_up_is_one_line_and_the_run_resumes(small_run, tmp_path):
    for i, delay in enumerate([0.0, 0.3, 0.6, 1.0]):
        d = tmp_path / f"run{i}"
        proc = subprocess.Popen([DSE, "evolve", "--quiet", "--no-report", "--run-dir", str(d), *flags(SMALL),
                                 "--num-worlds", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
        time.sleep(delay)
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal sends it: to every process of the group
        _, err = proc.communicate(timeout=60)
        if proc.returncode == 1 and err.startswith(("Fatal Python error: init_", "Fatal Python error: pyinit_")):
            continue  # it came while the interpreter itself started (its standard streams, its site import:
            # CPython ends with "Fatal Python error: init_sys_streams" and the like), before any of dse ran
        # (-SIGINT: it came before Python set up its handler, and ended the process silently)
        assert proc.returncode in (0, 130, -signal.SIGINT), err
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    # stopped while its worlds start, before the first checkpoint (a few times: the moment varies). The
    # worlds are held in their start-up for as long as HOLD exists (a fitness plug-in that is the built-in
    # gate fitness, waiting at import in a world process only), so that the signal comes before the first
    # generation however slowly this test is scheduled (a loaded machine finished the small run first)
    hold = tmp_path / "HOLD"
    hold.write_text("")
    plugin = tmp_path / "held.py"
    plugin.write_text("import multiprocessing, os, time\nfrom dse_cli.fitness import Gate\n"
                      "while multiprocessing.parent_process() is not None and os.path.exists(%r):\n"
                      "    time.sleep(0.02)\n\n\nclass Held(Gate):\n    pass\n" % str(hold))
    for i in range(3):
        d = tmp_path / f"early{i}"
        proc = start_cli(d, "--no-report", num_worlds=2, file_fitness=str(plugin))
        assert wait_for(lambda d=d: any(e["event"] == "start" for e in events(d)))
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130 and "Traceback" not in err, err
        assert err.strip() == f"interrupted before its first generation; continue with: dse evolve --resume {d}", err
    # ... and it resumes (its worlds let go: the same results as the built-in fitness's run)
    hold.unlink()
    res = subprocess.run([DSE, "evolve", "--quiet", "--no-report", "--resume", str(d)], capture_output=True,
                         text=True, timeout=180)
    assert res.returncode == 0, res.stderr
    assert results_of(d) == results_of(small_run)


def test_resume_summary_counts_the_generations_of_this_time(small_run, tmp_path):
    d = copy_run(small_run, tmp_path)
    res = CliRunner().invoke(app, ["evolve", "--no-report", "--resume", str(d), "--num-generations", "5"])
    assert res.exit_code == 0, res.output
    assert "6 (2 this time" in res.output


def test_a_run_of_dse_0_6_resumes_while_the_new_key_keeps_its_default(small_run, tmp_path):
    """dse 0.6 hashed a config without dist_niche (new in 0.7), and wrote no dist_niche into config.toml."""
    from dse_cli import config as cfgmod
    from dse_cli.run import evolve as runmod

    d = copy_run(small_run, tmp_path)
    text = (d / "config.toml").read_text()
    assert "dist_niche = 1.0\n" in text
    state = json.loads((d / "checkpoint.json").read_text())
    state["config_sha256"] = runmod.config_hash(cfgmod.from_mapping(cfgmod.read_toml(d / "config.toml"), "run"),
                                                ("dist_niche",))
    state["sha256"] = runmod.content_hash(state)
    (d / "checkpoint.json").write_text(json.dumps(state))

    def resume() -> object:
        return CliRunner().invoke(app, ["evolve", "--quiet", "--no-report", "--resume", str(d), "--num-generations",
                                        "5"])

    (d / "config.toml").write_text(text.replace("dist_niche = 1.0\n", "dist_niche = 2.0\n"))
    res = resume()
    assert res.exit_code == 2 and "config.toml was edited" in one_line(res)  # not the run 0.6 began
    (d / "config.toml").write_text(text.replace("dist_niche = 1.0\n", ""))
    res = resume()
    assert res.exit_code == 0, res.output
    assert generations_done(d) == 6


# --- resumes that must be refused


def test_resume_refuses_what_it_should(small_run, tmp_path):
    r = CliRunner()

    def refused(d: Path, *args: str) -> str:
        res = r.invoke(app, ["evolve", "--quiet", "--resume", str(d), *args])
        assert res.exit_code == 2, res.output
        return one_line(res)

    d = copy_run(small_run, tmp_path)
    state = json.loads((d / "checkpoint.json").read_text())
    (d / "checkpoint.json").write_text(json.dumps({**state, "generation": -5}))
    assert "generation -5 is impossible" in refused(d)
    (d / "checkpoint.json").write_text(json.dumps({**state, "seed": 43}))
    assert "seed 43 differs from seed 42" in refused(d)
    edited = json.loads(json.dumps(state))
    edited["rows"][0]["fitness_max"] = 1e6
    (d / "checkpoint.json").write_text(json.dumps(edited))
    assert "was changed since dse wrote it" in refused(d)
    (d / "checkpoint.json").write_text(json.dumps(state))
    cfg = (d / "config.toml").read_text()
    (d / "config.toml").write_text(cfg.replace("num_population = 6", "num_population = 12"))
    assert "config.toml was edited" in refused(d)
    (d / "config.toml").write_text(cfg.replace("seed = 42", "seed = 43"))
    assert "differs from seed 43" in refused(d)
    (d / "config.toml").write_text(cfg)
    assert "drop --run-dir" in refused(d, "--run-dir", str(tmp_path / "other"))
    (tmp_path / "other.toml").write_text("num_population = 8\n")
    assert "drop --config" in refused(d, "--config", str(tmp_path / "other.toml"))
    res = r.invoke(app, ["evolve", "--quiet", "--no-report", "--resume", str(d), "--num-generations", "4"])
    assert res.exit_code == 0, res.output  # untouched, it resumes


def test_time_eval_and_time_limit_that_disagree_are_refused():
    from dse_cli.resources import template

    res = CliRunner().invoke(app, ["test-eval", str(template("example_genome.json")), "--time-eval", "1",
                                   "--time-limit", "5"])
    assert res.exit_code == 2 and "give one of them" in one_line(res)


# --- a run directory removed while the run writes to it


def test_a_run_directory_removed_mid_run_stops_the_run_and_is_not_made_again(tmp_path):
    d = tmp_path / "run"
    proc = start_cli(d, "--no-report", num_generations=200, num_worlds=1)
    try:
        assert wait_for(lambda: generations_done(d) >= 1, timeout=600), "no generation was written"
        while d.exists():  # a file the run makes meanwhile can make one rmtree fail: again, until it is gone
            shutil.rmtree(d, ignore_errors=True)
        _, err = proc.communicate(timeout=600)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 2, err
    text = one_line(subprocess.CompletedProcess([], proc.returncode, "", err))
    assert f"{d} was removed" in text and "start a new run" in text, text
    assert not d.exists(), sorted(p.name for p in d.iterdir())

"""Files that are not what they should be: FIFOs, devices, huge, badly encoded or deeply nested, and a
runs/latest that points elsewhere. Each is one line and exit 2, never a hang or a traceback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli import reading
from dse_cli.errors import DseError

DSE = str(Path(sys.executable).parent / "dse")
HANG_S = 60  # a reader that blocks on a FIFO never returns; every command here answers in a few seconds


def dse(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    try:
        return subprocess.run([DSE, *args], capture_output=True, text=True, timeout=HANG_S, cwd=cwd,
                              stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        pytest.fail(f"dse {' '.join(args)} hung (no answer in {HANG_S} s)")


def one_line_exit_2(res: subprocess.CompletedProcess, *needles: str) -> str:
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert res.returncode == 2 and "Traceback" not in res.stderr and len(errors) == 1, res.stderr
    for n in needles:
        assert n in errors[0], errors[0]
    return errors[0]


def fake_run(d: Path, individuals: list | None = None) -> Path:
    """A run directory as far as the readers before any world go: its config.toml and hall of fame."""
    d.mkdir(parents=True)
    (d / "config.toml").write_text(cfgmod.to_toml(cfgmod.DEFAULTS.replace(seed=3)))
    (d / "hall_of_fame.json").write_text(json.dumps({"individuals": individuals or []}))
    return d


def fifo(path: Path) -> Path:
    path.unlink(missing_ok=True)
    os.mkfifo(path)
    return path


# --- the reader itself ---------------------------------------------------------------------------------
def test_a_fifo_a_device_and_a_folder_are_refused_at_once(tmp_path):
    with pytest.raises(DseError, match="is a FIFO"):
        reading.read_bytes(fifo(tmp_path / "f"), "checkpoint")
    (tmp_path / "z").symlink_to("/dev/zero")
    with pytest.raises(DseError, match="is a character device, not a regular file"):
        reading.read_json(tmp_path / "z", "checkpoint")
    with pytest.raises(DseError, match="is a directory"):
        reading.read_text(tmp_path)
    with pytest.raises(DseError, match="nothere: file not found"):
        reading.read_text(tmp_path / "nothere")


def test_the_size_limit_holds_while_reading(tmp_path):
    big = tmp_path / "big.json"
    with big.open("wb") as fh:
        fh.truncate(5 * reading.MB + 1)  # sparse: costs no disk
    with pytest.raises(DseError, match=r"over the 5 MB limit \(checkpoint\)"):
        reading.read_json(big, "checkpoint", limit=5 * reading.MB)


def test_bad_utf8_and_deep_nesting_are_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b'name = "\xff"\n')
    with pytest.raises(DseError, match=r"bad.toml: not UTF-8 text \(bad byte at offset 8\)"):
        reading.read_toml(bad)
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 70 + "]" * 70)  # parses (under the recursion limit), but no dse file nests so
    with pytest.raises(DseError, match="nested too deeply"):
        reading.read_json(deep)
    deeper = tmp_path / "deeper.json"
    deeper.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DseError, match="nested too deeply"):
        reading.read_json(deeper)
    toml = tmp_path / "deep.toml"
    toml.write_text("a = " + "[" * 70 + "]" * 70 + "\n")
    with pytest.raises(DseError, match="nested too deeply"):
        reading.read_toml(toml)


# --- the commands --------------------------------------------------------------------------------------
def test_resume_with_a_fifo_or_dev_zero_for_checkpoint(tmp_path):
    run = fake_run(tmp_path / "run")
    fifo(run / "checkpoint.json")
    one_line_exit_2(dse("evolve", "--resume", str(run)), "checkpoint.json: is a FIFO", "cannot be resumed")
    (run / "checkpoint.json").unlink()
    (run / "checkpoint.json").symlink_to("/dev/zero")
    one_line_exit_2(dse("evolve", "--resume", str(run)), "checkpoint.json: is a character device")


def test_resume_with_a_fifo_for_events_or_lock(tmp_path):
    run = fake_run(tmp_path / "run")
    fifo(run / ".lock")
    one_line_exit_2(dse("evolve", "--resume", str(run), "--num-generations", "0"), ".lock is not a regular file")
    (run / ".lock").unlink()
    fifo(run / "events.jsonl")
    one_line_exit_2(dse("evolve", "--resume", str(run), "--num-generations", "0"), "events.jsonl: is a FIFO")


def test_post_eval_with_a_fifo_for_its_files(tmp_path):
    run = fake_run(tmp_path / "run")
    fifo(run / "post_eval.json")
    one_line_exit_2(dse("post-eval", str(run)), "post_eval.json: is a FIFO", "delete it")
    (run / "post_eval.json").unlink()
    fifo(run / "hall_of_fame.json")
    one_line_exit_2(dse("post-eval", str(run)), "hall_of_fame.json: is a FIFO")
    (run / "hall_of_fame.json").unlink()
    (run / "hall_of_fame.json").write_text(json.dumps({"individuals": []}))
    one_line_exit_2(dse("post-eval", str(run), "--targets", str(fifo(tmp_path / "eval_targets.json"))),
                    "eval_targets.json: is a FIFO")


def test_a_fifo_for_the_study_file_the_config_or_a_genome(tmp_path):
    one_line_exit_2(dse("study", str(fifo(tmp_path / "study.toml")), "--dry-run"), "study.toml: is a FIFO")
    one_line_exit_2(dse("evolve", "--config", str(fifo(tmp_path / "config.toml")), "--dry-run"),
                    "config.toml: is a FIFO")
    one_line_exit_2(dse("test-eval", str(fifo(tmp_path / "genome.json")), "--time-eval", "1"), "genome.json: is a FIFO")


def test_dse_runs_lists_the_others_when_one_run_is_damaged(tmp_path):
    runs = tmp_path / "runs"
    good = fake_run(runs / "good")
    (good / "events.jsonl").write_text(json.dumps({"time": "2026-01-01T00:00:00.000+00:00", "event": "start"}) + "\n")
    fake_run(runs / "bad_events")
    (runs / "bad_events" / "events.jsonl").write_bytes(b'{"time": "2026-01-02", "event": "start"}\n\xff\xfe\n')
    fake_run(runs / "bad_stats")
    (runs / "bad_stats" / "stats.csv").write_bytes(b"generation,fitness_max\n0,\xff\n")
    fake_run(runs / "fifo_events")
    fifo(runs / "fifo_events" / "events.jsonl")
    res = dse("runs", str(runs))
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    rows = {ln.split()[0]: ln for ln in res.stdout.splitlines()[1:] if ln.strip()}
    assert set(rows) == {"good", "bad_events", "bad_stats", "fifo_events"}, res.stdout
    assert "unreadable" not in rows["good"]
    for name in ("bad_events", "bad_stats", "fifo_events"):
        assert rows[name].rstrip().endswith("unreadable"), res.stdout
    warnings = res.stderr.splitlines()
    assert len(warnings) == 3 and all(w.startswith("warning: ") for w in warnings), res.stderr
    assert any("bad_stats/stats.csv: not UTF-8 text" in w for w in warnings)
    assert any("fifo_events/events.jsonl: is a FIFO" in w for w in warnings)


def test_runs_latest_pointing_outside_runs_is_not_followed(tmp_path):
    outside = fake_run(tmp_path / "elsewhere")
    (tmp_path / "work" / "runs").mkdir(parents=True)
    (tmp_path / "work" / "runs" / "latest").symlink_to(outside)
    before = sorted(p.name for p in outside.iterdir())
    res = dse("post-eval", cwd=tmp_path / "work")
    line = one_line_exit_2(res, "outside runs/", "not followed")
    assert str(outside) in line
    assert sorted(p.name for p in outside.iterdir()) == before  # nothing written there
    mine = fake_run(tmp_path / "work" / "runs" / "mine")
    res = dse("post-eval", cwd=tmp_path / "work")
    assert res.returncode == 0, res.stderr
    assert "using the newest run runs/mine" in res.stdout and "not followed" in res.stdout
    assert (mine / "post_eval.csv").is_file() and sorted(p.name for p in outside.iterdir()) == before


def test_pictures_and_the_report_of_a_run_with_a_fifo_for_its_hall_of_fame(tmp_path):
    """The picture commands and the report read the run's files under the same discipline."""
    run = fake_run(tmp_path / "run")
    (run / "stats.csv").write_text("generation\n")
    fifo(run / "hall_of_fame.json")
    one_line_exit_2(dse("report", str(run)), "hall_of_fame.json")
    one_line_exit_2(dse("plot-front", str(run)), "hall_of_fame.json: is a FIFO")

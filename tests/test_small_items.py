"""The smaller findings of issue 26 (7): what `dse runs`, `--help`, the summaries and the readers say."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.cli import app
from dse_cli.errors import DseError

ROOT = Path(__file__).resolve().parent.parent
DSE = str(Path(sys.executable).parent / "dse")


def _stopped_run(root: Path, name: str, events: list[dict[str, object]]) -> Path:
    """The files a run that stopped before its first generation leaves: config.toml and events.jsonl."""
    run = root / name
    run.mkdir(parents=True)
    (run / "config.toml").write_text(cfgmod.to_toml(cfgmod.DEFAULTS.replace(seed=3)))
    (run / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    return run


def test_runs_lists_a_run_stopped_before_its_first_checkpoint_as_interrupted(in_tmp: Path) -> None:
    start = {"event": "start", "time": "2026-12-12T05:28:56Z"}
    _stopped_run(in_tmp / "runs", "a-ctrl-c", [start, {"event": "stop", "generation": 0, "reason": "interrupted"}])
    _stopped_run(in_tmp / "runs", "b-killed", [{**start, "time": "2026-12-12T05:29:56Z"}])
    res = CliRunner().invoke(app, ["runs"])
    assert res.exit_code == 0, res.output
    rows = {line.split()[0]: line.split()[-1] for line in res.output.splitlines()[1:]}
    assert rows == {"a-ctrl-c": "interrupted", "b-killed": "interrupted"}, res.output


def test_runs_table_into_a_pipe_is_not_padded(in_tmp: Path) -> None:
    finished = _stopped_run(in_tmp / "runs", "a-run-with-a-long-name", [{"event": "start",
                                                                        "time": "2026-12-12T05:28:56Z"}])
    (finished / "config.toml").write_text(cfgmod.to_toml(cfgmod.DEFAULTS.replace(seed=3, num_generations=1)))
    (finished / "stats.csv").write_text("generation\n0\n1\n")  # every planned generation: "finished"
    _stopped_run(in_tmp / "runs", "b", [{"event": "start", "time": "2026-12-12T05:29:56Z"},
                                       {"event": "stop", "generation": 0, "reason": "disk full"}])
    res = subprocess.run([DSE, "runs"], cwd=in_tmp, capture_output=True, text=True)
    assert res.returncode == 0 and len(res.stdout.splitlines()) == 3, res.stdout
    assert all(line == line.rstrip() for line in res.stdout.splitlines()), res.stdout.replace(" ", "·")


def test_runs_of_a_folder_that_is_not_there_is_one_line_and_exit_2(in_tmp: Path) -> None:
    res = subprocess.run([DSE, "runs", str(in_tmp / "nonexistent")], cwd=in_tmp, capture_output=True, text=True)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.strip().splitlines() == [f"error: {in_tmp / 'nonexistent'}: no such folder of runs (give the "
                                               "folder dse evolve writes runs into, e.g. runs)"]
    # no runs yet in the default folder is not a mistake
    assert subprocess.run([DSE, "runs"], cwd=in_tmp, capture_output=True, text=True).returncode == 0


def test_evolve_help_agrees_with_the_code() -> None:
    res = subprocess.run([DSE, "evolve", "--help"], capture_output=True, text=True)
    lines: dict[str, str] = {}  # each option's help, its wrapped lines joined
    for line in res.stdout.splitlines():
        if line.startswith("  --"):
            name = line.split()[0]
            lines[name] = line
        elif line.startswith("   ") and lines:
            lines[name] += " " + line.strip()
    lines = {k: " ".join(v.split()) for k, v in lines.items()}
    assert "TIMEOUT" in lines["--max-attempts"] and "CRASH" in lines["--max-attempts"]
    assert "counts as FAIL" not in lines["--max-attempts"]
    assert "[default: unset]" in lines["--min-evals-hall-of-fame"]
    assert "the template's" not in lines["--min-evals-hall-of-fame"].split("[default:")[1]
    assert "[fitness units]" in lines["--val-gate-bonus"]
    assert "[default: False]" not in res.stdout and "[default: True]" not in res.stdout
    assert "[default: off]" in lines["--strict"] and "[default: on]" in lines["--noise"]


def test_a_damaged_stats_row_is_named_not_dropped(tmp_path: Path) -> None:
    from dse_cli.pictures.plots import load_stats

    path = tmp_path / "stats.csv"
    path.write_text("generation,fitness_max,fitness_mean,fitness_std\n0,1.0,0.5,nan\n1,2.0\n2,3.0,1.0,0.5\n")
    with pytest.raises(DseError) as exc:
        load_stats(path)
    assert str(exc.value) == (f"{path}: line 3: column fitness_mean holds '', not a number; repair or delete "
                              "that row")
    path.write_text("generation,fitness_max,fitness_mean,fitness_std\n0,1.0,0.5,nan\n1,x,1.0,0.5\n")
    with pytest.raises(DseError, match="line 3: column fitness_max holds 'x'"):
        load_stats(path)
    path.write_text("generation,fitness_max,fitness_mean,fitness_std\n0,1.0,0.5,nan\n1,2.0,1.0,0.5\n")
    assert list(load_stats(path)["fitness_max"]) == [1.0, 2.0]  # a written nan is a value


def test_license_is_an_spdx_string() -> None:
    """setuptools >= 77 warns (three times per install) about the license table form."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["project"]["license"] == "MIT"
    assert "setuptools>=77" in project["build-system"]["requires"]
    assert any(r.startswith("mkdocs") for r in project["project"]["optional-dependencies"]["test"])


@pytest.mark.slow
def test_building_the_package_prints_no_setuptools_warning(tmp_path: Path) -> None:
    src = tmp_path / "src"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(src)], check=True)
    subprocess.run(["cp", "pyproject.toml", str(src)], cwd=ROOT, check=True)  # the working tree's
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path / "w"), str(src)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "Warning" not in res.stderr and "deprecated" not in res.stderr, res.stderr


@pytest.mark.ros2
def test_dds_writes_no_cyclonedds_log_into_the_working_directory(tmp_path: Path) -> None:
    pytest.importorskip("cyclonedds")
    code = ("from dse_cli.ros2.transport import Node\n"
            "n = Node(201)\nprint('up')\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert res.stdout.strip() == "up", res.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.sim
def test_one_sample_has_no_std(in_tmp: Path) -> None:
    res = CliRunner().invoke(app, ["test-eval", str(ROOT / "templates/example_genome.json"), "--time-eval", "2",
                                   "--seed", "1", "--repeats", "1"])
    assert res.exit_code == 0, res.output
    last = res.output.strip().splitlines()[-1]
    assert last.startswith("fitness mean ± std: ") and "± n/a (1 sample) (n=1, run seed 1)" in last, last


@pytest.mark.sim
def test_an_interrupted_post_eval_says_how_to_continue(tmp_path: Path) -> None:
    done = subprocess.run([DSE, "evolve", "--num-worlds", "1", "--num-bots", "2", "--num-population", "4",
                           "--num-generations", "1", "--time-eval", "2", "--num-post-eval", "1", "--no-report",
                           "--seed", "5", "--run-dir", "r", "--quiet"], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    post = tmp_path / "r" / "post_eval.json"
    before = post.read_bytes()
    proc = subprocess.Popen([DSE, "post-eval", "r", "--seed", "11", "--repeats", "5000"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while post.read_bytes() == before:  # the event: its first results are on disk, so it is evaluating
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1] == ("post-eval interrupted; continue with: dse post-eval r --repeats 5000 "
                                            "--seed 11")


def _first_verdict(watchdog_s: float, periods: tuple[float, float], ends: tuple[float, float],
                   cycle_s: float = 0.1) -> tuple[str, float]:
    """The ros2 target's watchdog run on a robot whose scan and odometry come every periods[i] s until ends[i]
    (the first messages at 0, checks every cycle_s from cycle_s/3 on): its first verdict and when."""
    from types import SimpleNamespace

    from dse_cli.ros2 import target

    link = SimpleNamespace(target=SimpleNamespace(watchdog_s=watchdog_s), scan=SimpleNamespace(ros_topic="/b/scan"),
                           odom=SimpleNamespace(ros_topic="/b/odom"))
    now = cycle_s / 3
    while now < 30:
        last = [min(now, end) // period * period for period, end in zip(periods, ends)]
        if said := target._silence(link, now - last[0], now - last[1]):
            return said.split(":")[0], now
        now += cycle_s
    return "", now


@pytest.mark.parametrize("odom_end", [4.7, 4.75, 4.9, 4.95, 5.0, 5.05, 5.1, 5.18])
def test_a_robot_that_stopped_is_robot_silent_whichever_message_came_last(odom_end) -> None:
    """A robot killed at ~5 s, its last scan (5 Hz) and its last odometry (30 Hz) in either order: `robot silent`
    however they fall (before, `lidar silent` when the scan crossed watchdog_s a check before the odometry)."""
    pytest.importorskip("cyclonedds")
    said, when = _first_verdict(1.0, (0.2, 1 / 30), (5.0, odom_end))
    assert said == "robot silent" and when < 5.0 + 1.0 + 0.5 + 0.1, (said, when)


@pytest.mark.parametrize("watchdog_s", [0.3, 0.5, 1.0])
def test_a_robot_with_one_stream_stopped_is_named_by_that_stream(watchdog_s) -> None:
    """Only its lidar stops (or only its odometry): `lidar silent` (`odometry silent`), also with a watchdog
    not far above the other stream's period (a 5 Hz scan under a 0.3 s watchdog)."""
    pytest.importorskip("cyclonedds")
    assert _first_verdict(watchdog_s, (0.2, 1 / 30), (5.0, 99.0))[0] == "lidar silent"
    assert _first_verdict(watchdog_s, (0.2, 1 / 30), (99.0, 5.0))[0] == "odometry silent"
    assert _first_verdict(watchdog_s, (0.2, 1 / 30), (99.0, 99.0))[0] == ""

"""runrepeat: rr.toml loading, the golden expansion, and real short-lived processes."""

from __future__ import annotations

import _thread
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from dse_cli import proctree
from dse_cli.errors import ConfigError
from dse_cli.resources import template
from dse_cli.study import runrepeat

PY = sys.executable
FAST = "time_poll_procs = 0.05\ntime_sleep_runs = 0.05\ntime_wait_cmd = 0.05\ntime_wait_kill = 0.2\n"


def toml_str(s: str) -> str:
    return json.dumps(s)  # a JSON string is a valid TOML basic string


def cmd(code: str) -> str:
    return f"[{toml_str(PY)}, \"-c\", {toml_str(code)}]"


def write_rr(tmp_path: Path, runs: str, params: str = FAST) -> Path:
    path = tmp_path / "rr.toml"
    path.write_text(f"[parameters]\n{params}\n{runs}")
    return path


def go(path: Path, **kw) -> list[dict]:
    spec = runrepeat.load(path)
    return runrepeat.run_all(spec, runrepeat.expand(spec), path.parent / "logs", echo=lambda s: None, **kw)


def alive(pid: int) -> bool:
    """The process exists and is not a zombie (PID 1 of a container may never reap orphans)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def wait_for(path: Path, timeout: float = 120.0) -> str:
    """The text of `path` once written; the bound is generous (a busy machine starts Python slowly) and
    costs nothing when the file comes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().strip():
            return path.read_text()
        time.sleep(0.02)
    raise AssertionError(f"{path} not written")


def sleeper(pidfile: Path, ignore_sigint: bool = False) -> str:
    """A command that spawns a sleeping grandchild, writes both pids to pidfile and sleeps 60 s."""
    return cmd("import os, signal, subprocess, sys, time\n"
               + ("signal.signal(signal.SIGINT, signal.SIG_IGN)\n" if ignore_sigint else "")
               + "g = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
               + f"open({str(pidfile)!r}, 'w').write(f'{{os.getpid()}} {{g.pid}}')\n"
               + "time.sleep(60)\n")


# --- expansion


GOLDEN = """
[parameters.wildcards]
input = { card = "[INPUT]" }
output = { card = "[OUT]" }
[[runs]]
cmds = [["dse", "evolve", "--quiet", "[OPTIONS]"],
        ["dse", "plot-stats", "[OUT]/stats.csv", "--args [OPTIONS]", "[VARIATION]"]]
variations = [
  [ { options = { world = "arena_gate", num_worlds = 2 } }, { options = { noise = false, time_eval = 0.5 } },
    { output = "out/a" } ],
  [ { options = { world = "arena_empty" } }, { options = { world = "arena_gate", enable_long_bool = true } },
    { output = 7 } ],
]
[[runs]]
cmds = [["echo", "[INPUT]", "x[INPUT]y"]]
variations = [[ { input = "in.json" } ]]
"""


def test_golden_expansion_dse_style(tmp_path):
    runs = runrepeat.expand(runrepeat.load(write_rr(tmp_path, GOLDEN)))
    assert [(r.index, r.name) for r in runs] == [
        (0, "run000_world-arena_gate_num_worlds-2"), (1, "run001_world-arena_gate_enable_long_bool-true"),
        (2, "run002_input-in.json")]
    assert runs[0].cmds == [
        ["dse", "evolve", "--quiet", "--world", "arena_gate", "--num-worlds", "2", "--no-noise", "--time-eval", "0.5"],
        ["dse", "plot-stats", "out/a/stats.csv", "--args --world arena_gate --num-worlds 2 --no-noise --time-eval 0.5",
         "[VARIATION]"]]
    assert runs[1].cmds == [
        ["dse", "evolve", "--quiet", "--world", "arena_gate", "--enable-long-bool"],
        ["dse", "plot-stats", "7/stats.csv", "--args --world arena_gate --enable-long-bool", "[VARIATION]"]]
    assert runs[2].cmds == [["echo", "in.json", "xin.jsony"]]


def test_golden_expansion_ros_style(tmp_path):
    path = write_rr(tmp_path, """
[parameters.wildcards]
options = { card = "[OPTIONS]", pre = "", op = ":=", post = "" }
[[runs]]
cmds = [["ros2", "launch", "driving_swarm_evolution", "multi_bots.launch.py", "num_worlds:=2", "[OPTIONS]"],
        ["sh", "-c", "run [OPTIONS]"]]
variations = [[ { options = { file_world = "arena_gate.world" } },
                { options = { num_population = 60, noise = true } } ],
              []]
""")
    runs = runrepeat.expand(runrepeat.load(path))
    assert runs[0].cmds == [
        ["ros2", "launch", "driving_swarm_evolution", "multi_bots.launch.py", "num_worlds:=2",
         "file_world:=arena_gate.world", "num_population:=60", "noise:=true"],
        ["sh", "-c", "run file_world:=arena_gate.world num_population:=60 noise:=true"]]
    assert runs[1].name == "run001"
    assert runs[1].cmds == [["ros2", "launch", "driving_swarm_evolution", "multi_bots.launch.py", "num_worlds:=2"],
                            ["sh", "-c", "run "]]


def test_shipped_template_expands_to_dse_commands():
    spec = runrepeat.load(template("rr.toml"))
    assert (spec.time_poll_procs, spec.time_sleep_runs, spec.time_wait_cmd, spec.time_wait_kill) == (5, 5, 5, 3)
    assert [(r.name, r.cmds) for r in runrepeat.expand(spec)] == [
        ("run000_world-arena_gate_num_population-60",
         [["dse", "evolve", "--quiet", "--world", "arena_gate", "--num-population", "60"]]),
        ("run001_world-arena_empty", [["dse", "evolve", "--quiet", "--world", "arena_empty"]]),
        *[(f"run{2 + 3 * i + k:03d}_fitness-{f}_seed-{k + 1}",
           [["dse", "evolve", "--quiet", "--world", "arena_gate", "--fitness", f, "--seed", str(k + 1)]])
          for i, f in enumerate(("gate", "driver")) for k in range(3)]]


def test_grid_is_the_cartesian_product_of_its_lists_times_the_variations(tmp_path):
    path = write_rr(tmp_path, """
[[runs]]
cmds = [["run", "[INPUT]", "[OPTIONS]"]]
variations = [[ { options = { world = "a" } } ], [ { options = { world = "b" } } ]]
grid = { options = { seed = [1, 2], noise = [false] }, input = ["x.json", "y.json"] }
""")
    runs = runrepeat.expand(runrepeat.load(path))
    assert [r.cmds[0] for r in runs] == [
        ["run", inp, "--world", w, "--seed", str(seed), "--no-noise"]
        for w in ("a", "b") for seed in (1, 2) for inp in ("x.json", "y.json")]
    assert runs[0].name == "run000_world-a_seed-1_noise-false_input-x.json"


BAD = [
    ('[parameters]\ntime_wait_cmd = -1\n[[runs]]\ncmds = [["a"]]', "parameters.time_wait_cmd: -1 must be >= 0"),
    ('[parameters]\ntime_poll_procs = 0\n[[runs]]\ncmds = [["a"]]', "parameters.time_poll_procs: 0 must be > 0"),
    ('[parameters]\ntime_wait_kil = 1\n[[runs]]\ncmds = [["a"]]', "unknown key 'time_wait_kil' (did you mean "
     "'time_wait_kill'?)"),
    ('[parameters]\ntime_wait_cmd = "5"\n[[runs]]\ncmds = [["a"]]', "parameters.time_wait_cmd: expected a number"),
    ('[parameters.wildcards]\noptions = { card = "[O]", opp = "=" }\n[[runs]]\ncmds = [["a"]]',
     "parameters.wildcards.options: unknown key 'opp' (did you mean 'op'?)"),
    ('[parameters.wildcards]\noptions = { card = 3 }\n[[runs]]\ncmds = [["a"]]', "parameters.wildcards.options.card: "
     "expected a string"),
    ('[[run]]\ncmds = [["a"]]', "unknown key 'run' (did you mean 'runs'?)"),
    ('[parameters]\n', "runs: missing"),
    ('[[runs]]\nvariations = [[]]', "runs[0].cmds: missing"),
    ('[[runs]]\ncmds = ["dse", "evolve"]', "runs[0].cmds[0]: expected a non-empty list of strings"),
    ('[[runs]]\ncmds = [["dse", 1]]', "runs[0].cmds[0]: expected a non-empty list of strings"),
    ('[[runs]]\ncmds = [["a"]]\ncmd = 1', "runs[0]: unknown key 'cmd' (did you mean 'cmds'?)"),
    ('[[runs]]\ncmds = [["a"]]\nvariations = [{ options = {} }]', "runs[0].variations[0]: expected a list of tables"),
    ('[[runs]]\ncmds = [["a"]]\nvariations = [[{ options = {} }], [{ options = { x = 1 } }, { options = 2 }]]',
     "runs[0].variations[1][1].options: expected a table"),
    ('[[runs]]\ncmds = [["a"]]\nvariations = [[{ option = { x = 1 } }]]',
     "runs[0].variations[0][0]: unknown key 'option' (did you mean 'options'?)"),
    ('[[runs]]\ncmds = [["a"]]\nvariations = [[{ options = { x = [1] } }]]',
     "runs[0].variations[0][0].options.x: expected a string, number or boolean"),
    ('[[runs]]\ncmds = [["a", "[INPUT]"]]\nvariations = [[{ input = { a = 1 } }]]',
     "runs[0].variations[0][0].input: expected a string or number"),
    ('[[runs]]\ncmds = [["a", "[INPUT]"]]\nvariations = [[{ options = { a = 1 } }]]',
     "runs[0].variations[0]: the commands use [INPUT] but no input is given"),
    ('[[runs]]\ncmds = [["a"]]\ngrid = { options = { seed = [] } }',
     "runs[0].grid.options.seed: expected a non-empty list of values to combine"),
    ('[[runs]]\ncmds = [["a"]]\ngrid = { option = { seed = [1] } }',
     "runs[0].grid: unknown key 'option' (did you mean 'options'?)"),
    ('[[runs]]\ncmds = [["a"]]\ngrid = { options = { seed = [[1]] } }',
     "runs[0].grid.options.seed: expected a string, number or boolean"),
    ('[[runs]]\ncmds = [["a"]]\ngrid = { options = [1] }', "runs[0].grid.options: expected a table"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_malformed_files_name_the_key(tmp_path, text, message):
    path = tmp_path / "rr.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        runrepeat.load(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value) and "\n" not in str(err.value)


def test_missing_and_invalid_toml(tmp_path):
    with pytest.raises(ConfigError, match="nothere.toml: file not found"):
        runrepeat.load(tmp_path / "nothere.toml")
    (tmp_path / "bad.toml").write_text("[[runs]\n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        runrepeat.load(tmp_path / "bad.toml")


# --- running


def test_commands_all_exit_0_logs_and_summary(tmp_path):
    first, last = cmd("print('first here')"), cmd("import sys; print('to err', file=sys.stderr); print('last here')")
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{first}, {last}]\n")
    [entry] = go(path)
    assert entry["status"] == "ok" and entry["exit_codes"] == [0, 0] and entry["error"] is None
    assert entry["name"] == "run000" and entry["cmds"][0][0] == PY
    assert entry["end"] >= entry["start"] and entry["duration"] >= 0.05
    logs = tmp_path / "logs"
    assert "first here" in (logs / "run000_cmd0.log").read_text()
    assert "to err" in (logs / "run000_cmd1.log").read_text() and "last here" in (logs / "run000_cmd1.log").read_text()
    assert json.loads((logs / "summary.json").read_text()) == [entry]


def test_summary_records_each_commands_run_directory(tmp_path):
    run = tmp_path / "printed_run"
    run.mkdir()
    (run / "config.toml").write_text("")
    given = f"[{toml_str(PY)}, \"-c\", \"pass\", \"--run-dir\", \"runs/given\"]"
    printed = cmd(f"print('evolving'); print({str(run)!r})")
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{given}, {printed}]\n[[runs]]\ncmds = [{cmd('print(1)')}]\n")
    first, second = go(path)
    assert first["run_dirs"] == ["runs/given", str(run)] and first["exit_codes"] == [0, 0]
    assert second["run_dirs"] == [None]
    assert json.loads((tmp_path / "logs" / "summary.json").read_text())[0]["run_dirs"] == first["run_dirs"]


@pytest.mark.parametrize("subreaper", [False, True], ids=["plain", "subreaper"])
def test_last_command_exit_kills_the_others_and_their_grandchildren(tmp_path, subreaper):
    pids = tmp_path / "pids"
    # the last command ends once the sleeper is set up (its pid file written); the sleeper gets 30 s to end
    # on SIGINT, so its exit code is SIGINT's even on a busy machine (a slow Python takes more than FAST's 0.2)
    last = cmd("import os, time\nwhile not os.path.exists(%r): time.sleep(0.02)\ntime.sleep(0.2)" % str(pids))
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{sleeper(pids)}, {last}]\n",
                    FAST.replace("time_wait_kill = 0.2", "time_wait_kill = 30"))
    # as dse runrepeat is: the grandchild, orphaned when the sleeper ends, is re-parented to us and must be
    # reaped while we wait, or its zombie keeps the sleeper's group alive to the 30-s deadline
    assert not subreaper or proctree.become_subreaper()
    t0 = time.monotonic()
    [entry] = go(path)
    assert time.monotonic() - t0 < 30  # ended when the group did: not the deadline, not the sleeper's 60 s
    child, grandchild = map(int, pids.read_text().split())
    assert not alive(child) and not alive(grandchild)
    assert entry["status"] == "ok" and entry["exit_codes"] == [-2, 0] and entry["pids"][0] == child


def test_command_ignoring_sigint_gets_sigkill(tmp_path):
    pids = tmp_path / "pids"
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{sleeper(pids, ignore_sigint=True)}, "
                              f"{cmd('import time; time.sleep(0.5)')}]\n")
    [entry] = go(path)
    child, grandchild = map(int, pids.read_text().split())
    assert entry["exit_codes"] == [-9, 0] and not alive(child) and not alive(grandchild)


def test_failing_command_and_missing_executable(tmp_path):
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{cmd('import sys; sys.exit(3)')}]\n"
                              '[[runs]]\ncmds = [["dse-no-such-program-xyz", "--help"]]\n'
                              f"[[runs]]\ncmds = [{cmd('pass')}]\n")
    failed, missing, ok = go(path)
    assert failed["status"] == "failed" and failed["exit_codes"] == [3]
    assert missing["status"] == "failed" and missing["exit_codes"] == [None]
    assert "cannot start 'dse-no-such-program-xyz'" in missing["error"]
    assert "cannot start 'dse-no-such-program-xyz'" in (tmp_path / "logs" / "run001_cmd0.log").read_text()
    assert ok["status"] == "ok"


def test_resume_skips_ok_runs_and_force_reruns_all(tmp_path):
    counter = tmp_path / "count"
    flag = tmp_path / "fail"
    flag.write_text("1")
    code = (f"import os, sys; open({str(counter)!r}, 'a').write(sys.argv[1]); "
            f"sys.exit(3 if sys.argv[1] == 'b' and os.path.exists({str(flag)!r}) else 0)")
    path = write_rr(tmp_path, f'[parameters.wildcards]\ninput = {{ card = "[IN]" }}\n[[runs]]\n'
                              f'cmds = [[{toml_str(PY)}, "-c", {toml_str(code)}, "[IN]"]]\n'
                              'variations = [[{ input = "a" }], [{ input = "b" }]]\n')
    assert [e["status"] for e in go(path)] == ["ok", "failed"]
    flag.unlink()
    assert [e["status"] for e in go(path)] == ["ok", "ok"]
    assert counter.read_text() == "abb"
    assert go(path) and counter.read_text() == "abb"
    assert [e["status"] for e in go(path, force=True)] == ["ok", "ok"] and counter.read_text() == "abbab"


def test_resume_reruns_a_run_whose_commands_changed(tmp_path):
    counter = tmp_path / "count"
    write = cmd(f"open({str(counter)!r}, 'a').write('x')")
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{write}]\n")
    go(path)
    path.write_text(path.read_text().replace("write('x')", "write('y')"))
    go(path)
    assert counter.read_text() == "xy"


def test_dry_run_runs_nothing(tmp_path):
    marker = tmp_path / "ran"
    touch = cmd(f"open({str(marker)!r}, 'w')")
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{touch}]\n")
    lines: list[str] = []
    spec = runrepeat.load(path)
    out = runrepeat.run_all(spec, runrepeat.expand(spec), tmp_path / "logs", dry_run=True, echo=lines.append)
    assert out == [{"name": "run000", "cmds": runrepeat.expand(spec)[0].cmds, "status": "run"}]
    assert lines[0] == "run000:" and PY in lines[1]
    assert not marker.exists() and not (tmp_path / "logs").exists()


def test_parallel_runs_overlap(tmp_path):
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{cmd('import time; time.sleep(0.6)')}]\nvariations = [[], []]\n")
    a, b = go(path, parallel=2)
    assert a["status"] == b["status"] == "ok"
    assert a["start"] < b["end"] and b["start"] < a["end"]
    a, b = go(path, force=True)
    assert a["end"] <= b["start"]


def test_ctrl_c_stops_the_running_commands_and_reraises(tmp_path):
    pids = tmp_path / "pids"
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{sleeper(pids)}, {cmd('import time; time.sleep(60)')}]\n")

    def interrupt():
        wait_for(pids)
        time.sleep(0.2)
        _thread.interrupt_main()

    threading.Thread(target=interrupt, daemon=True).start()
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        go(path)
    assert time.monotonic() - t0 < 40  # not the commands' 60 s
    child, grandchild = map(int, pids.read_text().split())
    assert not alive(child) and not alive(grandchild)
    [entry] = json.loads((tmp_path / "logs" / "summary.json").read_text())
    assert entry["status"] == "interrupted" and not any(alive(p) for p in entry["pids"])


# --- processes that escape, and SIGTERM

DSE = str(Path(PY).parent / "dse")


def escaper(pidfile: Path, then: str = "time.sleep(60)") -> str:
    """A command that starts `sleep 302` in a session of its own (out of the command's process group,
    as `setsid sleep 302 &` does), writes its pid to pidfile, then runs `then`."""
    return cmd("import subprocess, time\n"
               "g = subprocess.Popen(['sleep', '302'], start_new_session=True)\n"
               f"open({str(pidfile)!r}, 'w').write(str(g.pid))\n" + then + "\n")


def wait_then_exit(pidfile: Path) -> str:
    return cmd(f"import os, time\nwhile not os.path.exists({str(pidfile)!r}): time.sleep(0.01)\n")


def test_a_descendant_that_left_the_process_group_is_ended(tmp_path):
    pid = tmp_path / "pid"
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{escaper(pid)}, {wait_then_exit(pid)}]\n")
    [entry] = go(path)
    stray = int(wait_for(pid))
    assert entry["status"] == "ok" and not alive(stray)


def test_the_cli_ends_an_orphan_that_escaped_at_once(tmp_path):
    pid = tmp_path / "pid"
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{escaper(pid, then='pass')}]\n")
    res = subprocess.run([DSE, "runrepeat", str(path), "--dir-logs", str(tmp_path / "logs")], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert not alive(int(wait_for(pid)))


def test_sigterm_to_runrepeat_stops_the_commands_like_ctrl_c(tmp_path):
    pids = tmp_path / "pids"
    path = write_rr(tmp_path, f"[[runs]]\ncmds = [{sleeper(pids)}, {cmd('import time; time.sleep(60)')}]\n")
    proc = subprocess.Popen([DSE, "runrepeat", str(path), "--dir-logs", str(tmp_path / "logs")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(pids)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Traceback" not in err, err
    child, grandchild = map(int, pids.read_text().split())
    assert not alive(child) and not alive(grandchild)
    [entry] = json.loads((tmp_path / "logs" / "summary.json").read_text())
    assert entry["status"] == "interrupted"


def test_ending_the_orphans_spares_what_the_caller_had_before(tmp_path):
    """run_all with `orphans` (a subreaper caller: dse runrepeat, dse study) ends the strays of the runs, never
    a process that was already the caller's: run in-process, it killed the host's children (a pytest worker's
    multiprocessing resource tracker)."""
    mine = subprocess.Popen(["sleep", "120"])
    try:
        pid = tmp_path / "pid"
        path = write_rr(tmp_path, f"[[runs]]\ncmds = [{escaper(pid, then='pass')}]\n")
        assert proctree.become_subreaper()
        [entry] = go(path, orphans=True)
        assert entry["status"] == "ok" and not alive(int(wait_for(pid)))  # the run's stray is ended
        assert mine.poll() is None  # the caller's own child lives on
    finally:
        mine.kill()
        mine.wait()

"""The `dse` command line through typer's CliRunner: help, happy paths, and one-line user errors."""

from __future__ import annotations

import csv
import json
import re
from collections import Counter
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dse_cli import __version__
from dse_cli.cli import app
from dse_cli.config import DEFAULTS
from dse_cli.resources import template

pytestmark = pytest.mark.usefixtures("in_tmp")

GENOME = str(template("example_genome.json"))
FITNESS_PY = str(template("fitness.py"))
TEMPLATE = str(template("fsm_template.json"))
MEAN_RE = re.compile(r"fitness mean ± std: (-?\d+\.\d{3}|FAIL) ± (\d+\.\d{3}|FAIL|n/a \(1 sample\)) "
                     r"\(n=(\d+), run seed (\d+)\)")


def run(*args: str, **kw):
    return CliRunner().invoke(app, list(args), **kw)


def ok(*args: str):
    r = run(*args)
    assert r.exit_code == 0, r.output
    assert "Traceback" not in r.output
    return r


def user_error(*args: str, **kw) -> str:
    """A user mistake: non-zero exit, one line 'error: ...' on stderr, no traceback. Returns that line."""
    r = run(*args, **kw)
    assert r.exit_code != 0, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: ")
    return lines[0]


def flat(text: str) -> str:
    return " ".join(text.split())


def result_rows(stdout: str, first: str = "repeat") -> list[list[str]]:
    """The rows of the results table: from its header line to the line that says what t_collision counts
    (or the mean ± std line)."""
    lines = stdout.splitlines()
    start = next(i for i, line in enumerate(lines) if line.split()[:1] == [first])
    rows = []
    for line in lines[start + 1:]:
        if line.startswith(("fitness mean", "t_collision:")):
            break
        rows.append(line.split())
    return rows


def header(stdout: str, first: str = "repeat") -> list[str]:
    return next(line.split() for line in stdout.splitlines() if line.split()[:1] == [first])


def final_components(stdout: str) -> dict[str, float]:
    line = next(line for line in stdout.splitlines() if line.startswith("final: "))
    parts = line.removeprefix("final: ").split()
    return {k: float(v) for k, v in zip(parts[::2], parts[1::2])}


# --- help and version ------------------------------------------------------------------------------------
def test_root_help():
    r = ok("--help")
    for command in ("eval-genome", "test-eval", "test-fit"):
        assert command in r.output
    assert "--version" in r.output


def test_version():
    r = ok("--version")
    assert r.stdout.strip() == f"dse {__version__}"


def test_eval_genome_help_mentions_units_and_defaults():
    text = flat(ok("eval-genome", "--help").output)
    assert "simulated seconds per evaluation [default: 60]" in text
    assert "[default: arena_empty]" in text
    assert "[default: isolated]" in text
    assert "--time-limit" in text and "(s)" in text
    assert "--repeats" in text and "mean ± std" in text
    assert "--trace" in text and "--targets" in text and "--gui" in text
    assert "Precedence: flag > file > default" in text


def test_help_defaults_match_config_defaults():
    """The help texts spell the defaults out; they must not drift from config.DEFAULTS."""
    text = flat(ok("eval-genome", "--help").output)
    assert f"[default: {DEFAULTS.time_eval:g}]" in text
    assert f"[default: {DEFAULTS.world}]" in text
    assert f"[default: {DEFAULTS.layout}]" in text
    assert f"[default: {DEFAULTS.lidar}]" in text
    assert f"[default: {DEFAULTS.num_bots}]" in text


def test_test_eval_help():
    text = flat(ok("test-eval", "--help").output)
    assert "alias of eval-genome" in text
    assert "[default: 60]" in text and "--repeats" in text


def test_test_fit_help():
    text = flat(ok("test-fit", "--help").output)
    assert "[default: forward]" in text
    assert "simulated seconds per evaluation [default: 60]" in text
    assert "--fitness-file" in text and "--behaviour" in text and "--genome" in text
    assert "--time-limit" in text and "--interval" in text and "seconds" in text


# --- eval-genome -----------------------------------------------------------------------------------------
def test_eval_genome_two_repeats():
    r = ok("eval-genome", GENOME, "--time-eval", "2", "--seed", "1", "--repeats", "2")
    out = r.stdout
    assert "world arena_empty" in out and "built-in 'driver'" in out and "2 s per evaluation" in out
    assert "seed 1" in out
    cols = header(out)
    assert cols[:3] == ["repeat", "seed", "fitness"]
    rows = result_rows(out)
    assert [row[0] for row in rows] == ["1", "2"]
    fit = [float(row[cols.index("fitness")]) for row in rows]
    dist = [float(row[cols.index("distance")]) for row in rows]
    for f, d in zip(fit, dist):
        assert 0.0 < d <= 0.45  # at most 0.2 m/s for 2 s (plus slip)
        assert f <= d
    assert rows[0][1] != rows[1][1]  # each repeat has its own seed
    m = MEAN_RE.search(out)
    assert m, out
    assert m.group(3) == "2" and m.group(4) == "1"
    assert float(m.group(1)) == pytest.approx(sum(fit) / 2, abs=1.5e-3)


def test_test_eval_alias_gives_same_results():
    a = ok("eval-genome", GENOME, "--time-eval", "2", "--seed", "1", "--repeats", "2").stdout
    b = ok("test-eval", GENOME, "--time-eval", "2", "--seed", "1", "--repeats", "2").stdout
    assert MEAN_RE.search(a).group(0) == MEAN_RE.search(b).group(0)
    assert [row[:-1] for row in result_rows(a)] == [row[:-1] for row in result_rows(b)]  # all but RTF


def test_same_seed_same_fitness_twice():
    args = ("eval-genome", GENOME, "--time-eval", "2", "--seed", "7", "--repeats", "2", "--world", "arena_gate")
    a, b = ok(*args).stdout, ok(*args).stdout
    assert [row[:-1] for row in result_rows(a)] == [row[:-1] for row in result_rows(b)]
    assert MEAN_RE.search(a).group(0) == MEAN_RE.search(b).group(0)


def test_no_seed_draws_and_prints_one():
    out = ok("eval-genome", GENOME, "--time-eval", "1").stdout
    m = MEAN_RE.search(out)
    assert m and int(m.group(4)) >= 0
    assert f"seed {m.group(4)}" in out.splitlines()[0]


def test_trace_csv(in_tmp):
    out = ok("eval-genome", GENOME, "--time-eval", "2", "--seed", "1", "--repeats", "2", "--trace", "out.csv").stdout
    assert "trace written to out.csv" in out
    with (in_tmp / "out.csv").open() as fh:
        rows = list(csv.reader(fh))
    head, body = rows[0], rows[1:]
    assert head[:4] == ["repeat", "bot", "time_s", "x_m"]
    assert {"y_m", "yaw_rad", "state", "behaviour", "front", "time_state", "contact", "fitness"} <= set(head)
    assert Counter(row[0] for row in body) == {"0": 200, "1": 200}  # 2 s / 0.01 s per repeat
    times = [float(row[2]) for row in body if row[0] == "0"]
    assert times[0] == pytest.approx(0.01) and times[-1] == pytest.approx(2.0)
    assert all(b > a for a, b in zip(times, times[1:]))
    assert body[0][head.index("state")] == "cruise" and body[0][head.index("behaviour")] == "forward"


def test_time_limit_is_time_eval():
    a = ok("eval-genome", GENOME, "--time-limit", "1", "--seed", "3").stdout
    b = ok("eval-genome", GENOME, "--time-eval", "1", "--seed", "3").stdout
    assert "1 s per evaluation" in a
    assert MEAN_RE.search(a).group(0) == MEAN_RE.search(b).group(0)


def test_config_toml_in_cwd_is_used(in_tmp):
    (in_tmp / "config.toml").write_text("time_eval = 1.0\nseed = 5\nworld = \"arena_gate\"\n")
    out = ok("eval-genome", GENOME).stdout
    assert "world arena_gate" in out and "1 s per evaluation" in out and "seed 5" in out
    out = ok("eval-genome", GENOME, "--world", "arena_empty").stdout  # flag beats the file
    assert "world arena_empty" in out and "seed 5" in out


def test_user_world_via_worlds_dir(in_tmp):
    worlds = in_tmp / "my_worlds"
    worlds.mkdir()
    (worlds / "tiny.toml").write_text('format = "dse-world"\nversion = 1\nbase = "arena_empty"\n'
                                      '[arena]\nsize_m = [3.0, 3.0]\n[[spawn]]\npose = [0.0, 0.0, 0.0]\n')
    out = ok("eval-genome", GENOME, "--world", "tiny", "--worlds-dir", str(worlds), "--time-eval", "1",
             "--seed", "1").stdout
    assert "world tiny" in out


# --- test-fit ---------------------------------------------------------------------------------------------
def test_test_fit_default_forward():
    out = ok("test-fit", "--time-eval", "2", "--seed", "1").stdout
    assert "built-in 'driver'" in out and "behaviour 'forward'" in out and "2 s" in out
    comps = final_components(out)
    assert set(comps) == {"fitness", "distance", "t_collision"}
    assert 0.35 < comps["distance"] <= 0.45  # 0.2 m/s for 2 s in the empty arena
    assert comps["t_collision"] == 0.0


def test_test_fit_template_plugin():
    out = ok("test-fit", "--fitness-file", FITNESS_PY, "--time-eval", "1", "--seed", "1").stdout
    assert "MyFitnessFunction from" in out
    assert final_components(out) == {"fitness": 10.0}  # +1 every 0.1 s, no collision


def test_test_fit_behaviour_left_turns_in_place():
    out = ok("test-fit", "--behaviour", "left", "--time-eval", "1", "--seed", "1").stdout
    assert "behaviour 'left'" in out
    assert final_components(out)["distance"] < 0.02


def test_test_fit_time_limit_and_interval():
    out = ok("test-fit", "--time-limit", "1", "--interval", "0.5", "--seed", "1").stdout
    assert "1 s" in out.splitlines()[0]
    samples = [line for line in out.splitlines() if line.startswith("t ")]
    assert len(samples) == 2
    assert samples[0].split()[1] == "0.50" and samples[1].split()[1] == "1.00"


def test_test_fit_with_genome():
    out = ok("test-fit", "--genome", GENOME, "--time-eval", "1", "--seed", "1").stdout
    assert f"genome {GENOME}" in out and "final: fitness" in out


# --- user mistakes: one line, non-zero exit, no traceback --------------------------------------------------
def test_missing_genome_file():
    line = user_error("eval-genome", "nothere.json", "--time-eval", "1")
    assert "nothere.json" in line


def test_genome_with_unknown_behaviour(in_tmp):
    g = json.loads(Path(GENOME).read_text())
    g["states"]["cruise"]["behaviour"] = "fly"
    (in_tmp / "bad.json").write_text(json.dumps(g))
    line = user_error("eval-genome", "bad.json", "--time-eval", "1")
    assert "bad.json" in line and "states.cruise.behaviour" in line and "'fly'" in line
    assert "known: backward, forward, left, right" in line


def test_unknown_world():
    line = user_error("eval-genome", GENOME, "--world", "arena_gat", "--time-eval", "1")
    assert "world 'arena_gat' not found" in line and "did you mean 'arena_gate'" in line


def test_bad_config_key_in_cwd(in_tmp):
    (in_tmp / "config.toml").write_text("num_bot = 2\n")
    line = user_error("eval-genome", GENOME, "--time-eval", "1")
    assert str(in_tmp / "config.toml") in line
    assert "'num_bot'" in line and "did you mean 'num_bots'" in line


def test_bad_config_toml_syntax(in_tmp):
    (in_tmp / "config.toml").write_text("time_eval = = 3\n")
    assert "config.toml: not valid TOML" in user_error("test-fit", "--time-eval", "1")


def test_missing_config_flag_file():
    assert "nothere.toml: file not found" in user_error("eval-genome", GENOME, "--config", "nothere.toml")


def test_bad_layout():
    line = user_error("eval-genome", GENOME, "--layout", "diagonal", "--time-eval", "1")
    assert "layout: 'diagonal' is not one of isolated, shared" in line


def test_out_of_range_flag():
    line = user_error("eval-genome", GENOME, "--time-eval", "0")
    assert "time_eval: 0.0 is out of range; allowed 0.01 to 86400 s" in line


def test_gui_without_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    line = user_error("eval-genome", GENOME, "--gui", "--time-eval", "1", "--seed", "1")
    assert "--gui" in line and "DISPLAY is not set" in line and "xvfb-run" in line


def test_test_fit_behaviour_and_genome():
    line = user_error("test-fit", "--behaviour", "left", "--genome", GENOME, "--time-eval", "1")
    assert "--behaviour" in line and "--genome" in line


def test_test_fit_unknown_behaviour():
    line = user_error("test-fit", "--behaviour", "lefft", "--time-eval", "1")
    assert "unknown behaviour 'lefft'" in line and "did you mean 'left'" in line
    assert "known: forward, backward, left, right" in line


def test_fitness_plugin_syntax_error(in_tmp):
    (in_tmp / "fit.py").write_text("from dse_cli.fitness import FitnessFunction\nclass F(:\n")
    line = user_error("test-fit", "--fitness-file", "fit.py", "--time-eval", "1")
    assert "fit.py:2: syntax error" in line


def test_missing_fitness_plugin():
    assert "fitness plug-in nothere.py not found" in user_error("test-fit", "--fitness-file", "nothere.py")


def test_unknown_fitness_name():
    line = user_error("test-fit", "--fitness", "gat", "--time-eval", "1")
    assert "'gat' is not a built-in fitness" in line and "did you mean 'gate'" in line


def test_bad_flag_value_is_a_usage_error():
    r = run("eval-genome", GENOME, "--seed", "abc")
    assert r.exit_code == 2 and "Traceback" not in r.output and "--seed" in r.output


# --- evaluation targets ------------------------------------------------------------------------------------
def test_targets_sim_and_real(in_tmp):
    """"real" is a ros2 robot with defaults (here on a domain of its own, where nobody answers): a one-line
    error, exit 2 (the ros2 target itself: tests/test_ros2.py)."""
    pytest.importorskip("cyclonedds")
    (in_tmp / "eval_targets.json").write_text(json.dumps(
        {"targets": [{"name": "sim1", "type": "sim", "world": "arena_gate"},
                     {"name": "bot1", "type": "real", "domain_id": 203, "discovery_timeout_s": 0.2}]}))
    line = user_error("eval-genome", GENOME, "--targets", "eval_targets.json", "--time-eval", "1", "--seed", "1")
    assert "bot1: no publisher of /scan within 0.2 s (domain 203, network loopback)" in line


def test_targets_list_form(in_tmp):
    (in_tmp / "t.json").write_text(json.dumps([{"name": "a", "type": "sim"}]))
    out = ok("eval-genome", GENOME, "--targets", "t.json", "--time-eval", "1", "--seed", "1").stdout
    assert [row[0] for row in result_rows(out, "target")] == ["a"]


@pytest.mark.parametrize("text, expect", [
    ("[{", "t.json: not valid JSON"),
    ("[]", "t.json: expected a non-empty list of targets"),
    ('{"targets": 3}', "t.json: expected a non-empty list of targets"),
    ('[{"name": "a", "type": "robot"}]', 't.json: targets[0]: expected {"name": str, "type": "sim", "ros2" or '
                                         '"real"} (unknown type \'robot\')'),
    ('[{"type": "sim"}]', "t.json: targets[0]: expected"),
    ('[{"name": "a", "type": "sim", "world": 3}]', "t.json: targets[0].world: expected a world name"),
])
def test_malformed_targets(in_tmp, text, expect):
    (in_tmp / "t.json").write_text(text)
    assert expect in user_error("eval-genome", GENOME, "--targets", "t.json", "--time-eval", "1", "--seed", "1")


def test_missing_targets_file():
    assert "nothere.json: file not found" in user_error("eval-genome", GENOME, "--targets", "nothere.json")


def test_trace_with_targets_is_refused(in_tmp):
    (in_tmp / "t.json").write_text(json.dumps([{"name": "a", "type": "sim"}]))
    line = user_error("eval-genome", GENOME, "--targets", "t.json", "--trace", "tr.csv", "--time-eval", "1", "--seed",
                      "1")
    assert "--trace cannot be combined with --targets" in line
    assert not (in_tmp / "tr.csv").exists()


# --- hall of fame files ------------------------------------------------------------------------------------
def test_hall_of_fame_rank(in_tmp):
    g = json.loads(Path(GENOME).read_text())
    (in_tmp / "hof.json").write_text(json.dumps({"individuals": [{"genome": g}, {"genome": g}]}))
    out = ok("eval-genome", "hof.json", "--rank", "2", "--time-eval", "1", "--seed", "1").stdout
    assert MEAN_RE.search(out).group(0) == MEAN_RE.search(
        ok("eval-genome", GENOME, "--time-eval", "1", "--seed", "1").stdout).group(0)
    line = user_error("eval-genome", "hof.json", "--rank", "3", "--time-eval", "1")
    assert "--rank 3 is out of range" in line and "holds 2 individuals" in line


def test_hall_of_fame_entry_not_an_object(in_tmp):
    (in_tmp / "hof.json").write_text(json.dumps({"individuals": [1]}))
    assert "hof.json" in user_error("eval-genome", "hof.json", "--time-eval", "1")


def test_one_flag_per_key_with_the_old_names_as_declared_aliases(tmp_path):
    """--file-fitness/--fitness-file and --file-template/--template are one option (named after the
    key) in every command, not two parameters merged later."""
    import typer

    group = typer.main.get_command(app)
    for name in ("evolve", "eval-genome", "test-eval", "test-fit"):
        params = {p.name: p for p in group.commands[name].params}  # type: ignore[attr-defined]
        assert "fitness_file" not in params and "template" not in params, name
        assert {"--file-fitness", "--fitness-file"} <= set(params["file_fitness"].opts), name
        assert {"--file-template", "--template"} <= set(params["file_template"].opts), name
    assert {"--file-template", "--template"} <= set(
        next(p for p in group.commands["plot-fsm"].params if p.name == "template").opts)  # type: ignore[attr-defined]
    outs = []
    for flags in (["--file-fitness", FITNESS_PY, "--file-template", TEMPLATE],
                  ["--fitness-file", FITNESS_PY, "--template", TEMPLATE]):
        res = CliRunner().invoke(app, ["test-eval", GENOME, "--time-eval", "1", "--seed", "3", *flags])
        assert res.exit_code == 0, res.output
        outs.append((res.output.splitlines()[0], MEAN_RE.search(res.output).groups()))  # not the timing columns
    assert outs[0] == outs[1]

"""dse study: bad study files, a study on a fake evaluator with known distributions, resume of a
half-finished study, and (sim) a real short study end to end through the command line."""

from __future__ import annotations

import csv
import json
import random
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import GATE_VS_DRIVER
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.cli import app
from dse_cli.errors import DseError, EvaluationFailed, Interrupted
from dse_cli.records import DONE, FAIL, EvalResult
from dse_cli.resources import template
from dse_cli.run import evolve as run
from dse_cli.study import jobs as study
from dse_cli.study import report as studyreport
from dse_cli.study.spec import load

TINY = """
num_generations = 3
num_population = 6
num_re_eval = 1
time_eval = 1.0
size_hall_of_fame = 3
"""




def write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# --- bad study files: one line naming the file and the key, exit code 2, nothing written

GOOD_STUDY = '[study]\nname = "s"\nseeds = [1, 2]\n[[conditions]]\nname = "a"\n'
BAD = [
    ('[study]\nname = "s"\nseeds = [1]\nseed = 3\n[[conditions]]\nname = "a"\n',
     "[study]: unknown key 'seed' (did you mean 'seeds'?)"),
    ('[stuyd]\nseeds = [1]\n[[conditions]]\nname = "a"\n', "unknown key 'stuyd' (did you mean 'study'?)"),
    ('[study]\nseeds = [1]\n[[conditions]]\nname = "a"\nfitnes = "gate"\n',
     "conditions[0] (a): unknown config key 'fitnes' (did you mean 'fitness'?)"),
    ('[study]\nseeds = [1]\n[base]\nnum_world = 2\n[[conditions]]\nname = "a"\n',
     "[base]: unknown config key 'num_world' (did you mean 'num_worlds'?)"),
    ('[study]\nname = "s"\n[[conditions]]\nname = "a"\n', "[study] seeds: missing: a study needs seeds"),
    ('[study]\nseeds = []\n[[conditions]]\nname = "a"\n', "[study] seeds: an empty list"),
    ('[study]\nseeds = [1, 2, 1]\n[[conditions]]\nname = "a"\n', "[study] seeds: seed 1 is listed twice"),
    ('[study]\nseeds = [1, -1]\n[[conditions]]\nname = "a"\n', "[study] seeds[1]: expected a whole number >= 0"),
    ('[study]\nseeds = [1, 2.5]\n[[conditions]]\nname = "a"\n', "[study] seeds[1]: expected a whole number >= 0"),
    ('[study]\nseeds = { start = 1 }\n[[conditions]]\nname = "a"\n', "[study] seeds.count: missing"),
    ('[study]\nseeds = { start = 1, count = 0 }\n[[conditions]]\nname = "a"\n',
     "[study] seeds.count: expected a whole number >= 1"),
    ('[study]\nseeds = { start = 1, cout = 3 }\n[[conditions]]\nname = "a"\n',
     "[study] seeds: unknown key 'cout' (did you mean 'count'?)"),
    ('[study]\nseeds = "1-20"\n[[conditions]]\nname = "a"\n', "[study] seeds: expected seeds = { start = 1"),
    ('[study]\nseeds = [1]\n', "conditions: missing; add at least one [[conditions]]"),
    ('[study]\nseeds = [1]\n[[conditions]]\nfitness = "gate"\n', "conditions[0].name: missing"),
    ('[study]\nseeds = [1]\n[[conditions]]\nname = "a b"\n', "conditions[0].name: 'a b'"),
    ('[study]\nseeds = [1]\n[[conditions]]\nname = "a"\n[[conditions]]\nname = "a"\n',
     "conditions[1].name: 'a' names two conditions"),
    ('[study]\nseeds = [1]\n[[conditions]]\nname = "a"\nseed = 4\n',
     "conditions[0] (a): seed is set by the study ([study] seeds)"),
    ('[study]\nseeds = [1]\n[base]\nnum_post_eval = 4\n[[conditions]]\nname = "a"\n',
     "[base]: num_post_eval is set by the study ([study] post_eval.repeats)"),
    ('[study]\nseeds = [1]\npost_eval = { physics = ["kinematik"] }\n[[conditions]]\nname = "a"\n',
     "[study] post_eval.physics: 'kinematik' is not one of kinematic, dynamic"),
    ('[study]\nseeds = [1]\npost_eval = { repeats = 0 }\n[[conditions]]\nname = "a"\n',
     "[study] post_eval.repeats: expected a whole number >= 1"),
    ('[study]\nseeds = [1]\npost_eval = { repeat = 3 }\n[[conditions]]\nname = "a"\n',
     "[study] post_eval: unknown key 'repeat' (did you mean 'repeats'?)"),
    ('[study]\nseeds = [1]\n[[conditions]]\nname = "a"\nnum_population = 1\n',
     "conditions[0] (a): num_population: 1 is out of range"),
    ('[study]\nseeds = [1]\n[[conditions]]\nname = "a"\nworld = "arena_gat"\n',
     "conditions[0] (a): world 'arena_gat' not found"),
    ('[study]\nseeds = [1\n', "not valid TOML"),
]


@pytest.mark.parametrize("text,message", BAD)
def test_bad_study_files_name_the_file_and_key(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(DseError) as exc:
        load(path)
    assert message in str(exc.value) and str(path) in str(exc.value) and exc.value.exit_code == 2


def test_bad_study_file_through_the_cli_one_line_exit_2_nothing_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write(tmp_path, BAD[2][0])
    res = CliRunner().invoke(app, ["study", "study.toml"])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "unknown config key 'fitnes'" in lines[0] and "Traceback" not in res.output
    assert not (tmp_path / "studies").exists()


def test_shipped_template_is_a_valid_study_and_dry_run_writes_nothing(tmp_path, monkeypatch):
    spec = load(template("study.toml"))
    assert spec.name == "gate-fitness-vs-driver" and spec.seeds == tuple(range(1, 21))
    assert [c.name for c in spec.conditions] == ["gate", "driver"]
    assert [c.cfg.fitness for c in spec.conditions] == ["gate", "driver"]
    assert spec.post_eval.physics == ("kinematic", "dynamic") and spec.post_eval.repeats == 10
    gate = spec.conditions[0].cfg
    assert (gate.world, gate.num_worlds, gate.num_post_eval, gate.post_eval_physics) == ("arena_gate", 2, 10, "dynamic")
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["study", str(template("study.toml")), "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "40 runs: 40 to run, 0 finished" in res.output
    assert "gate_seed1: start" in res.output and "--seed 20 --run-dir studies/gate-fitness-vs-driver/runs/" \
        "driver_seed20" in res.output
    assert list(tmp_path.iterdir()) == []


# --- a study on a fake evaluator: fitness = offset + a uniform draw from the seed (the offset and the
# draw's stream are the condition's fitness_params), so the distributions are known


class FakeCoordinator:
    """Stands in for the world processes (wiring only): every evaluation is DONE at once."""

    def __init__(self, cfg, on_event=None, **kw):
        self.offset = float(cfg.fitness_params.get("offset", 0.0))
        self.stream = int(cfg.fitness_params.get("stream", 0))
        self.fail = bool(cfg.fitness_params.get("fail", False))
        self.counters = {"retries": 0, "restarts": 0, "timeouts": 0}

    def evaluate(self, requests):
        out = []
        for r in requests:
            if self.fail:
                out.append(EvalResult(r.uid, r.index, FAIL, message="injected"))
                continue
            u = random.Random(f"{self.stream}/{r.seed}").random()  # independent streams per condition
            out.append(EvalResult(r.uid, r.index, DONE, self.offset + u, components={"distance": u}))
        return out

    def describe(self):
        return {"backend": "fake"}

    def simulated(self):  # its worlds alone (no robots here): itself
        return self

    def close(self, drain=False):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def fake_study(tmp_path: Path, seeds: str = "{ start = 1, count = 6 }") -> Path:
    return write(tmp_path, f"""
[study]
name = "fake"
seeds = {seeds}
post_eval = {{ repeats = 4 }}
[base]
{TINY}
[[conditions]]
name = "a"
fitness_params = {{ offset = 0.0, stream = 1 }}
[[conditions]]
name = "b"
fitness_params = {{ offset = 0.0, stream = 2 }}
[[conditions]]
name = "c"
fitness_params = {{ offset = 1.0, stream = 3 }}
""")


def in_process(launched: list, stop_after: int | None = None, interrupt_run: str | None = None):
    """A launcher that runs each job's dse evolve in this process; `interrupt_run` is stopped after its
    first generation, and the study is stopped (Ctrl-C) after `stop_after` jobs."""

    def launch(job: study.Job) -> None:
        if stop_after is not None and len(launched) == stop_after:
            raise KeyboardInterrupt
        launched.append((job.name, job.state))
        if job.state == "resume":
            p = run.plan(cfgmod.DEFAULTS, resume=job.run_dir)
        else:
            p = run.plan(cfgmod.load(job.config, {"seed": job.seed}), job.run_dir)

        def on_generation(row, evo):
            if job.name == interrupt_run:
                raise KeyboardInterrupt

        try:
            run.execute(p, on_generation)
        except (Interrupted, EvaluationFailed):
            pass

    return launch


def run_study(path: Path, directory: Path, launched: list, resume: bool = False, **kw) -> None:
    spec = load(path)
    jobs = study.plan(spec, directory, resume)
    study.execute(spec, directory, jobs, launcher=in_process(launched, **kw))
    studyreport.analyse(spec, directory, study.jobs_of(spec, directory), pictures=False)


def results(directory: Path) -> list[dict[str, str]]:
    with (directory / "results.csv").open(newline="") as fh:
        return [{k: v for k, v in r.items() if k not in ("wall_s", "run_dir")} for r in csv.DictReader(fh)]


@pytest.fixture
def fake(monkeypatch, tmp_path):
    from dse_cli.backends import coordinator

    monkeypatch.setattr(coordinator, "Coordinator", FakeCoordinator)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_fake_study_finds_the_difference_it_should_and_not_the_one_it_should_not(fake):
    directory = fake / "out"
    launched: list = []
    run_study(fake_study(fake), directory, launched)
    assert len(launched) == 18 and all(state == "start" for _, state in launched)
    rows = results(directory)
    assert [(r["condition"], r["seed"]) for r in rows[:3]] == [("a", "1"), ("b", "1"), ("c", "1")]
    assert all(r["status"] == "finished" and r["num_post_kinematic"] == "4" for r in rows)
    spec = load(directory / "study.toml")
    rows_full = [studyreport.studyresults.run_row(spec, j) for j in study.jobs_of(spec, directory)]
    [(summaries, pairs)] = studyreport.tables(spec, rows_full).values()
    by = {(p.a, p.b): p for p in pairs}
    # a and b: the same distribution (independent draws); c: shifted by 1 (the draws lie in [0, 1))
    assert not by[("a", "b")].significant and 0.2 < by[("a", "b")].a12 < 0.8
    assert by[("a", "c")].significant and by[("a", "c")].a12 == 0.0
    assert by[("b", "c")].significant and by[("b", "c")].a12 == 0.0
    means = {s.condition: s.mean for s in summaries}
    assert 0.3 < means["a"] < 1.0 and 1.3 < means["c"] < 2.0 and all(s.n == 6 for s in summaries)
    md = (directory / "summary.md").read_text()
    assert "| c | 6 |" in md and "| a | c |" in md and " * |" in md
    tex = (directory / "summary.tex").read_text()
    assert "\\begin{tabular}" in tex and "\\toprule" in tex and "^*$" in tex and "& $0$ \\\\" in tex  # A12 of a over c
    page = (directory / "report" / "index.html").read_text()
    assert page.count("data:image/png;base64,") == 2 and "results.csv" in page
    assert (directory / "figures" / "post_eval_boxplot.png").stat().st_size > 5000
    # every run's best is its hall-of-fame entry with the best fresh-seed mean
    hof = json.loads((directory / "runs" / "c_seed1" / "hall_of_fame.json").read_text())["individuals"]
    best = max(e["post_eval"]["kinematic"]["fitness"] for e in hof)
    assert float(rows[2]["fitness_post_kinematic"]) == pytest.approx(best, abs=1e-6)


def test_resume_of_a_half_finished_study_runs_only_what_is_left_and_gives_the_same_results(fake):
    whole = fake / "whole"
    run_study(fake_study(fake, "[1, 2]"), whole, [])
    half = fake / "half"
    launched: list = []
    spec = load(fake_study(fake, "[1, 2]"))
    with pytest.raises(Interrupted):  # b_seed1 stopped after one generation, the study after 3 runs
        study.execute(spec, half, study.plan(spec, half, False),
                      launcher=in_process(launched, stop_after=3, interrupt_run="b_seed1"))
    states = {j.name: j.state for j in study.plan(spec, half, resume=True)}
    assert states == {"a_seed1": "finished", "b_seed1": "resume", "c_seed1": "finished", "a_seed2": "start",
                      "b_seed2": "start", "c_seed2": "start"}
    with pytest.raises(DseError, match="holds a study already; continue it with --resume"):
        study.plan(spec, half, resume=False)
    stats_before = (half / "runs" / "a_seed1" / "stats.csv").read_bytes()
    again: list = []
    run_study(fake_study(fake, "[1, 2]"), half, again, resume=True)
    assert again == [("b_seed1", "resume"), ("a_seed2", "start"), ("b_seed2", "start"), ("c_seed2", "start")]
    assert (half / "runs" / "a_seed1" / "stats.csv").read_bytes() == stats_before
    assert results(half) == results(whole)
    # a finished study resumed runs nothing; more seeds run only the new ones
    nothing: list = []
    run_study(fake_study(fake, "[1, 2]"), half, nothing, resume=True)
    assert nothing == []
    more: list = []
    run_study(fake_study(fake, "[1, 2, 3]"), half, more, resume=True)
    assert [n for n, _ in more] == ["a_seed3", "b_seed3", "c_seed3"] and len(results(half)) == 9


def test_a_condition_whose_runs_fail_is_reported_and_left_out(fake):
    text = fake_study(fake, "[1, 2]").read_text().replace("offset = 1.0, stream = 3", "fail = true")
    directory = fake / "out"
    run_study(write(fake, text, "failing.toml"), directory, [])
    rows = results(directory)
    assert [r["status"] for r in rows if r["condition"] == "c"] == ["failed", "failed"]
    assert all(r["status"] == "finished" for r in rows if r["condition"] != "c")
    assert all(r["fitness_post_kinematic"] == "" for r in rows if r["condition"] == "c")
    assert "| c | 0 |" in (directory / "summary.md").read_text()
    spec = load(directory / "study.toml")
    assert [j.state for j in study.plan(spec, directory, resume=True) if j.condition == "c"] == ["resume", "resume"]


def test_a_changed_condition_is_refused_on_resume(fake):
    directory = fake / "out"
    run_study(fake_study(fake, "[1]"), directory, [])
    changed = fake_study(fake, "[1]").read_text().replace("offset = 1.0", "offset = 2.0")
    spec = load(write(fake, changed, "changed.toml"))
    with pytest.raises(DseError, match="condition 'c' differs from the one the study in .* began with"):
        study.plan(spec, directory, resume=True)


def test_analyse_redoes_the_analysis_from_the_runs(fake):
    directory = fake / "out"
    run_study(fake_study(fake, "[1, 2]"), directory, [])
    (directory / "summary.md").unlink()
    res = CliRunner().invoke(app, ["study", "--analyse", str(directory)])
    assert res.exit_code == 0, res.output
    assert "## Post-evaluation fitness (kinematic)" in (directory / "summary.md").read_text()
    assert "| a | b |" in res.output
    res = CliRunner().invoke(app, ["study", "--analyse", str(fake / "nothing")])
    assert res.exit_code == 2 and "no study.toml" in res.output


# --- a real short study end to end


@pytest.mark.sim
def test_real_short_study_end_to_end(tmp_path):
    path = write(tmp_path, f"""
[study]
name = "real"
seeds = [1, 2]
post_eval = {{ repeats = 2, physics = ["kinematic", "dynamic"] }}
[base]
world = "arena_gate"
{TINY.replace("num_generations = 3", "num_generations = 1").replace("num_population = 6", "num_population = 4")}
{GATE_VS_DRIVER}""")
    dse = [sys.executable, "-m", "dse_cli.cli", "study", str(path), "--dir", "out", "--parallel", "2"]
    res = subprocess.run(dse, cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout + res.stderr
    out = tmp_path / "out"
    with (out / "results.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted((r["condition"], r["seed"]) for r in rows) == [("driver", "1"), ("driver", "2"), ("gate", "1"),
                                                                 ("gate", "2")]
    for r in rows:
        assert r["status"] == "finished" and r["generations_done"] == "2" and int(r["num_evaluations"]) > 0
        assert r["num_post_kinematic"] == "2" and r["num_post_dynamic"] == "2" and float(r["wall_s"]) > 0
    gate = [r for r in rows if r["condition"] == "gate"]
    assert all("gate_passes_post_kinematic" in r and r["gate_passes_post_kinematic"] != "" for r in gate)
    summary = json.loads((out / "logs" / "summary.json").read_text())
    assert {e["status"] for e in summary} == {"ok"}
    assert sorted(e["run_dirs"][0] for e in summary) == sorted(f"out/runs/{c}_seed{s}" for c in ("gate", "driver")
                                                               for s in (1, 2))
    md = (out / "summary.md").read_text()
    assert "## Post-evaluation fitness (kinematic)" in md and "## Post-evaluation fitness (dynamic)" in md
    page = (out / "report" / "index.html").read_text()
    assert page.count("data:image/png;base64,") == 6  # box plot, curves, FSM and behaviour of 2 conditions
    for name in ("post_eval_boxplot", "fitness_curves", "best_gate_fsm", "best_driver_behaviour"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 3000
    # resumed: nothing runs again
    stats = (out / "runs" / "gate_seed1" / "stats.csv").read_bytes()
    res = subprocess.run([*dse, "--resume"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0 and "4 runs, 0 to run" in res.stdout, res.stdout + res.stderr
    assert (out / "runs" / "gate_seed1" / "stats.csv").read_bytes() == stats

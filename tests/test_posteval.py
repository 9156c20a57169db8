"""Post-evaluation: fresh seeds disjoint from the run's, the files it writes, resume and idempotence."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from conftest import FakeEvaluator as Fake
from conftest import evolved
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.cli import app
from dse_cli.run import evolve as run
from dse_cli.run import posteval


def test_post_eval_seeds_are_fresh(tmp_path):
    run_dir, cfg, ev = evolved(tmp_path)
    used = {q.seed for call in ev.requests for q in call}
    hof = json.loads((run_dir / "hall_of_fame.json").read_text())["individuals"]
    fresh = [s for e in hof for s in posteval.fresh_seeds(cfg.seed, cfg.seed, e["uid"], e["num_evals"], 10)]
    assert len(fresh) == 10 * len(hof) == len(set(fresh))
    assert not used & set(fresh)
    other = [s for e in hof for s in posteval.fresh_seeds(cfg.seed, 5, e["uid"], e["num_evals"], 10)]
    assert not set(other) & set(fresh) and not set(other) & used


def test_post_eval_writes_csv_and_hall_of_fame_and_is_idempotent(tmp_path):
    run_dir, cfg, _ = evolved(tmp_path)
    fakes = {"kinematic": Fake(), "dynamic": Fake(offset=-1.0)}
    rows = posteval.post_evaluate(run_dir, cfg, ["kinematic", "dynamic"], 5, None, fakes.__getitem__, chunk=3)
    table = list(csv.DictReader((run_dir / "post_eval.csv").open()))
    assert [int(r["uid"]) for r in table] == [r["uid"] for r in rows] and len(rows) == 4
    for r in table:
        assert int(r["num_post"]) == 5 and int(r["num_post_dynamic"]) == 5
        assert float(r["gap_dynamic"]) == pytest.approx(-1.0)
        assert {"fitness_run", "num_evals_run", "std_post", "passes_post", "passes_post_dynamic"} <= set(r)
    hof = json.loads((run_dir / "hall_of_fame.json").read_text())["individuals"]
    assert hof[0]["post_eval"]["seed"] == cfg.seed and len(hof[0]["post_eval"]["kinematic"]["samples"]) == 5
    before = {n: (run_dir / n).read_bytes() for n in ("post_eval.csv", "post_eval.json", "hall_of_fame.json")}
    again = {"kinematic": Fake(), "dynamic": Fake(offset=-1.0)}
    posteval.post_evaluate(run_dir, cfg, ["kinematic", "dynamic"], 5, None, again.__getitem__, chunk=3)
    assert not again["kinematic"].requests and not again["dynamic"].requests
    assert before == {n: (run_dir / n).read_bytes() for n in before}
    best = posteval.best(rows)
    assert best is not None and best["fitness_post"] == max(r["fitness_post"] for r in rows)


def test_a_stopped_post_eval_resumes_to_the_same_files(tmp_path):
    whole_dir, cfg, _ = evolved(tmp_path / "a")
    posteval.post_evaluate(whole_dir, cfg, ["kinematic"], 6, None, lambda ph: Fake(), chunk=4)
    part_dir, _, _ = evolved(tmp_path / "b")
    with pytest.raises(KeyboardInterrupt):
        posteval.post_evaluate(part_dir, cfg, ["kinematic"], 6, None, lambda ph: Fake(stop=2), chunk=4)
    rest = Fake()
    posteval.post_evaluate(part_dir, cfg, ["kinematic"], 6, None, lambda ph: rest, chunk=4)
    assert sum(len(c) for c in rest.requests) == 4 * 6 - 2 * 4
    for name in ("post_eval.csv", "post_eval.json", "hall_of_fame.json"):
        assert (part_dir / name).read_bytes() == (whole_dir / name).read_bytes()


def test_physics_list_puts_the_runs_first():
    cfg = cfgmod.DEFAULTS
    assert posteval.physics_list(cfg, None) == ["kinematic"]
    assert posteval.physics_list(cfg, "dynamic") == ["kinematic", "dynamic"]
    assert posteval.physics_list(cfg.replace(post_eval_physics="dynamic"), None) == ["kinematic", "dynamic"]
    assert posteval.physics_list(cfg, "kinematic") == ["kinematic"]


def test_post_eval_cli_bad_input(tmp_path):
    res = CliRunner().invoke(app, ["post-eval", str(tmp_path)])
    assert res.exit_code == 2 and "no config.toml" in res.output
    (tmp_path / "config.toml").write_text(cfgmod.to_toml(cfgmod.DEFAULTS.replace(seed=1)))
    res = CliRunner().invoke(app, ["post-eval", str(tmp_path), "--physics", "dynamc"])
    assert res.exit_code == 2 and "--physics" in res.output


@pytest.mark.sim
def test_evolve_post_evaluates_and_post_eval_cli_agrees(tmp_path):
    cfg = cfgmod.load(None, {"world": "arena_gate", "num_population": 4, "num_generations": 1, "time_eval": 2.0,
                             "seed": 5, "num_post_eval": 3, "num_worlds": 1}, cwd=Path("/nonexistent"))
    p = run.plan(cfg, tmp_path / "r")
    run.execute(p)
    assert p.post_eval and all(r["num_post"] == 3 for r in p.post_eval)
    assert p.cfg.fitness == "gate"  # the world's own fitness, recorded in config.toml
    first = (tmp_path / "r" / "post_eval.csv").read_text()
    res = CliRunner().invoke(app, ["post-eval", str(tmp_path / "r"), "--repeats", "4"])
    assert res.exit_code == 0, res.output
    table = list(csv.DictReader((tmp_path / "r" / "post_eval.csv").open()))
    assert all(r["num_post"] == "4" for r in table) and "gate_passes_post" in table[0]
    res = CliRunner().invoke(app, ["post-eval", str(tmp_path / "r"), "--repeats", "3"])
    assert res.exit_code == 0 and (tmp_path / "r" / "post_eval.csv").read_text() == first


@pytest.mark.sim
def test_the_evolve_summary_names_the_best_on_fresh_seeds(tmp_path):
    res = CliRunner().invoke(app, ["evolve", "--run-dir", str(tmp_path / "r"), "--world", "arena_gate", "--seed", "2",
                                   "--num-population", "4", "--num-generations", "1", "--time-eval", "2",
                                   "--num-post-eval", "2", "--no-report"])
    assert res.exit_code == 0, res.output
    assert "fitness built-in 'gate' (world arena_gate's default)" in res.output
    rows = list(csv.DictReader((tmp_path / "r" / "post_eval.csv").open()))
    top = max(rows, key=lambda r: (float(r["fitness_post"]), -int(r["rank"])))
    assert f"uid {top['uid']} (rank {top['rank']}): fresh-seed fitness {float(top['fitness_post']):.3f}" in res.output
    assert "(n=2)" in res.output and f"--rank {top['rank']}" in res.output


def test_bare_post_eval_takes_the_latest_run_or_says_what_it_looked_for(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["post-eval"])
    assert res.exit_code == 2 and "nothing to use" in res.output and "Traceback" not in res.output
    (tmp_path / "runs" / "r1").mkdir(parents=True)
    (tmp_path / "runs" / "r1" / "events.jsonl").write_text('{"time": "2026-12-12T00:00:00", "event": "start"}\n')
    (tmp_path / "runs" / "r1" / "config.toml").write_text(cfgmod.to_toml(cfgmod.DEFAULTS.replace(seed=1)))
    (tmp_path / "runs" / "latest").symlink_to("r1")
    res = CliRunner().invoke(app, ["post-eval"])
    assert "post-eval: using the latest run runs/r1" in res.output, res.output

"""Multi-objective evolution (NSGA-II): a fake evaluator with a known front, the output files, the
single-objective golden schema, plots, and real short runs (determinism across num_worlds)."""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import random
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.cli import app
from dse_cli.errors import ConfigError, DseError
from dse_cli.evolution.ea import Evolution, Individual
from dse_cli.evolution.pareto import non_dominated
from dse_cli.genome import genome_from_dict
from dse_cli.genome.canonical import canonical_key
from dse_cli.pictures import plots
from dse_cli.records import DONE, FAIL, TIMING, EvalRequest, EvalResult
from dse_cli.run import evolve as run
from dse_cli.template import load_template

# the files of a single-objective run (the multi-objective columns and keys are absent)
SO_HEADER = ["generation", "evaluations", "re_evaluations", "failures", "failures_fail", "failures_timeout",
             "failures_crash", "retries", "restarts", "timeouts",
             "clones_merged", "distinct_genomes",
             "fitness_min", "fitness_max", "fitness_mean", "fitness_std", "fitness_median", "best_uid", "best_age",
             "best_num_evals", "hall_of_fame_uid", "hall_of_fame_fitness", "hall_of_fame_num_evals",
             "wall_s", "evals_per_s"]
SO_HOF_KEYS = ["format", "version", "individuals"]
SO_ENTRY_KEYS = ["uid", "birth", "age", "fitness", "std", "num_evals", "samples", "failures", "genome"]
MO_EXTRA = ["distance_min", "distance_max", "distance_mean", "collision_time_min", "collision_time_max",
            "collision_time_mean", "hypervolume"]
SMALL = {"world": "arena_gate", "num_population": 6, "num_generations": 3, "time_eval": 3.0, "seed": 42}
MO = "distance,collision_time"


@functools.cache
def loose_spec():
    spec = load_template().spec
    return dataclasses.replace(spec, max_transitions=10**6, max_transitions_same=10**6)


def point(genome: dict) -> tuple[float, float]:
    """(distance, collision_time) of a genome: u = transitions / 10 and q = the fraction of '<' guards put
    it at q * (u, ...) under the known front collision_time = 1 - sqrt(1 - distance²), on it when q = 1.
    The transitions are those of its canonical form (reachable, able to fire): a fitness of the machine,
    as the EA assumes when it merges clones."""
    _, states = json.loads(canonical_key(genome_from_dict(genome, loose_spec(), "genome")))
    ts = [guard for _, trans in states for guard, _ in trans]
    u = min(len(ts), 10) / 10
    q = sum("<" in g for g in ts) / len(ts) if ts else 1.0
    q = 0.5 + 0.5 * q
    return q * u, 1.0 - q * math.sqrt(1.0 - u * u)


class FrontEvaluator:
    def __init__(self, fail: set[int] | None = None) -> None:
        self.fail = fail or set()
        self.counters = {"retries": 0, "restarts": 0, "timeouts": 0}

    def evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]:
        out = []
        for r in requests:
            if r.uid in self.fail:
                out.append(EvalResult(r.uid, r.index, FAIL, message="injected"))
                continue
            d, c = point(r.genome)
            out.append(EvalResult(r.uid, r.index, DONE, d - c, objectives={"distance": d, "collision_time": c}))
        return out


def make_cfg(**over):
    base = {"seed": 3, "num_population": 20, "num_generations": 100, "num_re_eval": 2, "objectives": MO,
            "time_eval": 1.0}
    return cfgmod.load(None, {**base, **over}, cwd=Path("/nonexistent"))


@pytest.fixture(scope="module")
def tmpl():
    return load_template()


def evolve(cfg, tmpl, evaluator=None, gens=None) -> Evolution:
    evo = Evolution(cfg, tmpl)
    evaluator = evaluator or FrontEvaluator()
    for _ in range(cfg.num_generations + 1 if gens is None else gens):
        evo.step(evaluator)
    return evo


def test_nsga2_finds_the_known_front(tmpl):
    state = random.getstate()
    evo = evolve(make_cfg(), tmpl)
    assert random.getstate() == state  # only the run's own rng is used
    front = evo.hall_of_fame_json()["individuals"]
    on = 0
    for e in front:  # no member beats the known front; most are on it (0 to 10 live transitions, all "<")
        d, c = e["objectives"]["distance"], e["objectives"]["collision_time"]
        known = 1.0 - math.sqrt(1.0 - d * d)
        assert c >= known - 1e-12
        on += c == pytest.approx(known, abs=1e-12) and all("<" in t["guard"] for t in e["genome"]["transitions"])
    assert len(front) >= 8 and on >= len(front) // 2, (on, len(front))
    ds = [e["objectives"]["distance"] for e in front]
    assert ds == sorted(ds, reverse=True)  # best in the first objective first
    assert evo.rows[-1].extra["hypervolume"] > evo.rows[0].extra["hypervolume"]
    assert evo.rows[-1].best_uid == front[0]["uid"]


def test_multi_objective_run_is_deterministic_and_resumes_exactly(tmpl):
    cfg = make_cfg(num_generations=6)
    a, b = evolve(cfg, tmpl), evolve(cfg, tmpl)
    assert a.hall_of_fame_json() == b.hall_of_fame_json()
    assert [r.extra for r in a.rows] == [r.extra for r in b.rows]
    first = evolve(cfg, tmpl, gens=3)
    resumed = Evolution(cfg, tmpl, state=json.loads(json.dumps(first.checkpoint(), sort_keys=True)))
    for _ in range(4):
        resumed.step(FrontEvaluator())
    assert resumed.hall_of_fame_json() == a.hall_of_fame_json()
    assert [(r.best_uid, r.extra) for r in resumed.rows] == [(r.best_uid, r.extra) for r in a.rows]


def test_failures_add_no_sample_and_rank_last(tmpl):
    evo = evolve(make_cfg(num_generations=0, num_population=6), tmpl, FrontEvaluator(fail={1, 4}))
    assert [i.uid for i in evo.population[-2:]] == [1, 4]
    assert all(not i.objective_samples and i.failures == 1 for i in evo.population[-2:])
    assert all(len(i.objective_samples) == 1 for i in evo.population[:-2])
    assert {e["uid"] for e in evo.hall_of_fame_json()["individuals"]}.isdisjoint({1, 4})
    assert evo.rows[0].failures == 2


def test_selection_order_front_then_crowding(tmpl):
    evo = Evolution(make_cfg(num_population=4), tmpl)
    vectors = {0: [1.0, 1.0], 1: [2.0, 2.0], 2: [3.0, 3.0], 3: [1.5, 3.0], 4: [0.5, 0.5], 5: [2.5, 2.0]}
    inds = [Individual(uid, {}, 0, [0.0], objective_samples=[v]) for uid, v in vectors.items()]
    inds.append(Individual(6, {}, 0, [], failures=1))
    # fronts (max distance, min collision): {0, 2, 4, 5}, then {1} (5 dominates it), then {3} (1 dominates it);
    # within front 0 the extremes 2 and 4 (infinite crowding distance, then uid), then 5 (0.8) before 0 (0.7)
    assert [i.uid for i in evo.survival.select(inds, [], 5)] == [2, 4, 5, 0, 1]
    assert [i.uid for i in evo.survival.select(inds, [], 7)] == [2, 4, 5, 0, 1, 3, 6]  # no samples: last
    assert [i.uid for i in evo.survival.select(inds, [], 3)] == [2, 4, 5]


def test_single_objective_files_keep_their_schema(tmpl):
    from tests.test_evolution import FakeEvaluator

    cfg = cfgmod.load(None, {"seed": 7, "num_population": 6, "num_generations": 2}, cwd=Path("/nonexistent"))
    assert cfg.objectives == "" and cfg.hv_reference == ""
    evo = evolve(cfg, tmpl, FakeEvaluator())
    assert run.stats_csv(evo.rows).splitlines()[0].split(",") == SO_HEADER
    hof = evo.hall_of_fame_json()
    assert list(hof) == SO_HOF_KEYS and all(list(e) == SO_ENTRY_KEYS for e in hof["individuals"])
    assert evo.objectives is None and all(not r.extra for r in evo.rows)


def test_multi_objective_files(tmpl):
    evo = evolve(make_cfg(num_generations=3), tmpl)
    header = run.stats_csv(evo.rows).splitlines()[0].split(",")
    assert header == SO_HEADER[:-2] + MO_EXTRA + SO_HEADER[-2:]
    hof = evo.hall_of_fame_json()
    assert hof["objectives"] == {"distance": "max", "collision_time": "min"} and hof["hv_reference"] == [-1.0, 2.0]
    assert all(list(e) == SO_ENTRY_KEYS[:-1] + ["objectives", "objective_samples", "genome"]
               for e in hof["individuals"])


def test_unknown_objective_is_a_config_error(tmpl):
    with pytest.raises(ConfigError, match=r"objectives: 'distanse'.*did you mean 'distance'.*known: distance, "
                                          r"collision_time"):
        Evolution(make_cfg(objectives="distanse,collision_time"), tmpl)
    with pytest.raises(ConfigError, match="gate_passes"):  # the driver fitness has no gate passes
        Evolution(make_cfg(objectives="distance,gate_passes"), tmpl)
    assert Evolution(make_cfg(objectives="distance,gate_passes", fitness="gate"), tmpl).objectives is not None


def test_bad_objective_on_the_command_line_exits_2_with_one_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["evolve", "--objectives", "distance,colision_time", "--dry-run",
                                   "--run-dir", str(tmp_path / "r")])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "objectives" in lines[0] and "collision_time" in lines[0], res.output


def write_front(path: Path, names: dict[str, str], points: list[list[float]]) -> Path:
    entries = [{"uid": k, "objectives": dict(zip(names, p)), "genome": {}} for k, p in enumerate(points)]
    path.write_text(json.dumps({"format": "dse-hall-of-fame", "version": 1, "objectives": names,
                                "individuals": entries}))
    return path


def png_ok(path: Path) -> None:
    import matplotlib.image

    img = matplotlib.image.imread(path)
    assert img.shape[0] > 100 and img.shape[1] > 100 and img.std() > 0.02


def test_plot_front_2d_3d_and_errors(tmp_path):
    two = write_front(tmp_path / "two.json", {"distance": "max", "collision_time": "min"},
                      [[3.0, 2.0], [2.0, 1.0], [1.0, 0.0]])
    png_ok(plots.plot_front(two, tmp_path / "two.png"))
    three = write_front(tmp_path / "three.json", {"distance": "max", "collision_time": "min", "gate_passes": "max"},
                        [[3.0, 2.0, 0.0], [2.0, 1.0, 1.0], [1.0, 0.0, 2.0]])
    png_ok(plots.plot_front(three, tmp_path / "three.png"))
    png_ok(plots.plot_front(three, tmp_path / "pair.png", ["gate_passes", "distance"]))
    with pytest.raises(DseError, match="not an objective"):
        plots.plot_front(three, tmp_path / "x.png", ["distance", "energy"])
    with pytest.raises(DseError, match="2 or 3"):
        plots.plot_front(three, tmp_path / "x.png", ["distance"])
    single = tmp_path / "single.json"
    single.write_text(json.dumps({"format": "dse-hall-of-fame", "version": 1, "individuals": [{"genome": {}}]}))
    res = CliRunner().invoke(app, ["plot-front", str(single)])
    assert res.exit_code == 2 and "not a multi-objective run" in res.output


# --- real worlds ---------------------------------------------------------------------------------------------


def evolve_in_process(run_dir: Path, **flags) -> Path:
    cfg = cfgmod.load(None, {**SMALL, **flags}, cwd=Path("/nonexistent"))
    run.execute(run.plan(cfg, run_dir))
    return run_dir


def results_of(run_dir: Path) -> tuple[list[dict], str]:
    rows = [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader((run_dir / "stats.csv").open())]
    return rows, (run_dir / "hall_of_fame.json").read_text()


@pytest.fixture(scope="module")
def mo_run(tmp_path_factory) -> Path:
    return evolve_in_process(tmp_path_factory.mktemp("mo") / "r", objectives=MO)


@pytest.mark.sim
def test_real_multi_objective_run_writes_columns_and_a_front(mo_run):
    rows = list(csv.DictReader((mo_run / "stats.csv").open()))
    assert list(rows[0]) == SO_HEADER[:-2] + MO_EXTRA + SO_HEADER[-2:]
    assert all(float(r["hypervolume"]) >= 0 and float(r["distance_max"]) > 0 for r in rows)
    hof = json.loads((mo_run / "hall_of_fame.json").read_text())
    front = [[e["objectives"]["distance"], e["objectives"]["collision_time"]] for e in hof["individuals"]]
    assert front and non_dominated(front, ("max", "min")) == list(range(len(front)))
    for e in hof["individuals"]:
        assert len(e["objective_samples"]) == len(e["samples"]) == e["num_evals"] - e["failures"]
    res = CliRunner().invoke(app, ["test-eval", str(mo_run / "hall_of_fame.json"), "--rank", str(len(front)),
                                   "--world", "arena_gate", "--time-eval", "1", "--seed", "1"])
    assert res.exit_code == 0, res.output


@pytest.mark.sim
def test_real_multi_objective_run_is_the_same_on_two_worlds(mo_run, tmp_path):
    assert results_of(evolve_in_process(tmp_path / "r", objectives=MO, num_worlds=2)) == results_of(mo_run)


@pytest.mark.sim
def test_real_single_objective_run_keeps_its_schema(tmp_path):
    d = evolve_in_process(tmp_path / "r", num_generations=1)
    assert (d / "stats.csv").read_text().splitlines()[0].split(",") == SO_HEADER
    hof = json.loads((d / "hall_of_fame.json").read_text())  # the end of evolve adds the post-evaluation
    assert list(hof) == SO_HOF_KEYS and all(list(e) == [*SO_ENTRY_KEYS, "post_eval"] for e in hof["individuals"])


@pytest.mark.sim
def test_plot_front_and_plot_stats_of_a_real_run(mo_run, tmp_path):
    res = CliRunner().invoke(app, ["plot-front", str(mo_run), "--output", str(tmp_path / "front.png")])
    assert res.exit_code == 0, res.output
    png_ok(tmp_path / "front.png")
    res = CliRunner().invoke(app, ["plot-stats", str(mo_run), "-o", str(tmp_path / "stats.png")])
    assert res.exit_code == 0, res.output
    png_ok(tmp_path / "stats.png")
    assert plots.stats_objectives([plots.load_stats(mo_run)]) == ["distance", "collision_time"]


@pytest.mark.sim
def test_episode_fills_the_objectives(tmp_path):
    from dse_cli.episodes.assembly import prepare
    from dse_cli.genome import load_genome
    from dse_cli.resources import template
    from dse_cli.run.evaluate import evaluate_genome

    cfg = cfgmod.load(None, {"world": "arena_gate", "time_eval": 2.0, "fitness": "gate"}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    r = evaluate_genome(prep, load_genome(template("example_genome.json"), prep.template.spec), 1).results[0]
    assert r.objectives == {"distance": r.components["distance"], "collision_time": r.components["t_collision"],
                            "gate_passes": r.components["gate_passes"]}


def test_the_progress_line_shows_the_objectives_not_a_scalar_best(tmpl):
    from dse_cli.cli.evolve import progress_scores

    evo = evolve(make_cfg(num_generations=2), tmpl)
    row = evo.rows[-1]
    text = progress_scores(row, evo.objectives)
    assert not text.startswith("best") and "fitness" not in text
    assert f"distance max {row.extra['distance_max']:.3f}" in text
    assert f"collision_time min {row.extra['collision_time_min']:.3f}" in text
    assert f"hypervolume {row.extra['hypervolume']:.3f}" in text and row.extra["hypervolume"] > 0
    single = Evolution(cfgmod.load(None, {"seed": 1, "num_population": 4}, cwd=Path("/nonexistent")), tmpl)
    assert progress_scores(single.step(FrontEvaluator()), None).startswith("best ")


@pytest.mark.sim
def test_the_report_shows_the_objectives_and_the_front(mo_run, tmp_path):
    import shutil

    from dse_cli.pictures.report import write_report

    d = tmp_path / "r"
    shutil.copytree(mo_run, d)
    page = write_report(d, time_eval=1.0).read_text()
    assert "Objectives and the Pareto front" in page and "hypervolume reference" in page
    assert "<td>distance</td><td>maximised</td><td>-1.0</td>" in page
    assert "<td>collision_time</td><td>minimised</td><td>4.0</td>" in page  # time_eval 3 s + 1
    assert "<th>distance</th><th>collision_time</th>" in page  # the hall of fame lists each entry's objectives
    png_ok(d / "report" / "front.png")

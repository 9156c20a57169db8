"""The report answers "does it do the task?": task columns on fresh seeds in the hall of fame, collision
time explained, and the best drawn on its representative (median) fresh seed, which reproduces that
post-evaluation's fitness; the curve of a real run ends at the best the run reports."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.pictures import behaviour_plot as bp
from dse_cli.pictures import curves, picture, representative
from dse_cli.run import evolve as run

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def gate_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny real run in the gate world, post-evaluated on 3 fresh seeds."""
    path = tmp_path_factory.mktemp("task") / "run"
    cfg = cfgmod.load(None, {"world": "arena_gate", "fitness": "gate", "num_population": 4, "num_generations": 1,
                             "time_eval": 3.0, "seed": 5, "num_post_eval": 3, "size_hall_of_fame": 2},
                      cwd=Path("/nonexistent"))
    run.execute(run.plan(cfg, path))
    return path


def test_report_shows_task_columns_and_draws_the_median_fresh_seed(gate_run, monkeypatch):
    from dse_cli.pictures.report import write_report

    drawn = []
    real = bp.plot_behaviour
    monkeypatch.setattr(bp, "plot_behaviour", lambda rec, out, **kw: (drawn.append((rec, kw)), real(rec, out, **kw))[1])
    page = write_report(gate_run).read_text()
    assert "gate passes / evaluation, fresh seeds" in page and "t_collision (s), fresh seeds" in page
    assert page.count("t_collision: seconds in contact or with a lidar return ≤ 0.2 m") == 1
    hof = json.loads((gate_run / "hall_of_fame.json").read_text())["individuals"]
    fresh = [e for e in hof if e["post_eval"]["kinematic"]["num_evals"]]
    best = max(fresh, key=lambda e: e["post_eval"]["kinematic"]["fitness"])
    seed, k, fitness, n = representative.median_seed(gate_run, 5, best, "kinematic")
    samples = best["post_eval"]["kinematic"]["samples"]
    assert n == 3 and fitness == statistics.median(samples)
    (rec, kw), = drawn
    assert rec.seeds == [seed]
    assert rec.fitness[0] == pytest.approx(fitness, abs=1e-9)  # the drawn episode is that post-evaluation
    assert f"median seed {k + 1}/3" in kw["title"] and "fresh-seed fitness" in kw["title"]
    assert f"fresh seed {k + 1} of 3, the median one" in page


def test_real_run_curve_ends_at_the_reported_best(gate_run):
    import matplotlib

    hof = json.loads((gate_run / "hall_of_fame.json").read_text())["individuals"]
    with matplotlib.rc_context(picture.style()):
        fig = curves.stats_figure([gate_run])
    (best,) = [ln for ln in fig.axes[0].get_lines() if ln.get_label() == curves.BEST_LABEL]
    assert best.get_ydata()[-1] == pytest.approx(hof[0]["fitness"])
    assert any(ln.get_label().startswith("post-evaluated best (fresh seeds)") for ln in fig.axes[0].get_lines())


def test_bare_plot_behaviour_writes_into_the_run_directory(gate_run, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from dse_cli.cli import app

    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["plot-behaviour", str(gate_run), "--time-eval", "1"])
    assert res.exit_code == 0, res.output
    assert (gate_run / "behaviour.png").is_file() and not (tmp_path / "behaviour.png").exists()


# east to the central wall, south along it until the gap opens on the left, east through the gate, and back
GATE_RUNNER = {"format": "dse-fsm", "version": 1, "behaviour_set": "basic_4", "start": "east",
               "states": {"east": {"behaviour": "forward"}, "turn_s": {"behaviour": "right"},
                          "south": {"behaviour": "forward"}, "turn_e": {"behaviour": "left"},
                          "through": {"behaviour": "forward"}, "around": {"behaviour": "left"}},
               "transitions": [{"from": "east", "to": "turn_s", "guard": "front < 0.35"},
                               {"from": "turn_s", "to": "south", "guard": "time_state > 3.9"},
                               {"from": "south", "to": "turn_e", "guard": "left > 0.42"},
                               {"from": "turn_e", "to": "through", "guard": "time_state > 3.9"},
                               {"from": "through", "to": "around", "guard": "front < 0.35"},
                               {"from": "around", "to": "east", "guard": "time_state > 7.85"}]}


@pytest.mark.parametrize("seed", [3, 1])  # seed 3: two gate passes; seed 1: 17 s near a wall
def test_behaviour_marks_agree_with_the_fitness(seed):
    from dse_cli.episodes.assembly import prepare
    from dse_cli.genome import genome_from_dict

    cfg = cfgmod.load(None, {"world": "arena_gate", "fitness": "gate", "time_eval": 60.0, "seed": seed},
                      cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    rec = bp.record(prep, genome_from_dict(GATE_RUNNER, prep.template.spec, "test"), seed)
    comps = rec.components[0]
    assert len(bp.gate_passes(rec, 0)) == comps["gate_passes"]
    close, contact = bp.lidar_close(rec, 0), rec.column(0, "contact")
    either = sum(1 for c, n in zip(contact, close) if c or n) * rec.time_cycle
    assert either == pytest.approx(comps["t_collision"], abs=2 * rec.time_cycle)
    assert comps["gate_passes"] == (2 if seed == 3 else 0) and (seed == 3 or comps["t_collision"] > 5)


def test_test_eval_says_what_t_collision_counts(gate_run):
    from conftest import cli

    r = cli("test-eval", str(gate_run), "--time-eval", "2", "--seed", "1")
    assert r.exit_code == 0, r.output
    assert any(ln.split()[:1] == ["repeat"] and "t_collision" in ln.split()
               for ln in r.stdout.splitlines())  # the table has the column ...
    note = representative.collision_note(0.2)
    assert [ln for ln in r.stdout.splitlines() if ln.strip() == note]  # ... and the one line that explains it

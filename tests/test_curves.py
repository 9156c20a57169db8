"""plot-stats curves: the best line is the hall of fame's rank 1 (what a run reports), the fresh-seed
best is marked, --aggregate refuses runs whose settings differ, and more than 8 lines stay distinct."""

from __future__ import annotations

import math
import random
from itertools import combinations
from pathlib import Path

import matplotlib
import pytest
from conftest import lab
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.cli import app
from dse_cli.errors import DseError
from dse_cli.evolution.ea import Evolution
from dse_cli.pictures import curves, picture
from dse_cli.records import DONE, EvalRequest, EvalResult
from dse_cli.run.evolve import stats_csv
from dse_cli.run.outputs import stats_header
from dse_cli.template import load_template


class LuckyEvaluator:
    """Fitness: the genome's transitions plus a large seed-derived noise, so a one-sample individual
    is often lucky (the population's highest mean) and a re-evaluated one falls back."""

    counters = {"retries": 0, "restarts": 0, "timeouts": 0}

    def evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]:
        return [EvalResult(r.uid, r.index, DONE, len(r.genome["transitions"]) + random.Random(r.seed).gauss(0, 3))
                for r in requests]


def write_run(path: Path, **over) -> Path:
    """A run directory of a real (fake-evaluated) evolution: config.toml, stats.csv, hall of fame."""
    import json

    path.mkdir(parents=True)
    settings = {"seed": 3, "num_population": 8, "num_generations": 6, "num_re_eval": 2, "size_hall_of_fame": 4,
                "world": "arena_gate", "fitness": "gate", **over}
    gens = settings.pop("gens", settings["num_generations"] + 1)
    cfg = cfgmod.load(None, settings, cwd=path)
    evo = Evolution(cfg, load_template())
    for _ in range(gens):
        evo.step(LuckyEvaluator())
    (path / "stats.csv").write_text(stats_csv(evo.rows))
    (path / "hall_of_fame.json").write_text(json.dumps(evo.hall_of_fame_json()))
    (path / "config.toml").write_text("".join(f"{k} = {json.dumps(v)}\n" for k, v in settings.items()))
    return path


@pytest.fixture(scope="module")
def one(tmp_path_factory) -> Path:
    return write_run(tmp_path_factory.mktemp("curves") / "run")


def figure(*args, **kw):
    with matplotlib.rc_context(picture.style()):
        return curves.stats_figure(*args, **kw)


def lines_by_label(fig) -> dict[str, object]:
    return {ln.get_label(): ln for ax in fig.axes for ln in ax.get_lines()}


def test_stats_csv_records_the_hall_of_fame_rank_1(one):
    import json

    df = curves.load_stats(one)
    hof = json.loads((one / "hall_of_fame.json").read_text())["individuals"][0]
    assert {"hall_of_fame_uid", "hall_of_fame_fitness", "hall_of_fame_num_evals"} <= set(df.columns)
    last = df.iloc[-1]
    assert (last["hall_of_fame_uid"], last["hall_of_fame_num_evals"]) == (hof["uid"], hof["num_evals"])
    assert last["hall_of_fame_fitness"] == pytest.approx(hof["fitness"])
    # the population's highest mean is a lucky single sample at least once: not the reported best
    assert (df["fitness_max"] > df["hall_of_fame_fitness"] + 1e-9).any()


def test_best_line_ends_at_the_reported_best_and_marks_the_fresh_seed_best(one, tmp_path):
    import json
    import shutil

    run = tmp_path / "run"
    shutil.copytree(one, run)
    hof = json.loads((run / "hall_of_fame.json").read_text())["individuals"]
    (run / "post_eval.csv").write_text("rank,uid,fitness_run,num_evals_run,fitness_post,std_post,num_post\n"
                                       f"1,{hof[0]['uid']},{hof[0]['fitness']},3,1.25,0.5,10\n"
                                       f"2,{hof[1]['uid']},{hof[1]['fitness']},3,1.5,0.5,10\n")
    fig = figure([run])
    lines = lines_by_label(fig)
    best = lines[curves.BEST_LABEL]
    assert best.get_ydata()[-1] == pytest.approx(hof[0]["fitness"])
    assert max(best.get_ydata()[-1:]) <= hof[0]["fitness"] + 1e-12
    assert curves.HIGHEST_LABEL not in lines  # a new run does not draw the lucky line
    star = [k for k in lines if k.startswith("post-evaluated best (fresh seeds): 1.5, rank 2, 10 seeds")]
    assert len(star) == 1 and lines[star[0]].get_ydata()[0] == 1.5
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert any(f"({hof[0]['num_evals']} samples)" in t for t in texts)  # the rank 1's sample count


def test_old_stats_csv_is_drawn_with_its_highest_mean_and_a_note(one, tmp_path):
    import pandas as pd

    df = pd.read_csv(one / "stats.csv").drop(columns=["hall_of_fame_uid", "hall_of_fame_fitness",
                                                      "hall_of_fame_num_evals"])
    old = tmp_path / "old.csv"
    df.to_csv(old, index=False)
    notes: list[str] = []
    fig = figure([old], note=notes.append)
    assert curves.HIGHEST_LABEL in lines_by_label(fig)
    assert len(notes) == 1 and "no hall_of_fame_fitness" in notes[0]


def test_aggregate_refuses_runs_whose_settings_differ(tmp_path):
    a = write_run(tmp_path / "a", seed=1)
    b = write_run(tmp_path / "b", seed=2, num_population=6, time_eval=10.0)
    with pytest.raises(DseError, match="num_population 8 / 6") as exc:
        figure([a, b], aggregate=True)
    assert "time_eval" in str(exc.value) and "--allow-different" in str(exc.value)
    res = CliRunner().invoke(app, ["plot-stats", str(a), str(b), "--aggregate", "-o", str(tmp_path / "x.png")])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1 and "num_population" in res.output
    assert not (tmp_path / "x.png").exists()
    fig = figure([a, b], aggregate=True, allow_different=True)
    labels = list(lines_by_label(fig))
    assert "differs: num_population 8 / 6" in labels and "differs: time_eval 60.0 / 10.0" in labels
    assert any("t-based 95 %" in t.get_text() for t in fig.axes[0].get_legend().get_texts())
    assert "arena_gate" in fig._suptitle.get_text() and "fitness gate" in fig._suptitle.get_text()
    assert "a" not in fig._suptitle.get_text().split(" · ")[:1]  # no folder name first


def test_aggregate_of_runs_of_different_length_says_where_it_cuts(tmp_path):
    a = write_run(tmp_path / "a", seed=1)
    b = write_run(tmp_path / "b", seed=2, gens=4)
    notes: list[str] = []
    fig = figure([a, b], aggregate=True, note=notes.append)
    assert notes == ["aggregate: drawn up to generation 3, the last all 2 runs have "
                     "(the runs reach generation 6, 3)"]
    assert lines_by_label(fig)[curves.BEST_LABEL + ", mean of 2 runs"].get_xdata()[-1] == 3




def test_palette_stays_distinct_past_eight():
    from matplotlib.colors import to_rgb

    colours = [lab(to_rgb(picture.colour(i))) for i in range(15)]
    assert min(math.dist(p, q) for p, q in combinations(colours, 2)) > 20
    styles = [picture.line_style(i) for i in range(40)]
    assert len(set(styles)) == 40


def test_ten_runs_get_ten_distinct_line_styles(one):
    fig = figure([one] * 10, labels=[f"run {k}" for k in range(10)])
    drawn = [(ln.get_color(), ln.get_linestyle()) for ln in fig.axes[0].get_lines()
             if ln.get_label().startswith("run ")]
    assert len(drawn) == 10 and len(set(drawn)) == 10


def test_header_has_the_columns_before_the_timing_ones():
    cols = stats_header([])
    assert cols.index("hall_of_fame_num_evals") < cols.index("wall_s")


def test_a_checkpoint_from_before_the_columns_resumes(tmp_path):
    cfg = cfgmod.load(None, {"seed": 3, "num_population": 6, "num_generations": 4}, cwd=tmp_path)
    evo = Evolution(cfg, load_template())
    for _ in range(2):
        evo.step(LuckyEvaluator())
    state = evo.checkpoint()
    for row in state["rows"]:
        for key in ("hall_of_fame_uid", "hall_of_fame_fitness", "hall_of_fame_num_evals"):
            del row[key]
    resumed = Evolution(cfg, load_template(), state=state)
    assert [r.hall_of_fame_uid for r in resumed.rows] == [-1, -1]
    resumed.step(LuckyEvaluator())
    assert resumed.rows[-1].hall_of_fame_uid == resumed.hall_of_fame[0].uid

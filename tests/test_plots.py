"""dse_cli.pictures.plots: fitness plots from stats.csv and FSM graphs with the real matplotlib and Graphviz `dot`."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from dse_cli.errors import DseError, GenomeError
from dse_cli.genome import genome_from_dict, load_genome
from dse_cli.pictures import plots
from dse_cli.resources import data_dir
from dse_cli.template import load_template

HEADER = ("generation,evaluations,re_evaluations,failures,retries,restarts,timeouts,fitness_min,fitness_max,"
          "fitness_mean,fitness_std,fitness_median,best_uid,best_age,best_num_evals,wall_s,evals_per_s")


def dot(*lines: str) -> str:
    """DOT source as the graphviz package writes it: one tab-indented statement per line."""
    return "digraph fsm {\n" + "".join(f"\t{line}\n" for line in lines) + "}\n"


EXAMPLE_DOT = dot(
    "graph [fontname=Helvetica rankdir=LR]",
    "node [fontname=Helvetica shape=ellipse]",
    "edge [fontname=Helvetica fontsize=10]",
    '__start [label="" shape=point width=0.12]',
    r'cruise [label="cruise\nforward" peripheries=2 style=bold]',
    r'turn_left [label="turn_left\nleft"]',
    r'turn_right [label="turn_right\nright"]',
    r'reverse [label="reverse\nbackward"]',
    "__start -> cruise",
    'cruise -> reverse [label="1: front < 0.2"]',
    'cruise -> turn_left [label="2: front < 0.45"]',
    'cruise -> turn_right [label="3: left < 0.18"]',
    'turn_left -> cruise [label="1: front > 0.8"]',
    'turn_left -> cruise [label="2: time_state > 4.0"]',
    'turn_right -> cruise [label="1: time_state > 0.6"]',
    'reverse -> turn_left [label="1: time_state > 0.8"]',
)

HAND_DOT = dot(
    r'graph [fontname=Helvetica label="my \"best\" C:\\fsm\n(1 unreachable state not drawn)" labelloc=t '
    r'rankdir=LR]',
    "node [fontname=Helvetica shape=ellipse]",
    "edge [fontname=Helvetica fontsize=10]",
    '__start [label="" shape=point width=0.12]',
    r'go_ahead [label="go_ahead\nforward" peripheries=2 style=bold]',
    r'back_off [label="back_off\nbackward"]',
    "__start -> go_ahead",
    'go_ahead -> back_off [label="1: front < 0.3"]',
    'back_off -> go_ahead [label="1: time_state > 1.5"]',
    'go_ahead -> go_ahead [label="2: time_state > 9.0"]',
)


@pytest.fixture(scope="module")
def tmpl():
    return load_template()


@pytest.fixture
def run_dir(small_run: Path) -> Path:
    """One real (tiny) evolution run: the session's shared one (tests/conftest.py), only read here."""
    return small_run


@pytest.fixture
def example(tmpl):
    return load_genome(data_dir("templates") / "example_genome.json", tmpl.spec)


@pytest.fixture
def hand_built(tmpl):
    return genome_from_dict({
        "format": "dse-fsm", "version": 1, "behaviour_set": "basic_4", "start": "go_ahead",
        "states": {"go_ahead": {"behaviour": "forward"}, "back_off": {"behaviour": "backward"},
                   "lost_state_2": {"behaviour": "left"}},
        "transitions": [
            {"from": "go_ahead", "to": "back_off", "guard": "front < 0.3"},
            {"from": "back_off", "to": "go_ahead", "guard": "time_state > 1.5"},
            {"from": "lost_state_2", "to": "go_ahead", "guard": "left < 0.5"},
            {"from": "go_ahead", "to": "go_ahead", "guard": "time_state > 9.0"},
        ],
    }, tmpl.spec, "hand-built")


def write_stats(path: Path, rows: list[tuple[int, float, float, float]], header: str = HEADER) -> Path:
    """A stats.csv with (generation, fitness_max, fitness_mean, fitness_std) rows, the other columns filler."""
    lines = [header]
    for gen, best, mean, std in rows:
        lines.append(f"{gen},6,0,0,0,0,0,{mean - std},{best},{mean},{std},{mean},1,0,1,0.1,60.0")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def assert_png(path: Path, min_size: int = 50) -> None:
    import matplotlib.image

    pixels = matplotlib.image.imread(str(path))
    assert pixels.shape[0] > min_size and pixels.shape[1] > min_size
    assert float(pixels[..., :3].std()) > 0, "the image is blank"


def no_temp_files(folder: Path) -> bool:
    return not [p for p in folder.iterdir() if p.name.endswith(".tmp")]


# --- fsm_dot -------------------------------------------------------------------------------------------------


def test_fsm_dot_golden_example(example):
    assert plots.fsm_dot(example) == EXAMPLE_DOT


def test_fsm_dot_golden_hand_built(hand_built):
    assert plots.fsm_dot(hand_built, 'my "best" C:\\fsm') == HAND_DOT


def test_fsm_dot_marks_start_leaves_out_unreachable_and_numbers_edges_per_source(hand_built):
    text = plots.fsm_dot(hand_built)
    assert "\t__start -> go_ahead\n" in text
    assert '\tgo_ahead [label="go_ahead\\nforward" peripheries=2 style=bold]\n' in text
    assert "lost_state_2" not in text and 'label="(1 unreachable state not drawn)"' in text
    assert '\tgo_ahead -> go_ahead [label="2: time_state > 9.0"]\n' in text
    assert plots.fsm_dot(hand_built) == text


def test_fsm_graph_is_a_graphviz_digraph_that_quotes_keywords(tmpl, tmp_path):
    import graphviz

    g = genome_from_dict({"format": "dse-fsm", "version": 1, "behaviour_set": "basic_4", "start": "node",
                          "states": {"node": {"behaviour": "forward"}, "edge": {"behaviour": "left"}},
                          "transitions": [{"from": "node", "to": "edge", "guard": "front < 0.3"}]}, tmpl.spec, "kw")
    graph = plots.fsm_graph(g, look=plots.Look(72, (3.0, 2.0)))
    assert isinstance(graph, graphviz.Digraph)
    assert '\t"node" -> "edge" [label="1: front < 0.3"]\n' in graph.source  # DOT keywords as names: quoted
    assert 'dpi=72' in graph.source and 'size="3,2!"' in graph.source
    assert_png(plots.plot_fsm(g, tmp_path / "kw.png"))


# --- plot_fsm ------------------------------------------------------------------------------------------------


def test_plot_fsm_png(example, tmp_path):
    out = plots.plot_fsm(example, tmp_path / "fsm.png", "example")
    assert out == tmp_path / "fsm.png"
    assert_png(out)
    assert no_temp_files(tmp_path)


def test_plot_fsm_svg_pdf_dot(example, tmp_path):
    svg = plots.plot_fsm(example, tmp_path / "fsm.svg").read_text()
    assert "<svg" in svg
    for name in ("cruise", "turn_left", "turn_right", "reverse", "front &lt; 0.45"):
        assert name in svg
    assert plots.plot_fsm(example, tmp_path / "fsm.pdf").read_bytes().startswith(b"%PDF")
    assert plots.plot_fsm(example, tmp_path / "fsm.dot").read_text() == EXAMPLE_DOT
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fsm.dot", "fsm.pdf", "fsm.svg"]


def test_plot_fsm_dot_needs_no_binary(example, tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", "")
    assert shutil.which("dot") is None
    assert plots.plot_fsm(example, tmp_path / "g.dot").read_text() == EXAMPLE_DOT


@pytest.mark.parametrize("suffix", [".png", ".svg", ".pdf"])
def test_plot_fsm_missing_dot_writes_source(example, tmp_path, monkeypatch, suffix):
    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None)
    with pytest.raises(plots.MissingDotError) as info:
        plots.plot_fsm(example, tmp_path / f"best{suffix}", "best")
    assert isinstance(info.value, DseError) and info.value.exit_code == 3
    message = str(info.value)
    assert str(tmp_path / "best.dot") in message and "\n" not in message
    assert "apt-get install graphviz" in message and "brew install graphviz" in message
    assert "https://graphviz.org/download/" in message
    assert (tmp_path / "best.dot").read_text() == plots.fsm_dot(example, "best")
    assert not (tmp_path / f"best{suffix}").exists()


def test_plot_fsm_unknown_extension(example, tmp_path):
    with pytest.raises(DseError, match=r"\.png, \.svg, \.pdf, \.dot"):
        plots.plot_fsm(example, tmp_path / "fsm.jpg")
    assert not list(tmp_path.iterdir())


# --- plot_stats ----------------------------------------------------------------------------------------------


def test_plot_stats_one_run_directory(run_dir, tmp_path):
    out = plots.plot_stats([run_dir], tmp_path / "fitness.png")
    assert out == tmp_path / "fitness.png"
    assert_png(out, min_size=300)
    assert no_temp_files(tmp_path)


def test_plot_stats_several_runs_with_labels(run_dir, tmp_path):
    other = write_stats(tmp_path / "b" / "stats.csv", [(0, 0.2, 0.1, 0.05), (1, 0.7, 0.4, 0.1), (2, 0.9, 0.6, 0.2)])
    out = plots.plot_stats([run_dir / "stats.csv", other], tmp_path / "two.png", labels=["real", "hand"])
    assert_png(out, min_size=300)
    svg = plots.plot_stats([run_dir, other], tmp_path / "two.svg").read_text()
    assert "<svg" in svg


def test_plot_stats_aggregate(run_dir, tmp_path):
    a = write_stats(tmp_path / "a.csv", [(0, 0.5, 0.2, 0.1), (1, 0.8, 0.5, 0.1), (2, 0.9, 0.7, 0.1)])
    out = plots.plot_stats([run_dir, a], tmp_path / "agg.png", aggregate=True,
                           allow_different=True)  # a.csv has no config.toml to compare
    assert_png(out, min_size=300)
    assert plots.plot_stats([run_dir, a], tmp_path / "agg.pdf", aggregate=True,
                            allow_different=True).read_bytes().startswith(b"%PDF")


def test_aggregate_stats_exact(tmp_path):
    a = plots.load_stats(write_stats(tmp_path / "a.csv", [(0, 1.0, 0.5, 0.1), (1, 2.0, 1.0, 0.1),
                                                           (2, 3.0, 2.0, 0.1)]))
    b = plots.load_stats(write_stats(tmp_path / "b.csv", [(1, 4.0, 2.0, 0.1), (0, 3.0, 1.5, 0.1)]))
    agg = plots.aggregate_stats([a, b])
    assert list(agg["generation"]) == [0, 1]
    assert list(agg["fitness_max"]) == [2.0, 3.0]
    assert list(agg["fitness_mean"]) == [1.0, 1.5]
    # two runs differing by 2: sd = sqrt(2), half-width = t_{0.975, 1} * sqrt(2) / sqrt(2), t_{0.975, 1} = 12.7062
    t1 = 12.706204736174705
    assert agg["fitness_max_ci"].tolist() == pytest.approx([t1, t1])
    assert agg["fitness_mean_ci"].tolist() == pytest.approx([t1 * math.sqrt(0.5) / math.sqrt(2)] * 2)


def test_aggregate_band_is_t_based_for_five_runs(tmp_path):
    # fitness_max 1..5 in generation 0: mean 3, s = sqrt(2.5), t_{0.975, 4} = 2.776445105
    frames = [plots.load_stats(write_stats(tmp_path / f"{k}.csv", [(0, float(k), 0.5, 0.1)])) for k in range(1, 6)]
    agg = plots.aggregate_stats(frames)
    assert agg["fitness_max"].tolist() == [3.0]
    assert agg["fitness_max_ci"].tolist() == pytest.approx([2.776445105 * math.sqrt(2.5) / math.sqrt(5)])
    assert agg["fitness_mean_ci"].tolist() == [0.0]


def test_load_stats_sorts_and_keeps_last_duplicate(tmp_path):
    df = plots.load_stats(write_stats(tmp_path / "s.csv", [(1, 2.0, 1.0, 0.1), (0, 1.0, 0.5, 0.1),
                                                            (1, 2.5, 1.2, 0.1)]))
    assert list(df["generation"]) == [0, 1]
    assert list(df["fitness_max"]) == [1.0, 2.5]


def test_plot_stats_svg_and_pdf(run_dir, tmp_path):
    assert "<svg" in plots.plot_stats([run_dir], tmp_path / "f.svg").read_text()
    assert plots.plot_stats([run_dir], tmp_path / "f.pdf").read_bytes().startswith(b"%PDF")


def test_plot_stats_missing_columns(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("generation,fitness_max,other\n0,1.0,2\n")
    with pytest.raises(DseError) as info:
        plots.plot_stats([bad], tmp_path / "out.png")
    assert str(info.value) == f"{bad}: not a dse stats file: missing columns fitness_mean, fitness_std"
    assert not (tmp_path / "out.png").exists()


def test_plot_stats_empty_and_header_only(tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(DseError, match="empty.csv: empty"):
        plots.plot_stats([empty], tmp_path / "out.png")
    header_only = write_stats(tmp_path / "h.csv", [])
    with pytest.raises(DseError, match="h.csv: no generations"):
        plots.plot_stats([header_only], tmp_path / "out.png")


def test_plot_stats_missing_inputs(tmp_path):
    with pytest.raises(DseError, match="nope.csv: no such file"):
        plots.plot_stats([tmp_path / "nope.csv"], tmp_path / "out.png")
    (tmp_path / "notarun").mkdir()
    with pytest.raises(DseError, match="notarun: no stats.csv"):
        plots.plot_stats([tmp_path / "notarun"], tmp_path / "out.png")


def test_plot_stats_unknown_extension(run_dir, tmp_path):
    with pytest.raises(DseError) as info:
        plots.plot_stats([run_dir], tmp_path / "out.jpeg")
    assert "'.jpeg'" in str(info.value) and ".png, .svg, .pdf" in str(info.value)


def test_plot_stats_aggregate_needs_two_runs(run_dir, tmp_path):
    with pytest.raises(DseError, match="at least 2 runs"):
        plots.plot_stats([run_dir], tmp_path / "out.png", aggregate=True)


def test_plot_stats_labels_must_match_inputs(run_dir, tmp_path):
    with pytest.raises(DseError, match="1 label"):
        plots.plot_stats([run_dir, run_dir], tmp_path / "out.png", labels=["one"])


# --- genome_source -------------------------------------------------------------------------------------------


def test_genome_source_genome_file(tmpl, example):
    genome, title = plots.genome_source(data_dir("templates") / "example_genome.json", tmpl)
    assert genome == example
    assert title == "example_genome.json"


def test_genome_source_hall_of_fame_and_run_dir(tmpl, run_dir):
    hof = run_dir / "hall_of_fame.json"
    entries = json.loads(hof.read_text())["individuals"]
    genome, title = plots.genome_source(hof, tmpl, rank=2)
    assert genome == genome_from_dict(entries[1]["genome"], tmpl.spec, "expected")
    fresh = entries[1]["post_eval"]["kinematic"]  # the fresh-seed fitness first, as post-eval printed it
    assert title == (f"hall_of_fame.json rank 2 (uid {entries[1]['uid']}, fresh-seed fitness {fresh['fitness']:.4g} "
                     f"on {fresh['num_evals']} seeds (kinematic), in-run {entries[1]['fitness']:.4g})")
    genome, title = plots.genome_source(run_dir, tmpl)
    assert genome == genome_from_dict(entries[0]["genome"], tmpl.spec, "expected")
    assert title.startswith("run/hall_of_fame.json rank 1 (uid ")


def test_genome_source_errors(tmpl, run_dir, tmp_path):
    with pytest.raises(GenomeError, match="out of range"):
        plots.genome_source(run_dir, tmpl, rank=99)
    with pytest.raises(DseError, match="no hall_of_fame.json"):
        plots.genome_source(tmp_path, tmpl)
    with pytest.raises(GenomeError, match="missing.json: no such file"):
        plots.genome_source(tmp_path / "missing.json", tmpl)

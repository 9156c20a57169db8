"""Pictures to a published standard: the behaviour plot's legend (reachable states, always the start
state), colours that stay distinct past 8 states, contact and lidar proximity apart, gate passes
marked, the end on top, the GIF trail coloured by state; FSM drawings without unreachable states or
overlapping self-loop labels; Pareto rank labels that do not overlap."""

from __future__ import annotations

import math
from itertools import combinations

import matplotlib
import pytest
from conftest import lab

from dse_cli.pictures import behaviour_plot as bp
from dse_cli.pictures import picture
from dse_cli.pictures.behaviour_anim import animate_behaviour
from dse_cli.sim.worldspec import load_world

matplotlib.use("Agg")


def _row(t: float, x: float, y: float, state: str = "a", contact: int = 0, near: float = 1.0) -> list:
    row: list = [0.0] * len(bp.TRACE_HEADER)
    for k, v in (("time_s", t), ("x_m", x), ("y_m", y), ("yaw_rad", 0.0), ("contact", contact), ("state", state),
                 ("behaviour", "forward"), ("min", near)):
        row[bp.COL[k]] = v
    return row


def _rec(rows, states, start="a", world="arena_gate") -> bp.Recording:
    return bp.Recording(load_world(world), [rows], states, [1.0], 0.1, 3, [1], "isolated", "gate", start, 0.2)


def _drawn(rec):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    bp._draw_behaviour(ax, rec)
    fig.canvas.draw()
    return fig, ax




def test_legend_lists_the_states_driven_and_always_the_start_state():
    states = {"a": "forward", "b": "left", "lost": "backward", "c": "right"}
    rows = [_row(i * 0.1, -1.0 + 0.01 * i, 1.0, "b" if i < 10 else "c") for i in range(20)]  # never in a
    fig, ax = _drawn(_rec(rows, states, start="a"))
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "a (forward, start)" in labels and "b (left)" in labels and "c (right)" in labels
    assert not any(t.startswith("lost") for t in labels)


def test_twelve_states_have_distinct_colours_and_line_styles():
    from matplotlib.colors import to_rgb

    states = {f"s{i}": "forward" for i in range(12)}
    rec = _rec([_row(0.0, 0.0, 0.0, "s0")], states, start="s0")
    colours, styles = bp.state_colours(rec), bp.state_styles(rec)
    points = [lab(to_rgb(c)) for c in colours.values()]
    assert min(math.dist(p, q) for p, q in combinations(points, 2)) > 20  # CIELAB ΔE: forward/backward told apart
    assert len({(colours[s], str(styles[s])) for s in states}) == 12


def test_contact_and_lidar_proximity_are_shown_apart_and_the_end_is_on_top():
    states = {"a": "forward"}
    # 1 s with lidar <= 0.2 m but no contact, then 0.5 s in contact
    rows = [_row(i * 0.1, -1.5 + 0.02 * i, 1.0, near=0.15 if 10 <= i < 20 else 1.0, contact=int(30 <= i < 35))
            for i in range(50)]
    fig, ax = _drawn(_rec(rows, states))
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "lidar ≤ 0.2 m: 1.0 s" in labels
    assert "collision (contact begins):\n1, 0.5 s in contact" in labels
    fig.set_size_inches(*bp.FIGSIZE)
    fig.subplots_adjust(left=0.08, right=0.68, bottom=0.1, top=0.9)  # as plot_behaviour lays it out
    fig.canvas.draw()
    assert fig.bbox.contains(*ax.get_legend().get_window_extent().p1)  # the legend is not cut off
    end = [ln for ln in ax.get_lines() if ln.get_marker() == "s" and len(ln.get_xdata()) == 1
           and ln.get_xdata()[0] == rows[-1][bp.COL["x_m"]]]
    assert len(end) == 1
    assert end[0].get_zorder() > max(a.get_zorder() for a in ax.get_children() if a is not end[0]
                                     and a is not ax.get_legend() and a not in ax.texts)


def test_gate_passes_are_found_by_the_gate_rule_and_marked():
    # arena_gate's gate: x = 0 between y = -0.3 and 0.3; there and back through it, then once beside it
    there = [(-1.0 + 0.05 * i, 0.0) for i in range(41)]
    back = [(1.0 - 0.05 * i, 0.1) for i in range(41)]
    beside = [(-1.0 + 0.05 * i, 1.0) for i in range(41)]
    rows = [_row(k * 0.1, x, y) for k, (x, y) in enumerate(there + back + beside)]
    rec = _rec(rows, {"a": "forward"})
    passes = bp.gate_passes(rec, 0)
    assert len(passes) == 2
    # each counts once the robot is GATE_HYSTERESIS_M (0.41 m) beyond the line
    from dse_cli.fitness import GATE_HYSTERESIS_M as D

    assert D < rows[passes[0]][bp.COL["x_m"]] <= D + 0.05 and -D - 0.05 <= rows[passes[1]][bp.COL["x_m"]] < -D
    fig, ax = _drawn(rec)
    assert "gate pass: 2" in [t.get_text() for t in ax.get_legend().get_texts()]
    stars = [ln for ln in ax.get_lines() if ln.get_marker() == "*"]
    assert len(stars[0].get_xdata()) == 2


def test_gif_trail_is_coloured_by_state(tmp_path):
    import numpy as np
    from PIL import Image

    states = {"a": "forward", "b": "left"}
    rows = [_row(i * 0.1, -1.8 + 0.04 * i, 1.0, "a" if i < 20 else "b") for i in range(40)]
    rec = _rec(rows, states)
    out = animate_behaviour(rec, tmp_path / "t.gif", fps=5, speed=4.0)
    with Image.open(out) as im:
        im.seek(im.n_frames - 1)
        img = np.asarray(im.convert("RGB"), dtype=float)[:380] / 255  # above the legend
    for state, rgb in bp.state_colours(rec).items():
        assert (np.abs(img - np.array(rgb)).max(axis=-1) < 0.06).sum() > 30, state


def test_plot_behaviour_default_output_is_in_the_run_directory():
    from typer.testing import CliRunner

    from dse_cli.cli import app

    res = CliRunner().invoke(app, ["plot-behaviour", "--help"], env={"COLUMNS": "200"})
    assert "behaviour.png in the run directory" in " ".join(res.output.split())


@pytest.fixture
def fsm_genome():
    from dse_cli.genome import genome_from_dict
    from dse_cli.template import load_template

    data = {"format": "dse-fsm", "version": 1, "behaviour_set": "basic_4", "start": "go",
            "states": {n: {"behaviour": b} for n, b in (("go", "forward"), ("back", "backward"), ("lost1", "left"),
                                                         ("lost2", "right"), ("lost3", "left"))},
            "transitions": [{"from": "go", "to": "back", "guard": "front < 0.3"},
                            {"from": "go", "to": "go", "guard": "time_state > 9.0"},
                            {"from": "go", "to": "go", "guard": "left < 0.25"},
                            {"from": "go", "to": "go", "guard": "right < 0.25"},
                            {"from": "back", "to": "go", "guard": "time_state > 1.5"},
                            {"from": "lost1", "to": "lost2", "guard": "left < 0.5"}]}
    return genome_from_dict(data, load_template().spec, "test")


def test_fsm_drawing_leaves_out_unreachable_states_with_a_note(fsm_genome):
    from dse_cli.pictures import plots

    src = plots.fsm_dot(fsm_genome)
    assert "lost1" not in src and "lost2" not in src and "lost3" not in src
    assert "3 unreachable states not drawn" in src


def _boxes_overlap(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


@pytest.mark.skipif(__import__("shutil").which("dot") is None, reason="needs Graphviz dot")
def test_fsm_self_loops_are_one_loop_per_state_and_labels_do_not_overlap(fsm_genome):
    import json

    from dse_cli.pictures import plots

    layout = json.loads(plots.fsm_graph(fsm_genome).pipe(format="json"))
    loops = [e for e in layout["edges"] if e["tail"] == e["head"]]
    assert len(loops) == 1  # go's three self-loops: one loop, one guard per line
    assert loops[0]["label"] == "2: time_state > 9.0\\l3: left < 0.25\\l4: right < 0.25\\l"
    boxes = []  # per edge label: the box around its lines (anchor, width; 10 pt font)
    for e in layout["edges"]:
        lines = [op for op in e.get("_ldraw_", []) if op.get("op") == "T"]
        if lines:
            lefts = [float(op["pt"][0]) - (float(op["width"]) / 2 if op.get("align") == "c" else 0.0) for op in lines]
            rights = [left + float(op["width"]) for left, op in zip(lefts, lines)]
            ys = [float(op["pt"][1]) for op in lines]
            boxes.append((min(lefts), min(ys) - 3, max(rights), max(ys) + 10))
    assert len(boxes) == 3
    for a, b in combinations(boxes, 2):
        assert not _boxes_overlap(a, b), (a, b)


def test_pareto_rank_labels_do_not_overlap(tmp_path):
    import json

    from dse_cli.pictures import plots

    # 12 front members crowded into a small corner: their rank labels must still be readable
    individuals = [{"uid": k, "fitness": 1.0, "objectives": {"distance": 1.0 + 0.01 * k,
                                                             "collision_time": 0.5 - 0.004 * k}}
                   for k in range(12)]
    run = tmp_path / "run"
    run.mkdir()
    (run / "hall_of_fame.json").write_text(json.dumps({"objectives": {"distance": "max", "collision_time": "min"},
                                                       "individuals": individuals}))
    with matplotlib.rc_context(picture.style()):
        fig = plots.front_figure(run)
    fig.canvas.draw()
    ax = fig.axes[0]
    renderer = fig.canvas.get_renderer()
    labels = [t for t in ax.texts if t.get_text().isdigit()]
    assert sorted(int(t.get_text()) for t in labels) == list(range(1, 13))
    from matplotlib.text import Text

    boxes = [Text.get_window_extent(t, renderer) for t in labels]  # the text, without its leader line
    for a, b in combinations(boxes, 2):
        assert not a.overlaps(b)


def test_a_long_title_is_wrapped_inside_the_figure_and_clear_of_the_drawing():
    import matplotlib.pyplot as plt
    from matplotlib.text import Text

    rows = [_row(i * 0.1, -1.5 + 0.02 * i, 1.0) for i in range(50)]
    title = ("gate_seed7/hall_of_fame.json rank 7 (uid 101, fresh-seed fitness 0.8509 on 10 seeds (kinematic), "
             "in-run 0.825)")
    fig = bp.behaviour_figure(_rec(rows, {"a": "forward"}), title)
    try:
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        texts = [t for t in fig.findobj(Text) if t.get_text() and t.get_visible()]
        assert fig._suptitle in texts and title.split()[0] in fig._suptitle.get_text()
        for t in texts:  # nothing runs off the figure
            box = t.get_window_extent(renderer)
            assert fig.bbox.x0 - 1 <= box.x0 and box.x1 <= fig.bbox.x1 + 1, t.get_text()
            assert fig.bbox.y0 - 1 <= box.y0 and box.y1 <= fig.bbox.y1 + 1, t.get_text()
        ax = fig.axes[0]
        assert not fig._suptitle.get_window_extent(renderer).overlaps(ax.get_window_extent(renderer))
    finally:
        plt.close(fig)

"""Pictures for a paper or a talk (dse_cli.pictures.picture and the plot commands that use it): titles that
say world, fitness and seed, units on the axes, short legend labels, a colour-blind-safe palette,
--dpi/--size/--fps, turns on the spot drawn apart from collisions, bots told apart by colour."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from dse_cli import config as cfgmod
from dse_cli.cli import app
from dse_cli.errors import DseError
from dse_cli.pictures import behaviour_plot as bp
from dse_cli.pictures import picture, plots
from dse_cli.pictures.behaviour_anim import animate_behaviour
from dse_cli.run import evolve as run
from dse_cli.sim.worldspec import load_world


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two tiny real runs that differ only in their seed, in timestamped directories."""
    root = tmp_path_factory.mktemp("pictures")
    out = []
    for seed in (7, 8):
        path = root / f"20261212T0800{seed:02d}Z-demo{seed}"
        cfg = cfgmod.load(None, {"world": "arena_gate", "num_population": 4, "num_generations": 1, "time_eval": 2.0,
                                 "seed": seed, "num_post_eval": 0}, cwd=Path("/nonexistent"))
        run.execute(run.plan(cfg, path))
        out.append(path)
    return out


def test_size_and_dpi_flags_are_checked():
    assert picture.look(150, "8x4.5") == picture.Look(150, (8.0, 4.5))
    assert picture.look() == picture.Look(100, None)
    for bad in ("8", "8x", "0x5", "100x5", "ax b"):
        with pytest.raises(DseError, match="--size .*WIDTHxHEIGHT in inches"):
            picture.look(None, bad)
    with pytest.raises(DseError, match="--dpi 5: expected a whole number from 10"):
        picture.look(5)


def test_labels_tell_runs_apart_by_what_differs():
    a = picture.RunInfo("20261212T080007Z-alpha", "arena_gate", "gate", 7, (("num_population", "10"),))
    b = picture.RunInfo("20261212T080008Z-beta", "arena_gate", "gate", 8, (("num_population", "10"),))
    assert picture.short_labels([a, b]) == ["seed 7", "seed 8"]
    c = picture.RunInfo("20261212T080009Z-gamma", "arena_empty", "gate", 8, (("num_population", "20"),))
    assert picture.short_labels([b, c]) == ["world arena_gate, num_population 10",
                                            "world arena_empty, num_population 20"]
    same = picture.RunInfo("20261212T080010Z-alpha2", "arena_gate", "gate", 7, (("num_population", "10"),))
    assert picture.short_labels([a, same]) == ["alpha", "alpha2"]  # nothing differs: names without timestamps
    assert picture.short_labels([a, a]) == ["run 1", "run 2"]
    assert picture.title([a, b], "fitness") == "fitness · arena_gate · fitness gate · seeds 7, 8 · 2 runs"
    assert picture.seed_ranges([90, 81, 82, 83, 84, 85, 86, 87, 88, 89, 5, 7, 8, 8]) == "5, 7, 8, 81–90"
    # a world file by its name, as the world calls itself (a path ran off plot-stats' title)
    assert [picture.world_shown(w) for w in ("arena_gate", "/a/b/room.world", "maps/lab_map.yaml", "my.toml")] == [
        "arena_gate", "room", "lab_map", "my"]


def test_plot_stats_titles_units_and_legend(runs, tmp_path):
    text = plots.plot_stats(runs, tmp_path / "s.svg").read_text()
    assert "fitness over generations · arena_gate · fitness gate · seeds 7, 8 · 2 runs" in text
    assert "generation (0 = the initial population)" in text and "fitness (m − s + bonus)" in text
    assert ">seed 7<" in text and ">seed 8<" in text  # short legend labels ...
    assert "20261212T" not in text  # ... and no timestamp anywhere
    text = plots.plot_stats(runs[:1], tmp_path / "one.svg").read_text()
    assert "arena_gate · fitness gate · seed 7" in text and "20261212T" not in text
    for colour in picture.OKABE_ITO[:2]:  # the first two runs in the colour-blind-safe palette
        assert colour.lower() in plots.plot_stats(runs, tmp_path / "c.svg").read_text().lower()


def test_dpi_and_size_set_the_pixels_of_every_plot_command(runs, tmp_path):
    import matplotlib.image

    for args, name in ((["plot-stats", str(runs[0])], "s.png"), (["plot-fsm", str(runs[0])], "f.png")):
        res = CliRunner().invoke(app, [*args, "-o", str(tmp_path / name), "--dpi", "50", "--size", "6x3"])
        assert res.exit_code == 0, res.output
        h, w = matplotlib.image.imread(tmp_path / name).shape[:2]
        if name == "s.png":
            assert (w, h) == (300, 150)
        else:  # Graphviz keeps the graph's proportions within the size
            assert max(w / 300, h / 150) == pytest.approx(1.0, abs=0.02)
    res = CliRunner().invoke(app, ["plot-stats", str(runs[0]), "-o", str(tmp_path / "x.png"), "--size", "big"])
    assert res.exit_code == 2 and "WIDTHxHEIGHT" in res.output
    res = CliRunner().invoke(app, ["plot-behaviour", str(runs[0]), "-o", str(tmp_path / "b.png"), "--time-eval", "1",
                                   "--animate", str(tmp_path / "b.gif"), "--fps", "4", "--speed", "2", "--dpi", "40"])
    assert res.exit_code == 0, res.output
    from PIL import Image

    with Image.open(tmp_path / "b.gif") as im:
        assert im.info["duration"] == 250 and im.size == (256, 192)


def _rec(rows: list[list], states=None, bots=1) -> bp.Recording:
    return bp.Recording(load_world("arena_empty"), [rows] * bots, states or {"a": "left"}, [1.0] * bots, 0.1, 3,
                        [1] * bots, "shared", "driver")


def _row(t: float, x: float, y: float, yaw: float, contact: int = 0, state: str = "a") -> list:
    row: list = [0.0] * len(bp.TRACE_HEADER)
    for k, v in (("time_s", t), ("x_m", x), ("y_m", y), ("yaw_rad", yaw), ("contact", contact), ("state", state),
                 ("behaviour", "left")):
        row[bp.COL[k]] = v
    return row


def test_turns_on_the_spot_and_collision_starts_are_found_apart():
    # 2 s driving straight, 3 s turning on the spot at 0.4 rad/s, 2 s driving on; in contact 1.0-1.5 s and 6-6.5 s
    rows = []
    for i in range(70):
        t = i * 0.1
        x = min(t, 2.0) * 0.2 + max(0.0, t - 5.0) * 0.2
        yaw = 0.4 * min(max(0.0, t - 2.0), 3.0)
        rows.append(_row(t, x, 0.0, yaw, int(1.0 <= t < 1.5 or 6.0 <= t < 6.5)))
    rec = _rec(rows)
    (a, z), = bp.spins(rec, 0)
    assert 1.8 <= rows[a][bp.COL["time_s"]] <= 2.2 and 4.8 <= rows[z][bp.COL["time_s"]] <= 5.2
    assert [rows[i][bp.COL["time_s"]] for i in bp.collision_starts(rec, 0)] == pytest.approx([1.0, 6.0])
    straight = _rec([_row(i * 0.1, i * 0.02, 0.0, 0.0) for i in range(50)])
    assert bp.spins(straight, 0) == []


def test_behaviour_picture_marks_spins_and_collisions_differently_and_bots_by_colour(tmp_path):
    import matplotlib.image
    import numpy as np

    rows = [_row(i * 0.1, 0.5 + 0.01 * min(i, 20), 0.3, 0.4 * max(0, i - 20) * 0.1, int(10 <= i < 12))
            for i in range(60)]
    text = bp.plot_behaviour(_rec(rows), tmp_path / "one.svg").read_text()
    assert "collision (contact begins)" in text and "turn on the spot" in text and "(none)" not in text
    assert "arena_empty · fitness driver 1.000 · seed 3" in text and "x (m)" in text and "y (m)" in text
    moved = [_row(r[bp.COL["time_s"]], r[bp.COL["x_m"]] - 1.0, -0.5, r[bp.COL["yaw_rad"]]) for r in rows]
    rec = bp.Recording(load_world("arena_empty"), [rows, moved], {"a": "left"}, [1.0, 2.0], 0.1, 3, [1, 2], "shared",
                       "driver")
    img = matplotlib.image.imread(bp.plot_behaviour(rec, tmp_path / "two.png"))[..., :3]
    for rgb in bp.bot_colours(rec):
        assert (np.abs(img - np.array(rgb)).max(axis=-1) < 0.03).sum() > 20  # each bot's own colour is drawn
    assert bp.bot_colours(rec)[0] != bp.bot_colours(rec)[1]


def test_state_colours_are_colour_blind_safe():
    from matplotlib.colors import to_rgb

    rec = _rec([_row(0.0, 0.0, 0.0, 0.0)], states={f"s{i}": "left" for i in range(5)})
    assert list(bp.state_colours(rec).values()) == [to_rgb(c) for c in picture.OKABE_ITO[:5]]


def test_gif_legend_is_readable_and_fps_is_the_flag(tmp_path):
    from PIL import Image

    rows = [_row(i * 0.1, 0.01 * i, 0.0, 0.0) for i in range(40)]
    out = animate_behaviour(_rec(rows), tmp_path / "a.gif", fps=5, speed=2.0)
    assert bp.GIF_LEGEND_PT * bp.GIF_DPI / 72 >= 13  # the legend's letters: 13 pixels or more
    with Image.open(out) as im:
        assert im.size == (640, 480) and im.info["duration"] == 200 and im.n_frames == 10
    out = animate_behaviour(_rec(rows), tmp_path / "b.gif", fps=5, speed=2.0, look=picture.Look(50, (4.0, 3.0)))
    with Image.open(out) as im:
        assert im.size == (200, 150)

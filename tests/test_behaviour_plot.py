"""behaviour_plot: recording a genome's run in a real PyBullet world and drawing it with real matplotlib."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import one_state

from dse_cli import config as cfgmod
from dse_cli.episodes.assembly import prepare
from dse_cli.errors import DseError
from dse_cli.genome import load_genome
from dse_cli.pictures import behaviour_plot as bp
from dse_cli.pictures.behaviour_anim import animate_behaviour
from dse_cli.resources import template

pytestmark = pytest.mark.sim  # every test records a real PyBullet run (its fixtures or its own)
TIME_EVAL = 8.0


def _record(world: str, **extra) -> bp.Recording:
    cfg = cfgmod.load(None, {"world": world, "time_eval": TIME_EVAL, "seed": 1, **extra}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    genome = load_genome(template("example_genome.json"), prep.template.spec)
    return bp.record(prep, genome, 1)


@pytest.fixture(scope="module")
def gate() -> bp.Recording:
    return _record("arena_gate")


@pytest.fixture(scope="module")
def door() -> bp.Recording:
    return _record("arena_door")


@pytest.fixture(scope="module")
def shared() -> bp.Recording:
    return _record("arena_gate", num_bots=2, layout="shared")


def _rows_ok(rec: bp.Recording, bots: int) -> None:
    assert len(rec.bots) == bots == len(rec.fitness) == len(rec.seeds)
    for rows in rec.bots:
        assert len(rows) == round(TIME_EVAL / rec.time_cycle)
        assert all(len(r) == len(bp.TRACE_HEADER) for r in rows)
        assert rows[-1][bp.COL["time_s"]] == pytest.approx(TIME_EVAL)
        assert isinstance(rows[0][bp.COL["x_m"]], float) and isinstance(rows[0][bp.COL["state"]], str)
        assert set(r[bp.COL["state"]] for r in rows) <= set(rec.states)
    assert all(np.isfinite(rec.fitness))


def test_record_rows_and_bots(gate: bp.Recording, door: bp.Recording, shared: bp.Recording) -> None:
    _rows_ok(gate, 1)
    _rows_ok(door, 1)
    _rows_ok(shared, 2)
    assert gate.states == {"cruise": "forward", "turn_left": "left", "turn_right": "right", "reverse": "backward"}
    assert len(set(gate.column(0, "state"))) >= 2  # the example genome turns away from the middle wall
    assert door.world.moving and not gate.world.moving
    assert shared.layout == "shared" and shared.seeds[0] != shared.seeds[1]
    # the two shared bots start at different spawn poses
    assert abs(shared.bots[0][0][bp.COL["x_m"]] - shared.bots[1][0][bp.COL["x_m"]]) > 1.0


def test_record_isolated_uses_one_bot() -> None:
    cfg = cfgmod.load(None, {"world": "arena_empty", "time_eval": 1.0, "seed": 1, "num_bots": 3},
                      cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    rec = bp.record(prep, load_genome(template("example_genome.json"), prep.template.spec), 5)
    assert len(rec.bots) == 1 and len(rec.bots[0]) == round(1.0 / rec.time_cycle)


def _png(rec: bp.Recording, path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    assert bp.plot_behaviour(rec, path) == path
    img = mpimg.imread(path)
    assert img.shape[:2] == (round(bp.FIGSIZE[1] * bp.DPI), round(bp.FIGSIZE[0] * bp.DPI))
    assert img[..., :3].std() > 0.05
    return img[..., :3]


def _has_colour(img: np.ndarray, rgb: tuple[float, float, float]) -> bool:
    return bool((np.abs(img - np.array(rgb)).max(axis=-1) < 0.03).sum() > 20)


def test_plot_png_gate(gate: bp.Recording, tmp_path: Path) -> None:
    img = _png(gate, tmp_path / "gate.png")
    colours = bp.state_colours(gate)
    visited = set(gate.column(0, "state"))
    for s in visited:
        assert _has_colour(img, colours[s]), s
    assert len({tuple(c) for c in (img.reshape(-1, 3) * 20).round().astype(int)}) > 5
    assert not list(tmp_path.glob(".*tmp"))  # written atomically: no temp file left


def test_plot_png_door_and_shared(door: bp.Recording, shared: bp.Recording, tmp_path: Path) -> None:
    _png(door, tmp_path / "door.png")
    img = _png(shared, tmp_path / "shared.png")
    for b, rgb in enumerate(bp.bot_colours(shared)):  # several bots: each in its own colour
        assert _has_colour(img, rgb), b


def test_plot_svg_has_text(door: bp.Recording, shared: bp.Recording, tmp_path: Path) -> None:
    out = bp.plot_behaviour(door, tmp_path / "door.svg")
    text = out.read_text()
    assert "<svg" in text
    for s in set(door.column(0, "state")):
        assert f"{s} ({door.states[s]}" in text  # the start state: "(forward, start)"
    for word in ("start", "end", "collision", "gate", "arena_door", "fitness"):
        assert word in text
    text = bp.plot_behaviour(shared, tmp_path / "shared.svg", title="my title").read_text()
    assert "my title" in text and "bot 0" in text and "bot 1" in text


def test_plot_pdf(gate: bp.Recording, tmp_path: Path) -> None:
    assert bp.plot_behaviour(gate, tmp_path / "sub" / "g.pdf").read_bytes().startswith(b"%PDF")


@pytest.mark.parametrize("name", ["plot.jpg", "plot", "plot.gif"])
def test_plot_bad_extension(gate: bp.Recording, tmp_path: Path, name: str) -> None:
    with pytest.raises(DseError, match=r"\.png, \.svg, \.pdf"):
        bp.plot_behaviour(gate, tmp_path / name)
    assert not (tmp_path / name).exists()


def test_animate_gif(door: bp.Recording, shared: bp.Recording, tmp_path: Path) -> None:
    from PIL import Image

    out = animate_behaviour(door, tmp_path / "door.gif", fps=10, speed=2.0)
    assert out.read_bytes().startswith(b"GIF8")
    expected = round(TIME_EVAL * 10 / 2.0)
    assert bp.frame_count(door, 10, 2.0) == expected == 40
    with Image.open(out) as im:
        assert im.n_frames == expected
        assert im.size == (round(bp.GIF_FIGSIZE[0] * bp.GIF_DPI), round(bp.GIF_FIGSIZE[1] * bp.GIF_DPI))
    out = animate_behaviour(shared, tmp_path / "shared.gif")
    with Image.open(out) as im:
        assert im.n_frames == round(TIME_EVAL * 20 / 10.0)
    assert out.stat().st_size < 2_000_000


def test_animate_bad_extension(gate: bp.Recording, tmp_path: Path) -> None:
    with pytest.raises(DseError, match=r"\.gif"):
        animate_behaviour(gate, tmp_path / "a.png")
    with pytest.raises(DseError):
        animate_behaviour(gate, tmp_path / "a.gif", fps=0)


def test_a_path_out_of_the_arena_stays_in_the_picture(tmp_path):
    """In a world without walls (tb3_like.world) a best drives out of the arena's bounds: the axes take in
    its whole path (they ran off it at the arena's edge)."""
    from matplotlib.figure import Figure

    world = str(Path(__file__).parent / "fixtures" / "gazebo" / "tb3_package" / "worlds" / "tb3_like.world")
    cfg = cfgmod.load(None, {"world": world, "time_eval": 20.0, "seed": 1}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    (tmp_path / "back.json").write_text(json.dumps(one_state("backward", state="back")))
    genome = load_genome(tmp_path / "back.json", prep.template.spec)
    rec = bp.record(prep, genome, 1)
    xs, ys = rec.column(0, "x_m"), rec.column(0, "y_m")
    (cx, cy), (sx, sy) = rec.world.center_m, rec.world.size_m
    assert min(xs) < cx - sx / 2 or max(xs) > cx + sx / 2 or min(ys) < cy - sy / 2 or max(ys) > cy + sy / 2
    ax = Figure().add_subplot()
    bp._draw_behaviour(ax, rec)  # what plot_behaviour draws
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 < min(xs) and max(xs) < x1 and y0 < min(ys) and max(ys) < y1
    bp.plot_behaviour(rec, tmp_path / "b.png")  # and the picture is drawn so

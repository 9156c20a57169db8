"""The behaviour of a genome drawn top-down: the arena, the robots' paths coloured by FSM state with
heading arrows, start, end and collisions (plot_behaviour), or as a GIF of the run (animate_behaviour).

`record` runs the genome once in this process and keeps every control cycle's trace row; a shared
layout runs all num_bots bots together in one arena, an isolated one a single bot.
"""

from __future__ import annotations

import bisect
import dataclasses
import io
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .episode import TRACE_HEADER
from .errors import DseError, EvaluationFailed
from .evaluate import Prepared, derive_seed
from .genome import Genome, genome_to_dict
from .records import FAIL, EvalRequest
from .sim import robot
from .sim.worldspec import Shape, WorldSpec
from .storage import atomic_write_bytes

PLOT_FORMATS = (".png", ".svg", ".pdf")
FIGSIZE, DPI = (9.0, 6.0), 100  # plot_behaviour: 900 x 600 pixels
GIF_FIGSIZE, GIF_DPI = (5.0, 4.0), 80  # animate_behaviour: 400 x 320 pixels
ARROW_EVERY_S = 1.0
BOT_STYLES = ("-", "--", ":", "-.")
COL = {name: i for i, name in enumerate(TRACE_HEADER)}


@dataclass(frozen=True)
class Recording:
    """One run of a genome: per bot its trace rows (TRACE_HEADER order; numbers as float, contact as
    int, state and behaviour as str), and what is needed to draw them."""

    world: WorldSpec
    bots: list[list[list[Any]]]
    states: dict[str, str]  # state -> behaviour, in the genome's order
    fitness: list[float]
    time_cycle: float
    seed: int  # the seed given to record
    seeds: list[int]  # each bot's evaluation seed
    layout: str

    def column(self, bot: int, name: str) -> list[Any]:
        i = COL[name]
        return [row[i] for row in self.bots[bot]]

    @property
    def duration_s(self) -> float:
        return max((rows[-1][COL["time_s"]] for rows in self.bots if rows), default=0.0)


def record(prep: Prepared, genome: Genome, seed: int) -> Recording:
    """Run `genome` once per bot on one world of `prep` (shared: num_bots bots together; isolated: one)."""
    from .episode import run_on_world
    from .sim.world import build_world

    cfg = prep.cfg
    n = cfg.num_bots if cfg.layout == "shared" else 1
    seeds = [derive_seed(seed, 0, i) for i in range(n)]
    data = genome_to_dict(genome)
    requests = [EvalRequest(0, data, s, i) for i, s in enumerate(seeds)]
    traces: dict[int, list[list[Any]]] = {}
    world = build_world(prep.world, dataclasses.replace(cfg, num_bots=n))
    try:
        results = run_on_world(world, dataclasses.replace(prep.setup, cfg=dataclasses.replace(cfg, num_bots=n)),
                               requests, traces=traces)
    finally:
        world.close()
    for i, r in enumerate(results):
        if r.status == FAIL:
            raise EvaluationFailed(f"bot {i}: the evaluation failed: {r.message}")
    parsed = [[_parse_row(row) for row in traces.get(i, [])] for i in range(n)]
    return Recording(prep.world, parsed, {s.name: s.behaviour for s in genome.states},
                     [r.fitness for r in results], cfg.time_cycle, seed, seeds, cfg.layout)


def _parse_row(row: list[Any]) -> list[Any]:
    out: list[Any] = []
    for name, v in zip(TRACE_HEADER, row):
        out.append(str(v) if name in ("state", "behaviour") else int(v) if name == "contact" else float(v))
    return out


def state_colours(rec: Recording) -> dict[str, tuple[float, float, float]]:
    """One RGB colour per state, by the state's place in the genome (the same in every drawing)."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if len(rec.states) <= 10 else "tab20"]
    return {s: tuple(cmap(i % cmap.N)[:3]) for i, s in enumerate(rec.states)}  # type: ignore[misc]


def _corners(cx: float, cy: float, yaw: float, hx: float, hy: float) -> list[tuple[float, float]]:
    c, s = math.cos(yaw), math.sin(yaw)
    return [(cx + c * dx - s * dy, cy + s * dx + c * dy) for dx, dy in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]


def _shape_patch(shape: Shape, x: float, y: float, **kw: Any) -> Any:
    from matplotlib.patches import Circle, Polygon

    if shape.kind != "box":
        return Circle((x, y), shape.r, **kw)
    return Polygon(_corners(x, y, shape.yaw, shape.hx, shape.hy), closed=True, **kw)


def _mover_patch(shape: Shape, x: float, y: float, patch: Any) -> None:
    if shape.kind != "box":
        patch.set_center((x, y))
    else:
        patch.set_xy(_corners(x, y, shape.yaw, shape.hx, shape.hy))


def _draw_world(ax: Any, spec: WorldSpec) -> list[Any]:
    """Arena, static shapes, meshes and gate; returns legend handles."""
    from matplotlib.lines import Line2D

    from .world_plot import draw_geometry

    draw_geometry(ax, spec)
    handles = []
    if spec.gate is not None:
        (ax_, ay), (bx, by) = spec.gate
        ax.plot([ax_, bx], [ay, by], ls="--", color="green", lw=2, zorder=2)
        ax.annotate("gate", ((ax_ + bx) / 2, (ay + by) / 2), xytext=(4, 4), textcoords="offset points",
                    color="green", fontsize=8, zorder=6)
        handles.append(Line2D([], [], ls="--", color="green", lw=2, label="gate"))
    return handles


def _check_ext(output: Path, allowed: tuple[str, ...], what: str) -> str:
    ext = Path(output).suffix.lower()
    if ext not in allowed:
        raise DseError(f"{output}: unknown {what} format '{ext or '(none)'}'; use one of {', '.join(allowed)}")
    return ext


def plot_behaviour(rec: Recording, output: Path, title: str | None = None) -> Path:
    """Draw the recording top-down into `output` (.png, .svg or .pdf, from the extension)."""
    output = Path(output)
    ext = _check_ext(output, PLOT_FORMATS, "plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    colours = state_colours(rec)
    fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI)
    try:
        fig.subplots_adjust(left=0.08, right=0.70, bottom=0.1, top=0.92)
        handles = _draw_world(ax, rec.world)
        duration = rec.duration_s
        for m in rec.world.moving:
            px, py = zip(*m.path)
            ax.plot(px, py, ls=":", color="tab:brown", lw=1.2, zorder=2)
            for t in [duration * k / 5 for k in range(6)]:
                x, y = m.pose_at(t)
                ax.add_patch(_shape_patch(m.shape, x, y, facecolor="tab:brown", edgecolor="tab:brown", alpha=0.2,
                                            lw=0.5, zorder=1))
        if rec.world.moving:
            handles.append(Line2D([], [], ls=":", color="tab:brown", marker="s", alpha=0.5,
                                  label="moving body (path)"))
        step = max(1, round(ARROW_EVERY_S / rec.time_cycle))
        seen: set[str] = set()
        for b, rows in enumerate(rec.bots):
            if not rows:
                continue
            ls = BOT_STYLES[b % len(BOT_STYLES)]
            xs, ys = rec.column(b, "x_m"), rec.column(b, "y_m")
            st = rec.column(b, "state")
            seen.update(st)
            start = 0
            runs: dict[str, tuple[list[float], list[float]]] = {}  # per state its runs of rows, NaN between
            for k in range(1, len(rows) + 1):
                if k == len(rows) or st[k] != st[start]:
                    lo = max(0, start - 1)
                    run_x, run_y = runs.setdefault(st[start], ([], []))
                    run_x += [*xs[lo:k], math.nan]
                    run_y += [*ys[lo:k], math.nan]
                    start = k
            for s, (run_x, run_y) in runs.items():  # one line per state: a genome that switches often draws fast
                ax.plot(run_x, run_y, ls=ls, color=colours[s], lw=2, zorder=3)
            idx = list(range(0, len(rows), step))
            yaw = rec.column(b, "yaw_rad")
            ax.quiver([xs[i] for i in idx], [ys[i] for i in idx], [0.15 * math.cos(yaw[i]) for i in idx],
                      [0.15 * math.sin(yaw[i]) for i in idx], color=[colours[st[i]] for i in idx],
                      angles="xy", scale_units="xy", scale=1, width=0.004, zorder=4)
            ax.plot(xs[0], ys[0], "o", color="black", ms=7, zorder=5)
            ax.plot(xs[-1], ys[-1], "s", color="black", ms=7, zorder=5)
            hits = [i for i, c in enumerate(rec.column(b, "contact")) if c]
            ax.plot([xs[i] for i in hits], [ys[i] for i in hits], "x", color="red", ms=6, zorder=5)
            if len(rec.bots) > 1:
                ax.annotate(f"bot {b}", (xs[0], ys[0]), xytext=(5, -12), textcoords="offset points", fontsize=8)
        for s, beh in rec.states.items():
            if s in seen:
                handles.append(Line2D([], [], color=colours[s], lw=2, label=f"{s} ({beh})"))
        handles += [Line2D([], [], ls="", marker="o", color="black", label="start"),
                    Line2D([], [], ls="", marker="s", color="black", label="end"),
                    Line2D([], [], ls="", marker="x", color="red", label="collision")]
        if len(rec.bots) > 1:
            handles += [Line2D([], [], ls=BOT_STYLES[b % len(BOT_STYLES)], color="0.2", label=f"bot {b}")
                        for b in range(len(rec.bots))]
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
        fit = " / ".join(f"{f:.3f}" for f in rec.fitness)
        ax.set_title(title if title is not None else f"{rec.world.name} · seed {rec.seed} · fitness {fit}")
        buf = io.BytesIO()
        with matplotlib.rc_context({"svg.fonttype": "none"}):
            fig.savefig(buf, format=ext[1:], dpi=DPI)
    finally:
        plt.close(fig)
    atomic_write_bytes(output, buf.getvalue())
    return output


def frame_count(rec: Recording, fps: int, speed: float) -> int:
    """Frames of animate_behaviour: `speed` simulated seconds per real second at `fps`."""
    return max(1, round(rec.duration_s * fps / speed))


def animate_behaviour(rec: Recording, output: Path, fps: int = 20, speed: float = 10.0) -> Path:
    """A GIF of the run: footprints coloured by state, paths so far, moving bodies at each frame's time."""
    output = Path(output)
    _check_ext(output, (".gif",), "animation")
    if fps < 1 or not speed > 0:
        raise DseError(f"animation: fps must be >= 1 and speed > 0 (got fps {fps}, speed {speed})")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import PillowWriter
    from matplotlib.lines import Line2D
    from matplotlib.patches import Polygon

    colours = state_colours(rec)
    fig, ax = plt.subplots(figsize=GIF_FIGSIZE, dpi=GIF_DPI)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.22, top=0.9)
    _draw_world(ax, rec.world)
    movers = []
    for m in rec.world.moving:
        px, py = zip(*m.path)
        ax.plot(px, py, ls=":", color="tab:brown", lw=1)
        movers.append(ax.add_patch(_shape_patch(m.shape, *m.pose_at(0.0), facecolor="tab:brown", zorder=2)))
    times = [rec.column(b, "time_s") for b in range(len(rec.bots))]
    xs = [rec.column(b, "x_m") for b in range(len(rec.bots))]
    ys = [rec.column(b, "y_m") for b in range(len(rec.bots))]
    paths = [ax.plot([], [], ls=BOT_STYLES[b % len(BOT_STYLES)], color="0.25", lw=1, zorder=3)[0]
             for b in range(len(rec.bots))]
    bodies = [Polygon(_corners(0, 0, 0, 0, 0), closed=True, edgecolor="black", lw=0.5, zorder=4) for _ in rec.bots]
    for body in bodies:
        ax.add_patch(body)
    fig.legend(handles=[Line2D([], [], ls="", marker="s", color=colours[s], label=f"{s} ({beh})")
                        for s, beh in rec.states.items()], loc="lower center", ncol=2, fontsize=6, frameon=False)
    n, duration = frame_count(rec, fps, speed), rec.duration_s
    fd, tmp = tempfile.mkstemp(prefix="dse-anim-", suffix=".gif")  # then copied atomically into place
    os.close(fd)
    try:
        writer = PillowWriter(fps=fps)
        with writer.saving(fig, tmp, GIF_DPI):
            for j in range(n):
                t = duration * (j + 1) / n
                for m, patch in zip(rec.world.moving, movers):
                    _mover_patch(m.shape, *m.pose_at(t), patch)
                for b, rows in enumerate(rec.bots):
                    k = bisect.bisect_right(times[b], t + 1e-9) - 1
                    if k < 0:
                        bodies[b].set_visible(False)
                        continue
                    x, y, th = rows[k][COL["x_m"]], rows[k][COL["y_m"]], rows[k][COL["yaw_rad"]]
                    bodies[b].set_xy(_corners(*robot.footprint_box(x, y, th)))
                    bodies[b].set_facecolor(colours[rows[k][COL["state"]]])
                    bodies[b].set_visible(True)
                    paths[b].set_data(xs[b][:k + 1], ys[b][:k + 1])
                ax.set_title(f"{rec.world.name} · t = {t:5.1f} s", fontsize=9)
                writer.grab_frame()
        data = Path(tmp).read_bytes()
    finally:
        plt.close(fig)
        Path(tmp).unlink(missing_ok=True)
    atomic_write_bytes(output, data)
    return output

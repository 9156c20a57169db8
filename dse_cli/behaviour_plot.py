"""The behaviour of a genome drawn top-down: the arena, the robots' paths coloured by FSM state (one
bot) or by bot (several bots, the state then shown by the line style) with heading arrows, start,
end, collisions (a cross where a contact begins) and turns on the spot (a circular arrow), titled
with world, fitness and seed (plot_behaviour), or as a GIF of the run (animate_behaviour). Colours
are Okabe and Ito's colour-blind-safe palette (dse_cli.picture).

`record` runs the genome once and keeps every control cycle's trace row (a fitness plug-in in a
world process of its own); a shared layout runs all num_bots bots together in one arena, an
isolated one a single bot.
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
from typing import Any, Callable, Sequence

from . import picture
from .assembly import Prepared
from .episode import TRACE_HEADER
from .errors import DseError, EvaluationFailed
from .genome import Genome, genome_to_dict
from .picture import Look
from .records import DONE, EXIT_CODES, EvalRequest, EvalResult
from .seeds import derive_seed
from .sim import robot
from .sim.worldspec import Shape, WorldSpec
from .storage import atomic_write_bytes

PLOT_FORMATS = (".png", ".svg", ".pdf")
FIGSIZE, DPI = (9.0, 6.0), 100  # plot_behaviour: 900 x 600 pixels
GIF_FIGSIZE, GIF_DPI = (6.4, 4.8), 100  # animate_behaviour: 640 x 480 pixels
GIF_LEGEND_PT = 10.0  # 14 pixels at GIF_DPI: readable on a slide
ARROW_EVERY_S = 1.0
STATE_STYLES = ("-", "--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)))  # states, when colour is the bot's
SPIN_WINDOW_S, SPIN_MAX_M, SPIN_MIN_RAD = 1.0, 0.03, 0.3  # turning on the spot: < 3 cm and > 0.3 rad in 1 s
COLLISION_COLOUR = "#D55E00"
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
    fitness_name: str = ""  # the fitness function, by name (driver, gate, a plug-in's class)

    def column(self, bot: int, name: str) -> list[Any]:
        i = COL[name]
        return [row[i] for row in self.bots[bot]]

    @property
    def duration_s(self) -> float:
        return max((rows[-1][COL["time_s"]] for rows in self.bots if rows), default=0.0)


def record(prep: Prepared, genome: Genome, seed: int, in_process: bool = False,
           evaluate: Callable[[list[EvalRequest]], list[EvalResult]] | None = None) -> Recording:
    """Run `genome` once per bot on one world of `prep` (shared: num_bots bots together; isolated: one).
    A fitness plug-in runs in a world process of its own (evaluate.run_requests), unless `in_process`:
    an evaluation that is not DONE raises EvaluationFailed with its status's exit code. `evaluate`
    (isolated only; a run's Coordinator.evaluate) runs the request on worlds that are already up instead:
    the same result (a slot's evaluation does not depend on its world), without loading the compiled
    core here."""
    from .assembly import uses_plugin
    from .evaluate import run_requests

    cfg = prep.cfg
    n = cfg.num_bots if cfg.layout == "shared" else 1
    seeds = [derive_seed(seed, 0, i) for i in range(n)]
    data = genome_to_dict(genome)
    requests = [EvalRequest(0, data, s, i, trace=True) for i, s in enumerate(seeds)]
    one = dataclasses.replace(cfg, num_bots=n, eval_mode="individual")
    prep = dataclasses.replace(prep, cfg=one, setup=dataclasses.replace(prep.setup, cfg=one))
    if evaluate is not None and n == 1:
        results = evaluate(requests)
    else:
        results = run_requests(prep, requests, apart=uses_plugin(prep) and not in_process)
    for i, r in enumerate(results):
        if r.status != DONE:
            raise EvaluationFailed(f"bot {i}: {r.line} (nothing drawn)", EXIT_CODES[r.status])
    # bot = the request's place (a world's trace numbers the slot it ran in)
    parsed = [[[i, *_parse_row(row)[1:]] for row in r.trace] for i, r in enumerate(results)]
    return Recording(prep.world, parsed, {s.name: s.behaviour for s in genome.states},
                     [r.fitness for r in results], cfg.time_cycle, seed, seeds, cfg.layout,
                     picture.fitness_name(cfg))


def _parse_row(row: Sequence[Any]) -> list[Any]:
    out: list[Any] = []
    for name, v in zip(TRACE_HEADER, row):
        out.append(str(v) if name in ("state", "behaviour") else int(v) if name == "contact" else float(v))
    return out


def state_colours(rec: Recording) -> dict[str, tuple[float, float, float]]:
    """One RGB colour per state, by the state's place in the genome (the same in every drawing):
    Okabe-Ito's colour-blind-safe colours for up to 8 states, tab20 beyond."""
    import matplotlib
    from matplotlib.colors import to_rgb

    if len(rec.states) <= len(picture.OKABE_ITO):
        return {s: to_rgb(picture.colour(i)) for i, s in enumerate(rec.states)}
    cmap = matplotlib.colormaps["tab20"]
    return {s: tuple(cmap(i % cmap.N)[:3]) for i, s in enumerate(rec.states)}  # type: ignore[misc]


def bot_colours(rec: Recording) -> list[tuple[float, float, float]]:
    from matplotlib.colors import to_rgb

    return [to_rgb(picture.colour(b)) for b in range(len(rec.bots))]


def spins(rec: Recording, bot: int) -> list[tuple[int, int]]:
    """The bot's turns on the spot: (first, last) row of each stretch in which it turned more than
    SPIN_MIN_RAD while moving less than SPIN_MAX_M within SPIN_WINDOW_S."""
    xs, ys, yaw = rec.column(bot, "x_m"), rec.column(bot, "y_m"), rec.column(bot, "yaw_rad")
    k = max(1, round(SPIN_WINDOW_S / rec.time_cycle))
    spinning = [False] * len(xs)
    for i in range(len(xs) - k):
        turned = abs(math.remainder(yaw[i + k] - yaw[i], math.tau))
        if math.hypot(xs[i + k] - xs[i], ys[i + k] - ys[i]) < SPIN_MAX_M and turned > SPIN_MIN_RAD:
            spinning[i:i + k + 1] = [True] * (k + 1)
    out, start = [], None
    for i, on in enumerate([*spinning, False]):
        if on and start is None:
            start = i
        elif not on and start is not None:
            out.append((start, i - 1))
            start = None
    return out


def collision_starts(rec: Recording, bot: int) -> list[int]:
    """The rows where a contact begins (one cross per collision, not one per control cycle)."""
    c = rec.column(bot, "contact")
    return [i for i in range(len(c)) if c[i] and (i == 0 or not c[i - 1])]


def heading(rec: Recording) -> str:
    """The title's facts: world, fitness (by name, with each bot's value) and seed."""
    fit = " / ".join(f"{f:.3f}" for f in rec.fitness)
    name = f"{rec.fitness_name} " if rec.fitness_name else ""
    return f"{rec.world.name} · fitness {name}{fit} · seed {rec.seed}"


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


def plot_behaviour(rec: Recording, output: Path, title: str | None = None, look: Look = Look()) -> Path:
    """Draw the recording top-down into `output` (.png, .svg or .pdf, from the extension); the title
    is world, fitness and seed, under `title` (e.g. which genome) when given."""
    output = Path(output)
    ext = _check_ext(output, PLOT_FORMATS, "plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with matplotlib.rc_context(picture.style()):
        fig, ax = plt.subplots(figsize=look.figsize(FIGSIZE), dpi=look.dpi)
        try:
            fig.subplots_adjust(left=0.08, right=0.68, bottom=0.1, top=0.9)
            _draw_behaviour(ax, rec)
            ax.set_title(f"{title}\n{heading(rec)}" if title else heading(rec))
            buf = io.BytesIO()
            fig.savefig(buf, format=ext[1:], dpi=look.dpi)
        finally:
            plt.close(fig)
    atomic_write_bytes(output, buf.getvalue())
    return output


def _draw_behaviour(ax: Any, rec: Recording) -> None:
    from matplotlib.lines import Line2D

    colours, by_bot = state_colours(rec), len(rec.bots) > 1
    bots = bot_colours(rec)
    styles = {s: STATE_STYLES[i % len(STATE_STYLES)] for i, s in enumerate(rec.states)}
    handles = _draw_world(ax, rec.world)
    duration = rec.duration_s
    for m in rec.world.moving:
        px, py = zip(*m.path)
        ax.plot(px, py, ls=":", color="0.45", lw=1.2, zorder=2)
        for t in [duration * k / 5 for k in range(6)]:
            x, y = m.pose_at(t)
            ax.add_patch(_shape_patch(m.shape, x, y, facecolor="0.45", edgecolor="0.45", alpha=0.2, lw=0.5, zorder=1))
    if rec.world.moving:
        handles.append(Line2D([], [], ls=":", color="0.45", marker="s", alpha=0.5, label="moving body (path)"))
    step = max(1, round(ARROW_EVERY_S / rec.time_cycle))
    seen: set[str] = set()
    any_spin = any_hit = False
    for b, rows in enumerate(rec.bots):
        if not rows:
            continue
        xs, ys = rec.column(b, "x_m"), rec.column(b, "y_m")
        st = rec.column(b, "state")
        seen.update(st)
        start = 0
        for k in range(1, len(rows) + 1):  # one line per run of rows in the same state
            if k == len(rows) or st[k] != st[start]:
                lo = max(0, start - 1)
                colour, ls = (bots[b], styles[st[start]]) if by_bot else (colours[st[start]], "-")
                ax.plot(xs[lo:k], ys[lo:k], ls=ls, color=colour, lw=2, zorder=3)
                start = k
        spun = spins(rec, b)
        in_spin = {i for a, z in spun for i in range(a, z + 1)}
        idx = [i for i in range(0, len(rows), step) if i not in in_spin]  # a turn on the spot has its own mark
        yaw = rec.column(b, "yaw_rad")
        arrow = [bots[b] if by_bot else colours[st[i]] for i in idx]
        ax.quiver([xs[i] for i in idx], [ys[i] for i in idx], [0.15 * math.cos(yaw[i]) for i in idx],
                  [0.15 * math.sin(yaw[i]) for i in idx], color=arrow, angles="xy", scale_units="xy", scale=1,
                  width=0.004, zorder=4)
        mark = bots[b] if by_bot else "black"
        ax.plot(xs[0], ys[0], "o", color=mark, mec="black", ms=8, zorder=5)
        ax.plot(xs[-1], ys[-1], "s", color=mark, mec="black", ms=8, zorder=5)
        for a, z in spun:
            ax.plot([sum(xs[a:z + 1]) / (z + 1 - a)], [sum(ys[a:z + 1]) / (z + 1 - a)], ls="",
                    marker=r"$\circlearrowleft$", color="black", ms=16, zorder=6)
        hits = collision_starts(rec, b)
        ax.plot([xs[i] for i in hits], [ys[i] for i in hits], "X", color=COLLISION_COLOUR, mec="black", ms=10,
                zorder=6)
        any_spin, any_hit = any_spin or bool(spun), any_hit or bool(hits)
        if by_bot:
            ax.annotate(f"bot {b}", (xs[0], ys[0]), xytext=(6, -14), textcoords="offset points", color=bots[b])
    for s, beh in rec.states.items():
        if s in seen:
            handles.append(Line2D([], [], color="0.2" if by_bot else colours[s], ls=styles[s] if by_bot else "-",
                                  lw=2, label=f"{s} ({beh})"))
    if by_bot:
        handles += [Line2D([], [], color=bots[b], lw=4, label=f"bot {b}") for b in range(len(rec.bots))]
    handles += [Line2D([], [], ls="", marker="o", color="black", label="start"),
                Line2D([], [], ls="", marker="s", color="black", label="end"),
                Line2D([], [], ls="", marker="X", color=COLLISION_COLOUR, mec="black", ms=9,
                       label="collision (contact begins)"),
                Line2D([], [], ls="", marker=r"$\circlearrowleft$", color="black", ms=13, label="turn on the spot")]
    if not any_hit:
        handles[-2].set_label("collision (none)")
    if not any_spin:
        handles[-1].set_label("turn on the spot (none)")
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)


def frame_count(rec: Recording, fps: int, speed: float) -> int:
    """Frames of animate_behaviour: `speed` simulated seconds per real second at `fps`."""
    return max(1, round(rec.duration_s * fps / speed))


def animate_behaviour(rec: Recording, output: Path, fps: int = 20, speed: float = 10.0,
                      look: Look = Look(GIF_DPI)) -> Path:
    """A GIF of the run: footprints coloured by state (outlined in each bot's colour when there are
    several), paths so far, moving bodies at each frame's time; a legend readable on a slide."""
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

    colours, bots = state_colours(rec), bot_colours(rec)
    many = len(rec.bots) > 1
    with matplotlib.rc_context(picture.style()):
        fig, ax = plt.subplots(figsize=look.figsize(GIF_FIGSIZE), dpi=look.dpi)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.26, top=0.9)
    _draw_world(ax, rec.world)
    movers = []
    for m in rec.world.moving:
        px, py = zip(*m.path)
        ax.plot(px, py, ls=":", color="tab:brown", lw=1)
        movers.append(ax.add_patch(_shape_patch(m.shape, *m.pose_at(0.0), facecolor="tab:brown", zorder=2)))
    times = [rec.column(b, "time_s") for b in range(len(rec.bots))]
    xs = [rec.column(b, "x_m") for b in range(len(rec.bots))]
    ys = [rec.column(b, "y_m") for b in range(len(rec.bots))]
    paths = [ax.plot([], [], color=bots[b] if many else "0.25", lw=1.5, zorder=3)[0] for b in range(len(rec.bots))]
    bodies = [Polygon(_corners(0, 0, 0, 0, 0), closed=True, edgecolor=bots[b] if many else "black",
                      lw=2.0 if many else 0.5, zorder=4) for b in range(len(rec.bots))]
    for body in bodies:
        ax.add_patch(body)
    handles = [Line2D([], [], ls="", marker="s", ms=10, color=colours[s], label=f"{s} ({beh})")
               for s, beh in rec.states.items()]
    if many:
        handles += [Line2D([], [], color=bots[b], lw=3, label=f"bot {b}") for b in range(len(rec.bots))]
    fig.legend(handles=handles, loc="lower center", ncol=3 if len(handles) > 4 else 2, fontsize=GIF_LEGEND_PT,
               frameon=False)
    n, duration = frame_count(rec, fps, speed), rec.duration_s
    fd, tmp = tempfile.mkstemp(prefix="dse-anim-", suffix=".gif")  # then copied atomically into place
    os.close(fd)
    try:
        writer = PillowWriter(fps=fps)
        with writer.saving(fig, tmp, look.dpi):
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
                ax.set_title(f"{heading(rec)} · t = {t:5.1f} s", fontsize=GIF_LEGEND_PT)
                writer.grab_frame()
        data = Path(tmp).read_bytes()
    finally:
        plt.close(fig)
        Path(tmp).unlink(missing_ok=True)
    atomic_write_bytes(output, data)
    return output

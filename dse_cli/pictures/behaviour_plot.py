"""The behaviour of a genome drawn top-down: the arena, the robots' paths coloured by FSM state (one
bot) or by bot (several bots, the state then shown by the line style) with heading arrows, start,
end, collisions (a cross where a contact begins) and turns on the spot (a circular arrow), titled
with world, fitness and seed (plot_behaviour), or as a GIF of the run (behaviour_anim.animate_behaviour). Colours
are Okabe and Ito's colour-blind-safe palette (dse_cli.pictures.picture).

`record` runs the genome once and keeps every control cycle's trace row (a fitness plug-in in a
world process of its own); a shared layout runs all num_bots bots together in one arena, an
isolated one a single bot.
"""

from __future__ import annotations

import dataclasses
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from ..episodes.assembly import Prepared
from ..episodes.controller import TRACE_HEADER
from ..errors import DseError, EvaluationFailed
from ..genome import Genome, genome_to_dict
from ..records import DONE, EXIT_CODES, EvalRequest, EvalResult
from ..seeds import derive_seed
from ..sim.placement import box_corners
from ..sim.worldspec import Shape, WorldSpec
from ..storage import atomic_write_bytes
from . import picture
from .picture import Look
from .world_plot import shape_patch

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
    seed: int  # the seed given to record (with explicit evaluation seeds: the first of them)
    seeds: list[int]  # each bot's evaluation seed
    layout: str
    fitness_name: str = ""  # the fitness function, by name (driver, gate, a plug-in's class)
    start: str = ""  # the genome's start state
    dist_collision: float = 0.2  # m: a lidar return at or below it counts as a collision (t_collision)
    components: tuple[dict[str, float], ...] = ()  # each bot's fitness components (t_collision, gate_passes, …)

    def column(self, bot: int, name: str) -> list[Any]:
        i = COL[name]
        return [row[i] for row in self.bots[bot]]

    @property
    def duration_s(self) -> float:
        return max((rows[-1][COL["time_s"]] for rows in self.bots if rows), default=0.0)


def record(prep: Prepared, genome: Genome, seed: int, in_process: bool = False,
           evaluate: Callable[[list[EvalRequest]], list[EvalResult]] | None = None,
           seeds: list[int] | None = None) -> Recording:
    """Run `genome` once per bot on one world of `prep` (shared: num_bots bots together; isolated: one).
    A fitness plug-in runs in a world process of its own (evaluate.run_requests), unless `in_process`:
    an evaluation that is not DONE raises EvaluationFailed with its status's exit code. `evaluate`
    (isolated only; a run's Coordinator.evaluate) runs the request on worlds that are already up instead:
    the same result (a slot's evaluation does not depend on its world), without loading the compiled
    core here. `seeds`: the evaluation seeds themselves (one per bot; e.g. a post-evaluation's), instead
    of those derived from `seed`."""
    from ..episodes.assembly import uses_plugin
    from ..run.evaluate import run_requests

    cfg = prep.cfg
    n = cfg.num_bots if cfg.layout == "shared" else 1
    explicit = seeds
    seeds = list(seeds) if seeds is not None else [derive_seed(seed, 0, i) for i in range(n)]
    if len(seeds) != n:
        raise DseError(f"record: {len(seeds)} seed(s) for {n} bot(s)")
    data = genome_to_dict(genome)
    if cfg.eval_mode == "swarm" and n > 1 and explicit is None:  # one swarm evaluation, as test-eval's first repeat
        return _record_swarm(prep, genome, seed, n)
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
                     [r.fitness for r in results], cfg.time_cycle, seed if explicit is None else seeds[0], seeds,
                     cfg.layout,
                     picture.fitness_name(cfg), genome.start, cfg.dist_collision,
                     tuple(dict(r.components) for r in results))


def _record_swarm(prep: Prepared, genome: Genome, seed: int, n: int) -> Recording:
    """One swarm evaluation (eval_mode swarm: the bots share its fitness, e.g. coverage's cells) with
    test-eval's seed for `seed`, split into its bots' traces; each bot's fitness is its fitness_bot<i>."""
    from ..episodes.assembly import uses_plugin
    from ..episodes.swarm import bot_seed
    from ..run.evaluate import run_requests

    cfg = prep.cfg
    request = EvalRequest(0, genome_to_dict(genome), derive_seed(seed, 0, 0), 0, n, trace=True)
    r = run_requests(prep, [request], apart=uses_plugin(prep))[0]
    if r.status != DONE:
        raise EvaluationFailed(f"swarm: {r.line} (nothing drawn)", EXIT_CODES[r.status])
    rows = [_parse_row(row) for row in r.trace]
    parsed = [[row for row in rows if int(row[0]) == i] for i in range(n)]
    return Recording(prep.world, parsed, {s.name: s.behaviour for s in genome.states},
                     [r.components[f"fitness_bot{i}"] for i in range(n)], cfg.time_cycle, seed,
                     [bot_seed(request.seed, i) for i in range(n)], cfg.layout, picture.fitness_name(cfg),
                     genome.start, cfg.dist_collision, tuple(dict(r.components) for _ in range(n)))


def _parse_row(row: Sequence[Any]) -> list[Any]:
    out: list[Any] = []
    for name, v in zip(TRACE_HEADER, row):
        out.append(str(v) if name in ("state", "behaviour") else int(v) if name == "contact" else float(v))
    return out


def state_colours(rec: Recording) -> dict[str, tuple[float, float, float]]:
    """One RGB colour per state, by the state's place in the genome (the same in every drawing):
    Okabe-Ito's colour-blind-safe colours for up to 8 states, then Tol's muted ones (picture.PALETTE)."""
    from matplotlib.colors import to_rgb

    return {s: to_rgb(picture.colour(i)) for i, s in enumerate(rec.states)}


def state_styles(rec: Recording) -> dict[str, Any]:
    """One line style per state (with its colour, so that the states also read in grey)."""
    return {s: STATE_STYLES[i % len(STATE_STYLES)] for i, s in enumerate(rec.states)}


def legend_states(rec: Recording) -> list[tuple[str, str]]:
    """(state, legend label) of the states the robots were in, and always the start state, in the
    genome's order: the states that cannot be reached, or were not, are left out."""
    seen = {row[COL["state"]] for rows in rec.bots for row in rows}
    return [(s, f"{s} ({beh}{', start' if s == rec.start else ''})") for s, beh in rec.states.items()
            if s in seen or s == rec.start]


def lidar_close(rec: Recording, bot: int) -> list[bool]:
    """Per row: the nearest lidar return is at or below dist_collision (what t_collision counts besides
    contact)."""
    return [0.0 < m <= rec.dist_collision + 1e-9 for m in rec.column(bot, "min")]


def gate_passes(rec: Recording, bot: int) -> list[int]:
    """The rows at which the bot passes the world's gate, by the gate fitness's rule (fitness.Gate):
    it crossed the gate line between the posts and is then GATE_HYSTERESIS_M beyond it on the other side."""
    from ..fitness import GATE_HYSTERESIS_M

    if rec.world.gate is None:
        return []
    (ax, ay), (bx, by) = rec.world.gate
    length = math.hypot(bx - ax, by - ay)
    side, through, prev, out = 0, False, None, []
    for i, (x, y) in enumerate(zip(rec.column(bot, "x_m"), rec.column(bot, "y_m"))):
        d = ((bx - ax) * (y - ay) - (by - ay) * (x - ax)) / length
        if prev is not None and (d > 0) != (prev[2] > 0):
            f = prev[2] / (prev[2] - d) if prev[2] != d else 0.0
            cx, cy = prev[0] + (x - prev[0]) * f, prev[1] + (y - prev[1]) * f
            u = ((cx - ax) * (bx - ax) + (cy - ay) * (by - ay)) / (length * length)
            through = 0.0 <= u <= 1.0
        prev = (x, y, d)
        if abs(d) > GATE_HYSTERESIS_M:
            now = 1 if d > 0 else -1
            if side and now != side and through:
                out.append(i)
            side = now
    return out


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


def mover_patch(shape: Shape, x: float, y: float, patch: Any) -> None:
    if shape.kind != "box":
        patch.set_center((x, y))
    else:
        patch.set_xy(box_corners(x, y, shape.yaw, shape.hx, shape.hy))


def include_paths(ax: Any, rec: Recording, margin: float = 0.15) -> None:
    """Widen the axes (fitted to the arena) to every bot's whole path: in a world without walls a robot
    drives out of the arena's bounds, and its path ran off the picture."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    for b, rows in enumerate(rec.bots):
        if rows:
            xs, ys = rec.column(b, "x_m"), rec.column(b, "y_m")
            x0, x1, y0, y1 = min(x0, min(xs) - margin), max(x1, max(xs) + margin), \
                min(y0, min(ys) - margin), max(y1, max(ys) + margin)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)


def draw_world(ax: Any, spec: WorldSpec) -> list[Any]:
    """Arena, static shapes, meshes and gate; returns legend handles."""
    from matplotlib.lines import Line2D

    from .world_plot import draw_geometry

    draw_geometry(ax, spec)
    handles = []
    if spec.gate is not None:
        (ax_, ay), (bx, by) = spec.gate
        ax.plot([ax_, bx], [ay, by], ls="--", color=picture.GATE_COLOUR, lw=2, zorder=2)
        ax.annotate("gate", ((ax_ + bx) / 2, (ay + by) / 2), xytext=(4, 4), textcoords="offset points",
                    color=picture.GATE_COLOUR, fontsize=8, zorder=6)
        handles.append(Line2D([], [], ls="--", color=picture.GATE_COLOUR, lw=2, label="gate"))
    return handles


def check_ext(output: Path, allowed: tuple[str, ...], what: str) -> str:
    ext = Path(output).suffix.lower()
    if ext not in allowed:
        raise DseError(f"{output}: unknown {what} format '{ext or '(none)'}'; use one of {', '.join(allowed)}")
    return ext


def plot_behaviour(rec: Recording, output: Path, title: str | None = None, look: Look = Look()) -> Path:
    """Draw the recording top-down into `output` (.png, .svg or .pdf, from the extension); the title
    is world, fitness and seed, under `title` (e.g. which genome) when given."""
    output = Path(output)
    ext = check_ext(output, PLOT_FORMATS, "plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with matplotlib.rc_context(picture.style()):
        fig = behaviour_figure(rec, title, look)
        try:
            buf = io.BytesIO()
            fig.savefig(buf, format=ext[1:], dpi=look.dpi)
        finally:
            plt.close(fig)
    atomic_write_bytes(output, buf.getvalue())
    return output


def behaviour_figure(rec: Recording, title: str | None = None, look: Look = Look()) -> Any:
    """The laid-out figure of plot_behaviour (the caller closes it): the drawing on the left, the legend
    on the right, and the title over both, wrapped to the figure's width (a genome's name and its
    fitness can be longer than the axes, and a centred axes title then ran off the figure's left)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=look.figsize(FIGSIZE), dpi=look.dpi)
    text, lines = picture.wrapped(f"{title}\n{heading(rec)}" if title else heading(rec), fig)
    fig.suptitle(text)
    fig.subplots_adjust(left=0.08, right=0.68, bottom=0.1, top=picture.top_below(fig, lines))
    _draw_behaviour(ax, rec)
    return fig


def _draw_behaviour(ax: Any, rec: Recording) -> None:
    from matplotlib.lines import Line2D

    colours, by_bot = state_colours(rec), len(rec.bots) > 1
    bots, styles = bot_colours(rec), state_styles(rec)
    handles = draw_world(ax, rec.world)
    duration = rec.duration_s
    for m in rec.world.moving:
        px, py = zip(*m.path)
        ax.plot(px, py, ls=":", color="0.45", lw=1.2, zorder=2)
        for t in [duration * k / 5 for k in range(6)]:
            x, y = m.pose_at(t)
            ax.add_patch(shape_patch(m.shape, x, y, facecolor="0.45", edgecolor="0.45", alpha=0.2, lw=0.5, zorder=1))
    if rec.world.moving:
        handles.append(Line2D([], [], ls=":", color="0.45", marker="s", alpha=0.5, label="moving body (path)"))
    step = max(1, round(ARROW_EVERY_S / rec.time_cycle))
    any_spin = False
    contact_s = lidar_s = 0.0
    hits_n = passes_n = 0
    for b, rows in enumerate(rec.bots):
        if not rows:
            continue
        xs, ys = rec.column(b, "x_m"), rec.column(b, "y_m")
        st = rec.column(b, "state")
        close = lidar_close(rec, b)
        start = 0
        for k in range(1, len(rows) + 1):  # one line per run of rows in the same state
            if k == len(rows) or st[k] != st[start]:
                lo = max(0, start - 1)
                ax.plot(xs[lo:k], ys[lo:k], ls=styles[st[start]], color=bots[b] if by_bot else colours[st[start]],
                        lw=2, zorder=3)
                start = k
        start = 0
        for k in range(1, len(rows) + 1):  # lidar ≤ dist_collision: a wide grey band under the path
            if k == len(rows) or close[k] != close[start]:
                if close[start]:  # (standing still, a line has no length: a disc then)
                    bx, by = xs[max(0, start - 1):k], ys[max(0, start - 1):k]
                    still = max(bx) - min(bx) < 0.02 and max(by) - min(by) < 0.02
                    ax.plot(bx, by, color="0.55", alpha=0.45, lw=13, solid_capstyle="round", zorder=2.5,
                            **({"marker": "o", "ms": 18, "mew": 0, "markevery": [0]} if still else {}))
                start = k
        spun = spins(rec, b)
        in_spin = {i for a, z in spun for i in range(a, z + 1)}
        idx = [i for i in range(0, len(rows), step) if i not in in_spin]  # a turn on the spot has its own mark
        yaw = rec.column(b, "yaw_rad")
        arrow = [bots[b] if by_bot else colours[st[i]] for i in idx]
        ax.quiver([xs[i] for i in idx], [ys[i] for i in idx], [0.15 * math.cos(yaw[i]) for i in idx],
                  [0.15 * math.sin(yaw[i]) for i in idx], color=arrow, angles="xy", scale_units="xy", scale=1,
                  width=0.004, zorder=4)
        for a, z in spun:
            ax.plot([sum(xs[a:z + 1]) / (z + 1 - a)], [sum(ys[a:z + 1]) / (z + 1 - a)], ls="",
                    marker=r"$\circlearrowleft$", color="black", ms=16, zorder=6)
        hits = collision_starts(rec, b)
        ax.plot([xs[i] for i in hits], [ys[i] for i in hits], "X", color=COLLISION_COLOUR, mec="black", ms=10,
                zorder=6)
        passed = gate_passes(rec, b)
        ax.plot([xs[i] for i in passed], [ys[i] for i in passed], ls="", marker="*", color="#F0E442", mec="black",
                ms=15, zorder=7)
        mark = bots[b] if by_bot else "black"  # start and end on top of every other mark
        ax.plot(xs[0], ys[0], "o", color=mark, mec="black", ms=8, zorder=8)
        ax.plot(xs[-1], ys[-1], "s", color=mark, mec="white", mew=1.5, ms=9, zorder=9)
        any_spin = any_spin or bool(spun)
        hits_n, passes_n = hits_n + len(hits), passes_n + len(passed)
        contact_s += sum(1 for c in rec.column(b, "contact") if c) * rec.time_cycle
        lidar_s += sum(close) * rec.time_cycle
        if by_bot:
            ax.annotate(f"bot {b}", (xs[0], ys[0]), xytext=(6, -14), textcoords="offset points", color=bots[b])
    include_paths(ax, rec)
    for s, label in legend_states(rec):
        handles.append(Line2D([], [], color="0.2" if by_bot else colours[s], ls=styles[s], lw=2.5, label=label))
    if by_bot:
        handles += [Line2D([], [], color=bots[b], lw=4, label=f"bot {b}") for b in range(len(rec.bots))]
    d = f"{rec.dist_collision:g}"
    handles += [Line2D([], [], ls="", marker="o", color="black", label="start"),
                Line2D([], [], ls="", marker="s", color="black", mec="white", label="end"),
                Line2D([], [], ls="", marker="X", color=COLLISION_COLOUR, mec="black", ms=9,
                       label=f"collision (contact begins):\n{hits_n}, {contact_s:.1f} s in contact" if hits_n
                       else "collision (none): 0.0 s"),
                Line2D([], [], color="0.55", alpha=0.45, lw=13,
                       label=f"lidar ≤ {d} m: {lidar_s:.1f} s"),
                Line2D([], [], ls="", marker=r"$\circlearrowleft$", color="black", ms=13,
                       label="turn on the spot" if any_spin else "turn on the spot (none)")]
    if rec.world.gate is not None:
        handles.append(Line2D([], [], ls="", marker="*", color="#F0E442", mec="black", ms=13,
                              label=f"gate pass: {passes_n}"))
    # long handles, so that each state's line style shows
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False, handlelength=3.2)
    ax.annotate(f"t_collision (test-eval, fitness) counts each cycle in contact or with lidar ≤ {d} m",
                (0, 0), xycoords="figure fraction", xytext=(6, 4), textcoords="offset points", fontsize="small",
                color="0.3")


def frame_count(rec: Recording, fps: int, speed: float) -> int:
    """Frames of animate_behaviour: `speed` simulated seconds per real second at `fps`."""
    return max(1, round(rec.duration_s * fps / speed))

"""The GIF of a behaviour recording (behaviour_plot.animate_behaviour): footprints filled with the
state's colour (outlined in each bot's colour when there are several), the trail so far coloured by
state as in the still picture, moving bodies at each frame's time, a legend readable on a slide."""

from __future__ import annotations

import bisect
import os
import tempfile
from pathlib import Path

from ..errors import DseError
from ..sim import robot
from ..sim.placement import box_corners
from ..storage import atomic_write_bytes
from . import picture
from .behaviour_plot import (
    COL,
    GIF_DPI,
    GIF_FIGSIZE,
    GIF_LEGEND_PT,
    Recording,
    bot_colours,
    check_ext,
    draw_world,
    frame_count,
    heading,
    include_paths,
    legend_states,
    mover_patch,
    state_colours,
)
from .picture import Look
from .world_plot import shape_patch


def animate_behaviour(rec: Recording, output: Path, fps: int = 20, speed: float = 10.0,
                      look: Look = Look(GIF_DPI)) -> Path:
    """A GIF of the run (here, not in behaviour_plot, which this module builds on: no import circle)."""
    return animate(rec, output, fps, speed, look)


# over 60 statements: one GIF's figure, legend, frames and writer, read top to bottom
def animate(rec: Recording, output: Path, fps: int, speed: float, look: Look) -> Path:  # noqa: PLR0915
    """A GIF of the run: footprints coloured by state (outlined in each bot's colour when there are
    several), the trail so far coloured by state, moving bodies at each frame's time; a legend readable
    on a slide."""
    output = Path(output)
    check_ext(output, (".gif",), "animation")
    if fps < 1 or not speed > 0:
        raise DseError(f"animation: fps must be >= 1 and speed > 0 (got fps {fps}, speed {speed})")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import PillowWriter
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Polygon

    colours, bots = state_colours(rec), bot_colours(rec)
    many = len(rec.bots) > 1
    with matplotlib.rc_context(picture.style()):
        fig, ax = plt.subplots(figsize=look.figsize(GIF_FIGSIZE), dpi=look.dpi)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.26, top=0.9)
    draw_world(ax, rec.world)
    include_paths(ax, rec)
    movers = []
    for m in rec.world.moving:
        px, py = zip(*m.path)
        ax.plot(px, py, ls=":", color=picture.colour(1), lw=1)
        movers.append(ax.add_patch(shape_patch(m.shape, *m.pose_at(0.0), facecolor=picture.colour(1), zorder=2)))
    times = [rec.column(b, "time_s") for b in range(len(rec.bots))]
    xs = [rec.column(b, "x_m") for b in range(len(rec.bots))]
    ys = [rec.column(b, "y_m") for b in range(len(rec.bots))]
    # the trail: one segment per control cycle, in the colour of the state it was driven in
    segments = [list(zip(zip(x[:-1], y[:-1]), zip(x[1:], y[1:]))) for x, y in zip(xs, ys)]
    seg_colours = [[colours[r[COL["state"]]] for r in rows[1:]] for rows in rec.bots]
    paths = [LineCollection([], lw=2.0, zorder=3) for _ in rec.bots]
    for path in paths:
        ax.add_collection(path)
    bodies = [Polygon(box_corners(0, 0, 0, 0, 0), closed=True, edgecolor=bots[b] if many else "black",
                      lw=2.0 if many else 0.5, zorder=4) for b in range(len(rec.bots))]
    for body in bodies:
        ax.add_patch(body)
    handles = [Line2D([], [], ls="-", lw=2, marker="s", ms=10, color=colours[s], label=label)
               for s, label in legend_states(rec)]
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
                    mover_patch(m.shape, *m.pose_at(t), patch)
                for b, rows in enumerate(rec.bots):
                    k = bisect.bisect_right(times[b], t + 1e-9) - 1
                    if k < 0:
                        bodies[b].set_visible(False)
                        continue
                    x, y, th = rows[k][COL["x_m"]], rows[k][COL["y_m"]], rows[k][COL["yaw_rad"]]
                    bodies[b].set_xy(box_corners(*robot.footprint_box(x, y, th)))
                    bodies[b].set_facecolor(colours[rows[k][COL["state"]]])
                    bodies[b].set_visible(True)
                    paths[b].set_segments(segments[b][:k])
                    paths[b].set_color(seg_colours[b][:k])
                ax.set_title(f"{heading(rec)} · t = {t:5.1f} s", fontsize=GIF_LEGEND_PT)
                writer.grab_frame()
        data = Path(tmp).read_bytes()
    finally:
        plt.close(fig)
        Path(tmp).unlink(missing_ok=True)
    atomic_write_bytes(output, data)
    return output

"""Any world drawn from above (`dse world show -o`): arena, walls and primitives, meshes (their
footprint, and their slice at the lidar's height as the robot sees it), moving bodies' paths,
spawn poses and the gate."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

from ..errors import DseError
from ..sim import robot
from ..sim.placement import box_corners
from ..sim.worldspec import WorldSpec
from ..storage import atomic_write_bytes
from . import picture

FORMATS = (".png", ".svg", ".pdf")
MAX_FOOTPRINT_TRIANGLES = 200_000  # beyond this, only the slice of a mesh is drawn


def shape_patch(shape: Any, x: float, y: float, **kw: Any) -> Any:
    """A matplotlib patch of a box or circle shape centred at (x, y) (a moving body's pose, or its own)."""
    from matplotlib.patches import Circle, Polygon

    if shape.kind != "box":
        return Circle((x, y), shape.r, **kw)
    return Polygon(box_corners(x, y, shape.yaw, shape.hx, shape.hy), closed=True, **kw)


def draw_geometry(ax: Any, spec: WorldSpec, margin: float = 0.15) -> None:
    """The static shapes and meshes of `spec` on `ax`, with the axes fitted to the arena."""
    from matplotlib.collections import LineCollection, PolyCollection

    from ..sim.meshes import slice_segments

    for shape in spec.static:
        ax.add_patch(shape_patch(shape, shape.x, shape.y, facecolor="0.55", edgecolor="0.3", lw=0.5, zorder=1))
    if spec.meshes:
        if sum(len(m.faces) for m in spec.meshes) <= MAX_FOOTPRINT_TRIANGLES:
            tris = [m.vertices[m.faces][:, :, :2] for m in spec.meshes]
            for t in tris:
                ax.add_collection(PolyCollection(list(t), facecolor="0.8", edgecolor="none", zorder=0))
        seg = slice_segments(spec.meshes, robot.LIDAR_OFFSET_M[2])
        ax.add_collection(LineCollection(list(seg.reshape(-1, 2, 2)), colors="0.2", linewidths=1.2, zorder=1))
    (cx, cy), (sx, sy) = spec.center_m, spec.size_m
    ax.set_xlim(cx - sx / 2 - margin, cx + sx / 2 + margin)
    ax.set_ylim(cy - sy / 2 - margin, cy + sy / 2 + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def plot_world(spec: WorldSpec, output: Path) -> Path:
    """Draw `spec` from above into `output` (.png, .svg or .pdf, from the extension)."""
    output = Path(output)
    ext = output.suffix.lower()
    if ext not in FORMATS:
        raise DseError(f"{output}: unknown picture format '{ext or '(none)'}'; use one of {', '.join(FORMATS)}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    (sx, sy) = spec.size_m
    width = 8.0  # the plot takes about 70 % of it, the legend the rest
    fig, ax = plt.subplots(figsize=(width, max(3.0, min(10.0, 0.7 * width * sy / max(sx, 1e-6) + 1.0))), dpi=100)
    try:
        draw_geometry(ax, spec)
        handles = [Line2D([], [], color="0.45", lw=6, label="obstacles")]
        if spec.meshes:
            handles.append(Line2D([], [], color="0.2", lw=1.2, label="mesh at lidar height"))
        for m in spec.moving:
            px, py = zip(*m.path)
            ax.plot(px, py, ls=":", color=picture.colour(1), lw=1.2, zorder=2)
            ax.add_patch(shape_patch(m.shape, m.shape.x, m.shape.y, facecolor=picture.colour(1), alpha=0.4, zorder=1))
        if spec.moving:
            handles.append(Line2D([], [], ls=":", color=picture.colour(1), label="moving body (path)"))
        if spec.gate is not None:
            (ax_, ay), (bx, by) = spec.gate
            ax.plot([ax_, bx], [ay, by], ls="--", color=picture.GATE_COLOUR, lw=2, zorder=2)
            handles.append(Line2D([], [], ls="--", color=picture.GATE_COLOUR, lw=2, label="gate"))
        for i, (x, y, th) in enumerate(spec.spawn):
            ax.plot([x], [y], "o", color=picture.colour(0), ms=5, zorder=4)
            ax.arrow(x, y, 0.2 * math.cos(th), 0.2 * math.sin(th), width=0.01, color=picture.colour(0), zorder=4)
            ax.annotate(str(i), (x, y), xytext=(4, -10), textcoords="offset points",
                        color=picture.colour(0), fontsize=8)
        handles.append(Line2D([], [], marker="o", ls="", color=picture.colour(0), label="spawn poses"))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
        ax.set_title(f"{spec.name}: {len(spec.static)} shape(s), {len(spec.meshes)} mesh(es)", fontsize=10)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format=ext[1:])
    finally:
        plt.close(fig)
    atomic_write_bytes(output, buf.getvalue())
    return output

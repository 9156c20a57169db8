"""Plots of a run: the Pareto front of hall_of_fame.json, and an FSM genome as a Graphviz graph.

matplotlib is imported lazily inside the functions (headless, Agg), so importing this module is cheap.
Every output is written atomically: rendered in memory, then written through a temporary file.
"""

from __future__ import annotations

import io
import math
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import reading
from ..errors import DseError
from ..genome import Genome, reachable_states
from ..storage import atomic_write_bytes, atomic_write_text
from . import picture
from .curves import STATS_FORMATS, aggregate_stats, load_stats, plot_stats, stats_objectives  # noqa: F401
from .picture import Look

if TYPE_CHECKING:
    from ..template import Template

FSM_FORMATS = (".png", ".svg", ".pdf", ".dot")
INSTALL_HINT = ("install Graphviz (Debian/Ubuntu: sudo apt-get install graphviz; macOS: brew install graphviz; "
                "others: https://graphviz.org/download/)")


class MissingDotError(DseError):
    """The Graphviz `dot` program is not on the PATH; the .dot source was written instead."""

    exit_code = 3


def _format(output: Path, allowed: tuple[str, ...]) -> str:
    suffix = output.suffix.lower()
    if suffix not in allowed:
        raise DseError(f"{output}: unknown output format '{output.suffix or '(none)'}'; "
                       f"use one of {', '.join(allowed)}")
    return suffix[1:]


def _render_figure(fig: Any, output: Path, fmt: str, dpi: int = 100) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi)
    atomic_write_bytes(output, buf.getvalue())


# ---------------------------------------------------------------------------------------------------------------
# the Pareto front of a multi-objective run


def load_front(path: Path) -> tuple[dict[str, str], list[dict[str, Any]]]:
    """(objectives name -> direction, individuals) of a multi-objective run's hall_of_fame.json."""
    path = Path(path)
    hof = path / "hall_of_fame.json" if path.is_dir() else path
    try:
        data = reading.read_json(hof, "hall of fame")
    except DseError as exc:
        raise DseError(f"{hof}: cannot be read as a dse hall_of_fame.json ({exc}); give a run directory") from None
    if not isinstance(data, dict) or not isinstance(data.get("objectives"), dict):
        raise DseError(f"{hof}: not a multi-objective run (its hall of fame has no objectives); "
                       "evolve with --objectives, e.g. --objectives distance,collision_time")
    individuals = data.get("individuals")
    if not isinstance(individuals, list) or not individuals:
        raise DseError(f"{hof}: the Pareto front is empty (no individual with a valid evaluation yet)")
    return data["objectives"], individuals


def plot_front(path: Path, output: Path, objectives: list[str] | None = None, look: Look = Look()) -> Path:
    """The front of hall_of_fame.json: 2 objectives as a scatter with the front's staircase, 3 as
    pairwise panels; each point is labelled with its rank K (for test-eval --rank K)."""
    import matplotlib

    fmt = _format(output, STATS_FORMATS)
    with matplotlib.rc_context(picture.style()):
        fig = front_figure(path, objectives, look)
        _render_figure(fig, output, fmt, look.dpi)
    return output


def front_figure(path: Path, objectives: list[str] | None = None, look: Look = Look()) -> Any:
    """The Figure plot_front writes; rank labels placed where they overlap no other label."""
    from ..evolution.pareto import non_dominated

    directions, individuals = load_front(path)
    names = objectives or list(directions)
    unknown = [n for n in names if n not in directions]
    if unknown:
        raise DseError(f"--objectives: '{unknown[0]}' is not an objective of this run; it has "
                       f"{', '.join(directions)}")
    if len(names) not in (2, 3) or len(set(names)) != len(names):
        raise DseError(f"plot-front draws 2 or 3 different objectives; this run has {', '.join(directions)}: "
                       "choose with --objectives a,b")
    try:
        values = {n: [float(e["objectives"][n]) for e in individuals] for n in names}
    except (KeyError, TypeError, ValueError) as exc:
        raise DseError(f"{path}: an individual has no number for objective {exc}; not a dse hall of fame") from None

    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    pairs = [(names[0], names[1])] if len(names) == 2 else [(names[0], names[1]), (names[0], names[2]),
                                                            (names[1], names[2])]
    fig = Figure(figsize=look.figsize((7, 6) if len(pairs) == 1 else (15, 5)), dpi=look.dpi)
    FigureCanvasAgg(fig)
    drawn = []
    for k, (a, b) in enumerate(pairs):
        ax = fig.add_subplot(1, len(pairs), k + 1)
        xs, ys = values[a], values[b]
        ax.scatter(xs, ys, color="C0", zorder=3)
        drawn.append((ax, xs, ys))
        pts = [(xs[i], ys[i]) for i in non_dominated(list(zip(xs, ys)), [directions[a], directions[b]])]
        sx, sy = (1.0 if directions[a] == "max" else -1.0), (1.0 if directions[b] == "max" else -1.0)
        pts.sort(key=lambda p: (sx * p[0], -sy * p[1]))
        corners = []
        for i, p in enumerate(pts):  # the boundary of what the front dominates
            corners.append(p)
            if i + 1 < len(pts):
                corners.append((p[0], pts[i + 1][1]))
        ax.plot([c[0] for c in corners], [c[1] for c in corners], color="C1", zorder=2, label="front")
        ax.set_xlabel(picture.objective_label(a, directions[a]))
        ax.set_ylabel(picture.objective_label(b, directions[b]))
        ax.grid(True, alpha=0.4)
    info = picture.run_info(Path(path))
    fig.suptitle(picture.title([info], "Pareto front") + f"\n{len(individuals)} individuals (label = --rank)")
    fig.tight_layout()
    for ax, xs, ys in drawn:
        _rank_labels(fig, ax, xs, ys)
    return fig


# label offsets tried in turn (points): near the point first, then further out with a leader line
_OFFSETS = [(round(r * math.cos(a * math.pi / 8), 1), round(r * math.sin(a * math.pi / 8), 1))
            for r in (6, 12, 18, 26, 36, 48, 62, 80) for a in (1, 7, 9, 15, 0, 8, 4, 12, 2, 6, 10, 14, 3, 5, 11, 13)]


def _rank_labels(fig: Any, ax: Any, xs: list[float], ys: list[float]) -> None:
    """Label each point with its rank at the first offset whose text overlaps no point and no label
    placed before (matplotlib has no label placement of its own; measured with the renderer's text
    extents); further out, a thin line leads to the point."""
    from matplotlib.text import Text
    from matplotlib.transforms import Bbox

    renderer = fig.canvas.get_renderer()
    r = 4.0 * fig.dpi / 72  # the markers' radius in pixels (scatter's default size: 36 pt²)
    placed: list[Any] = [Bbox.from_extents(px - r, py - r, px + r, py + r)
                         for px, py in ax.transData.transform(list(zip(xs, ys)))]
    for rank, (x, y) in enumerate(zip(xs, ys), start=1):
        for dx, dy in _OFFSETS:
            far = math.hypot(dx, dy) > 7
            text = ax.annotate(str(rank), (x, y), textcoords="offset points", xytext=(dx, dy), fontsize="small",
                               ha="left" if dx > 1 else "right" if dx < -1 else "center",
                               va="bottom" if dy > 1 else "top" if dy < -1 else "center",
                               arrowprops={"arrowstyle": "-", "color": "0.5", "lw": 0.6} if far else None)
            text.update_positions(renderer)
            box = Text.get_window_extent(text, renderer).expanded(1.1, 1.1)  # the text's, not its leader line's
            if not any(box.overlaps(p) for p in placed) or (dx, dy) == _OFFSETS[-1]:
                placed.append(box)
                break
            text.remove()


# ---------------------------------------------------------------------------------------------------------------
# FSM graphs


def _escape(text: str) -> str:
    """Text for a DOT label: backslashes kept as backslashes and newlines as \\n (graphviz quotes the rest)."""
    return text.replace("\\", "\\\\").replace("\n", "\\n")


def fsm_graph(genome: Genome, title: str | None = None, look: Look | None = None) -> Any:
    """The genome as a graphviz.Digraph: one node per reachable state, edges numbered in the order they
    are checked, the start state doubled with an arrow into it. States that cannot be reached from the
    start are not drawn (they never run; a note under the title counts them), and the self-loops of a
    state are one loop whose label lists their guards, one per line (several loops' labels would be
    struck through by the other loops). `look` sets the resolution (dpi) and the largest size (inches,
    kept in proportion)."""
    import graphviz

    reachable = reachable_states(genome)
    hidden = sum(1 for s in genome.states if s.name not in reachable)
    label = "\\n".join(_escape(t) for t in (title, f"({hidden} unreachable state{'s' if hidden != 1 else ''} "
                                                  "not drawn)" if hidden else None) if t)
    graph: dict[str, str] = {"rankdir": "LR", "fontname": "Helvetica"}
    if label:
        graph.update(label=label, labelloc="t")
    if look is not None:
        graph["dpi"] = str(look.dpi)
        if look.size_in:
            graph["size"] = f"{look.size_in[0]:g},{look.size_in[1]:g}!"
    g = graphviz.Digraph("fsm", graph_attr=graph, node_attr={"shape": "ellipse", "fontname": "Helvetica"},
                         edge_attr={"fontname": "Helvetica", "fontsize": "10"})
    g.node("__start", shape="point", width="0.12", label="")
    for state in genome.states:
        if state.name in reachable:
            extra = {"peripheries": "2", "style": "bold"} if state.name == genome.start else {}
            g.node(state.name, label=_escape(f"{state.name}\n{state.behaviour}"), **extra)
    g.edge("__start", genome.start)
    order: dict[str, int] = {}
    loops: dict[str, list[str]] = {}
    for t in genome.transitions:
        order[t.src] = order.get(t.src, 0) + 1
        if t.src not in reachable:
            continue
        text = _escape(f"{order[t.src]}: {t.guard_text}")
        if t.src == t.dst:
            loops.setdefault(t.src, []).append(text)
        else:
            g.edge(t.src, t.dst, label=text)
    for src, texts in loops.items():
        g.edge(src, src, label=texts[0] if len(texts) == 1 else "\\l".join(texts) + "\\l")
    return g


def fsm_dot(genome: Genome, title: str | None = None, look: Look | None = None) -> str:
    """The Graphviz DOT source of a genome (fsm_graph's)."""
    return str(fsm_graph(genome, title, look).source)


def plot_fsm(genome: Genome, output: Path, title: str | None = None, look: Look | None = None) -> Path:
    """Draw a genome to .png, .svg, .pdf (rendered by the Graphviz `dot` program through the graphviz
    package) or write its .dot source."""
    import graphviz

    fmt = _format(output, FSM_FORMATS)
    g = fsm_graph(genome, title, look)
    if fmt == "dot":
        atomic_write_text(output, g.source)
        return output
    if shutil.which("dot") is None:
        dot_path = output.with_suffix(".dot")
        atomic_write_text(dot_path, g.source)
        raise MissingDotError(f"{output}: the Graphviz program 'dot' is not on the PATH; wrote the graph source "
                              f"to {dot_path} instead; {INSTALL_HINT}, or render it elsewhere with "
                              f"dot -T{fmt} {dot_path} -o {output}")
    try:
        data = g.pipe(format=fmt)
    except graphviz.ExecutableNotFound:
        raise MissingDotError(f"{output}: the Graphviz program 'dot' cannot be run; {INSTALL_HINT}") from None
    except graphviz.CalledProcessError as exc:
        detail = (exc.stderr or b"").decode("utf-8", "replace").strip().splitlines()
        raise DseError(f"{output}: dot -T{fmt} failed (exit {exc.returncode}): "
                       f"{detail[0] if detail else 'no output'}") from None
    except OSError as exc:
        raise DseError(f"{output}: running dot failed: {exc}") from None
    if not data:
        raise DseError(f"{output}: dot -T{fmt} gave no output")
    atomic_write_bytes(output, data)
    return output


def genome_source(path: Path, tmpl: Template, rank: int = 1) -> tuple[Genome, str]:
    """A genome from a genome JSON file, a hall_of_fame.json (entry `rank`, 1 = best) or a run directory
    (its hall_of_fame.json), and a title saying where it came from."""
    from ..run.evaluate import load_genome_file

    path = Path(path)
    label = path.name
    if path.is_dir():
        hof = path / "hall_of_fame.json"
        if not hof.is_file():
            raise DseError(f"{path}: no hall_of_fame.json in this directory; give a dse run directory, "
                           "a hall_of_fame.json or a genome JSON file")
        label = f"{picture.STAMP.sub('', path.resolve().name) or path.resolve().name}/{hof.name}"  # no timestamp
        path = hof
    genome = load_genome_file(path, tmpl, rank)
    entry = _hall_of_fame_entry(path, rank)
    if entry is None:
        return genome, label
    details = []
    if entry.get("uid") is not None:
        details.append(f"uid {entry['uid']}")
    fitness = entry.get("fitness")
    fresh = [(ph, v) for ph, v in (entry.get("post_eval") or {}).items() if isinstance(v, dict) and v.get("num_evals")]
    if fresh and isinstance(fresh[0][1].get("fitness"), (int, float)):  # the run's physics first
        ph, v = fresh[0]
        details.append(f"fresh-seed fitness {v['fitness']:.4g} on {v['num_evals']} seeds ({ph})")
    if isinstance(fitness, (int, float)) and math.isfinite(fitness):
        details.append(f"{'in-run ' if fresh else 'in-run fitness '}{fitness:.4g}")
    return genome, f"{label} rank {rank}" + (f" ({', '.join(details)})" if details else "")


def _hall_of_fame_entry(path: Path, rank: int) -> dict[str, Any] | None:
    try:
        data = reading.read_json(path, "hall of fame")
    except DseError:  # not a hall of fame: read as a genome, which says why
        return None
    if isinstance(data, dict) and isinstance(data.get("individuals"), list):
        entry = data["individuals"][rank - 1]
        return entry if isinstance(entry, dict) else None
    return None

"""Plots of a run: fitness (and, in multi-objective runs, each objective and the hypervolume) over
generations from stats.csv, the Pareto front of hall_of_fame.json, and an FSM genome as a Graphviz graph.

matplotlib is imported lazily inside the functions (headless, Agg), so importing this module is cheap.
Every output is written atomically: rendered in memory, then written through a temporary file.
"""

from __future__ import annotations

import io
import math
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import picture, reading
from .errors import DseError
from .genome import Genome, reachable_states
from .picture import Look
from .storage import atomic_write_bytes, atomic_write_text

if TYPE_CHECKING:
    import pandas as pd

    from .template import Template

STATS_FORMATS = (".png", ".svg", ".pdf")
FSM_FORMATS = (".png", ".svg", ".pdf", ".dot")
REQUIRED_COLUMNS = ("generation", "fitness_max", "fitness_mean", "fitness_std")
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


# ---------------------------------------------------------------------------------------------------------------
# stats.csv


def _stats_path(path: Path) -> Path:
    if path.is_dir():
        csv_path = path / "stats.csv"
        if not csv_path.is_file():
            raise DseError(f"{path}: no stats.csv in this directory; give a dse run directory or a stats.csv file")
        return csv_path
    if not path.exists():
        raise DseError(f"{path}: no such file; give a dse run directory or its stats.csv")
    return path


def load_stats(path: Path) -> pd.DataFrame:
    """The rows of a stats.csv (or a run directory's), one per generation, sorted by generation."""
    import pandas as pd

    csv_path = _stats_path(path)
    try:
        df = pd.read_csv(csv_path)
    except pd.errors.EmptyDataError:
        raise DseError(f"{csv_path}: empty file, not a dse stats file") from None
    except (pd.errors.ParserError, UnicodeDecodeError, OSError) as exc:
        raise DseError(f"{csv_path}: not a readable CSV file: {str(exc).splitlines()[0]}") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise DseError(f"{csv_path}: not a dse stats file: missing columns {', '.join(missing)}")
    if df.empty:
        raise DseError(f"{csv_path}: no generations yet (only a header); run more generations first")
    raw = pd.read_csv(csv_path, dtype=str, keep_default_na=False)  # the text, to tell "nan" from a missing field
    values = {c: pd.to_numeric(df[c], errors="coerce") for c in REQUIRED_COLUMNS}
    written_nan = {c: raw[c].str.strip().str.lower().isin(("nan", "inf", "-inf")) for c in REQUIRED_COLUMNS}
    bad = [(int(i), c) for c in REQUIRED_COLUMNS for i in (values[c].isna() & ~written_nan[c]).to_numpy().nonzero()[0]]
    if bad:  # a short or damaged row is named, never dropped (a NaN written as "nan" is a value)
        row, column = min(bad)
        raise DseError(f"{csv_path}: line {row + 2}: column {column} holds {raw[column].iloc[row]!r}, not a number; "
                       "repair or delete that row")
    for column in REQUIRED_COLUMNS:
        df[column] = values[column]
    if df["generation"].isna().any():
        raise DseError(f"{csv_path}: column generation holds a value that is not a number")
    df["generation"] = df["generation"].astype(int)
    return df.drop_duplicates("generation", keep="last").sort_values("generation").reset_index(drop=True)


def _render_figure(fig: Any, output: Path, fmt: str, dpi: int = 100) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi)
    atomic_write_bytes(output, buf.getvalue())


def plot_stats(inputs: list[Path], output: Path, aggregate: bool = False, labels: list[str] | None = None,
               look: Look = Look()) -> Path:
    """Plot best and mean fitness over generations of one or more runs (stats.csv files or run directories).

    With `aggregate` the runs are summarised: mean across runs of the best and of the mean fitness per
    generation (the generations all runs have) with a t-based 95 % confidence band of that mean. The
    title names the runs' world, fitness and seeds (from their config.toml); several runs are told apart
    in the legend by the settings that differ between them (picture.short_labels)."""
    import matplotlib

    with matplotlib.rc_context(picture.style()):
        return _plot_stats(inputs, output, aggregate, labels, look)


def _plot_stats(inputs: list[Path], output: Path, aggregate: bool, labels: list[str] | None, look: Look) -> Path:
    fmt = _format(output, STATS_FORMATS)
    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise DseError("no stats to plot: give at least one stats.csv or run directory")
    if labels is not None and len(labels) != len(inputs):
        raise DseError(f"{len(labels)} label(s) for {len(inputs)} input(s); give one label per input")
    if aggregate and len(inputs) < 2:
        raise DseError("aggregate needs at least 2 runs to compute a confidence band; give more inputs "
                       "or plot without aggregation")
    frames = [load_stats(p) for p in inputs]
    infos = [picture.run_info(p) for p in inputs]
    names = list(labels) if labels is not None else picture.short_labels(infos)

    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    objectives = [] if aggregate else stats_objectives(frames)
    panels = 1 + len(objectives) + (1 if objectives else 0)
    fig = Figure(figsize=look.figsize((8, 5) if panels == 1 else (8, 2.6 * panels + 1)))
    axes = [fig.add_subplot(panels, 1, k + 1) for k in range(panels)]
    ax = axes[0]
    if aggregate:
        _draw_aggregate(ax, frames)
        ax.set_title(f"fitness over generations: mean of {len(frames)} runs (t-based 95 % confidence band)")
    elif len(frames) == 1:
        df = frames[0]
        gen = df["generation"]
        ax.plot(gen, df["fitness_max"], color="C0", label="best")
        ax.plot(gen, df["fitness_mean"], color="C1", label="mean")
        ax.fill_between(gen, df["fitness_mean"] - df["fitness_std"], df["fitness_mean"] + df["fitness_std"],
                        color="C1", alpha=0.25, linewidth=0, label="mean ± std")
        ax.set_title(picture.title(infos, "fitness over generations"))
    else:
        for i, (df, name) in enumerate(zip(frames, names)):
            colour = f"C{i % 10}"
            ax.plot(df["generation"], df["fitness_max"], color=colour, linestyle="-", label=f"{name}")
            ax.plot(df["generation"], df["fitness_mean"], color=colour, linestyle="--")
        ax.set_title(picture.title(infos, "fitness over generations") + "\n(best solid, mean dashed)")
    if aggregate:
        fig.suptitle(picture.title(infos, "runs"))
    ax.set_ylabel(picture.fitness_label(picture.join_values([i.fitness for i in infos if i.fitness])))
    for a, name in zip(axes[1:], objectives + ["hypervolume"]):
        for i, (df, run_name) in enumerate(zip(frames, names)):
            colour, label = f"C{i % 10}", (f"{run_name} " if len(frames) > 1 else "")
            if name == "hypervolume":
                a.plot(df["generation"], df[name], color=colour, label=f"{label}hypervolume")
                continue
            a.plot(df["generation"], df[f"{name}_mean"], color=colour, label=f"{label}mean")
            a.fill_between(df["generation"], df[f"{name}_min"], df[f"{name}_max"], color=colour, alpha=0.2,
                           linewidth=0, label=f"{label}min to max")
        a.set_ylabel(picture.hypervolume_label(objectives) if name == "hypervolume" else picture.with_unit(name))
    for a in axes:
        a.xaxis.set_major_locator(MaxNLocator(integer=True))
        a.grid(True, alpha=0.4)
        a.legend(loc="best")
    axes[-1].set_xlabel("generation (0 = the initial population)")
    fig.tight_layout()
    _render_figure(fig, output, fmt, look.dpi)
    return output


def stats_objectives(frames: list[pd.DataFrame]) -> list[str]:
    """The objectives (NAME_min, NAME_max, NAME_mean columns) all frames have, when they have hypervolume."""
    if not all("hypervolume" in df.columns for df in frames):
        return []
    names = [c[:-4] for c in frames[0].columns if c.endswith("_min") and c != "fitness_min"]
    return [n for n in names if all(f"{n}_{s}" in df.columns for df in frames for s in ("min", "max", "mean"))]


def aggregate_stats(frames: list[pd.DataFrame]) -> pd.DataFrame:
    """Per generation common to all runs: mean across runs of fitness_max and fitness_mean, and the
    half-width of its t-based 95 % confidence interval, t_{0.975, n-1} s / sqrt(n) (s: the sample
    standard deviation of the n runs; with 2 to 5 runs t is 12.7 to 2.78, where 1.96 would make the
    band 1.4 to 6.5 times too narrow); 0 with one run."""
    import pandas as pd
    from scipy import stats

    common = set(frames[0]["generation"])
    for df in frames[1:]:
        common &= set(df["generation"])
    if not common:
        raise DseError("the runs have no generation in common; nothing to aggregate")
    gens = sorted(common)
    result = pd.DataFrame({"generation": gens})
    for column in ("fitness_max", "fitness_mean"):
        table = pd.concat([df.set_index("generation").loc[gens, column].reset_index(drop=True) for df in frames],
                          axis=1)
        n = table.count(axis=1)
        result[column] = table.mean(axis=1)
        t = stats.t.ppf(0.975, (n - 1).clip(lower=1))
        result[column + "_ci"] = (t * table.std(axis=1, ddof=1) / n.pow(0.5)).fillna(0.0)
    return result


def _draw_aggregate(ax: Any, frames: list[pd.DataFrame]) -> None:
    agg = aggregate_stats(frames)
    gen = agg["generation"]
    for column, colour, label in (("fitness_max", "C0", "best"), ("fitness_mean", "C1", "mean")):
        mean, half = agg[column], agg[column + "_ci"]
        ax.plot(gen, mean, color=colour, label=f"{label} (mean of {len(frames)} runs)")
        ax.fill_between(gen, mean - half, mean + half, color=colour, alpha=0.25, linewidth=0,
                        label=f"{label}: t-based 95 % CI of the mean")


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

    with matplotlib.rc_context(picture.style()):
        return _plot_front(path, output, objectives, look)


def _plot_front(path: Path, output: Path, objectives: list[str] | None, look: Look) -> Path:
    from .pareto import non_dominated

    fmt = _format(output, STATS_FORMATS)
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
    from matplotlib.figure import Figure

    pairs = [(names[0], names[1])] if len(names) == 2 else [(names[0], names[1]), (names[0], names[2]),
                                                            (names[1], names[2])]
    fig = Figure(figsize=look.figsize((7, 6) if len(pairs) == 1 else (15, 5)))
    for k, (a, b) in enumerate(pairs):
        ax = fig.add_subplot(1, len(pairs), k + 1)
        xs, ys = values[a], values[b]
        ax.scatter(xs, ys, color="C0", zorder=3)
        for rank, (x, y) in enumerate(zip(xs, ys), start=1):
            ax.annotate(str(rank), (x, y), textcoords="offset points", xytext=(4, 4), fontsize="small")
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
    _render_figure(fig, output, fmt, look.dpi)
    return output


# ---------------------------------------------------------------------------------------------------------------
# FSM graphs


def _escape(text: str) -> str:
    """Text for a DOT label: backslashes kept as backslashes and newlines as \\n (graphviz quotes the rest)."""
    return text.replace("\\", "\\\\").replace("\n", "\\n")


def fsm_graph(genome: Genome, title: str | None = None, look: Look | None = None) -> Any:
    """The genome as a graphviz.Digraph: one node per state, edges numbered in the order they are
    checked, the start state doubled with an arrow into it, unreachable states and their edges grey
    and dashed; `look` sets the resolution (dpi) and the largest size (inches, kept in proportion)."""
    import graphviz

    graph: dict[str, str] = {"rankdir": "LR", "fontname": "Helvetica"}
    if title:
        graph.update(label=_escape(title), labelloc="t")
    if look is not None:
        graph["dpi"] = str(look.dpi)
        if look.size_in:
            graph["size"] = f"{look.size_in[0]:g},{look.size_in[1]:g}!"
    g = graphviz.Digraph("fsm", graph_attr=graph, node_attr={"shape": "ellipse", "fontname": "Helvetica"},
                         edge_attr={"fontname": "Helvetica", "fontsize": "10"})
    reachable = reachable_states(genome)
    grey = {"color": "gray", "fontcolor": "gray", "style": "dashed"}
    g.node("__start", shape="point", width="0.12", label="")
    for state in genome.states:
        extra = ({"peripheries": "2", "style": "bold"} if state.name == genome.start
                 else grey if state.name not in reachable else {})
        g.node(state.name, label=_escape(f"{state.name}\n{state.behaviour}"), **extra)
    g.edge("__start", genome.start)
    order: dict[str, int] = {}
    for t in genome.transitions:
        order[t.src] = order.get(t.src, 0) + 1
        g.edge(t.src, t.dst, label=_escape(f"{order[t.src]}: {t.guard_text}"),
               **(grey if t.src not in reachable else {}))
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
    from .evaluate import load_genome_file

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
    if isinstance(fitness, (int, float)) and math.isfinite(fitness):
        details.append(f"fitness {fitness:.4g}")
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

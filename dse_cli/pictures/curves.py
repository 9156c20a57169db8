"""Fitness over generations from stats.csv (plot-stats): the best by the evidence dse ranks by (the
hall of fame's rank 1 after each generation, with its number of samples), the population's mean ± std,
and, when the run was post-evaluated, its fresh-seed best marked at the last generation. Several runs:
one line each, or (aggregate) their mean with a t-based 95 % confidence band, for runs whose settings
agree (aggregate_check names the keys that differ).

A stats.csv written before dse recorded hall_of_fame_fitness is drawn with its population's highest
mean, labelled as such, and a note says so.

matplotlib is imported lazily inside the functions (headless, Agg).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from ..errors import DseError
from ..storage import atomic_write_bytes
from . import picture
from .picture import Look, RunInfo

if TYPE_CHECKING:
    import pandas as pd

STATS_FORMATS = (".png", ".svg", ".pdf")
REQUIRED_COLUMNS = ("generation", "fitness_max", "fitness_mean", "fitness_std")
BEST, COUNT, HIGHEST = "hall_of_fame_fitness", "hall_of_fame_num_evals", "fitness_max"
BEST_LABEL = "best: hall of fame rank 1 (in-run mean)"
HIGHEST_LABEL = "highest population mean (single samples included)"
# settings that do not change what a run computes (determinism: whatever num_worlds/backend), or only
# how long it runs (a shorter run is cut, with a note), and so do not stop runs being averaged
NOT_COMPARED = ("num_worlds", "backend", "ray_address", "time_timeout", "max_attempts", "max_failed_generations",
                "num_generations", "num_post_eval", "post_eval_physics", "worlds_dir", "models_path", "strict")
Note = Callable[[str], None]


def _format(output: Path) -> str:
    suffix = output.suffix.lower()
    if suffix not in STATS_FORMATS:
        raise DseError(f"{output}: unknown output format '{output.suffix or '(none)'}'; "
                       f"use one of {', '.join(STATS_FORMATS)}")
    return suffix[1:]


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
    for column in (c for c in (BEST, COUNT) if c in df.columns):  # empty before the hall of fame has an entry
        df[column] = pd.to_numeric(df[column], errors="coerce")
    if df["generation"].isna().any():
        raise DseError(f"{csv_path}: column generation holds a value that is not a number")
    df["generation"] = df["generation"].astype(int)
    return df.drop_duplicates("generation", keep="last").sort_values("generation").reset_index(drop=True)


def best_column(frames: list[pd.DataFrame]) -> str:
    """hall_of_fame_fitness when every frame has it, else (stats.csv from before dse recorded it) fitness_max."""
    return BEST if all(BEST in df.columns and df[BEST].notna().any() for df in frames) else HIGHEST


def best_label(column: str) -> str:
    return BEST_LABEL if column == BEST else HIGHEST_LABEL


def post_eval_best(path: Path) -> tuple[float, int, int] | None:
    """(fresh-seed mean, its number of seeds, hall-of-fame rank) of the run's post-evaluated best, from
    its post_eval.csv (None without one): the best that post-eval and the report name."""
    import csv

    run_dir = path if path.is_dir() else path.resolve().parent
    try:
        rows = list(csv.DictReader((run_dir / "post_eval.csv").open(newline="")))
        valid = [(float(r["fitness_post"]), int(r["num_post"]), int(r["rank"])) for r in rows
                 if r.get("num_post") not in (None, "", "0")]
    except (OSError, KeyError, ValueError):
        return None
    return max(valid, key=lambda v: (v[0], -v[2])) if valid else None


def differing_settings(infos: list[RunInfo]) -> list[tuple[str, list[str]]]:
    """The config.toml keys whose values differ between runs (each run's value; '?' without one),
    leaving out NOT_COMPARED and the seed."""
    rows = [dict(i.settings) for i in infos]
    keys = dict.fromkeys(k for r in rows for k in r)
    out = []
    for k in keys:
        if k in NOT_COMPARED:
            continue
        vals = [r.get(k, "?") for r in rows]
        if len(set(vals)) > 1:
            out.append((k, vals))
    return out


def aggregate_check(inputs: list[Path], infos: list[RunInfo], allow_different: bool) -> list[tuple[str, list[str]]]:
    """The settings that differ between the runs; a DseError naming them unless `allow_different`."""
    unknown = [str(p) for p, i in zip(inputs, infos) if not i.settings]
    if unknown and len(unknown) < len(infos) and not allow_different:
        raise DseError(f"--aggregate: {', '.join(unknown)} has no config.toml, so its settings cannot be compared "
                       "with the others'; give run directories, or --allow-different to average them anyway")
    diff = differing_settings([i for i in infos if i.settings])
    if diff and not allow_different:
        shown = "; ".join(f"{k} {' / '.join(v)}" for k, v in diff[:6]) + ("; …" if len(diff) > 6 else "")
        raise DseError(f"--aggregate: the runs' settings differ ({shown}), so their mean is not one condition's; "
                       "aggregate runs that differ only by seed, or give --allow-different to average them anyway "
                       "(the differences go into the legend)")
    return diff


def plot_stats(inputs: list[Path], output: Path, aggregate: bool = False, labels: list[str] | None = None,
               look: Look = Look(), allow_different: bool = False, note: Note | None = None) -> Path:
    """Plot the best (hall of fame rank 1) and mean fitness over generations of one or more runs
    (stats.csv files or run directories). `note` is told one line per thing a reader of the picture
    should know (an old stats.csv, runs cut to the generations all have)."""
    import matplotlib

    fmt = _format(Path(output))
    with matplotlib.rc_context(picture.style()):
        fig = stats_figure(inputs, aggregate, labels, look, allow_different, note)
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=look.dpi)
    atomic_write_bytes(Path(output), buf.getvalue())
    return Path(output)


def stats_figure(inputs: list[Path], aggregate: bool = False, labels: list[str] | None = None, look: Look = Look(),
                 allow_different: bool = False, note: Note | None = None) -> Any:
    """The matplotlib Figure plot_stats writes (call inside rc_context(picture.style()) for its look)."""
    note = note or (lambda _: None)
    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise DseError("no stats to plot: give at least one stats.csv or run directory")
    if labels is not None and len(labels) != len(inputs):
        raise DseError(f"{len(labels)} label(s) for {len(inputs)} input(s); give one label per input")
    if aggregate and len(inputs) < 2:
        raise DseError("aggregate needs at least 2 runs to compute a confidence band; give more inputs "
                       "or plot without aggregation")
    infos = [picture.run_info(p) for p in inputs]
    diff = aggregate_check(inputs, infos, allow_different) if aggregate else []
    frames = [load_stats(p) for p in inputs]
    names = list(labels) if labels is not None else picture.short_labels(infos)
    for p, df in zip(inputs, frames):
        if best_column([df]) != BEST:
            note(f"{p}: its stats.csv has no hall_of_fame_fitness (written before dse recorded it): its line is the "
                 f"{HIGHEST_LABEL}, not the best the run reports")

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
        _draw_aggregate(ax, frames, diff, note)
        fig.suptitle(picture.title(infos, "fitness over generations"))
        ax.set_title(f"mean of {len(frames)} runs, band: t-based 95 % confidence interval of the mean",
                     fontsize="medium")
    elif len(frames) == 1:
        _draw_one(ax, frames[0], inputs[0])
        ax.set_title(picture.title(infos, "fitness over generations"))
    else:
        for i, (df, name, path) in enumerate(zip(frames, names, inputs)):
            col, ls, marker = picture.line_style(i)
            best = best_column([df])
            ax.plot(df["generation"], df[best], color=col, linestyle=ls, marker=marker, markevery=_every(df),
                    label=f"{name}" if best == BEST else f"{name} ({HIGHEST_LABEL})")
            ax.plot(df["generation"], df["fitness_mean"], color=col, linestyle=ls, alpha=0.45, lw=1)
            post = post_eval_best(path)
            if post:
                ax.plot([df["generation"].iloc[-1]], [post[0]], ls="", marker="*", ms=13, color=col, mec="black",
                        zorder=5)
        ax.set_title(picture.title(infos, "fitness over generations")
                     + "\n(bold: best = hall of fame rank 1; faint: population mean; ★ fresh-seed best)")
    ax.set_ylabel(picture.fitness_label(picture.join_values([i.fitness for i in infos if i.fitness])))
    for a, name in zip(axes[1:], objectives + ["hypervolume"]):
        for i, (df, run_name) in enumerate(zip(frames, names)):
            colour, label = picture.colour(i), (f"{run_name} " if len(frames) > 1 else "")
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
        a.legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("generation (0 = the initial population)")
    fig.tight_layout()
    return fig

def stats_objectives(frames: list[pd.DataFrame]) -> list[str]:
    """The objectives (NAME_min, NAME_max, NAME_mean columns) all frames have, when they have hypervolume."""
    if not all("hypervolume" in df.columns for df in frames):
        return []
    names = [c[:-4] for c in frames[0].columns if c.endswith("_min") and c != "fitness_min"]
    return [n for n in names if all(f"{n}_{s}" in df.columns for df in frames for s in ("min", "max", "mean"))]


def aggregate_stats(frames: list[pd.DataFrame]) -> pd.DataFrame:
    """Per generation common to all runs: mean across runs of the best (best_column) and of fitness_mean, and the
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
    for column in (best_column(frames), "fitness_mean"):
        table = pd.concat([df.set_index("generation").loc[gens, column].reset_index(drop=True) for df in frames],
                          axis=1)
        n = table.count(axis=1)
        result[column] = table.mean(axis=1)
        t = stats.t.ppf(0.975, (n - 1).clip(lower=1))
        result[column + "_ci"] = (t * table.std(axis=1, ddof=1) / n.pow(0.5)).fillna(0.0)
    return result



def _every(df: pd.DataFrame) -> int:
    return max(1, len(df) // 10)


def _draw_one(ax: Any, df: pd.DataFrame, path: Path) -> None:
    gen, best = df["generation"], best_column([df])
    ax.plot(gen, df["fitness_mean"], color="C1", ls="--", label="population mean")
    ax.fill_between(gen, df["fitness_mean"] - df["fitness_std"], df["fitness_mean"] + df["fitness_std"],
                    color="C1", alpha=0.25, linewidth=0, label="population mean ± std")
    ax.plot(gen, df[best], color="C0", lw=2, label=best_label(best))
    last = df[best].iloc[-1]
    if best == BEST:
        n = int(df[COUNT].iloc[-1]) if COUNT in df.columns and df[COUNT].notna().iloc[-1] else 0
        ax.annotate(f"{last:.4g} ({n} sample{'s' if n != 1 else ''})", (gen.iloc[-1], last), xytext=(-4, 6),
                    textcoords="offset points", ha="right", color="C0", fontsize="small")
    post = post_eval_best(path)
    if post:
        ax.plot([gen.iloc[-1]], [post[0]], ls="", marker="*", ms=14, color="C2", mec="black", zorder=5,
                label=f"post-evaluated best (fresh seeds): {post[0]:.4g}, rank {post[2]}, {post[1]} seeds")


def _draw_aggregate(ax: Any, frames: list[pd.DataFrame], diff: list[tuple[str, list[str]]], note: Note) -> None:
    agg = aggregate_stats(frames)
    lengths = [int(df["generation"].max()) for df in frames]
    if len(set(lengths)) > 1:
        note(f"aggregate: drawn up to generation {int(agg['generation'].max())}, the last all {len(frames)} runs "
             f"have (the runs reach generation {', '.join(map(str, lengths))})")
    gen, best = agg["generation"], best_column(frames)
    for column, colour, label in ((best, "C0", best_label(best)), ("fitness_mean", "C1", "population mean")):
        mean, half = agg[column], agg[column + "_ci"]
        ax.plot(gen, mean, color=colour, ls="-" if column == best else "--",
                label=f"{label}, mean of {len(frames)} runs")
        ax.fill_between(gen, mean - half, mean + half, color=colour, alpha=0.25, linewidth=0,
                        label="t-based 95 % CI of that mean")
    for k, v in diff:  # --allow-different: what the mean mixes, in the legend
        ax.plot([], [], ls="", label=f"differs: {k} {' / '.join(v)}")

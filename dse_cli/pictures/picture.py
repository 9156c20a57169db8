"""What a picture for a paper or a talk needs, for every plot command: its size and resolution
(--size, --dpi), a colour-blind-safe palette (Okabe and Ito's eight colours, then seven of Paul Tol's
muted ones, with line styles and markers so that it reads in grey), font sizes readable at
slide size, units on the axes, and titles and legend labels that say what a reader needs (world,
fitness, seed; for several runs only what tells them apart), read from each run's config.toml.

matplotlib is only configured here (an rc dictionary for rc_context), never imported.
"""

from __future__ import annotations

import re
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from ..errors import DseError

# Okabe & Ito (2008), "Color Universal Design": distinguishable with every common colour-vision deficiency
OKABE_ITO = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#F0E442", "#000000")
# past eight: Paul Tol's "muted" scheme (personal.sron.nl/~pault), without its cyan and teal, which are
# within CIELAB ΔE 19 of Okabe-Ito's sky blue and bluish green; every pair of the 15 is ΔE > 20 apart
TOL_MUTED = ("#CC6677", "#332288", "#DDCC77", "#117733", "#882255", "#999933", "#AA4499")
PALETTE = OKABE_ITO + TOL_MUTED
GATE_COLOUR = "0.3"  # dark grey: no categorical colour, so never a state's or a run's
# with the colour, a line style and a marker per index, so that lines and states also read in grey
LINE_STYLES = ("-", "--", ":", "-.")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
UNITS = {"distance": "m", "collision_time": "s", "t_collision": "s", "gate_passes": "passes",
         "gate_bonus": "points", "time_s": "s"}
FITNESS_UNITS = {"driver": "m − s", "gate": "m − s + bonus"}  # distance − collision time (+ gate bonus)
MAX_SIZE_IN, MAX_DPI = 40.0, 1200


@dataclass(frozen=True)
class Look:
    """How a picture is rendered: dpi (dots per inch of raster output) and size (width, height in
    inches; None: the picture's own default)."""

    dpi: int = 100
    size_in: tuple[float, float] | None = None

    def figsize(self, default: tuple[float, float]) -> tuple[float, float]:
        return self.size_in or default


def look(dpi: int | None = None, size: str | None = None) -> Look:
    """A Look from the --dpi and --size flags (size as WIDTHxHEIGHT in inches, e.g. 8x5)."""
    if dpi is not None and not 10 <= dpi <= MAX_DPI:
        raise DseError(f"--dpi {dpi}: expected a whole number from 10 to {MAX_DPI}")
    return Look(dpi or 100, parse_size(size) if size else None)


def parse_size(text: str) -> tuple[float, float]:
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*[x×,]\s*([0-9]*\.?[0-9]+)\s*", text)
    if not m or not all(0.5 <= float(v) <= MAX_SIZE_IN for v in m.groups()):
        raise DseError(f"--size {text[:40]!r}: expected WIDTHxHEIGHT in inches, each from 0.5 to {MAX_SIZE_IN:g} "
                       "(e.g. --size 8x5; a 16:9 slide is about 13.3x7.5)")
    return float(m.group(1)), float(m.group(2))


def style() -> Any:
    """matplotlib rc settings for every dse picture: the palette as colour cycle (so C0, C1, … are
    Okabe-Ito colours) and fonts readable when the picture fills half a slide."""
    from cycler import cycler

    return {"axes.prop_cycle": cycler(color=list(PALETTE)), "font.size": 11, "axes.titlesize": 12,
            "axes.labelsize": 11, "legend.fontsize": 10, "xtick.labelsize": 10, "ytick.labelsize": 10,
            "svg.fonttype": "none"}


def colour(i: int) -> str:
    """The i-th categorical colour: Okabe-Ito's eight, then Tol's muted ones (PALETTE), then round again."""
    return PALETTE[i % len(PALETTE)]


def line_style(i: int) -> tuple[str, str, str]:
    """(colour, line style, marker) of the i-th line or state: distinct for the first 60."""
    return colour(i), LINE_STYLES[i % len(LINE_STYLES)], MARKERS[i % len(MARKERS)]


def with_unit(name: str) -> str:
    unit = UNITS.get(name)
    return f"{name} ({unit})" if unit else name


def objective_label(name: str, direction: str) -> str:
    unit = UNITS.get(name, "the fitness's units")
    return f"{name} ({unit}; {'higher' if direction == 'max' else 'lower'} is better)"


def hypervolume_label(names: Sequence[str]) -> str:
    units = [UNITS.get(n, "?") for n in names]
    return f"hypervolume ({'·'.join(units)})"


def fitness_label(fitness: str) -> str:
    """The y axis of a fitness: the built-ins' formula in units, a plug-in's own units."""
    if fitness in FITNESS_UNITS:
        return f"fitness ({FITNESS_UNITS[fitness]})"
    return f"fitness ({fitness}: the plug-in's units)" if fitness else "fitness"


@dataclass(frozen=True)
class RunInfo:
    """What a picture says about a run: its directory name and the settings a reader needs."""

    name: str
    world: str = ""
    fitness: str = ""
    seed: int | None = None
    settings: tuple[tuple[str, str], ...] = ()  # every key of config.toml, as text, to tell runs apart


def run_info(path: Path) -> RunInfo:
    """The run a stats.csv, hall_of_fame.json or run directory belongs to, from its config.toml
    (nothing but the name when there is none)."""
    from .. import config as cfgmod

    path = Path(path)
    run_dir = path if path.is_dir() else path.resolve().parent
    name = run_dir.resolve().name if path.is_dir() or (run_dir / "config.toml").is_file() else path.stem
    try:
        cfg = cfgmod.from_mapping(cfgmod.read_toml(run_dir / "config.toml"), str(run_dir / "config.toml"))
    except (DseError, OSError):
        return RunInfo(name)
    return RunInfo(name, world_shown(cfg.world), fitness_name(cfg), cfg.seed,
                   tuple((k, str(v)) for k, v in cfgmod.config_items(cfg) if k != "seed"))


def world_shown(world: str) -> str:
    """A world as a title names it: a shipped name as it is, a world file by its name (the stem, as the
    world itself calls it): a path in a title ran off the picture."""
    return Path(world).stem if "/" in world or Path(world).suffix else world


def fitness_name(cfg: Any) -> str:
    """The fitness a configuration uses, by name: the built-in's or the plug-in class's."""
    if cfg.fitness:
        return str(cfg.fitness)
    if cfg.file_fitness:
        return Path(cfg.file_fitness).stem
    from ..template import load_template

    try:
        return load_template(cfg.file_template or None).fitness
    except DseError:
        return ""


def join_values(values: Sequence[Any]) -> str:
    """The distinct values, in order, as text."""
    return ", ".join(dict.fromkeys(str(v) for v in values))


def seed_ranges(seeds: Sequence[int]) -> str:
    """The distinct seeds, ascending, three or more consecutive ones as a range: "1, 5, 81–90" (a title
    that lists ten seeds one by one runs off the picture)."""
    out: list[str] = []
    todo = sorted(set(seeds))
    while todo:
        end = 0
        while end + 1 < len(todo) and todo[end + 1] == todo[end] + 1:
            end += 1
        out += [f"{todo[0]}–{todo[end]}"] if end >= 2 else [str(s) for s in todo[:end + 1]]
        todo = todo[end + 1:]
    return ", ".join(out)


def title(infos: Sequence[RunInfo], what: str) -> str:
    """`what` with the runs' world, fitness and seed(s): "fitness over generations · arena_gate ·
    fitness gate · seed 7"."""
    parts = [what]
    worlds = [i.world for i in infos if i.world]
    fits = [i.fitness for i in infos if i.fitness]
    seeds = [i.seed for i in infos if i.seed is not None]
    if worlds:
        parts.append(join_values(worlds))
    if fits:
        parts.append(f"fitness {join_values(fits)}")
    if seeds:
        parts.append(f"seed{'s' if len(set(seeds)) > 1 else ''} {seed_ranges(seeds)}")
    if len(infos) > 1:
        parts.append(f"{len(infos)} runs")
    return " · ".join(parts)


STAMP = re.compile(r"^\d{8}T\d{6}Z(_\d+)?-?")


def short_labels(infos: Sequence[RunInfo]) -> list[str]:
    """A legend label per run that tells it from the others: the settings that differ between the
    runs ("seed 2", "world arena_gate, seed 3"), else its name without the timestamp, else "run K"."""
    if len(infos) < 2:
        return [i.name for i in infos]
    keys: list[tuple[str, list[Any]]] = [("world", [i.world for i in infos]), ("fitness", [i.fitness for i in infos])]
    rows = [dict(i.settings) for i in infos]
    for k in dict.fromkeys(k for r in rows for k in r):
        if k not in ("world", "fitness") and not k.startswith("file_") and k != "worlds_dir":
            keys.append((k, [r.get(k, "") for r in rows]))
    keys.append(("seed", [i.seed for i in infos]))
    differing = [(k, vals) for k, vals in keys if len({str(v) for v in vals}) > 1]
    if differing:
        labels = [", ".join(f"{k} {vals[n]}" for k, vals in differing[:3]) for n in range(len(infos))]
        if len(set(labels)) == len(labels):
            return labels
    names = [STAMP.sub("", i.name) for i in infos]
    if all(names) and len(set(names)) == len(names):
        return names
    return [f"run {n + 1}" for n in range(len(infos))]


def wrapped(text: str, fig: Any, fontsize: float | None = None) -> tuple[str, int]:
    """`text` with each line wrapped to the width of `fig` (at `fontsize`, default the figure title's
    size), and its number of lines. Matplotlib's own wrap=True wraps only at the figure's edges from
    the text's anchor and cannot say how many lines it made, which the layout needs."""
    import matplotlib

    size = fontsize or matplotlib.font_manager.FontProperties(size=matplotlib.rcParams["figure.titlesize"]).get_size()
    chars = max(20, int(fig.get_figwidth() * 72 / (0.6 * size)))  # a character is ~0.6 em wide on average
    lines = [w for line in text.split("\n") for w in (textwrap.wrap(line, chars) or [""])]
    return "\n".join(lines), len(lines)


def top_below(fig: Any, lines: int, fontsize: float | None = None) -> float:
    """The top of the axes (a fraction of the figure's height) that leaves room for a title of `lines`."""
    import matplotlib

    size = fontsize or matplotlib.font_manager.FontProperties(size=matplotlib.rcParams["figure.titlesize"]).get_size()
    return 1.0 - (lines * 1.35 * size / 72 + 0.12) / fig.get_figheight()

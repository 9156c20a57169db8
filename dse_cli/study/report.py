"""The analysis of a study directory: results.csv, summary.md, summary.tex, figures/ and
report/index.html (one self-contained page: the pictures embedded as base64).

The statistic is each run's final best on fresh seeds (study.results); per physics of the study a
table of n, median, IQR and mean ± t-based 95 % CI per condition, and the pairwise tests
(study.stats): Mann–Whitney U, two-sided, Holm-corrected over the pairs of the table, and A12.
"""

from __future__ import annotations

import html
import io
import math
from pathlib import Path
from typing import Any

from .. import config as cfgmod
from .. import reading
from ..errors import DseError
from ..pictures import picture, representative
from ..storage import atomic_write_bytes, atomic_write_text
from . import results as studyresults
from . import stats as studystats
from .jobs import Job
from .spec import Study

FIGURES = "figures"


def _f(x: float) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.4g}"


def _p(x: float) -> str:
    return "–" if math.isnan(x) else f"{x:.3g}" if x >= 0.001 else f"{x:.1e}"


def tables(study: Study, rows: list[dict[str, Any]]) -> dict[str, tuple[list[studystats.Summary],
                                                                         list[studystats.Pair]]]:
    """Per physics: the summaries of the conditions and their pairwise tests."""
    out = {}
    names = [c.name for c in study.conditions]
    for ph in study.post_eval.physics:
        groups = {n: studyresults.values(rows, n, ph) for n in names}
        out[ph] = ([studystats.summarise(n, v) for n, v in groups.items()], studystats.pairwise(groups))
    return out


def _intro(study: Study) -> str:
    pe = study.post_eval
    return (f"{len(study.conditions)} condition(s) x {len(study.seeds)} seed(s); each run's final best (its "
            f"hall-of-fame entry with the best fresh-seed mean in {pe.physics[0]} physics) post-evaluated on "
            f"{pe.repeats} fresh seeds in {', '.join(pe.physics)} physics. Per condition: n runs, median and IQR "
            "(Q1–Q3) of their post-evaluation means, mean ± half-width of the t-based 95 % confidence interval. "
            "Pairs: Mann–Whitney U (two-sided), p Holm-corrected over the pairs of each table; "
            "A12 = P(a > b) (Vargha–Delaney; 0.5 = no difference); * marks p (Holm) < 0.05.")


def markdown(study: Study, tabs: dict[str, Any]) -> str:
    lines = [f"# Study {study.name}", "", _intro(study), ""]
    for ph, (summaries, pairs) in tabs.items():
        lines += [f"## Post-evaluation fitness ({ph})", "",
                  "| condition | n | median | IQR (Q1–Q3) | mean ± 95 % CI (t) |", "|---|---:|---:|---:|---:|"]
        lines += [f"| {s.condition} | {s.n} | {_f(s.median)} | {_f(s.iqr)} ({_f(s.q1)}–{_f(s.q3)}) | "
                  f"{_f(s.mean)} ± {_f(s.ci)} |" for s in summaries]
        if pairs:
            lines += ["", "| a | b | U | p | p (Holm) | A12 | effect |", "|---|---|---:|---:|---:|---:|---|"]
            lines += [f"| {q.a} | {q.b} | {_f(q.u)} | {_p(q.p)} | {_p(q.p_holm)}{' *' if q.significant else ''} | "
                      f"{_f(q.a12)} | {q.magnitude} |" for q in pairs]
            lines += ["", *(f"**{w}**" for w in studystats.underpowered(pairs))]
        lines.append("")
    return "\n".join(lines)


def _tex(text: str) -> str:
    for a, b in (("\\", "\\textbackslash{}"), ("_", "\\_"), ("%", "\\%"), ("&", "\\&"), ("#", "\\#")):
        text = text.replace(a, b)
    return text


def _tex_warning(text: str) -> str:
    text = _tex(text)
    for a, b in (("≥", "$\\geq$"), ("α", "$\\alpha$"), ("–", "--")):
        text = text.replace(a, b)
    return text


def _tn(x: float, p: bool = False) -> str:
    """A number for LaTeX math mode: 1.2e-05 as 1.2 \\times 10^{-5}."""
    text = _p(x) if p else _f(x)
    if "e" in text:
        m, e = text.split("e")
        text = f"{m} \\times 10^{{{int(e)}}}"
    return "\\mbox{--}" if text == "–" else text


def latex(study: Study, tabs: dict[str, Any]) -> str:
    """One booktabs table per physics: the summaries, then the pairwise tests."""
    out = [f"% dse study {study.name}: {_intro(study)}"]
    for ph, (summaries, pairs) in tabs.items():
        out += ["\\begin{table}[ht]", "\\centering",
                f"\\caption{{Post-evaluation fitness ({ph} physics) of {_tex(study.name)}}}",
                "\\begin{tabular}{lrrrr}", "\\toprule",
                "condition & $n$ & median & IQR & mean $\\pm$ 95\\,\\% CI (t) \\\\", "\\midrule"]
        out += [f"{_tex(s.condition)} & {s.n} & ${_tn(s.median)}$ & ${_tn(s.iqr)}$ & "
                f"${_tn(s.mean)} \\pm {_tn(s.ci)}$ \\\\" for s in summaries]
        out += ["\\bottomrule", "\\end{tabular}"]
        if pairs:
            out += ["\\par\\medskip", "\\begin{tabular}{llrrrr}", "\\toprule",
                    "$a$ & $b$ & $U$ & $p$ & $p_\\mathrm{Holm}$ & $A_{12}$ \\\\", "\\midrule"]
            out += [f"{_tex(q.a)} & {_tex(q.b)} & ${_tn(q.u)}$ & ${_tn(q.p, True)}$ & "
                    f"${_tn(q.p_holm, True)}{'^*' if q.significant else ''}$ & ${_tn(q.a12)}$ \\\\" for q in pairs]
            out += ["\\bottomrule", "\\end{tabular}"]
            out += [f"\\par\\smallskip\\textbf{{{_tex_warning(w)}}}" for w in studystats.underpowered(pairs)]
        out += ["\\end{table}", ""]
    return "\n".join(out)


def _save(fig: Any, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _infos(rows: list[dict[str, Any]]) -> list[picture.RunInfo]:
    """The runs' world and fitness (for titles), from their config.toml."""
    infos = [picture.run_info(Path(r["run_dir"])) for r in rows if r.get("status") != "missing"]
    return [picture.RunInfo("", i.world, i.fitness) for i in infos]  # seeds and names: not in a study's title


def _fitness_axis(infos: list[picture.RunInfo]) -> str:
    return picture.fitness_label(picture.join_values([i.fitness for i in infos if i.fitness]))


def boxplot(study: Study, rows: list[dict[str, Any]], path: Path) -> Path:
    """Per physics a panel: one box per condition (median, quartiles, whiskers at 1.5 IQR) and every
    run as a point (jittered sideways, the same each time)."""
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np
    from matplotlib.figure import Figure

    phs = study.post_eval.physics
    names = [c.name for c in study.conditions]
    infos = _infos(rows)
    fig = Figure(figsize=(max(4.5, 1.6 * len(names) + 2) * len(phs), 4.8), layout="constrained")
    rng = np.random.default_rng(0)
    for k, ph in enumerate(phs):
        ax = fig.add_subplot(1, len(phs), k + 1)
        data = [studyresults.values(rows, n, ph) for n in names]
        shown = [d if d else [math.nan] for d in data]
        ax.boxplot(shown, tick_labels=names, showfliers=False, widths=0.5)
        for i, d in enumerate(data, 1):
            ax.scatter(i + rng.uniform(-0.12, 0.12, len(d)), d, s=18, alpha=0.75, color=f"C{i - 1}", zorder=3)
        ax.set_title(f"{ph} physics: {study.post_eval.repeats} fresh seeds per run")
        ax.set_ylabel(f"post-evaluation {_fitness_axis(infos)}, mean of a run")
        ax.set_xlabel(f"condition (runs: {', '.join(str(len(d)) for d in data)})")
        ax.grid(True, axis="y", alpha=0.4)
    fig.suptitle(picture.title(infos, f"study {study.name}: each run's final best"))
    return _save(fig, path)


def curves(study: Study, jobs: list[Job], path: Path) -> Path | None:
    """Per condition the best fitness per generation: mean over its runs with a t-based 95 % band."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    from ..pictures.curves import BEST_LABEL, aggregate_stats, best_column, load_stats

    fig = Figure(figsize=(8, 5), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    drawn, infos = 0, []
    for i, c in enumerate(study.conditions):
        frames = [load_stats(j.run_dir) for j in jobs if j.condition == c.name and (j.run_dir / "stats.csv").is_file()]
        frames = [f for f in frames if len(f)]
        if not frames:
            continue
        infos += [picture.run_info(j.run_dir) for j in jobs
                  if j.condition == c.name and (j.run_dir / "stats.csv").is_file()]
        agg, column = aggregate_stats(frames), best_column(frames)
        gen, mean, half = agg["generation"], agg[column], agg[column + "_ci"]
        col, ls, _ = picture.line_style(i)
        ax.plot(gen, mean, color=col, ls=ls, label=f"{c.name}: best, mean of {len(frames)} runs")
        if len(frames) > 1:
            ax.fill_between(gen, mean - half, mean + half, color=col, alpha=0.2, linewidth=0,
                            label=f"{c.name}: t-based 95 % CI")
        drawn += 1
    if not drawn:
        return None
    shown = [picture.RunInfo("", i.world, i.fitness) for i in infos]
    ax.set_title(picture.title(shown, f"study {study.name}: best over generations") + "\n"
                 f"{BEST_LABEL}; band: t-based 95 % CI of the mean over runs", fontsize="medium")
    ax.set_xlabel("generation (0 = the initial population)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel(_fitness_axis(shown))
    ax.grid(True, alpha=0.4)
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path)


def best_pictures(study: Study, rows: list[dict[str, Any]], out: Path) -> dict[str, tuple[str, list[Path]]]:
    """Per condition its best run's final best: FSM graph and behaviour plot (one episode of the run's
    settings on the run's seed). Returns condition -> (caption, pictures)."""

    from ..episodes.assembly import prepare
    from ..genome import genome_from_dict
    from ..pictures.behaviour_plot import plot_behaviour, record
    from ..pictures.plots import MissingDotError, plot_fsm

    ph = study.post_eval.physics[0]
    result: dict[str, tuple[str, list[Path]]] = {}
    for c in study.conditions:
        mine = [r for r in rows if r["condition"] == c.name and r.get(f"num_post_{ph}")]
        if not mine:
            continue
        top = max(mine, key=lambda r: r[f"fitness_post_{ph}"])
        rd = Path(top["run_dir"])
        cfg = cfgmod.from_mapping(cfgmod.read_toml(rd / "config.toml"), str(rd / "config.toml"))
        entry = reading.read_json(rd / "hall_of_fame.json", "hall of fame")["individuals"][top["rank"] - 1]
        prep = prepare(cfg.replace(num_worlds=1, num_bots=cfg.num_bots if cfg.layout == "shared" else 1))
        genome = genome_from_dict(entry["genome"], prep.template.spec, f"{rd}/hall_of_fame.json[rank {top['rank']}]")
        one = cfg.layout == "isolated" and cfg.eval_mode == "individual" and ph == cfg.physics
        pick = representative.median_seed(rd, cfg.seed, entry, ph) if one else None
        caption = (f"{c.name}: {rd.name}, uid {top['uid']} (rank {top['rank']}): fresh-seed fitness "
                   f"{_f(top[f'fitness_post_{ph}'])} ± {_f(top[f'std_post_{ph}'])} ({ph}), "
                   f"in-run {_f(top['fitness_run'])}; drawn: "
                   + (f"fresh seed {pick[1] + 1} of {pick[3]}, the median one (fitness {_f(pick[2])})" if pick
                      else f"the run seed {cfg.seed}"))
        pics = []
        try:
            pics.append(plot_fsm(genome, out / f"best_{c.name}_fsm.png", title=f"{c.name}: uid {top['uid']}"))
        except MissingDotError:
            pass
        rec = record(prep, genome, cfg.seed, seeds=[pick[0]] if pick else None)
        pics.append(plot_behaviour(rec, out / f"best_{c.name}_behaviour.png",
                                   title=f"{c.name}: uid {top['uid']}, fresh-seed fitness "
                                         f"{_f(top[f'fitness_post_{ph}'])}"
                                         + (f"; drawn: median seed {pick[1] + 1}/{pick[3]}" if pick else "")))
        result[c.name] = (caption, pics)
    return result


def _html_tables(tabs: dict[str, Any]) -> str:
    from ..pictures.report import html_table

    parts = []
    for ph, (summaries, pairs) in tabs.items():
        parts.append(f"<h3>{html.escape(ph)} physics</h3>" + html_table(
            ["condition", "n", "median", "IQR (Q1–Q3)", "mean", "± 95 % CI (t)"],
            [[s.condition, s.n, _f(s.median), f"{_f(s.iqr)} ({_f(s.q1)}–{_f(s.q3)})", _f(s.mean), _f(s.ci)]
             for s in summaries]))
        if pairs:
            parts.append(html_table(["a", "b", "U", "p", "p (Holm)", "A12", "effect"],
                                [[q.a, q.b, _f(q.u), _p(q.p), _p(q.p_holm) + (" *" if q.significant else ""),
                                  _f(q.a12), q.magnitude] for q in pairs]))
            parts += [f"<p class='warning'>{html.escape(w)}</p>" for w in studystats.underpowered(pairs)]
    return "".join(parts)


def results_table(cols: list[str], rows: list[dict[str, Any]]) -> str:
    """results.csv as an HTML table that fits a 1400-pixel page: headings with spaces for underscores
    (so they wrap), run directories by their name, numbers to 4 significant digits."""
    from ..pictures.report import html_table

    def cell(r: dict[str, Any], c: str) -> Any:
        v = r.get(c, "")
        return _f(v) if isinstance(v, float) else Path(v).name if c == "run_dir" and v else v

    return html_table([c.replace("_", " ") for c in cols], [[cell(r, c) for c in cols] for r in rows])


def write_html(study: Study, directory: Path, tabs: dict[str, Any], rows: list[dict[str, Any]],
               figures: list[Path], best: dict[str, tuple[str, list[Path]]]) -> Path:
    from ..pictures.report import html_img

    parts = [f"<h1>dse study {html.escape(study.name)}</h1><p>{html.escape(_intro(study))}</p>",
             "<h2>Post-evaluation</h2>" + _html_tables(tabs)]
    parts += [html_img(f) for f in figures]
    parts.append("<h2>The best controller of each condition</h2>")
    for caption, pics in best.values():
        parts.append(f"<h3>{html.escape(caption)}</h3>" + "".join(html_img(p) for p in pics))
    cols = studyresults.header(rows)
    parts.append("<h2>Runs (results.csv)</h2><p>run directories under the study directory; columns as in "
                 "results.csv, with spaces for underscores</p>" + results_table(cols, rows))
    parts.append("<h2>study.toml</h2><pre>" + html.escape(study.text) + "</pre>")
    style = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:1em 0;font-size:small}td,th{border:1px solid #ccc;"
             "padding:3px 8px;text-align:right;overflow-wrap:anywhere}th{background:#eee}"
             "img{max-width:100%;display:block;margin:1em 0}.warning{color:#a40;font-weight:bold}")
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>dse study {html.escape(study.name)}</title>"
            f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n")
    path = directory / "report" / "index.html"
    atomic_write_text(path, page)
    return path


def analyse(study: Study, directory: Path, jobs: list[Job], pictures: bool = True) -> str:
    """Write results.csv, summary.md, summary.tex, figures/ and report/index.html; returns summary.md."""
    directory = Path(directory)
    rows = studyresults.collect(study, jobs)
    if not any(studyresults.values(rows, c.name, study.post_eval.physics[0]) for c in study.conditions):
        raise DseError(f"{directory}: no run is finished and post-evaluated yet; run the study first "
                       f"(dse study {study.path} --dir {directory} --resume)")
    studyresults.write_csv(directory / "results.csv", rows)
    tabs = tables(study, rows)
    text = markdown(study, tabs)
    atomic_write_text(directory / "summary.md", text)
    atomic_write_text(directory / "summary.tex", latex(study, tabs))
    figs = directory / FIGURES
    figures = [boxplot(study, rows, figs / "post_eval_boxplot.png")]
    curve = curves(study, jobs, figs / "fitness_curves.png")
    figures += [curve] if curve else []
    best = best_pictures(study, rows, figs) if pictures else {}
    write_html(study, directory, tabs, rows, figures, best)
    return text

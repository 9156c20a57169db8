"""Study outputs for a paper: a warning when n per condition cannot reach α, world and fitness in the
figures' titles with units on the axes, a results table that fits a 1400-pixel page."""

from __future__ import annotations

import html.parser
import math

import pytest
from test_study import FakeCoordinator, fake_study, run_study

from dse_cli.study import report as studyreport
from dse_cli.study import stats as studystats


def test_min_p_follows_from_n_and_the_warning_says_so():
    assert studystats.min_p(2, 2) == pytest.approx(1 / 3)  # exact: 2 / C(4, 2)
    assert studystats.min_p(3, 3) == pytest.approx(0.1)  # 2 / C(6, 3)
    assert studystats.min_p(4, 4) == pytest.approx(2 / math.comb(8, 4))
    assert studystats.runs_needed(0.05) == 4 and studystats.runs_needed(0.01) == 5
    pairs = studystats.pairwise({"a": [1.0, 2.0], "b": [3.0, 4.0]})
    assert not pairs[0].can_reach_alpha
    (line,) = studystats.underpowered(pairs)
    assert "n = 2 vs 2" in line and "0.333" in line and "α = 0.05" in line and "4 runs per condition" in line
    assert studystats.underpowered(studystats.pairwise({"a": [1.0, 2, 3, 4], "b": [5.0, 6, 7, 8]})) == []


class _Cells(html.parser.HTMLParser):
    """The rows of the last table of a page, as text cells."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self.cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self.cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self.cell is not None:
            self.tables[-1][-1].append("".join(self.cell))
            self.cell = None

    def handle_data(self, data):
        if self.cell is not None:
            self.cell.append(data)


def _width_px(rows: list[list[str]]) -> float:
    """The narrowest the table can be laid out: per column its longest unbreakable word (7 px a
    character at the page's font-size small, a generous average), plus 16 px padding and a border."""
    columns = zip(*rows)
    return sum(max(len(w) for cell in col for w in (cell.split() or [""])) * 7 + 17 for col in columns)


@pytest.fixture
def two_seed_study(monkeypatch, tmp_path):
    from dse_cli.backends import coordinator

    monkeypatch.setattr(coordinator, "Coordinator", FakeCoordinator)
    monkeypatch.chdir(tmp_path)
    figures = []
    save = studyreport._save
    monkeypatch.setattr(studyreport, "_save", lambda fig, path: (figures.append(fig), save(fig, path))[1])
    directory = tmp_path / "out"
    run_study(fake_study(tmp_path, "{ start = 1, count = 2 }"), directory, [])
    return directory, figures


def test_two_seed_study_warns_titles_say_world_and_fitness_and_the_table_fits(two_seed_study):
    directory, figures = two_seed_study
    md = (directory / "summary.md").read_text()
    assert "n = 2 vs 2" in md and "0.333" in md and "no difference can be significant" in md
    tex = (directory / "summary.tex").read_text()
    assert "$\\alpha$ = 0.05" in tex and "α" not in tex
    page = (directory / "report" / "index.html").read_text()
    assert "class='warning'" in page and "n = 2 vs 2" in page
    parser = _Cells()
    parser.feed(page)
    results = parser.tables[-1]
    assert "run dir" in results[0] and len(results) == 1 + 3 * 2
    assert _width_px(results) <= 1400 - 2 * 16  # the body's margins
    assert figures, "no figure drawn"
    for fig in figures:
        titles = [fig._suptitle.get_text() if fig._suptitle else ""] + [a.get_title() for a in fig.axes]
        assert any("arena_empty" in t and "fitness " in t for t in titles), titles
        for ax in fig.axes:
            assert "(" in ax.get_ylabel() and ax.get_xlabel(), (ax.get_ylabel(), ax.get_xlabel())

"""A generation's files: stats.csv, hall_of_fame.json and checkpoint.json, encoded reusing what
earlier generations encoded, and written in a thread while the EA breeds the next generation.

Encoding: each generation rewrites the three files whole, and most of their text is the same as
the generation before: the rows of earlier generations (stats.csv and the checkpoint's "rows"),
and the individuals whose state did not change (the hall of fame's and the checkpoint's entries).
`Encoder` keeps those texts and joins them as `json.dumps` / `csv.writer` would write the whole,
byte for byte (tests/test_outputs.py compares them); it cost 10-25 ms of CPU a generation before.

Writing: see `Writer` for why the thread keeps "a killed run loses at most the generation in flight".
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..records import TIMING, StatsRow
from ..storage import atomic_write_files, csv_line

if TYPE_CHECKING:
    from ..evolution.ea import Evolution
    from ..evolution.ranking import Individual

StateKey = tuple[int, int, int, int, int, int]


def _state(ind: Individual) -> StateKey:
    """What an individual's entries depend on beyond its uid (whose genome and birth never change): its
    samples, objective vectors and end positions are only ever appended to, so their lengths name them."""
    return (ind.uid, ind.age, len(ind.samples), ind.failures, len(ind.objective_samples), len(ind.end_samples))


def stats_header(rows: list[StatsRow]) -> list[str]:
    """StatsRow's fields in order, a row's `extra` columns just before the timing columns (the same for
    every row of a run)."""
    core = [f.name for f in dataclasses.fields(StatsRow) if f.name != "extra"]
    extra = list(rows[0].extra) if rows else []
    return core[:-len(TIMING)] + extra + core[-len(TIMING):]


def row_values(row: StatsRow, header: list[str]) -> list[Any]:
    return [row.extra[h] if h in row.extra else getattr(row, h) for h in header]


def _json_object(items: dict[str, str]) -> str:
    """The text json.dumps(sort_keys=True) gives an object whose values are encoded as `items`' texts."""
    return "{" + ", ".join(f"{json.dumps(k)}: {items[k]}" for k in sorted(items)) + "}"


def _json_list(texts: list[str]) -> str:
    return "[" + ", ".join(texts) + "]"


class Encoder:
    """The three files' texts of one run, generation after generation (see the module docstring)."""

    def __init__(self) -> None:
        self._rows: list[tuple[StatsRow, str, str]] = []  # each row, its CSV line and its JSON text
        self._header: list[str] | None = None
        self._hof: dict[StateKey, str] = {}  # hall_of_fame.json entry texts (indented as in the file)
        self._state: dict[StateKey, str] = {}  # checkpoint entry texts
        self.config: object = None  # the run's Config, and run.config_hash of it (run.output_files sets them)
        self.config_sha256 = ""

    def _sync_rows(self, rows: list[StatsRow]) -> None:
        header = stats_header(rows)
        keep = 0 if header != self._header else min(len(self._rows), len(rows))
        for k in range(keep):
            if self._rows[k][0] is not rows[k]:
                keep = k
                break
        del self._rows[keep:]
        self._header = header
        for row in rows[len(self._rows):]:
            self._rows.append((row, csv_line(row_values(row, header)), json.dumps(dict(vars(row)), sort_keys=True)))

    def stats_csv(self, rows: list[StatsRow]) -> str:
        self._sync_rows(rows)
        assert self._header is not None
        return csv_line(self._header) + "".join(line for _, line, _ in self._rows)

    def hall_of_fame(self, evo: Evolution) -> str:
        """hall_of_fame.json: json.dumps(evo.hall_of_fame_json(), indent=1) and a newline."""
        data = evo.hall_of_fame_json(shared=True)
        entries = data.pop("individuals")
        texts, cache = [], {}
        for ind, entry in zip(evo.hall_of_fame, entries):
            key = _state(ind)
            # an entry inside the file's list sits two levels deep: its lines indented 2 more spaces (a
            # JSON string holds no raw newline, so every newline of its text is one of the layout's)
            cache[key] = self._hof.get(key) or json.dumps(entry, indent=1).replace("\n", "\n  ")
            texts.append(cache[key])
        self._hof = cache
        head = json.dumps({**data, "individuals": []}, indent=1)
        assert head.endswith('"individuals": []\n}')
        if not texts:
            return head + "\n"
        return head[:-len("[]\n}")] + "[\n  " + ",\n  ".join(texts) + "\n ]\n}\n"

    def checkpoint(self, evo: Evolution, config_sha256: str) -> str:
        """checkpoint.json: the sorted JSON of evo.checkpoint() with config_sha256, and its own sha256
        (of that text, what run.content_hash computes) added last."""
        state = evo.checkpoint()
        cache: dict[StateKey, str] = {}

        def entries(inds: list[Individual]) -> str:
            texts = []
            for ind in inds:
                key = _state(ind)
                cache[key] = self._state.get(key) or json.dumps(dict(vars(ind)), sort_keys=True)
                texts.append(cache[key])
            return _json_list(texts)

        self._sync_rows(evo.rows)
        items = {k: json.dumps(v, sort_keys=True) for k, v in state.items()
                 if k not in ("population", "hall_of_fame", "rows")}
        items.update(population=entries(evo.population), hall_of_fame=entries(evo.hall_of_fame),
                     rows=_json_list([text for _, _, text in self._rows]), config_sha256=json.dumps(config_sha256))
        self._state = cache
        body = _json_object(items)
        sha = hashlib.sha256(body.encode()).hexdigest()
        return body[:-1] + f', "sha256": "{sha}"}}\n'

    def files(self, run_dir: Path, evo: Evolution, config_sha256: str) -> list[tuple[Path, bytes]]:
        """The generation's files in the order they are written: the checkpoint last (a resume trusts it)."""
        return [(run_dir / "stats.csv", self.stats_csv(evo.rows).encode()),
                (run_dir / "hall_of_fame.json", self.hall_of_fame(evo).encode()),
                (run_dir / "checkpoint.json", self.checkpoint(evo, config_sha256).encode())]


class Writer:
    """A generation's files written (storage.atomic_write_files: each atomic, the checkpoint last) in
    a thread, at most one generation at a time, while the EA breeds the next generation.

    Why a killed run still loses at most the generation in flight: the run waits for the write of
    generation g (`wait`) before it sends out any evaluation of generation g+1 (run.execute gives the
    EA an evaluator that waits first), and before it stops, post-evaluates or ends (the progress
    line may show g done a moment before its files are on disk).
    So while g's files are being written, nothing but breeding (pure computation, redone the same
    from g's checkpoint on resume) has happened since g's evaluations: a kill then loses g, as a
    kill during a write that was not in a thread did; a kill later finds g's files whole on disk.
    The files are written exactly as before (temp file, fsync, rename, folder fsync), so a machine
    crash leaves each of them old or new, as before. What the thread hides is the wait for the
    fsyncs, behind the breeding."""

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.saved = 0  # generations whose files are on disk (wait() first for the latest)
        self._pending = 0

    def submit(self, files: list[tuple[Path, bytes]], generations: int) -> None:
        """Write `files` (the state after `generations` generations); waits for the write before first."""
        self.wait()
        self._pending = generations
        self._thread = threading.Thread(target=self._write, args=(files,), name="dse-writer")
        self._thread.start()

    def _write(self, files: list[tuple[Path, bytes]]) -> None:
        try:
            atomic_write_files(files, make_dirs=False)  # a run directory removed mid-run is not made again
        except BaseException as exc:  # handed to the main thread by wait()
            self._error = exc

    def wait(self) -> None:
        """Block until the files submitted last are on disk; raise the WriteError their write met."""
        if self._thread is None:
            return
        self._thread.join()
        self._thread = None
        error, self._error = self._error, None
        if error is not None:
            raise error
        self.saved = self._pending

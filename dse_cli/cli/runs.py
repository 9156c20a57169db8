"""`dse runs`: what is in ./runs, one line per run."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from ..errors import DseError, readable
from .app import app, err, out, print_table, user_errors


@app.command("runs")
@user_errors
def runs_cmd(
    root: Annotated[Optional[Path], typer.Argument(help="the folder of runs [default: runs]",
                                                   show_default=False)] = None,
) -> None:
    """List the runs in ./runs, oldest first: name, start time (UTC), world, fitness, generations done
    of planned, best fitness (post-evaluated where the run was) and status: finished, interrupted,
    failed, running (a dse evolve holds its lock), or unreadable (a file of it cannot be read; a warning
    says which). The run the tools take by default is marked."""
    from ..run import runs

    if root is None:
        root = Path("runs")  # none yet is "no runs"; a folder given that is not there is a mistake
    elif not root.is_dir():
        raise DseError(f"{root}: no such folder of runs (give the folder dse evolve writes runs into, e.g. runs)")
    found = runs.all_runs(root)
    if not found:
        out.print(f"no runs in {root}/ (dse evolve writes them there)", markup=False)
        return
    latest, _ = runs.latest(root)
    table = Table(box=None, pad_edge=False)
    for col, justify in (("run", "left"), ("started (UTC)", "left"), ("world", "left"), ("fitness", "left"),
                         ("generations", "right"), ("best", "right"), ("status", "left")):
        table.add_column(col, justify=justify)  # type: ignore[arg-type]
    problems = []
    for path in found:
        i = runs.info(path)
        if i.problem:
            problems.append(f"warning: {path.name} is unreadable: {i.problem}")
        best = "-" if i.best_fitness is None else f"{i.best_fitness:.3f}" + (" (post)" if i.best_post_evaluated
                                                                             else "")
        mark = " (latest)" if latest is not None and path.resolve() == latest.resolve() else ""
        table.add_row(path.name + mark, i.started[:19].replace("T", " "), i.world, i.fitness,
                      f"{i.generations_done}/{i.generations_planned}", best, i.status)
    print_table(table)
    for line in problems:  # one damaged run is named, never in the way of the others
        err.print(readable(line), markup=False)

"""`dse export`: a hall-of-fame entry written out as a genome file, which `dse test-eval genome.json`,
`plot-fsm`, `plot-behaviour`, `test-fit --genome` and `file_start_genome` take."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..errors import DseError
from .app import RankOpt, app, out, user_errors


@app.command("export")
@user_errors
def export_cmd(
    run: Annotated[Optional[Path], typer.Argument(help="a run directory or its hall_of_fame.json "
                                                  "[default: the latest run]", show_default=False)] = None,
    rank: RankOpt = None,
    output: Annotated[Path, typer.Option("--output", "-o", help="the genome file to write (JSON)")] = Path(
        "genome.json"),
) -> None:
    """Write a hall-of-fame entry (--rank, default the best) out as a genome file: the genome exactly as
    the run evaluated it, checked against the run's own genome template."""
    from ..genome import genome_to_dict
    from ..run import runs
    from ..run.evaluate import load_genome_file
    from ..storage import atomic_write_text
    from ..template import load_template

    found = runs.resolve(run, "export")
    path = found.path
    hof = path / "hall_of_fame.json" if path.is_dir() else path
    if found.run_dir is None or not hof.is_file():
        raise DseError(f"{path}: not a run directory or hall_of_fame.json (give one of runs/, e.g. runs/latest)")
    r, which = (rank, f"rank {rank}") if rank is not None else runs.best_rank(path)
    cfg, _ = runs.settings(found.run_dir, {})
    tmpl = load_template(Path(cfg.file_template) if cfg.file_template else None)
    genome = load_genome_file(hof, tmpl, r)
    atomic_write_text(output, json.dumps(genome_to_dict(genome), indent=2) + "\n")
    out.print(f"export: {found.how + ', ' if found.how else ''}{which} of {hof}", markup=False)
    out.print(f"wrote {output} (dse test-eval {output} --config {found.run_dir / 'config.toml'} evaluates it "
              "in the run's settings)", markup=False)

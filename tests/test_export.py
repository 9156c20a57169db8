"""`dse export RUN --rank N -o genome.json`: a hall-of-fame entry as a genome file that `dse test-eval`
takes, scoring what the run scored it on the same seed."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

DSE = str(Path(sys.executable).parent / "dse")


def dse(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([DSE, *args], cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cwd = tmp_path_factory.mktemp("export")
    done = dse("evolve", "--num-worlds", "1", "--num-bots", "2", "--world", "arena_gate", "--num-population", "4",
               "--num-generations", "1", "--time-eval", "3", "--num-post-eval", "2", "--no-report", "--seed", "5",
               "--run-dir", "runs/r", cwd=cwd)
    assert done.returncode == 0, done.stderr
    return cwd / "runs" / "r"


@pytest.mark.sim
@pytest.mark.parametrize("rank", [1, 2])
def test_export_writes_the_entrys_genome_and_it_scores_its_in_run_sample(run: Path, tmp_path: Path, rank: int) -> None:
    from dse_cli import config as cfgmod
    from dse_cli.episodes.assembly import prepare
    from dse_cli.records import EvalRequest
    from dse_cli.run.evaluate import run_requests
    from dse_cli.seeds import derive_seed

    out = tmp_path / "genome.json"
    done = dse("export", str(run), "--rank", str(rank), "-o", str(out), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    entry = json.loads((run / "hall_of_fame.json").read_text())["individuals"][rank - 1]
    genome = json.loads(out.read_text())
    assert genome == entry["genome"]
    # the exported file, evaluated in the run's settings on the seed of the entry's first in-run
    # evaluation, gives that evaluation's fitness
    cfg = cfgmod.from_mapping(cfgmod.read_toml(run / "config.toml"), "run")
    prep = prepare(cfg)
    result = run_requests(prep, [EvalRequest(entry["uid"], genome, derive_seed(cfg.seed, entry["uid"], 0), 0)],
                          apart=False)[0]
    assert math.isclose(result.fitness, entry["samples"][0], rel_tol=0, abs_tol=1e-12)


@pytest.mark.sim
def test_test_eval_of_the_export_is_test_eval_of_the_entry(run: Path, tmp_path: Path) -> None:
    out = tmp_path / "best.json"
    assert dse("export", str(run), "--rank", "1", "-o", str(out), cwd=tmp_path).returncode == 0
    from_file = dse("test-eval", str(out), "--config", str(run / "config.toml"), "--seed", "3", "--repeats", "2",
                    cwd=tmp_path)
    from_run = dse("test-eval", str(run), "--rank", "1", "--seed", "3", "--repeats", "2", cwd=tmp_path)
    assert from_file.returncode == from_run.returncode == 0, from_file.stderr + from_run.stderr
    assert from_file.stdout.splitlines()[-1] == from_run.stdout.splitlines()[-1]
    assert from_file.stdout.splitlines()[-1].startswith("fitness mean ± std: ")


@pytest.mark.sim
@pytest.mark.parametrize("args, says", [
    (["--rank", "99"], "--rank 99 is out of range; the hall of fame holds"),
    (["NOWHERE"], "NOWHERE: not a run directory or hall_of_fame.json"),
    (["GENOME"], "example_genome.json: not a run directory or hall_of_fame.json"),
])
def test_bad_run_or_rank_is_one_line_and_exit_2(run: Path, tmp_path: Path, args: list[str], says: str) -> None:
    from dse_cli.resources import template

    args = [str(run), *args] if args[0].startswith("--") else args
    args = [str(tmp_path / "nowhere") if a == "NOWHERE" else str(template("example_genome.json")) if a == "GENOME"
            else a for a in args]
    out = tmp_path / "g.json"
    done = dse("export", *args, "-o", str(out), cwd=tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and says.replace("NOWHERE", "nowhere") in lines[0], done.stderr
    assert not out.exists()

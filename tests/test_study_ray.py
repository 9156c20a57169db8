"""dse study --backend ray on a real embedded Ray cluster: every run is a Ray task, and the study's
results are those of the local backend (each run reproducible from its seed, wherever it runs)."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import GATE_VS_DRIVER, cluster_env

pytestmark = [pytest.mark.ray, pytest.mark.sim]

STUDY = """
[study]
name = "onray"
seeds = [3]
post_eval = { repeats = 2 }
[base]
world = "arena_gate"
num_generations = 1
num_population = 4
num_re_eval = 1
time_eval = 1.0
size_hall_of_fame = 2
""" + GATE_VS_DRIVER


def results(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return [{k: v for k, v in r.items() if k not in ("wall_s", "run_dir")} for r in csv.DictReader(fh)]


def test_study_on_ray_gives_the_results_of_the_local_backend(tmp_path, tag):
    (tmp_path / "study.toml").write_text(STUDY)
    dse = [sys.executable, "-m", "dse_cli.cli", "study", "study.toml", "--parallel", "2"]
    local = subprocess.run([*dse, "--dir", "local"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert local.returncode == 0, local.stdout + local.stderr
    on_ray = subprocess.run([*dse, "--dir", "ray", "--backend", "ray"], cwd=tmp_path, capture_output=True, text=True,
                            timeout=600, env=cluster_env())
    assert on_ray.returncode == 0, on_ray.stdout + on_ray.stderr
    assert "gate_seed3: submitted to Ray" in on_ray.stdout and "driver_seed3: ok (exit code 0)" in on_ray.stdout
    assert results(tmp_path / "ray" / "results.csv") == results(tmp_path / "local" / "results.csv")
    assert (tmp_path / "ray" / "logs" / "gate_seed3.log").read_text().startswith("$ ")

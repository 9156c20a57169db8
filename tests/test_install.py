"""`pip install .` into a fresh venv finds the shipped worlds and templates (no source checkout)."""

from __future__ import annotations

import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parent.parent


def test_plain_pip_install_ships_worlds_and_templates(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    # the dependencies come from this environment; dse itself is built and installed from source
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    src = tmp_path / "src"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(src)], check=True)
    for d in ("dse_cli", "worlds", "templates", "pyproject.toml"):  # the working tree, not only HEAD
        subprocess.run(["cp", "-r", str(ROOT / d), str(src)], check=True)
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(src)],
                   check=True, cwd=tmp_path)
    run = tmp_path / "elsewhere"
    run.mkdir()
    code = ("from dse_cli.resources import data_dir; from dse_cli.sim.worldspec import known_worlds; "
            "import dse_cli; print(dse_cli.__file__); print(data_dir('worlds')); print(','.join(known_worlds()))")
    out = subprocess.run([str(py), "-c", code], check=True, capture_output=True, text=True, cwd=run).stdout
    lines = out.splitlines()
    assert str(venv) in lines[0] and str(venv) in lines[1]
    assert lines[2] == "arena_box,arena_door,arena_empty,arena_empty_test,arena_gate,arena_gate_test"
    dse = venv / "bin" / "dse"
    res = subprocess.run([str(dse), "test-eval", str(src / "templates/example_genome.json"), "--time-eval", "2",
                          "--seed", "1"], capture_output=True, text=True, cwd=run)
    assert res.returncode == 0, res.stderr
    assert "fitness mean ± std" in res.stdout
    assert "behaviours/basic_4.toml" not in res.stderr

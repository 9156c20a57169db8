"""The house rules the tools enforce: ruff clean (including the ban on eval/exec). The type check
(mypy) is a step of its own, `make typecheck`, which `make lint` and `make test` run: not a test here."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_ruff_clean():
    ruff = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    # --no-cache: a test writes nothing outside its tmp_path (ruff's cache would go into the checkout)
    res = subprocess.run([ruff, "check", "--no-cache", "dse_cli", "tests", "tools"], cwd=ROOT, capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stdout + res.stderr

"""Shared fixtures of the config, worlds, plug-ins and CLI tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.resources import data_dir


@pytest.fixture(autouse=True)
def _reset_current_config():
    """`dse_cli.config.config` is process-global: every test starts and ends with the defaults."""
    cfgmod.set_current(cfgmod.DEFAULTS)
    yield
    cfgmod.set_current(cfgmod.DEFAULTS)


@pytest.fixture
def templates_dir() -> Path:
    return data_dir("templates")


@pytest.fixture
def worlds_dir() -> Path:
    return data_dir("worlds")


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Run the test in an empty working directory (no ./config.toml, no ./fitness.py)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path

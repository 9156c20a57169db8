"""Shared fixtures of the config, worlds, plug-ins and CLI tests."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from dse_cli.resources import data_dir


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


START_TIMEOUT_S = 300  # generous: a start-up on a busy machine takes seconds; costs nothing when it comes


class ServeRos2:
    """`dse serve-ros2` in a process of its own (arena_gate, seed 1, no noise), ready once it has
    printed its 'serving' line: an event, not a guess. stop() ends it with SIGTERM and returns its stderr."""

    def __init__(self, domain_id: int, namespace: str, *extra: str, env: dict[str, str] | None = None):
        import subprocess
        import sys

        dse = str(Path(sys.executable).parent / "dse")
        self.proc = subprocess.Popen([dse, "serve-ros2", "--world", "arena_gate", "--namespace", namespace,
                                      "--domain-id", str(domain_id), "--seed", "1", "--no-noise", *extra],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        assert self.proc.stderr is not None
        import selectors

        with selectors.DefaultSelector() as sel:  # a server that hangs before its first line fails the test
            sel.register(self.proc.stderr, selectors.EVENT_READ)
            if not sel.select(timeout=START_TIMEOUT_S):
                self.proc.kill()
                raise AssertionError(f"serve-ros2 printed nothing in {START_TIMEOUT_S} s: {self.proc.communicate()}")
        self.ready_line = self.proc.stderr.readline()  # the server is up (or has died)
        assert self.ready_line.startswith("serving world arena_gate"), self.ready_line + self.proc.stderr.read()

    def stop(self) -> str:
        import signal

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=120)
        return err


@pytest.fixture
def server():
    """Start serve-ros2 processes (server(domain_id, namespace, *flags)); all are stopped at the end."""
    servers: list[ServeRos2] = []

    def start(domain_id: int, namespace: str, *extra: str) -> ServeRos2:
        servers.append(ServeRos2(domain_id, namespace, *extra))
        return servers[-1]

    yield start
    for s in servers:
        s.stop()


def private_netns_works() -> bool:
    """Whether this process may make a network namespace of its own (`unshare --net`: root, or user
    namespaces), for the tests that prove nothing leaves the machine."""
    import subprocess

    try:
        return subprocess.run(["unshare", "--net", "true"], capture_output=True, timeout=30).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def cli(*args: str):
    """dse's Typer app run in this process (CliRunner), for the tests of its messages and exit codes."""
    from typer.testing import CliRunner

    from dse_cli.cli import app

    return CliRunner().invoke(app, list(args))


def one_line_error(*args: str) -> str:
    """The one `error:` line of a command that must refuse its input with exit code 2 and no traceback."""
    r = cli(*args)
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


@pytest.fixture(autouse=True)
def _signal_mask_unchanged():
    """No test leaves signals blocked in the suite's main thread: every process started afterwards would
    inherit the block (exec keeps the mask) and ignore Ctrl-C, and the later tests of what Ctrl-C does
    would fail for a reason of an earlier test (see test_signals_held)."""
    before = signal.pthread_sigmask(signal.SIG_BLOCK, ())
    yield
    after = signal.pthread_sigmask(signal.SIG_BLOCK, ())
    signal.pthread_sigmask(signal.SIG_SETMASK, before)  # so that one test's leak fails one test only
    assert after == before, f"this test left signals blocked: {sorted(set(after) - set(before))}"

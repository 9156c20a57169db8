"""Blocking signals around a critical section leaves the thread's mask as it was, even when a pending
Python handler raises inside `signal.pthread_sigmask` (CPython runs pending handlers there, after the
mask changed). Before, a Ctrl-C that landed just before a robot's safety stop or a world's spawn left
SIGINT (and SIGTERM) blocked in that thread for good, and every process it started afterwards
inherited the block and ignored Ctrl-C: under load the suite's Ctrl-C tests then failed (exit 0 where
130 was due, a runrepeat command SIGKILLed where SIGINT should have ended it)."""

from __future__ import annotations

import signal

import pytest

from dse_cli import proctree
from dse_cli.backends import local as localbackend
from dse_cli.ros2 import target

REAL = signal.pthread_sigmask


def mask() -> set[int]:
    return set(REAL(signal.SIG_BLOCK, ()))


@pytest.fixture
def ctrl_c_pending(monkeypatch):
    """pthread_sigmask as CPython's when a Ctrl-C is pending for its Python handler: the first call that
    blocks something changes the mask, then the handler raises KeyboardInterrupt out of the call."""
    calls = []

    def sigmask(how, signals):
        result = REAL(how, signals)
        calls.append((how, set(signals)))
        if how == signal.SIG_BLOCK and set(signals) and sum(1 for h, s in calls if h == how and s) == 1:
            raise KeyboardInterrupt
        return result

    monkeypatch.setattr(signal, "pthread_sigmask", sigmask)
    return calls


def test_a_handler_raising_in_the_block_leaves_the_mask_as_it_was(ctrl_c_pending):
    before = mask()
    ran = []
    with pytest.raises(KeyboardInterrupt):
        with proctree.signals_held({signal.SIGINT, signal.SIGTERM}):
            ran.append(mask())
    assert ran == [before | {signal.SIGINT, signal.SIGTERM}]  # the body ran, with both blocked
    assert mask() == before


def test_the_safety_stop_sends_every_zero_before_the_ctrl_c(ctrl_c_pending, monkeypatch):
    class FakeLink:
        cmd = object()

        def __init__(self):
            self.sent = []

        def send(self, v, w):
            self.sent.append((v, w, mask() >= {signal.SIGINT, signal.SIGTERM}))

    monkeypatch.setattr(target, "acknowledged", lambda cmd, timeout: True)
    monkeypatch.setattr(target, "STOP_GAP_S", 0.0)
    link = FakeLink()
    before = mask()
    with pytest.raises(KeyboardInterrupt):
        target.Link.stop(link)
    assert link.sent == [(0.0, 0.0, True)] * target.STOP_REPEATS
    assert mask() == before


def test_a_spawn_s_deferred_ctrl_c_restores_mask_and_handler(ctrl_c_pending):
    before, handler = mask(), signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        with localbackend._sigint_deferred():
            assert signal.SIGINT in mask()
    assert mask() == before and signal.getsignal(signal.SIGINT) is handler

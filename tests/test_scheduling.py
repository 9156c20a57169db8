"""The coordinator's scheduling semantics on a fake backend (conftest.FakeBackend: worlds served by
threads of this process over real pipes and sentinels): request order, retries, suspects running
alone, deadlines, start failures. No process starts, so each case takes milliseconds; the real world
processes' faults (kill -9, SIGSTOP, a plug-in that ends its world) are in test_evolve and test_world_faults."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from conftest import SLOW_S, FakeBackend

from dse_cli import config as cfgmod
from dse_cli.backends import coordinator as co
from dse_cli.errors import DseError
from dse_cli.records import CRASH, DONE, TIMEOUT, EvalRequest


def cfg(**kw):
    return cfgmod.load(None, {"num_worlds": 2, "num_bots": 2, **kw}, cwd=Path("/nonexistent"))


def requests(n: int) -> list[EvalRequest]:
    return [EvalRequest(uid, {}, seed=1000 + 7 * uid) for uid in range(n)]


def run(backend: FakeBackend, n: int = 10, events: list | None = None, **kw):
    with co.Coordinator(cfg(**kw), on_event=events.append if events is not None else None, backend=backend) as c:
        return c.evaluate(requests(n))


@pytest.mark.parametrize(("worlds", "bots"), [(1, 1), (2, 3), (4, 2), (5, 4)])
def test_results_come_in_request_order_whatever_num_worlds_and_num_bots(worlds, bots):
    backend = FakeBackend()
    results = run(backend, 13, num_worlds=worlds, num_bots=bots)
    assert [(r.uid, r.status, r.fitness, r.attempts) for r in results] == \
        [(r.uid, DONE, r.seed % 1000 / 10, 1) for r in requests(13)]
    assert sorted(uid for _, _, _, uid, _, _ in backend.log) == list(range(13))  # each started once
    # (which worlds ran them is the machine's: a world still starting gets none; the results do not care)


def test_an_evaluation_that_kills_its_world_fails_alone_after_max_attempts():
    events: list[dict] = []
    backend = FakeBackend(on_eval=lambda k, n, slot, r: "die" if r.uid == 0 else r.seed % 1000 / 10)
    results = run(backend, 8, events, num_worlds=1, num_bots=2, max_attempts=3)
    assert [r.uid for r in results if r.status != DONE] == [0]
    bad = results[0]
    assert bad.status == CRASH and bad.attempts == 3 and "its world process died" in bad.message
    assert all(r.attempts == 1 for r in results[1:])  # a bystander's lost start does not count
    # the first batch [0, 1]: the world died at 0 with 1 unanswered; which of them killed it is not known,
    # so that start counts for neither and each runs alone until it is cleared: 0 three times (each a
    # counted attempt), then 1
    assert backend.log[0][3:] == (0, 0, (0, 1))
    assert [running for _, _, _, uid, _, running in backend.log if uid in (0, 1)][1:] == [(0,), (0,), (0,), (1,)]
    assert sum(e["event"] == "restart" for e in events) == 4
    assert [e["uid"] for e in events if e["event"] == "fail"] == [0]


def test_a_hung_evaluation_is_a_timeout_and_its_bystanders_lose_no_attempt(monkeypatch):
    monkeypatch.setattr(co, "GRACE_S", 0.0)
    backend = FakeBackend(on_eval=lambda k, n, slot, r: "hang" if r.uid == 2 else 1.0)
    events: list[dict] = []
    # deadlines of 1 s: a fake world answers in microseconds, but a starved test process may take a tenth
    results = run(backend, 6, events, num_worlds=1, num_bots=3, time_timeout=1.0, max_attempts=2)
    assert results[2].status == TIMEOUT and results[2].attempts == 2 and "time_timeout = 1 s" in results[2].message
    assert all(r.status == DONE and r.attempts == 1 for r in results if r.uid != 2)
    assert [e["uid"] for e in events if e["event"] == "timeout"] == [2, 2]


def test_an_evaluation_that_hangs_once_is_retried_and_counts(monkeypatch):
    monkeypatch.setattr(co, "GRACE_S", 0.0)
    backend = FakeBackend(on_eval=lambda k, n, slot, r: "hang" if r.uid == 1 and n == 1 else 2.5)
    results = run(backend, 4, num_worlds=1, num_bots=1, time_timeout=1.0, max_attempts=3)
    assert [(r.status, r.fitness) for r in results] == [(DONE, 2.5)] * 4
    assert results[1].attempts == 2 and backend.starts == {0: 2}


def test_a_world_that_dies_at_every_start_ends_the_run_with_one_line():
    backend = FakeBackend(on_start=lambda k, n: "die" if k == 1 else "ready",
                          on_eval=lambda k, n, slot, r: "hang")  # world 0 holds the run until world 1 gave up
    with pytest.raises(DseError, match=f"world process 1 died {co.START_FAILURES} times while starting"):
        run(backend, 4)
    assert backend.starts[1] == co.START_FAILURES


def test_a_world_that_never_says_ready_is_restarted_at_the_start_deadline(monkeypatch):
    monkeypatch.setattr(co, "START_TIMEOUT_S", 1.0)  # far beyond a fake world's "ready" (a thread), even when busy
    events: list[dict] = []
    backend = FakeBackend(on_start=lambda k, n: "silent" if n == 1 else "ready")
    results = run(backend, 4, events, num_worlds=1)
    assert all(r.status == DONE for r in results) and backend.starts == {0: 2}
    assert [e["reason"] for e in events if e["event"] == "restart"] == ["did not start"]
    backend = FakeBackend(on_start=lambda k, n: "silent")
    with pytest.raises(DseError, match="died 3 times while starting"):
        run(backend, 1, num_worlds=1)


@pytest.mark.parametrize("what", ["start", "evaluation"])
def test_a_world_that_waits_for_a_cpu_is_slow_not_hung(monkeypatch, what):
    """A deadline counts what a world could have used: a world that took SLOW_S (three deadlines) while
    it waited for a CPU the whole time (a loaded machine, `nice`) is not killed; the same world with
    no wait to show for it is (the control: the deadline is real)."""
    monkeypatch.setattr(co, "GRACE_S", 0.0)
    monkeypatch.setattr(co, "START_TIMEOUT_S", SLOW_S / 3)
    script = {"on_start": lambda k, n: "slow" if n == 1 else "ready"} if what == "start" else \
        {"on_eval": lambda k, n, slot, r: "slow" if n == 1 else 1.0}
    events: list[dict] = []
    waiting = FakeBackend(**script, waited=lambda seconds: seconds)
    results = run(waiting, 3, events, num_worlds=1, num_bots=1, time_timeout=SLOW_S / 3)
    assert [(r.status, r.attempts) for r in results] == [(DONE, 1)] * 3
    assert waiting.starts == {0: 1} and not [e for e in events if e["event"] in ("restart", "timeout")]
    events.clear()
    busy = FakeBackend(**script)  # the same slowness, no time spent waiting for a CPU
    results = run(busy, 3, events, num_worlds=1, num_bots=1, time_timeout=SLOW_S / 3)
    assert busy.starts == {0: 2}
    assert [e["reason"] for e in events if e["event"] == "restart"] == \
        ["did not start" if what == "start" else "hung"]


def test_a_ctrl_c_that_a_library_swallowed_still_stops_the_evaluation():
    """Cython's import-time `Sequence.register(...)` sits in a bare `except: pass`: a Ctrl-C handled
    there (numpy.random imported lazily in a run's first ask()) vanished and the run went on. Here an
    event callback does the same: the coordinator still raises KeyboardInterrupt, before any result."""
    def swallowing(event: dict) -> None:
        if event["event"] == "world_start":
            try:
                signal.raise_signal(signal.SIGINT)  # its handler runs here, and raises ...
            except BaseException:  # noqa: S110  (... into a library's bare except, as Cython's)
                pass

    before = signal.getsignal(signal.SIGINT)
    backend = FakeBackend(on_eval=lambda k, n, slot, r: "slow")  # results only after SLOW_S
    with pytest.raises(KeyboardInterrupt):
        with co.Coordinator(cfg(num_worlds=1, num_bots=1), on_event=swallowing, backend=backend) as c:
            c.evaluate(requests(2))
    assert backend.log == []  # raised at the next turn of its loop, before it gave the world anything
    assert signal.getsignal(signal.SIGINT) is before  # and Ctrl-C is handled as before


def test_coordinators_closed_in_any_order_leave_ctrl_c_working_and_a_caught_one_is_not_raised_again():
    before = signal.getsignal(signal.SIGINT)
    b = co.Coordinator(cfg(num_worlds=1, num_bots=1), backend=FakeBackend())
    c = co.Coordinator(cfg(num_worlds=1, num_bots=1), backend=FakeBackend())
    b.close()  # the first opened closed first (c's handler on top): b's stays in the chain
    with pytest.raises(KeyboardInterrupt):
        try:
            signal.raise_signal(signal.SIGINT)
        finally:
            c.close()  # puts b's handler back, which passes the Ctrl-C on
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)  # still a KeyboardInterrupt, not an error
    signal.signal(signal.SIGINT, before)
    # a Ctrl-C raised out of evaluate and caught by its caller is not raised again by the next evaluate
    pressed: list[int] = []

    def once(event: dict) -> None:
        if event["event"] == "world_start" and not pressed:
            pressed.append(1)
            signal.raise_signal(signal.SIGINT)

    with co.Coordinator(cfg(num_worlds=1, num_bots=1), on_event=once, backend=FakeBackend()) as d:
        with pytest.raises(KeyboardInterrupt):
            d.evaluate(requests(1))
        assert [r.status for r in d.evaluate(requests(2))] == [DONE, DONE]
    assert signal.getsignal(signal.SIGINT) is before

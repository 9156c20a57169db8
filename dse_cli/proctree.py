"""The processes a command leaves behind, found under /proc by their ancestry, and ended.

A command run in its own process group can start descendants that leave the group (``setsid sleep
302 &``); killing the group misses them. runrepeat therefore remembers every descendant of its
commands while they run, and (as a child subreaper, so that orphans are re-parented to it rather
than to init) ends whatever descendants of its own are left once a run is over. Every pid is
remembered with its start time, so a pid the kernel has since given to another process is never
signalled.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

PR_SET_CHILD_SUBREAPER = 36
PR_SET_PDEATHSIG = 1


def die_with_parent(sig: int = signal.SIGKILL) -> None:
    """Ask the kernel for `sig` when this process's parent dies (Linux; elsewhere a no-op: the caller's
    own parent-pid watch still ends it)."""
    try:
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, sig)
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def signals_held(signals: Iterable[int]) -> Iterator[None]:
    """`signals` blocked for the body, and the thread's mask as it was afterwards, whatever happens.

    CPython runs pending Python signal handlers inside ``signal.pthread_sigmask``, after it changed
    the mask: a Ctrl-C that arrived just before the block raises KeyboardInterrupt from the blocking
    call, and `old = pthread_sigmask(SIG_BLOCK, ...)` then leaves the signals blocked for good (a
    process whose children inherit that mask: they ignore Ctrl-C and SIGTERM). So the mask is read
    first (repeated until no handler raises), and an exception a handler raises on the way in is held
    and raised after the body: the body (a robot's safety stop) runs in full."""
    held: list[BaseException] = []
    while True:
        try:
            before = signal.pthread_sigmask(signal.SIG_BLOCK, ())  # the mask now, unchanged
            break
        except BaseException as exc:  # a pending handler raised: hold it, read again
            held.append(exc)
    try:
        while True:
            try:
                signal.pthread_sigmask(signal.SIG_BLOCK, signals)
                break
            except BaseException as exc:  # raised after the block was made: it holds; make sure of it
                held.append(exc)
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)  # a signal that came meanwhile is handled here
    if held:
        raise held[0]


class NotedInterrupt:
    """Ctrl-C while it is installed: raised as KeyboardInterrupt by the handler it replaced, and noted,
    so that `check()` raises again one that a library swallowed. Cython's utility code wraps its
    `Sequence.register(...)` at import in a bare `except: pass`: a Ctrl-C handled there (numpy.random's
    lazy import in a run's first ask()) vanished, and the run went on as if nothing had been pressed.
    Installed only in the main thread and over a Python handler (never over an ignored SIGINT)."""

    def __init__(self) -> None:
        self.noted = False
        self.installed = False
        self.previous: Any = signal.default_int_handler
        try:
            current = signal.getsignal(signal.SIGINT)
            if callable(current):
                self.previous = current  # (set before the handler can run)
                signal.signal(signal.SIGINT, self._handler)
                self.installed = True
        except ValueError:  # not the main thread: its handlers are the main thread's to set
            pass

    def _handler(self, signum: int, frame: Any) -> None:
        self.noted = True
        self.previous(signum, frame)

    def check(self) -> None:
        """Raise the noted Ctrl-C that nothing raised (it was swallowed on the way)."""
        if self.noted:
            self.clear()
            raise KeyboardInterrupt

    def clear(self) -> None:
        """A KeyboardInterrupt is on its way up: nothing to raise again (here or in an enclosing one)."""
        self.noted = False
        outer = getattr(self.previous, "__self__", None)
        if isinstance(outer, NotedInterrupt):
            outer.clear()

    def remove(self) -> None:
        """The handler it replaced back, when its own is the current one. (Removed out of order, it stays
        in the chain: it still notes and passes every Ctrl-C on.)"""
        if self.installed and signal.getsignal(signal.SIGINT) == self._handler:
            signal.signal(signal.SIGINT, self.previous)
            self.installed = False


def become_subreaper() -> bool:
    """Orphaned descendants are re-parented to this process instead of init (Linux); False elsewhere."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def run_queue_wait(pid: int) -> float:
    """Seconds the main thread of process `pid` has spent ready to run but waiting for a CPU (the
    kernel's schedstat `run_delay`; 0.0 where there is none): time a busy machine took from it. The
    kernel adds a wait when the thread next gets a CPU, so a wait still going on shows up late."""
    try:  # os.open/os.read, not Path.read_text: 10 µs, not 48 (the coordinator reads it at each dispatch)
        fd = os.open(f"/proc/{pid}/schedstat", os.O_RDONLY)
        try:
            return int(os.read(fd, 128).split()[1]) / 1e9
        finally:
            os.close(fd)
    except (OSError, IndexError, ValueError):
        return 0.0


def table() -> dict[int, tuple[int, int, str]]:
    """Every process: pid -> (parent pid, start time in clock ticks, state letter)."""
    out: dict[int, tuple[int, int, str]] = {}
    try:
        entries = list(os.scandir("/proc"))
    except OSError:  # no /proc: nothing can be tracked
        return out
    for entry in entries:
        if not entry.name.isdigit():
            continue
        try:
            fields = Path(entry.path, "stat").read_text().rsplit(")", 1)[1].split()
            out[int(entry.name)] = (int(fields[1]), int(fields[19]), fields[0])
        except (OSError, IndexError, ValueError):
            continue
    return out


def descendants(roots: set[int], procs: dict[int, tuple[int, int, str]] | None = None) -> dict[int, int]:
    """pid -> start time of every descendant of `roots` (not the roots themselves)."""
    procs = table() if procs is None else procs
    children: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in procs.items():
        children.setdefault(ppid, []).append(pid)
    found: dict[int, int] = {}
    todo = list(roots)
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found and child not in roots:
                found[child] = procs[child][1]
                todo.append(child)
    return found


def _living(known: dict[int, int]) -> dict[int, int]:
    procs = table()
    return {pid: start for pid, start in known.items() if pid in procs and procs[pid][1] == start
            and procs[pid][2] != "Z"}


def end(known: dict[int, int], wait_s: float) -> None:
    """SIGINT the still-living processes of `known`, SIGKILL what is left after `wait_s`, and reap
    those that are our own children (orphans re-parented to us)."""
    for sig in (signal.SIGINT, signal.SIGKILL):
        for pid in _living(known):
            try:
                os.kill(pid, sig)
            except (ProcessLookupError, PermissionError):
                pass
        deadline = time.monotonic() + (wait_s if sig == signal.SIGINT else 5.0)
        while _living(known) and time.monotonic() < deadline:
            time.sleep(0.02)
    reap(known)


def reap(known: dict[int, int]) -> None:
    """Collect the exit status of those of `known` that are our children and have ended."""
    procs = table()
    for pid, start in known.items():
        if pid in procs and procs[pid][0] == os.getpid() and procs[pid][1] == start:
            try:
                os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                pass


def stop_resource_tracker(timeout_s: float = 5.0) -> None:
    """End multiprocessing's resource tracker of this process (started with the first spawned world) and
    collect its exit status. Left alone it exits only when this process has, so it is re-parented to
    init and, where init is slow to reap (a container's), stays a defunct process in the command's
    process group (`make evolve`). It ends once every holder of its pipe has closed it: when a child
    still holds it, this waits at most `timeout_s` and leaves it to end with that child."""
    from multiprocessing import resource_tracker

    tracker = resource_tracker._resource_tracker  # the process's one tracker (CPython 3.8-3.13)
    with getattr(tracker, "_lock", contextlib.nullcontext()):
        fd, pid = getattr(tracker, "_fd", None), getattr(tracker, "_pid", None)
        if fd is None or pid is None:
            return
        os.close(fd)
        tracker._fd = tracker._pid = None  # type: ignore[attr-defined]  # a later spawn starts a new one
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            done, _ = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            return
        if done:
            return
        time.sleep(0.01)


def end_quickly(status: int = 0) -> None:
    """End this process with `status` as a normal exit would, without the interpreter's teardown of every
    module, which with Numba, LLVM and PyBullet loaded costs ~0.1-0.2 s of CPU (a world process's, a
    `dse test-eval`'s; measured by `tools/bench.py core`): threads are waited for and atexit handlers
    (weakref finalizers, multiprocessing's) run, in the interpreter's order, and the standard streams
    (Python's and C's) are flushed. What is skipped: objects' finalizers at the teardown (an unclosed
    file's buffer: dse leaves none, a user's plug-in might, so a process that ran one ends normally)."""
    import atexit
    import sys
    import threading

    threading._shutdown()  # type: ignore[attr-defined]  # what Py_Finalize calls first (no public way)
    atexit._run_exitfuncs()
    lost = False
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        try:
            stream.flush()  # type: ignore[union-attr]
        except BrokenPipeError:  # its reader is gone (`dse runs | head`)
            pass
        except OSError:  # a full disk: what was printed is not all there, as the interpreter's exit says
            lost = True
        except (AttributeError, ValueError):  # none, or closed
            pass
    try:
        ctypes.CDLL(None).fflush(None)  # C's stdio (PyBullet's, a plug-in's C library)
    except (OSError, AttributeError):  # no C library to flush
        pass
    os._exit(120 if lost and status == 0 else status)  # 120: CPython's own exit status for that

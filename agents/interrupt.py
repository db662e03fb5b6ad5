"""One way for every long command to stop when asked: SIGINT (Ctrl-C) or SIGTERM (Slurm, Kubernetes, `timeout`).

`handling()` (entered once, by `agents.cli.main`) turns the first SIGINT or SIGTERM into one exception,
`Interrupted`, raised in the main thread; the code on its way up cancels and joins its workers, closes its
files and releases its run-folder lock in the usual `with`/`finally` blocks, and the command line prints one
line and exits 128 + the signal number (130 for SIGINT, 143 for SIGTERM). A second signal while that runs
kills the workers this process started and ends the process at once, quietly: rows on disk are whole or,
at worst, a torn last line that a resume drops.

Inside `deferred()` a signal is only recorded, and raised when the block ends (or at a `check()`), so a
row is never half-written and a process pool is never left between two of its own statements; the process
and Ray backends run their whole loop deferred and `check()` between waits. Once asked, a stop stays asked:
every later `check()` and deferred block raises it again, and one that C code swallowed (raised inside a
callback that cannot pass it on) is raised again as soon as the main thread is back in Python. Worker
processes ignore SIGINT (`ignore_sigint_in_worker`): a terminal's Ctrl-C reaches its whole process group, and
only the main process decides what stops.
"""

from __future__ import annotations

import _thread
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType, TracebackType

SIGNALS = (signal.SIGINT, signal.SIGTERM)
AGAIN_S = 0.05  # a swallowed Interrupted is raised again this much later


class Interrupted(KeyboardInterrupt):
    """The user (or the job's scheduler) asked the run to stop with `signum`; `progress` says what was done.

    A KeyboardInterrupt, so no `except Exception` on the way up (an episode's, a scene's) records it as a
    failure."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.progress: str | None = None  # e.g. "3 of 6 episodes done; run the same command to resume"

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def report(self) -> str:
        """The one line the command line prints."""
        return f"interrupted ({signal.Signals(self.signum).name})" + (f": {self.progress}" if self.progress else "")


_received: int | None = None  # the first signal's number, once one came
_again = False  # the next call of the handler is our own re-raise (see _unraisable), not a second signal
_defer = 0  # depth of deferred() blocks
_installed: dict[int, object] = {}  # the handlers ours replaced, while handling() is active
_hook: list = []  # the sys.unraisablehook ours replaced


def requested() -> int | None:
    """The signal that asked this process to stop (None: none came)."""
    return _received


def check() -> None:
    """Raise Interrupted if a stop was asked for (a cancellation point inside `deferred()`)."""
    if _received is not None:
        raise Interrupted(_received)


def _on_signal(signum: int, frame: FrameType | None) -> None:
    global _received, _again
    if _again:  # not a signal: the Interrupted raised for the first one was swallowed, raise it again
        _again = False
    elif _received is not None:  # a second signal while the first one's shutdown runs
        _exit_now(signum)
    else:
        _received = signum
    if _defer == 0:
        raise Interrupted(_received)


def _unraisable(info) -> None:  # noqa: ANN001 - sys.UnraisableHookArgs
    """An Interrupted that C code swallowed: the handler ran inside a callback that cannot raise (python-fcl's
    collision callbacks print "Exception ignored in ..." and go on). Nothing is printed, and it is raised again
    AGAIN_S later, as if the signal came again then (and again, should that land in a callback too). Any other
    unraisable exception goes to the previous hook."""
    if isinstance(info.exc_value, Interrupted) and _received is not None:
        timer = threading.Timer(AGAIN_S, _raise_again, (_received,))
        timer.daemon = True
        timer.start()
    elif _hook:
        _hook[0](info)


def _raise_again(signum: int) -> None:
    global _again
    _again = True
    _thread.interrupt_main(signum)  # the main thread runs _on_signal at its next bytecode


def _exit_now(signum: int) -> None:
    """End the process at once: kill the worker processes it started, one line on stderr, exit 128 + signum."""
    mp = sys.modules.get("multiprocessing")
    if mp is not None:
        with contextlib.suppress(Exception):
            for child in mp.active_children():
                child.kill()
    with contextlib.suppress(OSError):
        os.write(2, f"\ninterrupted again ({signal.Signals(signum).name}): stopped at once\n".encode())
    os._exit(128 + signum)


def _install() -> None:
    for s in SIGNALS:
        previous = signal.signal(s, _on_signal)
        _installed.setdefault(s, previous)
    if not _hook:
        _hook.append(sys.unraisablehook)
        sys.unraisablehook = _unraisable


def rearm() -> None:
    """Put our handlers back after a library replaced them (ray.init sets its own SIGTERM handler)."""
    if _installed:
        _install()


@contextlib.contextmanager
def handling() -> Iterator[None]:
    """SIGINT and SIGTERM raise Interrupted in the main thread for the block (nothing is changed outside the
    main thread, where signals cannot be handled). After a signal came, the handlers stay: a second one during
    the interpreter's own shutdown (joining threads, atexit) still ends the process at once, without a
    traceback."""
    if threading.current_thread() is not threading.main_thread() or _installed:
        yield
        return
    _install()
    try:
        yield
    finally:
        if _received is None:
            for s, previous in _installed.items():
                signal.signal(s, previous)  # type: ignore[arg-type]
            _installed.clear()
            sys.unraisablehook = _hook.pop()


class deferred:  # noqa: N801 - used like a function: `with deferred():`
    """A block that a signal does not cut: it is recorded, and raised as Interrupted when the outermost
    deferred block ends (unless an exception already leaves it) or at a `check()` inside."""

    def __enter__(self) -> deferred:
        global _defer
        _defer += 1
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, tb: TracebackType | None) -> None:
        global _defer
        _defer -= 1
        if kind is None and _defer == 0:
            check()


def ignore_sigint_in_worker() -> None:
    """A worker process's initializer: SIGINT is the main process's to act on (a Ctrl-C reaches the whole
    process group); SIGTERM keeps its default, so the main process can still end the worker with it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked while it was spawned: see sigint_blocked


@contextlib.contextmanager
def sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread for the block: processes spawned inside start with it blocked (the mask
    survives fork and exec), so a Ctrl-C during their start-up is dropped by `ignore_sigint_in_worker` rather
    than killing them with a traceback. A SIGINT that comes meanwhile is delivered to this process on leaving
    the block (or at once to another of its threads), never lost."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)

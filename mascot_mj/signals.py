"""Termination signals: SIGTERM handled like Ctrl-C, and short critical sections that defer both.

A terminal's Ctrl-C (SIGINT) and a job scheduler's or ``kill``'s SIGTERM both mean "stop and
keep what is done". :func:`handled` makes both raise :class:`KeyboardInterrupt` in the main
thread and remembers which signal came, so a caller can tell an interrupt from an error it
caused (a video encoder killed by the same Ctrl-C makes its writer raise ``RuntimeError``, not
``KeyboardInterrupt``). :func:`deferred` holds both signals back while a group of files that
belong together is written, so an interrupt never splits them.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

#: The signals that stop a run.
TERMINATING = (signal.SIGINT, signal.SIGTERM)

_received: list[int] = []


def received() -> int | None:
    """The first terminating signal received inside :func:`handled`, or None."""
    return _received[0] if _received else None


def _raise_interrupt(signum: int, _frame) -> None:
    _received.append(signum)
    raise KeyboardInterrupt


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def handled() -> Iterator[None]:
    """Inside the block, SIGINT and SIGTERM raise :class:`KeyboardInterrupt` (main thread only).

    The previous handlers come back on exit; :func:`received` tells which signal came.
    """
    if not _in_main_thread():
        yield
        return
    _received.clear()
    previous = {signum: signal.signal(signum, _raise_interrupt) for signum in TERMINATING}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back until the block ends, then act on the first one that came.

    For writes that must happen together (a plan and the scenario it was made for). A signal
    that came is delivered on exit to the handler that was in force before, so it interrupts as
    it would have, just after the block. No effect outside the main thread.
    """
    if not _in_main_thread():
        yield
        return
    pending: list[int] = []
    previous = {signum: signal.signal(signum, lambda signum, _frame: pending.append(signum))
                for signum in TERMINATING}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if pending:
        handler = previous[pending[0]]
        if callable(handler):
            handler(pending[0], None)
        elif handler == signal.SIG_DFL:
            os.kill(os.getpid(), pending[0])

"""Termination signals: SIGTERM handled like Ctrl-C, and short critical sections that defer both.

A terminal's Ctrl-C (SIGINT) and a job scheduler's or ``kill``'s SIGTERM both mean "stop and
keep what is done". :func:`handled` makes both raise :class:`KeyboardInterrupt` in the main
thread and remembers which signal came, so a caller can tell an interrupt from an error it
caused (a video encoder killed by the same Ctrl-C makes its writer raise ``RuntimeError``, not
``KeyboardInterrupt``), and can still tell that a signal came when library code swallowed the
``KeyboardInterrupt`` (one raised inside a finalizer is only printed as ignored).
:func:`deferred` holds both signals back while a group of files that belong together is
written, so an interrupt never splits them.

Both install one handler, ``_handler``, which queues a signal instead of raising while a
deferred block runs or while handlers are being changed: a ``KeyboardInterrupt`` can then never
leave a handler half-swapped (``signal.signal`` itself runs the handlers of signals that have
just come) or a signal held by a block that has already ended. Python runs a handler between
any two bytecodes, also inside a finalizer (``__del__``, a weak reference's callback), where
an exception is only reported as ignored: inside :func:`handled`, such a ``KeyboardInterrupt``
is raised again in the main thread's next bytecodes instead, so the signal stops the work.
"""

from __future__ import annotations

import _thread
import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

#: The signals that stop a run.
TERMINATING = (signal.SIGINT, signal.SIGTERM)

_received: list[int] = []


class _Hold:
    """Whether :func:`_handler` queues signals (``depth`` > 0) and what it queued."""

    depth = 0
    pending: list[int] = []
    #: The KeyboardInterrupt _handler raised last, to know it again in sys.unraisablehook.
    raised: BaseException | None = None
    #: The timer that will simulate a swallowed signal again (cancelled when handled() ends).
    again: threading.Timer | None = None


def received() -> int | None:
    """The first terminating signal received inside :func:`handled`, or None."""
    return _received[0] if _received else None


def _handler(signum: int, _frame) -> None:
    if _Hold.depth:
        _Hold.pending.append(signum)
        return
    _received.append(signum)
    _Hold.raised = KeyboardInterrupt()
    raise _Hold.raised


#: Seconds after a finalizer swallowed ``_handler``'s KeyboardInterrupt that the signal is
#: simulated again: the finalizer is over by then (if not, it is swallowed and simulated again).
AGAIN_AFTER = 0.01


def _unraisable_hook(previous):
    """A ``sys.unraisablehook`` that has the main thread interrupted again by the same signal
    where a finalizer swallowed :func:`_handler`'s KeyboardInterrupt; anything else goes to
    ``previous``. Not from the hook itself: Python would run the handler at once, in the hook,
    where its exception would be swallowed too."""
    def hook(unraisable) -> None:
        if unraisable.exc_value is None or unraisable.exc_value is not _Hold.raised:
            previous(unraisable)
            return
        _Hold.raised = None
        _Hold.again = threading.Timer(AGAIN_AFTER, _thread.interrupt_main,
                                      args=(_received[-1],))
        _Hold.again.daemon = True
        _Hold.again.start()
    return hook


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _swap(handlers: dict[int, Any]) -> dict[int, Any]:
    """Set each signal's handler, in order, with :func:`_handler`'s signals queued meanwhile;
    return the handlers replaced.

    Install :func:`_handler` for SIGINT first and restore a previous SIGINT handler last: a
    previous handler that raises (Python's default for SIGINT) can then raise only before the
    first change or after the last, never between two.
    """
    _Hold.depth += 1
    try:
        return {signum: signal.signal(signum, handler) for signum, handler in handlers.items()}
    finally:
        _Hold.depth -= 1


def _take() -> list[int]:
    """The signals :func:`_handler` queued, once no block holds them any more (else none)."""
    if _Hold.depth:
        return []
    queued = list(_Hold.pending)
    _Hold.pending.clear()
    return queued


def _act(signum: int, handler: Any) -> None:
    """Deliver a signal that was held to ``handler``, the one in force before the block."""
    if handler is _handler:
        raise KeyboardInterrupt  # recorded already
    if callable(handler):
        handler(signum, None)
    elif handler == signal.SIG_DFL:
        os.kill(os.getpid(), signum)


@contextmanager
def handled() -> Iterator[None]:
    """Inside the block, SIGINT and SIGTERM raise :class:`KeyboardInterrupt` (main thread only).

    The previous handlers come back on exit; :func:`received` tells which signal came, also one
    that came while they were being restored (it is recorded, not raised).
    """
    if not _in_main_thread():
        yield
        return
    _received.clear()
    hook = sys.unraisablehook
    previous = _swap(dict.fromkeys(TERMINATING, _handler))
    try:
        sys.unraisablehook = _unraisable_hook(hook)
        queued = _take()  # came while the handlers were being set
        if queued:
            _received.extend(queued)
            raise KeyboardInterrupt
        yield
    finally:
        _Hold.depth += 1  # what comes from here on is recorded: the block's work is over
        try:
            _swap(dict(reversed(previous.items())))
        finally:
            _Hold.depth -= 1
            _received.extend(_take())
            sys.unraisablehook = hook
            if _Hold.again is not None:  # the block is over: nothing left to interrupt
                _Hold.again.cancel()
                _Hold.again = None


@contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back until the block ends, then act on the first one that came.

    For writes that must happen together (a plan and the scenario it was made for). A signal
    that came is delivered on exit to the handler that was in force before, so it interrupts as
    it would have, just after the block. Blocks nest (the outermost delivers). No effect outside
    the main thread.
    """
    if not _in_main_thread():
        yield
        return
    _Hold.depth += 1
    previous: dict[int, Any] = {}
    try:
        # Outside handled() (the Python API), _handler is put in for the block, to queue.
        previous = _swap({signum: _handler for signum in TERMINATING
                          if signal.getsignal(signum) is not _handler})
        yield
    finally:
        try:
            _swap(dict(reversed(previous.items())))
        finally:
            _Hold.depth -= 1
            queued = _take()
            # Recorded even when the block raised: the CLI then reports the interrupt.
            _received.extend(signum for signum in queued
                             if previous.get(signum, _handler) is _handler)
    if queued:
        _act(queued[0], previous.get(queued[0], _handler))

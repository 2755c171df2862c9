"""Stop signals (Ctrl-C, SIGTERM, SIGHUP) and the main thread's critical sections.

A Python signal handler runs in the main thread between two bytecodes — possibly in the middle
of an MCAP write that holds the recorder's lock.  An e-stop handler logs (the bus's safe
sequence records its frames), so from there it waited forever on that lock; and a handler that
raises would leave the write half done.  Handlers installed with :func:`install` therefore wait
while the main thread is inside :func:`held`: the signal is kept, and the handler runs as the
outermost section ends — on the way out of the write, with the lock free.
"""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Callable

#: the signals that stop a command: Ctrl-C, kill, a closed terminal
STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")

Handler = Callable[[int, object], None]

_depth = 0                                  # nesting of held() in the main thread
_pending: list[tuple[Handler, int]] = []    # (handler, signal number) kept by held()


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def install(handler: Handler, names=STOP_SIGNALS) -> dict[int, object]:
    """Route the named signals to ``handler``, held while the main thread is inside
    :func:`held`; returns the previous handlers (for :func:`restore`).  Signals reach only
    the main thread: from any other, nothing is installed and ``{}`` returned."""
    if not _main_thread():
        return {}

    def on_signal(signum, frame):
        if _depth:
            if all(s != signum for _, s in _pending):
                _pending.append((handler, signum))
            return
        handler(signum, frame)

    previous = {}
    for name in names:
        signum = getattr(signal, name, None)
        if signum is not None:
            previous[signum] = signal.signal(signum, on_signal)
    return previous


def restore(previous: dict[int, object]) -> None:
    for signum, handler in previous.items():
        signal.signal(signum, handler)


class held:
    """``with held():`` — a stop signal that arrives inside waits until the outermost section
    ends, then its handler runs there (unless ``deliver`` is false: the section ends because
    the command is stopping anyway, and the kept signals are dropped).  Cheap enough for
    every MCAP write; a no-op outside the main thread."""

    __slots__ = ("deliver", "active")

    def __init__(self, deliver: bool = True):
        self.deliver = deliver
        self.active = False

    def __enter__(self):
        global _depth
        if _main_thread():
            self.active = True
            _depth += 1
        return self

    def __exit__(self, *exc) -> bool:
        global _depth
        if not self.active:
            return False
        _depth -= 1
        if _depth == 0 and _pending:
            kept = _pending[:]
            _pending.clear()
            if self.deliver:
                for handler, signum in kept:
                    handler(signum, None)
        return False


@contextmanager
def raising():
    """``with raising() as stopped:`` — Ctrl-C, SIGTERM and SIGHUP stop the block with
    KeyboardInterrupt, so every ``finally`` runs and a log records the stop (never in the middle
    of an MCAP write: :func:`held`); the signals' names go to ``stopped``."""
    got: list[str] = []

    def stop(signum, frame):
        got.append(signal.Signals(signum).name)
        raise KeyboardInterrupt(got[-1])
    previous = install(stop)
    try:
        yield got
    finally:
        restore(previous)


def stopped_by(names: list[str]) -> tuple[str, int]:
    """(the first stop signal's name, the exit code 128 + N); SIGINT when none was caught (a
    KeyboardInterrupt raised by Ctrl-C itself, or by a solver that reported a stop)."""
    name = names[0] if names else "SIGINT"
    return name, 128 + signal.Signals[name].value

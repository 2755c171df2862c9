"""Deferred writes of a live loop's per-cycle messages (:class:`Deferral`, a base of
:class:`lab.logs.recorder.Recorder`): while :meth:`Deferral.defer` is on, a method decorated
:func:`deferrable` is queued as its arguments and encoded by :meth:`Deferral.write_deferred`,
which the loop calls while its frames are on the wire (in the cycle the encoding cost ~0.2 ms of a
1 kHz period).  Another thread's messages meanwhile (the F/T reader's) go to a queue of their
own: the loop writes a few of them each cycle; that thread writes them itself once more than
``OTHERS_QUEUED_MAX`` wait (the loop is not cycling: an operator's prompt), so they never pile
up.  Encoding them in the reader took the interpreter lock from the loop ~0.1 ms a sample.
"""
from __future__ import annotations

import threading
from collections import deque

#: another thread's messages queued at most (the F/T reader's: 20 ms at 1 kHz)
OTHERS_QUEUED_MAX = 20
#: another thread's messages the loop writes per write_deferred (a bounded share per cycle)
OTHERS_PER_WRITE = 4


def deferrable(encode):
    """A per-cycle message (see the module doc); the arguments are values the callers do not
    change after the call."""
    def log(self, *args, **kw):
        if self._deferred is None:
            encode(self, *args, **kw)
        elif threading.get_ident() == self._defer_thread:
            self._deferred.append((encode, args, kw))
        else:
            others = self._others
            others.append((encode, args, kw))
            if len(others) > OTHERS_QUEUED_MAX:
                self._write_queue(others, None)
    log.__name__, log.__qualname__, log.__doc__ = encode.__name__, encode.__qualname__, \
        encode.__doc__
    return log


class Deferral:
    """The queues and their writing (see the module doc)."""

    def __init__(self) -> None:
        self._deferred: deque | None = None    # (encode, args, kwargs) of the loop's thread
        self._defer_thread: int | None = None  # the thread that turned deferral on
        self._others: deque = deque()          # the same, logged by other threads meanwhile

    def defer(self, on: bool = True) -> None:
        """Queue the per-cycle messages until :meth:`write_deferred`; ``False``: write the
        queues and log at once again."""
        if on:
            if self._deferred is None:
                self._deferred = deque()
            self._defer_thread = threading.get_ident()
            return
        self.write_deferred(None)
        self._deferred = None
        self._write_queue(self._others, None)   # what another thread queued meanwhile

    def write_deferred(self, others: int | None = OTHERS_PER_WRITE) -> int:
        """Encode and write the loop's queued messages, oldest first, and up to ``others`` of
        other threads' (None: all); returns how many."""
        n = 0 if self._deferred is None else self._write_queue(self._deferred, None)
        return n + self._write_queue(self._others, others)

    def _write_queue(self, q: deque, most: int | None) -> int:
        n = 0
        while most is None or n < most:
            try:                      # another thread may take from the queue meanwhile
                fn, args, kw = q.popleft()
            except IndexError:
                break
            fn(self, *args, **kw)
            n += 1
        return n

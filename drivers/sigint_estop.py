"""Ctrl-C as an e-stop: the SIGINT handler of a drive bus (the signal plumbing only).

The first SIGINT calls ``estop()``; while ``stopped()`` is true (an e-stop is
pending, the bus is FAULTED) a SIGINT goes to the previous handler instead
(KeyboardInterrupt by default), so a second Ctrl-C still interrupts the program.
Python runs signal handlers in the main thread: install and uninstall there.
"""

from __future__ import annotations

import signal
import threading
from typing import Callable


class SigintEstop:
    """Installs and removes the handler; what an e-stop does is the caller's."""

    def __init__(self, estop: Callable[[], None], stopped: Callable[[], bool]):
        self._estop = estop
        self._stopped = stopped
        self._prev = None
        self.installed = False

    def install(self) -> None:
        if self.installed:
            return
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("install_sigint_handler() must be called from the main thread")
        self._prev = signal.signal(signal.SIGINT, self._handler)
        self.installed = True

    def uninstall(self) -> None:
        if self.installed and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._prev or signal.default_int_handler)
            self.installed = False

    def _handler(self, signum, frame) -> None:
        if self._stopped():
            prev = self._prev
            if callable(prev):
                prev(signum, frame)
            return
        self._estop()

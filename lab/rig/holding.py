"""Work the loop's thread cannot do between two cycles, done while a live, armed arm is held:
:func:`while_holding` runs it in a worker thread and keeps cycling a hold command meanwhile, so
the drives stay commanded and watched (the bus' watchdog, temperatures, the F/T's age) through
an operator's prompt or a computation of a second.  (A drive whose CAN timeout is set would
otherwise disable itself, and an unbraked arm falls; one that holds its last command would go
unwatched.)  A lock-step rig, or one not armed, just calls the work.
"""
from __future__ import annotations

import threading
from typing import Callable, TypeVar

from drivers.realtime import normal_priority

T = TypeVar("T")


def while_holding(rig, work: Callable[[], T], hold, each_cycle: Callable[[int], None] | None
                  = None) -> T:
    """``work()``'s result (or its exception), ``rig.cycle(hold)`` repeated in this thread
    while it runs if ``rig`` is live and armed; ``each_cycle(i)`` before each cycle (the
    runner's checks).  A fault of the rig meanwhile is raised here; the worker, a daemon
    thread, is left to finish on its own."""
    if not (rig.realtime and rig.armed):
        return work()
    box: dict = {}
    done = threading.Event()

    def run() -> None:
        normal_priority()        # never ahead of the loop's thread (drivers.realtime)
        try:
            box["value"] = work()
        except BaseException as exc:  # noqa: BLE001 - handed to the loop's thread
            box["error"] = exc
        finally:
            done.set()

    threading.Thread(target=run, name="while-holding", daemon=True).start()
    i = 0
    while not done.is_set():
        if each_cycle is not None:
            each_cycle(i)
        rig.cycle(hold)
        i += 1
    if "error" in box:
        raise box["error"]
    return box["value"]

"""`--live [PORT]` of `lab run`, `lab sim` and `lab mpc`: the run's recordings served to
Foxglove while it runs (lab.logs.live), on 127.0.0.1 unless $LAB_LIVE_HOST names another
address to listen on."""
from __future__ import annotations

import argparse
import math
import os
from contextlib import contextmanager

from lab.cli.args import _clip, _eprint, whole_number
from planners.schema import ConfigError

LIVE_HOST_ENV = "LAB_LIVE_HOST"
MAX_WAIT_S = 3600.0

#: argparse type of PORT: 0 (a free port, printed) … 65535
port = whole_number(0, 65535, "a TCP port; 0: a free one")


def wait_seconds(text: str) -> float:
    """argparse type of --live-wait-s: a number of seconds 0 … MAX_WAIT_S."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 <= value <= MAX_WAIT_S):
        raise argparse.ArgumentTypeError(f"{_clip(text)!r}: expected a number of seconds from "
                                         f"0 to {MAX_WAIT_S:g}")
    return value


@contextmanager
def serving(args, command: str):
    """The live view of ``args.live`` (None: none) for the body of ``lab <command>``; every
    recorder made inside mirrors to it.  A port that cannot be served is bad input (exit 2),
    raised before anything else happens."""
    wait = getattr(args, "live_wait_s", None)
    if args.live is None:
        if wait is not None:
            raise ConfigError(f"lab {command}", "--live-wait-s", "waits for a client of the "
                              "live view: give --live too")
        yield None
        return
    from lab.logs.live import DEFAULT_HOST, LiveError, LiveView
    from lab.logs.recorder import mirrored_to, standard_channels
    from lab.sim.replay3d import channels
    host = os.environ.get(LIVE_HOST_ENV) or DEFAULT_HOST
    view = LiveView(args.live, host)
    try:
        view.start()
    except LiveError as exc:
        where = "" if host == DEFAULT_HOST else f" (host from ${LIVE_HOST_ENV})"
        raise ConfigError(f"lab {command}", "--live", f"port {args.live}{where}: {exc}; "
                          "expected a free port (--live PORT; 0: any free one)") from None
    try:
        for channel in standard_channels() + channels():   # subscribable before they are used
            view.advertise(*channel)
        _eprint(f"live view: {view.url} — Foxglove: Open connection → Foxglove WebSocket "
                f"(listening on {host} only)")
        if wait:
            _eprint(f"waiting up to {wait:g} s for a Foxglove client to subscribe …")
            _eprint("client subscribed" if view.wait_for_subscriber(wait)
                    else "no client subscribed: going on")
        with mirrored_to(view):
            yield view
    finally:
        view.stop()
        s = view.stats
        _eprint(f"live view stopped: {s.queued} messages sent, {s.unwatched} unwatched, "
                f"{s.dropped} dropped (queue full), {s.errors} errors")

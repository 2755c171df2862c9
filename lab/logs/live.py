"""A live view of a run: every message the run's recorders write, served to Foxglove over its
WebSocket protocol (foxglove-sdk's server) while the arm moves — ``lab run|sim|mpc --live``.

:class:`LiveView` is the recorders' tee (:func:`lab.logs.recorder.mirrored_to`): each MCAP
channel a recorder opens becomes a channel of the server with the same topic, message
encoding, schema name, schema encoding and schema bytes (recorders opened one after another —
`lab run`'s one file per repetition — share the server's channel), and each message goes out
with its ``log_time`` as the timestamp and the file's bytes as the payload.

What the loop pays per message is bounded and small: nothing but a counter if no client is
subscribed to the channel (``unwatched``), else one append to a bounded queue (full: the
message is dropped and counted, ``dropped``); a thread of its own drains the queue into the
server, which keeps its own bounded backlog per client (foxglove-sdk drops a slow client's
oldest messages).  An exception anywhere on this path is caught, counted (``errors``) and
reported once; it never reaches the caller.

Messages a recording logs once (the URDF, the scene) are latched: a client that subscribes
later gets the last one.  :meth:`LiveView.advertise` announces channels before any recorder
opens them, so a client can subscribe before the run starts (``--live-wait-s``).

The foxglove-sdk 0.30 server speaks the subprotocol ``foxglove.sdk.v1`` (the former
``foxglove.websocket.v1`` renamed, the same messages): current Foxglove apps offer it.
"""
from __future__ import annotations

import collections
import sys
import threading
from dataclasses import dataclass
from typing import Callable

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
PERIOD_S = 0.02                  # the publisher's batch period: the live view's added latency
LATCHED = frozenset({"/robot_description", "/scene"})


class LiveError(Exception):
    """The server could not start (the port is taken, the host unknown)."""


@dataclass
class LiveStats:
    """Messages handed to the live view, by what became of them."""
    queued: int = 0          # for the server (subscribed clients)
    unwatched: int = 0       # no client subscribed to the channel
    dropped: int = 0         # the queue was full
    errors: int = 0          # an exception inside the live path


class _Channel:
    """A server channel: foxglove-sdk's ``BaseChannel`` (its ``Channel`` wrapper costs 4× more
    a message), its topic, and its latched message."""
    __slots__ = ("base", "last", "topic")

    def __init__(self, base, topic: str):
        self.base, self.topic, self.last = base, topic, None


class LiveView:
    """foxglove-sdk's WebSocket server on ``host:port`` fed by the recorders (module doc);
    ``port`` 0: a free one (:attr:`port` says which).  Use as a context manager, or
    :meth:`start` / :meth:`stop`."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, *,
                 queue_size: int = 4096, name: str = "cio-lab",
                 report: Callable[[str], None] | None = None):
        self.host, self.requested_port, self.name = host, int(port), name
        self.queue_size = int(queue_size)
        self.stats = LiveStats()
        self._report = report or (lambda text: print(text, file=sys.stderr, flush=True))
        self._reported = False
        self._channels: dict[tuple, _Channel] = {}
        self._by_id: dict[int, _Channel] = {}
        self._queue: collections.deque = collections.deque()
        self._wake = threading.Event()
        self._subscribed = threading.Event()
        self._stopping = False
        self._server = self._context = self._thread = None

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> "LiveView":
        import foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=self.name, host=self.host,
                                                 port=self.requested_port,
                                                 context=self._context, server_listener=self)
        except Exception as exc:             # noqa: BLE001 - foxglove raises RuntimeError
            raise LiveError(f"cannot serve on {self.host}:{self.requested_port}: "
                            f"{str(exc).strip()}") from None
        self._thread = threading.Thread(target=self._publish, name="live-view", daemon=True)
        self._thread.start()
        return self

    @property
    def port(self) -> int:
        return self._server.port if self._server is not None else self.requested_port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def stop(self) -> None:
        """Stop the publisher and the server (idempotent)."""
        self._stopping = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._server is not None:
            server, self._server = self._server, None
            try:
                server.stop()
            except Exception as exc:         # noqa: BLE001 - stopping must not fail an exit
                self._error(exc)

    def __enter__(self) -> "LiveView":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """True once a client has subscribed to a channel (within ``timeout_s``)."""
        return self._subscribed.wait(max(0.0, float(timeout_s)))

    # ------------------------------------------------------------------- the tee
    def advertise(self, topic: str, message_encoding: str, schema_name: str,
                  schema_encoding: str, schema_data: bytes) -> _Channel | None:
        """The server's channel of that topic and schema (made now if new)."""
        return self.channel(topic, message_encoding, schema_name, schema_encoding, schema_data)

    def channel(self, topic: str, message_encoding: str, schema_name: str,
                schema_encoding: str, schema_data: bytes) -> _Channel | None:
        key = (topic, message_encoding, schema_name, schema_encoding, bytes(schema_data))
        try:
            ch = self._channels.get(key)
            if ch is None and not self._stopping:
                import foxglove
                fox = foxglove.Channel(topic, message_encoding=message_encoding,
                                       schema=foxglove.Schema(name=schema_name,
                                                              encoding=schema_encoding,
                                                              data=bytes(schema_data)),
                                       context=self._context)
                ch = self._channels[key] = self._by_id[fox.id()] = _Channel(fox.base, topic)
            return ch
        except Exception as exc:             # noqa: BLE001 - never into the recorder
            self._error(exc)
            return None

    def message(self, channel: _Channel | None, data: bytes, t_ns: int) -> None:
        try:
            if channel is None or self._stopping:
                self.stats.unwatched += 1
                return
            if channel.topic in LATCHED:
                channel.last = (data, t_ns)
            if not channel.base.has_sinks():
                self.stats.unwatched += 1
            elif len(self._queue) >= self.queue_size:
                self.stats.dropped += 1
            else:
                self._queue.append((channel, data, t_ns))
                self.stats.queued += 1
        except Exception as exc:             # noqa: BLE001
            self._error(exc)

    # --------------------------------------------------- foxglove ServerListener
    def on_subscribe(self, client, channel) -> None:
        try:
            ch = self._by_id.get(channel.id)
            if ch is not None and ch.last is not None:      # a latched message, again
                self._queue.append((ch, *ch.last))
            self._subscribed.set()
        except Exception as exc:             # noqa: BLE001 - called from the server's thread
            self._error(exc)

    def on_unsubscribe(self, client, channel) -> None:
        return None

    # ------------------------------------------------------------------ internals
    def _publish(self) -> None:
        # one batch a period: a wake-up (and a hand-over of the GIL to and from the loop)
        # every PERIOD_S, not one a message
        queue = self._queue
        while True:
            while queue:
                ch, data, t_ns = queue.popleft()
                try:
                    ch.base.log(data, t_ns, None)
                except Exception as exc:     # noqa: BLE001
                    self._error(exc)
            if self._stopping:
                return
            self._wake.wait(PERIOD_S)

    def _error(self, exc: BaseException) -> None:
        self.stats.errors += 1
        if not self._reported:
            self._reported = True
            try:
                self._report(f"live view: {type(exc).__name__}: {exc} (the run goes on; "
                             "further errors are counted)")
            except Exception:                # noqa: BLE001
                pass

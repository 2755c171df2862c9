"""The MCAP writer's message path at a fraction of its cost (:class:`MessageSink`): the
per-cycle messages of a 1 kHz recording are most of what the recorder spends."""
from __future__ import annotations

import struct

from mcap.records import MessageIndex
from mcap.writer import Writer

__all__ = ["MessageSink"]

_MESSAGE = struct.Struct("<BQHIQQ")     # MCAP message record: opcode, length, channel, seq, times


class MessageSink:
    """``Writer.add_message`` at a fraction of its cost: the message record packed with one
    ``struct`` call into the open chunk, chunk and file statistics kept as the writer keeps
    them.  It relies on the mcap 1.x writer's internals (checked here); without them every
    message goes through the public call."""

    def __init__(self, writer: Writer):
        self.w = writer
        cb = getattr(writer, "_Writer__chunk_builder", None)
        self.fast = (cb is not None and hasattr(getattr(cb, "record_writer", None), "_buffer")
                     and hasattr(cb, "message_indices")
                     and hasattr(getattr(writer, "_Writer__statistics", None),
                                 "channel_message_counts"))

    def add(self, ch: int, t: int, data: bytes, seq: int) -> None:
        w = self.w
        if not self.fast:
            w.add_message(ch, log_time=t, data=data, publish_time=t, sequence=seq)
            return
        cb, st = w._Writer__chunk_builder, w._Writer__statistics
        buf = cb.record_writer._buffer
        index = cb.message_indices.get(ch)
        if index is None:
            index = cb.message_indices[ch] = MessageIndex(channel_id=ch, records=[])
        index.records.append((t, buf.tell()))
        buf.write(_MESSAGE.pack(0x05, 22 + len(data), ch, seq, t, t))
        buf.write(data)
        if cb.num_messages == 0 or t < cb.message_start_time:
            cb.message_start_time = t
        if t > cb.message_end_time:
            cb.message_end_time = t
        cb.num_messages += 1
        if st.message_count == 0 or t < st.message_start_time:
            st.message_start_time = t
        if t > st.message_end_time:
            st.message_end_time = t
        st.channel_message_counts[ch] += 1
        st.message_count += 1

"""Many messages into an mcap ``Writer`` at once: the bytes ``Writer.add_message`` gives, at a fraction of its cost.

mcap's Python writer spends ~4.5 us on a message (a dataclass built, seven calls to pack its record, the
chunk's index and the file's statistics updated field by field): a 20 s lockstep flight at 1 kHz has
60,000 messages, 0.27 s of them, more than the flight itself takes (heli_hil.log_beside's child then sets
the flight's pace, and ``write_mcap`` after a flight costs compare and sweep runs as much).  None of the
packages this project builds on writes MCAP faster, and mcap's writer has no call for many messages, so
``MessageBatch.add`` does for a list of messages what ``add_message`` does for each, on the writer's own
state: the same message records appended to the same chunk, the chunk closed after the same message (by the
writer's own method), the same message-index entries, the same statistics.  The file is the same to the byte
(tests/test_mcap_batch.py holds it to ``add_message``'s, over chunk boundaries).

That state is the writer's private attributes, so ``MessageBatch.of`` takes a writer only from an mcap
release whose ``add_message``, chunk builder, record builder and ``Message`` record were read line for line
against those this was written for (``CHECKED``: 1.4 to 1.6; 1.1 to 1.3 write the same bytes in a
review's random trials but their code differs in form, and is not taken), and only with those attributes
there; otherwise it says why and the caller adds the messages one by one.  summary.json's
``mcap_batch_note`` is ``unsupported()``: the release decides it (a writer of a CHECKED release has those
attributes; the flight does not import mcap's writer to look).
"""
from __future__ import annotations

import io
import struct

#: mcap releases (major.minor) whose add_message path this reproduces, read line for line
CHECKED = ("1.4", "1.5", "1.6")

#: a Message record's head: opcode, record length, channel id, sequence, log time, publish time
_HEAD = struct.Struct("<BQHIQQ")
_OPCODE_MESSAGE = 0x05
_HEAD_FIELDS = _HEAD.size - 9   # the record length counts the fields after opcode and length, and the data


def unsupported() -> str | None:
    """Why this mcap's writer takes no batch (its release not one of CHECKED), or None when it does."""
    try:
        import mcap
        version = getattr(mcap, "__version__", "unknown")
    except ImportError:
        return "mcap is not installed"
    if ".".join(version.split(".")[:2]) not in CHECKED:
        return f"mcap {version} is not a release heli_hil.mcap_batch was checked against ({', '.join(CHECKED)})"
    return None


class MessageBatch:
    """``add(messages)``: each ``(channel_id, time_ns, sequence, data)`` in order, as ``add_message(channel_id,
    log_time=time_ns, publish_time=time_ns, sequence=sequence, data=data)`` on ``writer`` would add it."""

    def __init__(self, chunk_builder, statistics, chunk_size: int, finalize_chunk) -> None:
        from mcap.records import MessageIndex
        self._cb, self._st, self._size, self._finalize = chunk_builder, statistics, chunk_size, finalize_chunk
        self._index = MessageIndex

    @classmethod
    def of(cls, writer) -> "MessageBatch | str":
        """The batch of ``writer`` (a chunked mcap ``Writer``), or why it takes none (the caller then adds
        messages one by one)."""
        why = unsupported()
        if why is not None:
            return why
        try:
            cb = writer._Writer__chunk_builder
            st = writer._Writer__statistics
            size = writer._Writer__chunk_size
            finalize = writer._Writer__finalize_chunk
            if cb is None:
                return "an unchunked mcap writer"
            for name in ("message_indices", "num_messages", "message_start_time", "message_end_time"):
                getattr(cb, name)
            for name in ("message_count", "message_start_time", "message_end_time", "channel_message_counts"):
                getattr(st, name)
            if not isinstance(cb.record_writer._buffer, io.BytesIO) or not isinstance(size, int):
                return "an mcap writer whose chunk is not the one heli_hil.mcap_batch knows"
        except AttributeError as exc:
            return f"an mcap writer without what heli_hil.mcap_batch takes ({exc})"
        return cls(cb, st, size, finalize)

    def add(self, messages) -> None:
        cb, size, pack = self._cb, self._size, _HEAD.pack
        counts = self._st.channel_message_counts
        buf = cb.record_writer._buffer
        pos = buf.tell()
        n, c_start, c_end, indices = cb.num_messages, cb.message_start_time, cb.message_end_time, cb.message_indices
        n0 = n
        parts: list[bytes] = []
        for ch, ns, seq, data in messages:
            counts[ch] += 1   # Writer.add_message's count by channel (its times and total: _close, from the chunk's)
            # ChunkBuilder.add_message: the chunk's times, its index entry (the record's offset), the record
            if n == 0:
                c_start = ns
            elif ns < c_start:
                c_start = ns
            if ns > c_end:
                c_end = ns
            index = indices.get(ch)
            if index is None:
                index = indices[ch] = self._index(channel_id=ch, records=[])
            index.records.append((ns, pos))
            n += 1
            parts.append(pack(_OPCODE_MESSAGE, _HEAD_FIELDS + len(data), ch, seq, ns, ns))
            parts.append(data)
            pos += _HEAD.size + len(data)
            if pos > size:   # Writer.__maybe_finalize_chunk, after this message
                buf.write(b"".join(parts))
                parts.clear()
                self._close(n, n0, c_start, c_end)
                self._finalize()
                buf = cb.record_writer._buffer   # a new chunk: the builder's buffer, index and times anew
                pos = buf.tell()
                n = n0 = cb.num_messages
                c_start, c_end, indices = cb.message_start_time, cb.message_end_time, cb.message_indices
        buf.write(b"".join(parts))
        self._close(n, n0, c_start, c_end)

    def _close(self, n: int, n0: int, c_start: int, c_end: int) -> None:
        """The chunk's count and times into its builder, and the file's statistics from them: ``n - n0``
        messages added to a chunk of ``n0``, all of its messages within [c_start, c_end].  add_message keeps
        the file's first and last time message by message; the chunk's earlier messages are in those already,
        so the file's times taken with the chunk's are the same."""
        cb, st = self._cb, self._st
        cb.num_messages, cb.message_start_time, cb.message_end_time = n, c_start, c_end
        if n > n0:
            st.message_start_time = c_start if st.message_count == 0 else min(st.message_start_time, c_start)
            st.message_end_time = max(st.message_end_time, c_end)
            st.message_count += n - n0

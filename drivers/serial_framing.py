"""The rig protocol over a byte stream: COBS frames with a CRC-16 inside.

A frame on the wire is ``COBS(id_lo id_hi len payload crc_lo crc_hi) 0x00``:
the 11-bit frame ID and payload of the CAN protocol (``protocol.FRAME_LENGTHS``),
a CRC-16/XMODEM (``binascii.crc_hqx``, init 0) over ``id, len, payload``, COBS
so that 0x00 only ever delimits frames, and the delimiter.  A receiver that
starts mid-stream, or sees garbage, resynchronises on the next 0x00.

Why these: COBS costs one byte of overhead and gives an unambiguous delimiter
(SLIP needs escapes and has no CRC); the ``cobs`` C extension and
``binascii.crc_hqx`` cost 0.04-0.05 us a frame, where a pure-Python CRC costs
10-50 us.  An 8-byte payload makes a 15-byte wire frame.
"""
from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

from cobs import cobs

from . import protocol

DELIMITER = b"\x00"
_HEADER = struct.Struct("<HB")
_CRC = struct.Struct("<H")
#: longest decoded frame: header (3) + payload (8) + crc (2)
MAX_DECODED = _HEADER.size + protocol.MAX_PAYLOAD + _CRC.size
#: longest encoded frame without its delimiter (COBS adds one byte per 254)
MAX_ENCODED = MAX_DECODED + 1


def encode_frame(frame_id: int, payload: bytes) -> bytes:
    """One wire frame, delimiter included."""
    body = _HEADER.pack(frame_id, len(payload)) + payload
    return cobs.encode(body + _CRC.pack(binascii.crc_hqx(body, 0))) + DELIMITER


@dataclass
class FramingStats:
    frames: int = 0            # frames decoded and passed on
    rejected_frames: int = 0   # delimited chunks that were not a valid known frame
    rejected_bytes: int = 0    # bytes of those chunks (and of an oversize run)
    truncated: int = 0         # of rejected: too short for header + crc
    corrupted: int = 0         # of rejected: bad COBS or bad CRC
    oversize: int = 0          # of rejected: longer than any valid frame
    unknown: int = 0           # of rejected: well-formed but not a protocol frame / wrong length


class FrameDecoder:
    """Incremental decoder: feed it bytes as they arrive, in any split.

    ``feed`` returns the complete, valid frames as ``(frame_id, payload)``;
    everything else is counted in ``stats`` and dropped.  It never raises on
    input, and holds at most one partial frame (``MAX_ENCODED`` bytes) so that
    a stream of garbage cannot grow its buffer.
    """

    def __init__(self, known=protocol.is_known) -> None:
        """``known(frame_id, length)``: which well-formed frames are passed on (the rig protocol's by
        default; the processor-in-the-loop plant link passes its own two, firmware_sim.plant_link)."""
        self._known = known
        self._buf = bytearray()
        self._overflow = False     # inside an oversize run: discard until the next delimiter
        self.stats = FramingStats()

    @property
    def buffered(self) -> int:
        """Bytes of the partial frame held (at most ``MAX_ENCODED``)."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        out: list = []
        self._feed(data, out, None)
        return out

    def feed_into(self, data: bytes, out, stamp: float) -> None:
        """As ``feed``, appending ``(frame_id, payload, stamp)`` to ``out`` (a list or deque): one
        tuple a frame, for a reader that keeps arrival times (drivers.transport)."""
        self._feed(data, out, stamp)

    def _feed(self, data: bytes, out, stamp) -> None:
        start = 0
        n = len(data)
        while start < n:
            end = data.find(0, start)
            if end < 0:
                self._append(data[start:])
                break
            if self._buf or self._overflow:
                self._append(data[start:end])
                self._end_of_frame(out, stamp)
            elif end > start:   # a whole frame inside this read: decoded from it, not copied through the buffer
                self._frame(data[start:end], out, stamp)
            start = end + 1

    def _append(self, chunk: bytes) -> None:
        if self._overflow:
            self.stats.rejected_bytes += len(chunk)
            return
        self._buf += chunk
        if len(self._buf) > MAX_ENCODED:
            self.stats.rejected_bytes += len(self._buf)
            self._buf.clear()
            self._overflow = True

    def _end_of_frame(self, out, stamp) -> None:
        if self._overflow:
            self._overflow = False
            self.stats.rejected_frames += 1
            self.stats.oversize += 1
            return
        raw = bytes(self._buf)
        self._buf.clear()
        if raw:   # else back-to-back delimiters: an idle line, not a frame
            self._frame(raw, out, stamp)

    def _frame(self, raw: bytes, out, stamp) -> None:
        st = self.stats
        if len(raw) > MAX_ENCODED:
            st.rejected_bytes += len(raw)
            st.rejected_frames += 1
            st.oversize += 1
            return
        try:
            body = cobs.decode(raw)
        except cobs.DecodeError:
            self._reject(len(raw))
            st.corrupted += 1
            return
        if len(body) < _HEADER.size + _CRC.size:
            self._reject(len(raw))
            st.truncated += 1
            return
        payload_end = len(body) - _CRC.size
        if _CRC.unpack_from(body, payload_end)[0] != binascii.crc_hqx(body[:payload_end], 0):
            self._reject(len(raw))
            st.corrupted += 1
            return
        frame_id, length = _HEADER.unpack_from(body, 0)
        payload = body[_HEADER.size:payload_end]
        if length != len(payload):
            self._reject(len(raw))
            st.truncated += 1
            return
        if not self._known(frame_id, length):
            self._reject(len(raw))
            st.unknown += 1
            return
        st.frames += 1
        out.append((frame_id, payload) if stamp is None else (frame_id, payload, stamp))

    def _reject(self, nbytes: int) -> None:
        self.stats.rejected_frames += 1
        self.stats.rejected_bytes += nbytes

"""The device side of SLCAN (LAWICEL ASCII over a serial line): what a USB-CAN adapter does.

``heli-rig --slcan`` uses it to stand behind a pty as the adapter a host opens
with python-can's ``slcan`` interface (``can:slcan:/dev/pts/N``), so the host's
real slcan code path runs against the virtual rig.  Frames the host transmits
(``tIIIL<hex>\\r``) come out of ``recv`` as protocol frames; frames the rig
sends go out as ``t`` lines.  Commands (``S``, ``s``, ``O``, ``L``, ``C``,
``V``, ``N``, ``F``, ``Z``) are answered as an adapter answers them (``\\r``
ok, ``\\a`` error).  Classic 11-bit data frames only: extended, remote and FD
frames, and lines that do not parse, are answered ``\\a`` and counted as
rejected.  No ``z`` transmit acknowledgements (many adapters send none, and
python-can ignores them).
"""
from __future__ import annotations

import select
import time
from typing import Optional

from . import protocol
from .transport import Frame, Transport, TransportError, TransportStats

_OK, _ERR = b"\r", b"\a"
_HEX = frozenset(b"0123456789abcdefABCDEF")
MAX_LINE = 64  # the longest valid line is 'T' + 8 + 1 + 16 = 26 characters


class SlcanDeviceTransport(Transport):
    """An SLCAN adapter emulation over a byte port (read/write/in_waiting/fileno, e.g. drivers.PtyPort)."""

    def __init__(self, port, spec: str = "slcan-device") -> None:
        self.port = port
        self.spec = spec
        self.stats = TransportStats()
        self.channel_open = False
        self._buf = bytearray()
        self._pending: list[tuple[int, bytes, float]] = []   # with the time of the read that brought them
        self._t_read = 0.0
        self._answers = bytearray()
        try:
            self._fd = port.fileno()
        except Exception:
            self._fd = None

    # -- the adapter's command interpreter ------------------------------------------------
    def _line(self, line: bytes) -> None:
        if not line:
            self._answers += _OK
            return
        c = line[:1]
        if c == b"t":
            frame = self._data_frame(line)
            if frame is None:
                self.stats.rejected += 1
                self._answers += _ERR
            elif self.channel_open:
                self._pending.append((frame[0], frame[1], self._t_read))
            return
        if c in (b"O", b"L") and len(line) == 1:
            self.channel_open = True
        elif c == b"C" and len(line) == 1:
            self.channel_open = False
        elif c == b"S" and len(line) == 2 and line[1:2] in b"012345678":
            pass
        elif c == b"s" and len(line) == 5:
            pass
        elif line == b"V":
            self._answers += b"V1013"
        elif line == b"N":
            self._answers += b"NHELI"
        elif line == b"F":
            self._answers += b"F00"
        elif c == b"Z" and len(line) == 2:
            pass
        else:
            self.stats.rejected += 1
            self._answers += _ERR
            return
        self._answers += _OK

    @staticmethod
    def _data_frame(line: bytes) -> Optional[tuple[int, bytes]]:
        if len(line) < 5 or not all(c in _HEX for c in line[1:4]) or not all(c in _HEX for c in line[5:]):
            return None   # int() and bytes.fromhex() would accept '_' and spaces: an adapter does not
        try:
            can_id = int(line[1:4], 16)
            dlc = int(line[4:5])
            if not 0 <= dlc <= 8 or len(line) != 5 + 2 * dlc:
                return None
            data = bytes.fromhex(line[5:].decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            return None
        if not protocol.is_known(can_id, dlc):
            return None
        return can_id, data

    def _read(self) -> None:
        try:
            n = self.port.in_waiting
            data = self.port.read(n) if n else b""
        except Exception as exc:
            raise TransportError(f"{self.spec}: read failed: {exc}") from exc
        if not data:
            return
        self._t_read = time.monotonic()   # the frames' arrival (an upper bound: a tty keeps no times)
        buf = self._buf
        buf += data
        while True:
            i = buf.find(b"\r")
            if i < 0:
                break
            line = bytes(buf[:i]).strip(b"\n")
            del buf[:i + 1]
            self._line(line)
        if len(buf) > MAX_LINE:   # garbage with no terminator: drop it, never grow
            self.stats.rejected += 1
            buf.clear()
        if self._answers:
            self._write(bytes(self._answers))
            self._answers.clear()

    def _write(self, data: bytes) -> None:
        try:
            self.port.write(data)
        except Exception as exc:
            raise TransportError(f"{self.spec}: write failed: {exc}") from exc

    # -- Transport ---------------------------------------------------------------------------
    def send(self, frame_id: int, payload: bytes) -> None:
        """A frame on the (virtual) CAN bus reaches the host as a ``t`` line, while the channel is open."""
        if not self.channel_open:
            return
        self._write(b"t%03X%d%s\r" % (frame_id, len(payload), payload.hex().upper().encode()))
        self.stats.tx += 1

    def recv(self, timeout: float = 0.0) -> Optional[Frame]:
        if not self._pending:
            self._read()
            if not self._pending and timeout > 0:
                deadline = time.monotonic() + timeout
                while not self._pending:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    if self._fd is not None:
                        select.select((self._fd,), (), (), left)
                    else:
                        time.sleep(min(0.0005, left))
                    self._read()
            if not self._pending:
                return None
        self.stats.rx += 1
        return self._pending.pop(0)

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:
            pass

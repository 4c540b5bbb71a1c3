"""Echo peer of the transport round-trip benchmark (``heli_hil.bench.transports``); bench-only.

Run as ``python -m heli_hil.bench._echo SPEC`` in a second process:

- ``SPEC`` a bus spec (``serial:/dev/pts/N``, ``can:remote:ws://127.0.0.1:PORT/`` ...):
  opened with the project's ``open_transport``; every MotorCommand received is
  answered at once with an Encoders frame carrying the same 8 bytes (a reply ID
  of the rig's, so that a bench that saw its own frame could never take it for
  the answer).
- ``SPEC`` = ``slcan-adapter``: a minimal SLCAN (LAWICEL ASCII) adapter emulation
  on a new pty, for python-can's ``slcan`` interface to open ``can:slcan:<slave>``.
  It answers ``\\r`` to O / L / C / S0-S8 / sNNNN, fixed strings to V / N / F,
  BELL to anything else, and echoes each ``tIIIL<hex>`` 11-bit data frame back
  as a ``t200L<hex>`` line (no ``z`` acknowledgement, no remote, extended or FD
  frames).  This is only what the benchmark needs, not an adapter emulation
  for heli-rig.

Prints ``READY <slave path or spec>`` once listening, then echoes until killed,
until the line hangs up, or until its parent process is gone.
"""
from __future__ import annotations

import os
import select
import sys

from drivers import protocol

REPLY_ID = protocol.ENCODERS


def _parent_gone(ppid: int) -> bool:
    return os.getppid() != ppid


def echo_transport(spec: str) -> int:
    from drivers.transport import TransportError, open_transport

    ppid = os.getppid()
    tr = open_transport(spec)
    try:
        print(f"READY {spec}", flush=True)
        recv, send = tr.recv, tr.send
        while True:
            try:
                f = recv(0.2)
            except TransportError:
                return 0  # the bench closed its end
            if f is None:
                if _parent_gone(ppid):
                    return 0
                continue
            if f[0] == protocol.MOTOR_COMMAND:
                send(REPLY_ID, f[1])
    finally:
        tr.close()


def _slcan_answer(line: bytes) -> bytes:
    """The adapter's answer to one command line (without its ``\\r``)."""
    if not line:
        return b"\r"
    c = line[:1]
    if c == b"t":
        try:
            dlc = int(line[4:5])
            if not 0 <= dlc <= 8 or len(line) != 5 + 2 * dlc:
                return b"\a"
            int(line[1:4], 16)
            bytes.fromhex(line[5:].decode())
        except ValueError:
            return b"\a"
        return b"t%03X%d" % (REPLY_ID, dlc) + line[5:].upper() + b"\r"
    if c in b"OLC" and len(line) == 1:
        return b"\r"
    if c == b"S" and len(line) == 2 and line[1:2] in b"012345678":
        return b"\r"
    if c == b"s" and len(line) == 5:
        return b"\r"
    if line == b"V":
        return b"V1013\r"
    if line == b"N":
        return b"NBNCH\r"
    if line == b"F":
        return b"F00\r"
    return b"\a"


def slcan_adapter() -> int:
    from drivers.transport import PtyPort

    ppid = os.getppid()
    port = PtyPort()
    try:
        fd = port.fileno()
        print(f"READY {port.slave_path}", flush=True)
        buf = b""
        poll = select.poll()
        poll.register(fd, select.POLLIN)
        while True:
            if not poll.poll(200):
                if _parent_gone(ppid):
                    return 0
                continue
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                continue
            except OSError:
                return 0
            buf += data
            out = []
            while b"\r" in buf:
                line, _, buf = buf.partition(b"\r")
                out.append(_slcan_answer(line.strip(b"\n")))
            if len(buf) > 256:
                buf = b""  # garbage with no terminator
            if out:
                port.write(b"".join(out))
    finally:
        port.close()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m heli_hil.bench._echo SPEC|slcan-adapter", file=sys.stderr)
        return 2
    try:
        if argv[0] == "slcan-adapter":
            return slcan_adapter()
        return echo_transport(argv[0])
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    raise SystemExit(main())

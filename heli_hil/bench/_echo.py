"""Echo peer of the transport round-trip benchmark (``heli_hil.bench.transports``); bench-only.

Run as ``python -m heli_hil.bench._echo SPEC`` in a second process:

- ``SPEC`` a bus spec (``serial:/dev/pts/N``, ``can:remote:ws://127.0.0.1:PORT/`` ...):
  opened with the project's ``open_transport``; every MotorCommand received is
  answered at once with an Encoders frame carrying the same 8 bytes (a reply ID
  of the rig's, so that a bench that saw its own frame could never take it for
  the answer).
- ``SPEC`` = ``slcan-adapter``: the SLCAN (LAWICEL) adapter emulation heli-rig
  uses (``drivers.slcan_device``) on a new pty, for python-can's ``slcan``
  interface to open ``can:slcan:<slave>``.

Prints ``READY <slave path or spec>`` once listening, then echoes until killed,
until the line hangs up, or until its parent process is gone.
"""
from __future__ import annotations

import os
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


def slcan_adapter() -> int:
    """The rig's own SLCAN adapter emulation (drivers.slcan_device) on a new pty, echoing."""
    from drivers.slcan_device import SlcanDeviceTransport
    from drivers.transport import PtyPort, TransportError

    ppid = os.getppid()
    port = PtyPort()
    tr = SlcanDeviceTransport(port)
    try:
        print(f"READY {port.slave_path}", flush=True)
        while True:
            try:
                f = tr.recv(0.2)
            except TransportError:
                return 0
            if f is None:
                if _parent_gone(ppid):
                    return 0
                continue
            if f[0] == protocol.MOTOR_COMMAND:
                tr.send(REPLY_ID, f[1])
    finally:
        tr.close()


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

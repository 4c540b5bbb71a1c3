"""Transports: one small interface, interchangeable backends (python-can, pyserial).

A transport carries protocol frames ``(frame_id, payload)``; it knows nothing of
what they mean.  ``recv`` returns one frame or ``None`` once ``timeout`` has
passed; ``recv(0)`` never blocks, so a loop drains with ``while recv(0)``.
Frames that are not protocol frames (unknown ID, wrong length, bad serial
framing) are counted in ``stats.rejected`` and never returned.
"""
from __future__ import annotations

import os
import select
import time
from dataclasses import dataclass
from typing import Callable, Optional

from . import protocol
from .busspec import BusSpec, BusSpecError, parse_bus_spec
from .serial_framing import FrameDecoder, encode_frame

Frame = tuple[int, bytes, float]  # (frame_id, payload, receive time on time.monotonic)


@dataclass
class TransportStats:
    rx: int = 0        # protocol frames received and returned
    tx: int = 0        # frames sent
    rejected: int = 0  # frames received and dropped as not understood
    tx_errors: int = 0 # sends the backend refused (buffer full, bus off)


class TransportError(OSError):
    """The bus cannot be opened or has failed (cable out, adapter gone)."""


class Transport:
    """The interface every backend implements."""

    stats: TransportStats
    spec: str

    def send(self, frame_id: int, payload: bytes) -> None:
        raise NotImplementedError

    def recv(self, timeout: float = 0.0) -> Optional[Frame]:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class CanTransport(Transport):
    """Protocol frames over any python-can bus (classic CAN, 11-bit IDs).

    ``listeners`` are python-can ``Listener``s (e.g. ``can.Logger``) given every
    frame sent and received, so that raw traffic is logged in python-can's own
    formats.
    """

    def __init__(self, bus, spec: str = "", listeners: tuple = ()) -> None:
        import can  # imported here so serial-only users never pay for it

        self._can = can
        self.bus = bus
        self.spec = spec
        self.stats = TransportStats()
        self._listeners = tuple(listeners)
        self._monotonic = time.monotonic

    def send(self, frame_id: int, payload: bytes) -> None:
        msg = self._can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False,
                                timestamp=time.time())
        try:
            self.bus.send(msg, timeout=0.005)
        except self._can.CanError:
            self.stats.tx_errors += 1
            return
        self.stats.tx += 1
        for lst in self._listeners:
            lst.on_message_received(msg)

    def recv(self, timeout: float = 0.0) -> Optional[Frame]:
        deadline = None
        while True:
            try:
                msg = self.bus.recv(timeout)
            except self._can.CanError as exc:
                raise TransportError(f"{self.spec}: receive failed: {exc}") from exc
            if msg is None:
                return None
            for lst in self._listeners:
                lst.on_message_received(msg)
            if (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                    or not protocol.is_known(msg.arbitration_id, msg.dlc)):
                self.stats.rejected += 1
                # keep waiting for a real frame, but never past the caller's timeout
                if timeout <= 0:
                    continue
                if deadline is None:
                    deadline = self._monotonic() + timeout
                timeout = max(0.0, deadline - self._monotonic())
                continue
            self.stats.rx += 1
            return msg.arbitration_id, bytes(msg.data), self._monotonic()

    def close(self) -> None:
        for lst in self._listeners:
            try:
                lst.stop()
            except Exception:
                pass
        self.bus.shutdown()


class SerialTransport(Transport):
    """Protocol frames over any pyserial port or URL, in the COBS framing."""

    def __init__(self, port, spec: str = "") -> None:
        self.port = port
        self.spec = spec
        self.stats = TransportStats()
        self.decoder = FrameDecoder()
        self._pending: list[tuple[int, bytes]] = []
        self._monotonic = time.monotonic
        try:
            self._fd = port.fileno()
        except Exception:
            self._fd = None  # loop://, socket:// ... have no usable fd here

    def send(self, frame_id: int, payload: bytes) -> None:
        try:
            self.port.write(encode_frame(frame_id, payload))
        except Exception as exc:  # pyserial raises SerialException / OSError / SerialTimeoutException
            raise TransportError(f"{self.spec}: write failed: {exc}") from exc
        self.stats.tx += 1

    def _read_available(self, timeout: float) -> None:
        port = self.port
        try:
            if self._fd is not None:
                if timeout > 0 and not port.in_waiting:
                    select.select((self._fd,), (), (), timeout)
                n = port.in_waiting
                data = os.read(self._fd, max(n, 1) if n else 0) if n else b""
            else:
                n = port.in_waiting
                if not n and timeout > 0:
                    port.timeout = timeout
                    data = port.read(1)
                    n = port.in_waiting
                    if n:
                        data += port.read(n)
                else:
                    data = port.read(n) if n else b""
        except Exception as exc:
            raise TransportError(f"{self.spec}: read failed: {exc}") from exc
        if data:
            before = self.decoder.stats.rejected_frames
            self._pending.extend(self.decoder.feed(data))
            self.stats.rejected += self.decoder.stats.rejected_frames - before

    def recv(self, timeout: float = 0.0) -> Optional[Frame]:
        if not self._pending:
            self._read_available(0.0)
            if not self._pending and timeout > 0:
                deadline = self._monotonic() + timeout
                while not self._pending:
                    left = deadline - self._monotonic()
                    if left <= 0:
                        break
                    self._read_available(left)
            if not self._pending:
                return None
        frame_id, payload = self._pending.pop(0)
        self.stats.rx += 1
        return frame_id, payload, self._monotonic()

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:
            pass


def open_can_bus(interface: str, channel: str, **kwargs):
    """A python-can bus of exactly this interface and channel.

    The bus class is instantiated directly instead of through ``can.Bus`` because
    ``can.Bus`` merges ``CAN_*`` environment variables and ``~/.canrc`` into any
    keyword not given here: a developer's settings must not leak into a lab run
    or a test.
    """
    import can
    from can.interface import _get_class_for_interface

    if interface == "slcan":
        kwargs.setdefault("sleep_after_open", 0)  # python-can waits 2 s by default (Arduino reset)
    if interface == "virtual":
        kwargs.setdefault("receive_own_messages", False)
    try:
        cls = _get_class_for_interface(interface)
    except NotImplementedError:
        raise BusSpecError(f"python-can has no interface {interface!r}") from None
    except can.CanInterfaceNotImplementedError as exc:
        raise TransportError(str(exc)) from exc
    try:
        return cls(channel=channel, **kwargs)
    except (can.CanError, OSError, ValueError) as exc:
        raise TransportError(f"can:{interface}:{channel}: cannot open: {exc}") from exc


def open_serial_port(port: str, baudrate: int):
    """A pyserial port or URL in non-blocking raw mode."""
    import serial

    try:
        return serial.serial_for_url(port, baudrate=baudrate, timeout=0, write_timeout=0.05)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise TransportError(f"serial:{port}: cannot open: {exc}") from exc


def open_transport(spec: str | BusSpec, can_listeners: tuple = (), **can_kwargs) -> Transport:
    """Open the transport a bus spec names (not ``sim``: the embedded rig is the host's business)."""
    bs = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    if bs.kind == "can":
        return CanTransport(open_can_bus(bs.interface, bs.channel, **can_kwargs), bs.text, can_listeners)
    if bs.kind == "serial":
        return SerialTransport(open_serial_port(bs.channel, bs.baudrate), bs.text)
    raise BusSpecError(f"bus spec {bs.text!r} names the embedded rig, not a transport")

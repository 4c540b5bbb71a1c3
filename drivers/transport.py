"""Transports: one small interface, interchangeable backends (python-can, pyserial).

A transport carries protocol frames ``(frame_id, payload)``; it knows nothing of
what they mean.  ``recv`` returns one frame or ``None`` once ``timeout`` has
passed; ``recv(0)`` never blocks, so a loop drains with ``while recv(0)``.
Frames that are not protocol frames (unknown ID, wrong length, bad serial
framing) are counted in ``stats.rejected`` and never returned.

Every frame carries its arrival time on ``time.monotonic`` (the third element of
a ``Frame``), not the time it was taken off the queue, so that what waited in a
buffer is counted in a latency:

- CAN: python-can's ``msg.timestamp``.  Most interfaces stamp on ``time.time``'s
  clock (SocketCAN: the kernel's receive time, SO_TIMESTAMP; ``virtual``,
  ``slcan`` and python-can-remote: the wall clock when the frame was received,
  for the remote hub when *the hub* relayed it).  It is moved onto
  ``time.monotonic`` with the offset between the two clocks read at that
  ``recv`` (two clock reads, ~0.1 us; an NTP slew changes the offset by
  microseconds an hour).  A stamp that cannot be on that clock (missing, in the
  future by more than 1 ms, or older than ``MAX_STAMP_AGE_S``: a hardware
  timestamp on a device's own clock, a wall clock that was stepped) is replaced
  by the receive time and counted in ``stats.stamp_fallbacks``.
- Serial (and the SLCAN device side): the time of the ``read`` that brought the
  frame's last byte in.  A tty keeps no arrival times, so this is an upper bound:
  bytes that sat in the kernel's buffer before the read are not counted.  A reader
  that reads once a tick (the host) stamps a frame up to a tick late.
"""
from __future__ import annotations

import errno
import os
import select
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Optional

from . import protocol
from serial import SerialTimeoutException

from .busspec import BusSpec, BusSpecError, parse_bus_spec
from .serial_framing import FrameDecoder, encode_frame

_HANGUP = select.POLLHUP | select.POLLERR | select.POLLNVAL

Frame = tuple[int, bytes, float]  # (frame_id, payload, arrival time on time.monotonic)

#: s: a CAN frame's own timestamp older than this (or in the future) is taken to be on another clock
MAX_STAMP_AGE_S = 2.0


@dataclass
class TransportStats:
    rx: int = 0        # protocol frames received and returned
    tx: int = 0        # frames sent
    rejected: int = 0  # frames received and dropped as not understood
    tx_errors: int = 0 # sends the backend refused (buffer full, bus off)
    stamp_fallbacks: int = 0  # frames whose own timestamp was unusable: stamped at the receive instead


class TransportError(OSError):
    """The bus cannot be opened or has failed (cable out, adapter gone)."""


class Transport:
    """The interface every backend implements.

    A backend that can also block until a frame is readable has ``wait(timeout) -> bool`` (True when
    one can be read, False once ``timeout`` s have passed; what it read stays for the next ``recv``,
    with its arrival time): for a loop that starts its tick on an arrival (heli_hil.loop's sample
    trigger).  One that cannot (the embedded rig, stepped by the loop's own clock) has none.
    """

    stats: TransportStats
    spec: str
    #: False for a backend that never hands back a frame this end sent (the embedded rig): its users need no
    #: memory of what they sent to tell an echo of their own from another node's frame
    echoes_own_frames = True

    def send(self, frame_id: int, payload: bytes) -> None:
        raise NotImplementedError

    def recv(self, timeout: float = 0.0) -> Optional[Frame]:
        raise NotImplementedError

    def send_frames(self, frames) -> None:
        """Send ``(frame_id, payload)`` pairs in order; a backend that can puts them in one write."""
        for frame_id, payload in frames:
            self.send(frame_id, payload)

    def recv_some(self, max_frames: int) -> list:
        """The frames already there, up to ``max_frames``, never blocking; a backend that can reads once."""
        out = []
        recv = self.recv
        for _ in range(max_frames):
            fr = recv(0.0)
            if fr is None:
                break
            out.append(fr)
        return out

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

    #: rejected frames ``recv`` drains past its deadline before giving up: a flood of
    #: foreign traffic must not hold the loop, yet ``while recv(0)`` must still reach
    #: the protocol frames queued behind a few of them.
    MAX_DRAIN_REJECTS = 256

    def __init__(self, bus, spec: str = "", listeners: tuple = ()) -> None:
        import can  # imported here so serial-only users never pay for it

        self._can = can
        self.bus = bus
        self.spec = spec
        self.stats = TransportStats()
        self._listeners = tuple(listeners)
        self._monotonic = time.monotonic
        self._held: deque = deque()   # frames ``wait`` received, for the next recv

    def add_listeners(self, listeners: tuple) -> None:
        """More listeners, from now on: a log file made once the bus is open, so that a bus that cannot
        be opened leaves no file."""
        self._listeners += tuple(listeners)

    def wait(self, timeout: float) -> bool:
        """python-can has no readiness test common to every interface: receive (python-can's own
        timed wait), and hold the frame for the next ``recv``."""
        if self._held:
            return True
        fr = self._receive(timeout, drain_late=False)   # a tick's deadline: no draining past it
        if fr is None:
            return False
        self._held.append(fr)
        return True

    def send(self, frame_id: int, payload: bytes) -> None:
        """Send one frame; a full queue or bus-off is counted in ``tx_errors``, a dead link raises TransportError."""
        msg = self._can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False,
                                timestamp=time.time())
        try:
            self.bus.send(msg, timeout=0.005)
        except self._can.CanError:
            self.stats.tx_errors += 1
            return
        except Exception as exc:  # e.g. python-can-remote's WebsocketClosed, BrokenPipeError
            raise TransportError(f"{self.spec}: send failed: {type(exc).__name__}: {exc}") from exc
        self.stats.tx += 1
        for lst in self._listeners:
            lst.on_message_received(msg)

    def recv(self, timeout: Optional[float] = 0.0) -> Optional[Frame]:
        """One protocol frame, or None once ``timeout`` s have passed (``None`` waits for ever).

        The deadline is fixed on entry, so rejected frames and a backend that
        returns None early (python-can-remote does on non-frame events) never
        stretch the wait past what was asked.
        """
        if self._held:
            return self._held.popleft()
        return self._receive(timeout, drain_late=True)

    def _receive(self, timeout: Optional[float], drain_late: bool) -> Optional[Frame]:
        """``recv``'s loop; ``drain_late``: once the deadline has passed, still take up to
        MAX_DRAIN_REJECTS queued rejected frames to reach a protocol frame behind them (``recv``),
        or return at the deadline (``wait``)."""
        monotonic = self._monotonic
        deadline = None if timeout is None else monotonic() + timeout
        wait = timeout
        drained = 0
        while True:
            try:
                msg = self.bus.recv(wait)
            except Exception as exc:
                raise TransportError(f"{self.spec}: receive failed: {type(exc).__name__}: {exc}") from exc
            if msg is not None:
                for lst in self._listeners:
                    lst.on_message_received(msg)
                if not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                        or not protocol.is_known(msg.arbitration_id, msg.dlc)):
                    self.stats.rx += 1
                    return msg.arbitration_id, bytes(msg.data), self._arrival(msg.timestamp)
                self.stats.rejected += 1
            if deadline is None:
                continue
            wait = deadline - monotonic()
            if wait <= 0:
                if msg is None or not drain_late:
                    return None
                drained += 1
                if drained > self.MAX_DRAIN_REJECTS:
                    return None
                wait = 0.0  # past the deadline: take what is queued, never block

    def _arrival(self, stamp) -> float:
        """``msg.timestamp`` (time.time's clock) on time.monotonic; the receive time if it cannot be."""
        now = self._monotonic()
        if stamp:
            t = stamp - (time.time() - now)
            if now - MAX_STAMP_AGE_S <= t <= now:
                return t
            if now < t <= now + 1e-3:   # the two clock reads a few hundred ns apart, a coarse stamp
                return now
        self.stats.stamp_fallbacks += 1
        return now

    def close(self) -> None:
        for lst in self._listeners:
            try:
                lst.stop()
            except Exception:
                pass
        try:
            self.bus.shutdown()
        except Exception:
            # The link is already gone (a dead python-can-remote hub): mark the bus shut
            # down through the base class, or its __del__ retries and prints a traceback.
            try:
                self._can.BusABC.shutdown(self.bus)
            except Exception:
                pass


class PtyPort:
    """The master end of a pseudo-terminal as the small port object SerialTransport needs.

    The rig's end of a pty serial link: another process opens ``slave_path``
    with pyserial (``serial:<slave_path>``).  The slave is set raw (no echo, no
    line discipline turning 0x0D into 0x0A) and its fd is kept open here for the
    life of the port, because a pty master reads EIO whenever no process holds
    the slave open, and the other side may close and reopen it.
    """

    def __init__(self, write_timeout: float = 0.05) -> None:
        import termios
        import tty

        self._master, self._slave = os.openpty()
        try:
            tty.setraw(self._slave, termios.TCSANOW)
            os.set_blocking(self._master, False)
            self.slave_path = os.ttyname(self._slave)
        except Exception:
            self.close()
            raise
        self.write_timeout = write_timeout
        self._fionread = termios.FIONREAD
        self._nbuf = bytearray(4)  # preallocated FIONREAD result
        self.is_open = True

    def fileno(self) -> int:
        return self._master

    @property
    def in_waiting(self) -> int:
        import fcntl

        fcntl.ioctl(self._master, self._fionread, self._nbuf)
        return int.from_bytes(self._nbuf, "little")

    def read(self, n: int = 1) -> bytes:
        """Up to ``n`` bytes that are already there (never blocks)."""
        try:
            return os.read(self._master, n)
        except BlockingIOError:
            return b""

    def write(self, data: bytes) -> int:
        """Write all of ``data``, waiting at most ``write_timeout`` for room; TimeoutError if it does not fit."""
        view = memoryview(data)
        deadline = None
        while view:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                n = 0
            view = view[n:]
            if view:
                if deadline is None:
                    deadline = time.monotonic() + self.write_timeout
                left = deadline - time.monotonic()
                if left <= 0 or not select.select((), (self._master,), (), left)[1]:
                    raise TimeoutError(f"pty {self.slave_path}: {len(view)} bytes did not fit "
                                       f"within {self.write_timeout} s (is the other end reading?)")
        return len(data)

    def close(self) -> None:
        for fd in (getattr(self, "_master", None), getattr(self, "_slave", None)):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        self.is_open = False


class SerialTransport(Transport):
    """Protocol frames over any pyserial port or URL (or a PtyPort), in the COBS framing.

    Ports with a file descriptor (a real tty, a pty) are read straight from the
    fd, non-blocking, after a ``select`` bounded by the caller's timeout; ports
    without one (``loop://``, ``socket://``) through pyserial's own ``read`` with
    its timeout set to what is left.  Either way ``recv`` never waits longer
    than asked, and a failed or hung-up line raises TransportError.
    """

    READ_CHUNK = 4096

    def __init__(self, port, spec: str = "") -> None:
        self.port = port
        self.spec = spec or f"serial:{getattr(port, 'slave_path', None) or getattr(port, 'port', '?')}"
        self.stats = TransportStats()
        self.decoder = FrameDecoder()
        self._pending: deque[tuple[int, bytes, float]] = deque()   # decoded, with the time of their read
        self._monotonic = time.monotonic
        self._port_timeout = None
        try:
            fd = port.fileno()
            if not isinstance(fd, int) or fd < 0:
                raise ValueError(fd)
            os.set_blocking(fd, False)  # pyserial opens O_NONBLOCK already; make sure of it
            self._fd = fd
            self._poll = select.poll()
            self._poll.register(fd, select.POLLIN)
        except Exception:
            self._fd = None  # loop://, socket:// ... have no usable fd here

    def send(self, frame_id: int, payload: bytes) -> None:
        """Send one frame; a line with no room (peer not reading) counts in ``tx_errors``, a dead one raises."""
        self._write(encode_frame(frame_id, payload), 1)

    def send_frames(self, frames) -> None:
        """The frames of a tick (a MotorCommand and a heartbeat) framed into one buffer, one ``os.write``."""
        if len(frames) == 1:
            self._write(encode_frame(*frames[0]), 1)
        else:
            self._write(b"".join([encode_frame(fid, payload) for fid, payload in frames]), len(frames))

    def _write(self, data: bytes, count: int) -> None:
        try:
            if self._fd is not None:
                # Straight to the fd: pyserial's write costs ~10 us more a frame in select and
                # timeout bookkeeping.  Only what did not fit goes through it (and its timeout).
                try:
                    n = os.write(self._fd, data)
                except BlockingIOError:
                    n = 0
                if n < len(data):
                    self.port.write(data[n:])
            else:
                self.port.write(data)
        except (TimeoutError, BlockingIOError, SerialTimeoutException):
            self.stats.tx_errors += count  # no room within the write timeout: dropped, as a full CAN queue
            return
        except Exception as exc:  # SerialException / OSError: the line itself failed
            # EIO on a tty is its hang-up seen from the writing side (a pty whose other end closed, a USB
            # adapter unplugged): named as the read side names it (pyserial wraps it: look at the cause too)
            codes = {getattr(exc, "errno", None), getattr(exc.__context__, "errno", None)}
            if errno.EIO in codes or errno.ENXIO in codes:
                raise TransportError(f"{self.spec}: line hung up (device gone or other end closed; "
                                     f"write: {type(exc).__name__}: {exc})") from exc
            raise TransportError(f"{self.spec}: write failed: {type(exc).__name__}: {exc}") from exc
        self.stats.tx += count

    def _read_available(self, timeout: float) -> None:
        port = self.port
        try:
            if self._fd is not None:
                if timeout > 0 and not self._poll.poll(timeout * 1000.0):
                    return
                try:
                    data = os.read(self._fd, self.READ_CHUNK)
                except BlockingIOError:
                    return
                if not data:
                    # A raw tty (VMIN=0) reads b"" when merely empty, so b"" alone is no
                    # hang-up: only POLLHUP/POLLERR says so (a "readable" test races with
                    # bytes arriving just after the empty read).
                    ev = self._poll.poll(0)
                    if ev and ev[0][1] & _HANGUP:
                        raise TransportError(f"{self.spec}: line hung up (device gone or other end closed)")
                    return
            else:
                n = port.in_waiting
                if n:
                    data = port.read(n)
                elif timeout > 0:
                    if self._port_timeout != timeout:
                        port.timeout = timeout
                        self._port_timeout = timeout
                    data = port.read(1)
                    if data:
                        n = port.in_waiting
                        if n:
                            data += port.read(n)
                else:
                    return
        except TransportError:
            raise
        except Exception as exc:
            raise TransportError(f"{self.spec}: read failed: {type(exc).__name__}: {exc}") from exc
        if data:
            t = self._monotonic()   # the read that brought these bytes in: their arrival (an upper bound)
            before = self.decoder.stats.rejected_frames
            self.decoder.feed_into(data, self._pending, t)
            self.stats.rejected += self.decoder.stats.rejected_frames - before

    def wait(self, timeout: float) -> bool:
        """Until a whole frame is in (True) or ``timeout`` s have passed: ``select`` on the fd, whose
        timeout is kept to the microsecond (``poll`` rounds it up to the millisecond)."""
        pending = self._pending
        if pending:
            return True
        if self._fd is None:   # loop://, socket://: pyserial's timed read, until a whole frame is in
            deadline = self._monotonic() + timeout
            while not pending:
                left = deadline - self._monotonic()
                if left <= 0.0:
                    return False
                self._read_available(left)
            return True
        fd, monotonic, sel = self._fd, self._monotonic, select.select
        deadline = monotonic() + timeout
        while True:
            left = deadline - monotonic()
            if left <= 0.0:
                return False
            try:
                ready = sel((fd,), (), (), left)[0]
            except (OSError, ValueError) as exc:
                raise TransportError(f"{self.spec}: wait failed: {type(exc).__name__}: {exc}") from exc
            if ready:
                self._read_available(0.0)
                if pending:
                    return True

    def recv(self, timeout: float = 0.0) -> Optional[Frame]:
        """One protocol frame, or None once ``timeout`` s have passed; ``recv(0)`` never blocks."""
        pending = self._pending
        if not pending:
            self._read_available(0.0)
            if not pending and timeout > 0:
                deadline = self._monotonic() + timeout
                while not pending:
                    left = deadline - self._monotonic()
                    if left <= 0:
                        break
                    self._read_available(left)
            if not pending:
                return None
        self.stats.rx += 1
        return pending.popleft()

    def recv_some(self, max_frames: int) -> list:
        """What is there, up to ``max_frames`` frames: one non-blocking read (none while frames read
        earlier are still queued), where draining with ``recv(0)`` reads once more to find the line empty."""
        pending = self._pending
        if not pending:
            self._read_available(0.0)
        n = len(pending)
        if n == 0:
            return []
        if n <= max_frames:
            out = list(pending)
            pending.clear()
        else:
            popleft = pending.popleft
            out = [popleft() for _ in range(max_frames)]
            n = max_frames
        self.stats.rx += n
        return out

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:
            pass


def open_pty_master(write_timeout: float = 0.05) -> tuple[SerialTransport, str]:
    """Serve the rig's end of a new pty: ``(transport on the master, slave path)``.

    Another process opens ``serial:<slave path>``; the slave stays held open by
    the transport (see PtyPort), so that process may close and reopen it.
    """
    try:
        port = PtyPort(write_timeout=write_timeout)
    except OSError as exc:
        raise TransportError(f"cannot open a pty: {exc}") from exc
    return SerialTransport(port, f"serial:{port.slave_path}"), port.slave_path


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
    except can.CanInterfaceNotImplementedError as exc:  # known, but its module will not import
        raise TransportError(f"can:{interface}:{channel}: {exc}") from exc
    except NotImplementedError:
        raise BusSpecError(f"can:{interface}:{channel}: python-can has no interface {interface!r} "
                           f"(known: {', '.join(sorted(can.VALID_INTERFACES))})") from None
    try:
        return cls(channel=channel, **kwargs)
    except Exception as exc:  # CanError, OSError, SerialException, RemoteError, AssertionError (remote handshake)...
        raise TransportError(f"can:{interface}:{channel}: cannot open: {type(exc).__name__}: {exc}") from exc


def open_serial_port(port: str, baudrate: int):
    """A pyserial port or URL in non-blocking raw mode."""
    import serial

    try:
        return serial.serial_for_url(port, baudrate=baudrate, timeout=0, write_timeout=0.05)
    except (serial.SerialException, OSError, ValueError, OverflowError) as exc:
        raise TransportError(f"serial:{port}: cannot open: {exc}") from exc


def open_transport(spec: str | BusSpec, can_listeners: tuple = (), **can_kwargs) -> Transport:
    """Open the transport a bus spec names (not ``sim``: the embedded rig is the host's business)."""
    bs = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    if bs.kind == "can":
        return CanTransport(open_can_bus(bs.interface, bs.channel, **can_kwargs), bs.text, can_listeners)
    if bs.kind == "serial":
        return SerialTransport(open_serial_port(bs.channel, bs.baudrate), bs.text)
    raise BusSpecError(f"bus spec {bs.text!r} names the embedded rig, not a transport")

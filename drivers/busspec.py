"""Bus spec strings of the contract: ``sim``, ``can:<interface>:<channel>``, ``serial:<port>[@baud]``."""
from __future__ import annotations

from dataclasses import dataclass

from .numbers import whole_number

DEFAULT_SERIAL_BAUD = 1_000_000


class BusSpecError(ValueError):
    """A bus spec string that names no bus this project can open."""


@dataclass(frozen=True)
class BusSpec:
    kind: str              # "sim" | "can" | "serial"
    interface: str = ""    # python-can interface name, for kind "can"
    channel: str = ""      # python-can channel, or serial port / pyserial URL
    baudrate: int = 0      # for kind "serial"
    text: str = ""         # the spec as given

    def __str__(self) -> str:
        return self.text


_EXPECTED = "expected sim, can:<interface>:<channel> or serial:<port>[@baud]"
#: the largest baud rate a serial driver is asked for (Linux takes a custom rate as a C int, termios2)
MAX_BAUD = 2**31 - 1


def _baud(text: str, tail: str) -> int:
    if not (tail.isascii() and tail.isdigit()) or whole_number(tail, 2 * MAX_BAUD) == 0:
        raise BusSpecError(f"bus spec {text!r}: baud rate {tail[:40]!r} is not a positive whole number")
    baud = whole_number(tail, MAX_BAUD)
    if baud is None:
        raise BusSpecError(f"bus spec {text!r}: baud rate {tail[:40]} is out of range (1 to {MAX_BAUD})")
    return baud


def parse_bus_spec(text: str) -> BusSpec:
    """Parse a bus spec; raise BusSpecError naming what is wrong.

    Only the form is checked here (no import of python-can, no device access):
    whether the interface exists or the port opens is the transport's business.
    """
    if not isinstance(text, str):
        raise BusSpecError(f"bus spec must be a string, not {type(text).__name__} ({_EXPECTED})")
    if not text.strip():
        raise BusSpecError(f"bus spec is empty ({_EXPECTED})")
    text = text.strip()
    if any(c.isspace() for c in text):
        raise BusSpecError(f"bus spec {text!r}: contains whitespace ({_EXPECTED})")
    if text == "sim":
        return BusSpec("sim", text=text)
    kind, sep, rest = text.partition(":")
    if kind == "sim":
        raise BusSpecError(f"bus spec {text!r}: sim takes no arguments (write just sim)")
    if kind == "can":
        interface, sep2, channel = rest.partition(":")
        if not sep or not sep2 or not interface or not channel:
            raise BusSpecError(f"bus spec {text!r}: expected can:<interface>:<channel>, e.g. can:socketcan:vcan0")
        if not (interface.isascii() and interface.replace("_", "").isalnum()):
            raise BusSpecError(f"bus spec {text!r}: {interface!r} is not a python-can interface name "
                               f"(e.g. socketcan, virtual, remote, slcan)")
        if interface == "slcan" and "@" in channel:     # python-can's slcan: <port>@<tty baud rate>
            _baud(text, channel.rpartition("@")[2])
        return BusSpec("can", interface=interface, channel=channel, text=text)
    if kind == "serial":
        if not rest:
            raise BusSpecError(f"bus spec {text!r}: expected serial:<port or URL>[@baud]")
        port, baud = rest, DEFAULT_SERIAL_BAUD
        head, at, tail = rest.rpartition("@")
        if at:
            if not head or "@" in head:
                raise BusSpecError(f"bus spec {text!r}: expected serial:<port or URL>[@baud], "
                                   f"e.g. serial:/dev/ttyUSB0@1000000")
            port, baud = head, _baud(text, tail)
        return BusSpec("serial", channel=port, baudrate=baud, text=text)
    raise BusSpecError(f"bus spec {text!r}: unknown kind {kind!r} ({_EXPECTED})")

"""Bus spec strings of the contract: ``sim``, ``can:<interface>:<channel>``, ``serial:<port>[@baud]``."""
from __future__ import annotations

from dataclasses import dataclass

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


def parse_bus_spec(text: str) -> BusSpec:
    """Parse a bus spec; raise BusSpecError naming what is wrong."""
    if not isinstance(text, str) or not text.strip():
        raise BusSpecError("bus spec is empty (expected sim, can:<interface>:<channel> or serial:<port>[@baud])")
    text = text.strip()
    if text == "sim":
        return BusSpec("sim", text=text)
    kind, sep, rest = text.partition(":")
    if kind == "can":
        interface, sep2, channel = rest.partition(":")
        if not sep or not sep2 or not interface or not channel:
            raise BusSpecError(f"bus spec {text!r}: expected can:<interface>:<channel>, e.g. can:socketcan:vcan0")
        return BusSpec("can", interface=interface, channel=channel, text=text)
    if kind == "serial":
        if not rest:
            raise BusSpecError(f"bus spec {text!r}: expected serial:<port or URL>[@baud]")
        port, baud = rest, DEFAULT_SERIAL_BAUD
        head, at, tail = rest.rpartition("@")
        if at and head:
            if not tail.isdigit() or int(tail) <= 0:
                raise BusSpecError(f"bus spec {text!r}: baud rate {tail!r} is not a positive whole number")
            port, baud = head, int(tail)
        return BusSpec("serial", channel=port, baudrate=baud, text=text)
    raise BusSpecError(f"bus spec {text!r}: unknown kind {kind!r} (expected sim, can:... or serial:...)")

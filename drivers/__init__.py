"""The wire: the rig protocol, its frame codecs and the transports that carry it.

Knows frames and transports, never a controller or the physics.
"""
from . import protocol
from .busspec import BusSpec, BusSpecError, parse_bus_spec
from .transport import (CanTransport, Frame, SerialTransport, Transport, TransportError,
                        TransportStats, PtyPort, open_can_bus, open_pty_master, open_serial_port,
                        open_transport)

__all__ = [
    "protocol", "BusSpec", "BusSpecError", "parse_bus_spec", "CanTransport", "Frame",
    "SerialTransport", "Transport", "TransportError", "TransportStats", "open_can_bus",
    "open_serial_port", "open_transport", "PtyPort", "open_pty_master",
]

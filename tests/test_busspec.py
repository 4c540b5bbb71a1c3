"""Bus spec strings of the contract: every documented form parses; bad forms raise BusSpecError clearly."""
from __future__ import annotations

import pytest

from drivers import BusSpec, BusSpecError, open_transport, parse_bus_spec
from drivers.busspec import DEFAULT_SERIAL_BAUD


@pytest.mark.parametrize("text,kind,interface,channel,baud", [
    ("sim", "sim", "", "", 0),
    ("can:socketcan:vcan0", "can", "socketcan", "vcan0", 0),
    ("can:remote:ws://127.0.0.1:54701/", "can", "remote", "ws://127.0.0.1:54701/", 0),
    ("can:slcan:/dev/ttyACM0@1000000", "can", "slcan", "/dev/ttyACM0@1000000", 0),  # slcan parses @baud itself
    ("can:virtual:x", "can", "virtual", "x", 0),
    ("serial:/dev/ttyUSB0@1000000", "serial", "", "/dev/ttyUSB0", 1000000),
    ("serial:/dev/ttyUSB0@2147483647", "serial", "", "/dev/ttyUSB0", 2147483647),   # the largest a driver takes
    ("serial:/dev/pts/5", "serial", "", "/dev/pts/5", DEFAULT_SERIAL_BAUD),
    ("serial:loop://", "serial", "", "loop://", DEFAULT_SERIAL_BAUD),
    ("serial:socket://127.0.0.1:5000@115200", "serial", "", "socket://127.0.0.1:5000", 115200),
    ("  can:virtual:x  ", "can", "virtual", "x", 0),
])
def test_contract_forms_parse(text, kind, interface, channel, baud):
    bs = parse_bus_spec(text)
    assert (bs.kind, bs.interface, bs.channel, bs.baudrate) == (kind, interface, channel, baud)
    assert str(bs) == bs.text == text.strip()


@pytest.mark.parametrize("text,fragment", [
    ("", "empty"),
    ("   ", "empty"),
    (None, "must be a string"),
    (42, "must be a string"),
    ("usb:foo", "unknown kind 'usb'"),
    ("SIM", "unknown kind"),
    ("sim:fast", "sim takes no arguments"),
    ("can", "expected can:<interface>:<channel>"),
    ("can:", "expected can:<interface>:<channel>"),
    ("can:socketcan", "expected can:<interface>:<channel>"),
    ("can:socketcan:", "expected can:<interface>:<channel>"),
    ("can::vcan0", "expected can:<interface>:<channel>"),
    ("can:sock-can:vcan0", "not a python-can interface name"),
    ("can:socketcan:vcan 0", "whitespace"),
    ("serial:", "expected serial:<port or URL>"),
    ("serial", "expected serial:<port or URL>"),
    ("serial:/dev/ttyUSB0@", "baud rate ''"),
    ("serial:/dev/ttyUSB0@fast", "baud rate 'fast'"),
    ("serial:/dev/ttyUSB0@0", "baud rate '0'"),
    ("serial:/dev/ttyUSB0@-9600", "baud rate '-9600'"),
    ("serial:/dev/ttyUSB0@\u00b2", "baud rate"),  # a unicode digit that int() refuses
    ("serial:/dev/ttyUSB0@2147483648", "baud rate 2147483648 is out of range (1 to 2147483647)"),
    ("serial:/dev/ttyUSB0@99999999999999999999", "out of range"),   # beyond a C long: pyserial overflowed
    ("can:slcan:/dev/ttyACM0@99999999999999999999", "out of range"),
    ("can:slcan:/dev/ttyACM0@fast", "baud rate 'fast'"),
    ("serial:@115200", "expected serial:<port or URL>[@baud]"),
    ("serial:/dev/x@1@2", "expected serial:<port or URL>[@baud]"),
])
def test_bad_forms_raise_bus_spec_error_with_a_clear_one_line_message(text, fragment):
    with pytest.raises(BusSpecError) as info:
        parse_bus_spec(text)
    msg = str(info.value)
    assert fragment in msg
    assert "\n" not in msg
    assert isinstance(info.value, ValueError)  # the module's own ValueError subclass


def test_open_transport_refuses_sim_and_unknown_interfaces():
    with pytest.raises(BusSpecError, match="embedded rig"):
        open_transport("sim")
    with pytest.raises(BusSpecError, match="no interface 'nosuchcan'"):
        open_transport("can:nosuchcan:x")


def test_open_transport_takes_a_parsed_spec():
    bs = parse_bus_spec("serial:loop://")
    assert isinstance(bs, BusSpec)
    with open_transport(bs) as t:
        assert t.spec == "serial:loop://"

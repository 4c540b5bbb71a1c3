"""drivers.numbers.whole_number: what every whole number a user types is read by (ports, baud rates, latency
bounds, WATCHDOG_USEC, Content-Length)."""
from __future__ import annotations

import pytest

from drivers.numbers import whole_number


@pytest.mark.parametrize("text,maximum,want", [
    ("0", 10, 0), ("10", 10, 10), ("0007", 10, 7), ("0" * 6000 + "5", 10, 5),   # leading zeros, any number
    ("11", 10, None), ("9" * 5000, 10**6, None),   # beyond: by length first, never int()'s 4,300-digit error
    ("1_000", 10**6, None), ("+5", 10, None), ("-1", 10, None), (" 5", 10, None), ("5 ", 10, None),
    ("", 10, None), ("²", 10, None), ("٣", 10, None), ("1e3", 10**6, None), ("0x10", 100, None),
])
def test_ascii_digits_only_and_at_most_the_maximum(text, maximum, want):
    assert whole_number(text, maximum) == want


def test_every_reader_of_a_typed_number_refuses_a_5000_digit_one_in_its_own_line(tmp_path):
    """Each raised int()'s own ValueError past 4,300 digits: a traceback or CPython's message."""
    from drivers.busspec import BusSpecError, parse_bus_spec
    from drivers.realtime import parse_cpu_latency
    from heli_hil.schema import ConfigError
    from heli_hil.scope.config import parse_scope_arg
    from heli_hil.sd_notify import Notifier, NotifyError
    huge = "1" + "0" * 5000
    with pytest.raises(BusSpecError, match="out of range"):
        parse_bus_spec(f"serial:/dev/ttyUSB0@{huge}")
    with pytest.raises(ValueError, match="expected a whole number of us"):
        parse_cpu_latency(huge)
    with pytest.raises(ConfigError, match="is not a number from 0 to 65535"):
        parse_scope_arg(f"127.0.0.1:{huge}")
    with pytest.raises(NotifyError, match="not a whole number of microseconds"):
        Notifier.from_env({"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": huge})

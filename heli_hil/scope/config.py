"""The ``[scope]`` table of a run configuration and the ``--scope [HOST:PORT]`` option.

::

    [scope]
    enabled = true          # default false; --scope turns it on
    host = "127.0.0.1"      # default; any other address needs a token
    port = 8765             # default; 0: a free port the kernel picks (printed at start)
    window_s = 30           # the page's initial window, 10..60 s (selectable on the page)
    token = "..."           # optional; generated and printed when host is not 127.0.0.1
"""
from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass, replace

from drivers.numbers import whole_number

from ..schema import ConfigError, Table

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
WINDOW_MIN_S, WINDOW_MAX_S = 10.0, 60.0
_TOKEN_RE = re.compile(r"^[A-Za-z0-9_.~-]{16,256}$")


@dataclass(frozen=True)
class ScopeConfig:
    enabled: bool = False
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    window_s: float = 30.0
    token: str | None = None

    @property
    def needs_token(self) -> bool:
        """Bound anywhere but 127.0.0.1, or given a token: every request must carry it."""
        return self.host != DEFAULT_HOST or self.token is not None

    def to_dict(self) -> dict:
        return {"enabled": self.enabled, "host": self.host, "port": self.port, "window_s": self.window_s,
                "token": "set" if self.token else None}


def _host(value: str, where: str) -> str:
    v = value.strip()
    if v == "localhost":
        return DEFAULT_HOST
    if v.startswith("[") and v.endswith("]"):
        v = v[1:-1]
    try:
        return str(ipaddress.ip_address(v))
    except ValueError:
        raise ConfigError(f"{where}: {value!r} is not an IP address (e.g. 127.0.0.1)") from None


def _port(value, where: str) -> int:
    if isinstance(value, str):
        port = whole_number(value, 65535)   # (str.isdigit takes '²' and '٣', int() not the first)
        if port is None:
            raise ConfigError(f"{where}: port {value[:40]!r} is not a number from 0 to 65535")
        value = port
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 65535:
        raise ConfigError(f"{where}: port {value!r} is not a number from 0 to 65535")
    return value


def _token(value: str, where: str) -> str:
    if not _TOKEN_RE.match(value):
        raise ConfigError(f"{where}: a token is 16 to 256 characters of A-Z a-z 0-9 _ . ~ -")
    return value


def scope_from_table(data, where: str) -> ScopeConfig:
    """The ``[scope]`` table (``data`` may be empty: the defaults, disabled)."""
    t = Table(data, where)
    enabled = t.boolean("enabled", False)
    host = _host(t.string("host", DEFAULT_HOST), f"{where} host")
    port = _port(t.integer("port", DEFAULT_PORT), f"{where} port")
    window = t.number("window_s", 30.0, min=WINDOW_MIN_S, max=WINDOW_MAX_S)
    token = _token(t.string("token"), f"{where} token") if t.has("token") else None
    t.done()
    return ScopeConfig(enabled=enabled, host=host, port=port, window_s=window, token=token)


def parse_scope_arg(arg: str, base: ScopeConfig | None = None) -> ScopeConfig:
    """``--scope`` (``arg`` ""), ``--scope HOST:PORT``, ``--scope HOST``, ``--scope :PORT``, ``--scope [::1]:PORT``.

    What the option does not say comes from the config's ``[scope]`` table (``base``)."""
    base = base or ScopeConfig()
    where = "--scope"
    a = arg.strip()
    host, port = base.host, base.port
    if a:
        if a.startswith("["):
            end = a.find("]")
            if end < 0:
                raise ConfigError(f"{where}: {arg!r} is not HOST:PORT (unclosed '[')")
            h, rest = a[1:end], a[end + 1:]
            if rest and not rest.startswith(":"):
                raise ConfigError(f"{where}: {arg!r} is not HOST:PORT")
            host = _host(h, where)
            if rest:
                port = _port(rest[1:], where)
        elif a.count(":") == 1:
            h, p = a.split(":")
            if h:
                host = _host(h, where)
            port = _port(p, where)
        elif ":" in a:
            raise ConfigError(f"{where}: {arg!r} is not HOST:PORT (an IPv6 address goes in brackets: [::1]:8765)")
        else:
            host = _host(a, where)
    return replace(base, enabled=True, host=host, port=port)

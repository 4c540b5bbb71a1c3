"""systemd's notify protocol (sd_notify(3)), spoken by ``heli-hil run`` when ``NOTIFY_SOCKET`` is set.

The protocol is one datagram of ``KEY=VALUE`` lines to the Unix socket named in ``NOTIFY_SOCKET`` (a
path, or ``@name`` for an abstract one).  It is a dozen lines, written here rather than taken from
``sdnotify`` (a small package without a release in years that blocks on a full socket and raises on
a missing one): every send here is non-blocking and never raises, since it is called from the flight
loop, and a supervisor that has gone away must not stop a flight that is holding a beam in the air.

What the daemon says, and when (docs/daemon.md):
- ``STATUS=arming ...`` while it arms the rig, ``READY=1`` once the rig is armed (never before: a unit
  that orders itself ``After=`` the daemon gets a helicopter that is flying);
- ``WATCHDOG=1`` from the flight loop itself, between two ticks, so that a loop that has stopped
  ticking (stalled, stuck in a driver call, stopped) stops feeding systemd's watchdog and is killed
  and restarted by it; ``STATUS=`` the status line once a second;
- ``STOPPING=1`` when the safe stop begins, and the reason the flight ended in ``STATUS=``.
"""
from __future__ import annotations

import os
import socket

from drivers.numbers import whole_number

#: how often the loop feeds the watchdog, as a share of WATCHDOG_USEC: four times an interval, so that
#: one late call still lands inside it (sd_watchdog_enabled(3) asks for at least twice)
FEEDS_PER_INTERVAL = 4


class NotifyError(ValueError):
    """NOTIFY_SOCKET or WATCHDOG_USEC set to something this process cannot use."""


class Notifier:
    """A connectionless sender to systemd's notify socket; counts what it could not send."""

    def __init__(self, address: str, watchdog_usec: int | None = None) -> None:
        if address.startswith("@"):
            self.address = "\0" + address[1:]        # an abstract socket
        elif address.startswith("/"):
            self.address = address
        else:
            raise NotifyError(f"NOTIFY_SOCKET={address!r}: not a Unix socket path or @abstract name "
                              f"(other transports, vsock among them, are not spoken here)")
        self.watchdog_usec = watchdog_usec
        self.sent = 0
        self.failed = 0
        self.last_error: str | None = None
        self.watchdog_fed = 0
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)

    @classmethod
    def from_env(cls, env=None) -> "Notifier | None":
        """The notifier systemd asked for (``NOTIFY_SOCKET``), with its watchdog when ``WATCHDOG_USEC`` is
        set for this process (``WATCHDOG_PID`` unset or ours); None when not started as a notify service."""
        env = os.environ if env is None else env
        address = env.get("NOTIFY_SOCKET")
        if not address:
            return None
        usec = None
        raw = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        if raw and (not pid or pid == str(os.getpid())):
            usec = whole_number(raw, 2**63 - 1)   # (int() would take "1_000", " 5", "+5", "٣")
            if usec is None:
                raise NotifyError(f"WATCHDOG_USEC={raw[:40]!r}: not a whole number of microseconds")
            if usec <= 0:
                raise NotifyError(f"WATCHDOG_USEC={raw!r}: not a positive number of microseconds")
        return cls(address, usec)

    @property
    def feed_period_s(self) -> float | None:
        """How often the loop is to feed the watchdog (s); None without one."""
        return None if self.watchdog_usec is None else self.watchdog_usec * 1e-6 / FEEDS_PER_INTERVAL

    def send(self, *fields: str) -> bool:
        """One datagram of ``fields`` (``KEY=VALUE`` each); False, counted, when it could not be sent."""
        msg = "\n".join(f.replace("\n", " ") for f in fields).encode("utf-8", "replace")
        try:
            self._sock.sendto(msg, self.address)
        except OSError as exc:   # no listener, a full queue, a socket gone: the flight goes on
            self.failed += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return False
        self.sent += 1
        return True

    def status(self, text: str) -> bool:
        return self.send(f"STATUS={text}")

    def ready(self, text: str) -> bool:
        return self.send("READY=1", f"STATUS={text}")

    def watchdog(self) -> bool:
        ok = self.send("WATCHDOG=1")
        self.watchdog_fed += ok
        return ok

    def stopping(self, text: str) -> bool:
        return self.send("STOPPING=1", f"STATUS={text}")

    def close(self) -> None:
        self._sock.close()

    def to_dict(self) -> dict:
        """What summary.json says of it."""
        return {"watchdog_usec": self.watchdog_usec, "sent": self.sent, "failed": self.failed,
                "watchdog_fed": self.watchdog_fed, "last_error": self.last_error}

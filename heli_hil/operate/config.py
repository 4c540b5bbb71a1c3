"""The ``[operate]`` table of a run configuration and ``heli-hil run --operate``.

::

    [operate]
    enabled = true          # default false; --operate turns it on

The control channel is then ``<log-dir>/control.sock`` (mode 0600, the flight's user only).
"""
from __future__ import annotations

from dataclasses import dataclass

from ..schema import Table

SOCKET_NAME = "control.sock"


@dataclass(frozen=True)
class OperateConfig:
    enabled: bool = False

    def to_dict(self) -> dict:
        return {"enabled": self.enabled}


def operate_from_table(data, where: str) -> OperateConfig:
    """The ``[operate]`` table (``data`` may be empty: the defaults, off)."""
    t = Table(data, where)
    enabled = t.boolean("enabled", False)
    t.done()
    return OperateConfig(enabled=enabled)

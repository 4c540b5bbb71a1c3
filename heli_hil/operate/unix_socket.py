"""Naming a Unix socket whose path is too long for AF_UNIX: shared by the channel and its clients.

Its own module, importing nothing of the project, so that a client (``heli-hil ctl``, the scope's
server process) reaches a flight without loading the channel, the controllers and scipy behind them.
"""
from __future__ import annotations

import os
from pathlib import Path


def short_unix_path(path: Path) -> tuple[str, int | None]:
    """A name for ``path`` that fits AF_UNIX's 108 bytes: the path itself, or, when it is longer, the
    file through ``/proc/self/fd/N`` of its directory opened O_PATH (Linux).  Returns (name, fd to close)."""
    s = str(path)
    if len(s.encode()) < 100:
        return s, None
    fd = os.open(path.parent, os.O_PATH | os.O_DIRECTORY)
    return f"/proc/self/fd/{fd}/{path.name}", fd

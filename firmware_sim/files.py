"""An output file written whole or not at all (``heli-rig replay --out``, ``heli-rig identify --out``).

A temporary file beside the target, renamed over it: Ctrl-C, a full disk or a failure mid-write leave no
cut file, nor an earlier one cut.  A link is followed to its target (the link stays a link), the target's
permissions are kept, and a path that is not a regular file (``/dev/stdout``, a FIFO) is written directly:
it has no "whole" to keep.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path


def write_whole(path: str | os.PathLike, text: str) -> None:
    """``text`` into ``path``; OSError as the system gives it."""
    try:
        st = os.stat(path)   # (through a link)
    except FileNotFoundError:
        st = None
    if st is not None and not stat.S_ISREG(st.st_mode):   # (/dev/stdout's link leads to no path to rename over)
        with open(path, "w") as fh:
            fh.write(text)
        return
    target = Path(os.path.realpath(path))
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", buffering=1 << 20) as fh:
            fh.write(text)
        if st is not None:
            os.chmod(tmp, stat.S_IMODE(st.st_mode))
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)

"""The firmware cores the virtual rig's suites run on, for tests/conftest.py's ``firmware_core``.

``RigFirmware.default_core`` makes every rig built in the test's process run that core; a test that
starts heli-rig in another process puts ``core_line()`` in the rig file's ``[firmware]`` table.
"""
from __future__ import annotations

import os

from firmware_sim.firmware import RigFirmware

CORES = ("python", "c")


def c_core_unavailable() -> str | None:
    """Why the C core cannot be built or loaded here (one line), or None when it can."""
    from firmware_sim.c_build import BuildError, load
    try:
        load()
    except BuildError as exc:
        return str(exc)
    return None


def core_line() -> str:
    """``core = "..."`` for a rig file's [firmware] table: the core the running test is on."""
    return f'core = "{RigFirmware.default_core or "python"}"\n'


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() == "true"

"""The firmware cores the virtual rig's suites run on, for tests/conftest.py's ``firmware_core``.

``RigFirmware.default_core`` makes every rig built in the test's process run that core; a test that
starts heli-rig in another process puts ``core_line()`` in the rig file's ``[firmware]`` table.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess

from firmware_sim.firmware import RigFirmware

CORES = ("python", "c")


def c_core_unavailable() -> str | None:
    """Why the C core cannot be built or loaded here (one line), or None when it can."""
    from firmware_sim.c_build import load
    from heli_plant.cbuild import unavailable
    return unavailable(load)


def core_line() -> str:
    """``core = "..."`` for a rig file's [firmware] table: the core the running test is on."""
    return f'core = "{RigFirmware.default_core or "python"}"\n'


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() == "true"


def assert_cppcheck_clean(includes, paths) -> None:
    """Debian's cppcheck over ``paths`` (warning, style, performance, portability; C99) finds nothing;
    without cppcheck a skip, in CI a failure (./dev test installs it there)."""
    import pytest
    cppcheck = shutil.which("cppcheck")
    if cppcheck is None:
        if in_ci():
            pytest.fail("cppcheck not found in CI (./dev test installs Debian's cppcheck there)")
        pytest.skip("cppcheck not found (apt-get install cppcheck)")
    r = subprocess.run([cppcheck, "--enable=warning,style,performance,portability", "--error-exitcode=1",
                        "--std=c99", "--inline-suppr", "-q", *(f"-I{d}" for d in includes), *map(str, paths)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr or r.stdout


def assert_pedantic_without_data(tmp_path, flags, includes, source) -> None:
    """``source`` compiles alone with ``flags`` and -Wpedantic, no warning, and its object holds no global or
    static data (nm, where binutils are: the C's state is its callers', passed in)."""
    from heli_plant.cbuild import compiler
    obj = tmp_path / (source.stem + ".o")
    r = subprocess.run([compiler(), *flags, "-Wpedantic", *(f"-I{d}" for d in includes), "-c", str(source), "-o",
                        str(obj)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    nm = shutil.which("nm")
    if nm is not None:
        syms = subprocess.run([nm, str(obj)], capture_output=True, text=True, check=True).stdout.split("\n")
        assert [s for s in syms if re.search(r" [BbCDdGgSs] ", s)] == [], "global or static data"

"""The flight's tracking indices in C (heli_hil.tracking_c) against heli_hil.metrics.Tracking, the Python
AxisAccumulators it replaces in the loop: the same figures to the bit over any samples, the same summary
from a flight, and where it cannot be built, the Python one, said."""
from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from heli_hil import tracking_c
from heli_hil.cli import main
from heli_hil.metrics import Tracking, make_tracking
from heli_plant.cbuild import BuildError, unavailable
from tests._cores import assert_cppcheck_clean, assert_pedantic_without_data, in_ci
from tests._procs import REPO, clean_env
from tests._runs import summary, write_config

_why_not = unavailable(tracking_c.load)
pytestmark = pytest.mark.skipif(_why_not is not None and not in_ci(),
                                reason=f"the tracking library cannot be built here: {_why_not}")

_VALUE = st.one_of(st.floats(min_value=-1e6, max_value=1e6), st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, -0.0, 1e-300, -2.5]))
_TICK = st.tuples(st.floats(min_value=1e-9, max_value=10.0), st.lists(_VALUE, min_size=9, max_size=9),
                  st.booleans())


def _bits(x):
    """``x`` with every float as its 8 bytes (a NaN's sign and payload too), to compare to the bit."""
    if isinstance(x, float):
        return struct.pack("<d", x)
    if isinstance(x, dict):
        return {k: _bits(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_bits(v) for v in x]
    return x


def _same(a: dict, b: dict) -> bool:
    return _bits(a) == _bits(b)


@given(st.floats(min_value=-100.0, max_value=100.0), st.lists(_TICK, max_size=200), st.integers(1, 40))
@settings(max_examples=300, deadline=None)
def test_the_c_tracker_gives_the_python_ones_figures_to_the_bit(t0, ticks, window):
    """Any samples (steps from a ns to seconds, large, tiny, infinite and NaN errors and inputs, the third axis
    taken up and left off), any window: every figure of every axis equal, not merely close."""
    c, py = tracking_c.CTracking(window), Tracking(window)
    t = t0
    for dt, values, third in ticks:
        t += dt
        c.add(t, *values, 1 if third else 0)
        py.add(t, *values, 1 if third else 0)
    assert _same(c.result(), py.result())


def test_a_flights_indices_are_the_same_from_c_and_python_and_summary_says_which(tmp_path, monkeypatch):
    """The same lockstep flight (the travel loop taking over mid-flight): tracking in summary.json equal to the
    bit; tracking_core "c", or "python" with why where the library cannot be built."""
    cfg = write_config(tmp_path, scenario=str(REPO / "configs" / "scenarios" / "paper-travel.toml"))
    argv = ["run", str(cfg), "--duration", "12"]   # the travel loop from 10 s
    assert main([*argv, "--log-dir", str(tmp_path / "c")]) == 0
    monkeypatch.setattr(tracking_c, "load", lambda: (_ for _ in ()).throw(BuildError("no build, for the test")))
    assert main([*argv, "--log-dir", str(tmp_path / "python")]) == 0
    c, py = summary(tmp_path / "c"), summary(tmp_path / "python")
    assert (c["tracking_core"], c["tracking_core_note"]) == ("c", None)
    assert (py["tracking_core"], py["tracking_core_note"]) == ("python", "no build, for the test")
    assert c["tracking"]["travel"]["samples"] > 0 and _same(c["tracking"], py["tracking"])


def test_without_a_c_compiler_the_python_tracker_flies_and_says_why(monkeypatch):
    monkeypatch.setenv("CC", "no-such-cc-for-the-test")
    monkeypatch.setattr(tracking_c, "_LOADED", None)
    tracker, why = make_tracking(500)
    assert isinstance(tracker, Tracking) and tracker.core == "python"
    assert "no C compiler" in why and "\n" not in why


def test_the_source_compiles_clean_as_c99_pedantic_with_no_globals_and_cppcheck_clean(tmp_path):
    assert_pedantic_without_data(tmp_path, tracking_c.CFLAGS, (tracking_c.CSRC,), tracking_c.SOURCES[0])
    assert_cppcheck_clean((tracking_c.CSRC,), tracking_c.SOURCES)


def _as_nobody(code: str, build) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter as the user nobody (setpriv), the tracking library's cache at ``build``."""
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv (util-linux) to run as another user")
    script = f"import sys; from pathlib import Path; from heli_hil import tracking_c; tracking_c.BUILD = Path({str(build)!r})\n" + code
    return subprocess.run(["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", sys.executable, "-c",
                           script], cwd=REPO, env=clean_env(), capture_output=True, text=True, timeout=120)


def test_a_cache_built_by_root_flies_for_a_service_user_and_one_it_cannot_read_is_said():
    """The systemd unit flies as its own user a checkout root has built (its tests, ./dev setup): the cache's
    files are readable by every user, so that user gets the C tracker; a cache it cannot read (one written
    before that, or by a user with umask 077) is a one-line build error, and the Python tracker flies."""
    import tempfile
    build = Path(tempfile.mkdtemp(prefix="heli-tracking-cache-"))   # a directory every user may enter
    try:
        os.chmod(build, 0o755)
        tracking_c.BUILD, real = build, tracking_c.BUILD
        try:
            tracking_c._LOADED = None
            make_tracking(10)   # built here, as root
        finally:
            tracking_c.BUILD, tracking_c._LOADED = real, None
        code = "from heli_hil.metrics import make_tracking; t, why = make_tracking(10); print(t.core, why)"
        p = _as_nobody(code, build)
        assert p.returncode == 0 and p.stdout.strip() == "c None", p.stderr[-2000:]
        for cdef in build.rglob("cdef.h"):
            os.chmod(cdef, 0o600)   # readable by root alone
        p = _as_nobody(code, build)
        assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr[-2000:]
        core, why = p.stdout.strip().split(" ", 1)
        assert core == "python" and "cannot use the build" in why and "Permission denied" in why, why
    finally:
        shutil.rmtree(build, ignore_errors=True)

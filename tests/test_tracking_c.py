"""The flight's tracking indices in C (heli_hil.tracking_c) against heli_hil.metrics.Tracking, the Python
AxisAccumulators it replaces in the loop: the same figures to the bit over any samples, the same summary
from a flight, and where it cannot be built, the Python one, said."""
from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings, strategies as st

from heli_hil import tracking_c
from heli_hil.cli import main
from heli_hil.metrics import Tracking, make_tracking
from heli_plant.cbuild import BuildError, unavailable
from tests._cores import assert_cppcheck_clean, assert_pedantic_without_data, in_ci
from tests._procs import REPO
from tests._runs import summary, write_config

_why_not = unavailable(tracking_c.load)
pytestmark = pytest.mark.skipif(_why_not is not None and not in_ci(),
                                reason=f"the tracking library cannot be built here: {_why_not}")

_VALUE = st.one_of(st.floats(min_value=-1e6, max_value=1e6), st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, -0.0, 1e-300, -2.5]))
_TICK = st.tuples(st.floats(min_value=1e-9, max_value=10.0), st.lists(_VALUE, min_size=9, max_size=9),
                  st.booleans())


def _bits(x):
    """``x`` with every float as its 8 bytes (a zero's sign too), to compare to the bit; a NaN as NaN: which
    operand's payload an operation on two NaNs keeps is the compiler's choice (an addition's operands
    commute), for C and for CPython's own C alike, and a flight never has one (its supervisor stops first)."""
    if isinstance(x, float):
        return "nan" if x != x else struct.pack("<d", x)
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


def test_the_cache_is_readable_by_every_user_and_one_that_cannot_be_used_is_said(tmp_path, monkeypatch):
    """The systemd unit flies as its own user a checkout another user built (tests/test_systemd_unit.py runs
    it so): the cache's files are readable by every user.  A cache this process cannot use (here a cdef.h
    that is a directory: what reading one it may not read raises too) is a one-line build error, and the
    Python tracker flies."""
    build = tmp_path / "cache"
    monkeypatch.setattr(tracking_c, "BUILD", build)
    monkeypatch.setattr(tracking_c, "_LOADED", None)
    tracker, why = make_tracking(10)
    assert tracker.core == "c" and why is None
    files = [f for f in build.rglob("*") if f.is_file()]
    assert {f.name for f in files} >= {"cdef.h", "libheli_tracking.so"}
    assert all(f.stat().st_mode & 0o044 == 0o044 for f in files), {f.name: oct(f.stat().st_mode) for f in files}
    for cdef in build.rglob("cdef.h"):
        cdef.unlink()
        cdef.mkdir()
    monkeypatch.setattr(tracking_c, "_LOADED", None)
    tracker, why = make_tracking(10)
    assert tracker.core == "python" and "cannot use the build" in why and "\n" not in why, why

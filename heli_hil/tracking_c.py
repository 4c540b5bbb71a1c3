"""The flight's tracking indices accumulated in C (heli_hil/csrc/tracking.c), for heli_hil.metrics.

``CTracking`` is ``metrics.Tracking`` with its three ``AxisAccumulator.add`` calls a tick made one call across
cffi: the same operations in the same order, so the same sums to the bit (tests/test_tracking_c.py), and
its ``result()`` is AxisAccumulator's own, read from the C state.  Built with the project's other C
(heli_plant.cbuild): where it cannot be, ``metrics.make_tracking`` gives the Python one and says why
(summary.json ``tracking_core_note``).
"""
from __future__ import annotations

from functools import partial
from pathlib import Path

from heli_plant.cbuild import load_library

from .metrics import AXES, AxisAccumulator

CSRC = Path(__file__).resolve().parent / "csrc"
BUILD = Path(__file__).resolve().parent / "build"
SOURCES = (CSRC / "tracking.c",)
HEADERS = (CSRC / "tracking.h",)
#: the strict build's flags; no fused multiply-adds (AxisAccumulator's sums to the bit)
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-ffp-contract=off")
API_CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off")
_API = ("_heli_tracking_cffi", '#include "tracking.h"\n', SOURCES, (CSRC,), API_CFLAGS)

_LOADED = None


def load():
    """``(ffi, lib)`` of the tracking library, built if needed (once per process); BuildError why not."""
    global _LOADED
    if _LOADED is None:
        ffi, lib, _mode = load_library("heli_hil/csrc (the tracking indices)", BUILD, "libheli_tracking.so",
                                       SOURCES, HEADERS, HEADERS, (CSRC,), CFLAGS, _API)
        _LOADED = (ffi, lib)
    return _LOADED


class CTracking:
    """``metrics.Tracking`` in C: ``add`` (the same arguments) is the C function itself, bound to this state."""

    core = "c"

    def __init__(self, window: int) -> None:
        ffi, lib = load()
        self._ffi = ffi
        self.window = w = max(1, int(window))   # AxisAccumulator's
        self._tr = tr = ffi.new("hh_tracking *")
        self._recent = [ffi.new("double[]", w) for _ in AXES]
        for axis, recent in zip(tr.axis, self._recent):
            axis.window, axis.recent = w, recent
        self.add = partial(lib.hh_tracking_add, tr)

    def accumulators(self) -> tuple[AxisAccumulator, ...]:
        """The state, as the AxisAccumulators that ``metrics.Tracking`` would hold after the same calls."""
        out = []
        for axis, recent in zip(self._tr.axis, self._recent):
            acc = AxisAccumulator(self.window)
            for mine, theirs in ((acc.paper, axis.paper), (acc.shaped, axis.shaped)):
                mine.ise, mine.iae, mine.itae, mine.sum_e2 = theirs.ise, theirs.iae, theirs.itae, theirs.sum_e2
                mine._e, mine._ae = theirs.e, theirs.ae
            acc.effort_u2, acc.total_variation = axis.effort_u2, axis.total_variation
            acc._t, acc._u, acc._t0, acc._t_abs = axis.t, axis.u, axis.t0, axis.t_abs
            acc.n, acc._started = int(axis.n), bool(axis.started)
            acc._recent = list(self._ffi.unpack(recent, self.window))
            out.append(acc)
        return tuple(out)

    def result(self) -> dict:
        return {ax: acc.result() for ax, acc in zip(AXES, self.accumulators())}

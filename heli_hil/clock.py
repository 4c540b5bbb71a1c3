"""One clock abstraction, two clocks: the same loop runs in real time or in lockstep.

``now()`` is seconds since the clock started; ``wait_until(t)`` returns at t
(real time: sleeps to the absolute deadline; lockstep: jumps there at once)
and then calls every attached ``on_time(now)`` callback, which is how the
embedded rig is stepped up to the host's time before the host reads it.
"""
from __future__ import annotations

import time
from typing import Callable

from drivers.realtime import sleep_until


class LockstepClock:
    """Simulated time: as fast as the machine goes, deterministic."""

    realtime = False

    def __init__(self) -> None:
        self._t = 0.0
        self._callbacks: list[Callable[[float], None]] = []

    def attach(self, on_time: Callable[[float], None]) -> None:
        self._callbacks.append(on_time)

    def now(self) -> float:
        return self._t

    def wait_until(self, t: float) -> float:
        if t > self._t:
            self._t = t
        for cb in self._callbacks:
            cb(self._t)
        return self._t


class RealtimeClock:
    """``time.monotonic`` from the moment of construction, absolute-deadline sleeps.

    ``spin_s`` > 0: sleep to ``spin_s`` before the deadline, then spin on the
    clock to it.  Waking early keeps the wake-up latency of the kernel and the
    hypervisor off the tick, and the tick then runs on a warm core; measured
    here at 1 kHz under SCHED_FIFO: lateness p99 1 us spinning the last 200 us
    against 140 us sleeping all the way (platform-notes.md).  It costs that
    much CPU per period.
    """

    realtime = True

    def __init__(self, spin_s: float = 0.0) -> None:
        self._t0 = time.monotonic()
        self._spin = max(0.0, float(spin_s))
        self._callbacks: list[Callable[[float], None]] = []

    def attach(self, on_time: Callable[[float], None]) -> None:
        self._callbacks.append(on_time)

    def now(self) -> float:
        return time.monotonic() - self._t0

    @property
    def t0(self) -> float:
        """Time 0 of this clock on ``time.monotonic`` (where the transports stamp arrivals)."""
        return self._t0

    def wait_until(self, t: float) -> float:
        deadline = self._t0 + t
        if self._spin > 0.0:
            sleep_until(deadline - self._spin)
            mono = time.monotonic
            while mono() < deadline:
                pass
        else:
            sleep_until(deadline)
        now = time.monotonic() - self._t0
        for cb in self._callbacks:
            cb(now)
        return now

"""The sample trigger's arithmetic: the rig's rate measured while arming, and the phase-locked grid.

Pure arithmetic on times and sample numbers; the loop (heli_hil.loop) does the waiting.  The
trigger itself is described in heli_hil.loop's docstring.
"""
from __future__ import annotations


#: sample trigger: the phase lock's gain (a grid correction of 1/16 of the phase error a tick)
LOCK_GAIN = 1.0 / 16.0
#: sample trigger: the rig's sample period may differ from the loop's by this much, measured while
#: arming (a crystal is within 1e-4; an RC oscillator 1-2 %, a rig configured for another rate
#: more).  The lock follows a rate error r with a lag of 16 r periods, up to r = 1/128 (it slews
#: 1/128 of a period a tick at most): a rig 0.5 % off is followed 1/12 of a period off the window's
#: middle; beyond 0.78 % it would only be re-locked again and again (SampleLock.relock).
LOCK_RATE_TOLERANCE = 0.005
#: sample trigger: ticks in a row that saw samples arrive but not their own (late past the window,
#: or already past it) before the grid is placed afresh on the newest arrival (SampleLock.relock)
LOCK_LOST_TICKS = 3
#: sample trigger: the rig's rate is measured (RateMeter) over this many samples at least, and at
#: least LOCK_MIN_SPAN_S of them (a least-delayed arrival off by 50 us moves it by 0.01 % over 0.5 s)
LOCK_MIN_SAMPLES = 16
LOCK_MIN_SPAN_S = 0.5


class RateMeter:
    """The rig's sample period on the host's clock, from arrival stamps late by a delay that varies
    and is never negative (a host just started, a read that came a tick late, a bunching adapter).

    Each sample's residual against the nominal period, arrival - n T, is the true phase plus its
    delay; the least residual of a block of ``BLOCK`` arrivals is the least-delayed of them.  The
    slope between the first block's and the latest complete block's least residuals is the rate
    error, free of the delays' mean (a two-point figure read a 1004 Hz rig as 1006-1012 Hz).
    Pure arithmetic; fed the newest sample of each read.
    """

    BLOCK = 32

    __slots__ = ("nominal", "s0", "first", "cur", "last", "count")

    def __init__(self, nominal: float) -> None:
        self.nominal = nominal
        self.reset()

    def reset(self) -> None:
        self.s0 = None      # the rig's sample counter the measurement counts from
        self.first = None   # (n, residual) of the first block's least-delayed arrival
        self.cur = None     # the same, of the block being filled
        self.last = None    # the same, of the latest complete block
        self.count = 0      # arrivals in the block being filled

    def add(self, sample: int, arrival: float) -> None:
        if self.s0 is None:
            self.s0 = sample
        n = (sample - self.s0) & 0xFFFF
        if n > 0x4000:      # the 16-bit counter: start over well before it wraps
            self.reset()
            self.s0, n = sample, 0
        r = arrival - n * self.nominal
        if self.cur is None or r < self.cur[1]:
            self.cur = (n, r)
        self.count += 1
        if self.count >= self.BLOCK:
            if self.first is None:
                self.first = self.cur
            else:
                self.last = self.cur
            self.cur, self.count = None, 0

    def period(self, min_samples: int, min_span: float) -> float | None:
        """The measured period, once the two blocks' arrivals are ``min_samples`` and ``min_span`` s apart."""
        if self.first is None or self.last is None:
            return None
        (n1, r1), (n2, r2) = self.first, self.last
        dn = n2 - n1
        if dn < min_samples or dn * self.nominal < min_span:
            return None
        return self.nominal + (r2 - r1) / dn


class SampleLock:
    """The sample trigger's grid: phase-locked so that the rig's samples arrive mid-window.

    A first-order phase lock: each tick that a sample started, the grid moves by ``LOCK_GAIN`` of
    the sample's arrival less the window's middle, the error clamped to an eighth of a period: one
    late frame (or a host that read it late) moves the grid by 1/128 of a period at most.  A tick
    that timed out (a lost frame) does not move it; a rig whose phase jumped (restarted) is placed
    afresh by ``relock``.  Pure arithmetic on times; the loop does the waiting.
    """

    __slots__ = ("period", "t0", "sample0", "on_arrival", "at_open", "timed_out", "shift", "relocks",
                 "renumbered", "lost")

    def __init__(self, period: float, t0: float, sample0: int) -> None:
        self.period = period
        self.t0 = t0             # the grid: deadline k at t0 + k period (clock time)
        self.sample0 = sample0   # the rig's sample that window 0 waits for; window k's is sample0 + k
        self.on_arrival = 0      # ticks started by a sample arriving in the window
        self.at_open = 0         # ticks started at the window's opening by a sample already there
        self.timed_out = 0       # ticks started at the deadline without a new sample
        self.shift = 0.0         # s the grid has been moved in all, by corrections and relocks: t0 - its start
        self.relocks = 0         # times the grid was placed afresh (a rig whose phase jumped, or drifts too fast)
        self.renumbered = 0      # samples the relocks moved the windows' numbering by, in all (signed)
        self.lost = 0            # ticks in a row not started by their own sample although samples came

    @staticmethod
    def first_grid(now: float, last_arrival: float, rig_period: float, period: float) -> tuple[float, int]:
        """(t0, n): the grid such that the rig's n-th sample after the last one taken, the first due
        after ``now``, arrives in the middle of window 0 (deadline 0 half a period after it)."""
        n = 1
        if last_arrival + rig_period <= now:
            n += int((now - last_arrival - rig_period) / rig_period) + 1
        return last_arrival + n * rig_period + 0.5 * period, n

    def correct(self, arrival: float, deadline: float) -> None:
        e = arrival - (deadline - 0.5 * self.period)
        cap = 0.125 * self.period
        if e > cap:
            e = cap
        elif e < -cap:
            e = -cap
        d = LOCK_GAIN * e
        self.t0 += d
        self.shift += d

    def relock(self, k: int, last_arrival: float, last_sample: int) -> None:
        """Place the grid afresh: the sample after ``last_sample`` (``last_arrival`` + a period) in the
        middle of window k + 1, and window j waiting for the sample numbered for it from there.

        The move is kept in ``shift`` (the grid's time) and ``renumbered`` (its numbering): where a
        given rig sample is expected moved by ``shift - renumbered * period`` in all, which is the
        rig's drift on this clock whether or not a relock (a stalled process, a burst) intervened.
        """
        t0 = last_arrival + 1.5 * self.period - (k + 1) * self.period
        sample0 = (last_sample + 1 - (k + 1)) & 0xFFFF
        self.shift += t0 - self.t0
        self.renumbered += ((sample0 - self.sample0 + 0x8000) & 0xFFFF) - 0x8000
        self.t0, self.sample0 = t0, sample0
        self.relocks += 1
        self.lost = 0

    def to_dict(self) -> dict:
        return {"on_arrival": self.on_arrival, "at_window_open": self.at_open, "timed_out": self.timed_out,
                "relocks": self.relocks, "renumbered": self.renumbered, "grid_shift_us": self.shift * 1e6}

    def drift(self) -> float:
        """s by which the rig's samples came later than the loop's nominal grid had them, in all."""
        return self.shift - self.renumbered * self.period

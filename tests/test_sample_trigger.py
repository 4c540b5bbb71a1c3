"""``[loop] trigger = "sample"`` (``--trigger sample``): the tick starts at the rig's sample's arrival.

- ``SampleLock``'s arithmetic, pure: the first grid, one correction, and the lock following a rig
  whose crystal is 0.5 % off through jittered arrivals;
- ``RigLink.wait_sample`` on a real pty pair (frames written from the other end, some from a
  thread while it waits), and ``CanTransport.wait`` on python-can's ``virtual`` interface;
- end to end: ``heli-rig`` in another process on a pty, ``heli-hil run --trigger sample`` against
  it at 1 kHz; the rig's own log (rig_rx.csv) shows each command applied when it landed, not at the
  next sample; a rig 0.4 % fast is followed; a rig at twice the loop's rate is refused;
- where there is no arrival to start on (the sim bus, lockstep or real time) the run falls back to
  the deadline and says so in one line; bad ``trigger`` / ``cpu_latency_us`` values are one-line errors.

No timing figure is a pass/fail threshold except generous sanity bounds (the machine is a noisy
2-core VM); the counts and the structure of what happened are asserted, and every bound on a
number from a run says why it is what it is.
"""
from __future__ import annotations

import csv
import json
import os
import random
import re
import select
import subprocess
import sys
import threading
import time
import uuid

import pytest

from drivers import protocol as P
from drivers.transport import CanTransport, open_can_bus, open_pty_master, open_transport
from heli_hil.cli import main
from heli_hil.sample_lock import LOCK_GAIN, LOCK_RATE_TOLERANCE, SampleLock
from heli_hil.rig_link import RigLink
from tests._procs import Child, clean_env, REPO
from tests._runs import RIGS, summary, telemetry, write_config

pytestmark = pytest.mark.timeout(120)   # the longest test here flies 5 s (with its rig's start and stop)

T = 1e-3   # s: the loop's period in the unit tests (1 kHz)


# --- SampleLock: pure arithmetic -------------------------------------------------------------------

@pytest.mark.parametrize("now,last,rig_period,n", [
    (10.0000, 10.0000, 1e-3, 1),     # at the last arrival: the next sample is the first due
    (10.0004, 10.0000, 1e-3, 1),     # part way into the rig's period
    (10.0035, 10.0000, 1e-3, 4),     # 3.5 rig periods late: samples 1..3 are behind us, 4 is next
    (10.0125, 10.0000, 1e-3, 13),    # a dozen periods and a half: n counts them
    (5.00251, 5.0, 1.0 / 1004.0, 3), # a rig off the loop's rate: its own period is the step
    (0.0, 0.0, 2e-3, 1),
])
def test_first_grid_puts_the_next_sample_mid_window(now, last, rig_period, n):
    t0, got = SampleLock.first_grid(now, last, rig_period, T)
    assert got == n
    expected_at = last + n * rig_period          # when the rig's n-th sample after the last is due
    assert expected_at > now                     # it is still ahead ...
    assert last + (n - 1) * rig_period <= now + 1e-12   # ... and it is the first one still ahead
    # window 0 is (t0 - T, t0]; the sample is due in its middle
    assert t0 == pytest.approx(expected_at + 0.5 * T, abs=1e-12)
    assert t0 - T < expected_at <= t0


def test_first_grid_random_combinations():
    rnd = random.Random(20261215)
    for _ in range(2000):
        rig_period = rnd.uniform(0.98e-3, 1.02e-3)
        last = rnd.uniform(0.0, 1000.0)
        now = last + rnd.uniform(0.0, 50 * rig_period)
        t0, n = SampleLock.first_grid(now, last, rig_period, T)
        due = last + n * rig_period
        assert n >= 1
        assert due > now - 1e-9 and last + (n - 1) * rig_period <= now + 1e-9, (now, last, rig_period, n)
        assert abs((t0 - 0.5 * T) - due) < 1e-9


def test_correct_moves_the_grid_by_gain_times_error_clamped_at_an_eighth():
    lock = SampleLock(T, t0=2.0, sample0=100)
    deadline = lock.t0 + 7 * T
    mid = deadline - 0.5 * T
    # exactly mid-window: nothing to correct
    lock.correct(mid, deadline)
    assert lock.t0 == 2.0 and lock.shift == 0.0
    # 40 us late: the grid follows by 1/16 of it
    lock.correct(mid + 40e-6, deadline)
    assert LOCK_GAIN == 1.0 / 16.0
    assert lock.t0 == pytest.approx(2.0 + 40e-6 / 16, abs=1e-15)
    assert lock.shift == pytest.approx(40e-6 / 16, abs=1e-15)
    # 60 us early: back by 1/16 of that
    before = lock.t0
    lock.correct(mid - 60e-6, deadline)
    assert lock.t0 - before == pytest.approx(-60e-6 / 16, abs=1e-15)
    # far off either way (a frame read 400 us late, one at the window's very edge): clamped to T/8
    before = lock.t0
    lock.correct(mid + 400e-6, deadline)
    assert lock.t0 - before == pytest.approx(LOCK_GAIN * T / 8, abs=1e-15)
    before = lock.t0
    lock.correct(mid - 0.5 * T, deadline)
    assert lock.t0 - before == pytest.approx(-LOCK_GAIN * T / 8, abs=1e-15)
    assert lock.shift == pytest.approx(lock.t0 - 2.0, abs=1e-15)   # shift is the total move
    assert lock.to_dict()["grid_shift_us"] == pytest.approx(lock.shift * 1e6)
    assert lock.to_dict().keys() == {"on_arrival", "at_window_open", "timed_out", "relocks", "renumbered",
                                     "grid_shift_us"}


@pytest.mark.parametrize("rig_hz", [1000.0, 1004.0, 995.0])
def test_rate_meter_sees_through_one_sided_delays_and_a_backlog(rig_hz):
    """Stamps late by a delay that is never negative (exponential, mean 300 us, one in 20 late by
    2-5 ms: a host just started, reads a tick late) after a backlog of 40 samples read at once (the
    loop feeds the newest sample of each read: one point, stamped at that read), across the 16-bit
    wrap: the least-delayed arrivals of each block give the rate to 0.05 % over 0.6 s, where one
    late endpoint alone would bias a two-point figure by up to (5 ms / 0.6 s) 0.8 %."""
    from heli_hil.sample_lock import RateMeter
    rng = random.Random(7)
    T, Tr = 1e-3, 1.0 / rig_hz
    m = RateMeter(T)
    m.add((0xFFF0 + 39) & 0xFFFF, 39 * Tr + 0.0004)   # the backlog's newest, read 0.4 ms after it came
    for i in range(40, 640):
        delay = rng.expovariate(1 / 300e-6) + (rng.uniform(2e-3, 5e-3) if rng.random() < 0.05 else 0.0)
        m.add((0xFFF0 + i) & 0xFFFF, i * Tr + delay)
    p = m.period(16, 0.5)
    assert p is not None
    assert p == pytest.approx(Tr, rel=5e-4), (1 / p, rig_hz)
    assert m.period(16, 10.0) is None         # not before the span asked for


def test_relock_puts_the_next_sample_mid_window_and_numbers_the_windows_from_it():
    """After a phase jump (a rig restarted, or one drifting faster than the lock slews) the grid is
    placed afresh on the newest arrival: the sample after it falls in the middle of window k + 1 and
    that window waits for it, whatever the grid and the numbering were before."""
    T = 1e-3
    lock = SampleLock(T, t0=0.37, sample0=1234)
    k, last_arrival, last_sample = 500, 0.9123, 0xFFFF   # across the 16-bit wrap as well
    lock.relock(k, last_arrival, last_sample)
    deadline = lock.t0 + (k + 1) * T
    assert deadline - T < last_arrival + T <= deadline                        # in window k + 1
    assert (last_arrival + T) - (deadline - 0.5 * T) == pytest.approx(0.0, abs=1e-12)  # its middle
    assert (lock.sample0 + k + 1) & 0xFFFF == 0                               # waiting for sample 0x10000
    assert lock.relocks == 1 and lock.lost == 0
    # the move is on the books: the grid's time by shift, its numbering by renumbered (signed, 16-bit)
    assert lock.shift == pytest.approx(lock.t0 - 0.37, abs=1e-12)
    assert lock.renumbered == ((0 - (k + 1)) - 1234 + 0x8000) % 0x10000 - 0x8000
    assert lock.to_dict()["renumbered"] == lock.renumbered


@pytest.mark.parametrize("ahead", [0, 3, -2, 40])
def test_a_relock_on_a_rig_that_kept_its_rate_leaves_the_drift_where_it_was(ahead):
    """A relock forced by a stall (the rig's numbering ``ahead`` of the grid's by a few samples, its
    phase unchanged): the grid's time and numbering both jump, but where a given rig sample is expected
    (``drift``) moves only by how late the arrival it was placed on came, so the rig's rate the flight
    reports stays the rig's."""
    T, rig0, first = 1e-3, 0.25, 0xFFF0   # the rig's i-th sample, numbered (first + i) & 0xFFFF, comes at rig0 + i T
    k = 500                                  # the tick that relocks: the numbering wraps on the way
    for late in (0.0, 180e-6):
        lock = SampleLock(T, t0=rig0 + 0.5 * T, sample0=first)   # window j waits for sample j, mid-window
        assert lock.drift() == 0.0
        i = k + ahead                        # the newest sample in, ``ahead`` of window k's
        lock.relock(k, rig0 + i * T + late, (first + i) & 0xFFFF)
        assert lock.drift() == pytest.approx(late, abs=1e-9), (ahead, late)
        # and window k + 1 waits for the sample after it, due mid-window (when it is not late)
        assert (lock.sample0 + k + 1) & 0xFFFF == (first + i + 1) & 0xFFFF
        assert lock.t0 + (k + 1) * T - 0.5 * T == pytest.approx(rig0 + (i + 1) * T + late, abs=1e-12)


@pytest.mark.parametrize("rate_error", [+0.005, -0.005], ids=["rig-0.5pct-fast", "rig-0.5pct-slow"])
def test_lock_follows_a_rig_off_the_loops_rate(rate_error):
    """Arrivals at a0 + i T_rig plus jitter, fed to correct() a tick as the loop does; the grid stays
    locked (every arrival in its window, the error inside T/8) and moves by N (T_rig - T) in all."""
    rnd = random.Random(7)
    t_rig = T / (1.0 + rate_error)       # a rig 0.5 % fast samples every T / 1.005
    jitter = 20e-6                       # s: uniform +-20 us on each arrival (a pty read, a busy host)
    a0 = 3.0
    arrivals = [a0 + i * t_rig + rnd.uniform(-jitter, jitter) for i in range(6000)]
    # the loop measured the rig's period while arming and starts from an arrival taken at a0
    t0, n = SampleLock.first_grid(a0 + 0.2 * t_rig, a0, t_rig, T)
    lock = SampleLock(T, t0, n)          # window k waits for sample n + k
    settle = 300                         # ticks: the lock's time constant is 16 ticks; the lag builds in ~5 of them
    errors, outside = [], 0
    N = len(arrivals) - n - 1
    for k in range(N):
        deadline = lock.t0 + k * T
        a = arrivals[n + k]
        if not deadline - T < a <= deadline:
            outside += 1                 # the loop would have timed out or started at the window's opening
        if a <= deadline:
            lock.correct(a, deadline)
        if k >= settle:
            errors.append(a - (deadline - 0.5 * T))
    assert outside == 0                  # locked from the first tick: +-20 us never crosses a window's edge
    # the steady phase error is the lag of a first-order lock, 16 r T (80 us for 0.5 %), plus the jitter:
    # inside the clamp at T/8 = 125 us, so no correction is ever clamped after settling
    lag = rate_error * T / LOCK_GAIN
    assert max(abs(e) for e in errors) < T / 8
    mean = sum(errors) / len(errors)
    assert mean == pytest.approx(-lag, abs=10e-6)   # the lag's sign and size (the jitter averages out)
    # the grid moved as the rig drifted: N (T_rig - T), off by the final lag and one jitter
    drift = N * (t_rig - T)
    assert abs(lock.shift - drift) < abs(lag) + 2 * jitter, (lock.shift, drift)
    assert (lock.shift < 0) == (rate_error > 0)


# --- RigLink.wait_sample on a real pty pair -------------------------------------------------------

@pytest.fixture
def pty_link():
    """(rig end: SerialTransport on the pty master, RigLink on the slave opened as heli-hil opens it)."""
    rig_tr, slave = open_pty_master()
    host_tr = open_transport(f"serial:{slave}")
    try:
        yield rig_tr, RigLink(host_tr), host_tr
    finally:
        host_tr.close()
        rig_tr.close()


def _enc(sample: int) -> tuple[int, bytes]:
    return P.ENCODERS, P.encode_encoders(10, -20, 30, sample)


def _later(delay: float, fn) -> threading.Thread:
    """Run ``fn`` after ``delay`` s on a thread; its start time is in .sent[0] afterwards."""
    def run():
        time.sleep(delay)
        th.sent.append(time.monotonic())
        fn()
    th = threading.Thread(target=run, daemon=True)
    th.sent = []
    th.start()
    return th


def _readable(tr, timeout: float = 2.0) -> None:
    """Block until the host's pty has bytes to read (without reading them)."""
    assert select.select([tr.port.fileno()], [], [], timeout)[0], "nothing arrived on the pty"


def test_wait_sample_there_at_the_first_read(pty_link):
    rig, link, host = pty_link
    rig.send(*_enc(41))
    _readable(host)
    t = time.monotonic()
    assert link.wait_sample(t + 0.5, 41) == 1
    assert time.monotonic() - t < 0.5             # did not wait the window out
    assert link.sample == 41 and link.new_sample and link.counts == (10, -20, 30)
    # a later sample than the one wanted satisfies it too
    rig.send(*_enc(45))
    _readable(host)
    assert link.wait_sample(time.monotonic() + 0.5, 43) == 1 and link.sample == 45


#: attempts at a frame sent 20 ms after the wait began that land in the wait: one lands before it only when
#: this thread was held off the CPU for those 20 ms before its first read, which ten in a row never are
DURING_WAIT_ATTEMPTS = 10


def test_wait_sample_arrives_during_the_wait(pty_link):
    rig, link, host = pty_link
    rig.send(*_enc(6))
    _readable(host)
    assert link.wait_sample(time.monotonic() + 0.5, 6) == 1
    for n in range(7, 7 + DURING_WAIT_ATTEMPTS):
        th = _later(0.020, lambda n=n: rig.send(*_enc(n)))
        t = time.monotonic()
        how = link.wait_sample(t + 2.0, n)
        back = time.monotonic()
        th.join(2)
        assert how in (1, 2) and link.sample == n      # taken (0: timed out)
        if how == 2:                                   # it came during the wait (1: there at the first read)
            break
    assert how == 2, "every attempt found the frame already in: this thread was never on the CPU in 20 ms"
    # it returned on the arrival: after the frame was written, before the end of its 2 s window (how
    # long after the write is the machine's: not bounded here)
    assert th.sent[0] <= back < t + 2.0
    # the sample is stamped by the read that brought it in: after it was written, before the return
    assert th.sent[0] <= link.sample_rx_time <= back


def test_wait_sample_times_out_after_the_time_asked(pty_link):
    rig, link, host = pty_link
    rig.send(*_enc(9))
    _readable(host)
    assert link.wait_sample(time.monotonic() + 0.5, 9) == 1
    for asked in (0.005, 0.050):
        t = time.monotonic()
        assert link.wait_sample(t + asked, 10) == 0
        took = time.monotonic() - t
        assert took >= asked - 0.001 and took < 1.0, (asked, took)   # honoured: not early, not stuck
    assert link.sample == 9
    # a deadline already past: no wait at all, and what was there is still taken
    rig.send(*_enc(10))
    _readable(host)
    assert link.wait_sample(time.monotonic() - 1.0, 10) == 1


def test_wait_sample_an_older_sample_does_not_start_the_tick_but_is_taken(pty_link):
    rig, link, host = pty_link
    rig.send(*_enc(20))
    _readable(host)
    assert link.wait_sample(time.monotonic() + 0.5, 20) == 1
    th = _later(0.020, lambda: rig.send(*_enc(21)))   # want - 1 arrives while waiting for 22
    t = time.monotonic()
    how = link.wait_sample(t + 0.200, 22)
    took = time.monotonic() - t
    th.join(2)
    assert how == 0                                   # 21 is not 22: the window ran out
    assert took >= 0.199 and took < 1.0               # it kept waiting after 21 came
    assert link.sample == 21 and link.new_sample      # ... and 21 was taken (held for the timed-out tick)
    assert link.missed == 0 and link.stale_samples == 0


def test_wait_sample_across_the_counter_wrap(pty_link):
    rig, link, host = pty_link
    rig.send(*_enc(0xFFFE))
    _readable(host)
    assert link.wait_sample(time.monotonic() + 0.5, 0xFFFE) == 1
    th = _later(0.010, lambda: rig.send(*_enc(0x0000)))   # 0xFFFF lost, 0 is later than 0xFFFF
    # taken as the sample waited for, whether it came during the wait (2) or, on a machine that held this
    # thread off the CPU past the sender's 10 ms, was there at its first read (1): a wrap read wrongly (0
    # taken as earlier than 0xFFFF) would wait the 2 s out and return 0
    assert link.wait_sample(time.monotonic() + 2.0, 0xFFFF) in (1, 2)
    th.join(2)
    assert link.sample == 0 and link.missed == 1


def test_serial_wait_keeps_a_partial_frame_waiting(pty_link):
    """Half a frame is not a frame: wait() goes on until the rest is in (or the time runs out)."""
    rig, link, host = pty_link
    from drivers.serial_framing import encode_frame
    data = encode_frame(*_enc(3))
    rig.port.write(data[:4])
    t = time.monotonic()
    assert host.wait(0.050) is False
    assert time.monotonic() - t >= 0.049
    th = _later(0.020, lambda: rig.port.write(data[4:]))
    assert host.wait(2.0) is True
    th.join(2)
    fid, payload, stamp = host.recv(0)
    assert fid == P.ENCODERS and P.decode_encoders(payload)[3] == 3 and stamp >= th.sent[0]


# --- CanTransport.wait on python-can's virtual interface -------------------------------------------

def test_can_wait_returns_at_its_deadline_on_a_flooded_bus():
    """A bus full of frames that are not the protocol's (extended IDs from another node): recv keeps
    draining up to MAX_DRAIN_REJECTS of them past its deadline to reach a protocol frame behind them;
    wait, which bounds a tick, does not.  With a deadline already reached each takes one frame off
    the queue before it looks at the clock: wait stops there, recv goes on."""
    import can
    channel = f"st-{uuid.uuid4().hex[:8]}"
    node = open_can_bus("virtual", channel)
    host = CanTransport(open_can_bus("virtual", channel), f"can:virtual:{channel}")
    try:
        for i in range(1000):
            node.send(can.Message(arbitration_id=0x1000 + i, is_extended_id=True, data=b"\x00"))
        assert host.wait(0.0) is False
        assert host.stats.rejected == 1                  # one frame looked at, then the deadline
        assert host.recv(0.0) is None
        assert host.stats.rejected == 1 + 1 + CanTransport.MAX_DRAIN_REJECTS
    finally:
        host.close()
        node.shutdown()


def test_can_wait_holds_the_frame_for_the_next_recv():
    channel = f"st-{uuid.uuid4().hex[:8]}"
    rig = CanTransport(open_can_bus("virtual", channel), f"can:virtual:{channel}")
    host = CanTransport(open_can_bus("virtual", channel), f"can:virtual:{channel}")
    try:
        t = time.monotonic()
        assert host.wait(0.050) is False                 # nothing on the bus: times out
        took = time.monotonic() - t
        assert took >= 0.049 and took < 1.0
        th = _later(0.020, lambda: rig.send(*_enc(77)))
        assert host.wait(2.0) is True
        back = time.monotonic()
        th.join(2)
        assert host.wait(0.0) is True                    # still held: readable at once
        fid, payload, arrival = host.recv(0)
        assert fid == P.ENCODERS and P.decode_encoders(payload)[3] == 77
        # its arrival time, on time.monotonic: after the send, no later than wait()'s return
        # (python-can's virtual bus stamps on the wall clock; 1 ms for the move onto monotonic)
        assert th.sent[0] - 0.001 <= arrival <= back + 0.001
        assert host.recv(0) is None                      # held once, returned once
        assert host.stats.rx == 1
        # RigLink over CAN: the same wait_sample
        link = RigLink(host)
        for n in range(78, 78 + DURING_WAIT_ATTEMPTS):   # (as in test_wait_sample_arrives_during_the_wait)
            th = _later(0.020, lambda n=n: rig.send(*_enc(n)))
            how = link.wait_sample(time.monotonic() + 2.0, n)
            th.join(2)
            assert how in (1, 2) and link.sample == n
            if how == 2:
                break
        assert how == 2
    finally:
        host.close()
        rig.close()


# --- end to end: heli-rig in another process on a pty ----------------------------------------------

def _rig(tmp_path, rate_hz: float) -> tuple[Child, str]:
    # the watchdog is not under test: a loaded machine stalling a process must not trip it
    cfg = tmp_path / "rig.toml"
    cfg.write_text((RIGS / "quanser.toml").read_text()
                   + f"\n[firmware]\nsample_rate_hz = {rate_hz}\nwatchdog_ms = 1000.0\n")
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(cfg), "--bus", "serial:pty",
                 "--log-dir", str(tmp_path / "rig")])
    bus = "serial:" + rig.wait_for_line("serial port", timeout=20).split()[-1]
    rig.wait_for_line("ready", timeout=20)
    return rig, bus


def _host(tmp_path, bus: str, duration: float, *args: str, stderr_path: str | None = None) -> Child:
    # stale_ticks: the host's stale-sample and status limits get what the rig's watchdog gets (0.5 s):
    # this is about the trigger, not about how long a loaded machine may hold a process off the CPU
    cfg = write_config(tmp_path, duration=duration, extra="[safety]\nstale_ticks = 500\n")
    return Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", bus, "--rate", "1000",
                  "--trigger", "sample", "--log-dir", str(tmp_path / "host"), *args], stderr_path=stderr_path)


def _fly(tmp_path, rig_rate: float, duration: float) -> dict:
    rig, bus = _rig(tmp_path, rig_rate)
    err = tmp_path / "host.stderr"   # the child writes it itself: complete once it has exited
    try:
        host = _host(tmp_path, bus, duration, stderr_path=str(err))
        try:
            code = host.proc.wait(timeout=duration + 60)
        finally:
            host.terminate()
    finally:
        rig.terminate()
    return {"code": code, "stderr": err.read_text(errors="replace"), "host": tmp_path / "host",
            "rig": tmp_path / "rig"}


def test_a_rate_skewed_by_a_host_held_off_is_measured_again_and_flown(tmp_path):
    """The rig's frames held 20 ms on their way to the host for the host's first 0.2 s (a relay between
    them: a host or link held off the CPU through the first block of arrivals, then prompt again), so
    that the first measurement of the rig's rate is 4 % fast, beyond the tolerance: it is set aside and
    measured again, and the flight flies on the second, within the tolerance; summary.json says both."""
    rig, bus = _rig(tmp_path, 1000.0)
    try:
        relay = Child([sys.executable, "-m", "heli_hil.bench.relay", "--rig", bus.split(":", 1)[1],
                       "--hold-to-host", "0.2,0.02", "--log-dir", str(tmp_path / "relay")])
        try:
            port = relay.wait_for_line("serial port", timeout=20).split()[-1]
            relay.wait_for_line("ready", timeout=20)
            cfg = write_config(tmp_path, duration=2.0, extra="[safety]\nstale_ticks = 500\narm_timeout_s = 20\n")
            err = tmp_path / "host.stderr"
            host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", f"serial:{port}",
                          "--rate", "1000", "--trigger", "sample", "--log-dir", str(tmp_path / "host")],
                         stderr_path=str(err))
            try:
                assert host.proc.wait(timeout=80) == 0, err.read_text(errors="replace")
            finally:
                host.terminate()
        finally:
            relay.terminate()
    finally:
        rig.terminate()
    tr = summary(tmp_path / "host")["timing"]["trigger"]
    assert tr["used"] == "sample", tr
    # 20 ms over the 0.5 s span the rate is measured over: 4 % fast (the bound: the tolerance, 0.5 %)
    assert tr["rig_rate_hz_set_aside"] > 1000.0 * (1.0 + LOCK_RATE_TOLERANCE), tr
    assert abs(tr["rig_rate_hz_arming"] / 1000.0 - 1.0) <= LOCK_RATE_TOLERANCE, tr


def _nonblank(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


@pytest.fixture(scope="module")
def flight_1k(tmp_path_factory):
    """One 5 s flight at 1 kHz, rig sampling at 1 kHz, --trigger sample (shared by the tests below)."""
    return _fly(tmp_path_factory.mktemp("sample1k"), 1000.0, 5.0)


def test_sample_trigger_flight_accounts_for_every_tick(flight_1k):
    f = flight_1k
    assert f["code"] == 0, f["stderr"]
    s = summary(f["host"])
    assert s["exit_reason"] == "duration" and s["faults"] == []
    tm = s["timing"]
    tr = tm["trigger"]
    assert tr["requested"] == "sample" and tr["used"] == "sample"
    # every tick flown was started one of three ways, and every period was flown or counted missed
    assert tr["on_arrival"] + tr["at_window_open"] + tr["timed_out"] == tm["ticks"], tr
    assert tm["expected"] == 5000 and tm["ticks"] + tm["missed"] == tm["expected"], tm
    assert tm["ticks"] > 0                               # it did fly
    # Timed out: only a sample later than half a period (the grid puts arrivals mid-window) or one
    # lost; on a point-to-point pty nothing is lost, so it takes the rig or the host held off the CPU
    # for > 0.5 ms: how often that happens is this machine's, a figure of heli-hil bench (loop.realtime:
    # timed_out and the trigger's counts, sample trigger at 1 kHz), not a bound here.  That arrivals do
    # start ticks is the trigger's mechanism: a grid off by half a period would start none.
    assert tr["on_arrival"] > 0, tr
    # Relocks: none on a quiet machine, but a rig or host process held off the CPU for a few periods
    # (three ticks in a row seeing samples, not their own) is placed afresh, as designed; how often is
    # the machine's.  What holds either way is the rate the lock followed (relocks on the books).
    # the rig's rate as the lock followed it: the rig samples at 1000 Hz on the same CLOCK_MONOTONIC
    # (0.1 %: the grid's final phase error over 5000 ticks is well under 0.1 us a tick)
    assert tr["rig_rate_hz"] == pytest.approx(1000.0, rel=1e-3)
    # while arming: within the tolerance, or the flight would have been refused (it flew)
    assert tr["rig_rate_hz_arming"] == pytest.approx(1000.0, rel=LOCK_RATE_TOLERANCE)
    assert tm["cpu_latency_us"] == 0                     # [loop] cpu_latency_us default
    # the loop sleeps to each window and waits on the line: it uses some of one core, never more
    # than the process's threads could (the scope and log flushes are off or in this thread)
    assert 0.0 < tm["flight_cpu_pct"] <= 100.0 * (os.cpu_count() or 1), tm["flight_cpu_pct"]
    assert tm["gc"] == {"frozen": True, "disabled": True, "cycles_after": 0}   # the loop makes no cycles
    # a point-to-point line drops nothing, and every frame the host sent reached the rig
    rs = json.loads((f["rig"] / "rig_summary.json").read_text())
    assert s["frames"]["missed"] == 0 and s["frames"]["rejected"] == 0
    assert rs["counters"]["rx"] == s["frames"]["tx"]
    assert rs["counters"]["watchdog_trips"] == 0 and rs["counters"]["replayed"] == 0


def test_sample_trigger_telemetry_starts_at_flight_time_zero(flight_1k):
    """The first tick starts in window 0, before its deadline: the flight clock must not go negative
    (telemetry.mcap's log times are unsigned: a negative t made writing it fail)."""
    f = flight_1k
    assert f["code"] == 0
    rows = telemetry(f["host"])
    ts = [r["t"] for r in rows]
    assert ts[0] >= 0.0, ts[:3]
    assert all(b > a for a, b in zip(ts, ts[1:]))        # monotonic
    # The last tick's time is where its window is: tick k starts no earlier than its window's opening
    # (deadline_k - T) and less than a period after its deadline (later, the loop skips periods); on
    # the flight's clock (origin: window 0's opening) deadline_k is (k + 1) T + the grid's shift so far.
    # So t in [k T + shift, (k + 2) T + shift), with k the last tick's period from timing.csv and shift the
    # grid's final one (the last tick's own correction, at most LOCK_GAIN T / 8, is after its t; a relock
    # on the last tick would move it further: 3 ticks in a row must have lost their samples for one).  Where k
    # is -- how many periods at the end were lost -- is the machine's; the telemetry's t has 1 us resolution.
    s = summary(f["host"])
    with open(f["host"] / "timing.csv", newline="") as fh:
        k = int(list(csv.DictReader(fh))[-1]["tick"])
    shift = s["timing"]["trigger"]["grid_shift_us"] * 1e-6   # the grid's move in all, relocks included
    slack = LOCK_GAIN * T / 8 + 2e-6
    assert k * T + shift - slack <= ts[-1] < (k + 2) * T + shift + slack, (ts[-1], k, shift)
    assert (f["host"] / "telemetry.mcap").stat().st_size > 0
    assert _nonblank(f["stderr"]) == [], f["stderr"]     # nothing to say about a clean flight


def test_rig_applies_each_command_when_it_lands(flight_1k):
    """rig_rx.csv: a MotorCommand's rig time of application minus the rig time of the sample it was
    computed from (its ``ref``, looked up in rig_log.csv) is under one rig period: the rig took it in
    as it arrived.  A rig that drained its line once a period (the old one) applies every command at
    the next sample boundary, one period or more after its sample."""
    f = flight_1k
    assert f["code"] == 0
    with open(f["rig"] / "rig_log.csv", newline="") as fh:
        sample_t = {int(r["sample"]): float(r["t"]) for r in csv.DictReader(fh)}
    with open(f["rig"] / "rig_rx.csv", newline="") as fh:
        cmds = [r for r in csv.DictReader(fh) if r["frame"] == "MotorCommand" and r["verdict"] == "applied"]
    s = summary(f["host"])
    assert len(cmds) >= s["timing"]["ticks"]              # one a tick (and the safe stop's 0 V)
    T_rig = 1e-3
    # rig_log's t is the sample's instant on the rig clock, k T (the rig publishes it at or just
    # after that instant, so a delay measured from it is an upper bound)
    assert all(abs(sample_t[k] - k * T_rig) < 1e-6 for k in list(sample_t)[:100])
    delays = sorted(float(r["t"]) - sample_t[int(r["d"]) & 0xFFFF] for r in cmds
                    if int(r["d"]) in sample_t)
    assert len(delays) >= 0.99 * len(cmds)               # (sample counters do not wrap in 5 s)
    assert delays[0] > 0.0                                # causal: after the sample it was computed from
    # A rig that takes its line in only at its samples applies a command computed from sample k at
    # sample k + 1 at the earliest: every delay >= one period.  Taken as it lands, a command can be
    # applied before the next sample; at least one of the thousands here is (how many -- pty both ways
    # and a tick's compute, ~0.1-0.4 ms here -- is the machine's: heli-hil bench, loop.realtime's
    # rig_latency, the same sample-to-applied time on the rig's clock).
    assert delays[0] < T_rig, delays[:5]
    median = delays[len(delays) // 2]
    print(f"sample to applied (rig clock): median {median * 1e6:.0f} us, "
          f"{100.0 * sum(1 for d in delays if d < T_rig) / len(delays):.1f} % before the next sample")


def test_rig_4_per_mille_fast_is_followed(tmp_path):
    duration, rig_rate = 4.0, 1004.0
    f = _fly(tmp_path, rig_rate, duration)
    assert f["code"] == 0, f["stderr"]
    s = summary(f["host"])
    assert s["exit_reason"] == "duration"
    rs = json.loads((f["rig"] / "rig_summary.json").read_text())
    assert rs["sample_rate_hz"] == rig_rate
    tm, tr = s["timing"], s["timing"]["trigger"]
    assert tr["used"] == "sample"
    assert tr["on_arrival"] + tr["at_window_open"] + tr["timed_out"] == tm["ticks"]
    assert tm["ticks"] + tm["missed"] == tm["expected"] == 4000
    assert tr["on_arrival"] > 0, tr                      # as at 1000 Hz (how many timed out: the bench's)
    # the rig and the host share CLOCK_MONOTONIC, so the rig's true rate is 1004 Hz on the host's clock;
    # the figure is 1 / (T + shift / N): 0.1 % is 1 us a tick, the grid's phase at the end is off by
    # well under 1 ms in all, < 0.25 us a tick over 4000
    assert tr["rig_rate_hz"] == pytest.approx(rig_rate, rel=1e-3), tr
    n = tm["ticks"] + tm["missed"]
    drift_us = n * (1.0 / rig_rate - 1.0 / 1000.0) * 1e6    # ~ -15.9 ms: the rig's samples come earlier
    # 0.4 % is within what the lock slews: relocks come only from a process held off the CPU, and each is
    # on the books (renumbered), so the grid's drift against the rig's numbering is the rig's either way
    followed_us = tr["grid_shift_us"] - tr["renumbered"] * 1e3
    assert followed_us < 0                                  # the sign of the drift
    # size: within 1 ms of it (6 %): the lock's lag (16 x 0.4 % of a period = 64 us), the grid's start
    # from one arrival stamped up to a few hundred us late, and what a stall near the end left to catch up
    assert abs(followed_us - drift_us) < 1000.0, (tr, drift_us)


@pytest.mark.parametrize("rig_rate", [2000.0, 1012.0], ids=["twice", "1.2pct-fast"])
def test_rig_off_the_loops_rate_is_refused_before_it_is_armed(tmp_path, rig_rate):
    """Twice the loop's rate (a rig configured for another one), and 1.2 % off (an RC oscillator:
    more than the lock could follow, 0.78 %): refused while arming, the rig never armed."""
    f = _fly(tmp_path, rig_rate, 2.0)
    assert f["code"] == 1, f["stderr"]
    s = summary(f["host"])
    assert s["exit_reason"] == "fault: trigger"
    assert [x["kind"] for x in s["faults"]] == ["trigger"]
    assert s["faults"][0]["phase"] == "arming"
    assert s["timing"]["ticks"] == 0                      # nothing flown
    rs = json.loads((f["rig"] / "rig_summary.json").read_text())
    assert rs["counters"]["arms"] == 0                    # the rig's own count: never armed
    lines = _nonblank(f["stderr"])
    assert len(lines) == 1, lines
    assert "Traceback" not in f["stderr"]
    line = lines[0]
    assert "1000 Hz" in line                              # the loop's rate
    m = re.search(r"samples at ([0-9.]+) Hz", line)       # the rig's, as measured while arming
    # refused because the rate measured while arming is beyond the tolerance, on the rig's side (fast):
    # the rule the refusal follows.  How close the figure is to the rig's true rate depends on how late
    # this machine read the least-delayed arrivals of the first and last blocks: printed, not bounded.
    assert m and float(m.group(1)) > 1000.0 * (1.0 + LOCK_RATE_TOLERANCE), line
    print(f"rig at {rig_rate:g} Hz measured while arming at {m.group(1)} Hz")
    assert 'trigger = "deadline"' in line                 # and what to do about it


# --- where there is no arrival to trigger on: the sim bus --------------------------------------------

@pytest.mark.parametrize("clock,why", [("lockstep", "simulated time"), ("realtime", "cannot wait")])
def test_sample_trigger_falls_back_to_the_deadline_on_the_sim_bus(tmp_path, clock, why):
    cfg = write_config(tmp_path, duration=1.0, extra='trigger = "sample"\n')
    p = subprocess.run([sys.executable, "-m", "heli_hil", "run", str(cfg), "--clock", clock,
                        "--log-dir", str(tmp_path / "host")],
                       cwd=str(REPO), env=clean_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    s = summary(tmp_path / "host")
    assert s["exit_reason"] == "duration"
    assert s["timing"]["clock"] == clock
    tr = s["timing"]["trigger"]
    assert tr == {"requested": "sample", "used": "deadline"}   # no lock, so no lock's counters
    assert s["timing"]["ticks"] + s["timing"]["missed"] == s["timing"]["expected"]
    lines = _nonblank(p.stderr)
    assert len(lines) == 1, lines
    assert 'trigger = "sample"' in lines[0] and why in lines[0] and "deadline" in lines[0], lines[0]
    assert "Traceback" not in p.stderr


# --- configuration errors ---------------------------------------------------------------------------

@pytest.mark.parametrize("line,mention", [
    ('trigger = "bogus"', "trigger"),
    ("cpu_latency_us = -1", "cpu_latency_us"),
    ('cpu_latency_us = "zero"', "cpu_latency_us"),
    ("cpu_latency_us = true", "cpu_latency_us"),
    ("cpu_latency_us = 2000000001", "cpu_latency_us"),
    ("cpu_latency_us = 1.5", "cpu_latency_us"),
], ids=["trigger-bogus", "latency-negative", "latency-string", "latency-true", "latency-too-big",
        "latency-float"])
def test_bad_loop_values_are_one_line_errors(tmp_path, capsys, line, mention):
    cfg = write_config(tmp_path, duration=1.0, extra=line + "\n")
    for argv in (["check-config", str(cfg)], ["run", str(cfg), "--log-dir", str(tmp_path / "logs")]):
        code = main(argv)
        out, err = capsys.readouterr()
        assert code == 2, (argv, err)
        lines = _nonblank(err)
        assert len(lines) == 1 and mention in lines[0], lines
        assert "Traceback" not in err
    assert not (tmp_path / "logs" / "summary.json").exists()   # refused before anything flew


def test_bad_trigger_on_the_command_line(tmp_path):
    cfg = write_config(tmp_path, duration=1.0)
    p = subprocess.run([sys.executable, "-m", "heli_hil", "run", str(cfg), "--trigger", "bogus",
                        "--log-dir", str(tmp_path / "logs")],
                       cwd=str(REPO), env=clean_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    lines = _nonblank(p.stderr)
    assert len(lines) == 1 and "--trigger" in lines[0] and "bogus" in lines[0], lines
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize("line", ["cpu_latency_us = false", "cpu_latency_us = 0", "cpu_latency_us = 2000000000",
                                  'trigger = "sample"', 'trigger = "deadline"'])
def test_good_loop_values_are_accepted(tmp_path, capsys, line):
    cfg = write_config(tmp_path, duration=1.0, extra=line + "\n")
    assert main(["check-config", str(cfg)]) == 0
    out, err = capsys.readouterr()
    assert "ok" in out and _nonblank(err) == []


def test_sample_trigger_over_the_can_hub(tmp_path, can_hub):
    """CanTransport.wait on both sides: heli-rig and the host as two clients of a python-can-remote
    hub on 127.0.0.1, the rig sampling at 500 Hz, the host at 500 Hz with --trigger sample."""
    bus = f"can:remote:{can_hub}"
    cfg = tmp_path / "rig.toml"
    cfg.write_text((RIGS / "quanser.toml").read_text()
                   + "\n[firmware]\nsample_rate_hz = 500.0\nwatchdog_ms = 1000.0\n")
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(cfg), "--bus", bus,
                 "--log-dir", str(tmp_path / "rig")])
    try:
        rig.wait_for_line("ready", timeout=20)
        hcfg = write_config(tmp_path, duration=4.0, extra="[safety]\nstale_ticks = 250\n")
        host = Child([sys.executable, "-m", "heli_hil", "run", str(hcfg), "--bus", bus, "--rate", "500",
                      "--trigger", "sample", "--log-dir", str(tmp_path / "host")])
        try:
            assert host.proc.wait(timeout=60) == 0, host.stderr_text()
        finally:
            host.terminate()
    finally:
        rig.terminate()
    s = summary(tmp_path / "host")
    tm, tr = s["timing"], s["timing"]["trigger"]
    assert s["exit_reason"] == "duration" and tr["used"] == "sample", tr
    assert tr["on_arrival"] + tr["at_window_open"] + tr["timed_out"] == tm["ticks"], tr
    assert tm["ticks"] + tm["missed"] == tm["expected"] == 2000, tm
    # the hub relays every frame through its own process (a websocket each way): more jitter than a
    # pty, still arrivals that start ticks (how many time out is the machine's and the hub's)
    assert tr["on_arrival"] > 0, tr
    # The rate the lock followed: the grid moves at most LOCK_GAIN x an eighth of a period a tick, so the
    # figure (1 / (T + shift / N)) is within LOCK_GAIN / 8 (0.78 %) of the loop's period whatever the
    # arrivals did, and a rig at the loop's rate is followed to within what the hub's delays drifted over
    # the flight -- the hub's and this machine's (measured: 500.5 Hz once under load), printed
    assert tr["rig_rate_hz"] == pytest.approx(500.0, rel=LOCK_GAIN / 8), tr
    print(f"over the hub: the lock followed the 500 Hz rig at {tr['rig_rate_hz']:.2f} Hz")

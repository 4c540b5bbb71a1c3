"""RigFirmware in-process with exact simulated times: the rig microcontroller's rules of the DBC.

Deterministic: the firmware has no clock of its own, so every time here is the
rig time passed in, and the watchdog trips exactly after its configured time.
"""
from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings, strategies as st

from drivers import protocol as P
from firmware_sim.firmware import RigFirmware, RigLog
from firmware_sim.injection import Injection
from heli_plant.models import make_plant
from heli_plant.params import RigConfigError, RigParams
from firmware_sim.rig_config import FirmwareConfig, load_rig_config

#: every test here runs on both firmware cores, the Python and the C one (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("firmware_core")

T = 0.001  # default sample period


def make_fw(model: str = "paper-linear", log=None, injection=None, **fw) -> RigFirmware:
    return RigFirmware(make_plant(RigParams(model=model)), FirmwareConfig(**fw), injection, log)


def statuses(frames):
    return [P.decode_rig_status(p) for fid, p in frames if fid == P.RIG_STATUS]


def last_status(fw: RigFirmware, now: float):
    """The RigStatus the firmware would send now (forces one by running to the next status instant)."""
    st_ = statuses(fw.advance(now))
    return st_[-1] if st_ else None


def arm(fw: RigFirmware, now: float) -> None:
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_ARM, 1), now)


def cmd(fw: RigFirmware, vf: float, vb: float, seq: int, now: float, ref: int = 0) -> None:
    fw.receive(P.MOTOR_COMMAND, P.encode_motor_command(vf, vb, seq, ref), now)


# --- arming and voltages -------------------------------------------------------------

def test_motors_stay_at_zero_volts_until_armed():
    fw = make_fw()
    fw.advance(0.0)
    cmd(fw, 10.0, 10.0, 1, 0.001)
    frames = fw.advance(0.010)
    assert fw.voltages == (0.0, 0.0)
    assert fw.counters.ignored_disarmed == 1 and fw.counters.applied == 0
    assert all(not (s[0] & P.FLAG_ARMED) for s in statuses(frames))


def test_arm_then_command_is_applied_whatever_its_first_seq():
    fw = make_fw()
    fw.advance(0.0)
    arm(fw, 0.001)
    assert fw.armed and fw.flags & P.FLAG_ARMED
    cmd(fw, 7.0, 6.5, 40000, 0.002)  # any seq is accepted as the first after arm
    assert fw.voltages == (7.0, 6.5)
    assert fw.counters.applied == 1
    flags, fault, applied_seq, *_ = statuses(fw.advance(0.020))[-1]  # the periodic status at 20 ms
    assert flags & P.FLAG_ARMED and fault == P.FAULT_NONE and applied_seq == 40000


def test_voltage_clamped_to_v_limit_with_flag_while_clamping():
    fw = make_fw()
    fw.advance(0.0)
    arm(fw, 0.0)
    cmd(fw, 30.0, -30.0, 1, 0.001)
    assert fw.voltages == (24.0, -24.0)
    assert statuses(fw.advance(0.001))[-1][0] & P.FLAG_CLAMPED  # sent at once on the change
    cmd(fw, 10.0, 5.0, 2, 0.002)
    assert fw.voltages == (10.0, 5.0)
    assert not statuses(fw.advance(0.002))[-1][0] & P.FLAG_CLAMPED
    assert fw.counters.clamped == 1


def test_v_limit_is_configurable():
    fw = make_fw(v_limit=12.0)
    fw.advance(0.0)
    arm(fw, 0.0)
    cmd(fw, 20.0, 11.0, 1, 0.001)
    assert fw.voltages == (12.0, 11.0) and fw.flags & P.FLAG_CLAMPED


def test_disarm_drops_to_zero_volts():
    fw = make_fw()
    arm(fw, 0.0)
    cmd(fw, 8.0, 8.0, 1, 0.001)
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_DISARM, 2), 0.002)
    assert fw.voltages == (0.0, 0.0) and not fw.armed


# --- watchdog -----------------------------------------------------------------------

@pytest.mark.parametrize("watchdog_ms", [50.0, 30.0])
def test_watchdog_trips_exactly_after_configured_time(watchdog_ms):
    fw = make_fw(watchdog_ms=watchdog_ms)
    arm(fw, 0.0)
    cmd(fw, 8.0, 8.0, 1, 0.010)
    trip = 0.010 + watchdog_ms / 1000.0
    fw.advance(trip - T)  # one sample before: still armed
    assert fw.armed and fw.voltages == (8.0, 8.0)
    frames = fw.advance(trip)
    assert fw.watchdog_tripped and not fw.armed and fw.voltages == (0.0, 0.0)
    flags, fault, *_ = statuses(frames)[-1]  # RigStatus at once, on the trip sample
    assert flags & P.FLAG_WATCHDOG and not flags & P.FLAG_ARMED and fault == P.FAULT_WATCHDOG
    assert fw.counters.watchdog_trips == 1


def test_heartbeat_feeds_watchdog_and_replayed_command_does_not():
    fw = make_fw()
    arm(fw, 0.0)
    cmd(fw, 8.0, 8.0, 100, 0.0)
    for i in range(1, 10):  # heartbeats every 20 ms for 180 ms: no trip
        fw.receive(P.HOST_HEARTBEAT, P.encode_host_heartbeat(i, P.HOST_FLYING), i * 0.020)
        fw.advance(i * 0.020)
    assert fw.armed and not fw.watchdog_tripped
    last_feed = 0.180
    cmd(fw, 9.0, 9.0, 99, 0.200)  # backwards seq: dropped, does not feed
    fw.advance(last_feed + 0.050)
    assert fw.watchdog_tripped and fw.counters.replayed == 1


def test_watchdog_does_not_run_while_disarmed():
    fw = make_fw()
    fw.advance(1.0)
    assert not fw.watchdog_tripped and fw.counters.watchdog_trips == 0


def test_rearm_refused_after_watchdog_until_reset():
    fw = make_fw()
    arm(fw, 0.0)
    fw.advance(0.100)
    assert fw.watchdog_tripped
    arm(fw, 0.101)
    assert not fw.armed and fw.counters.arm_refused == 1
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_RESET, 3), 0.102)
    assert not fw.watchdog_tripped and not fw.armed  # reset clears the latch, stays disarmed
    assert statuses(fw.advance(0.102))[-1][1] == P.FAULT_NONE
    arm(fw, 0.103)
    assert fw.armed


# --- emergency stop -------------------------------------------------------------------

def test_estop_zero_volts_at_once_and_latched():
    fw = make_fw()
    arm(fw, 0.0)
    cmd(fw, 9.0, 9.0, 1, 0.001)
    fw.receive(P.ESTOP, P.encode_estop(7), 0.0015)
    assert fw.voltages == (0.0, 0.0) and not fw.armed and fw.estop_latched  # before any further sample
    flags, fault, *_ = statuses(fw.advance(0.0015))[-1]
    assert flags & P.FLAG_ESTOP and fault == P.FAULT_ESTOP
    arm(fw, 0.002)
    cmd(fw, 9.0, 9.0, 2, 0.003)
    assert not fw.armed and fw.voltages == (0.0, 0.0) and fw.counters.arm_refused == 1
    fw.advance(1.0)
    assert fw.estop_latched  # latched: time does not clear it
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_RESET, 4), 1.0)
    arm(fw, 1.001)
    assert fw.armed and fw.counters.estops == 1


def test_estop_with_wrong_magic_is_not_understood():
    fw = make_fw()
    arm(fw, 0.0)
    fw.receive(P.ESTOP, bytes((0x55, 0)), 0.001)
    assert fw.armed and not fw.estop_latched and fw.counters.rejected == 1


# --- not understood, replayed, foreign ------------------------------------------------------

def test_enable_with_wrong_key_or_unknown_command_is_rejected():
    fw = make_fw()
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_ARM, 1, key=0x5A), 0.0)
    fw.receive(P.ENABLE, P.encode_enable(7, 2), 0.0)
    assert not fw.armed and fw.counters.rejected == 2


def test_backwards_seq_and_duplicates_are_counted_as_replayed_and_dropped():
    fw = make_fw()
    arm(fw, 0.0)
    cmd(fw, 5.0, 5.0, 10, 0.001)
    cmd(fw, 9.0, 9.0, 9, 0.002)    # behind
    cmd(fw, 5.0, 5.0, 10, 0.003)   # the applied frame again, byte for byte (CAN double reception)
    assert fw.voltages == (5.0, 5.0) and fw.counters.replayed == 2
    assert fw.counters.behind == 1 and fw.counters.duplicates == 1
    cmd(fw, 6.0, 6.0, 11, 0.004)
    assert fw.voltages == (6.0, 6.0) and fw.armed and not fw.second_sender
    *_, rejected, replayed = statuses(fw.advance(0.020))[-1]
    assert replayed == 2 and rejected == 0


def test_seq_wraps_modulo_2_16():
    fw = make_fw()
    arm(fw, 0.0)
    cmd(fw, 5.0, 5.0, 0xFFFF, 0.001)
    cmd(fw, 6.0, 6.0, 0, 0.002)  # ahead across the wrap
    assert fw.voltages == (6.0, 6.0) and fw.counters.replayed == 0


def test_only_the_window_ahead_is_applied():
    fw = make_fw()
    arm(fw, 0.0)
    cmd(fw, 5.0, 5.0, 100, 0.001)
    cmd(fw, 6.0, 6.0, 100 + P.SEQ_WINDOW, 0.002)        # the far edge of the window: applied
    assert fw.voltages == (6.0, 6.0)
    cmd(fw, 7.0, 7.0, 100 + 2 * P.SEQ_WINDOW + 1, 0.003)  # one past it: dropped
    assert fw.voltages == (6.0, 6.0) and fw.counters.out_of_window == 1 and fw.counters.applied == 2
    cmd(fw, 7.5, 7.5, 100 + P.SEQ_WINDOW + 1, 0.004)      # the next one of the armed sequence
    assert fw.voltages == (7.5, 7.5) and fw.armed


def test_one_rogue_frame_30000_ahead_does_not_take_the_rig():
    """The frame the issue measured: 15 V with a counter 30,000 ahead.  Dropped, and the host's own
    commands keep being applied after it (with the half-range check they were all dropped)."""
    fw = make_fw(model="full")
    arm(fw, 0.0)
    t = 0.0
    for seq in range(1, 51):
        t = seq * 0.002
        cmd(fw, -2.0, -2.0, seq, t)
        fw.advance(t)
    cmd(fw, 15.0, 15.0, 50 + 30000, t + 0.001)
    assert fw.voltages == (-2.0, -2.0) and fw.counters.out_of_window == 1
    for seq in range(51, 200):
        t = seq * 0.002
        cmd(fw, -2.0, -3.0, seq, t)
        fw.advance(t)
        assert fw.voltages == (-2.0, -3.0)
    assert fw.armed and not fw.second_sender and fw.counters.applied == 199
    flags, fault, applied_seq, *_ , replayed = statuses(fw.advance(0.420))[-1]
    assert applied_seq == 199 and replayed == 1 and fault == P.FAULT_NONE
    assert not flags & P.FLAG_SECOND_SENDER


def test_one_seq_with_two_payloads_is_a_second_sender_latched_until_reset():
    fw = make_fw()
    arm(fw, 0.0)
    cmd(fw, 5.0, 5.0, 10, 0.001)
    cmd(fw, 18.0, 18.0, 11, 0.0012)   # a rogue one ahead: nothing tells it from the host's yet
    assert fw.voltages == (18.0, 18.0)
    cmd(fw, 5.0, 5.0, 11, 0.003)      # the host's 11: the same counter, another payload
    assert fw.second_sender and not fw.armed and fw.voltages == (0.0, 0.0)
    flags, fault, *_ = statuses(fw.advance(0.003))[-1]   # said at once
    assert flags & P.FLAG_SECOND_SENDER and not flags & P.FLAG_ARMED and fault == P.FAULT_SECOND_SENDER
    cmd(fw, 18.0, 18.0, 12, 0.004)
    assert fw.voltages == (0.0, 0.0)
    arm(fw, 0.005)
    assert not fw.armed and fw.counters.arm_refused == 1     # latched: re-arming needs a reset
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_RESET, 2), 0.006)
    assert not fw.second_sender and not fw.flags & P.FLAG_SECOND_SENDER
    arm(fw, 0.007)
    cmd(fw, 4.0, 4.0, 500, 0.008)
    assert fw.armed and fw.voltages == (4.0, 4.0) and fw.counters.second_senders == 1


def test_foreign_counters_interleaved_with_the_armed_one_are_a_second_sender():
    fw = make_fw()
    arm(fw, 0.0)
    for i in range(1, 10):
        t = i * 0.002
        cmd(fw, 6.0, 6.0, 100 + i, t)              # the host
        cmd(fw, 12.0, 12.0, 40000 + i, t + 0.001)  # another sender's own sequence: always out of the window
        assert fw.voltages != (12.0, 12.0)         # never applied
        if i < 3:
            assert fw.armed and not fw.second_sender and fw.voltages == (6.0, 6.0), i
    assert fw.second_sender and not fw.armed and fw.voltages == (0.0, 0.0)
    assert fw.counters.second_senders == 1 and fw.counters.out_of_window == 3


def test_a_burst_of_stale_frames_or_rare_strays_is_no_second_sender():
    fw = make_fw()
    arm(fw, 0.0)
    cmd(fw, 6.0, 6.0, 1000, 0.001)
    for k, seq in enumerate((990, 995, 999, 20000, 5)):   # a burst, nothing applied between them
        cmd(fw, 9.0, 9.0, seq, 0.002 + k * 1e-4)
    seq, t = 1000, 0.01
    for stray in range(5):                                # one stray frame a second among the host's
        for _ in range(500):
            seq += 1
            t += 0.002
            cmd(fw, 6.0, 6.0, seq, t)
        cmd(fw, 9.0, 9.0, seq + 5000, t + 0.001)
    assert fw.armed and not fw.second_sender and fw.counters.replayed == 10


def test_arm_starts_a_fresh_sequence_window():
    fw = make_fw()
    arm(fw, 0.0)
    cmd(fw, 5.0, 5.0, 30000, 0.001)
    cmd(fw, 6.0, 6.0, 1, 0.002)           # out of the window
    assert fw.voltages == (5.0, 5.0)
    arm(fw, 0.003)                        # already armed: still a fresh window
    assert fw.armed
    cmd(fw, 6.0, 6.0, 1, 0.004)
    assert fw.voltages == (6.0, 6.0) and fw.counters.applied == 2
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_DISARM, 2), 0.005)
    arm(fw, 0.006)
    cmd(fw, 7.0, 7.0, 50000, 0.007)       # after disarm and arm, too
    assert fw.voltages == (7.0, 7.0)


def test_idle_or_stuck_heartbeats_do_not_feed_the_watchdog():
    """The issue's hole: a rig armed at 15 V, every command dropped, heartbeats coming: it must trip."""
    for state, step in ((P.HOST_IDLE, 1), (P.HOST_FLYING, 0)):   # idle advancing; flying but stuck
        fw = make_fw()
        arm(fw, 0.0)
        cmd(fw, 15.0, 15.0, 100, 0.010)
        for i in range(1, 30):
            t = 0.010 + i * 0.005
            fw.receive(P.HOST_HEARTBEAT, P.encode_host_heartbeat(7 + i * step, state), t)
            cmd(fw, -5.0, -5.0, 100 + 40 + i, t)                # out of the window: dropped, feeds nothing
            fw.advance(t)
            if fw.watchdog_tripped:
                break
        assert fw.watchdog_tripped and fw.voltages == (0.0, 0.0), state
        assert fw.counters.watchdog_trips == 1 and fw.counters.heartbeat_feeds == 0
        assert abs(fw.now - (0.010 + 0.050)) < 0.006              # at the watchdog time, not later


def test_flying_heartbeats_that_advance_feed_the_watchdog_for_a_dropped_command():
    fw = make_fw()
    arm(fw, 0.0)
    cmd(fw, 8.0, 8.0, 1, 0.0)
    for i in range(1, 6):   # a flying host's heartbeat every 20 ms, counter advancing (the first sets it)
        fw.receive(P.HOST_HEARTBEAT, P.encode_host_heartbeat(i, P.HOST_FLYING), i * 0.020)
        fw.advance(i * 0.020)
    assert fw.armed and fw.counters.heartbeat_feeds == 4


def test_the_window_survives_50_percent_loss_at_500_hz():
    """A minute at 500 Hz with every frame lost at random with probability 1/2: every command that
    arrives is applied, nothing is dropped for its counter, no trip, no second sender."""
    import random
    rng = random.Random(10)
    fw = make_fw()
    arm(fw, 0.0)
    arrived = 0
    for k in range(1, 30001):
        t = k * 0.002
        if rng.random() >= 0.5:
            # computed from the last sample published (a minute of samples: a constant ref 0 would be
            # 30 s and more "ahead" in 16-bit arithmetic: a bad command)
            cmd(fw, 6.0, 6.0, k & 0xFFFF, t, ref=max(fw.sample, 0) & 0xFFFF)
            arrived += 1
        if k % 10 == 0 and rng.random() >= 0.5:
            fw.receive(P.HOST_HEARTBEAT, P.encode_host_heartbeat(k // 10, P.HOST_FLYING), t)
        if k % 50 == 0:
            fw.advance(t)
    assert fw.counters.applied == arrived and fw.counters.replayed == 0
    assert fw.armed and not fw.watchdog_tripped and not fw.second_sender


def test_unknown_and_wrong_length_frames_counted_rig_frames_ignored_silently():
    fw = make_fw()
    fw.receive(0x123, b"\x00" * 8, 0.0)
    fw.receive(P.MOTOR_COMMAND, b"\x00" * 7, 0.0)
    fw.receive(P.ENCODERS, b"\x00" * 8, 0.0)    # another rig's or our own echo on a shared bus
    fw.receive(P.RIG_STATUS, b"\x00" * 8, 0.0)
    fw.count_rejected(3)                         # what a transport dropped below the firmware
    assert fw.counters.rejected == 5 and fw.counters.foreign == 2
    assert statuses(fw.advance(0.020))[-1][4] == 5  # RigStatus.rejected


_host_frame = st.one_of(
    st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)),                       # anything at all
    st.tuples(st.just(P.MOTOR_COMMAND),                                             # commands up to the wire's range
              st.builds(P.encode_motor_command, st.floats(-40, 40), st.floats(-40, 40),
                        st.integers(0, 0xFFFF), st.integers(0, 0xFFFF))),
    st.tuples(st.just(P.ENABLE), st.builds(P.encode_enable, st.sampled_from([0, 1, 2]), st.integers(0, 0xFFFF))),
    st.tuples(st.just(P.HOST_HEARTBEAT), st.builds(P.encode_host_heartbeat, st.integers(0, 0xFFFF), st.integers(0, 2))),
    st.tuples(st.just(P.ESTOP), st.just(P.encode_estop(1))),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(_host_frame, max_size=40))
def test_any_frame_sequence_never_raises_and_voltages_stay_within_limit(frames):
    fw = make_fw()
    fw.receive(P.ENABLE, P.encode_enable(P.CMD_ARM, 1), 0.0)   # armed from the start: the clamp is under test
    for i, (fid, payload) in enumerate(frames):
        fw.receive(fid, payload, i * 0.0005)
        fw.advance(i * 0.0005)
        vf, vb = fw.voltages
        assert abs(vf) <= 24.0 and abs(vb) <= 24.0
        if not fw.armed:
            assert fw.voltages == (0.0, 0.0)


# --- encoders, status, heartbeat ----------------------------------------------------------

def test_encoders_quantised_from_power_on_with_elevation_sign():
    fw = make_fw(model="full", watchdog_ms=1000.0)  # one command holds for the whole run
    eps0 = fw.plant.angles[0]
    arm(fw, 0.0)
    cmd(fw, 14.0, 10.0, 1, 0.0)  # lift off the table and pitch
    frames = fw.advance(0.5)
    enc = [P.decode_encoders(p) for fid, p in frames if fid == P.ENCODERS]
    e, r, lam, sample = enc[-1]
    eps, rho, travel = fw.plant.angles  # the state at the last sample
    assert sample == 500
    assert e == P.rad_to_counts(-(eps - eps0), P.COUNTS_PER_REV_ELEVATION)
    assert r == P.rad_to_counts(rho, P.COUNTS_PER_REV_PITCH)
    assert lam == ((P.rad_to_counts(travel, P.COUNTS_PER_REV_TRAVEL) + 0x8000) & 0xFFFF) - 0x8000
    assert e < 0 < r  # elevation counts negative going up (the rig's wiring), pitch front up positive


def test_elevation_sign_is_configurable():
    fw = make_fw(model="full", elevation_sign=1, watchdog_ms=1000.0)
    arm(fw, 0.0)
    cmd(fw, 14.0, 14.0, 1, 0.0)
    frames = fw.advance(0.5)
    e = [P.decode_encoders(p) for fid, p in frames if fid == P.ENCODERS][-1][0]
    assert e > 0


def test_status_and_heartbeat_periods_and_rig_clock():
    fw = make_fw(model="full")  # resting on its stop, disarmed: no flag changes in between
    frames = list(fw.advance(1.0 - 1e-6))  # samples 0..999
    n_enc = sum(1 for fid, _ in frames if fid == P.ENCODERS)
    hbs = [P.decode_rig_heartbeat(p) for fid, p in frames if fid == P.RIG_HEARTBEAT]
    assert n_enc == 1000
    assert len(statuses(frames)) == 50   # every 20 ms, no change of flags in between
    assert len(hbs) == 10                 # every 100 ms
    for i, (ts_us, sample, counter) in enumerate(hbs):
        assert (ts_us, sample, counter) == (i * 100_000, i * 100, i)


def test_sample_counter_wraps_modulo_2_16():
    fw = make_fw(sample_rate_hz=20000.0, status_period_ms=1000.0, heartbeat_period_ms=1000.0)
    fw.advance(65535 / 20000.0)
    frames = fw.advance(65536 / 20000.0 + 1e-9)
    assert [P.decode_encoders(p)[3] for fid, p in frames if fid == P.ENCODERS] == [0]


def test_latency_from_encoders_sample_to_command_applied():
    fw = make_fw()
    arm(fw, 0.0)
    fw.advance(0.005)                        # sample 5 published at 0.005
    cmd(fw, 7.0, 7.0, 1, 0.0053, ref=5)
    assert statuses(fw.advance(0.020))[-1][3] == 300  # us
    cmd(fw, 7.0, 7.0, 2, 0.021, ref=(21 - 300) & 0xFFFF)  # older than the ring of sample times
    assert statuses(fw.advance(0.040))[-1][3] == 65535


def test_elevation_limit_flag_when_resting_on_the_table():
    fw = make_fw(model="full")  # powers on resting at elevation_min
    assert statuses(fw.advance(0.0))[-1][0] & P.FLAG_ELEVATION_LIMIT
    lin = make_fw(model="paper-linear")  # rests at 0, far from its stops
    assert not statuses(lin.advance(0.0))[-1][0] & (P.FLAG_ELEVATION_LIMIT | P.FLAG_PITCH_LIMIT)


def test_pitch_limit_flag_when_driven_onto_the_pitch_stop():
    """Front motor hard, back soft: the beam pitches up onto its stop (32 deg) and the rig says so."""
    fw = make_fw(model="full", watchdog_ms=1000.0)
    arm(fw, 0.0)
    lim = math.radians(RigParams().pitch_limit_deg - FirmwareConfig().limit_margin_deg)
    seen = None
    for i in range(1, 400):
        t = i * 0.005
        cmd(fw, 12.0, 2.0, i, t)
        st_ = statuses(fw.advance(t))
        if fw.plant.angles[1] < lim - 1e-3:
            assert not any(s_[0] & P.FLAG_PITCH_LIMIT for s_ in st_)
        elif any(s_[0] & P.FLAG_PITCH_LIMIT for s_ in st_):
            seen = t
            break
    assert seen is not None and fw.plant.angles[1] >= lim


def test_zero_order_hold_matches_stepping_the_plant_directly():
    """Commands at sample instants act over the next period exactly (lockstep's discrete loop)."""
    fw = make_fw(model="full")
    ref = make_plant(RigParams(model="full"))
    arm(fw, 0.0)
    for k in range(200):
        v = round(12.0 + 3.0 * math.sin(0.05 * k), 3)  # what the wire carries: millivolts
        fw.advance(k * T)
        cmd(fw, v, 11.0, k + 1, k * T)
        if k:
            ref.step(prev, 11.0, T)  # noqa: F821 - set below on the first pass
        prev = v
    fw.advance(200 * T)
    ref.step(prev, 11.0, T)
    assert fw.plant.state == pytest.approx(ref.state, abs=1e-12)


def test_injection_disturbance_and_encoder_bias_reach_the_rig():
    inj = Injection.from_tables([{"axis": "pitch", "kind": "step", "amplitude": 2.0}],
                                [{"kind": "encoder_bias", "axis": "travel", "bias_deg": 10.0}], "test")
    fw = make_fw(injection=inj)
    frames = fw.advance(0.1)
    assert fw.plant.angles[1] > 0.005  # 2 rad/s^2 for 0.1 s: 0.01 rad, no voltage applied
    lam_counts = [P.decode_encoders(p)[2] for fid, p in frames if fid == P.ENCODERS][-1]
    assert lam_counts == P.rad_to_counts(math.radians(10.0) + fw.plant.angles[2], P.COUNTS_PER_REV_TRAVEL)


# --- log and summary -------------------------------------------------------------------

def test_log_rows_received_frames_and_summary(tmp_path):
    log = RigLog(tmp_path, flush_rows=7)
    fw = make_fw(log=log)
    cmd(fw, 5.0, 5.0, 1, 0.0)              # disarmed: logged as received, 0 V applied
    arm(fw, 0.001)
    cmd(fw, 30.0, 2.0, 2, 0.002)
    cmd(fw, 3.0, 3.0, 1, 0.003)            # replayed
    fw.advance(0.0095)
    fw.close()
    rows = (tmp_path / "rig_log.csv").read_text().splitlines()
    assert rows[0].startswith("t,sample,cmd_front,cmd_back,v_front,v_back,armed")
    assert len(rows) == 1 + 10             # samples 0..9
    last = rows[-1].split(",")
    assert float(last[2]) == 3.0 and float(last[4]) == 24.0  # received 3 V (replayed), applied still 24 V
    rx = (tmp_path / "rig_rx.csv").read_text()
    assert ",disarmed," in rx and ",armed," in rx and ",behind," in rx and ",applied," in rx
    s = json.loads((tmp_path / "rig_summary.json").read_text())
    assert s["counters"]["replayed"] == 1 and s["counters"]["applied"] == 1 and s["counters"]["samples"] == 10
    assert s["voltages"] == [0.0, 0.0]     # close() stops the motors


# --- configuration ---------------------------------------------------------------------

def test_default_rig_config():
    setup = load_rig_config(None)
    assert setup.firmware == FirmwareConfig() and setup.params.model == "full"
    assert setup.firmware.watchdog_ms == 50.0 and setup.firmware.v_limit == 24.0


def test_rig_file_with_firmware_and_injection(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text('[rig]\nmodel = "brentari"\n[firmware]\nwatchdog_ms = 80\nsample_rate_hz = 500\n'
                 '[[disturbances]]\naxis = "elevation"\nkind = "step"\namplitude = 0.1\n')
    setup = load_rig_config(p)
    assert setup.params.model == "brentari" and setup.firmware.watchdog_ms == 80.0
    assert setup.firmware.sample_period == 0.002 and bool(setup.injection)


@pytest.mark.parametrize("text, names", [
    ("[firmware]\nwatchdog = 5\n", "watchdog"),
    ("[firmware]\nwatchdog_ms = 0.1\n", "watchdog_ms"),
    ("[firmware]\nelevation_sign = 0\n", "elevation_sign"),
    ("[firmware]\nv_limit = \"24\"\n", "v_limit"),
    ("[firmware]\nsample_rate_hz = 1e6\n", "sample_rate_hz"),
    ("[rig]\nmodel = \"nope\"\n", "model"),
    ("[[faults]]\nkind = \"melt\"\n", "kind"),
    ("[extras]\n", "extras"),
])
def test_bad_rig_file_is_one_line_naming_file_and_key(tmp_path, text, names):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(RigConfigError) as exc:
        load_rig_config(p)
    msg = str(exc.value)
    assert str(p) in msg and names in msg and "\n" not in msg

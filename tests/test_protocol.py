"""The struct codec of drivers.protocol held equal to the DBC (cantools) over every signal's full range."""
from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import example, given, settings, strategies as st

from drivers import protocol as p

DB = cantools.database.load_file(str(p.DBC_PATH))
MSG = {m.name: m for m in DB.messages}
HYP = settings(deadline=None, max_examples=200)  # deadline off: these machines are noisy

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
i16 = st.integers(-0x8000, 0x7FFF)
u32 = st.integers(0, 0xFFFFFFFF)
volts = st.floats(min_value=-32.768, max_value=32.767, allow_nan=False)
payload8 = st.binary(min_size=8, max_size=8)


def cantools_encode(name: str, values: dict) -> bytes:
    return bytes(MSG[name].encode(values, strict=False, scaling=True))


def cantools_decode(name: str, data: bytes) -> dict:
    return MSG[name].decode(data, decode_choices=False, scaling=True)


# --- the DBC itself -------------------------------------------------------------

def test_dbc_ids_lengths_and_names_equal_protocol_tables():
    assert {m.frame_id: m.length for m in DB.messages} == p.FRAME_LENGTHS
    assert {m.frame_id: m.name for m in DB.messages} == p.FRAME_NAMES
    assert all(not m.is_extended_frame for m in DB.messages)
    assert all(s.byte_order == "little_endian" for m in DB.messages for s in m.signals)
    assert p.HOST_TO_RIG | p.RIG_TO_HOST == set(p.FRAME_LENGTHS)
    assert not p.HOST_TO_RIG & p.RIG_TO_HOST


def test_dbc_loads_in_cantools_and_decodes_a_frame_the_codec_wrote():
    data = p.encode_motor_command(12.345, -7.5, 4242, 999)
    got = DB.decode_message(p.MOTOR_COMMAND, data)
    assert got["v_front"] == pytest.approx(12.345, abs=5e-4)  # half an LSB of 1 mV
    assert got["v_back"] == pytest.approx(-7.5, abs=5e-4)
    assert got["seq"] == 4242 and got["sample_ref"] == 999
    status = DB.decode_message(p.RIG_STATUS, p.encode_rig_status(
        p.FLAG_ARMED | p.FLAG_CLAMPED, p.FAULT_WATCHDOG, 7, 1234, 3, 4))
    assert status["armed"] == 1 and status["clamped"] == 1 and status["watchdog_tripped"] == 0
    assert str(status["fault"]) == "watchdog"
    status = DB.decode_message(p.RIG_STATUS, p.encode_rig_status(p.FLAG_SECOND_SENDER, p.FAULT_SECOND_SENDER,
                                                                 0, 0, 0, 0))
    assert status["second_sender"] == 1 and status["armed"] == 0 and str(status["fault"]) == "second_sender"


def test_flag_bits_and_fault_codes_equal_the_dbc():
    sig = {s.name: s for s in MSG["RigStatus"].signals}
    for name, bit in (("armed", p.FLAG_ARMED), ("watchdog_tripped", p.FLAG_WATCHDOG),
                      ("estop_latched", p.FLAG_ESTOP), ("elevation_limit", p.FLAG_ELEVATION_LIMIT),
                      ("pitch_limit", p.FLAG_PITCH_LIMIT), ("clamped", p.FLAG_CLAMPED),
                      ("second_sender", p.FLAG_SECOND_SENDER)):
        assert 1 << sig[name].start == bit and sig[name].length == 1, name
    assert {int(k): str(v) for k, v in sig["fault"].choices.items()} == p.FAULT_NAMES


# --- encode: ours == cantools, over each signal's full range ---------------------

@HYP
@given(reason=u8)
def test_estop_encode_equals_cantools(reason):
    assert p.encode_estop(reason) == cantools_encode("EStop", {"magic": p.ESTOP_MAGIC, "reason": reason})


@HYP
@given(command=u8, key=u8, seq=u16)
def test_enable_encode_equals_cantools(command, key, seq):
    assert p.encode_enable(command, seq, key) == cantools_encode(
        "Enable", {"command": command, "key": key, "seq": seq})


@HYP
@given(vf=volts, vb=volts, seq=u16, ref=u16)
@example(vf=0.0015, vb=-0.0025, seq=0, ref=0)   # half-millivolt ties: v*1000 and v/0.001
@example(vf=-32.7505, vb=32.7385, seq=0, ref=0)  # round differently at these (the old bug)
def test_motor_command_encode_equals_cantools(vf, vb, seq, ref):
    assert p.encode_motor_command(vf, vb, seq, ref) == cantools_encode(
        "MotorCommand", {"v_front": vf, "v_back": vb, "seq": seq, "sample_ref": ref})


@HYP
@given(counter=u16, state=u8)
def test_host_heartbeat_encode_equals_cantools(counter, state):
    assert p.encode_host_heartbeat(counter, state) == cantools_encode(
        "HostHeartbeat", {"counter": counter, "state": state, "reserved": 0})


@HYP
@given(e=i16, pi=i16, t=i16, sample=u16)
def test_encoders_encode_equals_cantools(e, pi, t, sample):
    assert p.encode_encoders(e, pi, t, sample) == cantools_encode(
        "Encoders", {"elevation": e, "pitch": pi, "travel": t, "sample": sample})


@HYP
@given(flags=st.integers(0, 0x7F), fault=u8, seq=u16, lat=u16, rej=u8, rep=u8)
def test_rig_status_encode_equals_cantools(flags, fault, seq, lat, rej, rep):
    bits = {name: (flags >> i) & 1 for i, name in enumerate(
        ("armed", "watchdog_tripped", "estop_latched", "elevation_limit", "pitch_limit", "clamped",
         "second_sender"))}
    assert p.encode_rig_status(flags, fault, seq, lat, rej, rep) == cantools_encode(
        "RigStatus", {**bits, "flags_reserved": 0, "fault": fault, "applied_seq": seq, "latency": lat,
                      "rejected": rej, "replayed": rep})


@HYP
@given(ts=u32, sample=u16, counter=u16)
def test_rig_heartbeat_encode_equals_cantools(ts, sample, counter):
    assert p.encode_rig_heartbeat(ts, sample, counter) == cantools_encode(
        "RigHeartbeat", {"timestamp": ts, "sample": sample, "counter": counter})


# --- decode: ours == cantools, on arbitrary payloads ------------------------------

@HYP
@given(data=payload8)
def test_decoders_equal_cantools_on_random_payloads(data):
    d = cantools_decode("EStop", data[:2])
    assert p.decode_estop(data[:2]) == (d["magic"], d["reason"])
    d = cantools_decode("Enable", data[:4])
    assert p.decode_enable(data[:4]) == (d["command"], d["key"], d["seq"])
    d = cantools_decode("MotorCommand", data)
    # exact equality: both compute raw * 0.001 (see protocol.VOLT_LSB)
    assert p.decode_motor_command(data) == (d["v_front"], d["v_back"], d["seq"], d["sample_ref"])
    d = cantools_decode("HostHeartbeat", data[:4])
    assert p.decode_host_heartbeat(data[:4]) == (d["counter"], d["state"])
    d = cantools_decode("Encoders", data)
    assert p.decode_encoders(data) == (d["elevation"], d["pitch"], d["travel"], d["sample"])
    d = cantools_decode("RigStatus", data)
    flags = (d["armed"] | d["watchdog_tripped"] << 1 | d["estop_latched"] << 2 | d["elevation_limit"] << 3
             | d["pitch_limit"] << 4 | d["clamped"] << 5 | d["second_sender"] << 6 | d["flags_reserved"] << 7)
    assert p.decode_rig_status(data) == (flags, d["fault"], d["applied_seq"], d["latency"],
                                         d["rejected"], d["replayed"])
    d = cantools_decode("RigHeartbeat", data)
    assert p.decode_rig_heartbeat(data) == (d["timestamp"], d["sample"], d["counter"])


# --- round trips ------------------------------------------------------------------

@HYP
@given(vf=volts, vb=volts, seq=st.integers(), ref=st.integers())
def test_motor_command_round_trip_within_half_a_millivolt(vf, vb, seq, ref):
    f, b, s, r = p.decode_motor_command(p.encode_motor_command(vf, vb, seq, ref))
    assert abs(f - vf) <= 0.0005 + 1e-12 and abs(b - vb) <= 0.0005 + 1e-12  # rounding to 1 mV
    assert (s, r) == (seq & 0xFFFF, ref & 0xFFFF)


@HYP
@given(e=st.integers(-10**6, 10**6), pi=st.integers(-10**6, 10**6), t=st.integers(-10**6, 10**6), s=u16)
def test_encoders_wrap_mod_2_16_and_round_trip(e, pi, t, s):
    got = p.decode_encoders(p.encode_encoders(e, pi, t, s))
    assert [g % 0x10000 for g in got[:3]] == [e % 0x10000, pi % 0x10000, t % 0x10000]
    assert all(-0x8000 <= g <= 0x7FFF for g in got[:3]) and got[3] == s


def test_rig_status_latency_saturates_and_flags_are_masked():
    flags, _, _, lat, _, _ = p.decode_rig_status(p.encode_rig_status(0xFF, 0, 0, 10**6, 0, 0))
    assert lat == 65535 and flags == 0x7F
    assert p.decode_rig_status(p.encode_rig_status(0, 0, 0, -5, 0, 0))[3] == 0


# --- voltage limits ---------------------------------------------------------------

@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_voltage_raises_frame_error(bad):
    with pytest.raises(p.FrameError, match="not finite"):
        p.encode_motor_command(bad, 0.0, 0, 0)
    with pytest.raises(p.FrameError, match="not finite"):
        p.encode_motor_command(0.0, bad, 0, 0)


@pytest.mark.parametrize("v,wire", [(32.767, 32767), (32.7674, 32767), (32.768, 32767), (100.0, 32767),
                                    (1e308, 32767), (-32.768, -32768), (-32.769, -32768),
                                    (-100.0, -32768), (-1e308, -32768), (0.0, 0), (-0.0, 0)])
def test_voltage_saturates_at_the_wire_limits(v, wire):
    assert p.volts_to_wire(v) == wire
    f, b, _, _ = p.decode_motor_command(p.encode_motor_command(v, -v, 0, 0))
    assert f == wire * p.VOLT_LSB


@HYP
@given(v=st.floats(min_value=-1e300, max_value=1e300, allow_nan=False))
def test_volts_to_wire_is_monotonic_and_in_range(v):
    w = p.volts_to_wire(v)
    assert -32768 <= w <= 32767
    assert p.volts_to_wire(v + abs(v) * 1e-3 + 1e-3) >= w


@pytest.mark.parametrize("decode,size", [(p.decode_estop, 2), (p.decode_enable, 4),
                                         (p.decode_motor_command, 8), (p.decode_host_heartbeat, 4),
                                         (p.decode_encoders, 8), (p.decode_rig_status, 8),
                                         (p.decode_rig_heartbeat, 8)])
def test_wrong_length_payload_raises_frame_error_naming_the_frame(decode, size):
    with pytest.raises(p.FrameError, match=f"expected {size}"):
        decode(bytes(size + 1))
    with pytest.raises(p.FrameError, match="frame: payload of"):
        decode(bytes(size - 1))


def test_is_known_checks_id_and_exact_length():
    assert all(p.is_known(i, n) for i, n in p.FRAME_LENGTHS.items())
    assert not p.is_known(p.MOTOR_COMMAND, 7) and not p.is_known(0x7FF, 8) and not p.is_known(p.ESTOP, 8)


# --- counters ---------------------------------------------------------------------

@HYP
@given(last=u16, d=st.integers(1, 0x7FFF))
def test_seq_ahead_within_half_the_range(last, d):
    new = (last + d) & 0xFFFF
    assert p.seq_ahead(new, last)
    assert not p.seq_ahead(last, new)


@HYP
@given(last=u16)
def test_seq_ahead_is_false_for_equal_and_half_way(last):
    assert not p.seq_ahead(last, last)
    half = (last + 0x8000) & 0xFFFF  # ambiguous: neither is ahead
    assert not p.seq_ahead(half, last) and not p.seq_ahead(last, half)


@HYP
@given(last=u16, d=st.integers(0, 0xFFFF))
def test_seq_in_window_is_1_to_window_ahead(last, d):
    assert p.seq_in_window((last + d) & 0xFFFF, last) == (1 <= d <= p.SEQ_WINDOW)


@HYP
@given(prev=st.integers(-10**9, 10**9), step=st.integers(-0x8000, 0x7FFF))
def test_unwrap16_recovers_any_value_within_half_the_range(prev, step):
    true = prev + step
    raw = p.decode_encoders(p.encode_encoders(0, 0, true, 0))[2]  # signed 16-bit, as on the wire
    assert p.unwrap16(raw, prev) == true


def test_unwrap16_follows_travel_through_many_revolutions():
    unwrapped, true = 0, 0
    for _ in range(2000):
        true += 300  # ~13 deg a sample at 8192 counts/rev: many wraps of 2^16
        raw = p.decode_encoders(p.encode_encoders(0, 0, true, 0))[2]
        unwrapped = p.unwrap16(raw, unwrapped)
    assert unwrapped == true == 600000


@HYP
@given(angle=st.floats(min_value=-20.0, max_value=20.0), cpr=st.sampled_from([4096, 8192]))
def test_rad_to_counts_picks_the_interval_holding_the_angle(angle, cpr):
    c = p.rad_to_counts(angle, cpr)
    lsb = 2 * math.pi / cpr
    assert p.counts_to_rad(c, cpr) <= angle + 1e-9 and angle < p.counts_to_rad(c + 1, cpr) + 1e-9
    assert abs(p.counts_to_rad(c, cpr) - angle) <= lsb + 1e-9

"""The rig protocol: frame IDs, scaling and the fast ``struct`` codec of the loop.

``heli_rig.dbc`` beside this file is the single source of truth for the CAN
layout; this module is its hand-compiled form, because cantools costs 2-7 us a
frame and ``struct`` 0.07 us.  Tests hold the two equal over every signal's full
range, so a change here without the same change in the DBC fails the suite.

All multi-byte fields are little-endian.  Voltages travel as signed millivolts;
encoder counts as signed 16-bit quadrature counts (travel wraps modulo 2^16 and
the host unwraps it).  Functions return and take plain tuples of ints/floats so
the per-tick path allocates nothing that grows.
"""
from __future__ import annotations

import math
import struct
from pathlib import Path

DBC_PATH = Path(__file__).with_name("heli_rig.dbc")

# Frame IDs (11-bit). Lower ID = higher CAN priority: e-stop wins arbitration.
ESTOP = 0x001
ENABLE = 0x020
MOTOR_COMMAND = 0x100
HOST_HEARTBEAT = 0x110
ENCODERS = 0x200
RIG_STATUS = 0x300
RIG_HEARTBEAT = 0x310

#: frame id -> exact payload length; anything else on the wire is "not understood".
FRAME_LENGTHS: dict[int, int] = {
    ESTOP: 2,
    ENABLE: 4,
    MOTOR_COMMAND: 8,
    HOST_HEARTBEAT: 4,
    ENCODERS: 8,
    RIG_STATUS: 8,
    RIG_HEARTBEAT: 8,
}
FRAME_NAMES: dict[int, str] = {
    ESTOP: "EStop",
    ENABLE: "Enable",
    MOTOR_COMMAND: "MotorCommand",
    HOST_HEARTBEAT: "HostHeartbeat",
    ENCODERS: "Encoders",
    RIG_STATUS: "RigStatus",
    RIG_HEARTBEAT: "RigHeartbeat",
}
HOST_TO_RIG = frozenset((ESTOP, ENABLE, MOTOR_COMMAND, HOST_HEARTBEAT))
RIG_TO_HOST = frozenset((ENCODERS, RIG_STATUS, RIG_HEARTBEAT))
MAX_PAYLOAD = 8

# Constants of the frames.
ESTOP_MAGIC = 0xE5
ENABLE_KEY = 0xA5
CMD_DISARM, CMD_ARM, CMD_RESET = 0, 1, 2
HOST_IDLE, HOST_FLYING, HOST_STOPPING = 0, 1, 2

# RigStatus flag bits.
FLAG_ARMED = 1 << 0
FLAG_WATCHDOG = 1 << 1
FLAG_ESTOP = 1 << 2
FLAG_ELEVATION_LIMIT = 1 << 3
FLAG_PITCH_LIMIT = 1 << 4
FLAG_CLAMPED = 1 << 5
#: the rig saw MotorCommands from more than one sender (a foreign sequence interleaved with the
#: armed one, or one sequence number with two different payloads): motors off, latched until reset
FLAG_SECOND_SENDER = 1 << 6
FLAGS_MASK = 0x7F

# RigStatus fault codes (VAL_ table of the DBC).
(FAULT_NONE, FAULT_WATCHDOG, FAULT_ESTOP, FAULT_BAD_COMMAND, FAULT_ENCODER, FAULT_OVERCURRENT,
 FAULT_SECOND_SENDER, FAULT_ENCODER_SILENT) = range(8)
FAULT_NAMES = {
    FAULT_NONE: "none",
    FAULT_WATCHDOG: "watchdog",
    FAULT_ESTOP: "estop",
    FAULT_BAD_COMMAND: "bad_command",
    FAULT_ENCODER: "encoder",
    FAULT_OVERCURRENT: "overcurrent",
    FAULT_SECOND_SENDER: "second_sender",
    FAULT_ENCODER_SILENT: "encoder_silent",
}

#: MotorCommand sequence window: the rig applies a command whose ``seq`` is 1..SEQ_WINDOW ahead of
#: the last one it applied (the first after ARM sets it) and drops every other.  A run of more than
#: SEQ_WINDOW lost commands would leave the rig dropping the rest of the flight, so the window must
#: outlast the longest run the links see: at 50 % loss the longest run in n frames is about log2(n),
#: 20 in an hour at 500 Hz (measured: 19-20) and 30 in 1000 hours; 32 (64 ms at 500 Hz, more than the 50 ms watchdog)
#: is the smallest power of two above that, and a stray or replayed frame lands in it with a
#: chance of 32 in 65536.  See docs/protocol.md.
SEQ_WINDOW = 32

# Nominal periods (s) of the periodic frames.
HOST_HEARTBEAT_PERIOD = 0.020
RIG_STATUS_PERIOD = 0.020
RIG_HEARTBEAT_PERIOD = 0.100

# Encoder resolutions (counts per revolution), rig-facts.md.
COUNTS_PER_REV_ELEVATION = 4096
COUNTS_PER_REV_PITCH = 4096
COUNTS_PER_REV_TRAVEL = 8192

VOLT_SCALE = 1000.0  # millivolts per volt on the wire
#: the DBC's factor.  Encode divides by it and decode multiplies by it, exactly as
#: cantools does, so that the two codecs agree to the last bit (``v * 1000`` and
#: ``v / 0.001`` differ by an ulp, which flips the rounding of half-millivolts).
VOLT_LSB = 0.001
VOLT_WIRE_MAX = 32.767
VOLT_WIRE_MIN = -32.768

_ESTOP = struct.Struct("<BB")
_ENABLE = struct.Struct("<BBH")
_MOTOR = struct.Struct("<hhHH")
_HOST_HB = struct.Struct("<HBB")
_ENCODERS = struct.Struct("<hhhH")
_STATUS = struct.Struct("<BBHHBB")
_RIG_HB = struct.Struct("<IHH")


class FrameError(ValueError):
    """A value that cannot be put on the wire, or a payload that is not the frame it claims."""


def _bad_payload(name: str, size: int, data) -> FrameError:
    return FrameError(f"{name} frame: payload of {len(data)} bytes, expected {size}")


def is_known(frame_id: int, length: int) -> bool:
    """True when ``frame_id`` is a protocol frame and ``length`` its exact payload size."""
    return FRAME_LENGTHS.get(frame_id) == length


# --- host -> rig -------------------------------------------------------------

def encode_estop(reason: int = 0) -> bytes:
    return _ESTOP.pack(ESTOP_MAGIC, reason & 0xFF)


def decode_estop(data: bytes) -> tuple[int, int]:
    """-> (magic, reason)."""
    try:
        return _ESTOP.unpack(data)
    except struct.error:
        raise _bad_payload("EStop", _ESTOP.size, data) from None


def encode_enable(command: int, seq: int, key: int = ENABLE_KEY) -> bytes:
    return _ENABLE.pack(command & 0xFF, key & 0xFF, seq & 0xFFFF)


def decode_enable(data: bytes) -> tuple[int, int, int]:
    """-> (command, key, seq)."""
    try:
        return _ENABLE.unpack(data)
    except struct.error:
        raise _bad_payload("Enable", _ENABLE.size, data) from None


def volts_to_wire(v: float) -> int:
    """Volts to signed millivolts, saturating at the wire's +-32.767 V.

    A non-finite voltage raises FrameError: it must never reach the motors as
    some arbitrary number (the host's safety supervisor stops before this).
    The clamp comes before the division so that a huge finite value (1e308)
    saturates instead of overflowing ``round``.
    """
    if v != v or v in (math.inf, -math.inf):
        raise FrameError(f"voltage {v!r} is not finite")
    if v > 40.0:
        return 32767
    if v < -40.0:
        return -32768
    mv = round(v / VOLT_LSB)
    if mv > 32767:
        return 32767
    if mv < -32768:
        return -32768
    return mv


def encode_motor_command(v_front: float, v_back: float, seq: int, sample_ref: int) -> bytes:
    return _MOTOR.pack(volts_to_wire(v_front), volts_to_wire(v_back), seq & 0xFFFF, sample_ref & 0xFFFF)


def decode_motor_command(data: bytes) -> tuple[float, float, int, int]:
    """-> (v_front V, v_back V, seq, sample_ref)."""
    try:
        f, b, seq, ref = _MOTOR.unpack(data)
    except struct.error:
        raise _bad_payload("MotorCommand", _MOTOR.size, data) from None
    return f * VOLT_LSB, b * VOLT_LSB, seq, ref


def decode_motor_command_mv(data: bytes) -> tuple[int, int, int, int]:
    """-> (v_front mV, v_back mV, seq, sample_ref): the wire integers, as the rig's firmware reads them."""
    try:
        return _MOTOR.unpack(data)
    except struct.error:
        raise _bad_payload("MotorCommand", _MOTOR.size, data) from None


def encode_host_heartbeat(counter: int, state: int) -> bytes:
    return _HOST_HB.pack(counter & 0xFFFF, state & 0xFF, 0)


def decode_host_heartbeat(data: bytes) -> tuple[int, int]:
    """-> (counter, state)."""
    try:
        counter, state, _ = _HOST_HB.unpack(data)
    except struct.error:
        raise _bad_payload("HostHeartbeat", _HOST_HB.size, data) from None
    return counter, state


# --- rig -> host -------------------------------------------------------------

def _wrap16(n: int) -> int:
    """Two's-complement wrap to int16, as a 16-bit hardware counter register does."""
    return ((n + 0x8000) & 0xFFFF) - 0x8000


def encode_encoders(elevation: int, pitch: int, travel: int, sample: int) -> bytes:
    """Counts as a 16-bit counter register holds them: each wraps modulo 2^16."""
    return _ENCODERS.pack(_wrap16(elevation), _wrap16(pitch), _wrap16(travel), sample & 0xFFFF)


def decode_encoders(data: bytes) -> tuple[int, int, int, int]:
    """-> (elevation counts, pitch counts, travel counts mod 2^16 signed, sample)."""
    try:
        return _ENCODERS.unpack(data)
    except struct.error:
        raise _bad_payload("Encoders", _ENCODERS.size, data) from None


def encode_rig_status(flags: int, fault: int, applied_seq: int, latency_us: int,
                      rejected: int, replayed: int) -> bytes:
    lat = 0 if latency_us < 0 else (65535 if latency_us > 65535 else int(latency_us))
    return _STATUS.pack(flags & FLAGS_MASK, fault & 0xFF, applied_seq & 0xFFFF, lat,
                        rejected & 0xFF, replayed & 0xFF)


def decode_rig_status(data: bytes) -> tuple[int, int, int, int, int, int]:
    """-> (flags, fault, applied_seq, latency_us, rejected mod 256, replayed mod 256)."""
    try:
        return _STATUS.unpack(data)
    except struct.error:
        raise _bad_payload("RigStatus", _STATUS.size, data) from None


def encode_rig_heartbeat(timestamp_us: int, sample: int, counter: int) -> bytes:
    return _RIG_HB.pack(timestamp_us & 0xFFFFFFFF, sample & 0xFFFF, counter & 0xFFFF)


def decode_rig_heartbeat(data: bytes) -> tuple[int, int, int]:
    """-> (timestamp_us mod 2^32, sample, counter)."""
    try:
        return _RIG_HB.unpack(data)
    except struct.error:
        raise _bad_payload("RigHeartbeat", _RIG_HB.size, data) from None


# --- helpers both ends use -----------------------------------------------------

def seq_ahead(new: int, last: int) -> bool:
    """True when 16-bit counter ``new`` is strictly ahead of ``last`` (serial-number arithmetic)."""
    d = (new - last) & 0xFFFF
    return 0 < d < 0x8000


def seq_in_window(new: int, last: int, window: int = SEQ_WINDOW) -> bool:
    """True when 16-bit counter ``new`` is 1 to ``window`` ahead of ``last`` (what the rig applies)."""
    return 0 < ((new - last) & 0xFFFF) <= window


def unwrap16(raw: int, previous_unwrapped: int) -> int:
    """The unwrapped value nearest ``previous_unwrapped`` whose low 16 bits (signed) are ``raw``."""
    return previous_unwrapped + _wrap16(raw - previous_unwrapped)


def counts_to_rad(counts: int, counts_per_rev: int) -> float:
    return counts * (2.0 * math.pi / counts_per_rev)


def rad_to_counts(angle: float, counts_per_rev: int) -> int:
    """Quantise an angle as a quadrature encoder does: the count whose interval holds it."""
    return math.floor(angle * counts_per_rev / (2.0 * math.pi))

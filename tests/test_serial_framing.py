"""COBS + CRC-16 serial framing: round trips, corruption, garbage, split reads, bounded buffer."""
from __future__ import annotations

import binascii
import struct

from cobs import cobs
from hypothesis import given, settings, strategies as st

from drivers import protocol
from drivers.serial_framing import MAX_DECODED, MAX_ENCODED, FrameDecoder, encode_frame

HYP = settings(deadline=None, max_examples=150)  # deadline off: these machines are noisy

frames_st = st.sampled_from(sorted(protocol.FRAME_LENGTHS)).flatmap(
    lambda fid: st.tuples(st.just(fid), st.binary(min_size=protocol.FRAME_LENGTHS[fid],
                                                  max_size=protocol.FRAME_LENGTHS[fid])))


def raw_frame(frame_id: int, length_field: int, payload: bytes) -> bytes:
    """A wire frame built by hand, with a correct CRC, for cases encode_frame never makes."""
    body = struct.pack("<HB", frame_id, length_field) + payload
    return cobs.encode(body + struct.pack("<H", binascii.crc_hqx(body, 0))) + b"\x00"


@HYP
@given(frame=frames_st)
def test_round_trip_of_every_known_frame(frame):
    fid, payload = frame
    wire = encode_frame(fid, payload)
    assert wire.endswith(b"\x00") and wire.count(0) == 1  # 0x00 only ever delimits
    assert len(wire) <= MAX_ENCODED + 1
    dec = FrameDecoder()
    assert dec.feed(wire) == [(fid, payload)]
    assert dec.stats.frames == 1 and dec.stats.rejected_frames == 0


@HYP
@given(first=frames_st, nxt=frames_st)
def test_every_single_bit_flip_is_rejected_and_the_next_frame_still_decodes(first, nxt):
    wire = encode_frame(*first)
    follow = encode_frame(*nxt)
    for bit in range((len(wire) - 1) * 8):  # every bit of the frame but its delimiter
        bad = bytearray(wire)
        bad[bit // 8] ^= 1 << (bit % 8)
        dec = FrameDecoder()
        got = dec.feed(bytes(bad) + follow)
        # never a wrong value: the flipped frame yields nothing, the next is intact
        assert got == [nxt], f"bit {bit}: {got!r}"
        assert dec.stats.rejected_frames >= 1


@HYP
@given(first=frames_st, second=frames_st, third=frames_st, bit=st.integers(0, 7))
def test_a_flipped_delimiter_loses_two_frames_then_resynchronises(first, second, third, bit):
    a = bytearray(encode_frame(*first))
    a[-1] ^= 1 << bit  # the delimiter is no longer 0: frames one and two run together
    dec = FrameDecoder()
    assert dec.feed(bytes(a) + encode_frame(*second) + encode_frame(*third)) == [third]
    assert dec.stats.rejected_frames == 1


@HYP
@given(items=st.lists(st.tuples(st.binary(max_size=40), frames_st), min_size=1, max_size=12))
def test_garbage_between_frames_is_counted_and_valid_frames_still_decode(items):
    stream = b""
    want, garbage_chunks, garbage_bytes = [], 0, 0
    for garbage, frame in items:
        junk = garbage + b"\x00"  # line noise, then the line idles (a delimiter) before the frame
        stream += junk + encode_frame(*frame)
        want.append(frame)
        chunks = [c for c in garbage.split(b"\x00") if c]
        garbage_chunks += len(chunks)
        garbage_bytes += sum(map(len, chunks))
    dec = FrameDecoder()
    got = dec.feed(stream)
    assert got == want
    assert dec.stats.rejected_frames == garbage_chunks
    assert dec.stats.rejected_bytes == garbage_bytes
    assert dec.stats.frames == len(want)


@HYP
@given(frames=st.lists(frames_st, min_size=1, max_size=10), cuts=st.lists(st.integers(0, 200), max_size=30),
       garbage=st.binary(max_size=30))
def test_split_reads_give_the_same_frames_as_one_read(frames, cuts, garbage):
    stream = garbage + b"\x00" + b"".join(encode_frame(*f) for f in frames)
    whole = FrameDecoder()
    expected = whole.feed(stream)
    assert expected == frames
    points = sorted({c % (len(stream) + 1) for c in cuts} | {0, len(stream)})
    split = FrameDecoder()
    got = []
    for a, b in zip(points, points[1:]):
        got += split.feed(stream[a:b])
    assert got == expected
    assert split.stats == whole.stats


def test_byte_at_a_time_feed_decodes_everything():
    frames = [(protocol.ENCODERS, bytes(range(8))), (protocol.ESTOP, b"\xe5\x00"),
              (protocol.MOTOR_COMMAND, b"\x00" * 8)]
    stream = b"".join(encode_frame(*f) for f in frames)
    dec = FrameDecoder()
    got = []
    for i in range(len(stream)):
        got += dec.feed(stream[i:i + 1])
    assert got == frames


def _one(wire: bytes) -> FrameDecoder:
    dec = FrameDecoder()
    good = (protocol.ENCODERS, b"\x01" * 8)
    assert dec.feed(wire + encode_frame(*good)) == [good]  # a bad frame never costs the next good one
    assert dec.stats.rejected_frames == 1 and dec.stats.frames == 1
    return dec


def test_too_short_frame_is_counted_truncated():
    dec = _one(cobs.encode(b"\x10\x01\x02\x03") + b"\x00")  # 4 bytes: less than header + CRC
    assert dec.stats.truncated == 1 and dec.stats.corrupted == dec.stats.unknown == dec.stats.oversize == 0


def test_length_field_disagreeing_with_payload_is_counted_truncated():
    dec = _one(raw_frame(protocol.MOTOR_COMMAND, 8, b"\x01" * 7))  # says 8, carries 7, CRC right
    assert dec.stats.truncated == 1 and dec.stats.unknown == 0


def test_frame_cut_short_is_rejected():
    wire = encode_frame(protocol.RIG_STATUS, b"\x11" * 8)
    for keep in range(1, len(wire) - 1):
        dec = _one(wire[:keep] + b"\x00")
        assert dec.stats.truncated + dec.stats.corrupted == 1, keep


def test_oversize_run_is_counted_oversize():
    dec = _one(b"\x55" * (MAX_ENCODED + 1) + b"\x00")
    assert dec.stats.oversize == 1 and dec.stats.rejected_bytes == MAX_ENCODED + 1


def test_nine_byte_payload_is_rejected():
    dec = _one(encode_frame(protocol.MOTOR_COMMAND, b"\x01" * 9))  # longer than any CAN payload
    assert dec.stats.oversize + dec.stats.unknown == 1


def test_unknown_id_is_counted_unknown():
    dec = _one(encode_frame(0x555, b"\x01" * 8))
    assert dec.stats.unknown == 1 and dec.stats.corrupted == 0


def test_known_id_with_wrong_length_is_counted_unknown():
    dec = _one(encode_frame(protocol.MOTOR_COMMAND, b"\x01" * 7))
    assert dec.stats.unknown == 1 and dec.stats.truncated == 0


def test_bad_crc_is_counted_corrupted():
    body = struct.pack("<HB", protocol.ENCODERS, 8) + b"\x02" * 8
    wire = cobs.encode(body + struct.pack("<H", binascii.crc_hqx(body, 0) ^ 0x0100)) + b"\x00"
    assert _one(wire).stats.corrupted == 1


def test_idle_delimiters_are_not_frames():
    dec = FrameDecoder()
    assert dec.feed(b"\x00" * 50) == []
    assert dec.stats.rejected_frames == 0


@HYP
@given(chunks=st.lists(st.binary(min_size=1, max_size=300).map(lambda b: b.replace(b"\x00", b"\x01")),
                       min_size=1, max_size=40))
def test_buffer_never_grows_past_max_encoded_on_endless_garbage(chunks):
    dec = FrameDecoder()
    for c in chunks * 5:
        assert dec.feed(c) == []
        assert dec.buffered <= MAX_ENCODED
    good = (protocol.HOST_HEARTBEAT, b"\x01\x00\x01\x00")
    assert dec.feed(b"\x00" + encode_frame(*good)) == [good]  # and it recovers at the next delimiter


def test_max_sizes_match_the_largest_frame():
    wire = encode_frame(protocol.RIG_HEARTBEAT, b"\xff" * 8)
    assert len(cobs.decode(wire[:-1])) == MAX_DECODED
    assert len(wire) - 1 <= MAX_ENCODED

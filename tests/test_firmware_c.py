"""The C firmware's sources: the generated codec, the framing, the build's standards.

- the codec in firmware/codec is what cantools generates from the DBC today, byte for byte, and packs
  and unpacks every message as cantools' Python codec does (random payloads, through cffi);
- the C framing is byte-equal to drivers/serial_framing.py and its decoder does what FrameDecoder does
  on garbage, split anywhere (the same frames, the same counts);
- the sources compile with -std=c99 -Wall -Wextra -Werror -Wpedantic, the core without floating point
  (-mgeneral-regs-only), with no global data and nothing of libc beyond memcpy/memset, and Debian's
  cppcheck is clean on them;
- the header's protocol constants are drivers/protocol.py's.
"""
from __future__ import annotations

import re
import shutil
import subprocess

import cantools
import pytest
from cantools.database.can.c_source import camel_to_snake_case
from hypothesis import given, settings, strategies as st

from drivers import protocol as P
from drivers.serial_framing import MAX_ENCODED, FrameDecoder, encode_frame
from firmware_sim import c_build
from tests._cores import assert_cppcheck_clean, c_core_unavailable, in_ci

_WHY = c_core_unavailable()
if _WHY is not None and in_ci():
    raise RuntimeError(f"the C firmware core must build in CI: {_WHY}")
needs_c = pytest.mark.skipif(_WHY is not None, reason=f"C firmware core: {_WHY}")

DB = cantools.database.load_file(str(P.DBC_PATH))
MESSAGES = {m.name: m for m in DB.messages}
SOURCES = (c_build.CORE / "heli_fw.c", c_build.CODEC / "heli_rig.c", c_build.CODEC / "heli_framing.c")


def test_the_committed_codec_is_what_cantools_generates_from_the_dbc(tmp_path):
    generated = c_build.generate_codec(tmp_path)
    for path in generated:
        committed = c_build.CODEC / path.name
        assert committed.read_bytes() == path.read_bytes(), (
            f"{committed} differs from what the DBC generates: run python -m firmware_sim.c_build codec")


def _raw_values(msg, draw):
    vals = {}
    for s in msg.signals:
        lo = -(1 << (s.length - 1)) if s.is_signed else 0
        hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
        vals[s.name] = draw(st.integers(lo, hi))
    return vals


@needs_c
@pytest.mark.parametrize("name", sorted(MESSAGES))
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_generated_codec_unpacks_and_packs_every_message_as_cantools(name, data):
    ffi, lib = c_build.load()
    msg = MESSAGES[name]
    snake = camel_to_snake_case(name)
    payload = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    s = ffi.new(f"struct heli_rig_{snake}_t *")
    assert getattr(lib, f"heli_rig_{snake}_unpack")(s, payload, msg.length) == 0
    want = DB.decode_message(msg.frame_id, payload, decode_choices=False, scaling=False)
    assert {k: getattr(s, k) for k in want} == want
    raw = _raw_values(msg, data.draw)
    for k, v in raw.items():
        setattr(s, k, v)
    out = ffi.new("uint8_t[8]")
    assert getattr(lib, f"heli_rig_{snake}_pack")(out, s, 8) == msg.length
    assert bytes(ffi.buffer(out, msg.length)) == DB.encode_message(msg.frame_id, raw, scaling=False, strict=False)


@needs_c
@settings(max_examples=500, deadline=None)
@given(frame_id=st.integers(0, 0xFFFF), payload=st.binary(max_size=8))
def test_c_framing_encodes_byte_equal_to_python(frame_id, payload):
    ffi, lib = c_build.load()
    out = ffi.new("uint8_t[]", 16)
    n = lib.heli_frame_encode(frame_id, payload, len(payload), out)
    assert bytes(ffi.buffer(out, n)) == encode_frame(frame_id, payload)


@needs_c
def test_c_framing_refuses_a_payload_longer_than_8():
    ffi, lib = c_build.load()
    assert lib.heli_frame_encode(0x100, bytes(9), 9, ffi.new("uint8_t[]", 32)) == 0


_known = st.sampled_from(sorted(P.FRAME_LENGTHS)).flatmap(
    lambda i: st.tuples(st.just(i), st.binary(min_size=P.FRAME_LENGTHS[i], max_size=P.FRAME_LENGTHS[i])))
_chunk = st.one_of(
    _known.map(lambda f: encode_frame(*f)),                                     # a valid frame
    st.tuples(st.integers(0, 0xFFFF), st.binary(max_size=8)).map(lambda f: encode_frame(*f)),  # maybe unknown
    st.binary(max_size=40),                                                      # garbage
    _known.map(lambda f: encode_frame(*f)).flatmap(                              # a bit flipped
        lambda w: st.integers(0, 8 * len(w) - 1).map(lambda b: bytes(x ^ (1 << (b % 8)) if i == b // 8 else x
                                                                     for i, x in enumerate(w)))),
    _known.map(lambda f: encode_frame(*f)).flatmap(                              # truncated
        lambda w: st.integers(0, len(w) - 1).map(lambda n: w[:n] + b"\x00")),
    st.just(b"\x00\x00"),
)


@needs_c
@settings(max_examples=400, deadline=None)
@given(chunks=st.lists(_chunk, max_size=30), splits=st.lists(st.integers(0, 400), max_size=8))
def test_c_decoder_gives_the_python_decoders_frames_and_counts_on_any_stream(chunks, splits):
    ffi, lib = c_build.load()
    stream = b"".join(chunks)
    py = FrameDecoder()
    want = []
    cuts = sorted({0, len(stream), *(s % (len(stream) + 1) for s in splits)})
    for a, b in zip(cuts, cuts[1:]):
        want += py.feed(stream[a:b])
    d = ffi.new("heli_frame_decoder *")
    lib.heli_frame_decoder_init(d)
    fid, n, pl = ffi.new("uint16_t *"), ffi.new("uint8_t *"), ffi.new("uint8_t[8]")
    got = []
    for byte in stream:
        if lib.heli_frame_decoder_feed(d, byte, fid, pl, n):
            got.append((fid[0], bytes(ffi.buffer(pl, n[0]))))
        assert d.len <= MAX_ENCODED   # one partial frame at most, whatever the stream
    assert got == want
    for k in ("frames", "rejected_frames", "rejected_bytes", "truncated", "corrupted", "oversize", "unknown"):
        assert getattr(d.stats, k) == getattr(py.stats, k), k


# --- the build's standards -----------------------------------------------------------------------

def _cc() -> str:
    try:
        return c_build.compiler()
    except c_build.BuildError as exc:
        if in_ci():
            raise
        pytest.skip(str(exc))


def _compile(tmp_path, src, *flags):
    cc = _cc()
    obj = tmp_path / (src.stem + ".o")
    r = subprocess.run([cc, *c_build.CFLAGS, *flags, f"-I{c_build.CORE}", f"-I{c_build.CODEC}", "-c", str(src),
                        "-o", str(obj)], capture_output=True, text=True)
    assert r.returncode == 0, f"{src.name}: {r.stderr}"
    return obj


@pytest.mark.parametrize("src", SOURCES, ids=lambda p: p.name)
def test_the_sources_compile_clean_as_c99_with_every_warning_an_error(tmp_path, src):
    _compile(tmp_path, src, "-Wpedantic", "-ffreestanding")


def test_the_core_has_no_floating_point_no_globals_and_no_libc_beyond_memcpy_memset(tmp_path):
    # -mgeneral-regs-only: any float or double in the core is a compile error (x86-64 and AArch64 gcc)
    obj = _compile(tmp_path, c_build.CORE / "heli_fw.c", "-mgeneral-regs-only", "-ffreestanding")
    framing = _compile(tmp_path, c_build.CODEC / "heli_framing.c", "-mgeneral-regs-only", "-ffreestanding")
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("nm (binutils) not found")
    for o in (obj, framing):
        syms = subprocess.run([nm, str(o)], capture_output=True, text=True, check=True).stdout.split("\n")
        data = [s for s in syms if re.search(r" [BbCDdGgSs] ", s)]
        assert data == [], f"{o.name}: global or static data: {data}"
        undef = {s.split()[-1] for s in syms if re.search(r"^\s+U ", s)}
        libc = {u for u in undef if not u.startswith("heli_rig_")}
        assert libc <= {"memcpy", "memset"}, f"{o.name}: needs {sorted(libc)}"


def test_cppcheck_is_clean_on_the_c_sources():
    assert_cppcheck_clean((c_build.CORE, c_build.CODEC), (c_build.CORE, c_build.CODEC))


def test_the_headers_protocol_constants_are_drivers_protocols():
    text = (c_build.CORE / "heli_fw.h").read_text()
    defs = {m[1]: int(m[2], 0) for m in re.finditer(r"#define (HELI_\w+)\s+(0x[0-9A-Fa-f]+|\d+)u?\b", text)}
    names = {"ESTOP": P.ESTOP, "ENABLE": P.ENABLE, "MOTOR_COMMAND": P.MOTOR_COMMAND,
             "HOST_HEARTBEAT": P.HOST_HEARTBEAT, "ENCODERS": P.ENCODERS, "RIG_STATUS": P.RIG_STATUS,
             "RIG_HEARTBEAT": P.RIG_HEARTBEAT}
    for k, v in names.items():
        assert defs[f"HELI_ID_{k}"] == v, k
    for k in ("ARMED", "WATCHDOG", "ESTOP", "ELEVATION_LIMIT", "PITCH_LIMIT", "CLAMPED", "SECOND_SENDER"):
        assert defs[f"HELI_FLAG_{k}"] == getattr(P, f"FLAG_{k}"), k
    for code, name in P.FAULT_NAMES.items():
        assert defs[f"HELI_FAULT_{name.upper()}"] == code, name
    assert defs["HELI_SEQ_WINDOW"] == P.SEQ_WINDOW
    assert (defs["HELI_ESTOP_MAGIC"], defs["HELI_ENABLE_KEY"]) == (P.ESTOP_MAGIC, P.ENABLE_KEY)
    from firmware_sim import rules
    assert (defs["HELI_RING"], defs["HELI_SECOND_SENDER_EVIDENCE"], defs["HELI_SECOND_SENDER_SPAN_US"],
            defs["HELI_OUT_QUEUE"]) == (rules.RING, rules.SECOND_SENDER_EVIDENCE, rules.SECOND_SENDER_SPAN_US,
                                        rules.OUT_QUEUE)


def test_the_dbc_names_every_fault_code_protocol_py_has():
    choices = {int(k): str(v) for k, v in MESSAGES["RigStatus"].get_signal_by_name("fault").choices.items()}
    assert choices == P.FAULT_NAMES

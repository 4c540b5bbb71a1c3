"""The C firmware core against the Python one, decision for decision (a differential property test).

The same random streams (valid commands, garbage, bit flips, truncations, rogue and replayed frames, a
second sender, arming and resets, e-stops, heartbeats; samples with encoder readings that walk, jump
and go silent, and motor currents over the limit) go into ``rules.FirmwareRules`` and
``c_core.CCore``; after every event both must have put out the same frames, the same motor millivolts,
verdict, flags, fault, counters and logged values.  The streams start from states warmed up to just
before the 16-bit sample-counter wrap, with the host's sequence counter near its wrap, and at rig
times on both sides of the 32-bit microsecond wrap.  Then the same through the whole virtual rig
(RigFirmware on either core, around the same plant): equal frames and voltages.
"""
from __future__ import annotations

import copy
import random
import struct
from collections import deque

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from drivers import protocol as P
from firmware_sim.firmware import RigFirmware
from heli_plant.models import make_plant
from heli_plant.params import RigParams
from firmware_sim.rig_config import FirmwareConfig
from firmware_sim.rules import COUNTER_NAMES, VERDICTS, FirmwareRules, core_config
from tests._cores import c_core_unavailable, in_ci

_WHY = c_core_unavailable()
if _WHY is not None and in_ci():
    raise RuntimeError(f"the C firmware core must build in CI: {_WHY}")
pytestmark = pytest.mark.skipif(_WHY is not None, reason=f"C firmware core: {_WHY}")

_M32 = 0xFFFFFFFF
T_US = 1000
#: rig times (us) the streams start at: power-on, just before the 31-bit and the 32-bit wraps
T0S = (0, 0x80000000 - 150_000, 0x100000000 - 150_000)
#: samples a warmed state has run: just before the 16-bit sample counter wraps (and the ring has filled)
WARM = 65536 - 300


def _cfg(**kw):
    fw = FirmwareConfig(**kw)
    p = RigParams()
    return core_config(fw, p, make_plant(p).angles[0])


CFG = _cfg(watchdog_ms=30.0, overcurrent_ms=5.0, encoder_silent_samples=4)


def _pair(cfg=CFG):
    from firmware_sim.c_core import CCore
    return FirmwareRules(cfg), CCore(cfg)


def _warm(t0: int):
    """Both cores after WARM quiet samples from rig time ``t0`` (once per t0, then copied)."""
    py, c = _pair()
    counts = (-600, 0, 0)
    for k in range(WARM):
        t = (t0 + k * T_US) & _M32
        py.on_sample(t, counts, True, (0, 0), t)
        c.on_sample(t, counts, True, (0, 0), t)
    py.take()
    c.take()
    return py, c


_WARMED: dict = {}


def _start(t0: int, warm: bool):
    if not warm:
        return _pair()
    if t0 not in _WARMED:
        _WARMED[t0] = _warm(t0)
    py0, c0 = _WARMED[t0]
    py, c = _pair()
    c.copy_from(c0)
    py = copy.deepcopy(py0)
    return py, c


def _snapshot(core) -> tuple:
    return (core.motor_mv, core.command_mv, core.flags, core.fault, bool(core.armed), core.k,
            tuple(getattr(core.counters, n) for n in COUNTER_NAMES))


# --- the streams ---------------------------------------------------------------------------------

u16 = st.integers(0, 0xFFFF)
mv = st.one_of(st.integers(-32768, 32767), st.integers(-25000, 25000), st.sampled_from([-24000, 24000, 0]))

#: the host counter's step: mostly the next few, the window's edges, the rogue's 30000, anything
SEQ_EDGES = (0, 31, 32, 33, -1, -31, -32, -33, 30000, 32768)
seq_step = st.one_of(st.sampled_from((1, 1, 1, 2, 3) + SEQ_EDGES), u16)
#: sample_ref against the last published sample: mostly it or just before, sometimes ahead or out of the ring
REF_EDGES = (1, 2, -255, -256, -257)
ref_step = st.one_of(st.sampled_from((0, 0, 0, -1, -2) + REF_EDGES), u16)
motor = st.tuples(st.just("motor"), seq_step, mv, mv, ref_step, st.sampled_from([False] * 5 + [True]))
enable = st.tuples(st.just("enable"), st.sampled_from([0, 1, 1, 1, 2, 2, 3, 255]),
                   st.sampled_from([P.ENABLE_KEY, P.ENABLE_KEY, P.ENABLE_KEY, 0x00, 0x5A]), u16)
heartbeat = st.tuples(st.just("hb"), seq_step, st.sampled_from([0, 1, 1, 1, 2, 7]))
estop = st.tuples(st.just("estop"), st.sampled_from([P.ESTOP_MAGIC, P.ESTOP_MAGIC, 0, 0xE4]), st.integers(0, 255))
garbage = st.tuples(st.just("raw"), st.integers(0, 0x7FF) | st.sampled_from(sorted(P.FRAME_LENGTHS)),
                    st.binary(max_size=12))
flipped = st.tuples(st.just("flip"), st.integers(0, 63))
truncated = st.tuples(st.just("trunc"), st.integers(0, 7))
replay = st.tuples(st.just("replay"), st.integers(0, 3))
sample = st.tuples(st.just("sample"), st.integers(1, 5), st.integers(-60, 60) | st.integers(-3000, 3000),
                   st.integers(-30, 30), st.integers(-200, 200), st.sampled_from([True] * 6 + [False]),
                   st.sampled_from([0, 0, 0, 0, 6000, 20000]), st.sampled_from([0, 0, 0, 9000]))
gap = st.tuples(st.just("gap"), st.integers(0, 60_000) | st.integers(0, 700_000))
recover = st.just(("recover",))   # reset, then arm: the stream flies again after a latch
perturbation = st.one_of(sample, motor, heartbeat, enable, estop, garbage, flipped, truncated, replay, gap,
                         recover)
#: a stretch of normal flight (a sample, the next command computed from it, a heartbeat every 5th)
#: and then one perturbation: most of a stream is armed and applying, so every perturbation lands on
#: a flying rig's window, watchdog and latches
burst = st.tuples(st.integers(0, 40), mv, mv, perturbation)


def _events(bursts) -> list:
    out = []
    for n, vf, vb, ev in bursts:
        if n:
            out.append(("fly", n, vf, vb))
        out.append(ev)
    return out


class _Host:
    """Interprets abstract events into the same concrete frames and readings for both cores."""

    def __init__(self, t0: int, seq0: int, k0: int) -> None:
        self.t = t0
        self.seq = seq0
        self.hb = seq0
        self.k = k0                     # next sample index
        self.counts = [-600, 0, 0]
        self.sent: list[tuple[int, bytes]] = []

    def concrete(self, ev):
        kind = ev[0]
        if kind == "sample":
            _, n, de, dp, dt, fresh, ia, ib = ev
            self.counts = [self.counts[0] + de, self.counts[1] + dp, self.counts[2] + dt]
            return [("S", (self.t + i * T_US) & _M32, tuple(self.counts), fresh, (ia, ib)) for i in range(n)]
        if kind == "fly":   # abstract events, made concrete one by one as they run
            out = []
            for i in range(ev[1]):
                out += [("sample", 1, i % 3 - 1, 0, 2, True, 0, 0), ("motor", 1, ev[2], ev[3], 0, False)]
                if i % 5 == 4:
                    out.append(("hb", 1, P.HOST_FLYING))
            return out
        if kind == "recover":
            out = []
            for cmd in (P.CMD_RESET, P.CMD_ARM):
                fr = (P.ENABLE, P.encode_enable(cmd, 0))
                self.sent.append(fr)
                out.append(("F", self.t, fr))
            return out
        if kind == "gap":
            self.t = (self.t + ev[1]) & _M32
            return []
        if kind == "motor":
            _, d, vf, vb, dref, second = ev
            seq = (self.seq + d) & 0xFFFF
            if not second:
                self.seq = seq
            ref = (self.k - 1 + dref) & 0xFFFF
            fr = (P.MOTOR_COMMAND, struct.pack("<hhHH", vf, vb, seq, ref))
        elif kind == "enable":
            fr = (P.ENABLE, P.encode_enable(ev[1], ev[3], key=ev[2]))
        elif kind == "hb":
            self.hb = (self.hb + ev[1]) & 0xFFFF
            fr = (P.HOST_HEARTBEAT, P.encode_host_heartbeat(self.hb, ev[2]))
        elif kind == "estop":
            fr = (P.ESTOP, bytes([ev[1], ev[2]]))
        elif kind == "raw":
            fr = (ev[1], ev[2])
        elif kind in ("flip", "trunc", "replay"):
            if not self.sent:
                return []
            fid, pl = self.sent[-1 - ev[1] % len(self.sent)] if kind == "replay" else self.sent[-1]
            if kind == "flip" and pl:
                bit = ev[1] % (8 * len(pl))
                pl = bytes(b ^ (1 << (bit % 8)) if i == bit // 8 else b for i, b in enumerate(pl))
            elif kind == "trunc":
                pl = pl[:ev[1] % max(1, len(pl))]
            fr = (fid, pl)
        else:  # pragma: no cover
            raise AssertionError(kind)
        self.sent.append(fr)
        return [("F", self.t, fr)]

    def after_sample(self, t: int) -> None:
        self.k += 1
        self.t = (t + T_US) & _M32


def _run_stream(py, c, host: _Host, events) -> None:
    todo = deque(events)
    while todo:
        item = todo.popleft()
        if item[0] not in ("S", "F"):   # an abstract event: made concrete now, from the host's state now
            todo.extendleft(reversed(host.concrete(item)))
            continue
        if item[0] == "S":
            _, t, counts, fresh, cur = item
            # the current sense reads what the motors were driven with, as RigFirmware does
            cur_py = tuple(cur[i] if py.motor_mv[i] else 0 for i in (0, 1))
            cur_c = tuple(cur[i] if c.motor_mv[i] else 0 for i in (0, 1))
            assert cur_py == cur_c
            py.on_sample(t, counts, fresh, cur_py, t)
            c.on_sample(t, counts, fresh, cur_c, t)
            host.after_sample(t)
            what = f"sample at {t}"
        else:
            _, t, (fid, pl) = item
            vp = py.on_frame(fid, pl, t)
            vc = c.on_frame(fid, pl, t)
            what = f"frame {fid:#x} {pl.hex()} at {t}"
            assert VERDICTS[vp] == VERDICTS[vc], what
            assert py.rx_info == c.rx_info, what
        assert py.take() == c.take(), what
        assert _snapshot(py) == _snapshot(c), what


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(t0=st.sampled_from(T0S), warm=st.booleans(), seq0=st.sampled_from([0, 100, 65500, 65535]),
       arm_first=st.booleans(), bursts=st.lists(burst, min_size=5, max_size=40))
def test_c_core_equals_python_core_on_random_streams(t0, warm, seq0, arm_first, bursts):
    py, c = _start(t0, warm)
    k0 = py.k
    host = _Host((t0 + k0 * T_US) & _M32, seq0, k0)
    pre = [("sample", 1, 0, 0, 0, True, 0, 0)]
    if arm_first:   # most streams should fly: arm, then the rest
        pre += [("enable", P.CMD_ARM, P.ENABLE_KEY, 0)]
    _run_stream(py, c, host, pre + _events(bursts))


def _seeded_events(rng: random.Random, n: int) -> list:
    """``n`` events drawn with weights: mostly flight, every kind of perturbation, the window's edges."""
    def mv_():
        return rng.choice((rng.randint(-32768, 32767), rng.randint(-25000, 25000), 24000, -24000, 0))

    def step(edges, common):
        r = rng.random()
        return rng.choice(common) if r < 0.6 else rng.choice(edges) if r < 0.9 else rng.randint(0, 0xFFFF)
    out = []
    for _ in range(n):
        r = rng.random()
        if r < 0.30:
            out.append(("fly", rng.randint(1, 30), mv_(), mv_()))
        elif r < 0.45:
            out.append(("motor", step(SEQ_EDGES, (1, 2, 3)), mv_(), mv_(), step(REF_EDGES, (0, -1)),
                        rng.random() < 0.2))
        elif r < 0.52:
            out.append(("hb", step(SEQ_EDGES, (1, 2)), rng.choice((0, 1, 1, 1, 2, 7))))
        elif r < 0.60:
            out.append(("sample", rng.randint(1, 5), rng.choice((rng.randint(-60, 60), rng.randint(-3000, 3000))),
                        rng.randint(-30, 30), rng.randint(-200, 200), rng.random() < 0.8,
                        rng.choice((0, 0, 6000, 20000)), rng.choice((0, 0, 9000))))
        elif r < 0.66:
            out.append(("enable", rng.choice((0, 1, 1, 2, 2, 3)), rng.choice((P.ENABLE_KEY,) * 4 + (0, 0x5A)),
                        rng.randint(0, 0xFFFF)))
        elif r < 0.68:
            out.append(("estop", rng.choice((P.ESTOP_MAGIC, 0, 0xE4)), rng.randint(0, 255)))
        elif r < 0.74:
            out.append(("raw", rng.choice(sorted(P.FRAME_LENGTHS) + [rng.randint(0, 0x7FF)]),
                        rng.randbytes(rng.randint(0, 12))))
        elif r < 0.80:
            out.append(("flip", rng.randint(0, 63)))
        elif r < 0.84:
            out.append(("trunc", rng.randint(0, 7)))
        elif r < 0.90:
            out.append(("replay", rng.randint(0, 3)))
        elif r < 0.95:
            out.append(("gap", rng.choice((rng.randint(0, 60_000), rng.randint(0, 700_000)))))
        else:
            out.append(("recover",))
    return out


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), t0=st.sampled_from(T0S), warm=st.booleans(),
       seq0=st.sampled_from([0, 65500, 65535]))
def test_c_core_equals_python_core_on_long_seeded_streams(seed, t0, warm, seq0):
    """Long streams (400 weighted events, thousands of frames and samples each) from a seed: every
    window edge, latch and recovery many times over."""
    py, c = _start(t0, warm)
    host = _Host((t0 + py.k * T_US) & _M32, seq0, py.k)
    pre = [("sample", 1, 0, 0, 0, True, 0, 0), ("enable", P.CMD_ARM, P.ENABLE_KEY, 0)]
    _run_stream(py, c, host, pre + _seeded_events(random.Random(seed), 400))


@pytest.mark.parametrize("t0", T0S)
def test_a_flight_across_the_16_bit_and_32_bit_wraps_is_the_same_on_both_cores(t0):
    """2000 samples of flying (arm, a command a sample, heartbeats) from just before the sample counter
    wraps, the host's counter wrapping too, then the host goes quiet: the watchdog trips on both, at
    the same sample, and every frame on the way is the same."""
    py, c = _start(t0, warm=True)
    host = _Host((t0 + py.k * T_US) & _M32, 65500, py.k)
    events = [("sample", 1, 0, 0, 0, True, 0, 0), ("enable", P.CMD_ARM, P.ENABLE_KEY, 0)]
    for i in range(400):
        events += [("sample", 1, 1, 0, 3, True, 0, 0), ("motor", 1, 5000 + i, 4000, 0, False),
                   ("hb", 1, 1)]
    events += [("sample", 5, 0, 0, 0, True, 0, 0)] * 20
    _run_stream(py, c, host, events)
    assert py.watchdog_tripped and c.watchdog_tripped
    assert py.counters.applied == 400 and py.counters.watchdog_trips == 1


# --- the whole virtual rig on either core ------------------------------------------------------

def _rig(core: str, **fw) -> RigFirmware:
    return RigFirmware(make_plant(RigParams(model="paper-linear")), FirmwareConfig(**fw), core=core)


rig_frame = st.one_of(
    st.tuples(st.just(P.MOTOR_COMMAND), st.floats(-40, 40), st.floats(-40, 40), st.integers(-2, 40), st.integers(-3, 1)),
    st.tuples(st.just(P.ENABLE), st.sampled_from([0, 1, 1, 2]), st.just(0), st.just(0), st.just(0)),
    st.tuples(st.just(P.HOST_HEARTBEAT), st.sampled_from([0, 1]), st.just(0), st.integers(-1, 3), st.just(0)),
    st.tuples(st.just(-1), st.just(0), st.just(0), st.just(0), st.just(0)),   # garbage
)


@settings(max_examples=40, deadline=None)
@given(steps=st.lists(st.tuples(st.integers(0, 7), rig_frame, st.binary(min_size=0, max_size=9)),
                      min_size=1, max_size=80))
def test_the_virtual_rig_gives_the_same_frames_and_voltages_on_both_cores(steps):
    rigs = (_rig("python"), _rig("c"))
    seq = 0
    now = 0.0
    for dt_half_ms, (fid, a, b, dseq, dref), raw in steps:
        now += dt_half_ms * 0.0005
        seq = (seq + dseq) & 0xFFFF
        if fid == P.MOTOR_COMMAND:
            ref = rigs[0].sample + dref
            frame = (fid, P.encode_motor_command(a, b, seq, ref))
        elif fid == P.ENABLE:
            frame = (fid, P.encode_enable(int(a), 0))
        elif fid == P.HOST_HEARTBEAT:
            frame = (fid, P.encode_host_heartbeat(seq, int(a)))
        else:
            frame = (len(raw) * 37 % 0x800, raw)
        outs = []
        for rig in rigs:
            rig.receive(frame[0], frame[1], now)
            outs.append(list(rig.advance(now + 0.00025)))
        assert outs[0] == outs[1]
        vp, vc = rigs[0].voltages, rigs[1].voltages
        assert vp == vc and abs(vp[0] - vc[0]) <= P.VOLT_LSB
        assert rigs[0].core.motor_mv == rigs[1].core.motor_mv
        assert tuple(rigs[0].plant.angles) == tuple(rigs[1].plant.angles)
    assert rigs[0].summary()["counters"] == rigs[1].summary()["counters"]

"""The C firmware core (firmware/core/heli_fw.c) behind the Python core's interface, through cffi.

``CCore`` has what ``rules.FirmwareRules`` has (``on_frame``, ``on_sample``, ``take``,
``stop_motors``, ``count_rejected``, the state bits, ``flags``, ``fault``, ``counters``,
``motor_mv``, ``command_mv``, ``rx_info``, ``k``), so ``RigFirmware`` runs either around the same
plant, injection and logs; ``CRigFirmware`` is a RigFirmware on the C core.  The library is built
on first use (c_build); where it cannot be, ``CoreUnavailable`` says in one line what is missing.
"""
from __future__ import annotations

import struct

from .c_build import BuildError, load
from .firmware import RigFirmware
from .rules import COUNTER_NAMES, OUT_QUEUE, CoreConfig

#: the C core cannot be built or loaded here (no compiler, no cffi, a failed build)
CoreUnavailable = BuildError

_M32 = 0xFFFFFFFF
_NOT_AN_ID = 0xFFFF   # what an id the core's uint16_t cannot hold is given as: no protocol frame, rejected


_FRAME = struct.Struct("<HB8sx")


_unpack_one = _FRAME.unpack_from


def _unpack(buf, n: int) -> list[tuple[int, bytes]]:
    """The first ``n`` heli_fw_frame of ``buf`` as (id, payload) tuples (one, a sample's Encoders, the usual)."""
    if n == 1:
        fid, length, data = _unpack_one(buf)
        return [(fid, data[:length])]
    return [(fid, data[:length]) for fid, length, data in _FRAME.iter_unpack(buf[:n * _FRAME.size])]


class CCounters:
    """The C core's counters, live, by RigCounters' names."""

    __slots__ = ("_c",)

    def __init__(self, cnt) -> None:
        object.__setattr__(self, "_c", cnt)

    def __getattr__(self, name: str) -> int:
        if name in COUNTER_NAMES:
            return getattr(self._c, name)
        raise AttributeError(name)

    def __repr__(self) -> str:
        return "CCounters(" + ", ".join(f"{n}={getattr(self._c, n)}" for n in COUNTER_NAMES) + ")"


class CCore:
    """One ``heli_fw`` in cffi memory (no pointers inside: ``copy_from`` copies a whole state)."""

    def __init__(self, cfg: CoreConfig) -> None:
        self._ffi, self._lib = ffi, lib = load()
        self._fw = fw = ffi.new("heli_fw *")
        c = ffi.new("heli_fw_config *")
        c.watchdog_us = cfg.watchdog_us
        c.status_period_us = cfg.status_period_us
        c.heartbeat_period_us = cfg.heartbeat_period_us
        c.v_limit_mv = cfg.v_limit_mv
        c.limit_lo = list(cfg.limit_lo)
        c.limit_hi = list(cfg.limit_hi)
        c.enc_step = list(cfg.enc_step)
        c.overcurrent_ma = cfg.overcurrent_ma
        c.overcurrent_us = cfg.overcurrent_us
        c.silent_samples = cfg.silent_samples
        if lib.heli_fw_init(fw, c) != 0:
            raise ValueError(f"firmware core: heli_fw_init refused the settings {cfg}")
        self.cfg = cfg
        self.counters = CCounters(fw.cnt)
        self._in = ffi.new("heli_fw_inputs *")
        self._frame = ffi.new("heli_fw_frame *")
        #: frames taken from the core in one call, read back in one copy (heli_fw_frame is 12 bytes:
        #: id u16, len u8, data[8], one byte of padding)
        self._frames = ffi.new("heli_fw_frame[]", OUT_QUEUE)
        self._frames_buf = ffi.buffer(self._frames)
        if ffi.sizeof("heli_fw_frame") != _FRAME.size:   # pragma: no cover - another ABI's layout
            raise BuildError(f"firmware/core: heli_fw_frame is {ffi.sizeof('heli_fw_frame')} bytes here, "
                             f"the binding reads {_FRAME.size}")
        self._long = None   # the length of a payload too long for the core's uint8_t (rx_info's a)
        self._sample_take, self._take = lib.heli_fw_sample_take, lib.heli_fw_take   # the per-sample calls, looked up once

    def copy_from(self, other: "CCore") -> None:
        """This core's whole state := ``other``'s (a test's snapshot)."""
        self._ffi.memmove(self._fw, other._fw, self._ffi.sizeof("heli_fw"))

    # -- state ----------------------------------------------------------------------------
    def _bit(name: str):
        def get(self) -> bool:
            return bool(getattr(self._fw, name))

        def set_(self, value: bool) -> None:
            setattr(self._fw, name, 1 if value else 0)
        return property(get, set_)

    armed = _bit("armed")
    watchdog_tripped = _bit("watchdog_tripped")
    estop_latched = _bit("estop_latched")
    second_sender = _bit("second_sender")
    clamping = _bit("clamping")
    del _bit

    @property
    def latched_fault(self) -> int:
        return self._fw.latched_fault

    @latched_fault.setter
    def latched_fault(self, code: int) -> None:
        self._fw.latched_fault = code

    @property
    def flags(self) -> int:
        return self._lib.heli_fw_flags(self._fw)

    @property
    def fault(self) -> int:
        return self._lib.heli_fw_fault(self._fw)

    @property
    def motor_mv(self) -> tuple[int, int]:
        m = self._fw.motor_mv
        return m[0], m[1]

    @property
    def command_mv(self) -> tuple[int, int]:
        m = self._fw.cmd_mv
        return m[0], m[1]

    @property
    def rx_info(self) -> tuple[int, int, int, int]:
        if self._long is not None:
            return self._long, 0, 0, 0
        r = self._fw.rx_info
        return r.a, r.b, r.c, r.d

    @property
    def k(self) -> int:
        return self._fw.k

    @property
    def applied_seq(self) -> int:
        return self._fw.applied_seq

    @property
    def latency_us(self) -> int:
        return self._fw.latency_us

    # -- calls ----------------------------------------------------------------------------
    def on_frame(self, frame_id: int, payload: bytes, now_us: int) -> int:
        n = len(payload)
        self._long = n if n > 255 else None
        if not 0 <= frame_id <= 0x7FF:
            frame_id = _NOT_AN_ID
        return self._lib.heli_fw_on_frame(self._fw, frame_id, payload, min(n, 255), now_us & _M32)

    def on_sample(self, t_us: int, counts, fresh: bool, current_ma, publish_us: int) -> None:
        # one call with plain arguments (no field set through cffi); cap 0: the frames stay queued in the
        # core for take(), so its 16-frame bound holds as in the Python core
        # the counts wrapped to int32 as the core's int32_t holds them (inline: this is every sample's call)
        c0, c1, c2 = counts
        self._sample_take(self._fw, t_us & _M32, ((c0 + 0x80000000) & _M32) - 0x80000000,
                          ((c1 + 0x80000000) & _M32) - 0x80000000, ((c2 + 0x80000000) & _M32) - 0x80000000,
                          1 if fresh else 0, current_ma[0], current_ma[1], publish_us & _M32, self._frames, 0)

    def take(self) -> list[tuple[int, bytes]]:
        n = self._take(self._fw, self._frames, OUT_QUEUE)
        return _unpack(self._frames_buf, n) if n else []

    def stop_motors(self, count_disarm: bool = True) -> None:
        self._lib.heli_fw_stop_motors(self._fw, 1 if count_disarm else 0)

    def count_rejected(self, n: int) -> None:
        if n > 0:
            self._lib.heli_fw_count_rejected(self._fw, n)

    def close(self) -> None:
        """The cffi memory goes with this object; nothing to release early."""


class CRigFirmware(RigFirmware):
    """A RigFirmware whose rules run in the C core (the same plant, injection and logs)."""

    def __init__(self, plant, config=None, injection=None, log=None, injection_clock: str = "power_on") -> None:
        super().__init__(plant, config, injection, log, injection_clock, core="c")

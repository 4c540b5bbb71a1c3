"""The embedded rig's sample path in C (firmware_sim/csrc/embedded_rig.c), for a RigFirmware on the C core
and the compiled plant.

``RigFirmware._sample`` runs one sample in Python around the plant and the core: with both compiled,
its glue (the calls across cffi, the encoders' quantisation, the frames taken, the log row formatted)
cost more than the plant and the rules.  ``CSamplePath.run`` runs every sample due up to a time in
one call, operation for operation as ``_sample`` does (the same doubles, counts, frames and log text:
tests/test_c_rig.py holds the two paths to byte-identical logs), on the same plant and core memory.

It takes a RigFirmware whose injection is at most disturbances (``Injection.disturbance_table``);
plant faults, encoder faults, stalls and silences stay on the Python path, as does everything after a
plant failure.  ``sample_path`` in rig_summary.json names the path that ran; where the library
cannot be built ``heli_plant.cbuild.unavailable(load)`` says why in one line and the Python path runs.
"""
from __future__ import annotations

from functools import partial
from pathlib import Path

from drivers import protocol as P
from heli_plant import compiled
from heli_plant.cbuild import BuildError, load_library

from . import c_build
from .c_core import CCore, _unpack
from .rules import V_FOREIGN, V_REJECTED, VERDICTS

CSRC = Path(__file__).resolve().parent / "csrc"
SOURCES = (CSRC / "embedded_rig.c",) + compiled.SOURCES + c_build.SOURCES
HEADERS = (CSRC / "embedded_rig.h",) + compiled.HEADERS + c_build.HEADERS
INCLUDES = (CSRC, compiled.CSRC, c_build.CORE, c_build.CODEC)
BUILD = Path(__file__).resolve().parent / "build"
#: the plant's flags (its arithmetic must be the compiled plant's to the bit)
CFLAGS = compiled.CFLAGS
_API = ("_embedded_rig_cffi", '#include "embedded_rig.h"\n', SOURCES, INCLUDES, compiled.API_CFLAGS)

ER_DONE, ER_MORE, ER_PLANT, ER_COUNTS = 0, 1, 2, 3
ER_RX_FULL, ER_FRAMES = 0x100, 0x200
NAMES, NAME_LEN = 32, 24
MAX_DISTURBANCES = 16

_LOADED = None


def load():
    """``(ffi, lib)`` of the embedded rig's library, built if needed (once per process); BuildError why not."""
    global _LOADED
    if _LOADED is None:
        ffi, lib, _mode = load_library("firmware_sim/csrc (the embedded rig's sample path)", BUILD,
                                       "libembedded_rig.so", SOURCES, (CSRC / "embedded_rig.h",), HEADERS,
                                       INCLUDES, CFLAGS, _API)
        _LOADED = (ffi, lib)
    return _LOADED


def unsupported(fw) -> str | None:
    """Why ``fw`` (a RigFirmware) cannot run on this path, or None when it can."""
    if not isinstance(fw.core, CCore):
        return "the Python firmware core"
    if getattr(fw.plant, "core", None) != "c":
        return "the Python plant"
    inj = fw._inj
    if inj is not None:
        table = inj.disturbance_table()
        if table is None:
            return "injected faults"
        if len(table) > MAX_DISTURBANCES:
            return f"more than {MAX_DISTURBANCES} disturbances"
    return None


def _address(ffi_from, ptr, ffi_to):
    # the same C memory seen through another cffi binding (the struct's layout is the same header's)
    return ffi_to.cast("void *", int(ffi_from.cast("uintptr_t", ptr)))


class CSamplePath:
    """The C sample path of one RigFirmware (check ``unsupported`` first)."""

    DONE, MORE, PLANT, COUNTS, RX_FULL, FRAMES = ER_DONE, ER_MORE, ER_PLANT, ER_COUNTS, ER_RX_FULL, ER_FRAMES

    def __init__(self, fw) -> None:
        self._ffi, lib = ffi, lib = load()
        self.rig = r = ffi.new("er_rig *")
        r.sample_period = fw._T
        r.us_per_sample = fw._us_per_sample
        r.elevation_sign = fw._sign
        r.eps0 = fw._eps0
        r.offset_e, r.offset_p = fw._enc_off
        r.cpr = [P.COUNTS_PER_REV_ELEVATION, P.COUNTS_PER_REV_PITCH, P.COUNTS_PER_REV_TRAVEL]
        r.v_limit_mv = fw._lim_mv
        r.v_limit = fw.config.v_limit
        r.volt_lsb = P.VOLT_LSB
        r.log_on = 1 if fw.log is not None else 0
        # RigLog flushes once its count reaches flush_rows (0 and 1 alike: after every row)
        r.log_flush_rows = min(max(1, fw.log._flush_rows), 0xFFFFFFFF) if fw.log is not None else 1
        table = fw._inj.disturbance_table() if fw._inj is not None else ()
        r.n_disturbances = len(table)
        for i, (axis, kind, start, stop, amp, omega, phase) in enumerate(table):
            d = r.dist[i]
            d.axis, d.kind, d.start, d.stop, d.amp, d.omega, d.phase = axis, kind, start, stop, amp, omega, phase
        # the received frames' log: RigLog.received's names, and what it logs how
        r.rx_log_on = 1 if fw.log is not None else 0
        names = sorted(P.FRAME_NAMES.items())
        if len(names) > NAMES or len(VERDICTS) > NAMES or \
                max(len(n) for n in [*P.FRAME_NAMES.values(), *VERDICTS, "unknown"]) >= NAME_LEN:
            raise BuildError("firmware_sim/csrc: the frame or verdict names outgrew embedded_rig.h's tables")
        r.n_frame_names = len(names)
        for i, (fid, name) in enumerate(names):
            r.frame_name_id[i] = fid
            r.frame_name[i] = name.encode()
        r.unknown_name = b"unknown"
        r.n_verdicts = len(VERDICTS)
        for i, name in enumerate(VERDICTS):
            r.verdict_name[i] = name.encode()
        r.motor_command_id = P.MOTOR_COMMAND
        r.verdict_rejected, r.verdict_foreign = V_REJECTED, V_FOREIGN
        self._rx = ffi.buffer(r.rx_log)
        fw_c = _address(fw.core._ffi, fw.core._fw, ffi)
        #: ``run(now_us, inj_active, inj_t0)``: every sample due at ``now_us`` from ``rig.k`` on, with
        #: ``rig.v_front``/``v_back`` on the motors (this path's state while it runs: RigFirmware reads and sets
        #: it there), the injection's disturbances on when ``inj_active`` (their clock ``t - inj_t0``); ER_DONE,
        #: ER_MORE (take the frames and the log, call again), ER_PLANT or ER_COUNTS.  ``rig.log_rows`` counts
        #: the log's rows since its last flush (this path keeps that count while it runs: the log's own is set
        #: from it at each take).  (A partial of the C function: a lockstep tick pays no Python frame for it.)
        self.run = partial(lib.er_run, r, fw_c, _address(fw.plant._ffi, fw.plant._pl, ffi))
        #: ``frame(frame_id, payload, len(payload), now_us, now)``: one frame from the host at ``now_us``
        #: (``now`` in s), after the samples due then: the core's verdict, or-ed with RX_FULL when the received
        #: frames' log must be taken before the next one and with FRAMES when there are frames to take
        self.frame = partial(lib.er_frame, r, fw_c)
        self._frames = ffi.buffer(r.frames)
        self._log = ffi.buffer(r.log)

    def take_rx(self) -> bytes:
        """The received frames' log rows formatted since the last take."""
        r = self.rig
        n = r.rx_len
        r.rx_len = 0
        return self._rx[:n]

    def take_frames(self) -> list[tuple[int, bytes]]:
        r = self.rig
        n = r.n_frames
        if not n:
            return []
        r.n_frames = 0
        return _unpack(self._frames, n)

    def take_log(self) -> tuple[bytes, int]:
        """The log rows formatted since the last take, and the rows since the log's last flush (counted
        from 0 again once they reach its flush_rows: the log flushes them)."""
        r = self.rig
        n, rows = r.log_len, r.log_rows
        r.log_len = 0
        if rows >= r.log_flush_rows:
            r.log_rows = 0
        return self._log[:n], rows

    def failure(self) -> tuple:
        """The step the plant refused: (code, v_front, v_back, dt, d_eps, d_rho)."""
        r = self.rig
        return r.fail_code, r.fail_v_front, r.fail_v_back, r.fail_dt, r.fail_d_eps, r.fail_d_rho


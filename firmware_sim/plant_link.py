"""``heli-rig plant --bus serial:PORT``: the plant alone, serving a microcontroller what its timers and PWM would.

Processor-in-the-loop (``./dev pil``, tests/test_pil.py): the real firmware runs on an emulated
Cortex-M (firmware/board/lm3s6965evb under qemu-system-arm); its UART1 is this process's line.  Each
sample the firmware sends a PlantSample (its sample number, the millivolts its "PWM registers" held
over the period that just ended, the low byte of the last applied MotorCommand.seq and its state);
the plant steps one period per sample number advanced, with those voltages held (zero-order hold),
and answers a PlantEncoders frame with the three quadrature counts of the new state -- the counts
the Python firmware would publish (``rules.encoder_counts``: the same sign, power-on offset and
quantisation) -- so the firmware reads them as a lab's board reads its timers.  The plant is
purely reactive: its time is the firmware's sample count times the rig's period, never the wall
clock, so a slow emulator slows the rig's time with it instead of breaking the physics.

The link is the host link's framing (drivers/serial_framing.py: COBS, CRC-16) with two ids of its
own (docs/firmware.md, "The plant link"):

    PlantSample   0x400  MCU -> plant  sample u16, v_front i16 mV, v_back i16 mV, seq u8, state u8
                                       (state: bit 0 armed, bits 1-4 RigStatus fault, 15 the board's
                                       own safe stop; bit 6 the previous reading was not fresh; bit 7
                                       this sample ran late)
    PlantEncoders 0x410  plant -> MCU  elevation i16, pitch i16, travel i16, sample u16 (the one answered)

The rig file's model (or ``--model``), its injection (or ``--scenario``'s, from each arming as
``heli-rig --scenario`` does, the arming being the state bit) are the virtual rig's own loaders,
models and injection.  An injected encoder silence is a plant that does not answer.

Logs (``--log-dir``): ``plant_log.csv``, one row a sample received, flushed as it is written so a
killed run keeps its rows (``sample`` unwrapped from the first one received; ``seq`` the unwrapped
applied MotorCommand.seq; ``wall`` the arrival on CLOCK_MONOTONIC); ``plant_summary.json`` on exit.
This log is the independent observer of what the motors got.
"""
from __future__ import annotations

import json
import math
import os
import signal
import struct
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TextIO

from drivers import realtime
from drivers.busspec import BusSpecError, parse_bus_spec
from drivers.serial_framing import FrameDecoder
from drivers.transport import TransportError, open_pty_master, open_transport

from .c_build import BuildError
from heli_plant.models import PlantError, make_plant
from heli_plant.params import RigConfigError
from .rig_config import RigSetup
from .rules import encoder_counts

PLANT_SAMPLE = 0x400
PLANT_ENCODERS = 0x410
PLANT_LEN = 8
_SAMPLE = struct.Struct("<HhhBB")
_ENCODERS = struct.Struct("<hhhH")
STATE_ARMED = 0x01
STATE_FAULT_SHIFT = 1
STATE_FAULT_MASK = 0x1E
FAULT_BOARD = 15            # the board's own safe stop (board_fault: an exception, a bad configuration)
STATE_PREV_STALE = 0x40
STATE_LATE = 0x80
#: sample numbers further ahead than this are a restarted firmware, not a gap: one period is stepped
MAX_GAP = 1000
#: SCHED_FIFO priority asked for (never required), the virtual rig's (rig_process.RIG_PRIORITY): below the
#: host's 80; the plant answers inside the firmware's sample period
PLANT_PRIORITY = 70
PTY_SPEC = "serial:pty"
LOG_HEADER = ("sample,raw_sample,t,wall,v_front,v_back,seq,armed,fault,stale,late,gap,answered,"
              "elevation,pitch,travel\n")


def is_plant_frame(frame_id: int, length: int) -> bool:
    """The plant link's frames (the FrameDecoder's ``known``): its two ids, 8 bytes each."""
    return length == PLANT_LEN and frame_id in (PLANT_SAMPLE, PLANT_ENCODERS)


def encode_plant_sample(sample: int, v_front_mv: int, v_back_mv: int, seq: int, state: int) -> bytes:
    return _SAMPLE.pack(sample & 0xFFFF, v_front_mv, v_back_mv, seq & 0xFF, state & 0xFF)


def decode_plant_sample(data: bytes) -> tuple[int, int, int, int, int]:
    """-> (sample, v_front mV, v_back mV, seq low byte, state)."""
    return _SAMPLE.unpack(data)


def encode_plant_encoders(elevation: int, pitch: int, travel: int, sample: int) -> bytes:
    w = lambda n: ((n + 0x8000) & 0xFFFF) - 0x8000   # noqa: E731 (16-bit counter registers)
    return _ENCODERS.pack(w(elevation), w(pitch), w(travel), sample & 0xFFFF)


def decode_plant_encoders(data: bytes) -> tuple[int, int, int, int]:
    return _ENCODERS.unpack(data)


@dataclass
class PlantCounters:
    samples: int = 0          # PlantSample frames taken
    steps: int = 0            # periods the plant was stepped
    answered: int = 0         # PlantEncoders sent
    silenced: int = 0         # samples not answered (an injected encoder silence)
    gaps: int = 0             # samples that skipped sample numbers (the firmware skipped ticks)
    gap_periods: int = 0      # periods stepped over those gaps beyond one each
    duplicates: int = 0       # the same sample number again (not stepped, answered again)
    restarts: int = 0         # a sample number jump beyond MAX_GAP: a firmware that restarted
    late: int = 0             # samples the firmware flagged as served late
    stale: int = 0            # samples whose previous reading the firmware did not get in time
    armed_samples: int = 0
    rejected: int = 0         # frames the line carried that were not the plant link's


class PlantLog:
    """``plant_log.csv``, flushed every row (a SIGKILLed run keeps them), and ``plant_summary.json``."""

    def __init__(self, log_dir: str | os.PathLike) -> None:
        self.dir = Path(log_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.dir / "plant_log.csv", "w", buffering=1 << 16)
        self._fh.write(LOG_HEADER)
        self._fh.flush()

    def row(self, *values) -> None:
        self._fh.write("%d,%d,%.6f,%.6f,%.3f,%.3f,%d,%d,%d,%d,%d,%d,%d,%.7f,%.7f,%.7f\n" % values)
        self._fh.flush()

    def close(self, summary: dict) -> None:
        if not self._fh.closed:
            self._fh.close()
        tmp = self.dir / "plant_summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, self.dir / "plant_summary.json")


class PlantServer:
    """The plant side of the link: PlantSample in, PlantEncoders out (None: not answered)."""

    def __init__(self, setup: RigSetup, log: PlantLog | None = None, injection_clock: str = "arm") -> None:
        self.setup = setup
        self.plant = plant = make_plant(setup.params)
        fw = setup.firmware
        self.T = fw.sample_period
        self.log = log
        self.counters = PlantCounters()
        p = plant.params
        self._sign = fw.elevation_sign
        self._eps0 = plant.angles[0]        # power-on position: the encoders count from here
        self._off = (math.radians(p.elevation_offset_deg), math.radians(p.pitch_offset_deg))
        self._inj = setup.injection if setup.injection else None
        self._inj_clock = injection_clock
        self._inj_t0 = 0.0 if injection_clock == "power_on" else None
        self._last_raw: int | None = None
        self.n = 0                 # periods stepped: the plant's time is n * T
        self.sample = -1           # the last sample number, unwrapped
        self._seq = 0              # the applied seq, unwrapped
        self._armed = False
        self.voltages = (0.0, 0.0)
        self.last_state = 0
        self.failed: str | None = None
        self.wall_first: float | None = None
        self.wall_last: float | None = None

    def on_sample(self, payload: bytes, wall: float) -> bytes | None:
        c = self.counters
        raw, vf_mv, vb_mv, seq_lo, state = decode_plant_sample(payload)
        c.samples += 1
        if self.wall_first is None:
            self.wall_first = wall
        self.wall_last = wall
        gap = 0
        if self._last_raw is None:
            steps = 0                     # the first sample read: the power-on state, no period yet
            self.sample = raw
        else:
            d = (raw - self._last_raw) & 0xFFFF
            if d == 0:
                c.duplicates += 1
                steps = 0
            elif d > MAX_GAP:
                c.restarts += 1
                steps = 1
                self.sample += 1
            else:
                steps = d
                self.sample += d
                if d > 1:
                    c.gaps += 1
                    c.gap_periods += d - 1
                    gap = d - 1
        self._last_raw = raw
        self._seq += (seq_lo - self._seq) & 0xFF
        armed = bool(state & STATE_ARMED)
        fault = (state & STATE_FAULT_MASK) >> STATE_FAULT_SHIFT
        if armed and not self._armed and self._inj_clock == "arm":
            self._inj_t0 = self.n * self.T      # the scenario's t = 0: this arming
        self._armed = armed
        c.armed_samples += armed
        c.late += bool(state & STATE_LATE)
        c.stale += bool(state & STATE_PREV_STALE)
        self.last_state = state
        vf, vb = vf_mv * 0.001, vb_mv * 0.001
        self.voltages = (vf, vb)
        for _ in range(steps):
            self._step(vf, vb)
        counts, m_ok = self._read()
        answered = m_ok and self.failed is None
        if answered:
            c.answered += 1
        else:
            c.silenced += 1
        if self.log is not None:
            eps, rho, lam = self.plant.angles
            self.log.row(self.sample, raw, self.n * self.T, wall, vf, vb, self._seq, armed, fault,
                         bool(state & STATE_PREV_STALE), bool(state & STATE_LATE), gap, answered, eps, rho, lam)
        if not answered:
            return None
        return encode_plant_encoders(*counts, raw)

    def _inj_time(self, t: float):
        """The injection and its clock at rig time ``t`` (None before the first arming on the arm clock)."""
        if self._inj is None or self._inj_t0 is None:
            return None, t
        return self._inj, t - self._inj_t0

    def _step(self, vf: float, vb: float) -> None:
        if self.failed is not None:
            return
        T = self.T
        inj, t0 = self._inj_time(self.n * T)
        try:
            if inj is not None:
                inj.apply_plant_faults(self.plant, t0)
                d_eps, d_rho = inj.disturbance(t0)
                self.plant.step(vf, vb, T, d_eps, d_rho)
            else:
                self.plant.step(vf, vb, T)
        except PlantError as exc:
            self.failed = str(exc)      # never stepped again; the firmware sees silence from here
            return
        self.n += 1
        self.counters.steps += 1

    def _read(self) -> tuple[tuple[int, int, int], bool]:
        eps, rho, lam = self.plant.angles
        inj, ti = self._inj_time(self.n * self.T)
        fresh = True
        if inj is not None:
            eps, rho, lam = inj.measure(ti, eps, rho, lam)
            if inj.has_silence:
                fresh = not inj.silent(ti)
        return encoder_counts(self._sign, self._eps0, self._off, eps, rho, lam), fresh

    def summary(self) -> dict:
        c = self.counters
        span = (self.wall_last - self.wall_first) if self.wall_first is not None else 0.0
        return {
            "counters": asdict(c),
            "model": self.plant.name,
            "plant": getattr(self.plant, "core", "python"),   # which implementation stepped it: "c" or "python"
            "sample_rate_hz": self.setup.firmware.sample_rate_hz,
            "plant_time_s": self.n * self.T,
            "last_sample": self.sample,
            "last_seq": self._seq,
            "voltages": list(self.voltages),
            "armed": self._armed,
            "fault": (self.last_state & STATE_FAULT_MASK) >> STATE_FAULT_SHIFT,
            "plant_failed": self.failed,
            "injection": self.setup.injection.to_dict() if self.setup.injection else None,
            "injection_clock": self._inj_clock,
            # the emulator's clock against the wall's: samples received over the wall time they took
            "wall_s": span,
            "wall_rate_hz": (c.samples - 1) / span if span > 0 and c.samples > 1 else None,
        }


class _Stop:
    def __init__(self) -> None:
        self.signal: int | None = None

    def __call__(self, signum, frame) -> None:
        self.signal = signum


def open_plant_transport(spec: str, out: TextIO):
    """The plant's end of ``spec`` (serial only): ``serial:pty`` makes a pty and prints its path."""
    if spec == PTY_SPEC:
        tr, slave = open_pty_master(write_timeout=0.0)
        print(f"heli-rig plant: serial port {slave}", file=out, flush=True)
    else:
        try:
            bs = parse_bus_spec(spec)
        except BusSpecError as exc:
            raise ValueError(f"--bus: {exc}") from None
        if bs.kind != "serial":
            raise ValueError(f"--bus {spec}: the plant link is a serial line (serial:<port>, serial:pty)")
        tr = open_transport(bs)
    tr.decoder = FrameDecoder(known=is_plant_frame)   # the plant link's own two ids
    return tr


def run_plant(setup: RigSetup, bus: str, log_dir: str | None = None, model: str | None = None,
              out: TextIO = sys.stdout, err: TextIO = sys.stderr, config_name: str = "default rig",
              injection_clock: str = "arm") -> int:
    """Serve the plant link until SIGINT/SIGTERM/SIGHUP or the line fails; the exit code (0, 1 or 2)."""
    if model is not None:
        setup = replace(setup, params=setup.params.with_(model=model))
    try:
        log = PlantLog(log_dir) if log_dir else None
    except OSError as exc:
        print(f"heli-rig plant: --log-dir {log_dir}: cannot write: {exc}", file=err)
        return 2
    try:
        server = PlantServer(setup, log, injection_clock)
    except (PlantError, RigConfigError) as exc:
        print(f"heli-rig plant: {config_name}: [rig] model: {exc}", file=err)
        return 2
    except BuildError as exc:   # [rig] plant = "c" where the compiled plant cannot be built
        print(f'heli-rig plant: {config_name}: [rig] plant: "c": {exc}', file=err)
        return 2
    try:
        tr = open_plant_transport(bus, out)
    except ValueError as exc:
        print(f"heli-rig plant: {exc}", file=err)
        return 2
    except (TransportError, BusSpecError) as exc:
        print(f"heli-rig plant: {bus}: {exc}", file=err)
        return 1
    stop = _Stop()
    old = realtime.catch_stop_signals(stop)
    rt = realtime.request_realtime(priority=PLANT_PRIORITY)
    code, reason = 0, "stopped"
    seen_rejected = 0
    recv, send, on_sample = tr.recv, tr.send, server.on_sample
    print(f"heli-rig plant: ready (model {server.plant.name}, {setup.firmware.sample_rate_hz:g} Hz)",
          file=out, flush=True)
    try:
        while stop.signal is None:
            f = recv(0.2)
            if f is None:
                continue
            fid, payload, t = f
            if fid != PLANT_SAMPLE:
                server.counters.rejected += 1
                continue
            reply = on_sample(payload, t)
            if reply is not None:
                send(PLANT_ENCODERS, reply)
            if tr.stats.rejected != seen_rejected:
                server.counters.rejected += tr.stats.rejected - seen_rejected
                seen_rejected = tr.stats.rejected
        reason = signal.Signals(stop.signal).name
    except TransportError as exc:
        print(f"heli-rig plant: {bus}: {exc}", file=err)
        code, reason = 1, f"transport failure: {exc}"
    finally:
        realtime.release_realtime(rt)
        s = server.summary()
        s.update({"bus": bus, "exit_reason": reason, "transport": asdict(tr.stats), "config": config_name,
                  "realtime": rt.to_dict()})
        if log is not None:
            log.close(s)
        tr.close()
        for sig, h in old.items():
            signal.signal(sig, h)
    return code

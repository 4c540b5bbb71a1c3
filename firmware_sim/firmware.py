"""What the rig's microcontroller does, around a plant model.

The same object runs embedded in the host's process (the ``sim`` bus, stepped
in lockstep with simulated time) and in the ``heli-rig`` process (stepped in
real time).  It has no clock of its own: every call passes the rig time
``now`` in seconds since power-on (construction), so a test can drive it with
exact times and the watchdog trips exactly after its configured time.

The rules themselves live in a firmware core that sees only what a
microcontroller sees (integer microseconds, encoder counts, frames, motor
millivolts): the Python one (``rules.FirmwareRules``) or the C one
(``c_core.CCore``, firmware/core/heli_fw.c through cffi), chosen by
``[firmware] core`` (or ``core=``); the two take every decision alike (a
differential test holds them equal).  This object is the board around the core:
the plant stepped at each sample, the injected disturbances and faults, the
encoders' quantisation (``rules.encoder_counts``), the current sense of a stalled
rotor (``|V| / motor_resistance_ohm``, in mA), and the rig's logs.

Timing model.  Sample ``k`` happens at rig time ``k * T`` (``round(k * 1e6 / rate)``
us for the core).  At a sample the plant is first stepped over the period that
just ended with the voltages applied during it (zero-order hold), then the
encoders are read and the core runs the sample.  A command received at time
``now`` first runs every sample due at or before ``now`` (so nothing before it
sees the new voltage) and is then applied at once, as the MCU's receive interrupt
would: in lockstep, where commands arrive exactly at sample instants, this is the
exact ZOH of a discrete controller; in real time a command is taken to act from
the sample just before it arrived (at most one period early).

Frames queued by ``receive`` (a RigStatus on a state change) and by samples are
returned by the next ``advance``, in order, in one reused list.

Injection clock.  Disturbances and faults run on the rig clock (from power-on)
by default, as a rig file's own; ``injection_clock="arm"`` (``heli-rig
--scenario``) runs them from each arming instead, so that a scenario's times
are the flight's (within the few ms between the arm and the host's first tick).

A plant model that fails (a state that is no longer finite: a simulator fault,
never a physical one) stops the motors, disarms and is never stepped again; the
PlantError goes to the caller once.  (The core's own rules: rules.py.)
"""
from __future__ import annotations

import errno
import fcntl
import json
import math
import os
import stat
import sys
from dataclasses import fields, replace
from pathlib import Path

from drivers import protocol as P

from heli_plant.cbuild import unavailable
from heli_plant.models import Plant, PlantError
from .rig_config import FirmwareConfig
from .rules import (LATCHED_FAULTS, SECOND_SENDER_EVIDENCE, SECOND_SENDER_SPAN_US,  # noqa: F401 (re-exported)
                    V_ARMED, V_FOREIGN, V_REJECTED, VERDICTS, FirmwareRules, RigCounters, core_config,
                    encoder_counts)
from .rules import COUNTER_NAMES

FIRMWARE_FIELDS = tuple(f.name for f in fields(FirmwareConfig))

#: s, the second-sender span in the units this module's callers used before the integer core
SECOND_SENDER_SPAN_S = SECOND_SENDER_SPAN_US / 1e6


_AUTO_SAID = False


def make_core(name: str, cfg):
    """The firmware core ``name`` ("python", "c" or "auto") set up with the integer settings ``cfg``.

    "c" builds and loads firmware/core through cffi (c_core); where that cannot be done it raises
    c_core.CoreUnavailable with one line saying what is missing.  "auto" is "c" where it can be built,
    else "python", said once on stderr.
    """
    global _AUTO_SAID
    if name == "python":
        return FirmwareRules(cfg)
    if name in ("c", "auto"):
        from .c_core import CCore, CoreUnavailable
        try:
            return CCore(cfg)
        except CoreUnavailable as exc:
            if name == "c":
                raise
            if not _AUTO_SAID:
                _AUTO_SAID = True
                print(f"rig firmware: the C core is unavailable ({exc}); running the Python core (slower, the "
                      "same rules; rig_summary.json firmware.core says which ran)", file=sys.stderr)
            return FirmwareRules(cfg)
    raise ValueError(f"firmware core {name!r} is not 'python', 'c' or 'auto'")


class _Discard:
    """Where a failed log's rows go: nowhere (the failure was raised once, and is in ``RigLog.failed``)."""

    def write(self, data) -> int:
        return len(data)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def _held(path: Path) -> int:
    """``path`` opened for writing, held (an exclusive ``flock``, which the kernel drops when the process
    ends, however it ends), then emptied: a rig log another rig process is writing is refused (OSError,
    EBUSY) before it is touched, and a host clearing an earlier run from a directory it shares with a live
    rig leaves the rig's files alone (heli_hil.run_files).  A file system without flock: unheld."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise OSError(errno.EBUSY, f"another rig is writing its logs there ({path.name} is held)") from None
    except OSError:
        pass
    if stat.S_ISREG(os.fstat(fd).st_mode):   # (what O_TRUNC did: a device, /dev/full say, is not truncated)
        os.ftruncate(fd, 0)
    return fd


class RigLog:
    """Rig-side log in ``log_dir``: ``rig_log.csv`` (one row a sample), ``rig_rx.csv`` (one row a frame
    received, with what the firmware did with it) and, on ``close``, ``rig_summary.json``.

    Rows go through large buffered files and are flushed every ``flush_rows``
    samples, so the per-sample cost is one ``%``-format and a buffered write.

    A write that fails (a full disk, a lost mount) raises its OSError once, for the process to stop on
    as the fault it is; the log then takes no more rows (``failed`` says why), so the safe stop after it
    (the motors to 0 V, its last sample) runs without raising again, and ``close`` writes the summary
    where it can: the log directory, else the temp directory.
    """

    SAMPLE_HEADER = ("t,sample,cmd_front,cmd_back,v_front,v_back,armed,flags,fault,"
                     "elevation,pitch,travel\n")
    #: ``sample``: the rig sample the frame took effect before (every sample numbered lower had run):
    #: where it landed among rig_log.csv's rows, which ``t`` (its arrival stamp) does not say when the
    #: rig process ran late and caught its samples up
    RX_HEADER = "t,frame_id,frame,verdict,a,b,c,d,sample\n"

    def __init__(self, log_dir: str | os.PathLike, flush_rows: int = 1000) -> None:
        self.dir = Path(log_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._samples = open(_held(self.dir / "rig_log.csv"), "wb", buffering=1 << 17)   # rows from C too (c_rig)
        self._rx = open(self.dir / "rig_rx.csv", "wb", buffering=1 << 16)
        self._samples.write(self.SAMPLE_HEADER.encode())
        self._rx.write(self.RX_HEADER.encode())
        self._flush_rows = flush_rows
        self._n = 0
        self.closed = False
        #: why the log takes no more rows (the OSError it raised), else None
        self.failed: str | None = None

    def _fail(self, exc: OSError) -> None:
        """Take no more rows, and say why; the files' buffered rows are given up (they cannot be written)."""
        if self.failed is None:
            self.failed = f"{self.dir}: {exc.strerror or exc}"
        files, self._samples, self._rx = (self._samples, self._rx), _Discard(), _Discard()
        for fh in files:
            try:
                fh.close()
            except OSError:
                pass

    def sample(self, t, k, cf, cb, vf, vb, armed, flags, fault, eps, rho, lam) -> None:
        try:
            self._samples.write(b"%.6f,%d,%.3f,%.3f,%.3f,%.3f,%d,%d,%d,%.7f,%.7f,%.7f\n"
                                % (t, k, cf, cb, vf, vb, armed, flags, fault, eps, rho, lam))
        except OSError as exc:
            self._fail(exc)
            raise
        self._n += 1
        if self._n >= self._flush_rows:
            self._n = 0
            self.flush()

    def sample_block(self, rows: bytes, since_flush: int) -> None:
        """Rows the C sample path formatted (c_rig), ``since_flush`` rows since the last flush counting
        them, flushed as ``sample`` would have (c_rig hands them over then, or when its buffer is full)."""
        try:
            self._samples.write(rows)
        except OSError as exc:
            self._fail(exc)
            raise
        self._n = since_flush
        if self._n >= self._flush_rows:
            self._n = 0
            self.flush()

    def received(self, t, frame_id, verdict, a=0, b=0, c=0, d=0, sample=0) -> None:
        name = P.FRAME_NAMES.get(frame_id, "unknown")
        self.received_block(f"{t:.6f},{frame_id},{name},{verdict},{a},{b},{c},{d},{sample}\n".encode())

    def received_block(self, rows: bytes) -> None:
        """Rows of frames received that the C sample path formatted (c_rig), in order."""
        try:
            self._rx.write(rows)
        except OSError as exc:
            self._fail(exc)
            raise

    def flush(self) -> None:
        try:
            self._samples.flush()
            self._rx.flush()
        except OSError as exc:
            self._fail(exc)
            raise

    def close(self, summary: dict) -> Path | None:
        """The files closed and ``rig_summary.json`` written: in the log directory, or (it cannot be written
        there) in the temp directory; the path it was written to (None: nowhere, or closed before)."""
        if self.closed:
            return None
        self.closed = True
        try:
            self._samples.close()
            self._rx.close()
        except OSError as exc:
            self._fail(exc)
        if self.failed is not None:
            summary = dict(summary, log_failed=self.failed)
        text = json.dumps(summary, indent=2, sort_keys=True) + "\n"
        import tempfile
        for where in (self.dir, Path(tempfile.gettempdir())):
            name = "rig_summary.json" if where == self.dir else f"heli-rig-summary-{self.dir.name}-{os.getpid()}.json"
            tmp = where / (name + ".tmp")
            try:
                tmp.write_text(text)
                os.replace(tmp, where / name)
                return where / name
            except OSError:   # its own cut file, and (in the log directory) an earlier run's summary
                for stale in (tmp, where / "rig_summary.json") if where == self.dir else (tmp,):
                    try:
                        stale.unlink(missing_ok=True)
                    except OSError:
                        pass
        return None


class RigFirmware:
    """The rig microcontroller's rules (a firmware core, see rules.py) around ``plant``.

    ``core`` overrides ``config.core`` ("python", "c" or "auto"); the one that runs is ``config.core`` after.
    """

    #: when set, the core a RigFirmware built without ``core=`` runs, whatever its config says: the tests'
    #: parametrisation of the virtual rig's suites over both cores (tests/conftest.py); None otherwise
    default_core: str | None = None

    def __init__(self, plant: Plant, config: FirmwareConfig | None = None, injection=None,
                 log: RigLog | None = None, injection_clock: str = "power_on", core: str | None = None) -> None:
        self.plant = plant
        config = (config or FirmwareConfig()).validated()
        if core is None:
            core = RigFirmware.default_core
        if core is not None and core != config.core:
            config = replace(config, core=core).validated()
        self.config = config
        self.injection = injection
        self._inj = injection if injection else None  # Injection is falsy when nothing is injected
        if injection_clock not in ("power_on", "arm"):
            raise ValueError(f"injection_clock: {injection_clock!r} is not 'power_on' or 'arm'")
        self.injection_clock = injection_clock
        #: rig time the injection's t = 0 is at: power-on, or the last arming (None: not armed yet)
        self._inj_t0 = 0.0 if injection_clock == "power_on" else None
        self._stalls = bool(self._inj is not None and self._inj.has_stalls)
        self._silences = bool(self._inj is not None and self._inj.has_silence)
        self.log = log
        self.sample_period = T = config.sample_period
        self._T = T
        self._us_per_sample = 1e6 / config.sample_rate_hz
        self._sign = config.elevation_sign
        p = plant.params
        self._eps0 = plant.angles[0]  # power-on position: encoders count from here
        self._enc_off = (math.radians(p.elevation_offset_deg), math.radians(p.pitch_offset_deg))  # rig's offsets
        self.core_config = core_config(config, p, self._eps0)
        self.core = make_core(config.core, self.core_config)
        if config.core == "auto":   # the one that runs, as config.core says after
            self.config = config = replace(config, core="python" if isinstance(self.core, FirmwareRules) else "c")
        self._r_motor = config.motor_resistance_ohm
        self._lim_mv = self.core_config.v_limit_mv
        self._vf = 0.0               # V on the motors (the Python path's: the C path keeps its own, see voltages)
        self._vb = 0.0
        self.plant_failed = None            # the PlantError's message once the model has failed
        self._k = 0                  # index of the next sample to run
        self._out: list[tuple[int, bytes]] = []
        self._out_taken = False
        self.now = 0.0
        self.closed = False
        #: the samples in one C call (c_rig) on the C core with the compiled plant, or None: the Python path
        self._c_path = None
        self._c_upto = -1            # us: the C path has run every sample due up to here
        self.sample_path = "python"
        self.sample_path_note = None   # why the C path does not run where it could have
        if config.core == "c":
            from . import c_rig
            why = c_rig.unsupported(self) or unavailable(c_rig.load)
            if why is None:
                self._c_path = c_rig.CSamplePath(self)
                self.sample_path = "c"
            else:
                self.sample_path_note = why

    # -- the core's state ------------------------------------------------------------
    @property
    def counters(self):
        return self.core.counters

    def _flag(name: str, doc: str):
        # a core's state bit as a bool; settable (a test that puts the rig in a state directly)
        def get(self) -> bool:
            return bool(getattr(self.core, name))

        def set_(self, value: bool) -> None:
            setattr(self.core, name, bool(value))
        return property(get, set_, doc=doc)

    armed = _flag("armed", "Motors enabled.")
    watchdog_tripped = _flag("watchdog_tripped", "Latched by the watchdog until a reset.")
    estop_latched = _flag("estop_latched", "Latched by an EStop until a reset.")
    second_sender = _flag("second_sender", "Latched by a second sender until a reset.")
    clamping = _flag("clamping", "The last applied command was clamped.")
    del _flag

    @property
    def latched_fault(self) -> int:
        """bad_command, encoder, overcurrent or encoder_silent until a reset (settable, for tests)."""
        return self.core.latched_fault

    @latched_fault.setter
    def latched_fault(self, code: int) -> None:
        self.core.latched_fault = code

    @property
    def flags(self) -> int:
        return self.core.flags

    @property
    def fault(self) -> int:
        return self.core.fault

    @property
    def sample(self) -> int:
        """The last sample run (-1 before the first)."""
        path = self._c_path
        return (self._k if path is None else path.rig.k) - 1

    @property
    def voltages(self) -> tuple[float, float]:
        """V on the motors now (front, back)."""
        path = self._c_path
        if path is None:
            return self._vf, self._vb
        r = path.rig
        return r.v_front, r.v_back

    # -- the core's frames and voltages -----------------------------------------------
    def _volts(self, mv: int) -> float:
        # the clamp's value exactly as configured, every other as the wire's mV times its LSB
        if mv == self._lim_mv:
            return self.config.v_limit
        if mv == -self._lim_mv:
            return -self.config.v_limit
        return mv * P.VOLT_LSB

    def _queue(self, frames) -> None:
        """Frames for the next ``advance`` to return (a fresh list once the caller has taken the last)."""
        if self._out_taken:
            self._out.clear()
            self._out_taken = False
        self._out.extend(frames)

    def _collect(self) -> None:
        """Take the core's frames into the output list, and its motor voltages."""
        frames = self.core.take()
        if frames:
            self._queue(frames)
        mf, mb = self.core.motor_mv
        self._vf = vf = self._volts(mf)
        self._vb = vb = self._volts(mb)
        path = self._c_path
        if path is not None:   # the C path's own, which its next samples step the plant with
            r = path.rig
            r.v_front, r.v_back = vf, vb

    # -- host -> rig ----------------------------------------------------------------
    def count_rejected(self, n: int) -> None:
        """Frames a transport dropped as not understood below us (garbage bytes, unknown ids)."""
        if n > 0:
            self.core.count_rejected(n)

    def receive(self, frame_id: int, payload: bytes, now: float) -> None:
        """One frame from the host at rig time ``now``.  Never raises on what the host sends."""
        path = self._c_path
        if path is not None:
            if len(payload) > 8 or not 0 <= frame_id <= 0x7FF:   # not a frame the core's types hold: as below,
                if self.log is not None:                            # after the rows of those received before it
                    rx = path.take_rx()
                    if rx:
                        self.log.received_block(rx)
                path = None
        if path is not None:
            if type(payload) is not bytes:
                payload = bytes(payload)
            now_us = round(now * 1e6)
            if now > self.now:
                self.now = now
            if now_us > self._c_upto:   # (a plant that fails raises, the path left)
                self._run_c(now_us)
            verdict = path.frame(frame_id, payload, len(payload), now_us, now)
            if verdict & path.FRAMES:
                self._queue(path.take_frames())
            if verdict & path.RX_FULL:
                self._take_c_log()
            verdict &= 0xFF
            if verdict == V_ARMED and self.injection_clock == "arm":
                self._inj_t0 = now
            return
        self._run_until(now)
        core = self.core
        verdict = core.on_frame(frame_id, bytes(payload), round(now * 1e6))
        self._collect()
        if verdict == V_ARMED and self.injection_clock == "arm":
            self._inj_t0 = now   # the scenario's t = 0: this arming
        if self.log and verdict != V_FOREIGN:
            a, b, c, d = core.rx_info
            if frame_id == P.MOTOR_COMMAND and verdict != V_REJECTED:
                a, b = f"{self._volts(a):.3f}", f"{self._volts(b):.3f}"
            self.log.received(now, frame_id, VERDICTS[verdict], a, b, c, d, self.sample + 1)

    # -- samples ----------------------------------------------------------------------
    def advance(self, now: float) -> list[tuple[int, bytes]]:
        """Run every sample instant <= ``now``; the frames to send, in order (a reused list)."""
        self._run_until(now)
        if self._out_taken:  # nothing new since the caller took the list
            self._out.clear()
        self._out_taken = True
        return self._out

    def _run_until(self, now: float) -> None:
        if now > self.now:
            self.now = now
        now_us = round(now * 1e6)
        us = self._us_per_sample
        if self._c_path is not None:   # (None again once the plant has failed)
            if now_us > self._c_upto:
                self._run_c(now_us)
            return
        while round(self._k * us) <= now_us:
            self._sample(self._k, now_us)
            self._k += 1

    def _sample(self, k: int, now_us: int) -> None:
        plant = self.plant
        inj = self._inj
        T = self._T
        t = k * T
        ti = t   # the injection's clock: rig time, or time since arming (nothing injected before it)
        if inj is not None:
            if self._inj_t0 is None:
                inj = None
            else:
                ti = t - self._inj_t0
        if k > 0 and self.plant_failed is None:
            t0 = ti - T
            try:
                if inj is not None:
                    inj.apply_plant_faults(plant, t0)
                    d_eps, d_rho = inj.disturbance(t0)
                    plant.step(self._vf, self._vb, T, d_eps, d_rho)
                else:
                    plant.step(self._vf, self._vb, T)
            except PlantError as exc:
                self.plant_failed = str(exc)
                self.core.stop_motors(False)
                self._collect()
                raise
        eps, rho, lam = plant.angles
        current = (0, 0)
        fresh = True
        if inj is not None:
            m_eps, m_rho, m_lam = inj.measure(ti, eps, rho, lam)
            if self._stalls:
                # the current sense over the period that just ended: a stalled rotor draws |V| / R
                sf, sb = inj.stalled(ti - T)
                mf, mb = self.core.motor_mv
                r = self._r_motor
                current = (int(abs(mf) / r) if sf else 0, int(abs(mb) / r) if sb else 0)
            if self._silences:
                fresh = not inj.silent(ti)
        else:
            m_eps, m_rho, m_lam = eps, rho, lam
        counts = encoder_counts(self._sign, self._eps0, self._enc_off, m_eps, m_rho, m_lam)
        core = self.core
        core.on_sample(round(k * self._us_per_sample), counts, fresh, current, now_us)
        self._collect()
        if self.log is not None:
            cf, cb = core.command_mv
            self.log.sample(t, k, cf * P.VOLT_LSB, cb * P.VOLT_LSB, self._vf, self._vb, core.armed,
                            core.flags, core.fault, eps, rho, lam)

    def _run_c(self, now_us: int) -> None:
        """Every sample due at ``now_us`` on the C path (c_rig): what ``_sample`` does, in one call or a few."""
        path = self._c_path
        inj_t0 = self._inj_t0 if self._inj is not None else None
        inj_on, inj_t0 = (0, 0.0) if inj_t0 is None else (1, inj_t0)
        log = self.log
        while True:
            status = path.run(now_us, inj_on, inj_t0)
            r = path.rig
            if r.n_frames:
                self._queue(path.take_frames())
            if status == path.DONE:
                self._c_upto = now_us
                return
            if status == path.MORE:
                if log is not None and r.log_len:   # a flush due (or the buffer full); then on
                    self._take_c_log()
                continue
            self._take_c_log()   # what came before it, in the files, as the Python path has it there
            self._k, self._vf, self._vb = r.k, r.v_front, r.v_back   # the Python path's state from here
            if status == path.COUNTS:   # an angle past any count: where the Python path's floor raises
                raise OverflowError("cannot convert float infinity to integer")
            # the plant refused the step: as _sample does on a PlantError, and the Python path from here on
            self._c_path = None
            exc = PlantError(self.plant._why(*path.failure()))
            self.plant_failed = str(exc)
            self.core.stop_motors(False)
            self._collect()
            raise exc

    def _take_c_log(self) -> None:
        """The rows the C path formatted into its buffers, to the log's files: the frames received first,
        so that a flush (due with the samples' rows) leaves both files as the Python path's would."""
        path, log = self._c_path, self.log
        if path is None or log is None:
            return
        rx = path.take_rx()
        if rx:
            log.received_block(rx)
        log.sample_block(*path.take_log())

    # -- shutdown ------------------------------------------------------------------------
    def stop_motors(self) -> None:
        """Motors to 0 V and disarmed (the process is going away); queues a RigStatus saying so."""
        self.core.stop_motors(True)
        self._collect()

    def summary(self) -> dict:
        c = self.counters
        return {
            "counters": {name: getattr(c, name) for name in COUNTER_NAMES},
            "armed": self.armed,
            "voltages": list(self.voltages),
            "flags": self.flags,
            "fault": P.FAULT_NAMES.get(self.fault, str(self.fault)),
            "watchdog_tripped": self.watchdog_tripped,
            "estop_latched": self.estop_latched,
            "second_sender": self.second_sender,
            "latched_fault": P.FAULT_NAMES.get(self.latched_fault, str(self.latched_fault)),
            "plant_failed": self.plant_failed,
            "injection": self.injection.to_dict() if self.injection else None,
            "injection_clock": self.injection_clock,
            "rig_time_s": self.now,
            "sample_rate_hz": self.config.sample_rate_hz,
            "model": self.plant.name,
            "plant": getattr(self.plant, "core", "python"),   # which implementation stepped it: "c" or "python"
            # the samples' glue: "c" (c_rig, one call for the samples due) or "python" (the note: why not "c")
            "sample_path": self.sample_path,
            "sample_path_note": self.sample_path_note,
            "firmware": {f: getattr(self.config, f) for f in FIRMWARE_FIELDS},
        }

    def close(self, extra: dict | None = None) -> Path | None:
        """Motors to 0 V, flush the log and write ``rig_summary.json`` (counters) when logging; where it
        was written (``RigLog.close``)."""
        if self.closed:
            return
        self.closed = True
        self.stop_motors()
        try:
            self._take_c_log()
        except OSError:      # the log failed with these rows: RigLog.failed says so, and the summary
            pass
        written = None
        if self.log is not None:
            s = self.summary()
            if extra:
                s.update(extra)
            written = self.log.close(s)
        self.core.close()
        return written

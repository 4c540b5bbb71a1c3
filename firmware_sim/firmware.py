"""What the rig's microcontroller does, around a plant model.

The same object runs embedded in the host's process (the ``sim`` bus, stepped
in lockstep with simulated time) and in the ``heli-rig`` process (stepped in
real time).  It has no clock of its own: every call passes the rig time
``now`` in seconds since power-on (construction), so a test can drive it with
exact times and the watchdog trips exactly after its configured time.

Timing model.  Sample ``k`` happens at rig time ``k * T``.  At a sample the
plant is first stepped over the period that just ended with the voltages
applied during it (zero-order hold), then the encoders are read and the
frames of that sample are queued.  A command received at time ``now`` first
runs every sample due at or before ``now`` (so nothing before it sees the new
voltage) and is then applied at once, as the MCU's receive interrupt would:
in lockstep, where commands arrive exactly at sample instants, this is the
exact ZOH of a discrete controller; in real time a command is taken to act
from the sample just before it arrived (at most one period early).

Frames queued by ``receive`` (a RigStatus on a state change) and by samples
are returned by the next ``advance``, in order, in one reused list.

One sender.  A MotorCommand is applied only when its sequence counter is 1 to
``P.SEQ_WINDOW`` ahead of the last applied one (the first command after ARM
sets it); every other is dropped and counted.  Only applied commands, and
heartbeats in the flying state whose counter advances, feed the watchdog.  A
second sender shows as commands dropped between applied ones: one sequence
number with two payloads, or foreign counters that keep arriving interleaved
with the armed one; either latches ``second_sender``: motors to 0 V, disarmed,
re-arming refused until a reset.

Latched faults.  Three more conditions stop the motors (0 V, disarmed) and latch
their RigStatus fault code until a reset, arming refused meanwhile, as a rig's
microcontroller would:

- ``bad_command``: a MotorCommand of the armed sequence (one it would apply)
  whose ``sample_ref`` names an Encoders sample the rig has not published yet:
  a command computed from a measurement that does not exist is a broken sender,
  not a late one;
- ``encoder``: an encoder reading that moved more in one sample than the beam
  can (``[firmware] encoder_max_rate_deg_s`` times the period, plus one count):
  a jumping encoder (a slipped disc, a noisy line; injected as an
  ``encoder_bias`` that starts mid-run).  A stuck encoder reads like a beam at
  rest and is the host's business (its rate and stale checks);
- ``overcurrent``: a motor's current above ``overcurrent_a`` for
  ``overcurrent_ms``.  The virtual rig has no motor-current model beyond this: a
  turning rotor is taken to draw less than the limit (its back-EMF), a stalled
  one (an injected ``rotor_stall``) draws ``|V| / motor_resistance_ohm``.

Injection clock.  Disturbances and faults run on the rig clock (from power-on)
by default, as a rig file's own; ``injection_clock="arm"`` (``heli-rig
--scenario``) runs them from each arming instead, so that a scenario's times
are the flight's (within the few ms between the arm and the host's first tick).

A plant model that fails (a state that is no longer finite: a simulator fault,
never a physical one) stops the motors, disarms and is never stepped again; the
PlantError goes to the caller once.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from drivers import protocol as P

from .models import Plant, PlantError
from .rig_config import FirmwareConfig

_RING = 256  # sample publish times kept for RigStatus.latency (256 ms at 1 kHz)
#: foreign MotorCommands, each dropped after an applied one, that make a second sender
SECOND_SENDER_EVIDENCE = 3
#: s: foreign commands further apart than this do not add up (a stray frame now and then is no sender)
SECOND_SENDER_SPAN_S = 0.5
#: fault codes that latch (besides watchdog, e-stop and second sender), cleared only by a reset
LATCHED_FAULTS = (P.FAULT_BAD_COMMAND, P.FAULT_ENCODER, P.FAULT_OVERCURRENT)


@dataclass
class RigCounters:
    rx: int = 0                # frames given to receive (or rejected below it, see count_rejected)
    tx: int = 0                # frames queued for sending
    rejected: int = 0          # frames not understood (unknown id/length, bad key or magic, garbage)
    replayed: int = 0          # motor commands dropped for their sequence counter (all kinds below)
    duplicates: int = 0        # of replayed: the last applied command again, byte for byte (CAN double reception)
    behind: int = 0            # of replayed: counter at or up to 32 behind the last applied one, new content
    out_of_window: int = 0     # of replayed: counter more than 32 ahead or behind (a stray, foreign or old frame)
    second_senders: int = 0    # times a second sender was detected (motors off, latched)
    bad_commands: int = 0      # commands of the armed sequence naming a sample not yet published (latched)
    encoder_faults: int = 0    # encoder readings that jumped further than the beam can move (latched)
    overcurrents: int = 0      # motor current over the limit for its time (latched)
    applied: int = 0           # motor commands accepted and applied
    clamped: int = 0           # of applied: clamped to +-v_limit
    ignored_disarmed: int = 0  # motor commands received while disarmed (0 V held)
    heartbeats: int = 0        # host heartbeats received
    heartbeat_feeds: int = 0   # of them: fed the watchdog (armed, flying, counter advancing)
    foreign: int = 0           # rig-to-host frames seen on a shared bus (ignored silently)
    arms: int = 0
    arm_refused: int = 0       # arm asked while a fault was latched
    disarms: int = 0
    resets: int = 0
    watchdog_trips: int = 0
    estops: int = 0
    samples: int = 0


class RigLog:
    """Rig-side log in ``log_dir``: ``rig_log.csv`` (one row a sample), ``rig_rx.csv`` (one row a frame
    received, with what the firmware did with it) and, on ``close``, ``rig_summary.json``.

    Rows go through large buffered files and are flushed every ``flush_rows``
    samples, so the per-sample cost is one ``%``-format and a buffered write.
    """

    SAMPLE_HEADER = ("t,sample,cmd_front,cmd_back,v_front,v_back,armed,flags,fault,"
                     "elevation,pitch,travel\n")
    RX_HEADER = "t,frame_id,frame,verdict,a,b,c,d\n"

    def __init__(self, log_dir: str | os.PathLike, flush_rows: int = 1000) -> None:
        self.dir = Path(log_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._samples = open(self.dir / "rig_log.csv", "w", buffering=1 << 17)
        self._rx = open(self.dir / "rig_rx.csv", "w", buffering=1 << 16)
        self._samples.write(self.SAMPLE_HEADER)
        self._rx.write(self.RX_HEADER)
        self._flush_rows = flush_rows
        self._n = 0
        self.closed = False

    def sample(self, t, k, cf, cb, vf, vb, armed, flags, fault, eps, rho, lam) -> None:
        self._samples.write("%.6f,%d,%.3f,%.3f,%.3f,%.3f,%d,%d,%d,%.7f,%.7f,%.7f\n"
                            % (t, k, cf, cb, vf, vb, armed, flags, fault, eps, rho, lam))
        self._n += 1
        if self._n >= self._flush_rows:
            self._n = 0
            self.flush()

    def received(self, t, frame_id, verdict, a=0, b=0, c=0, d=0) -> None:
        name = P.FRAME_NAMES.get(frame_id, "unknown")
        self._rx.write(f"{t:.6f},{frame_id},{name},{verdict},{a},{b},{c},{d}\n")

    def flush(self) -> None:
        self._samples.flush()
        self._rx.flush()

    def close(self, summary: dict) -> None:
        if self.closed:
            return
        self.closed = True
        self._samples.close()
        self._rx.close()
        tmp = self.dir / "rig_summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, self.dir / "rig_summary.json")


class RigFirmware:
    """The rig microcontroller's rules (see the DBC comments) around ``plant``."""

    def __init__(self, plant: Plant, config: FirmwareConfig | None = None, injection=None,
                 log: RigLog | None = None, injection_clock: str = "power_on") -> None:
        self.plant = plant
        self.config = config = (config or FirmwareConfig()).validated()
        self.injection = injection
        self._inj = injection if injection else None  # Injection is falsy when nothing is injected
        if injection_clock not in ("power_on", "arm"):
            raise ValueError(f"injection_clock: {injection_clock!r} is not 'power_on' or 'arm'")
        self.injection_clock = injection_clock
        #: rig time the injection's t = 0 is at: power-on, or the last arming (None: not armed yet)
        self._inj_t0 = 0.0 if injection_clock == "power_on" else None
        self._stalls = bool(self._inj is not None and self._inj.has_stalls)
        self.log = log
        self.counters = RigCounters()
        self.sample_period = T = config.sample_period
        self._watchdog_s = config.watchdog_ms / 1000.0
        self._status_period = config.status_period_ms / 1000.0
        self._hb_period = config.heartbeat_period_ms / 1000.0
        self._v_limit = config.v_limit
        self._sign = config.elevation_sign
        p = plant.params
        margin = math.radians(config.limit_margin_deg)
        self._eps_lo = p.elevation_min + margin
        self._eps_hi = p.elevation_max - margin
        self._rho_lim = p.pitch_limit - margin
        self._eps0 = plant.angles[0]  # power-on position: encoders count from here
        self._enc_off = (math.radians(p.elevation_offset_deg), math.radians(p.pitch_offset_deg))  # rig's offsets
        #: rad an encoder may move in one sample: the beam's fastest plus one count (a jump beyond is a fault)
        self._enc_step = math.radians(config.encoder_max_rate_deg_s) * T + 2.0 * math.pi / P.COUNTS_PER_REV_ELEVATION
        self._enc_prev = None        # the previous sample's measured angles
        self._oc_limit = config.overcurrent_a
        self._oc_s = config.overcurrent_ms / 1000.0
        self._r_motor = config.motor_resistance_ohm
        self._oc_since = [None, None]   # rig time each motor's current went over the limit
        self._T = T
        # state
        self.armed = False
        self.watchdog_tripped = False
        self.estop_latched = False
        self.clamping = False
        self.voltages = (0.0, 0.0)
        self._vf = 0.0
        self._vb = 0.0
        self._cmd_f = 0.0
        self._cmd_b = 0.0
        self._have_seq = False
        self._last_seq = 0
        self._last_payload = b""      # the last applied MotorCommand, to tell a duplicate from a conflict
        self._applied_since_foreign = False
        self._foreign_score = 0
        self._t_foreign = -1e9
        self._have_hb = False
        self._last_hb = 0
        self.second_sender = False
        self.latched_fault = P.FAULT_NONE   # bad_command, encoder or overcurrent, until a reset
        self.plant_failed = None            # the PlantError's message once the model has failed
        self._applied_seq = 0
        self._latency_us = 0
        self._t_feed = 0.0
        self._k = 0                  # index of the next sample to run
        self._next_status = 0.0
        self._next_hb = 0.0
        self._hb_counter = 0
        self._sent_state = -1        # (flags | fault << 8) last put in a RigStatus
        self._limit_flags = 0
        self._ring = [0.0] * _RING   # publish time of sample k at [k % _RING]
        self._out: list[tuple[int, bytes]] = []
        self._out_taken = False
        self.now = 0.0
        self.closed = False

    # -- state as the status frame reports it ----------------------------------------
    @property
    def flags(self) -> int:
        f = self._limit_flags
        if self.armed:
            f |= P.FLAG_ARMED
        if self.watchdog_tripped:
            f |= P.FLAG_WATCHDOG
        if self.estop_latched:
            f |= P.FLAG_ESTOP
        if self.clamping:
            f |= P.FLAG_CLAMPED
        if self.second_sender:
            f |= P.FLAG_SECOND_SENDER
        return f

    @property
    def fault(self) -> int:
        if self.estop_latched:
            return P.FAULT_ESTOP
        if self.watchdog_tripped:
            return P.FAULT_WATCHDOG
        if self.second_sender:
            return P.FAULT_SECOND_SENDER
        return self.latched_fault

    @property
    def sample(self) -> int:
        """The last sample run (-1 before the first)."""
        return self._k - 1

    # -- output queue -------------------------------------------------------------
    def _emit(self, frame_id: int, payload: bytes) -> None:
        if self._out_taken:
            self._out.clear()
            self._out_taken = False
        self._out.append((frame_id, payload))
        self.counters.tx += 1

    def _status(self) -> None:
        flags = self.flags
        fault = self.fault
        self._sent_state = flags | (fault << 8)
        c = self.counters
        self._emit(P.RIG_STATUS, P.encode_rig_status(flags, fault, self._applied_seq, self._latency_us,
                                                     c.rejected, c.replayed))

    def _status_if_changed(self) -> None:
        if (self.flags | (self.fault << 8)) != self._sent_state:
            self._status()

    def _zero(self) -> None:
        self._vf = self._vb = 0.0
        self.voltages = (0.0, 0.0)
        self.clamping = False

    def _latch(self, code: int) -> None:
        """A latched fault: motors to 0 V at once, disarmed, arming refused until a reset."""
        if self.latched_fault == P.FAULT_NONE:
            self.latched_fault = code
        self.armed = False
        self._zero()

    # -- host -> rig ----------------------------------------------------------------
    def count_rejected(self, n: int) -> None:
        """Frames a transport dropped as not understood below us (garbage bytes, unknown ids)."""
        if n > 0:
            self.counters.rx += n
            self.counters.rejected += n

    def receive(self, frame_id: int, payload: bytes, now: float) -> None:
        """One frame from the host at rig time ``now``.  Never raises on what the host sends."""
        self._run_until(now)
        c = self.counters
        c.rx += 1
        log = self.log
        n = len(payload)
        if frame_id in P.RIG_TO_HOST:
            c.foreign += 1
            return
        if frame_id not in P.HOST_TO_RIG or P.FRAME_LENGTHS[frame_id] != n:
            c.rejected += 1
            if log:
                log.received(now, frame_id, "rejected", n)
            return
        if frame_id == P.MOTOR_COMMAND:
            self._motor(payload, now)
        elif frame_id == P.HOST_HEARTBEAT:
            counter, state = P.decode_host_heartbeat(payload)
            c.heartbeats += 1
            verdict = "heartbeat"
            # feeds the watchdog only from a flying host whose counter advances: an idle or a
            # stuck heartbeat (or one replayed) must not hold an armed rig at a voltage nobody sends
            if self.armed and state == P.HOST_FLYING:
                if self._have_hb and P.seq_in_window(counter, self._last_hb):
                    self._t_feed = now
                    c.heartbeat_feeds += 1
                    verdict = "heartbeat_fed"
                if not self._have_hb or P.seq_in_window(counter, self._last_hb):
                    self._have_hb = True
                    self._last_hb = counter
            if log:
                log.received(now, frame_id, verdict, counter, state)
        elif frame_id == P.ENABLE:
            self._enable(payload, now)
        else:  # ESTOP
            magic, reason = P.decode_estop(payload)
            if magic != P.ESTOP_MAGIC:
                c.rejected += 1
                verdict = "rejected"
            else:
                c.estops += 1
                self.estop_latched = True
                self.armed = False
                self._zero()
                verdict = "estop"
            if log:
                log.received(now, frame_id, verdict, magic, reason)
        self._status_if_changed()

    def _motor(self, payload: bytes, now: float) -> None:
        c = self.counters
        vf, vb, seq, ref = P.decode_motor_command(payload)
        self._cmd_f = vf
        self._cmd_b = vb
        d = (seq - self._last_seq) & 0xFFFF
        if not self.armed:
            c.ignored_disarmed += 1
            verdict = "disarmed"
        elif self._have_seq and not 0 < d <= P.SEQ_WINDOW:
            c.replayed += 1
            if d == 0 and payload == self._last_payload:
                c.duplicates += 1        # the same frame twice (CAN double reception): harmless
                verdict = "duplicate"
            else:
                if d == 0 or d >= 0x10000 - P.SEQ_WINDOW:
                    c.behind += 1
                    verdict = "behind"
                else:
                    c.out_of_window += 1
                    verdict = "out_of_window"
                self._foreign(d == 0, now)
                if self.second_sender:
                    verdict = "second_sender"   # this frame made it one: motors off, latched
        elif (ref - self._k + 1) & 0xFFFF and ((ref - self._k + 1) & 0xFFFF) < 0x8000:
            # computed from sample ``ref``, which the rig has not published (its last is k - 1): no sender
            # that reads this rig's encoders can have sent it
            c.bad_commands += 1
            self._latch(P.FAULT_BAD_COMMAND)
            verdict = "bad_command"
        else:
            self._have_seq = True
            self._last_seq = self._applied_seq = seq
            self._last_payload = bytes(payload)
            self._applied_since_foreign = True
            self._t_feed = now
            lim = self._v_limit
            clamped = False
            if vf > lim:
                vf, clamped = lim, True
            elif vf < -lim:
                vf, clamped = -lim, True
            if vb > lim:
                vb, clamped = lim, True
            elif vb < -lim:
                vb, clamped = -lim, True
            self._vf = vf
            self._vb = vb
            self.voltages = (vf, vb)
            self.clamping = clamped
            c.applied += 1
            if clamped:
                c.clamped += 1
            self._latency_us = self._latency(ref, now)
            verdict = "applied"
        if self.log:
            self.log.received(now, P.MOTOR_COMMAND, verdict, f"{vf:.3f}", f"{vb:.3f}", seq, ref)

    def _foreign(self, conflict: bool, now: float) -> None:
        """A dropped MotorCommand that is not a duplicate: evidence of a second sender.

        One sequence number with two payloads (``conflict``) can only come from two senders (CAN and
        the serial framing both carry a CRC): that is enough at once.  Otherwise the evidence is
        foreign counters that keep arriving interleaved with applied ones: ``SECOND_SENDER_EVIDENCE``
        drops, each after an applied command, none more than ``SECOND_SENDER_SPAN_S`` after the last.
        A burst of stale frames with nothing applied between them counts once; a single stray frame
        (however far its counter) never trips it.
        """
        if now - self._t_foreign > SECOND_SENDER_SPAN_S:
            self._foreign_score = 0
        self._t_foreign = now
        if self._applied_since_foreign:
            self._foreign_score += 1
            self._applied_since_foreign = False
        if conflict or self._foreign_score >= SECOND_SENDER_EVIDENCE:
            self.second_sender = True
            self.armed = False
            self._zero()
            self.counters.second_senders += 1

    def _latency(self, ref: int, now: float) -> int:
        """Rig time (us) from the publish of Encoders sample ``ref`` to ``now``; 65535 if not known."""
        last = self._k - 1
        age = (last - ref) & 0xFFFF
        if last < 0 or age >= _RING or age > last:
            return 65535
        us = round((now - self._ring[(last - age) % _RING]) * 1e6)
        return 0 if us < 0 else (65535 if us > 65535 else us)

    def _enable(self, payload: bytes, now: float) -> None:
        c = self.counters
        command, key, seq = P.decode_enable(payload)
        if key != P.ENABLE_KEY or command not in (P.CMD_ARM, P.CMD_DISARM, P.CMD_RESET):
            c.rejected += 1
            verdict = "rejected"
        elif command == P.CMD_ARM:
            if self.estop_latched or self.watchdog_tripped or self.second_sender or self.latched_fault:
                c.arm_refused += 1
                verdict = "arm_refused"
            else:
                # a fresh sequence window whether or not it was armed: the first command after
                # arm is accepted whatever its seq, and sets the window from there
                self._new_window()
                if self.armed:
                    verdict = "already_armed"
                else:
                    self.armed = True
                    self._t_feed = now
                    c.arms += 1
                    verdict = "armed"
                    if self.injection_clock == "arm":
                        self._inj_t0 = now   # the scenario's t = 0: this arming
        elif command == P.CMD_DISARM:
            if self.armed:
                c.disarms += 1
            self.armed = False
            self._zero()
            verdict = "disarmed"
        else:  # reset: clear latched faults, stay disarmed
            self.estop_latched = False
            self.watchdog_tripped = False
            self.second_sender = False
            self.latched_fault = P.FAULT_NONE
            self._oc_since = [None, None]
            self._new_window()
            self.armed = False
            self._zero()
            c.resets += 1
            verdict = "reset"
        if self.log:
            self.log.received(now, P.ENABLE, verdict, command, key, seq)

    def _new_window(self) -> None:
        self._have_seq = False
        self._have_hb = False
        self._foreign_score = 0
        self._applied_since_foreign = False
        self._t_foreign = -1e9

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
        T = self._T
        limit = now + 1e-9 * T  # float slack so k*T == now counts as due
        while self._k * T <= limit:
            self._sample(self._k, self._k * T, now)
            self._k += 1

    def _sample(self, k: int, t: float, now: float) -> None:
        plant = self.plant
        inj = self._inj
        T = self._T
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
                self.armed = False
                self._zero()
                self._status_if_changed()
                raise
        # watchdog: only while armed; trips when no applied command / advancing flying heartbeat for watchdog_ms
        if self.armed and t - self._t_feed + 1e-9 >= self._watchdog_s:
            self.armed = False
            self.watchdog_tripped = True
            self._zero()
            self.counters.watchdog_trips += 1
        x = plant.state
        eps, rho, lam = x[0], x[1], x[2]
        lf = 0
        if eps <= self._eps_lo or eps >= self._eps_hi:
            lf = P.FLAG_ELEVATION_LIMIT
        if rho <= -self._rho_lim or rho >= self._rho_lim:
            lf |= P.FLAG_PITCH_LIMIT
        self._limit_flags = lf
        if inj is not None:
            m_eps, m_rho, m_lam = inj.measure(ti, eps, rho, lam)
            if self._stalls:
                self._current(inj.stalled(ti - T), t)   # the period that just ended
        else:
            m_eps, m_rho, m_lam = eps, rho, lam
        prev = self._enc_prev
        if prev is not None:
            step = self._enc_step
            if (abs(m_eps - prev[0]) > step or abs(m_rho - prev[1]) > step or abs(m_lam - prev[2]) > step) \
                    and self.latched_fault == P.FAULT_NONE:
                self.counters.encoder_faults += 1
                self._latch(P.FAULT_ENCODER)
        self._enc_prev = (m_eps, m_rho, m_lam)
        r2c = P.rad_to_counts
        off = self._enc_off
        self._emit(P.ENCODERS, P.encode_encoders(r2c(self._sign * (m_eps - self._eps0 + off[0]),
                                                     P.COUNTS_PER_REV_ELEVATION),
                                                 r2c(m_rho + off[1], P.COUNTS_PER_REV_PITCH),
                                                 r2c(m_lam, P.COUNTS_PER_REV_TRAVEL), k))
        self._ring[k % _RING] = now
        state = self.flags | (self.fault << 8)
        if state != self._sent_state or t + 1e-9 >= self._next_status:
            self._status()
            if t + 1e-9 >= self._next_status:
                self._next_status += self._status_period
                if self._next_status <= t:
                    self._next_status = t + self._status_period
        if t + 1e-9 >= self._next_hb:
            self._emit(P.RIG_HEARTBEAT, P.encode_rig_heartbeat(round(t * 1e6), k, self._hb_counter))
            self._hb_counter += 1
            self._next_hb += self._hb_period
            if self._next_hb <= t:
                self._next_hb = t + self._hb_period
        self.counters.samples += 1
        if self.log is not None:
            self.log.sample(t, k, self._cmd_f, self._cmd_b, self._vf, self._vb, self.armed, state & 0xFF,
                            state >> 8, eps, rho, lam)

    def _current(self, stalled: tuple[bool, bool], t: float) -> None:
        """The motors' current sense: a stalled rotor draws |V| / R; over the limit for its time trips."""
        since = self._oc_since
        for i, (st, v) in enumerate(zip(stalled, (self._vf, self._vb))):
            if st and abs(v) / self._r_motor > self._oc_limit:
                if since[i] is None:
                    since[i] = t
                if t - since[i] + 1e-9 >= self._oc_s and self.latched_fault == P.FAULT_NONE:
                    self.counters.overcurrents += 1
                    self._latch(P.FAULT_OVERCURRENT)
            else:
                since[i] = None

    # -- shutdown ------------------------------------------------------------------------
    def stop_motors(self) -> None:
        """Motors to 0 V and disarmed (the process is going away); queues a RigStatus saying so."""
        if self.armed:
            self.counters.disarms += 1
        self.armed = False
        self._zero()
        self._status_if_changed()

    def summary(self) -> dict:
        return {
            "counters": asdict(self.counters),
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
            "firmware": asdict(self.config),
        }

    def close(self, extra: dict | None = None) -> None:
        """Motors to 0 V, flush the log and write ``rig_summary.json`` (counters) when logging."""
        if self.closed:
            return
        self.closed = True
        self.stop_motors()
        if self.log is not None:
            s = self.summary()
            if extra:
                s.update(extra)
            self.log.close(s)

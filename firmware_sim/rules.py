"""The rig microcontroller's rules, in integers, as the C core (firmware/core/heli_fw.c) has them.

``FirmwareRules`` is the Python core; ``firmware_sim.c_core.CCore`` is the C one
behind the same interface, and ``RigFirmware`` (firmware.py) runs either around
the plant.  Both see only what a microcontroller sees: frames, integer
microseconds (wrapping at 2^32, compared by wrap-safe signed differences), the
encoder counters, a "reading fresh" flag and a current sense in mA; they output
frames and motor millivolts.  The thresholds come in integers from
``core_config`` (computed once from the rig file's ``[firmware]`` and ``[rig]``),
so the two cores take every decision on the same numbers.

The rules (see the DBC comments): arming and reset; the MotorCommand window (1 to
``SEQ_WINDOW`` ahead of the last applied, the first after an arm sets it); a
second sender (one counter with two payloads, or ``SECOND_SENDER_EVIDENCE``
foreign drops each after an applied command, none more than
``SECOND_SENDER_SPAN_US`` after the last) latches; the watchdog is fed only by
applied commands and by flying heartbeats whose counter advances; the clamp; the
e-stop latch; the limit flags from the counts; the bad_command, encoder (a count
jump beyond ``enc_step``), overcurrent and encoder_silent latches; Encoders every
sample, RigStatus at its period and at once on a change, RigHeartbeat at its period.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from drivers import protocol as P

RING = 256                       # sample publish times kept for RigStatus.latency (256 ms at 1 kHz)
#: foreign MotorCommands, each dropped after an applied one, that make a second sender
SECOND_SENDER_EVIDENCE = 3
#: us: foreign commands further apart than this do not add up (a stray frame now and then is no sender)
SECOND_SENDER_SPAN_US = 500_000
OUT_QUEUE = 16                   # output frames held between takes (a sample makes at most 3)
#: fault codes that latch (besides watchdog, e-stop and second sender), cleared only by a reset
LATCHED_FAULTS = (P.FAULT_BAD_COMMAND, P.FAULT_ENCODER, P.FAULT_OVERCURRENT, P.FAULT_ENCODER_SILENT)

#: what the core did with one received frame, by the C enum's value (rig_rx.csv's verdict)
VERDICTS = ("foreign", "rejected", "disarmed", "duplicate", "behind", "out_of_window", "second_sender",
            "bad_command", "applied", "heartbeat", "heartbeat_fed", "arm_refused", "already_armed",
            "armed", "reset", "estop")
(V_FOREIGN, V_REJECTED, V_DISARMED, V_DUPLICATE, V_BEHIND, V_OUT_OF_WINDOW, V_SECOND_SENDER,
 V_BAD_COMMAND, V_APPLIED, V_HEARTBEAT, V_HEARTBEAT_FED, V_ARM_REFUSED, V_ALREADY_ARMED, V_ARMED,
 V_RESET, V_ESTOP) = range(len(VERDICTS))

_M32 = 0xFFFFFFFF


def sdiff(a: int, b: int) -> int:
    """``a - b`` of two 32-bit microsecond clocks as a signed 32-bit number (wrap-safe)."""
    return ((a - b + 0x80000000) & _M32) - 0x80000000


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
    encoder_silences: int = 0  # encoder interface silent for silent_samples samples (latched)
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
    tx_dropped: int = 0        # frames not queued: the output queue was full (never on the host)


COUNTER_NAMES = tuple(f.name for f in fields(RigCounters))


@dataclass(frozen=True)
class CoreConfig:
    """The firmware's settings in integers (heli_fw_config), the same for both cores."""
    watchdog_us: int
    status_period_us: int
    heartbeat_period_us: int
    v_limit_mv: int
    limit_lo: tuple[int, int]      # elevation, pitch counts at or below which the limit flag is set
    limit_hi: tuple[int, int]      # ... at or above which it is set
    enc_step: tuple[int, int, int]  # most counts an encoder may move in one sample (times the samples
                                    # since the last fresh reading, to a reading after stale ones)
    overcurrent_ma: int
    overcurrent_us: int
    silent_samples: int            # samples without a fresh reading that latch encoder_silent (0 never)


def _at_or_above(u: float, cpr: int) -> int:
    """The smallest count whose whole interval lies at or above encoder angle ``u``: a count at or
    above it means the angle is certainly >= ``u`` (the flag never comes up short of the limit)."""
    return math.ceil(u * cpr / (2.0 * math.pi))


def _at_or_below(u: float, cpr: int) -> int:
    """The largest count whose whole interval lies below encoder angle ``u`` (angle certainly < ``u``)."""
    return math.floor(u * cpr / (2.0 * math.pi)) - 1


def core_config(fw, params, eps0: float) -> CoreConfig:
    """``heli_fw_config`` from a FirmwareConfig ``fw``, the RigParams ``params`` and the power-on elevation.

    The limit flags' angles (the end stops less ``limit_margin_deg``) become the counts the encoder
    reads there (elevation through its sign and power-on offset, as ``encoder_counts``), taken on the
    far side of the count that holds the angle, so that a flag means the beam is past the limit, never
    up to a count short of it; an encoder's largest move in one sample is the beam's fastest
    (``encoder_max_rate_deg_s``) times the period plus one elevation count's angle, in that axis's
    counts (the float rule's angle, floored to counts).
    """
    T = 1.0 / fw.sample_rate_hz
    margin = math.radians(fw.limit_margin_deg)
    off_e, off_p = math.radians(params.elevation_offset_deg), math.radians(params.pitch_offset_deg)
    sign = fw.elevation_sign
    ce, cp = P.COUNTS_PER_REV_ELEVATION, P.COUNTS_PER_REV_PITCH
    u_lo = sign * (params.elevation_min + margin - eps0 + off_e)   # the encoder angle at each limit
    u_hi = sign * (params.elevation_max - margin - eps0 + off_e)
    if sign > 0:   # counts grow with elevation: the bottom limit is a floor, the top one a ceiling
        e_lo, e_hi = _at_or_below(u_lo, ce), _at_or_above(u_hi, ce)
    else:          # the rig maker's wiring: counts fall as the beam rises
        e_lo, e_hi = _at_or_below(u_hi, ce), _at_or_above(u_lo, ce)
    rho_lim = params.pitch_limit - margin
    step_rad = math.radians(fw.encoder_max_rate_deg_s) * T + 2.0 * math.pi / P.COUNTS_PER_REV_ELEVATION
    cpr = (ce, cp, P.COUNTS_PER_REV_TRAVEL)
    return CoreConfig(
        watchdog_us=round(fw.watchdog_ms * 1000.0),
        status_period_us=round(fw.status_period_ms * 1000.0),
        heartbeat_period_us=round(fw.heartbeat_period_ms * 1000.0),
        v_limit_mv=round(fw.v_limit * 1000.0),
        limit_lo=(e_lo, _at_or_below(-rho_lim + off_p, cp)),
        limit_hi=(e_hi, _at_or_above(rho_lim + off_p, cp)),
        enc_step=tuple(math.floor(step_rad * n / (2.0 * math.pi)) for n in cpr),
        overcurrent_ma=math.floor(fw.overcurrent_a * 1000.0),
        overcurrent_us=round(fw.overcurrent_ms * 1000.0),
        silent_samples=fw.encoder_silent_samples,
    )


def encoder_counts(sign: int, eps0: float, offsets: tuple[float, float],
                   eps: float, rho: float, lam: float) -> tuple[int, int, int]:
    """What the three quadrature counters hold for the measured angles (the encoders' hardware)."""
    r2c = P.rad_to_counts
    return (r2c(sign * (eps - eps0 + offsets[0]), P.COUNTS_PER_REV_ELEVATION),
            r2c(rho + offsets[1], P.COUNTS_PER_REV_PITCH),
            r2c(lam, P.COUNTS_PER_REV_TRAVEL))


def _wrap32(n: int) -> int:
    return ((n + 0x80000000) & _M32) - 0x80000000


class FirmwareRules:
    """The Python core.  Times are integer us (any int: taken modulo 2^32)."""

    def __init__(self, cfg: CoreConfig) -> None:
        self.cfg = cfg
        self.counters = RigCounters()
        self.rx_info = (0, 0, 0, 0)
        self.armed = False
        self.watchdog_tripped = False
        self.estop_latched = False
        self.clamping = False
        self.second_sender = False
        self.latched_fault = P.FAULT_NONE
        self.limit_flags = 0
        self._have_seq = False
        self._have_hb = False
        self._applied_since_foreign = False
        self._have_foreign = False
        self._started = False
        self._have_prev = False
        self._last_seq = 0
        self.applied_seq = 0
        self._last_hb = 0
        self.latency_us = 0
        self._hb_counter = 0
        self._last_payload = b""
        self.command_mv = (0, 0)
        self.motor_mv = (0, 0)
        self._foreign_score = 0
        self._t_foreign = 0
        self._t_feed = 0
        self._next_status = 0
        self._next_hb = 0
        self._oc_since = [None, None]
        self._silent_run = 0
        self._prev = (0, 0, 0)
        self.k = 0                    # index of the next sample
        self._sent_state = -1
        self._ring = [0] * RING
        self._out: list[tuple[int, bytes]] = []

    # -- state ------------------------------------------------------------------------
    @property
    def flags(self) -> int:
        f = self.limit_flags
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

    def take(self) -> list[tuple[int, bytes]]:
        """The frames queued since the last take, in order (the caller owns the list)."""
        out, self._out = self._out, []
        return out

    def _emit(self, frame_id: int, payload: bytes) -> None:
        if len(self._out) >= OUT_QUEUE:
            self.counters.tx_dropped += 1
            return
        self._out.append((frame_id, payload))
        self.counters.tx += 1

    def _status(self) -> None:
        flags = self.flags
        fault = self.fault
        self._sent_state = flags | (fault << 8)
        c = self.counters
        self._emit(P.RIG_STATUS, P.encode_rig_status(flags, fault, self.applied_seq, self.latency_us,
                                                     c.rejected, c.replayed))

    def _status_if_changed(self) -> None:
        if (self.flags | (self.fault << 8)) != self._sent_state:
            self._status()

    def _zero(self) -> None:
        self.motor_mv = (0, 0)
        self.clamping = False

    def _latch(self, code: int) -> None:
        """A latched fault: motors to 0 V at once, disarmed, arming refused until a reset."""
        if self.latched_fault == P.FAULT_NONE:
            self.latched_fault = code
        self.armed = False
        self._zero()

    def stop_motors(self, count_disarm: bool = True) -> None:
        """Motors to 0 V and disarmed from outside the protocol; a RigStatus if that changed the state."""
        if self.armed and count_disarm:
            self.counters.disarms += 1
        self.armed = False
        self._zero()
        self._status_if_changed()

    def count_rejected(self, n: int) -> None:
        if n > 0:
            self.counters.rx += n
            self.counters.rejected += n

    # -- host -> rig --------------------------------------------------------------------
    def on_frame(self, frame_id: int, payload: bytes, now_us: int) -> int:
        """One frame from the host; the verdict (``VERDICTS``); its values in ``rx_info``."""
        now_us &= _M32
        c = self.counters
        c.rx += 1
        n = len(payload)
        if frame_id in P.RIG_TO_HOST:
            c.foreign += 1
            return V_FOREIGN
        if frame_id not in P.HOST_TO_RIG or P.FRAME_LENGTHS[frame_id] != n:
            c.rejected += 1
            self.rx_info = (n, 0, 0, 0)
            return V_REJECTED
        if frame_id == P.MOTOR_COMMAND:
            verdict = self._motor(payload, now_us)
        elif frame_id == P.HOST_HEARTBEAT:
            counter, state = P.decode_host_heartbeat(payload)
            self.rx_info = (counter, state, 0, 0)
            c.heartbeats += 1
            verdict = V_HEARTBEAT
            # feeds the watchdog only from a flying host whose counter advances: an idle or a
            # stuck heartbeat (or one replayed) must not hold an armed rig at a voltage nobody sends
            if self.armed and state == P.HOST_FLYING:
                ahead = P.seq_in_window(counter, self._last_hb)
                if self._have_hb and ahead:
                    self._t_feed = now_us
                    c.heartbeat_feeds += 1
                    verdict = V_HEARTBEAT_FED
                if not self._have_hb or ahead:
                    self._have_hb = True
                    self._last_hb = counter
        elif frame_id == P.ENABLE:
            verdict = self._enable(payload, now_us)
        else:  # ESTOP
            magic, reason = P.decode_estop(payload)
            self.rx_info = (magic, reason, 0, 0)
            if magic != P.ESTOP_MAGIC:
                c.rejected += 1
                verdict = V_REJECTED
            else:
                c.estops += 1
                self.estop_latched = True
                self.armed = False
                self._zero()
                verdict = V_ESTOP
        self._status_if_changed()
        return verdict

    def _motor(self, payload: bytes, now_us: int) -> int:
        c = self.counters
        f, b, seq, ref = P.decode_motor_command_mv(payload)
        self.command_mv = (f, b)
        self.rx_info = (f, b, seq, ref)
        d = (seq - self._last_seq) & 0xFFFF
        if not self.armed:
            c.ignored_disarmed += 1
            return V_DISARMED
        if self._have_seq and not 0 < d <= P.SEQ_WINDOW:
            c.replayed += 1
            if d == 0 and payload == self._last_payload:
                c.duplicates += 1        # the same frame twice (CAN double reception): harmless
                return V_DUPLICATE
            if d == 0 or d >= 0x10000 - P.SEQ_WINDOW:
                c.behind += 1
                verdict = V_BEHIND
            else:
                c.out_of_window += 1
                verdict = V_OUT_OF_WINDOW
            self._foreign(d == 0, now_us)
            return V_SECOND_SENDER if self.second_sender else verdict
        ahead = (ref - self.k + 1) & 0xFFFF
        if ahead and ahead < 0x8000:
            # computed from sample ``ref``, which the rig has not published (its last is k - 1): no sender
            # that reads this rig's encoders can have sent it
            c.bad_commands += 1
            self._latch(P.FAULT_BAD_COMMAND)
            return V_BAD_COMMAND
        self._have_seq = True
        self._last_seq = self.applied_seq = seq
        self._last_payload = bytes(payload)
        self._applied_since_foreign = True
        self._t_feed = now_us
        lim = self.cfg.v_limit_mv
        clamped = False
        if f > lim:
            f, clamped = lim, True
        elif f < -lim:
            f, clamped = -lim, True
        if b > lim:
            b, clamped = lim, True
        elif b < -lim:
            b, clamped = -lim, True
        self.motor_mv = (f, b)
        self.rx_info = (f, b, seq, ref)
        self.clamping = clamped
        c.applied += 1
        if clamped:
            c.clamped += 1
        self.latency_us = self._latency(ref, now_us)
        return V_APPLIED

    def _foreign(self, conflict: bool, now_us: int) -> None:
        """A dropped MotorCommand that is not a duplicate: evidence of a second sender.

        One sequence number with two payloads (``conflict``) can only come from two senders (CAN and
        the serial framing both carry a CRC): that is enough at once.  Otherwise the evidence is
        foreign counters that keep arriving interleaved with applied ones: ``SECOND_SENDER_EVIDENCE``
        drops, each after an applied command, none more than ``SECOND_SENDER_SPAN_US`` after the last.
        A burst of stale frames with nothing applied between them counts once; a single stray frame
        (however far its counter) never trips it.
        """
        if not self._have_foreign or sdiff(now_us, self._t_foreign) > SECOND_SENDER_SPAN_US:
            self._foreign_score = 0
        self._have_foreign = True
        self._t_foreign = now_us
        if self._applied_since_foreign:
            self._foreign_score += 1
            self._applied_since_foreign = False
        if conflict or self._foreign_score >= SECOND_SENDER_EVIDENCE:
            self.second_sender = True
            self.armed = False
            self._zero()
            self.counters.second_senders += 1

    def _latency(self, ref: int, now_us: int) -> int:
        """us from the publish of Encoders sample ``ref`` to ``now_us``; 65535 if not known."""
        if self.k == 0:
            return 65535
        last = self.k - 1
        age = (last - ref) & 0xFFFF
        if age >= RING or age > last:
            return 65535
        us = sdiff(now_us, self._ring[(last - age) % RING])
        return 0 if us < 0 else (65535 if us > 65535 else us)

    def _enable(self, payload: bytes, now_us: int) -> int:
        c = self.counters
        command, key, seq = P.decode_enable(payload)
        self.rx_info = (command, key, seq, 0)
        if key != P.ENABLE_KEY or command not in (P.CMD_ARM, P.CMD_DISARM, P.CMD_RESET):
            c.rejected += 1
            return V_REJECTED
        if command == P.CMD_ARM:
            if self.estop_latched or self.watchdog_tripped or self.second_sender or self.latched_fault:
                c.arm_refused += 1
                return V_ARM_REFUSED
            # a fresh sequence window whether or not it was armed: the first command after
            # arm is accepted whatever its seq, and sets the window from there
            self._new_window()
            if self.armed:
                return V_ALREADY_ARMED
            self.armed = True
            self._t_feed = now_us
            c.arms += 1
            return V_ARMED
        if command == P.CMD_DISARM:
            if self.armed:
                c.disarms += 1
            self.armed = False
            self._zero()
            return V_DISARMED
        # reset: clear latched faults, stay disarmed
        self.estop_latched = False
        self.watchdog_tripped = False
        self.second_sender = False
        self.latched_fault = P.FAULT_NONE
        self._oc_since = [None, None]
        self._silent_run = 0
        self._new_window()
        self.armed = False
        self._zero()
        c.resets += 1
        return V_RESET

    def _new_window(self) -> None:
        self._have_seq = False
        self._have_hb = False
        self._foreign_score = 0
        self._applied_since_foreign = False
        self._have_foreign = False

    # -- samples ------------------------------------------------------------------------
    def on_sample(self, t_us: int, counts, fresh: bool, current_ma, publish_us: int) -> None:
        """Sample ``k`` at ``t_us``: watchdog, limit flags, overcurrent, encoder checks, frames."""
        t_us &= _M32
        cfg = self.cfg
        c = self.counters
        k = self.k
        if not self._started:
            self._started = True
            self._next_status = self._next_hb = t_us
        # watchdog: only while armed; trips when no applied command / advancing flying heartbeat for watchdog_us
        if self.armed and sdiff(t_us, self._t_feed) >= cfg.watchdog_us:
            self.armed = False
            self.watchdog_tripped = True
            self._zero()
            c.watchdog_trips += 1
        elapsed = 1                # samples since the last fresh reading, this one included
        if fresh:
            elapsed = min(self._silent_run + 1, _M32)
            self._silent_run = 0
        else:
            counts = self._prev    # nothing read: the last reading is published again
            self._silent_run += 1
            if cfg.silent_samples and self._silent_run >= cfg.silent_samples \
                    and self.latched_fault == P.FAULT_NONE:
                c.encoder_silences += 1
                self._latch(P.FAULT_ENCODER_SILENT)
        ce, cp, ct = counts
        lf = 0
        if ce <= cfg.limit_lo[0] or ce >= cfg.limit_hi[0]:
            lf = P.FLAG_ELEVATION_LIMIT
        if cp <= cfg.limit_lo[1] or cp >= cfg.limit_hi[1]:
            lf |= P.FLAG_PITCH_LIMIT
        self.limit_flags = lf
        # current sense over the period that just ended: over the limit for overcurrent_us trips
        since = self._oc_since
        for i in (0, 1):
            if current_ma[i] > cfg.overcurrent_ma:
                if since[i] is None:
                    since[i] = t_us
                if sdiff(t_us, since[i]) >= cfg.overcurrent_us and self.latched_fault == P.FAULT_NONE:
                    c.overcurrents += 1
                    self._latch(P.FAULT_OVERCURRENT)
            else:
                since[i] = None
        if fresh:
            if self._have_prev and self.latched_fault == P.FAULT_NONE:
                # the beam's largest move a sample, times the samples since the last fresh reading
                prev = self._prev
                step = cfg.enc_step
                if (abs(_wrap32(ce - prev[0])) > step[0] * elapsed or abs(_wrap32(cp - prev[1])) > step[1] * elapsed
                        or abs(_wrap32(ct - prev[2])) > step[2] * elapsed):
                    c.encoder_faults += 1
                    self._latch(P.FAULT_ENCODER)
            self._have_prev = True
            self._prev = (ce, cp, ct)
        self._emit(P.ENCODERS, P.encode_encoders(ce, cp, ct, k))
        self._ring[k % RING] = publish_us & _M32
        state = self.flags | (self.fault << 8)
        due = sdiff(t_us, self._next_status) >= 0
        if state != self._sent_state or due:
            self._status()
            if due:
                self._next_status = (self._next_status + cfg.status_period_us) & _M32
                if sdiff(self._next_status, t_us) <= 0:
                    self._next_status = (t_us + cfg.status_period_us) & _M32
        if sdiff(t_us, self._next_hb) >= 0:
            self._emit(P.RIG_HEARTBEAT, P.encode_rig_heartbeat(t_us, k, self._hb_counter))
            self._hb_counter = (self._hb_counter + 1) & 0xFFFF
            self._next_hb = (self._next_hb + cfg.heartbeat_period_us) & _M32
            if sdiff(self._next_hb, t_us) <= 0:
                self._next_hb = (t_us + cfg.heartbeat_period_us) & _M32
        c.samples += 1
        self.k = k + 1

    def close(self) -> None:
        """Nothing to release (the C core's ``close`` frees its cffi memory)."""

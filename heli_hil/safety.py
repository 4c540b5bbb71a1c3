"""The safety supervisor: independent of the controller, it decides what reaches the motors.

Limits (voltage clamp, slew) shape every command; faults (soft angle or rate
limits crossed, the rig on a stop, stale encoders, a silent rig, a non-finite
command, the rig reporting a trip or an e-stop, a second sender on the bus,
commands that do not land, a transport that cannot send) end the flight with a
safe stop: zero volts, rig disarmed, logs flushed, the fault named, exit 1.

Every time limit is measured in the loop's time (``now`` of the tick), never in
ticks executed: when the loop skips lost periods, a 50 ms limit is still 50 ms.
"""
from __future__ import annotations

import math
from collections import deque

from drivers import protocol as P

from .config import SafetyConfig

#: s without a RigStatus (the rig sends one every 20 ms) in flight: a fault (or the stale-encoder
#: limit, if longer: see APPLY_TIMEOUT_S)
STATUS_TIMEOUT_S = 0.25
#: s: a RigStatus must say applied (``applied_seq``) every command sent this long before it arrived
#: (or the stale-encoder limit, if longer: a configuration that allows the rig's frames a slow way
#: back, as an emulated guest's does, allows the commands' round trip as much)
APPLY_TIMEOUT_S = 0.1
#: more sends than this refused by the transport within TX_ERROR_WINDOW_S: a fault
TX_ERROR_LIMIT = 10
TX_ERROR_WINDOW_S = 1.0


class Fault(Exception):
    """A reason to stop: ``kind`` is a short machine name, ``detail`` the one line a person reads."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


class Supervisor:
    __slots__ = ("cfg", "dt", "v_front", "v_back", "stale", "clamped_ticks", "slewed_ticks", "_max_step",
                 "stale_s", "apply_s", "status_s", "_t_sample", "_t_status", "_t_prev", "_sent", "_tx_times", "_tx_seen",
                 "_rig_flags", "window", "lost_limit", "_lost_ring", "_lost_i", "lost_in_window", "lost_peak")

    def __init__(self, cfg: SafetyConfig, dt: float) -> None:
        self.cfg = cfg
        self.dt = dt
        self.v_front = 0.0
        self.v_back = 0.0
        self.stale = 0
        self.clamped_ticks = 0
        self.slewed_ticks = 0
        self._max_step = cfg.slew_v_per_s * dt
        #: the stale-encoder limit as a time: ``stale_ticks`` periods at the configured rate
        self.stale_s = cfg.stale_ticks * dt
        self.apply_s = max(APPLY_TIMEOUT_S, self.stale_s)
        self.status_s = max(STATUS_TIMEOUT_S, self.stale_s)
        self._t_sample = None     # loop time of the last tick with a new encoder sample
        self._t_status = None     # loop time of the last tick with a RigStatus
        self._t_prev = None       # loop time of the previous check_link (the last command went out after it)
        self._sent = deque()      # (loop time, seq) of the commands sent, APPLY_TIMEOUT_S back
        self._tx_times = deque()  # loop times of transport send errors, TX_ERROR_WINDOW_S back
        self._tx_seen = 0
        self._rig_flags = 0
        #: the timing fault's window in periods, and the most of them that may be lost in it
        self.window = max(1, int(round(cfg.missed_window_s / dt)))
        self.lost_limit = int(cfg.max_missed_share * self.window + 1e-9)
        self._lost_ring = bytearray(self.window)   # one byte a period of the window: 1 lost, 0 flown
        self._lost_i = 0
        self.lost_in_window = 0                     # the ring's sum
        self.lost_peak = 0                          # the most it has been (summary.json timing)

    def check_sample(self, new_sample: bool) -> None:
        """Count ticks without a fresh encoder sample; too many in a row is a fault.

        Kept for callers that have no clock; the loop uses ``check_link``, which measures time."""
        if new_sample:
            self.stale = 0
            return
        self.stale += 1
        if self.stale >= self.cfg.stale_ticks:
            raise Fault("stale_encoder", f"no new encoder sample for {self.stale} ticks "
                                         f"({self.stale * self.dt * 1e3:.0f} ms)")

    def check_periods(self, lost: int, missed: int, ticks: int) -> None:
        """Once a flown tick, with the ``lost`` periods skipped just before it (``missed`` and ``ticks``
        the flight's totals so far, for the message): more than ``max_missed_share`` of the last
        ``missed_window_s`` of periods lost is the ``timing`` fault.

        The window slides a period at a time over a ring of one byte a period, so the cost is one
        step a period and nothing is allocated; a stall longer than the window fills it at once.
        """
        ring, n, i, s = self._lost_ring, self.window, self._lost_i, self.lost_in_window
        for _ in range(lost if lost < n else n):
            s += 1 - ring[i]
            ring[i] = 1
            i = i + 1 if i + 1 < n else 0
        s -= ring[i]
        ring[i] = 0
        self._lost_i = i + 1 if i + 1 < n else 0
        self.lost_in_window = s
        if s > self.lost_peak:
            self.lost_peak = s
        if s > self.lost_limit:
            c = self.cfg
            raise Fault("timing", f"the loop lost {s} of its last {n} periods ({100.0 * s / n:.0f} %, limit "
                                  f"{100.0 * c.max_missed_share:.0f} % over {c.missed_window_s:g} s): it cannot "
                                  f"keep {1.0 / self.dt:g} Hz here ({missed} periods missed, {ticks} flown)")

    # -- the link, every tick in flight ------------------------------------------------------
    def check_senders(self, link) -> None:
        """One sender: a host->rig frame this host did not send, or the rig saying it saw one, is a fault.

        On a CAN bus every node sees every frame and the host does not receive its own, so any
        MotorCommand, Enable or HostHeartbeat it receives was sent by someone else (an echo of its own
        is recognised and ignored).  An EStop from another node is not: a lab's e-stop button may be one.
        """
        if link.foreign_frames:
            fid, data = link.foreign_last
            raise Fault("second_sender", f"a {P.FRAME_NAMES.get(fid, hex(fid))} frame (0x{fid:03X} {data.hex()}) "
                                         f"this host did not send, on {link.transport.spec}: another node is "
                                         f"commanding the rig ({link.foreign_frames} such frames)")
        if link.status_flags & P.FLAG_SECOND_SENDER:
            raise Fault("second_sender", "the rig reports MotorCommands from a second sender (it has stopped "
                                         "its motors, latched until a reset): find the other node")

    def check_link(self, link, now: float) -> None:
        """In flight, once a tick after ``link.poll()`` at loop time ``now``: senders, fresh encoders and
        status (in time), the rig's state, commands landing, the transport sending."""
        self.check_senders(link)
        if self._t_sample is None:       # the first flight tick: the arming ticks just saw both
            self._t_sample = self._t_status = now
        if link.new_sample:
            self._t_sample = now
        elif now - self._t_sample >= self.stale_s - 1e-9:
            raise Fault("stale_encoder", f"no new encoder sample for {(now - self._t_sample) * 1e3:.0f} ms "
                                         f"(limit {self.stale_s * 1e3:.0f} ms)")
        if link.status_age == 0:
            self._t_status = now
        elif now - self._t_status > self.status_s:
            raise Fault("rig_status_lost", f"no RigStatus from the rig for {(now - self._t_status) * 1e3:.0f} ms "
                                           f"(limit {self.status_s * 1e3:.0f} ms)")
        self.check_rig(link.status_flags, link.status_fault)
        self._check_applied(link, now)
        self._check_tx(link.transport.stats.tx_errors, now)
        self._t_prev = now

    def _check_applied(self, link, now: float) -> None:
        """Each RigStatus must report applied the commands sent ``apply_s`` (100 ms) before it arrived,
        and never one this host has not sent.

        The time this host itself did not run does not count (a check later than one period after the
        previous one: held off the CPU, SIGSTOPped, between a check and its send): the commands still
        pending are moved on by it.  A host back from a stall reads statuses the rig sent during it,
        some before the rig had the last commands, in as many reads as the backlog takes; held to the
        wall clock they would say "not landing" (seen: a 1 s stall stopped on commands_not_applied
        before the status with the rig's watchdog flag was read).  A rig that really stops applying
        is still caught once the host has run ``apply_s`` since the command went out."""
        sent = self._sent
        seq = link.seq
        if self._t_prev is not None:
            away = now - self._t_prev - self.dt
            if away > 0.5 * self.dt and sent:
                for i in range(len(sent)):
                    t_sent, s_sent = sent[i]
                    sent[i] = (t_sent + away, s_sent)
            if link.commands_sent and (not sent or sent[-1][1] != seq):
                # the last command went out just after the previous check (after the time away, if any)
                sent.append((self._t_prev + max(away, 0.0), seq))
        if link.status_age != 0 or not sent:
            return
        horizon = now - self.apply_s
        while len(sent) > 1 and sent[1][0] <= horizon:
            sent.popleft()
        t_due, due = sent[0]
        if t_due > horizon:
            return                               # nothing sent long enough ago to judge yet
        applied = link.applied_seq
        if 0 < ((applied - seq) & 0xFFFF) < 0x8000:
            raise Fault("second_sender", f"the rig reports command {applied} applied, which this host has not "
                                         f"sent (its last is {seq}): another node's command reached the motors")
        if 0 < ((due - applied) & 0xFFFF) < 0x8000:
            raise Fault("commands_not_applied", f"the rig's last applied command is {applied}, but {due} went out "
                                                f"{(now - t_due) * 1e3:.0f} ms ago (limit "
                                                f"{self.apply_s * 1e3:.0f} ms): commands are not landing")

    def _check_tx(self, tx_errors: int, now: float) -> None:
        """Sends the transport refused (full queue, bus off, a line with no room): a few are lost frames,
        more than TX_ERROR_LIMIT within TX_ERROR_WINDOW_S is a link that is not carrying the commands."""
        times = self._tx_times
        new = tx_errors - self._tx_seen
        if new > 0:
            self._tx_seen = tx_errors
            times.extend((now,) * min(new, TX_ERROR_LIMIT + 1))
        while times and times[0] < now - TX_ERROR_WINDOW_S:
            times.popleft()
        if len(times) > TX_ERROR_LIMIT:
            raise Fault("tx_errors", f"the transport refused more than {TX_ERROR_LIMIT} sends within "
                                     f"{TX_ERROR_WINDOW_S:g} s ({tx_errors} in all)")

    def check_state(self, eps: float, rho: float, eps_d: float, rho_d: float, lam_d: float) -> None:
        c = self.cfg
        if self._rig_flags & P.FLAG_ELEVATION_LIMIT and eps > 0.5 * (c.elevation_min + c.elevation_max):
            # the rig flags both elevation stops; the bottom one is the table the beam starts from
            raise Fault("rig_limit", f"the rig reports the beam on its top elevation stop "
                                     f"(elevation {math.degrees(eps):.1f} deg)")
        if not c.elevation_min <= eps <= c.elevation_max:
            raise Fault("elevation_limit", f"elevation {math.degrees(eps):.1f} deg outside "
                                           f"[{math.degrees(c.elevation_min):.1f}, {math.degrees(c.elevation_max):.1f}]")
        if abs(rho) > c.pitch_limit:
            raise Fault("pitch_limit", f"pitch {math.degrees(rho):.1f} deg beyond +-{math.degrees(c.pitch_limit):.1f}")
        if abs(eps_d) > c.elevation_rate_limit:
            raise Fault("elevation_rate_limit", f"elevation rate {math.degrees(eps_d):.0f} deg/s beyond "
                                                f"+-{math.degrees(c.elevation_rate_limit):.0f}")
        if abs(rho_d) > c.pitch_rate_limit:
            raise Fault("pitch_rate_limit", f"pitch rate {math.degrees(rho_d):.0f} deg/s beyond "
                                            f"+-{math.degrees(c.pitch_rate_limit):.0f}")
        if abs(lam_d) > c.travel_rate_limit:
            raise Fault("travel_rate_limit", f"travel rate {math.degrees(lam_d):.0f} deg/s beyond "
                                             f"+-{math.degrees(c.travel_rate_limit):.0f}")

    def check_rig(self, flags: int, fault: int, status_age: int = 0, status_timeout: int = 1 << 30) -> None:
        """In flight: the rig must say it is armed and report no trip, fault, second sender or stop.

        (``status_age``/``status_timeout`` count polls, for callers without a clock; ``check_link``
        measures the status timeout in time.)"""
        if status_age > status_timeout:
            raise Fault("rig_status_lost", f"no RigStatus from the rig for {status_age} ticks "
                                           f"({status_age * self.dt * 1e3:.0f} ms)")
        self._rig_flags = flags
        if flags & P.FLAG_SECOND_SENDER:
            raise Fault("second_sender", "the rig reports MotorCommands from a second sender (it has stopped "
                                         "its motors, latched until a reset): find the other node")
        if flags & P.FLAG_ESTOP:
            raise Fault("rig_estop", "the rig reports its emergency stop latched")
        if flags & P.FLAG_WATCHDOG:
            raise Fault("rig_watchdog", "the rig's watchdog tripped (commands stopped reaching it)")
        if fault != P.FAULT_NONE and fault != P.FAULT_WATCHDOG and fault != P.FAULT_ESTOP:
            raise Fault("rig_fault", f"the rig reports fault {P.FAULT_NAMES.get(fault, fault)}")
        if not flags & P.FLAG_ARMED:
            raise Fault("rig_disarmed", "the rig disarmed itself or was disarmed by another node mid-flight")
        if flags & P.FLAG_PITCH_LIMIT:
            raise Fault("rig_limit", "the rig reports the beam on its pitch stop")

    def command(self, v_front: float, v_back: float) -> tuple[float, float]:
        """The controller's voltages made safe: finite, clamped, slew-limited."""
        if not (math.isfinite(v_front) and math.isfinite(v_back)):
            raise Fault("nonfinite_command", f"controller output front {v_front!r} V, back {v_back!r} V")
        vmax = self.cfg.v_max
        clamped = False
        if v_front > vmax:
            v_front, clamped = vmax, True
        elif v_front < -vmax:
            v_front, clamped = -vmax, True
        if v_back > vmax:
            v_back, clamped = vmax, True
        elif v_back < -vmax:
            v_back, clamped = -vmax, True
        if clamped:
            self.clamped_ticks += 1
        step = self._max_step
        slewed = False
        d = v_front - self.v_front
        if d > step:
            v_front, slewed = self.v_front + step, True
        elif d < -step:
            v_front, slewed = self.v_front - step, True
        d = v_back - self.v_back
        if d > step:
            v_back, slewed = self.v_back + step, True
        elif d < -step:
            v_back, slewed = self.v_back - step, True
        if slewed:
            self.slewed_ticks += 1
        self.v_front = v_front
        self.v_back = v_back
        return v_front, v_back

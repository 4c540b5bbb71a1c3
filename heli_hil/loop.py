"""The fixed-rate HIL loop: read -> estimate -> reference -> control -> safety -> write -> log.

Time-triggered on absolute deadlines t_k = k T from the start of the flight.
Overrun policy as ros2_control's: a late tick runs at once; when whole periods
were lost, they are counted as missed and skipped, never bunched (the next
deadline is the first one still ahead).  So for a flight of N periods,
ticks + missed = N exactly.

Two triggers (``[loop] trigger``).  ``deadline``: a tick starts at its deadline
and takes the newest sample there, which has waited up to a period in the
buffer (half of one on average: host and rig run on free-running clocks).
``sample``: tick k starts when a new encoder sample arrives in its window, the
period between the previous deadline and its own, and at its deadline (the
timeout) on the held sample when none came; a sample already waiting when the
window opens starts it at once.  The grid of deadlines is phase-locked to the
rig's sampling (``SampleLock``), so that arrivals fall mid-window where the
jitter of either side cannot move one into the next window.  Ticks + missed = N
holds in both.  The sample trigger needs the rig to sample at the loop's rate
(measured and checked while arming, before the rig is armed; a measurement off the rate is set
aside and taken again before the flight is refused) and a transport that can wait for a frame
(``drivers.transport``: serial, CAN); the runner falls back to ``deadline``
where there is none (the embedded rig, lockstep) and says so.

Before the flight, the same loop arms the rig: it waits for valid encoder
frames, resets a tripped watchdog (never a latched e-stop: that needs a
person), sends the arm command and waits for the rig to say it is armed.
"""
from __future__ import annotations

import math
import sys
import time

from drivers import protocol as P
from drivers.realtime import sleep_until

from .controllers.base import Reference
from .estimator import Estimator
from .handover import HANDOVER_TAU_S, Change, ChangeSlot, Held, hand_over_differentiators
from .metrics import TimingRecorder, make_tracking
from .rig_link import RigLink
from .safety import Fault, Supervisor
from .sample_lock import (LOCK_LOST_TICKS, LOCK_MIN_SAMPLES, LOCK_MIN_SPAN_S, LOCK_RATE_TOLERANCE, RateMeter,
                          SampleLock)


#: how often the arm command is repeated until the rig says it is armed (a frame may be lost)
ARM_RESEND_S = 0.1


class _NoStop:
    signame = None


class StopRequested(Exception):
    def __init__(self, signame: str) -> None:
        super().__init__(signame)
        self.signame = signame


class HilLoop:
    def __init__(self, *, link: RigLink, clock, controller, estimator: Estimator, supervisor: Supervisor,
                 scenario, shapers: dict, rate_hz: float, duration_s: float, telemetry=None, timing_log=None,
                 status=None, status_period_s: float = 1.0, stop=None, trigger: str = "deadline",
                 changes: ChangeSlot | None = None) -> None:
        self.link = link
        self.clock = clock
        self.ctrl = controller
        self.est = estimator
        self.sup = supervisor
        self.scenario = scenario
        self.rate = rate_hz
        self.period = 1.0 / rate_hz
        self.duration = duration_s
        self.n_expected = max(1, int(round(duration_s * rate_hz)))
        self.telemetry = telemetry
        self.timing_log = timing_log
        #: called between ticks every ``status_period_s`` of the loop's periods (a missed period counts):
        #: the status line, systemd's watchdog and status (heli_hil.runner.FlightHooks)
        self.status = status
        self.status_period_s = status_period_s
        if trigger not in ("deadline", "sample"):
            raise ValueError(f"trigger {trigger!r}: not deadline or sample")
        if trigger == "sample" and getattr(link.transport, "wait", None) is None:
            raise ValueError(f"trigger 'sample': the {link.transport.spec} transport cannot wait for a frame")
        self.trigger = trigger
        #: changes to the running flight (heli_hil.handover), taken at tick boundaries; None: none ever
        self.changes = changes
        self.lock: SampleLock | None = None
        self.rig_period: float | None = None   # the rig's sample period, measured (sample trigger)
        self._rate = RateMeter(self.period)    # the rig's rate, measured while arming
        #: a rate measured off the loop's and set aside, measured again (None: none was): a host or rig
        #: held off the CPU through a whole block of arrivals skews one measurement, a rig at another
        #: rate skews every one
        self.rig_rate_remeasured: float | None = None
        self._bursts = 0                       # arming reads that brought several samples at once
        self.timing = TimingRecorder(self.n_expected)
        # the tracking indices, one call a tick (in C where it builds; why not: tracking_note)
        self.tracker, self.tracking_note = make_tracking(int(round(rate_hz)))
        self.ticks = 0
        self.missed = 0
        self.overruns = 0
        self.arming_ticks = 0
        self.flight_time = 0.0
        self.cpu_share = None    # the process's CPU time over the flight's wall time (the runner measures it)
        self.arming_time = 0.0
        self.phase = "arming"
        #: anything with a ``signame`` attribute, set (by the runner's signal handler) to stop the run
        self.stop = stop if stop is not None else _NoStop()
        self.ref = Reference()
        dt = self.period
        sc = scenario
        #: the axes' reference shapers (heli_hil.reference.make_shapers): the runner's, made for the rig
        self.shapers = shapers

    def _check_signal(self) -> None:
        if self.stop.signame is not None:
            raise StopRequested(self.stop.signame)

    def fault_time(self) -> float:
        """The time of the tick a fault was raised in (or a request came, heli_hil.operate): flight time
        once the flight has flown a tick (its safe stop too), else time since arming began."""
        return self.flight_time if self.phase == "flight" or self.ticks else self.arming_time

    # -- arming ------------------------------------------------------------------------------
    def arm(self, timeout_s: float, startup_frames: int) -> None:
        link, clock, period = self.link, self.clock, self.period
        t = clock.now()
        deadline = t + timeout_s
        t_start = t
        frames = 0
        sent_arm = False
        reset_sent = False
        last_arm = -1e9
        k = 0
        self.phase = "arming"
        sample_mode = self.trigger == "sample"
        while True:
            self._check_signal()
            if sample_mode:   # stamped as they arrive, so that the rig's rate can be measured (_rig_period)
                link.begin()
                link.wait_sample(clock.t0 + t + period, (link.sample + 1) & 0xFFFF)
                t = clock.now()
            else:
                t = clock.wait_until(t + period)
                link.poll()
            self.arming_time = t - t_start
            k += 1
            if sample_mode and link.new_sample:
                # the rig's rate from the newest sample of each read (RateMeter: the least-delayed
                # arrivals, so a read that brought a backlog or a bunch does not bias it)
                if link.fresh > 1:
                    self._bursts += 1
                self._rate.add(link.sample, link.sample_rx_time)
                rig_period = self._rig_period()
                if rig_period is not None and abs(rig_period / period - 1.0) > LOCK_RATE_TOLERANCE:
                    if self.rig_rate_remeasured is not None:   # off twice: the rig's rate, refused unarmed
                        raise Fault("trigger", self._rate_mismatch(rig_period))
                    self.rig_rate_remeasured = 1.0 / rig_period   # once: measured afresh before refusing
                    self._rate.reset()
            self.sup.check_senders(link)   # another node commanding the rig: no flight
            if link.new_sample:
                frames += 1
            if link.status_seen and link.status_flags & P.FLAG_ESTOP:
                raise Fault("rig_estop", "the rig's emergency stop is latched: reset it on the rig before flying")
            if link.status_seen and link.status_fault in (P.FAULT_BAD_COMMAND, P.FAULT_ENCODER, P.FAULT_OVERCURRENT,
                                                          P.FAULT_ENCODER_SILENT):
                raise Fault("rig_fault", f"the rig reports fault {P.FAULT_NAMES[link.status_fault]} latched (it refuses "
                                         f"to arm): find the cause, then reset it on the rig before flying")
            if sent_arm and link.status_flags & P.FLAG_WATCHDOG:
                raise Fault("rig_watchdog", "the rig's watchdog tripped while arming (commands not reaching it "
                                            "within its watchdog time)")
            if link.status_seen and link.status_flags & P.FLAG_WATCHDOG and not reset_sent:
                link.send_enable(P.CMD_RESET)   # a trip left over from an earlier host: clear it once
                reset_sent = True
            if (frames >= startup_frames and t - last_arm >= ARM_RESEND_S
                    and not (link.status_flags & P.FLAG_WATCHDOG)
                    and (not sample_mode or self._rig_period() is not None)):
                link.send_enable(P.CMD_ARM)        # again every 100 ms until the rig says armed
                sent_arm = True
                last_arm = t
            if k % max(1, int(P.HOST_HEARTBEAT_PERIOD * self.rate)) == 0:
                link.send_heartbeat(P.HOST_IDLE)
            if sent_arm and link.armed:
                self.arming_ticks = k
                return
            if t >= deadline:
                if sample_mode and self.rig_rate_remeasured is not None and self._rig_period() is None:
                    raise Fault("trigger", self._rate_mismatch(1.0 / self.rig_rate_remeasured)
                                + f" (measured once; measuring it again took longer than {timeout_s:g} s)")
                if sample_mode and frames >= startup_frames and self._rig_period() is None:
                    raise Fault("trigger", f"trigger = \"sample\": the rig's rate could not be measured within "
                                           f"{timeout_s:g} s (it takes {LOCK_MIN_SPAN_S:g} s of samples; "
                                           f"{self._bursts} reads brought several at once): raise [safety] "
                                           f"arm_timeout_s, or use trigger = \"deadline\"")
                what = ("no encoder frames" if frames == 0 else
                        f"only {frames} encoder frames" if frames < startup_frames else
                        "the rig never reported armed")
                raise Fault("arming_timeout", f"{what} within {timeout_s:g} s on {link.transport.spec}")

    def _rig_period(self) -> float | None:
        """The rig's sample period on the host's clock, from the arrivals so far (None: too few yet)."""
        return self._rate.period(LOCK_MIN_SAMPLES, LOCK_MIN_SPAN_S)

    def _rate_mismatch(self, rig_period: float) -> str:
        return (f"trigger = \"sample\" needs the rig to sample at the loop's rate (within "
                f"{LOCK_RATE_TOLERANCE * 100:g} %): it samples at {1.0 / rig_period:.4g} Hz, the loop runs at "
                f"{self.rate:g} Hz (set [loop] rate_hz to the rig's rate, or trigger = \"deadline\")")

    def _start_lock(self) -> SampleLock:
        rig_period = self._rig_period()
        if rig_period is None:
            raise Fault("trigger", "trigger = \"sample\": too few encoder samples to measure the rig's rate")
        self.rig_period = rig_period
        if abs(rig_period / self.period - 1.0) > LOCK_RATE_TOLERANCE:
            raise Fault("trigger", self._rate_mismatch(rig_period))
        t0, n = SampleLock.first_grid(self.clock.now(), self.link.sample_rx_time - self.clock.t0, rig_period,
                                      self.period)
        return SampleLock(self.period, t0, (self.link.sample + n) & 0xFFFF)

    # -- the flight --------------------------------------------------------------------------
    def fly(self) -> str:
        """Fly the scenario; return why the flight ended (duration), or raise Fault / StopRequested."""
        link, clock, est, sup, ctrl, ref = self.link, self.clock, self.est, self.sup, self.ctrl, self.ref
        sc = self.scenario
        raw_e, raw_p, raw_t = (sc.references["elevation"], sc.references["pitch"], sc.references["travel"])
        sh_e, sh_p, sh_t = self.shapers["elevation"], self.shapers["pitch"], self.shapers["travel"]
        track = self.tracker.add
        period = self.period
        v_op2 = 2.0 * ctrl.lin.v_op
        hb_every = max(1, int(round(P.HOST_HEARTBEAT_PERIOD * self.rate)))
        status_every = max(1, int(round(self.rate * self.status_period_s)))
        status_next = 0
        telemetry, timing_log, status = self.telemetry, self.timing_log, self.status
        slot = self.changes
        incoming = None            # a controller change taken this tick (applied around its update)
        timing = self.timing
        perf = time.perf_counter
        mono = time.monotonic
        n_expected = self.n_expected
        travel_from = sc.travel_from_s
        index_from = sc.index_from_s
        in_t = math.nan            # no travel input until the travel loop takes over
        realtime = clock.realtime   # in lockstep the wall time a tick takes is no overrun: time waits for it
        # the logs' flushes, due every 50 ms, done after the tick's work, not inside it (heli_hil.telemetry)
        flushes = tuple(f for f in (getattr(telemetry, "flush_due", None), getattr(timing_log, "flush_due", None))
                        if f is not None)

        # Start from where the rig is: the shapers begin at the measured angles.
        est.start(link.counts)
        ctrl.reset()
        raw_t.base = est.lam
        ref.track_travel = False
        sh_e.reset(est.eps)
        sh_p.reset(est.rho)
        sh_t.reset(est.lam)
        self.phase = "flight"
        lock = self.lock = self._start_lock() if self.trigger == "sample" else None
        t0 = clock.now() + period   # the first flight tick is one period after the arming tick
        origin = t0                 # flight time 0
        if lock is not None:
            wait_sample, begin, mono0 = link.wait_sample, link.begin, clock.t0
            origin = lock.t0 - period   # the first window's opening: no tick starts before it
        k = 0                      # index of the period whose deadline we wait for
        while k < n_expected:
            if lock is None:
                deadline = t0 + k * period
                now = clock.wait_until(deadline)
                wake = perf()
                late = behind = now - deadline
            else:   # sample trigger: the window (deadline - period, deadline], the deadline its timeout
                t0 = lock.t0
                deadline = t0 + k * period
                # to the window's opening: a plain sleep (the clock's spin before a deadline buys
                # nothing here, the tick starts on the arrival; at 2 kHz it was 40 % of a core)
                sleep_until(mono0 + deadline - period)
                begin()
                want = (lock.sample0 + k) & 0xFFFF
                how = wait_sample(mono0 + deadline, want)
                now = clock.now()
                wake = perf()
                if how:
                    arrival = link.sample_rx_time - mono0
                    lock.correct(arrival, deadline)
                    # the tick's instant: the arrival, or the window's opening for a sample already there
                    start = deadline - period if arrival < deadline - period else arrival
                    if how == 1 and link.sample != want and link.new_sample:
                        lock.lost += 1   # the rig ahead of the grid: a later sample than this tick's
                    else:
                        lock.lost = 0
                else:
                    start = deadline
                    lock.lost = lock.lost + 1 if link.new_sample else 0   # samples came, not this tick's
                if lock.lost >= LOCK_LOST_TICKS:
                    lock.relock(k, link.sample_rx_time - mono0, link.sample)
                late = now - start
                behind = now - deadline
            overrun = False
            skip = 0
            if behind >= period:                     # whole periods lost: count and skip them
                overrun = True
                skip = int(behind / period)
                if k + skip >= n_expected:
                    self.missed += n_expected - k
                    break
                self.missed += skip
                k += skip
                deadline = t0 + k * period
                late = now - deadline
                # the rate filters are discretised at the loop period: step them through the lost
                # periods on the last sample held, or the next sample's change would count as one period's
                for _ in range(skip if skip < 1000 else 1000):
                    est.update(link.counts)
            t = now - origin
            self.flight_time = t
            sup.check_periods(skip, self.missed, self.ticks)   # the timing fault: a loop that cannot keep time
            if self.stop.signame is not None:
                raise StopRequested(self.stop.signame)

            # read (the sample trigger's wait has read already)
            if lock is None:
                link.poll()
            sup.check_link(link, now)   # senders, stale encoders and status (in time), rig state, commands landing
            # estimate: every tick, the newest sample held (the zero-order hold the rate filter is
            # discretised for); stepping it only on new samples would scale the rates by the
            # ratio of the host's rate to the rig's
            est.update(link.counts)
            sup.check_state(est.eps, est.rho, est.eps_d, est.rho_d, est.lam_d)
            # a change to the flight, prepared outside the loop: references now, a controller around its update
            if slot is not None and slot.pending is not None:
                ch = slot.pending
                if ch.kind == "controller":
                    incoming = ch
                else:
                    slot.pending = None   # cleared before it is said done: the channel may offer the next at once
                    raw_e, raw_p, raw_t = self._set_references(ch, raw_e, raw_p, raw_t, t)
            # reference
            in_e = raw_e.at(t)
            in_p = raw_p.at(t)
            sh_e.step(in_e)
            sh_p.step(in_p)
            if ref.track_travel:
                in_t = raw_t.at(t)
                sh_t.step(in_t)
            else:
                sh_t.reset(est.lam)   # not tracked yet: the travel reference follows the beam
            ref.elevation, ref.elevation_d, ref.elevation_dd = sh_e.r, sh_e.rd, sh_e.rdd
            ref.pitch, ref.pitch_d, ref.pitch_dd = sh_p.r, sh_p.rd, sh_p.rdd
            ref.travel, ref.travel_d, ref.travel_dd = sh_t.r, sh_t.rd, sh_t.rdd
            if not ref.track_travel and t >= travel_from:
                # Travel references count from where the beam is when the travel loop takes over.
                ref.track_travel = True
                raw_t.base = est.lam
                in_t = raw_t.at(t)
                sh_t.reset(est.lam)
                ref.travel, ref.travel_d, ref.travel_dd = sh_t.r, 0.0, 0.0
            # control
            if incoming is None:
                vf, vb = ctrl.update(est.eps, est.rho, est.lam, est.eps_d, est.rho_d, est.lam_d, ref)
            else:   # the incoming law, from the flight as it is (or, if it fails, the flying one, on)
                ctrl, vf, vb = self._switch_to(incoming, ctrl, t)
                slot.pending = None
                self._done(incoming, t, incoming.refused)
                incoming = None
            # safety
            vf, vb = sup.command(vf, vb)
            ctrl.applied(vf, vb)   # what goes out, told back: observers and anti-windup see the truth
            # write
            # (every hb_every ticks the heartbeat goes with the command: one write, drivers.transport.send_frames)
            link.send_motor(vf, vb, P.HOST_FLYING if k % hb_every == 0 else None)
            sent = mono()
            # log
            pr = ctrl.pitch_ref
            # the reference inputs (the paper's R) beside the shaped references; while the travel loop
            # flies, the pitch reference is its output and there is no pitch input
            if ref.track_travel:
                in_p = pr
            if t >= index_from:   # each axis: the paper's error, its input, the error to the shaped reference
                if ref.track_travel:
                    track(t, in_e - est.eps, vf + vb - v_op2, ref.elevation - est.eps, in_p - est.rho, vf - vb,
                          pr - est.rho, in_t - est.lam, pr, ref.travel - est.lam, 1)
                else:
                    track(t, in_e - est.eps, vf + vb - v_op2, ref.elevation - est.eps, in_p - est.rho, vf - vb,
                          pr - est.rho, 0.0, 0.0, 0.0, 0)
            if telemetry is not None:
                telemetry.row(t, ref.elevation, pr, ref.travel, est.eps, est.rho, est.lam, vf, vb,
                              est.eps_d, est.rho_d, est.lam_d, link.sample, link.status_flags,
                              in_e, in_p, in_t)
            compute = perf() - wake
            # from the sample's arrival (the transport's stamp, not this tick's read) to the command sent,
            # both on time.monotonic (drivers.transport says how each bus stamps)
            latency = sent - link.sample_rx_time
            rig_latency = link.rig_latency_us * 1e-6
            timing.add(late, compute, latency, rig_latency)
            if timing_log is not None:
                timing_log.row(k, late, compute, latency, rig_latency, self.missed)
            if overrun or (realtime and late + compute > period):   # behind: periods lost, or done past the next deadline
                self.overruns += 1
            self.ticks += 1
            if lock is not None:   # how this tick started, counted once it has been flown
                if not how:
                    lock.timed_out += 1
                elif how == 2:
                    lock.on_arrival += 1
                else:
                    lock.at_open += 1
            for flush in flushes:
                flush()
            if status is not None and k >= status_next:   # k >=, not k %: lost periods skip k
                status(self, t)
                status_next = k + status_every
            k += 1
        return "duration"

    # -- changes to the running flight (heli_hil.handover) ---------------------------------------
    def _done(self, ch: Change, t: float, refused: str | None = None) -> None:
        ch.tick, ch.t, ch.refused = self.ticks, t, refused
        ch.done = True   # last: the producer reads the rest once it sees this

    def _set_references(self, ch: Change, raw_e, raw_p, raw_t, t: float):
        """Set-points held (``reference``) or the scenario's references back (``resume``), at this tick."""
        refs = self.scenario.references
        track = self.ref.track_travel
        if ch.kind == "reference":
            if "pitch" in ch.values and track:
                self._done(ch, t, "the travel loop sets the pitch reference now (set travel instead)")
                return raw_e, raw_p, raw_t
            if "travel" in ch.values and not track:
                self._done(ch, t, f"travel is not tracked yet (from t = {self.scenario.travel_from_s:g} s)")
                return raw_e, raw_p, raw_t
            # (a travel set-point counts from where the travel loop took over, as the scenario's travel does)
            held = {ax: Held(v + (refs["travel"].base if ax == "travel" else 0.0)) for ax, v in ch.values.items()}
        else:
            held = {ax: refs[ax] for ax in ch.values}
        self._done(ch, t)
        return held.get("elevation", raw_e), held.get("pitch", raw_p), held.get("travel", raw_t)

    def _switch_to(self, ch: Change, flying, t: float):
        """This tick's controller and voltages with the incoming one: reset, seeded from the measured state,
        the voltages applied on the last tick and the flying law's pitch reference (Controller.seed), its
        rate filters (if the change brings its own) continuing from the flying ones', its first update,
        and its output made those voltages (Controller.take_over).  An incoming law that raises is not
        flown: the flying one and its filters stay, fly this tick, and the change is refused with why."""
        est, sup, ref, new = self.est, self.sup, self.ref, ch.controller
        old_diffs = (est.d_eps, est.d_rho, est.d_lam)
        try:
            if ch.differentiators is not None:
                hand_over_differentiators(old_diffs, ch.differentiators, (est.eps, est.rho, est.lam))
                est.d_eps, est.d_rho, est.d_lam = ch.differentiators
            new.reset()
            new.seed(est.eps, est.rho, est.lam, est.eps_d, est.rho_d, est.lam_d, ref, sup.v_front, sup.v_back,
                     flying.pitch_ref)
            new.update(est.eps, est.rho, est.lam, est.eps_d, est.rho_d, est.lam_d, ref)
            vf, vb = new.take_over(sup.v_front, sup.v_back, HANDOVER_TAU_S)
        except Exception as exc:   # noqa: BLE001 - a law that cannot fly this flight is refused, not flown
            est.d_eps, est.d_rho, est.d_lam = old_diffs
            ch.refused = f"the incoming controller failed on its first tick: {type(exc).__name__}: {exc}"[:300]
            vf, vb = flying.update(est.eps, est.rho, est.lam, est.eps_d, est.rho_d, est.lam_d, ref)
            return flying, vf, vb
        self.ctrl = new
        return new, vf, vb

    def safe_stop(self, confirm_s: float = 0.3) -> bool | None:
        """Zero volts, disarm, and wait (up to ``confirm_s``) for the rig to say it is disarmed.

        The disarm is repeated every 50 ms until the rig's status shows it, since a full queue or a
        busy line may drop one frame.  Returns True when the rig confirmed, False when it did not
        (the rig's own watchdog then stops the motors within its timeout), None when the link
        itself had failed.  Never raises: it runs after any fault.
        """
        link, clock, period = self.link, self.clock, self.period
        self.phase = "stopping"
        try:
            link.send_motor(0.0, 0.0)
            link.send_enable(P.CMD_DISARM)
            link.send_heartbeat(P.HOST_STOPPING)
        except Exception as exc:  # the bus may be the fault; the rig's watchdog covers us then
            print(f"heli-hil: safe stop could not reach the rig: {exc}", file=sys.stderr)
            return None
        try:
            t = clock.now()
            end, last = t + confirm_s, t
            while t < end:
                t = clock.wait_until(t + period)
                link.poll()
                if link.status_seen and not link.armed and link.status_age == 0:
                    return True
                if t - last >= 0.05:
                    link.send_enable(P.CMD_DISARM)
                    last = t
        except Exception as exc:
            print(f"heli-hil: safe stop: no confirmation from the rig: {exc}", file=sys.stderr)
            return None
        return False

    def tracking(self) -> dict:
        return self.tracker.result()

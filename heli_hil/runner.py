"""``heli-hil run``: build the flight from a RunConfig, fly it, stop safely, write the summary.

Exit codes (the contract): 0 finished or stopped by SIGINT/SIGTERM/SIGHUP; 1 stopped on
a fault (named on stderr and in summary.json).  Configuration errors (exit 2)
never get this far: ``config.load_config`` raised them.
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

from drivers import protocol as P
from drivers.busspec import parse_bus_spec
from drivers.realtime import RealtimeReport, catch_stop_signals, release_realtime, request_realtime
from drivers.transport import TransportError, open_transport

from .clock import LockstepClock, RealtimeClock
from .config import RunConfig, build_controller, shapers_for
from .estimator import Estimator
from .log_beside import beside_wanted
from .loop import HilLoop, StopRequested
from .rig_link import RigLink
from .run_files import LogDirLock, clear_earlier_run, holds_a_run
from .safety import Fault, Supervisor
from .schema import ConfigError
from .sd_notify import Notifier, NotifyError
from .simbus import SimTransport
from .telemetry import TelemetryLog, TimingLog

EXIT_OK, EXIT_FAULT = 0, 1
#: % of the rig's Encoders frames lost (gaps in its sample counter) above which a finished flight
#: warns on stderr: a healthy link (a pty, SocketCAN, a USB adapter) loses none
LOSS_WARN_PCT = 2.0


def _open_sim(cfg: RunConfig, clock, log_dir: Path):
    from firmware_sim.firmware import RigFirmware, RigLog
    from firmware_sim.injection import Injection
    from heli_plant.models import make_plant

    setup = cfg.sim_rig
    sc = cfg.scenario
    inj = setup.injection
    if (sc.disturbances or sc.faults) and getattr(cfg, "disturbances_on", None) != "none":
        # A scenario that injects something replaces what the rig file injects: one place says what a run does.
        inj = Injection.from_tables(sc.disturbances, sc.faults, f"{sc.source} [scenario]")
    fw = RigFirmware(make_plant(setup.params), setup.firmware, inj, RigLog(log_dir))
    sim = SimTransport(fw)
    clock.attach(sim.advance)
    return sim


def _can_listeners(cfg: RunConfig, log_dir: Path) -> tuple:
    if cfg.can_log == "none":
        return ()
    import can
    return (can.Logger(str(log_dir / f"frames.{cfg.can_log}")),)


def link_quality(link, stats) -> tuple[float, int, int]:
    """(% of the rig's Encoders frames lost, frames rejected, sends refused) so far."""
    span = link.encoder_span
    return (100.0 * link.missed / span if span else 0.0), stats.rejected, stats.tx_errors


class StatusLine:
    """Once a second: time, rate, lateness p99, angles, link quality, faults so far (on a terminal, and
    systemd's ``STATUS=``)."""

    def __init__(self, stream=None) -> None:
        self.stream = stream
        self._last_ticks = 0
        self._last_wall: float | None = None   # (the first line has no second before it to count over)

    def text(self, loop: HilLoop, t: float) -> str:
        import numpy as np
        now = time.monotonic()
        rate = (f"{(loop.ticks - self._last_ticks) / max(1e-9, now - self._last_wall):7.1f}"
                if self._last_wall is not None else f"{'-':>7}")
        self._last_ticks, self._last_wall = loop.ticks, now
        m = min(loop.timing.n, loop.timing.cap)
        recent = loop.timing.lateness[max(0, m - int(loop.rate)):m]
        p99 = float(np.percentile(recent, 99)) * 1e6 if len(recent) else 0.0
        e = loop.est
        lost, rejected, tx_errors = link_quality(loop.link, loop.link.transport.stats)
        return (f"t {t:7.1f} s  rate {rate} Hz  late p99 {p99:7.0f} us  "
                f"elev {math.degrees(e.eps):6.1f}  pitch {math.degrees(e.rho):6.1f}  "
                f"travel {math.degrees(e.lam):7.1f} deg  missed {loop.missed}  "
                f"lost {lost:4.1f} %  rej {rejected}  txerr {tx_errors}")



class FlightHooks:
    """What the loop calls between two ticks every ``period_s``: systemd's watchdog fed at every call
    (the loop's ticking is what feeds it: a loop that stops ticking stops feeding it), and once a second
    the status line, on the terminal and as systemd's ``STATUS=``."""

    def __init__(self, rate_hz: float, line_stream=None, notifier=None) -> None:
        self.line = StatusLine(line_stream)
        self.notifier = notifier
        self.feed = notifier is not None and notifier.feed_period_s is not None
        self.period_s = min(1.0, notifier.feed_period_s) if self.feed else 1.0
        self._every = max(1, int(round(rate_hz)))   # periods a second
        self._next = 0

    def __call__(self, loop: HilLoop, t: float) -> None:
        if self.feed:
            self.notifier.watchdog()
        k = loop.ticks + loop.missed
        if k < self._next:
            return
        self._next = k + self._every
        text = self.line.text(loop, t)
        if self.line.stream is not None:
            try:
                self.line.stream.write("\r" + text + "  ")
                self.line.stream.flush()
            except OSError:   # the terminal is gone (a closed ssh session: EIO): the flight is not its business
                self.line.stream = None
        if self.notifier is not None:
            self.notifier.status(text)


class StopFlag:
    """Set by SIGINT/SIGTERM/SIGHUP from the first moment of a run; the loop looks at it every tick."""

    def __init__(self) -> None:
        self.signame: str | None = None

    def __call__(self, signum, _frame) -> None:
        self.signame = signal.Signals(signum).name


def _trigger(cfg, clock_kind: str, transport) -> tuple[str, str | None]:
    """The trigger the loop can use: ``[loop] trigger``, or ``deadline`` (and why) where there is no
    arrival to start a tick on."""
    if getattr(cfg, "trigger", "deadline") != "sample":
        return "deadline", None
    if clock_kind != "realtime":
        return "deadline", "in simulated time the samples are there at every deadline"
    if getattr(transport, "wait", None) is None:
        return "deadline", f"the {cfg.bus} transport cannot wait for a frame (the embedded rig is stepped by the loop's clock)"
    return "sample", None


def _fault(faults: list, loop, kind: str, detail: str) -> None:
    faults.append({"t": loop.fault_time() if loop is not None else 0.0,
                   "phase": loop.phase if loop is not None else "setup", "kind": kind, "detail": detail})


def run(cfg: RunConfig, stdout=None, stderr=None, report_to: dict | None = None, stop: StopFlag | None = None) -> int:
    """Fly; return the exit code.  summary.json is written whatever happens, even on an error
    nobody anticipated (then named as an ``internal`` fault, exit 1); ``report_to``, a dict, is given
    ``summary`` (wherever the file could be written), ``summary_path`` (where it was, None: nowhere)
    and ``earlier_kept`` (the bus could not be opened: log_dir's earlier run is left as it was).  ``stop``:
    a StopFlag of the caller's (a batch worker's, set by a signal between its flights), else one of its own."""
    stdout = sys.stdout if stdout is None else stdout   # looked up now: a caller may have replaced them
    stderr = sys.stderr if stderr is None else stderr
    stop = StopFlag() if stop is None else stop
    # Off the main thread (a task on a Dask worker) no handler can be installed: the process's own stands.
    on_main = threading.current_thread() is threading.main_thread()
    old_handlers = catch_stop_signals(stop) if on_main else {}
    try:
        return _run(cfg, stop, stdout, stderr, report_to)
    finally:
        for s, h in old_handlers.items():
            signal.signal(s, h)


def _check_sim_core(cfg: RunConfig) -> None:
    """A rig file whose ``[firmware] core = "c"`` or ``[rig] plant = "c"`` cannot be built or loaded
    here: a ConfigError (exit 2) before anything is flown or written."""
    if cfg.bus == "sim" and cfg.sim_rig is not None and cfg.sim_rig.firmware.core == "c":
        from firmware_sim.c_build import BuildError, load
        try:
            load()
        except BuildError as exc:
            raise ConfigError(f'{cfg.sim_rig_path or "default rig"}: [firmware] core: "c": {exc}') from None
    if cfg.bus == "sim" and cfg.sim_rig is not None and cfg.sim_rig.params.plant == "c":
        from heli_plant.compiled import compiled_available
        why = compiled_available()
        if why is not None:
            raise ConfigError(f'{cfg.sim_rig_path or "default rig"}: [rig] plant: "c": {why}')


def _notifier():
    """systemd's notify socket when started as a notify service (heli_hil.sd_notify); one that cannot
    be used is a ConfigError (exit 2) before anything is flown."""
    try:
        return Notifier.from_env()
    except (NotifyError, OSError) as exc:
        raise ConfigError(f"systemd notify: {exc}") from None


def _say_realtime_refused(rt: RealtimeReport, stderr) -> None:
    """One line when the loop did not get its real-time settings, and how a user gets them."""
    refused = [n for n in rt.notes if n.startswith(("SCHED_FIFO", "mlockall"))]
    if refused:
        print(f"heli-hil: real time not granted ({'; '.join(refused)}): the loop runs {rt.scheduler}"
              f"{'' if rt.memory_locked else ', memory not locked'}; run it as root, under the shipped unit "
              f"(deploy/systemd/heli-hil.service: LimitRTPRIO=, LimitMEMLOCK=), or give the user rtprio and "
              f"memlock in /etc/security/limits.d/ (docs/daemon.md)", file=stderr)


def _run(cfg: RunConfig, stop: StopFlag, stdout, stderr, report_to: dict | None = None) -> int:
    _check_sim_core(cfg)
    notifier = _notifier()
    log_dir = cfg.log_dir
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"log directory {str(log_dir)!r}: cannot be created: {exc.strerror or exc}") from None
    with LogDirLock(log_dir):   # (exit 2 while another flight writes there: its files would be lost under it)
        return _fly(cfg, stop, stdout, stderr, report_to, notifier)


def _fly(cfg: RunConfig, stop: StopFlag, stdout, stderr, report_to: dict | None, notifier) -> int:
    line = None
    log_dir = cfg.log_dir
    clock_kind = cfg.effective_clock()
    clock = LockstepClock() if clock_kind == "lockstep" else RealtimeClock(cfg.spin_us * 1e-6)
    duration = cfg.effective_duration()
    controller, diffs = build_controller(cfg)
    faults: list[dict] = []
    exit_reason = "not started"
    code = EXIT_OK
    rt = RealtimeReport(scheduler="not requested (lockstep)" if clock_kind == "lockstep" else "SCHED_OTHER")
    bs = parse_bus_spec(cfg.bus)
    transport = None
    telemetry = timing_log = None
    follower = None
    logs = ()
    loop = None
    confirmed = None
    scope = None
    earlier_kept = False   # the bus could not be opened, and log_dir holds an earlier run: left as it was
    if getattr(cfg, "scope", None) is not None and cfg.scope.enabled:
        from .scope import start_scope   # before the flight: a scope that cannot come up is exit 2, no flight
        scope = start_scope(cfg, stdout)
    operate = None
    if getattr(cfg, "operate", None) is not None and cfg.operate.enabled:
        from .operate.channel import start_operate   # before the flight: a channel that cannot listen is exit 2
        try:
            operate = start_operate(cfg, stop)
        except ConfigError:
            if scope is not None:
                scope.finish("not started", [])
            raise
    try:
        if bs.kind == "sim":
            clear_earlier_run(log_dir)
            transport = _open_sim(cfg, clock, log_dir)
        else:
            try:   # before the log directory is touched: a bus that cannot be opened leaves it as it was
                transport = open_transport(bs, **cfg.bus_options) if bs.kind == "can" else open_transport(bs)
            except BaseException:
                earlier_kept = holds_a_run(log_dir)
                raise
            clear_earlier_run(log_dir)
            if bs.kind == "can":
                transport.add_listeners(_can_listeners(cfg, log_dir))
        link = RigLink(transport)
        trigger, trigger_why = _trigger(cfg, clock_kind, transport)
        # a long lockstep flight's rows packed, and formatted (telemetry.mcap too) beside it on another CPU
        beside = clock_kind == "lockstep" and beside_wanted(cfg)
        telemetry = TelemetryLog(log_dir / "telemetry.csv", cfg.rate_hz, binary=beside)
        timing_log = TimingLog(log_dir / "timing.csv", cfg.rate_hz, binary=beside)
        logs = (telemetry, timing_log)
        if beside:
            from .log_beside import follower_for
            follower = follower_for(cfg, log_dir)
        if scope is not None:   # each row also into the scope's ring (no system call, no allocation, no lock)
            telemetry, timing_log = scope.tee(telemetry, timing_log)
        line = stderr if cfg.status_line == "on" or (cfg.status_line == "auto" and stderr.isatty()) else None
        hooks = FlightHooks(cfg.rate_hz, line, notifier) if line is not None or notifier is not None else None
        loop = HilLoop(link=link, clock=clock, controller=controller,
                       estimator=Estimator(cfg.calibration, diffs),
                       supervisor=Supervisor(cfg.safety, 1.0 / cfg.rate_hz), scenario=cfg.scenario,
                       shapers=shapers_for(cfg),
                       rate_hz=cfg.rate_hz, duration_s=duration, telemetry=telemetry, timing_log=timing_log,
                       status=hooks, status_period_s=hooks.period_s if hooks is not None else 1.0,
                       stop=stop, trigger=trigger, changes=operate.slot if operate is not None else None)
        if operate is not None:
            operate.attach(loop)
            print(f"heli-hil: operate: heli-hil ctl {log_dir} status (control socket {operate.path})", file=stderr)
        if trigger_why:
            print(f"heli-hil: [loop] trigger = \"sample\": {trigger_why}: the ticks start at their deadlines",
                  file=stderr)
        if scope is not None:
            scope.attach(loop)
        if clock_kind == "realtime":
            rt = request_realtime(priority=cfg.priority, lock_memory=cfg.lock_memory, cpu=cfg.cpu,
                                  cpu_latency_us=cfg.cpu_latency_us)
            if cfg.priority is not None:
                _say_realtime_refused(rt, stderr)
        if notifier is not None:
            notifier.status(f"arming the rig on {cfg.bus}")
        loop.arm(cfg.safety.arm_timeout_s, cfg.safety.startup_frames)
        if notifier is not None:   # READY only now: the rig is armed and the flight's first tick is next
            notifier.ready(f"armed: {cfg.controller_name} flying {cfg.scenario.name} on {cfg.bus} at "
                           f"{cfg.rate_hz:g} Hz")
        cpu0, wall0 = time.process_time(), time.monotonic()
        try:
            exit_reason = loop.fly()
        finally:   # the process's CPU time over the flight's wall time: the headroom left on its core
            loop.cpu_share = (time.process_time() - cpu0) / max(1e-9, time.monotonic() - wall0)
    except StopRequested as sig:
        exit_reason = f"stopped by {sig.signame}"
    except Fault as f:
        _fault(faults, loop, f.kind, f.detail)
        exit_reason = f"fault: {f.kind}"
        code = EXIT_FAULT
    except TransportError as exc:
        _fault(faults, loop, "transport", str(exc))
        exit_reason = "fault: transport"
        code = EXIT_FAULT
    except OSError as exc:  # the logs could not be written (disk full, permissions)
        _fault(faults, loop, "log_io", f"{type(exc).__name__}: {exc}")
        exit_reason = "fault: log_io"
        code = EXIT_FAULT
    except BaseException as exc:  # a bug, not the user's: still a safe stop, a named fault and a summary
        _fault(faults, loop, "internal", f"{type(exc).__name__}: {exc}")
        exit_reason = "fault: internal"
        code = EXIT_FAULT
    finally:
        # Each step on its own: one failing must not skip the others (least of all the safe stop).
        if notifier is not None:
            _quietly(lambda: notifier.stopping(f"safe stop: {exit_reason}"), stderr, "systemd notify")
        if loop is not None:
            confirmed = _quietly(loop.safe_stop, stderr, "safe stop")
        _quietly(lambda: release_realtime(rt), stderr, "releasing real-time settings")
        if line is not None and hooks.line.stream is not None:   # (None: the terminal went away)
            _quietly(lambda: stderr.write("\n"), stderr, "status line")
        for log in (telemetry, timing_log):
            if log is not None:
                _quietly(log.close, stderr, f"closing {log.path}")
        if transport is not None:
            _quietly(transport.close, stderr, f"closing {cfg.bus}")
            _say_rig_summary_moved(transport, log_dir, stderr)
        mcap_done, log_writer = False, ("flight", None)
        if any(log.binary for log in logs):   # the rows formatted beside the flight (done once it has their end)
            from .log_beside import finish_logs
            done = _quietly(lambda: finish_logs(logs, follower, faults, stderr), stderr,
                            "writing the logs beside the flight")
            mcap_done, why = done if done is not None else (False, "finishing the logs failed")
            log_writer = ("beside", None) if why is None else ("flight", why)
        summary = build_summary(cfg, loop, controller, faults, exit_reason, rt, transport, duration)
        summary["rig_confirmed_disarmed"] = confirmed
        # who formatted telemetry.csv and timing.csv: a writer beside a long lockstep flight, or the flight's
        # process (and why, when one beside it was meant to)
        summary["log_writer"], summary["log_writer_note"] = log_writer
        # how the writer beside the flight was started: "fork" (a process with no other thread) or "exec"
        summary["log_writer_start"] = getattr(follower, "start", None)
        # why telemetry.mcap's messages went to mcap's writer one by one (None: in batches, heli_hil.mcap_batch)
        from .mcap_batch import unsupported
        summary["mcap_batch_note"] = unsupported() if cfg.mcap else None
        if notifier is not None:
            _quietly(lambda: notifier.status(f"stopped: {exit_reason}"), stderr, "systemd notify")
            summary["systemd"] = notifier.to_dict()
            notifier.close()
            if notifier.failed:   # (systemd, if it is there, saw no READY nor watchdog: say why once)
                _say(stderr, f"heli-hil: systemd notify: {notifier.failed} of {notifier.failed + notifier.sent} "
                             f"messages to NOTIFY_SOCKET not sent ({notifier.last_error})")
        if scope is not None:
            summary["scope"] = _quietly(lambda: scope.finish(exit_reason, faults), stderr, "stopping the scope")
        if operate is not None:
            summary["operate"] = _quietly(operate.finish, stderr, "stopping the control channel")
        path = _write_summary(summary, log_dir, stderr, elsewhere=earlier_kept)
        if report_to is not None:
            report_to.update(summary=summary, summary_path=path, earlier_kept=earlier_kept)
        if cfg.mcap and telemetry is not None and not mcap_done:
            # from the CSV logs, never in the loop
            from .mcap_log import write_mcap
            _quietly(lambda: write_mcap(log_dir, faults), stderr, "writing telemetry.mcap")
    for f in faults:
        _say(stderr, f"heli-hil: fault at t={f['t']:.3f} s ({f['phase']}): {f['kind']}: {f['detail']}")
    fr = summary["frames"]
    if fr.get("lost_pct") is not None and fr["lost_pct"] > LOSS_WARN_PCT:
        _say(stderr, f"heli-hil: warning: the link lost {fr['lost_pct']:.1f} % of the rig's encoder frames "
                     f"({fr['missed']} of {fr['encoder_span']}; more than {LOSS_WARN_PCT:g} %), rejected "
                     f"{fr['rejected']}, send errors {fr['tx_errors']}: check the bus before trusting the figures")
    return code


def _write_summary(summary: dict, log_dir: Path, stderr, elsewhere: bool = False) -> Path | None:
    """summary.json in the log directory, or (a full disk, a lost mount; ``elsewhere``: the bus could
    not be opened, and the directory's earlier run is kept) in the temp directory, said on stderr; None
    when it could be written nowhere (then it goes to stderr itself)."""
    text = json.dumps(summary, indent=2, allow_nan=False, default=_jsonable) + "\n"
    if elsewhere:
        first = None
    else:
        path = log_dir / "summary.json"
        tmp = log_dir / "summary.json.tmp"
        try:
            tmp.write_text(text)
            os.replace(tmp, path)     # whole or not at all: never a cut file a reader takes for the run's
            return path
        except OSError as exc:
            first = f"cannot be written in {log_dir} ({type(exc).__name__}: {exc})"
        for stale in (tmp, path):     # neither a cut one nor an earlier run's may stand for this run
            try:
                stale.unlink(missing_ok=True)
            except OSError:
                pass
    import tempfile
    alt = Path(tempfile.gettempdir()) / f"heli-hil-summary-{log_dir.name}-{os.getpid()}.json"
    why = first or f"not written in {log_dir}, whose earlier run is left as it was (the bus could not be opened)"
    try:
        alt.write_text(text)
    except OSError as exc:
        _say(stderr, f"heli-hil: summary.json: {why}, nor in {alt} ({exc}); here it is:\n{text}")
        return None
    _say(stderr, f"heli-hil: summary.json: {why}: written to {alt} instead")
    return alt


def _say_rig_summary_moved(transport, log_dir: Path, stderr) -> None:
    """One line when the embedded rig's rig_summary.json could not go to the log directory (its log
    failed: a full disk): where it went, as the host's own summary.json says."""
    if not isinstance(transport, SimTransport) or transport.firmware.log is None:
        return
    path = transport.rig_summary_path
    if path is None:
        _say(stderr, f"heli-hil: the embedded rig's rig_summary.json: cannot be written in {log_dir} nor in the "
                     f"temp directory")
    elif path.parent != log_dir:
        _say(stderr, f"heli-hil: the embedded rig's rig_summary.json: cannot be written in {log_dir}: "
                     f"written to {path} instead")


def _quietly(fn, stderr, what: str):
    """Run one shutdown step; report, never raise: the steps after it must still run."""
    try:
        return fn()
    except Exception as exc:
        _say(stderr, f"heli-hil: {what}: {type(exc).__name__}: {exc}")
        return None


def _say(stream, text: str) -> None:
    """One line to ``stream``, if it still takes one: after the flight, a terminal gone (a closed ssh
    session: EIO) must not stop what is left of the shutdown, nor turn a clean stop into a traceback."""
    try:
        print(text, file=stream)
    except OSError:
        pass


def _jsonable(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None
    try:
        import numpy as np
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)


def _finite(x):
    """JSON has no NaN: a figure that does not exist is null."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _injection(cfg) -> dict | None:
    sc = cfg.scenario
    n = len(sc.disturbances) + len(sc.faults)
    if not n:
        return None
    on = getattr(cfg, "disturbances_on", None)
    by = ("none: disturbances_on = \"none\"" if on == "none" else
          "the embedded rig" if cfg.bus == "sim" else "the rig process (disturbances_on = \"rig\", not checked)")
    return {"disturbances": len(sc.disturbances), "faults": len(sc.faults), "injected_by": by}


def _rig_plant(cfg, transport) -> str | None:
    """Which implementation stepped the embedded rig's plant: "c" (compiled) or "python" (the
    reference); None off the sim bus, where the rig process says it in its own rig_summary.json."""
    fw = getattr(transport, "firmware", None) if cfg.bus == "sim" else None
    return fw.plant.core if fw is not None else None


def _rig_sample_path(cfg, transport) -> str | None:
    """The embedded rig's samples: "c" (plant, encoders and C core in one call, firmware_sim.c_rig) or
    "python" (and why not "c", where it could have been); None off the sim bus."""
    fw = getattr(transport, "firmware", None) if cfg.bus == "sim" else None
    if fw is None:
        return None
    return fw.sample_path + (f" ({fw.sample_path_note})" if fw.sample_path_note else "")


def build_summary(cfg, loop, controller, faults, exit_reason, rt, transport, duration) -> dict:
    timing = {"ticks": 0, "missed": 0, "expected": 0, "overruns": 0,
              "lateness_us": {}, "compute_us": {}, "latency_us": {}}
    tracking = {}
    frames = {"rx": 0, "tx": 0, "rejected": 0, "tx_errors": 0, "missed": 0}
    if loop is not None:
        timing.update(loop.timing.summary())
        timing.update({"ticks": loop.ticks, "missed": loop.missed, "expected": loop.n_expected,
                       "overruns": loop.overruns, "arming_ticks": loop.arming_ticks,
                       "flight_s": loop.flight_time,
                       "flight_cpu_pct": None if loop.cpu_share is None else round(100.0 * loop.cpu_share, 1),
                       # the timing fault's window: its size, the most lost in it at once, the limit
                       "lost_window": {"periods": loop.sup.window, "peak_lost": loop.sup.lost_peak,
                                       "limit": loop.sup.lost_limit}})
        tracking = loop.tracking()
        link = loop.link
        lost_pct = link_quality(link, transport.stats)[0] if transport is not None else None
        frames.update({"lost_pct": None if lost_pct is None else round(lost_pct, 3),
                       "encoder_first": link.encoder_first, "encoder_last": link.sample if link.have_sample else None,
                       "stale_samples": link.stale_samples,
                       "missed": link.missed, "superseded": link.superseded,
                       "encoder": link.encoder_frames, "encoder_span": link.encoder_span, "rig_rejected_mod256": link.rig_rejected,
                       "rig_replayed_mod256": link.rig_replayed, "rig_latency_us_last": link.rig_latency_us,
                       "foreign_host_frames": link.foreign_frames, "rig_applied_seq_last": link.applied_seq,
                       "commands_sent": link.commands_sent})
    if transport is not None:
        st = transport.stats
        frames.update({"rx": st.rx, "tx": st.tx, "rejected": st.rejected, "tx_errors": st.tx_errors,
                       "stamp_fallbacks": getattr(st, "stamp_fallbacks", 0)})
    rtd = rt.to_dict()
    timing["scheduler"] = rtd["scheduler"]
    timing["memory_locked"] = rtd["memory_locked"]
    timing["realtime_notes"] = rtd["notes"]
    # where the loop ran: the CPU asked for ([loop] cpu, --cpu; None: not pinned) and the CPUs it could use
    timing["cpu"] = {"requested": rtd["cpu_requested"], "cpus": rtd["cpus"]}
    timing["clock"] = cfg.effective_clock()
    # the CPU wake-up latency bound held from before arming to the end (us, drivers.realtime.hold_cpu_latency;
    # None: none)
    timing["cpu_latency_us"] = rtd["cpu_latency_us"]
    # the cyclic collector off in flight, and the objects in reference cycles the flight left (0 expected)
    timing["gc"] = {"frozen": rtd["gc_frozen"], "disabled": rtd["gc_disabled"], "cycles_after": rtd["gc_cycles_after"]}
    requested = getattr(cfg, "trigger", "deadline")
    trig = {"requested": requested, "used": loop.trigger if loop is not None else requested}
    if loop is not None and loop.lock is not None:
        trig.update(loop.lock.to_dict())
        # the rig's rate as measured while arming, and as the lock followed it through the flight
        trig["rig_rate_hz_arming"] = 1.0 / loop.rig_period
        trig["rig_rate_hz_set_aside"] = loop.rig_rate_remeasured   # a first measurement off the rate, or None
        n = loop.ticks + loop.missed
        trig["rig_rate_hz"] = 1.0 / (loop.period + loop.lock.drift() / n) if n else None
    timing["trigger"] = trig
    if loop is not None:
        timing["supervisor"] = {"clamped_ticks": loop.sup.clamped_ticks, "slewed_ticks": loop.sup.slewed_ticks}
    return _finite({
        "controller": cfg.controller_name,
        "config": str(cfg.path),
        "rig": cfg.sim_rig.params.name if cfg.bus == "sim" else cfg.rig.params.name,
        "rig_model": cfg.sim_rig.params.model if cfg.bus == "sim" else None,
        "rig_plant": _rig_plant(cfg, transport),
        "rig_sample_path": _rig_sample_path(cfg, transport),
        "bus": cfg.bus,
        "scenario": cfg.scenario.name,
        # where the scenario's [[disturbances]] / [[faults]] were injected: the embedded rig, the rig
        # process (acknowledged by disturbances_on = "rig": the host cannot see it), or nowhere
        "injection": _injection(cfg),
        # the law's inputs stated beside its design, so that a comparison shows where it is fair
        "design": controller.design() | {"inputs": getattr(controller, "INPUTS", None),
                                         "applied_voltage": "the supervisor's output, told back every tick"},
        "estimator": {"rate_filter_hz": loop.est.d_eps.cutoff_hz, "rate_filter_zeta": loop.est.d_eps.zeta,
                      "kind": "2nd-order filtered derivative, exact ZOH, one per axis"} if loop is not None else None,
        "safety": cfg.safety.to_dict(),
        "rate_hz": cfg.rate_hz,
        "duration_s": duration,
        "tracking": tracking,
        # which accumulated them: "c" (heli_hil.tracking_c) or "python" (and why: no C build here)
        "tracking_core": loop.tracker.core if loop is not None else None,
        "tracking_core_note": loop.tracking_note if loop is not None else None,
        "timing": timing,
        "frames": frames,
        "faults": faults,
        "exit_reason": exit_reason,
    })

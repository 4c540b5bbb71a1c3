"""Every safety path of the runtime: its exit code, its fault in summary.json, zero volts and a disarmed rig after.

Paths that need a second process (a stalled rig, a signal, a third party's e-stop) use real
processes: heli-rig on a pty or on a python-can-remote hub, and real signals.
"""
from __future__ import annotations

import math
import signal
import sys
import time

import pytest

from drivers import protocol as P
from drivers.transport import open_transport
from heli_hil import runner
from heli_hil.cli import main
from heli_hil.config import load_config
from tests._doubles import ControllerWrapper, fly_with_double
from tests._procs import Child, process_state
from tests._runs import rig_log, summary, telemetry, write_config


def _run(cfg_path, log_dir, *args) -> int:
    return main(["run", str(cfg_path), "--log-dir", str(log_dir), *args])


def _assert_safe_stop(log_dir, kind: str) -> dict:
    s = summary(log_dir)
    assert s["exit_reason"] == f"fault: {kind}"
    assert [f["kind"] for f in s["faults"]] == [kind]
    assert s["faults"][0]["detail"]
    return s


def _assert_rig_left_safe(log_dir) -> None:
    """The embedded rig's own log: its last sample shows 0 V applied and the motors disarmed."""
    last = rig_log(log_dir)[-1]
    assert last["v_front"] == 0.0 and last["v_back"] == 0.0
    assert last["armed"] == 0


def test_pitch_soft_limit_stops_with_exit_1(tmp_path, monkeypatch):
    """A controller that pitches the beam hard from t = 3 s: the default soft limit (the rig file's
    32 deg stop less 2) trips before the beam reaches the stop.  (A scenario asking for more pitch
    than the limit is refused before flying: test_config_errors.)"""
    cfg = load_config(write_config(tmp_path), log_dir=str(tmp_path / "l"))
    assert math.degrees(cfg.safety.pitch_limit) == pytest.approx(30.0)
    _fly_with_controller_double(monkeypatch, PitchHardAfter, 1500)
    assert runner.run(cfg) == 1
    s = _assert_safe_stop(tmp_path / "l", "pitch_limit")
    assert 3.0 < s["faults"][0]["t"] < 5.0 and "beyond +-30.0" in s["faults"][0]["detail"]
    assert max(abs(r["pitch"]) for r in rig_log(tmp_path / "l")) < math.radians(31.5)   # never on the stop
    _assert_rig_left_safe(tmp_path / "l")


def test_the_rigs_pitch_limit_flag_stops_the_host(tmp_path, monkeypatch):
    """Soft limit at the stop itself (allowed): the beam reaches the rig's own pitch-limit zone (0.5 deg
    from the stop) first, the rig sets FLAG_PITCH_LIMIT, and the host stops on it (rig_limit).  Fails
    if the rig never sets the flag: then the soft limit at 32 deg, or nothing, would stop the flight."""
    cfg = load_config(write_config(tmp_path, extra="[safety]\npitch_limit_deg = 32.0\n"), log_dir=str(tmp_path / "l"))
    _fly_with_controller_double(monkeypatch, PitchHardAfter, 1500)
    assert runner.run(cfg) == 1
    s = _assert_safe_stop(tmp_path / "l", "rig_limit")
    assert "pitch stop" in s["faults"][0]["detail"]
    rows = rig_log(tmp_path / "l")
    flagged = [r for r in rows if int(r["flags"]) & P.FLAG_PITCH_LIMIT and r["armed"]]
    assert flagged and all(abs(r["pitch"]) >= math.radians(31.5) - 1e-9 for r in flagged)
    t_flag = flagged[0]["t"]
    # the host stopped within a few periods of the rig's first flagged sample (it reads a status a tick)
    assert [r for r in rows if r["t"] >= t_flag and not r["armed"]][0]["t"] - t_flag < 0.025
    _assert_rig_left_safe(tmp_path / "l")


def test_elevation_rate_limit_stops(tmp_path):
    # take-off from the table climbs at tens of deg/s: a 5 deg/s limit must trip
    cfg = write_config(tmp_path, extra="[safety]\nelevation_rate_limit_deg_s = 5.0\n")
    assert _run(cfg, tmp_path / "l") == 1
    _assert_safe_stop(tmp_path / "l", "elevation_rate_limit")
    _assert_rig_left_safe(tmp_path / "l")


def test_a_rate_the_rig_watchdog_cannot_live_with_is_refused(tmp_path, capsys):
    """A 1 ms rig watchdog and a 2 ms host period would trip between any two commands: refused up
    front (exit 2), not flown into a trip.  (The trip itself: test_stalled_host_trips_the_rig_watchdog.)"""
    rig = tmp_path / "rig.toml"
    rig.write_text((write_config.__globals__["RIGS"] / "quanser.toml").read_text()
                   + "\n[firmware]\nwatchdog_ms = 1.0\n")
    cfg = write_config(tmp_path, rig=rig)
    assert _run(cfg, tmp_path / "l") == 2
    assert "watchdog" in capsys.readouterr().err
    assert not (tmp_path / "l" / "summary.json").exists()


class NanAfter(ControllerWrapper):
    """A controller double for the one path no real controller should take: it wraps a real
    controller and returns NaN from tick ``n`` on."""

    def __init__(self, inner, n: int) -> None:
        super().__init__(inner)
        self.n, self.k = n, 0

    def update(self, *a):
        self.k += 1
        vf, vb = self.inner.update(*a)
        return (math.nan, vb) if self.k >= self.n else (vf, vb)


def _fly_with_controller_double(monkeypatch, double, n: int) -> None:
    """Make the runner wrap the configured (real) controller in ``double(controller, n)``."""
    fly_with_double(monkeypatch, lambda ctrl: double(ctrl, n))


def test_nan_command_stops_and_never_reaches_the_rig(tmp_path, monkeypatch):
    cfg = load_config(write_config(tmp_path), log_dir=str(tmp_path / "l"))
    _fly_with_controller_double(monkeypatch, NanAfter, 700)
    assert runner.run(cfg) == 1
    s = _assert_safe_stop(tmp_path / "l", "nonfinite_command")
    assert s["timing"]["ticks"] == 699          # the NaN tick itself sends nothing
    rows = rig_log(tmp_path / "l")
    assert all(math.isfinite(r["cmd_front"]) and math.isfinite(r["v_front"]) for r in rows)
    _assert_rig_left_safe(tmp_path / "l")


def test_voltage_clamp_and_slew_limit_shape_every_command(tmp_path):
    cfg = write_config(tmp_path, extra="[safety]\nv_max = 9.0\nslew_v_per_s = 500.0\n")
    assert _run(cfg, tmp_path / "l") == 0
    _assert_rig_left_safe(tmp_path / "l")
    rows = telemetry(tmp_path / "l")
    s = summary(tmp_path / "l")
    assert max(max(abs(r["v_front"]), abs(r["v_back"])) for r in rows) <= 9.0 + 1e-6
    step = 500.0 / s["rate_hz"]
    for a, b in zip(rows, rows[1:]):
        # telemetry prints 7 significant digits: allow that rounding on top of the slew step
        assert abs(b["v_front"] - a["v_front"]) <= step + 1e-5
        assert abs(b["v_back"] - a["v_back"]) <= step + 1e-5
    assert s["timing"]["supervisor"]["clamped_ticks"] > 0   # take-off asks for more than 9 V


def test_arming_times_out_without_a_rig(tmp_path, can_hub):
    cfg = write_config(tmp_path, extra="[safety]\narm_timeout_s = 0.5\n")
    assert _run(cfg, tmp_path / "l", "--bus", f"can:remote:{can_hub}") == 1
    s = _assert_safe_stop(tmp_path / "l", "arming_timeout")
    assert "no encoder frames" in s["faults"][0]["detail"]
    assert s["timing"]["ticks"] == 0


def _start_rig_on_pty(tmp_path, watchdog_ms: float | None = None) -> tuple[Child, str]:
    args = []
    if watchdog_ms is not None:
        rig_cfg = tmp_path / "rig.toml"
        rig_cfg.write_text((write_config.__globals__["RIGS"] / "quanser.toml").read_text()
                           + f"\n[firmware]\nwatchdog_ms = {watchdog_ms}\n")
        args = ["--config", str(rig_cfg)]
    rig = Child([sys.executable, "-m", "firmware_sim", "--bus", "serial:pty", *args,
                 "--log-dir", str(tmp_path / "rig")])
    line = rig.wait_for_line("serial port", timeout=20)
    rig.wait_for_line("ready", timeout=20)
    return rig, line.split()[-1]


def _start_host(cfg, log_dir, bus) -> Child:
    return Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", bus, "--log-dir", str(log_dir)])


def _wait_flying(log_dir, timeout=20.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        p = log_dir / "telemetry.csv"
        if p.exists() and p.stat().st_size > 0 and len(p.read_text().splitlines()) > 1:
            return
        time.sleep(0.1)
    raise AssertionError("the host never started flying")


#: 50 ticks at 500 Hz: 100 ms without a new sample.  Longer than the default 50 ms so that a loaded machine
#: holding a process off the CPU before the SIGSTOP does not stop the flight first (with the rig still
#: running, to confirm the disarm); shorter than the RigStatus limit (250 ms, the rig sends one every
#: 20 ms), so that the silent rig is seen stale before it is seen silent.
STALE_TICKS = 50


def test_stalled_rig_gives_stale_encoder_fault(tmp_path):
    # the rig's watchdog at 1 s: a host held off the CPU before the SIGSTOP must not trip it first
    rig, port = _start_rig_on_pty(tmp_path, watchdog_ms=1000.0)
    try:
        cfg = write_config(tmp_path, duration=30.0, extra=f"[safety]\nstale_ticks = {STALE_TICKS}\n")
        host = _start_host(cfg, tmp_path / "l", f"serial:{port}")
        _wait_flying(tmp_path / "l")
        time.sleep(1.5)  # telemetry reaches the file every 50 ms; be well inside the flight
        assert host.proc.poll() is None, (summary(tmp_path / "l")["faults"], "the flight had ended before the rig's SIGSTOP")
        rig.proc.send_signal(signal.SIGSTOP)           # the rig freezes: no more encoder frames
        assert host.proc.wait(timeout=20) == 1
        rig.proc.send_signal(signal.SIGCONT)
        s = _assert_safe_stop(tmp_path / "l", "stale_encoder")
    finally:
        rig.proc.send_signal(signal.SIGCONT)
        rig.terminate()
    # The limit is a time (STALE_TICKS at 500 Hz) from the tick that took the last fresh sample,
    # checked once a tick on the loop's clock (heli_hil.safety.check_link): the fault fires on the first tick
    # flown at or past it, and every tick flown before that one was inside it.  The fault's tick logs no
    # telemetry row (it raises before), so the last row is the last tick inside the limit.  How long after
    # the limit that first tick came depends on the machine (periods it missed): not bounded here.
    rows = telemetry(tmp_path / "l")
    t_fresh = next(b["t"] for a, b in zip(rows[::-1][1:], rows[::-1]) if b["sample"] != a["sample"])
    limit, res = STALE_TICKS / s["rate_hz"], 2e-6    # telemetry's t has 1 us resolution
    assert s["faults"][0]["t"] - t_fresh >= limit - res, (s["faults"][0]["t"], t_fresh)
    assert rows[-1]["t"] - t_fresh < limit + res, (rows[-1]["t"], t_fresh)
    assert s["faults"][0]["t"] > rows[-1]["t"]       # ... and it is the next tick flown after the last row
    assert s["rig_confirmed_disarmed"] is False      # a stopped rig cannot say it disarmed: no confirmation
    print(f"rig SIGSTOPped: stale_encoder {(s['faults'][0]['t'] - t_fresh) * 1e3:.1f} ms after the last fresh "
          f"sample (limit {limit * 1e3:.0f} ms)")
    _assert_rig_left_safe(tmp_path / "rig")          # the rig's own log: 0 V and disarmed at its last sample


def test_stalled_host_trips_the_rig_watchdog(tmp_path):
    """Heartbeats and commands come only from a healthy loop: freeze the host and the rig stops the motors."""
    # The rig's watchdog at 250 ms and the host's stale limit as long (125 ticks at 500 Hz; the status and
    # applied-command limits follow it): a loaded machine holding either process off the CPU for 50 ms
    # before the SIGSTOP must not stop the flight first.  The stop is 4x the watchdog.
    rig, port = _start_rig_on_pty(tmp_path, watchdog_ms=250.0)
    try:
        cfg = write_config(tmp_path, duration=30.0, extra="[safety]\nstale_ticks = 125\n")
        host = _start_host(cfg, tmp_path / "l", f"serial:{port}")
        _wait_flying(tmp_path / "l")
        time.sleep(1.5)
        host.proc.send_signal(signal.SIGSTOP)
        _wait_stopped(host, tmp_path / "l")             # from here on the host runs no instruction
        t_stopped = time.monotonic()
        time.sleep(1.0)                                 # 4x the rig's 250 ms watchdog
        t_cont = time.monotonic()
        host.proc.send_signal(signal.SIGCONT)
        assert host.proc.wait(timeout=20) == 1
        s = _assert_safe_stop(tmp_path / "l", "rig_watchdog")
    finally:
        host.proc.send_signal(signal.SIGCONT)
        rig.terminate()
    rs = __import__("json").loads((tmp_path / "rig" / "rig_summary.json").read_text())
    assert rs["counters"]["watchdog_trips"] >= 1
    # The frozen periods are accounted, not bunched.  The host ran nothing in [t_stopped, t_cont] (at
    # least 1 s): its last tick before started at or before t_stopped, its first after at or after t_cont,
    # and a tick starts less than a period after its deadline (later, the loop skips whole periods), so the
    # two deadlines are more than (t_cont - t_stopped) - T apart: more than (t_cont - t_stopped) / T - 2
    # periods lie strictly between them, every one counted missed.  (How much later than t_cont the host
    # came back, and how late the rig read what it sent, are the machine's: not bounded here.)
    import csv
    period = 1.0 / s["rate_hz"]
    assert s["timing"]["missed"] > (t_cont - t_stopped) / period - 2, (s["timing"]["missed"], t_cont - t_stopped)
    # not bunched: every tick flown, the ones after the stop too, started less than a period after its deadline
    with open(tmp_path / "l" / "timing.csv", newline="") as fh:
        late = [float(r["lateness_us"]) for r in csv.DictReader(fh)]
    assert late and max(late) <= period * 1e6 + 0.1, max(late)      # (timing.csv rounds to 0.1 us)
    # and on the rig's clock (CLOCK_MONOTONIC less its clock_t0_monotonic): the longest silence between two
    # commands is the stop's -- the command that ended it was sent after SIGCONT, so received after it
    with open(tmp_path / "rig" / "rig_rx.csv", newline="") as fh:
        cmds = [float(r["t"]) for r in csv.DictReader(fh) if r["frame"] == "MotorCommand"]
    i = max(range(len(cmds) - 1), key=lambda j: cmds[j + 1] - cmds[j])
    t_cont_rig = t_cont - rs["clock_t0_monotonic"]
    assert cmds[i] < t_cont_rig <= cmds[i + 1], (cmds[i], t_cont_rig, cmds[i + 1])
    _assert_rig_left_safe(tmp_path / "rig")


def _wait_stopped(child: Child, log_dir, timeout: float = 10.0) -> None:
    """Until /proc says ``child`` is stopped (state T): a SIGSTOP takes effect when the kernel next looks."""
    pid = child.pid
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        state = process_state(pid)
        if state in ("T", "t"):
            return
        if state in ("Z", "gone") or child.proc.poll() is not None:
            faults = summary(log_dir)["faults"] if (log_dir / "summary.json").exists() else "no summary"
            raise AssertionError(f"the host had ended before its SIGSTOP: {faults}; {child.stderr_text()[-1000:]}")
        time.sleep(0.001)
    raise AssertionError(f"process {pid} not stopped {timeout} s after SIGSTOP")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_signal_stops_cleanly_with_exit_0(tmp_path, sig):
    cfg = write_config(tmp_path, duration=60.0)
    host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--clock", "realtime",
                  "--log-dir", str(tmp_path / "l")])
    _wait_flying(tmp_path / "l")
    time.sleep(0.5)
    host.proc.send_signal(sig)
    assert host.proc.wait(timeout=20) == 0
    s = summary(tmp_path / "l")
    assert s["exit_reason"] == f"stopped by {sig.name}" and s["faults"] == []
    assert 0 < s["timing"]["ticks"] < s["timing"]["expected"]
    rows = telemetry(tmp_path / "l")
    assert len(rows) == s["timing"]["ticks"]           # every tick flown is in the telemetry
    _assert_rig_left_safe(tmp_path / "l")


def test_a_terminal_that_hangs_up_is_a_safe_stop_with_its_summary(tmp_path):
    """What closing an ssh session does: the flight's terminal (a real pty: stdin, stdout, stderr, the status
    line on) goes away, every write to it fails (EIO), and SIGHUP comes.  The flight stops safely all the
    same: exit 0, its summary written, the rig left safe; nothing it prints to the dead terminal stops it."""
    import os
    import pty
    import subprocess
    from tests._procs import REPO, clean_env
    import select
    cfg = write_config(tmp_path, duration=60.0)
    cfg.write_text(cfg.read_text().replace('status_line = "off"', 'status_line = "auto"'))   # on: a terminal
    master, slave = pty.openpty()
    host = subprocess.Popen([sys.executable, "-m", "heli_hil", "run", str(cfg), "--clock", "realtime",
                             "--log-dir", str(tmp_path / "l")], stdin=slave, stdout=slave, stderr=slave,
                            cwd=str(REPO), env=clean_env(), start_new_session=True)
    os.close(slave)
    try:
        _wait_flying(tmp_path / "l")
        end = time.monotonic() + 20.0     # the status line on the terminal (once a second) says it is on
        seen = b""
        while b"late p99" not in seen and time.monotonic() < end:
            if select.select([master], [], [], 0.5)[0]:
                seen += os.read(master, 4096)
        assert b"late p99" in seen, seen[-500:]
        os.close(master)                  # the terminal gone: the slave's writes now fail
        time.sleep(0.3)
        host.send_signal(signal.SIGHUP)
        assert host.wait(timeout=30) == 0
    finally:
        if host.poll() is None:
            host.kill()
    s = summary(tmp_path / "l")
    assert s["exit_reason"] == "stopped by SIGHUP" and s["faults"] == []
    _assert_rig_left_safe(tmp_path / "l")


def test_a_flight_started_under_nohup_flies_on_through_sighup(tmp_path):
    """``nohup`` starts a process with SIGHUP ignored: the user asked that the session's end not stop it, so
    the flight keeps that (it catches SIGINT and SIGTERM only) and flies to its end."""
    import subprocess
    from tests._procs import REPO, clean_env
    cfg = write_config(tmp_path, duration=3.0)
    host = subprocess.Popen([sys.executable, "-m", "heli_hil", "run", str(cfg), "--clock", "realtime",
                             "--log-dir", str(tmp_path / "l")], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            cwd=str(REPO), env=clean_env(), start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))
    try:
        _wait_flying(tmp_path / "l")
        host.send_signal(signal.SIGHUP)
        assert host.wait(timeout=30) == 0, host.stderr.read()
    finally:
        if host.poll() is None:
            host.kill()
    s = summary(tmp_path / "l")
    assert s["exit_reason"] == "duration" and s["timing"]["ticks"] + s["timing"]["missed"] == s["timing"]["expected"]


class PitchHardAfter(NanAfter):
    """A controller double: from tick ``n`` on, front motor hard and back soft, whatever the beam does."""

    def update(self, *a):
        self.k += 1
        vf, vb = self.inner.update(*a)
        return (14.0, 2.0) if self.k >= self.n else (vf, vb)


class RaisesAfter(NanAfter):
    """A controller double with a bug: it raises from tick ``n`` on."""

    def update(self, *a):
        self.k += 1
        if self.k >= self.n:
            raise ZeroDivisionError("a bug in a controller")
        return self.inner.update(*a)


def test_an_unanticipated_error_still_stops_safely_and_writes_the_summary(tmp_path, monkeypatch):
    cfg = load_config(write_config(tmp_path), log_dir=str(tmp_path / "l"))
    _fly_with_controller_double(monkeypatch, RaisesAfter, 500)
    assert runner.run(cfg) == 1
    s = _assert_safe_stop(tmp_path / "l", "internal")
    assert "ZeroDivisionError" in s["faults"][0]["detail"] and s["faults"][0]["phase"] == "flight"
    assert s["rig_confirmed_disarmed"] is True             # the rig said so after the safe stop
    _assert_rig_left_safe(tmp_path / "l")


@pytest.mark.parametrize("frame,fault", [
    ((P.ESTOP, P.encode_estop(7)), "rig_estop"),                        # somebody hit the e-stop
    ((P.ENABLE, P.encode_enable(P.CMD_DISARM, 1)), "second_sender"),    # another node disarmed the rig: an
], ids=["estop", "disarm"])                                            # Enable this host did not send
def test_a_third_party_on_the_bus_stops_the_host(tmp_path, can_hub, frame, fault):
    bus = f"can:remote:{can_hub}"
    # generous rig watchdog, stale and rate limits (as test_runtime_realtime): a loaded machine stalling
    # a process must not turn the fault under test into another one
    rig_cfg = tmp_path / "rig.toml"
    rig_cfg.write_text((write_config.__globals__["RIGS"] / "quanser.toml").read_text()
                       + "\n[firmware]\nwatchdog_ms = 1000.0\n")
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(rig_cfg), "--bus", bus,
                 "--log-dir", str(tmp_path / "rig")])
    rig.wait_for_line("ready", timeout=20)
    try:
        cfg = write_config(tmp_path, duration=30.0, extra="[safety]\nstale_ticks = 500\n"
                           "elevation_rate_limit_deg_s = 1000.0\npitch_rate_limit_deg_s = 2000.0\n"
                           "travel_rate_limit_deg_s = 2000.0\n")
        host = _start_host(cfg, tmp_path / "l", bus)
        _wait_flying(tmp_path / "l")
        with open_transport(bus) as other_node:
            other_node.send(*frame)
        assert host.proc.wait(timeout=20) == 1
        _assert_safe_stop(tmp_path / "l", fault)
    finally:
        rig.terminate()
    rs = __import__("json").loads((tmp_path / "rig" / "rig_summary.json").read_text())
    assert rs["armed"] is False and rs["voltages"] == [0.0, 0.0]
    assert rs["estop_latched"] is (fault == "rig_estop")
    _assert_rig_left_safe(tmp_path / "rig")          # the rig's own log: 0 V and disarmed at its last sample


def test_a_rig_whose_status_falls_silent_stops_the_host(tmp_path):
    """Encoders still arrive, but no RigStatus for 250 ms: the host cannot know the rig is still armed."""
    rig = tmp_path / "rig.toml"
    rig.write_text((write_config.__globals__["RIGS"] / "quanser.toml").read_text()
                   + "\n[firmware]\nstatus_period_ms = 900.0\n")   # status only at 0.9 s intervals (and on change)
    cfg = write_config(tmp_path, rig=rig)
    assert _run(cfg, tmp_path / "l") == 1
    s = _assert_safe_stop(tmp_path / "l", "rig_status_lost")
    assert s["faults"][0]["phase"] == "flight" and s["faults"][0]["t"] < 0.9
    _assert_rig_left_safe(tmp_path / "l")

"""``heli-rig`` as its own process: a real pty (and a real python-can-remote hub) between two processes.

The test process is the host, talking to the rig through ``drivers`` only; the
rig is ``python -m firmware_sim`` in a child.  Every wait is generous and every
assertion is on what happened (frames, counters, flags, the rig's own log),
never on how fast.
"""
from __future__ import annotations

import csv
import json
import signal
import time
from contextlib import contextmanager

import pytest

import _procs
from drivers import protocol as P
from drivers.serial_framing import encode_frame
from drivers.transport import TransportError, open_transport

# watchdog well above any pause of a busy test process, so only the test's own silence trips it
RIG_TOML = '[rig]\nmodel = "full"\n[firmware]\nwatchdog_ms = 250\n'
WAIT = 10.0  # s: generous bound for anything to show up on a noisy machine


class Host:
    """The host end in the test: latest RigStatus and Encoders sample, a MotorCommand sender."""

    def __init__(self, tr) -> None:
        self.tr = tr
        self.status = None
        self.sample = 0
        self.encoders = 0
        self.seq = 0

    def _take(self, f) -> None:
        fid, payload, _ = f
        if fid == P.RIG_STATUS:
            self.status = P.decode_rig_status(payload)
        elif fid == P.ENCODERS:
            self.encoders += 1
            self.sample = P.decode_encoders(payload)[3]

    def send(self, frame_id: int, payload: bytes) -> None:
        self.tr.send(frame_id, payload)

    def command(self, vf: float, vb: float, seq: int | None = None) -> None:
        if seq is None:
            self.seq = (self.seq + 1) & 0xFFFF
            seq = self.seq
        self.tr.send(P.MOTOR_COMMAND, P.encode_motor_command(vf, vb, seq, self.sample))

    def pump(self, seconds: float, volts: tuple[float, float] | None = None) -> None:
        """Read frames for ``seconds``, sending ``volts`` every 10 ms if given."""
        end = time.monotonic() + seconds
        next_send = 0.0
        while (now := time.monotonic()) < end:
            if volts is not None and now >= next_send:
                self.command(*volts)
                next_send = now + 0.010
            f = self.tr.recv(0.002)
            if f is not None:
                self._take(f)

    def wait_status(self, pred, what: str, volts=None, timeout: float = WAIT):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(0.02, volts)
            if self.status is not None and pred(self.status):
                return self.status
        raise AssertionError(f"no RigStatus with {what} within {timeout} s; last {self.status}")


def armed(s):
    return bool(s[0] & P.FLAG_ARMED)


def enable(command: int) -> bytes:
    return P.encode_enable(command, 1)


def start_rig(tmp_path, *args: str, config: str | None = RIG_TOML) -> tuple[_procs.Child, str]:
    argv = ["firmware_sim", "--log-dir", str(tmp_path / "rig"), *args]
    if config is not None:
        cfg = tmp_path / "rig.toml"
        cfg.write_text(config)
        argv += ["--config", str(cfg)]
    child = _procs.spawn_module(*argv)
    return child, argv


@pytest.fixture
def pty_rig(tmp_path):
    """A heli-rig process on a new pty and the host's transport on its slave."""
    child, _ = start_rig(tmp_path, "--bus", "serial:pty")
    try:
        slave = child.wait_for_line("heli-rig: serial port", timeout=30).split()[-1]
        child.wait_for_line("heli-rig: ready", timeout=30)
        tr = open_transport(f"serial:{slave}")
    except BaseException:
        child.terminate()
        raise
    try:
        yield child, Host(tr), tmp_path / "rig"
    finally:
        child.terminate()
        tr.close()


def stop_and_read(child, log_dir):
    """SIGTERM the rig; its exit code, rig_summary.json and rig_log.csv rows."""
    child.send_signal(signal.SIGTERM)
    code = child.wait(timeout=WAIT)
    summary = json.loads((log_dir / "rig_summary.json").read_text())
    with open(log_dir / "rig_log.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return code, summary, rows


def test_pty_rig_zero_volts_until_armed_then_applies_clamps_and_watchdog_trips(pty_rig):
    child, host, log_dir = pty_rig
    s = host.wait_status(lambda s: True, "anything")
    assert not armed(s) and s[1] == P.FAULT_NONE
    host.pump(0.2, volts=(10.0, 10.0))  # disarmed: must stay at 0 V
    host.send(P.ENABLE, enable(P.CMD_ARM))
    host.wait_status(armed, "armed")
    s = host.wait_status(lambda s: s[0] & P.FLAG_CLAMPED, "FLAG_CLAMPED", volts=(30.0, 5.0))
    assert armed(s) and 0 < s[2] <= host.seq  # applied_seq is one we sent
    host.pump(0.3, volts=(30.0, 5.0))
    # stop sending: the watchdog trips, motors to 0 V
    s = host.wait_status(lambda s: s[0] & P.FLAG_WATCHDOG, "FLAG_WATCHDOG")
    assert not armed(s) and s[1] == P.FAULT_WATCHDOG and not s[0] & P.FLAG_CLAMPED
    # re-arm refused until reset
    host.send(P.ENABLE, enable(P.CMD_ARM))
    host.pump(0.3)
    assert not armed(host.status) and host.status[0] & P.FLAG_WATCHDOG
    host.send(P.ENABLE, enable(P.CMD_RESET))
    host.wait_status(lambda s: not s[0] & P.FLAG_WATCHDOG and s[1] == P.FAULT_NONE, "watchdog reset")
    host.send(P.ENABLE, enable(P.CMD_ARM))
    host.wait_status(armed, "armed after reset", volts=(8.0, 8.0))

    code, summary, rows = stop_and_read(child, log_dir)
    assert code == 0
    c = summary["counters"]
    assert c["ignored_disarmed"] >= 1 and c["arm_refused"] == 1 and c["watchdog_trips"] == 1
    assert c["clamped"] >= 1 and c["applied"] >= 1
    disarmed = [r for r in rows if r["armed"] == "0"]
    assert any(float(r["cmd_front"]) == 10.0 for r in disarmed)  # the host asked for 10 V while disarmed ...
    assert all(float(r["v_front"]) == 0.0 and float(r["v_back"]) == 0.0 for r in disarmed)  # ... got 0 V
    # the rows' cmd is the last command received, kept across a disarm: the 30 V ones are those armed before
    # the watchdog's trip (after the reset and re-arm, the rows say 30 V received until the first 8 V lands)
    trip = next(i for i, r in enumerate(rows) if int(r["flags"]) & P.FLAG_WATCHDOG)
    clamped = [r for r in rows[:trip] if r["armed"] == "1" and float(r["cmd_front"]) == 30.0]
    assert clamped and all(float(r["v_front"]) == 24.0 and float(r["v_back"]) == 5.0 for r in clamped)


def test_pty_rig_estop_latched_replayed_and_rejected_counted(pty_rig):
    child, host, log_dir = pty_rig
    host.send(P.ENABLE, enable(P.CMD_ARM))
    host.wait_status(armed, "armed", volts=(8.0, 8.0))
    host.send(P.ESTOP, P.encode_estop(1))
    s = host.wait_status(lambda s: s[0] & P.FLAG_ESTOP, "FLAG_ESTOP")
    assert not armed(s) and s[1] == P.FAULT_ESTOP
    host.send(P.ENABLE, enable(P.CMD_ARM))
    host.pump(0.5, volts=(8.0, 8.0))
    assert host.status[0] & P.FLAG_ESTOP and not armed(host.status)  # latched: arm refused
    host.send(P.ENABLE, enable(P.CMD_RESET))
    host.send(P.ENABLE, enable(P.CMD_ARM))
    host.wait_status(lambda s: armed(s) and not s[0] & P.FLAG_ESTOP, "armed after reset", volts=(8.0, 8.0))

    s0 = (host.seq + 10) & 0xFFFF
    host.command(8.0, 8.0, seq=s0)       # 10 ahead (frames lost, say): inside the window, applied
    for seq in (s0 - 10, s0 - 1):        # behind: dropped
        host.command(9.0, 9.0, seq=seq & 0xFFFF)
    host.command(8.0, 8.0, seq=s0)       # the applied frame again, byte for byte: dropped
    host.seq = s0
    host.wait_status(lambda s: s[5] == 3, "replayed == 3", volts=(8.0, 8.0))

    port = host.tr.port
    port.write(b"\x13\x37garbage\xff\x00")           # not a frame: bad COBS/CRC
    port.write(b"\x05\x00\x00\x00\x00")              # too short for a frame
    port.write(encode_frame(0x123, b"12345678"))     # well framed, unknown id
    host.send(P.ENABLE, P.encode_enable(P.CMD_ARM, 2, key=0x5A))  # wrong key
    host.send(P.ESTOP, bytes((0x42, 0)))             # wrong magic
    s = host.wait_status(lambda s: s[4] == 5, "rejected == 5", volts=(8.0, 8.0))
    assert armed(s) and not s[0] & P.FLAG_ESTOP  # none of them did anything

    code, summary, _ = stop_and_read(child, log_dir)
    assert code == 0
    c = summary["counters"]
    assert c["replayed"] == 3 and c["rejected"] == 5 and c["estops"] == 1 and c["arm_refused"] == 1
    assert c["behind"] == 2 and c["duplicates"] == 1 and c["second_senders"] == 0


def _applied_runs(rows, volts):
    """Runs of consecutive rig samples (rig_log.csv rows) applying exactly ``volts``."""
    runs, n = [], 0
    for r in rows:
        if (float(r["v_front"]), float(r["v_back"])) == volts:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    return runs + ([n] if n else [])


def test_pty_rig_one_rogue_frame_30000_ahead_is_not_applied(pty_rig):
    child, host, log_dir = pty_rig
    host.send(P.ENABLE, enable(P.CMD_ARM))
    host.wait_status(armed, "armed", volts=(-2.0, -2.0))
    host.pump(0.3, volts=(-2.0, -2.0))
    host.command(15.0, 15.0, seq=(host.seq + 30000) & 0xFFFF)   # one rogue frame; host.seq stays
    host.pump(0.5, volts=(-2.0, -2.5))                          # the host's commands go on being applied
    s = host.wait_status(lambda s: s[2] == host.seq, "applied_seq == the host's last", volts=(-2.0, -2.5))
    assert armed(s) and not s[0] & P.FLAG_SECOND_SENDER and s[5] == 1
    code, summary, rows = stop_and_read(child, log_dir)
    c = summary["counters"]
    assert c["out_of_window"] == 1 and c["second_senders"] == 0 and c["watchdog_trips"] == 0
    assert not any(float(r["v_front"]) == 15.0 for r in rows)   # never applied, not for one sample
    assert _applied_runs(rows, (-2.0, -2.5))                    # the host's commands after it were


def test_pty_rig_idle_heartbeats_do_not_feed_the_watchdog(pty_rig):
    """Armed at 15 V, then every command dropped (out of the window) and idle heartbeats advancing
    every 20 ms: the watchdog (250 ms here) trips, and the rig's log shows 0 V from then on."""
    child, host, log_dir = pty_rig
    host.send(P.ENABLE, enable(P.CMD_ARM))
    host.wait_status(armed, "armed", volts=(15.0, 15.0))
    host.pump(0.2, volts=(15.0, 15.0))
    last_applied = host.seq
    # idle heartbeats and dropped commands until the rig says its watchdog tripped (and at least ten of
    # each went out): waited for, not a second slept and hoped long enough
    counter, end = 0, time.monotonic() + WAIT
    while counter < 10 or not (host.status[0] & P.FLAG_WATCHDOG):
        assert time.monotonic() < end, f"no watchdog trip within {WAIT} s; last {host.status}"
        counter += 1
        host.send(P.HOST_HEARTBEAT, P.encode_host_heartbeat(counter, P.HOST_IDLE))
        host.command(-5.0, -5.0, seq=(last_applied + 1000 + counter) & 0xFFFF)
        host.pump(0.02)
    assert host.status[0] & P.FLAG_WATCHDOG and not armed(host.status) and host.status[2] == last_applied
    code, summary, rows = stop_and_read(child, log_dir)
    c = summary["counters"]
    assert c["watchdog_trips"] == 1 and c["heartbeat_feeds"] == 0 and c["out_of_window"] >= 10
    runs = _applied_runs(rows, (15.0, 15.0))
    assert len(runs) == 1 and rows[-1]["v_front"] == "0.000"
    # The 15 V lasted until the watchdog: the first sample at or past 250 ms after the last command that
    # fed it (the last one applied: idle heartbeats feed nothing), on the rig's clock -- not "the host's
    # 0.2 s and the watchdog and a bit" of wall time.
    with open(log_dir / "rig_rx.csv", newline="") as fh:
        t_feed = max(float(r["t"]) for r in csv.DictReader(fh) if r["frame"] == "MotorCommand"
                     and r["verdict"] == "applied")
    T, W = 1.0 / summary["firmware"]["sample_rate_hz"], 0.250
    i = max(j for j, r in enumerate(rows) if (float(r["v_front"]), float(r["v_back"])) == (15.0, 15.0))
    t_last, t_trip = float(rows[i]["t"]), float(rows[i + 1]["t"])
    assert rows[i + 1]["armed"] == "0" and float(rows[i + 1]["v_front"]) == 0.0, rows[i + 1]
    assert t_last < t_feed + W <= t_trip + 1e-6 and t_trip < t_feed + W + T + 1e-6, (t_feed, t_last, t_trip)


def test_pty_rig_arm_starts_a_fresh_sequence_window(pty_rig):
    child, host, log_dir = pty_rig
    host.send(P.ENABLE, enable(P.CMD_ARM))
    host.wait_status(armed, "armed", volts=(5.0, 5.0))
    host.seq = (host.seq + 20000) & 0xFFFF          # a new host, say, with a counter of its own
    host.pump(0.2, volts=(6.0, 6.0))
    s = host.wait_status(lambda s: True, "anything")
    assert s[2] != host.seq                          # out of the window: not applied
    host.send(P.ENABLE, enable(P.CMD_ARM))           # armed already: the arm still starts a fresh window
    s = host.wait_status(lambda s: s[2] == host.seq, "the new counter applied", volts=(6.0, 6.0))
    assert armed(s) and not s[0] & P.FLAG_SECOND_SENDER
    code, summary, rows = stop_and_read(child, log_dir)
    assert _applied_runs(rows, (6.0, 6.0))


@contextmanager
def armed_at_7v(child):
    """A host on the rig process's pty, the rig armed by it and flying its 7 V."""
    slave = child.wait_for_line("heli-rig: serial port", timeout=30).split()[-1]
    child.wait_for_line("heli-rig: ready", timeout=30)
    with open_transport(f"serial:{slave}") as tr:
        host = Host(tr)
        host.send(P.ENABLE, enable(P.CMD_ARM))
        host.wait_status(armed, "armed", volts=(7.0, 7.0))
        yield host


def until_disarmed(host, **kw) -> None:
    """Read what the rig sends on its way out, up to its disarmed status or the hang-up of its end."""
    try:
        host.wait_status(lambda s: not armed(s), "disarmed", **kw)
    except TransportError:
        pass


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_signal_stops_rig_with_zero_volts_exit_0_and_summary(tmp_path, sig):
    child, _ = start_rig(tmp_path, "--bus", "serial:pty", config=None)  # the default rig
    try:
        with armed_at_7v(child) as host:
            child.send_signal(sig)
            until_disarmed(host)
            assert child.wait(timeout=WAIT) == 0
            assert not armed(host.status)  # the rig said so on its way out
    finally:
        child.terminate()
    summary = json.loads((tmp_path / "rig" / "rig_summary.json").read_text())
    assert summary["exit_reason"] == signal.Signals(sig).name
    assert summary["voltages"] == [0.0, 0.0] and summary["armed"] is False
    assert summary["model"] == "full" and summary["counters"]["applied"] >= 1


def test_a_log_that_cannot_be_written_is_a_safe_stop_not_a_traceback(tmp_path):
    """rig_log.csv on a full file system (a link to /dev/full: the kernel's ENOSPC, no root needed), while the
    rig flies a host's 7 V: the rig stops on it as a fault (exit 1, one line naming it), motors to 0 V; its
    summary, which cannot be written there either, goes to the temp directory, said on stderr."""
    import os
    log_dir, tmp = tmp_path / "rig", tmp_path / "tmp"
    log_dir.mkdir()
    tmp.mkdir()
    os.symlink("/dev/full", log_dir / "rig_log.csv")
    os.symlink("/dev/full", log_dir / "rig_summary.json.tmp")
    child = _procs.spawn_module("firmware_sim", "--log-dir", str(log_dir), "--bus", "serial:pty",
                                env={"TMPDIR": str(tmp)})
    try:
        with armed_at_7v(child) as host:
            until_disarmed(host, volts=(7.0, 7.0), timeout=60)   # its 128 kB log buffer fills in seconds at 1 kHz
            assert child.wait(timeout=WAIT) == 1
    finally:
        child.terminate()
    end = time.monotonic() + WAIT
    while child.stderr_text().count("\n") < 2 and time.monotonic() < end:
        time.sleep(0.02)
    err = child.stderr_text()
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith(("heli-rig: log", "heli-rig: rig_summary"))]
    assert lines[0] == f"heli-rig: log: cannot write: {log_dir}: No space left on device: motors to 0 V", err
    alt = list(tmp.glob("heli-rig-summary-rig-*.json"))
    assert len(alt) == 1 and lines[1:] == [f"heli-rig: rig_summary.json: cannot be written in {log_dir}: "
                                           f"written to {alt[0]} instead"], err
    assert not (log_dir / "rig_summary.json").exists() and not (log_dir / "rig_summary.json.tmp").exists()
    summary = json.loads(alt[0].read_text())
    assert summary["exit_reason"] == f"log failure: {log_dir}: No space left on device"
    assert summary["log_failed"] == f"{log_dir}: No space left on device"
    assert summary["voltages"] == [0.0, 0.0] and summary["armed"] is False and summary["counters"]["applied"] >= 1


def test_rig_process_on_python_can_remote_hub(tmp_path, can_hub):
    child, _ = start_rig(tmp_path, "--bus", can_hub.spec)
    try:
        child.wait_for_line("heli-rig: ready", timeout=30)
        with open_transport(can_hub.spec) as tr:
            host = Host(tr)
            host.send(P.ENABLE, enable(P.CMD_ARM))
            host.wait_status(armed, "armed", volts=(30.0, 30.0))
            s = host.wait_status(lambda s: s[0] & P.FLAG_CLAMPED, "FLAG_CLAMPED", volts=(30.0, 30.0))
            assert s[1] == P.FAULT_NONE and host.encoders > 0
            code, summary, rows = stop_and_read(child, tmp_path / "rig")
    finally:
        child.terminate()
    assert code == 0
    assert summary["bus"] == can_hub.spec and summary["counters"]["applied"] >= 1
    assert any(float(r["v_front"]) == 24.0 for r in rows)  # 30 V asked, 24 V applied


def test_rig_process_as_slcan_adapter_on_a_pty(tmp_path):
    """--slcan: the host's python-can ``slcan`` interface drives the rig through the pty."""
    child, _ = start_rig(tmp_path, "--bus", "serial:pty", "--slcan")
    try:
        slave = child.wait_for_line("heli-rig: serial port", timeout=30).split()[-1]
        child.wait_for_line("heli-rig: ready", timeout=30)
        with open_transport(f"can:slcan:{slave}") as tr:
            host = Host(tr)
            host.send(P.ENABLE, enable(P.CMD_ARM))
            s = host.wait_status(armed, "armed", volts=(8.0, 8.0))
            assert s[1] == P.FAULT_NONE and host.encoders > 0
            code, summary, _ = stop_and_read(child, tmp_path / "rig")
    finally:
        child.terminate()
    assert code == 0 and summary["counters"]["applied"] >= 1 and summary["counters"]["arms"] == 1


@pytest.mark.parametrize("args, config, code, says", [
    (["--bus", "serial:pty"], "[firmware]\nwatchdog_ms = -3\n", 2, "watchdog_ms"),
    (["--bus", "serial:pty"], "[rig]\nkf = \"x\"\n", 2, "kf"),
    (["--bus", "serial:pty"], "not toml [", 2, "TOML"),
    ([], RIG_TOML, 2, "--bus"),
    (["--bus", "sim"], RIG_TOML, 2, "sim"),
    (["--bus", "bogus:x"], RIG_TOML, 2, "bogus"),
    (["--bus", "serial:pty", "--duration", "soon"], RIG_TOML, 2, "--duration"),
    (["--bus", "serial:/dev/no-such-tty"], RIG_TOML, 1, "heli-rig: serial:/dev/no-such-tty: cannot open"),
    (["--bus", "serial:pty@99999999999999999999"], RIG_TOML, 2, "out of range"),
    (["--bus", "serial:pty"], "", 2, "empty rig file"),
    (["--bus", "can:virtual:x", "--slcan"], RIG_TOML, 2, "--slcan"),
    (["--bus", "serial:pty", "--scenario", "no-such-scenario"], RIG_TOML, 2, "heli-rig: --scenario: no such"),
    (["--bus", "serial:pty", "--scenario", "/"], RIG_TOML, 2, "heli-rig: --scenario: '/' is a directory"),
])
def test_bad_usage_or_config_one_line_no_traceback(tmp_path, args, config, code, says):
    child, _ = start_rig(tmp_path, *args, config=config)
    assert child.wait(timeout=30) == code
    end = time.monotonic() + WAIT
    while not child.stderr_text().endswith("\n") and time.monotonic() < end:
        time.sleep(0.02)  # the stderr pump thread reads to EOF after the exit
    err = child.stderr_text().strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1 and says in err, err


def test_heli_rig_scenario_injects_the_scenarios_disturbances_from_each_arming(tmp_path):
    """heli-rig --scenario FILE injects the scenario's [[scenario.disturbances]] on the rig's clock from its
    arming; the host, told so (--disturbances-on rig), flies the scenario against it: the elevation push at
    t = 3 s shows in the host's telemetry, and only there."""
    sc = tmp_path / "push.toml"
    sc.write_text('[scenario]\nname = "push"\nduration_s = 4.5\ntravel_from_s = 1e9\n'
                  '[[scenario.elevation]]\nkind = "step"\nvalue = 0.0\n'
                  '[[scenario.disturbances]]\naxis = "elevation"\nkind = "pulse"\nstart = 3.0\n'
                  'duration = 0.5\namplitude = -3.0\n')
    child, _ = start_rig(tmp_path, "--bus", "serial:pty", "--scenario", str(sc), config=RIG_TOML.replace(
        "watchdog_ms = 250", "watchdog_ms = 1000"))
    try:
        slave = child.wait_for_line("heli-rig: serial port", timeout=30).split()[-1]
        child.wait_for_line("heli-rig: ready", timeout=30)
        run = tmp_path / "run.toml"
        run.write_text(f'[controller]\nname = "adrc"\n[scenario]\nfile = "{sc}"\n[loop]\nstatus_line = "off"\n'
                       '[safety]\nstale_ticks = 250\n')
        host = _procs.spawn_module("heli_hil", "run", str(run), "--bus", f"serial:{slave}", "--disturbances-on", "rig",
                                   "--log-dir", str(tmp_path / "host"))
        assert host.wait(timeout=60) == 0, host.stderr_text()[-2000:]
        code, summary, _ = stop_and_read(child, tmp_path / "rig")
    finally:
        child.terminate()
    assert summary["injection_clock"] == "arm" and summary["injection"]["disturbances"][0]["start"] == 3.0
    s = json.loads((tmp_path / "host" / "summary.json").read_text())
    assert s["injection"]["injected_by"].startswith("the rig process")
    # the same scenario on the embedded rig (lockstep), which injects it itself: the push lands at the same
    # flight time within a few periods (the embedded rig's clock starts with the host's arming, heli-rig's
    # injection clock at its arm: both a few ms before the flight's t = 0)
    sim = _procs.spawn_module("heli_hil", "run", str(run), "--log-dir", str(tmp_path / "sim"))
    assert sim.wait(timeout=60) == 0, sim.stderr_text()[-2000:]

    def onset(log_dir):
        with open(log_dir / "telemetry.csv", newline="") as fh:
            rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
        err = lambda a, b: max(abs(r["ref_elevation"] - r["elevation"]) for r in rows if a <= r["t"] < b)  # noqa: E731
        before, during = err(2.4, 2.99), err(3.0, 3.6)
        assert during > 3 * before and during > 0.005, (before, during)
        return next(r["t"] for r in rows if r["t"] >= 2.9 and abs(r["ref_elevation"] - r["elevation"]) > 2 * before)
    t_rig, t_sim = onset(tmp_path / "host"), onset(tmp_path / "sim")
    assert 3.0 <= t_rig < 3.5 and abs(t_rig - t_sim) <= 0.03, (t_rig, t_sim)
    print(f"heli-rig --scenario: the push seen at t = {t_rig:.3f} s against heli-rig, {t_sim:.3f} s on the embedded rig")

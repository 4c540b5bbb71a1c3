"""The fault suite (issue 10): real processes, real signals, real file systems; each fault a test.

heli-rig in its own process on a pty (or a python-can-remote hub), heli-hil flying against it, and
the fault done to them from outside: a SIGKILL, a relay process between them that drops frames
and injects garbage (heli_hil.bench.relay, whose own log is the independent count), a megabyte of
random bytes into the rig's pty, a hub restarted, a log file system that fills up.  Every case
checks the rig's own log where the rig lives through it: its last sample at 0 V and disarmed.

As the other second-process safety tests, the rig gets a watchdog longer than the default (the
case under test says which) and the host a 0.5 s stale limit and wide rate limits: a loaded 2-core
machine stalling a process must not turn the fault under test into another one.  The figures the
defaults give are the benchmark's (heli_hil/bench/faults.py) and docs/safety.md's.
"""
from __future__ import annotations

import csv
import json
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest

from drivers import protocol as P
from heli_hil.bench.faults import kill_trials
from heli_hil.runner import LOSS_WARN_PCT
from tests._cores import core_line
from tests._procs import Child
from tests._runs import RIGS, rig_log, summary, telemetry, write_config
from tests.conftest import start_can_hub

HOST_EXTRA = ("[safety]\nstale_ticks = 250\nelevation_rate_limit_deg_s = 1000.0\n"
              "pitch_rate_limit_deg_s = 2000.0\ntravel_rate_limit_deg_s = 2000.0\n")
STALE_S = 0.5   # 250 periods at 500 Hz


def _rig(tmp_path, bus: str = "serial:pty", watchdog_ms: float = 1000.0) -> tuple[Child, str | None]:
    cfg = tmp_path / "rig.toml"
    cfg.write_text((RIGS / "quanser.toml").read_text() + f"\n[firmware]\n{core_line()}watchdog_ms = {watchdog_ms}\n")
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(cfg), "--bus", bus,
                 "--log-dir", str(tmp_path / "rig")])
    port = rig.wait_for_line("serial port", timeout=20).split()[-1] if bus == "serial:pty" else None
    rig.wait_for_line("ready", timeout=20)
    return rig, port


def _relay(tmp_path, rig_port: str, *args: str) -> tuple[Child, str]:
    relay = Child([sys.executable, "-m", "heli_hil.bench.relay", "--rig", rig_port, "--log-dir",
                   str(tmp_path / "relay"), *args])
    port = relay.wait_for_line("serial port", timeout=20).split()[-1]
    relay.wait_for_line("ready", timeout=20)
    return relay, port


def _host(tmp_path, bus: str, duration: float, extra: str = HOST_EXTRA, env: dict | None = None,
          log_dir=None) -> Child:
    cfg = write_config(tmp_path, duration=duration, extra=extra)
    cfg.write_text(cfg.read_text().replace('status_line = "off"', 'status_line = "on"'))
    # stderr to a file: the status line ends its rows with a carriage return, not a newline
    host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", bus, "--log-dir",
                  str(log_dir or tmp_path / "l")], env=env, stderr_path=str(tmp_path / "host.err"))
    host.err_path = tmp_path / "host.err"
    return host


def _err(host: Child) -> str:
    return host.err_path.read_bytes().decode(errors="replace")   # not read_text: it turns \r into \n


def _flying(host: Child, timeout: float = 20.0) -> None:
    """The host's status line printed its first row: the first flight tick has run."""
    end = time.monotonic() + timeout
    while "\rt " not in _err(host):
        assert time.monotonic() < end and host.proc.poll() is None, _err(host)[-2000:]
        time.sleep(0.02)


def _wait_rig_flag(rig_dir, flag: int, timeout: float = 30.0) -> None:
    """Until a sample row of the rig's log (flushed every 1000 samples) carries ``flag``: waits on the
    event, not on how long the rig process takes to get there."""
    end = time.monotonic() + timeout
    while True:
        lines = (rig_dir / "rig_log.csv").read_text().splitlines()[1:-1]   # the last may be partial
        if any(int(line.split(",")[7]) & flag for line in lines):
            return
        assert time.monotonic() < end, f"no rig sample with flag {flag:#x} in {timeout} s"
        time.sleep(0.05)


def _rows(path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _assert_rig_log_ends_safe(rig_dir) -> None:
    last = rig_log(rig_dir)[-1]
    assert last["v_front"] == 0.0 and last["v_back"] == 0.0 and last["armed"] == 0, last
    rs = json.loads((rig_dir / "rig_summary.json").read_text())
    assert rs["armed"] is False and rs["voltages"] == [0.0, 0.0]


def _last_fresh_sample_t(log_dir) -> float:
    """Flight time of the last tick that took a new encoder sample (the host's own telemetry)."""
    rows = telemetry(log_dir)
    return next(b["t"] for a, b in zip(rows[::-1][1:], rows[::-1]) if b["sample"] != a["sample"])


# --- the host SIGKILLed ------------------------------------------------------------------------------

@pytest.mark.usefixtures("firmware_core")   # the rig's side: on both firmware cores (tests/conftest.py)
def test_host_sigkilled_rig_at_zero_volts_within_its_watchdog_plus_one_period(tmp_path):
    """Three hosts, one after the other, each SIGKILLed mid-flight; the rig (its default 50 ms watchdog)
    at 0 V within the watchdog plus one period of the last frame it read (from the kill, one more: that
    frame may wait in the pty for the rig's next read; more if the rig process itself is held off the CPU).  Each later host found the trip the last one
    left and reset it once.  100 trials: heli-hil bench (faults)."""
    r = kill_trials(3, tmp_path / "k", seed=2)
    for t in r["trials"]:
        assert "error" not in t, t
        assert t["fault"] == "watchdog" and t["volts_at_trip"] == (0.0, 0.0), t
        assert r["watchdog_s"] - 1e-9 <= t["feed_to_0V_s"] <= r["feed_bound_s"] + 1e-9, t
        # from the kill (the test's wall clock): after it, how long after is how soon the rig process got
        # the CPU to read the last frame, a figure of the machine: heli-hil bench (faults) measures it
        assert t["kill_to_0V_s"] > 0.0, t
    c = r["rig_counters"]
    assert c["arms"] >= 3 and c["watchdog_trips"] >= 3
    if r["retried"] == 0:
        assert c["resets"] == 2 and c["arms"] == 3 and c["watchdog_trips"] == 3
    assert r["rig_final"] == {"armed": False, "voltages": [0.0, 0.0]}
    last = r["last_sample"]
    assert last["armed"] == "0" and float(last["v_front"]) == 0.0 and float(last["v_back"]) == 0.0


# --- the rig killed, the line gone, the hub restarted ---------------------------------------------------

def test_rig_sigkilled_on_the_hub_host_stops_within_its_stale_limit(tmp_path, can_hub):
    """No rig: no more encoder frames and no more RigStatus.  The host stops at its configured limit after
    the last fresh sample (stale_encoder; or rig_status_lost, whose limit follows the stale one here, when
    the last status came a few ms before the last sample), gets no confirmation (False), exit 1.  (The rig's
    own log died with it: a killed rig process is a rig without power.)"""
    rig, _ = _rig(tmp_path, can_hub.spec)
    try:
        host = _host(tmp_path, can_hub.spec, 30.0)
        _flying(host)
        time.sleep(0.5)
        t_kill = time.monotonic()
        rig.proc.kill()
        assert host.wait(timeout=20) == 1
        t_exit = time.monotonic()
    finally:
        rig.terminate()
    s = summary(tmp_path / "l")
    assert [f["kind"] for f in s["faults"]] in (["stale_encoder"], ["rig_status_lost"]), s["faults"]
    t_fresh = _last_fresh_sample_t(tmp_path / "l")
    t_fault = s["faults"][0]["t"]
    after = t_fault - t_fresh
    if s["faults"][0]["kind"] == "stale_encoder":
        assert after >= STALE_S - 0.002, after    # measured from the tick that took the last sample
    else:
        # measured from the tick that took the last RigStatus, which telemetry does not log: a status every
        # 20 ms, but a hub delivering a burst after a stall spreads it over the host's bounded reads, so the
        # last status can be taken well before the last sample (seen: 34 ms).  The silence the fault names
        # is the supervisor's own figure: past the limit, which follows the stale one here
        silent_ms, limit_ms = map(int, re.search(r"for (\d+) ms \(limit (\d+) ms\)", s["faults"][0]["detail"]).groups())
        assert limit_ms == round(STALE_S * 1e3) and silent_ms >= limit_ms, s["faults"][0]
        assert after > 0.0, after
    # not later than the first tick the loop ran past the limit: every tick it ran before the fault's was
    # inside it (how many periods the loop lost meanwhile is the machine's business, not the limit's)
    before = [r["t"] for r in telemetry(tmp_path / "l") if r["t"] < t_fault - 1e-9]
    # (telemetry.csv's t is rounded to 1 us: a tick 0.4999996 s after the fresh one, inside the limit, reads 0.5)
    assert before and before[-1] - t_fresh < STALE_S + 1e-6, (before[-1], t_fresh)
    assert s["rig_confirmed_disarmed"] is False
    print(f"rig SIGKILLed on the hub: {s['faults'][0]['kind']} {after * 1e3:.1f} ms after the last fresh sample "
          f"(limit {STALE_S * 1e3:.0f} ms); host exited {t_exit - t_kill:.2f} s after the kill")


def test_the_pty_closed_under_the_host(tmp_path):
    """The host's line goes away (the relay between host and rig SIGKILLed: its pty closes under the host):
    a transport fault naming the hang-up, exit 1, no hang, no link for the safe stop (None).  The rig,
    left alone, trips its watchdog (the suite's 1 s: a shorter one could trip on a stall before the kill)
    and its own log shows 0 V from then on."""
    rig, rig_port = _rig(tmp_path)
    try:
        relay, port = _relay(tmp_path, rig_port)
        host = _host(tmp_path, f"serial:{port}", 30.0)
        _flying(host)
        time.sleep(0.5)
        t_kill = time.monotonic()
        relay.proc.kill()
        assert host.wait(timeout=20) == 1
        t_exit = time.monotonic()
        _wait_rig_flag(tmp_path / "rig", P.FLAG_WATCHDOG)   # the rig's watchdog trips on its own meanwhile
    finally:
        rig.terminate()
    s = summary(tmp_path / "l")
    assert [f["kind"] for f in s["faults"]] == ["transport"] and "hung up" in s["faults"][0]["detail"]
    assert s["rig_confirmed_disarmed"] is None and "Traceback" not in _err(host)
    rs = json.loads((tmp_path / "rig" / "rig_summary.json").read_text())
    assert rs["counters"]["watchdog_trips"] == 1 and rs["counters"]["disarms"] == 0
    rows = rig_log(tmp_path / "rig")
    trip = next(i for i, r in enumerate(rows) if int(r["flags"]) & P.FLAG_WATCHDOG)
    assert all(r["v_front"] == 0.0 and r["v_back"] == 0.0 and not r["armed"] for r in rows[trip:])
    fed = max(float(r["t"]) for r in _rows(tmp_path / "rig" / "rig_rx.csv") if r["verdict"] in ("applied", "heartbeat_fed"))
    assert 1.000 - 1e-6 <= rows[trip]["t"] - fed <= 1.001 + 1e-6
    print(f"pty closed under the host: host exited {t_exit - t_kill:.2f} s after the relay's kill ({s['faults'][0]['detail']}); "
          f"the rig tripped {(rows[trip]['t'] - fed) * 1e3:.1f} ms after the last frame that fed its watchdog")
    _assert_rig_log_ends_safe(tmp_path / "rig")


def test_the_can_hub_restarted_mid_flight(tmp_path, can_hub):
    """The hub dies and a new one comes up on the same port: the host's link is gone for good (a client
    does not reconnect), so a transport fault with a clear message, exit 1, within seconds; the rig
    stops its motors and exits 1 on its own (its log ends at 0 V, disarmed)."""
    rig, _ = _rig(tmp_path, can_hub.spec)
    new_hub = None
    try:
        host = _host(tmp_path, can_hub.spec, 30.0)
        _flying(host)
        time.sleep(0.5)
        t_kill = time.monotonic()
        can_hub.child.proc.kill()
        can_hub.child.proc.wait(timeout=10)
        new_hub = start_can_hub(tmp_path, port=can_hub.port, channel=can_hub.channel)
        assert host.wait(timeout=20) == 1
        t_host = time.monotonic() - t_kill
        assert rig.wait(timeout=20) == 1
    finally:
        rig.terminate()
        if new_hub is not None:
            new_hub.child.terminate()
    s = summary(tmp_path / "l")
    assert [f["kind"] for f in s["faults"]] == ["transport"], s["faults"]
    assert can_hub.spec.split(":", 1)[1] in s["faults"][0]["detail"] and "failed" in s["faults"][0]["detail"]
    assert s["rig_confirmed_disarmed"] is None
    assert "Traceback" not in _err(host) and "Traceback" not in rig.stderr_text()
    rs = json.loads((tmp_path / "rig" / "rig_summary.json").read_text())
    assert rs["exit_reason"].startswith("transport failure")
    print(f"hub restarted: host exited {t_host:.2f} s after the hub's kill: {s['faults'][0]['detail']}")
    _assert_rig_log_ends_safe(tmp_path / "rig")


# --- frame loss and garbage between host and rig ---------------------------------------------------------

def _relay_log(tmp_path) -> tuple[list[dict], dict]:
    rows = _rows(tmp_path / "relay" / "relay_log.csv")
    return rows, json.loads((tmp_path / "relay" / "relay_summary.json").read_text())


@pytest.mark.usefixtures("firmware_core")
@pytest.mark.parametrize("loss", [0.01, 0.05, 0.20, 0.50])
def test_frame_loss_and_garbage_through_a_relay_are_counted_exactly(tmp_path, loss):
    """The relay drops each frame both ways with probability ``loss`` and writes 50 garbage chunks a
    second each way.  The flight completes at every rate up to 50 %, and every counter equals the
    relay's own count: the host's missed samples the Encoders it dropped in the host's span, its
    rejected frames the garbage it sent the host; the rig's rejected frames the garbage sent the rig,
    its received commands the ones the relay forwarded.  Past LOSS_WARN_PCT the host warns."""
    rig, rig_port = _rig(tmp_path)
    try:
        relay, port = _relay(tmp_path, rig_port, "--loss", str(loss), "--garbage", "50", "--seed", "7")
        host = _host(tmp_path, f"serial:{port}", 2.5)
        assert host.wait(timeout=60) == 0, _err(host)[-2000:]
        relay.terminate()                      # what it wrote is in the rig's line now
    finally:
        rig.terminate()                        # a clean stop takes what is in its line first
    rows, rsum = _relay_log(tmp_path)
    s = summary(tmp_path / "l")
    fr = s["frames"]
    rs = json.loads((tmp_path / "rig" / "rig_summary.json").read_text())
    assert s["faults"] == [] and s["exit_reason"] == "duration"
    first, last = fr["encoder_first"], fr["encoder_last"]
    enc = [(int(r["key"]), r["verdict"]) for r in rows if r["dir"] == "to_host" and r["frame"] == "Encoders"]
    lost_in_span = sum(1 for k, v in enc if first < k < last and v in ("dropped", "overflow"))
    got_in_span = sum(1 for k, v in enc if first <= k <= last and v == "forwarded")
    assert fr["missed"] == lost_in_span and fr["encoder"] == got_in_span, (fr, lost_in_span, got_in_span)
    assert fr["lost_pct"] == pytest.approx(100.0 * lost_in_span / (lost_in_span + got_in_span), abs=1e-3)
    garbage = rsum["counts"]
    assert fr["rejected"] == garbage["to_host"].get("garbage", 0) > 0
    assert rs["counters"]["rejected"] == garbage["to_rig"].get("garbage", 0) > 0
    to_rig = garbage["to_rig"]
    assert rs["counters"]["rx"] == to_rig.get("forwarded", 0) + to_rig.get("garbage", 0)
    cmds = sum(1 for r in rows if r["dir"] == "to_rig" and r["frame"] == "MotorCommand" and r["verdict"] == "forwarded")
    rig_rx = _rows(tmp_path / "rig" / "rig_rx.csv")
    assert sum(1 for r in rig_rx if r["frame"] == "MotorCommand") == cmds
    assert rs["counters"]["watchdog_trips"] == 0 and rs["counters"]["second_senders"] == 0
    assert (f"warning: the link lost" in _err(host)) == (fr["lost_pct"] > LOSS_WARN_PCT)
    print(f"loss {loss:.0%}: host lost {fr['lost_pct']:.2f} % of encoder frames ({fr['missed']}), rejected "
          f"{fr['rejected']}; rig rejected {rs['counters']['rejected']}, applied {rs['counters']['applied']} of "
          f"{fr['commands_sent']} commands sent; elevation ISE {s['tracking']['elevation']['ise']:.4f}")
    _assert_rig_log_ends_safe(tmp_path / "rig")


# --- a megabyte of random bytes into the rig's pty ------------------------------------------------------

@pytest.mark.usefixtures("firmware_core")
def test_a_megabyte_of_random_bytes_into_a_live_rig_pty(tmp_path):
    """A second writer on the rig's pty writes 1 MB of random bytes in 4 KB chunks over about 2 s while the
    host flies: the rig keeps flying the host's commands.  Each write lands between two of the first
    writer's writes, or inside a frame the first writer wrote in pieces, and takes at most one frame.

    The first writer is the relay, carrying the host's frames: a pty's ~12 KB buffer is shared by all its
    writers, so a host writing on it directly could find it full of junk whenever the rig process is held
    off the CPU for tens of ms (its sends refused: tx_errors, the host's fault past 10 in 1 s), a stall of
    the machine's, not a rule of the rig's.  Behind the relay the host's sends go to a pty only the relay
    reads, and what the junk holds back is the relay's to count (``overflow``, after 50 ms without room):
    every frame the relay forwarded is in the rig's receive log, or was taken by a junk write or by the
    half-frame an overflow left.  The junk is written non-blocking, so it never holds the tty's write lock
    while it waits for room.  The longest gap between applied commands is printed."""
    rig, rig_port = _rig(tmp_path)
    writes, failed = [], []
    try:
        relay, port = _relay(tmp_path, rig_port)
        host = _host(tmp_path, f"serial:{port}", 4.0)
        _flying(host)

        def garbage():
            fd = os.open(rig_port, os.O_WRONLY | os.O_NOCTTY | os.O_NONBLOCK)
            try:
                left = 1 << 20
                while left > 0:
                    chunk = memoryview(os.urandom(min(4096, left)))
                    while chunk:
                        try:
                            n = os.write(fd, chunk)
                        except BlockingIOError:
                            select.select((), (fd,), (), 0.1)
                            continue
                        writes.append(n)
                        chunk = chunk[n:]
                        left -= n
                    time.sleep(0.008)
            except OSError as exc:   # the rig went away (EIO): what the assertions below then say
                failed.append(exc)
            finally:
                os.close(fd)
        th = threading.Thread(target=garbage, daemon=True)
        th.start()
        assert host.wait(timeout=60) == 0, _err(host)[-2000:]
        th.join(timeout=60)
        relay.terminate()                      # what it wrote is in the rig's line now
    finally:
        rig.terminate()                        # a clean stop takes what is in its line first
    assert sum(writes) == 1 << 20, failed
    s = summary(tmp_path / "l")
    rs = json.loads((tmp_path / "rig" / "rig_summary.json").read_text())
    c = rs["counters"]
    assert s["faults"] == [] and s["exit_reason"] == "duration"
    assert c["watchdog_trips"] == 0 and c["second_senders"] == 0 and rs["latched_fault"] == "none"
    assert c["rejected"] >= 1000                                   # the junk was read and counted
    rows, _ = _relay_log(tmp_path)
    to_rig = [r for r in rows if r["dir"] == "to_rig"]
    forwarded = [r for r in to_rig if r["verdict"] == "forwarded"]
    overflow = sum(1 for r in to_rig if r["verdict"] == "overflow")
    rig_rx = _rows(tmp_path / "rig" / "rig_rx.csv")
    sent = [int(r["key"]) for r in forwarded if r["frame"] == "MotorCommand"]
    got = [int(r["c"]) for r in rig_rx if r["frame"] == "MotorCommand"]
    in_order = iter(sent)
    assert all(seq in in_order for seq in got), (got[:20], sent[:20])   # the host's only, in the host's order
    lost = len(forwarded) - len(rig_rx)                            # forwarded frames the junk took with it
    assert 0 <= lost <= len(writes) + overflow, (lost, len(writes), overflow)
    applied = [float(r["t"]) for r in rig_rx if r["frame"] == "MotorCommand" and r["verdict"] == "applied"]
    assert len(applied) >= len(sent) - lost, (len(applied), len(sent), lost)
    print(f"1 MB in {len(writes)} writes: rig rejected {c['rejected']}, forwarded frames lost {lost} of "
          f"{len(forwarded)} ({overflow} overflowed at the relay), host send errors {s['frames']['tx_errors']}, "
          f"longest gap between applied commands {max(b - a for a, b in zip(applied, applied[1:])) * 1e3:.1f} ms")
    _assert_rig_log_ends_safe(tmp_path / "rig")


# --- the log directory's file system fills up mid-flight -----------------------------------------------

def test_the_log_file_system_filling_up_mid_flight(tmp_path):
    if os.geteuid() != 0 or not shutil.which("mount"):
        pytest.skip("needs root to mount a small tmpfs (the fake-ENOSPC case runs anywhere: test_safety_gaps)")
    small = tmp_path / "small"
    small.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(small)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    (tmp_path / "tmp").mkdir()
    try:
        rig, port = _rig(tmp_path)
        try:
            host = _host(tmp_path, f"serial:{port}", 6.0, env={"TMPDIR": str(tmp_path / "tmp")},
                         log_dir=small / "l")
            assert host.wait(timeout=60) == 1
        finally:
            rig.terminate()
        err = _err(host)
        alt = list((tmp_path / "tmp").glob("heli-hil-summary-l-*.json"))
        path = alt[0] if alt else small / "l" / "summary.json"
        assert alt or path.exists(), err[-2000:]
        if alt:
            assert f"written to {alt[0]} instead" in err
        s = json.loads(path.read_text())
    finally:
        subprocess.run(["umount", "-l", str(small)], capture_output=True)
    assert [f["kind"] for f in s["faults"]] == ["log_io"] and "No space left" in s["faults"][0]["detail"]
    assert s["faults"][0]["phase"] == "flight" and 0.0 < s["faults"][0]["t"] < 6.0   # mid-flight, before its end
    assert s["rig_confirmed_disarmed"] is True and "Traceback" not in err
    rig_rx = _rows(tmp_path / "rig" / "rig_rx.csv")
    assert any(r["frame"] == "Enable" and r["verdict"] == "disarmed" for r in rig_rx)   # the host's safe stop
    print(f"log file system full: log_io at t = {s['faults'][0]['t']:.3f} s, summary at {path}, "
          f"rig confirmed disarmed {s['rig_confirmed_disarmed']}")
    _assert_rig_log_ends_safe(tmp_path / "rig")

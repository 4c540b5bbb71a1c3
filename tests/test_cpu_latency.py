"""The CPU wake-up latency bound (PM QoS, ``/dev/cpu_dma_latency``): held while flying, gone after.

``drivers.realtime.hold_cpu_latency`` keeps the file open with a value written; the kernel's
bound in force (``current_cpu_latency_us``, read from the same file) is the tightest of every
open request, and a request dies with its file, so with its process however it ends.  Checked
here on the kernel itself: in this process, then on a real ``heli-hil run`` over a pty against
``heli-rig`` in another process, read from this process while it flies, after it exits and after a
SIGKILL.  heli-rig holds 0 too by default; the host-only checks run the rig with
``--cpu-latency-us off`` so that what is in force is the host's request alone, and
``/proc/PID/fd`` says which process holds one.
"""
from __future__ import annotations

import json
import os
import re
import signal
import sys
import time
from pathlib import Path

import pytest

from drivers.realtime import (CPU_LATENCY_DEVICE, RealtimeReport, current_cpu_latency_us, hold_cpu_latency,
                              release_realtime)
from tests._procs import Child
from tests._runs import RIGS, summary, write_config

pytestmark = pytest.mark.timeout(120)   # a flight here is stopped once read; a stuck child must not hold the suite

needs_device = pytest.mark.skipif(
    os.geteuid() != 0 or not os.path.exists(CPU_LATENCY_DEVICE),
    reason=f"needs root and {CPU_LATENCY_DEVICE} (the kernel's PM QoS CPU latency device)")


def _holders() -> dict[int, int]:
    """pid -> number of fds it holds open on the PM QoS device (every process on the machine)."""
    out: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fds = list((d / "fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(fd) == CPU_LATENCY_DEVICE:
                    out[int(d.name)] = out.get(int(d.name), 0) + 1
            except OSError:
                continue
    return out


def _foreign(ours) -> None:
    """Skip when a process other than ``ours`` holds a request: another user of the machine (a bench
    run) would make what is in force its bound, not ours, and nothing could be told from it."""
    held = set(_holders()) - set(ours)
    if held:
        pytest.skip(f"other processes hold a CPU latency request ({sorted(held)}): cannot tell ours from theirs")


def _baseline() -> int:
    """The bound in force with nothing of ours running (skip when another process holds one)."""
    _foreign(())
    v = current_cpu_latency_us()
    _foreign(())
    assert v is not None and v > 0, v
    return v


def _in_force(*ours: int) -> tuple[int, dict[int, int]]:
    """(the bound in force, who holds requests), with no process but ``ours`` holding one around the read."""
    _foreign(ours)
    v = current_cpu_latency_us()
    held = _holders()
    _foreign(ours)
    return v, held


def _settle(expected: int, *ours: int, timeout: float = 5.0) -> int:
    """The value in force, waiting for ``expected`` (a dying process's files are closed as it is reaped)."""
    end = time.monotonic() + timeout
    while True:
        v = current_cpu_latency_us()
        if v == expected:
            return v
        if time.monotonic() > end:
            _foreign(ours)
            return v
        time.sleep(0.02)


# --- in this process ------------------------------------------------------------------------------

@needs_device
def test_hold_and_release_in_this_process():
    before = _baseline()
    me = os.getpid()
    rep = RealtimeReport()
    hold_cpu_latency(0, rep)
    try:
        assert rep.cpu_latency_us == 0 and rep.notes == []
        assert rep.to_dict()["cpu_latency_us"] == 0
        assert _in_force(me) == (0, {me: 1})              # in force while held: this process's request
    finally:
        release_realtime(rep)
    assert rep._latency_fd is None
    assert _in_force() == (before, {})                    # dropped with the file
    # a looser bound than the kernel's default is in force as asked; two requests: the tightest wins
    if before > 1234:
        a, b = RealtimeReport(), RealtimeReport()
        hold_cpu_latency(1234, a)
        try:
            assert _in_force(me) == (1234, {me: 1})
            hold_cpu_latency(50, b)
            assert _in_force(me) == (50, {me: 2})
            release_realtime(b)
            assert _in_force(me) == (1234, {me: 1})       # the other request still stands
        finally:
            release_realtime(b)
            release_realtime(a)
        assert _in_force() == (before, {})


@pytest.mark.parametrize("text", ["1_000", "+5", "²", "٣", "-1", "2000000001", "1e3", ""])
def test_a_bound_that_is_not_a_whole_number_of_us_is_refused_alike_by_the_host_and_the_rig(tmp_path, text):
    """One reader of ``--cpu-latency-us`` for both commands (drivers.realtime.parse_cpu_latency): ASCII digits
    only (int() takes ``1_000``, ``+5`` and ``٣``; ``²`` passed str.isdigit and then raised), exit 2, one line."""
    import subprocess
    import sys
    from drivers.realtime import parse_cpu_latency
    from tests._procs import REPO, clean_env
    with pytest.raises(ValueError, match=re.escape(f"got {text!r}")):
        parse_cpu_latency(text)
    for argv in (["-m", "heli_hil", "run", str(REPO / "configs" / "pid.toml")], ["-m", "firmware_sim", "--bus", "serial:pty"]):
        p = subprocess.run([sys.executable, *argv, f"--cpu-latency-us={text}"], cwd=tmp_path, env=clean_env(),
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and len(p.stderr.splitlines()) == 1 and repr(text) in p.stderr, (argv, p.stderr)
    assert parse_cpu_latency(" 100 ") == 100 and parse_cpu_latency("off") is None and parse_cpu_latency("0") == 0


def test_refused_device_leaves_none_and_a_note(tmp_path):
    missing = str(tmp_path / "no_such_cpu_dma_latency")
    rep = RealtimeReport()
    hold_cpu_latency(0, rep, device=missing)
    assert rep.cpu_latency_us is None
    assert rep.to_dict()["cpu_latency_us"] is None
    assert len(rep.notes) == 1 and missing in rep.notes[0] and "refused" in rep.notes[0], rep.notes
    release_realtime(rep)                                 # nothing held: nothing to close, no error
    assert current_cpu_latency_us(device=missing) is None  # unreadable: None, not a number


# --- a real flight ---------------------------------------------------------------------------------

def _rig(tmp_path, *args: str) -> tuple[Child, str]:
    # the watchdog is not under test (a loaded machine must not trip it); the rig at its default 1 kHz
    cfg = tmp_path / "rig.toml"
    cfg.write_text((RIGS / "quanser.toml").read_text() + "\n[firmware]\nwatchdog_ms = 1000.0\n")
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(cfg), "--bus", "serial:pty",
                 "--log-dir", str(tmp_path / "rig"), *args])
    bus = "serial:" + rig.wait_for_line("serial port", timeout=20).split()[-1]
    rig.wait_for_line("ready", timeout=20)
    return rig, bus


def _host(tmp_path, bus: str, duration: float, extra: str = "") -> Child:
    # the stale-sample / status limits at 0.5 s, as the rig's watchdog: this is not a test of how long
    # a loaded machine may hold a process off the CPU
    cfg = write_config(tmp_path, duration=duration, extra=extra + "[safety]\nstale_ticks = 250\n")
    return Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", bus, "--rate", "500",
                  "--log-dir", str(tmp_path / "host")])


def _wait_flying(host: Child, log_dir: Path, timeout: float = 20.0) -> None:
    """Until the host has logged flight ticks (telemetry.csv is flushed every 50 ms); it must still run."""
    tel = log_dir / "telemetry.csv"
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert host.proc.poll() is None, f"host exited ({host.proc.returncode}) before flying: {host.stderr_text()}"
        try:
            if tel.read_text().count("\n") >= 3:   # the header and two ticks
                return
        except OSError:
            pass
        time.sleep(0.02)
    raise AssertionError(f"no flight ticks within {timeout} s: {host.stderr_text()}")


@needs_device
def test_rig_holds_zero_by_default_and_none_with_off(tmp_path):
    before = _baseline()
    rig, _ = _rig(tmp_path)
    try:
        assert _in_force(rig.pid) == (0, {rig.pid: 1})       # heli-rig's own request
    finally:
        assert rig.terminate() == 0
    assert _settle(before) == before
    rs = json.loads((tmp_path / "rig" / "rig_summary.json").read_text())
    assert rs["realtime"]["cpu_latency_us"] == 0
    off = tmp_path / "off"
    off.mkdir()
    rig, _ = _rig(off, "--cpu-latency-us", "off")
    try:
        assert _in_force(rig.pid) == (before, {})            # asked none
    finally:
        assert rig.terminate() == 0
    assert json.loads((off / "rig" / "rig_summary.json").read_text())["realtime"]["cpu_latency_us"] is None


#: s: the flights below are long and ended by SIGTERM once the value in force has been read while
#: flying, so that the read cannot race the flight's end (a 2 s flight and a loaded machine could
#: have the host done before the test looked)
LONG = 60.0


def _stop(host: Child) -> int:
    """SIGTERM the flying host (a clean stop, as Ctrl-C) and its exit code."""
    host.send_signal(signal.SIGTERM)
    return host.wait(timeout=60)


@needs_device
def test_flight_holds_zero_while_flying_and_drops_it_after(tmp_path):
    before = _baseline()
    rig, bus = _rig(tmp_path, "--cpu-latency-us", "off")   # the host's request alone
    try:
        assert _in_force(rig.pid) == (before, {})
        host = _host(tmp_path, bus, LONG)
        try:
            _wait_flying(host, tmp_path / "host")
            flying, held = _in_force(rig.pid, host.pid)
            still = host.proc.poll() is None
            assert _stop(host) == 0, host.stderr_text()
        finally:
            host.terminate()
        assert still, "the host had finished before the value was read"
        assert flying == 0
        assert held == {host.pid: 1}                           # the host's, one request
        # the host has exited, the rig still runs: the bound is back to what it was
        assert _settle(before, rig.pid) == before
        assert _in_force(rig.pid) == (before, {})
        assert rig.proc.poll() is None
    finally:
        rig.terminate()
    s = summary(tmp_path / "host")
    assert s["exit_reason"] == "stopped by SIGTERM", s["faults"]
    assert s["timing"]["cpu_latency_us"] == 0
    assert not any("cpu latency" in n for n in s["timing"].get("realtime_notes", [])), s["timing"]


@needs_device
def test_sigkill_mid_flight_drops_the_request(tmp_path):
    before = _baseline()
    rig, bus = _rig(tmp_path, "--cpu-latency-us", "off")
    try:
        host = _host(tmp_path, bus, 30.0)                     # long: it is killed well before the end
        try:
            _wait_flying(host, tmp_path / "host")
            assert _in_force(rig.pid, host.pid) == (0, {host.pid: 1})
            os.kill(host.pid, signal.SIGKILL)                 # no handler runs, no release_realtime
            assert host.wait(timeout=10) == -signal.SIGKILL
        finally:
            host.terminate()
        # the process is gone, and its request with it (the rig, still running, holds none)
        assert _settle(before, rig.pid) == before
        assert _in_force(rig.pid) == (before, {})
        assert rig.proc.poll() is None
    finally:
        rig.terminate()


@needs_device
def test_default_rig_and_host_both_hold_and_both_drop(tmp_path):
    """heli-rig's default request (0) beside the host's: 0 while either runs; back once both exit."""
    before = _baseline()
    rig, bus = _rig(tmp_path)
    try:
        host = _host(tmp_path, bus, LONG)
        try:
            _wait_flying(host, tmp_path / "host")
            assert _in_force(rig.pid, host.pid) == (0, {host.pid: 1, rig.pid: 1})
            assert _stop(host) == 0, host.stderr_text()
        finally:
            host.terminate()
        assert _in_force(rig.pid) == (0, {rig.pid: 1})       # the rig's still stands
    finally:
        rig.terminate()
    assert _settle(before) == before
    assert summary(tmp_path / "host")["timing"]["cpu_latency_us"] == 0


@needs_device
@pytest.mark.parametrize("line,in_force,reported", [("cpu_latency_us = false", None, None),
                                                    ("cpu_latency_us = 100", 100, 100)],
                         ids=["false", "100us"])
def test_configured_bound(tmp_path, line, in_force, reported):
    before = _baseline()
    # false: nothing asked, nothing changes; a number: in force unless the kernel's is tighter already
    in_force = before if in_force is None else min(before, in_force)
    rig, bus = _rig(tmp_path, "--cpu-latency-us", "off")
    try:
        host = _host(tmp_path, bus, LONG, extra=line + "\n")
        try:
            _wait_flying(host, tmp_path / "host")
            flying, held = _in_force(rig.pid, host.pid)
            assert host.proc.poll() is None, "the host had finished before the value was read"
            assert _stop(host) == 0, host.stderr_text()
        finally:
            host.terminate()
        assert flying == in_force
        assert held == ({} if reported is None else {host.pid: 1})
    finally:
        rig.terminate()
    assert summary(tmp_path / "host")["timing"]["cpu_latency_us"] == reported
    assert _settle(before) == before

"""``heli-hil run`` under systemd: the notify protocol against a real AF_UNIX datagram socket standing in
for systemd's, and the shipped unit file checked by ``systemd-analyze verify``.

What systemd is told: ``STATUS=arming ...``, ``READY=1`` once the rig is armed (never for a rig that does
not arm), ``WATCHDOG=1`` from the flight loop every quarter of ``WATCHDOG_USEC`` of its periods (counted
in the loop's periods, so a lockstep flight feeds it exactly ceil(N / every) times: a timer thread would
feed it by the wall clock), nothing while the loop is stopped, ``STOPPING=1`` when the safe stop begins.
"""
from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from heli_hil.sd_notify import Notifier, NotifyError
from tests._procs import REPO, Child, process_state
from tests._runs import summary, write_config

UNIT = REPO / "deploy" / "systemd" / "heli-hil.service"


class FakeSystemd:
    """A bound AF_UNIX datagram socket read on a thread: every datagram with its arrival (monotonic)."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.1)
        self.got: list[tuple[float, list[str]]] = []
        self._run = True
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while self._run:
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            self.got.append((time.monotonic(), data.decode().split("\n")))

    def close(self) -> None:
        self._run = False
        self._thread.join(2)
        self.sock.close()

    def keys(self) -> list[str]:
        """Every field's key (READY, WATCHDOG, STATUS, STOPPING), in order."""
        return [f.split("=", 1)[0] for _t, fields in self.got for f in fields]

    def when(self, field: str) -> list[float]:
        return [t for t, fields in self.got if field in fields]

    def statuses(self) -> list[str]:
        return [f[len("STATUS="):] for _t, fields in self.got for f in fields if f.startswith("STATUS=")]


@pytest.fixture
def systemd(tmp_path):
    s = FakeSystemd(tmp_path / "notify.sock")
    yield s
    s.close()


# -- the notifier on its own ---------------------------------------------------------------------------------

def test_no_notify_socket_no_notifier_and_the_watchdog_only_for_its_own_pid():
    assert Notifier.from_env({}) is None
    n = Notifier.from_env({"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "2000000"})
    assert n.watchdog_usec == 2_000_000 and n.feed_period_s == pytest.approx(0.5)
    other = Notifier.from_env({"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"})
    assert other.watchdog_usec is None and other.feed_period_s is None      # meant for another process
    mine = Notifier.from_env({"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "8", "WATCHDOG_PID": str(os.getpid())})
    assert mine.watchdog_usec == 8
    assert Notifier.from_env({"NOTIFY_SOCKET": "@heli"}).address == "\0heli"   # an abstract socket


@pytest.mark.parametrize("env,says", [
    ({"NOTIFY_SOCKET": "vsock:2:1234"}, "not a Unix socket path"),
    ({"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "2s"}, "not a whole number"),
    ({"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "1_000"}, "not a whole number"),   # int() takes these
    ({"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": " 5"}, "not a whole number"),
    ({"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "0"}, "not a positive number"),
])
def test_an_unusable_notify_environment_is_named(env, says):
    with pytest.raises(NotifyError, match=says):
        Notifier.from_env(env)


def test_a_socket_with_nobody_behind_it_is_counted_never_raised(tmp_path, systemd):
    gone = Notifier(str(tmp_path / "nobody.sock"), 1_000_000)
    assert gone.watchdog() is False and gone.ready("x") is False
    assert gone.failed == 2 and gone.sent == 0 and gone.watchdog_fed == 0 and "FileNotFoundError" in gone.last_error
    n = Notifier(systemd.path)
    assert n.ready("armed\nflying") and n.watchdog() and n.stopping("done")
    deadline = time.monotonic() + 5
    while len(systemd.got) < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [fields for _t, fields in systemd.got] == [["READY=1", "STATUS=armed flying"], ["WATCHDOG=1"],
                                                      ["STOPPING=1", "STATUS=done"]]


# -- heli-hil run speaking it ------------------------------------------------------------------------------

def test_a_flight_whose_notify_socket_takes_nothing_flies_and_says_so_once(tmp_path):
    """NOTIFY_SOCKET naming nothing: the flight flies (systemd, if any, saw no READY: its own business), every
    message counted failed in summary.json, and one line on stderr says so (it was summary.json alone)."""
    cfg = write_config(tmp_path, duration=1.0)
    r = _run(cfg, tmp_path / "l", {"NOTIFY_SOCKET": str(tmp_path / "nobody.sock")})
    assert r.returncode == 0, r.stderr
    sd = summary(tmp_path / "l")["systemd"]
    assert sd["sent"] == 0 and sd["failed"] >= 3   # READY, STOPPING, the last STATUS at least
    lines = [ln for ln in r.stderr.splitlines() if "systemd notify" in ln]
    assert lines == [f"heli-hil: systemd notify: {sd['failed']} of {sd['failed']} messages to NOTIFY_SOCKET not "
                     f"sent ({sd['last_error']})"], r.stderr


def _run(cfg: Path, log: Path, env: dict, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    from tests._procs import clean_env
    return subprocess.run([sys.executable, "-m", "heli_hil", "run", str(cfg), "--log-dir", str(log), *args],
                          env=clean_env(env), cwd=REPO, capture_output=True, text=True, timeout=timeout)


def test_a_lockstep_flight_is_ready_once_armed_feeds_the_watchdog_from_its_ticks_and_says_it_stops(tmp_path, systemd):
    """4 s at 500 Hz in lockstep, WATCHDOG_USEC 0.4 s: the loop feeds every 0.1 s of its periods, 50
    periods, from its first tick: ceil(2000 / 50) = 40 times, however fast the machine flew it."""
    cfg = write_config(tmp_path, duration=4.0)
    r = _run(cfg, tmp_path / "l", {"NOTIFY_SOCKET": systemd.path, "WATCHDOG_USEC": "400000"}, "--rate", "500")
    assert r.returncode == 0, r.stderr
    s = summary(tmp_path / "l")
    n_periods = s["timing"]["ticks"] + s["timing"]["missed"]
    assert n_periods == 2000
    expected = math.ceil(n_periods / 50)
    assert s["systemd"]["watchdog_fed"] == expected and s["systemd"]["failed"] == 0
    deadline = time.monotonic() + 5
    while "stopped: duration" not in systemd.statuses() and time.monotonic() < deadline:
        time.sleep(0.01)
    keys = systemd.keys()
    assert keys.count("READY") == 1 and keys.count("STOPPING") == 1 and keys.count("WATCHDOG") == expected
    ready, stopping = keys.index("READY"), keys.index("STOPPING")
    assert keys[0] == "STATUS" and systemd.statuses()[0].startswith("arming")
    assert all(ready < i < stopping for i, k in enumerate(keys) if k == "WATCHDOG")   # fed only in flight
    st = systemd.statuses()
    assert any(x.startswith("armed: adrc flying short on sim at 500 Hz") for x in st)
    assert any(x.startswith("t ") and "rate" in x and "elev" in x for x in st)          # the status line
    assert st[-2:] == ["safe stop: duration", "stopped: duration"]


def test_a_rig_that_never_arms_gets_no_ready_only_the_stop(tmp_path, systemd):
    """A serial line with nothing behind it (a pty whose other end nobody reads): arming times out, the
    flight ends on its fault (exit 1); systemd hears arming, then the stop, never READY=1 nor WATCHDOG=1."""
    master, slave = os.openpty()
    try:
        cfg = write_config(tmp_path, extra="[safety]\narm_timeout_s = 0.5\n")
        r = _run(cfg, tmp_path / "l", {"NOTIFY_SOCKET": systemd.path, "WATCHDOG_USEC": "400000"},
                 "--bus", f"serial:{os.ttyname(slave)}")
    finally:
        os.close(master)
        os.close(slave)
    assert r.returncode == 1, r.stderr
    deadline = time.monotonic() + 5
    while not any(x.startswith("stopped:") for x in systemd.statuses()) and time.monotonic() < deadline:
        time.sleep(0.01)
    keys = systemd.keys()
    assert "READY" not in keys and "WATCHDOG" not in keys and keys.count("STOPPING") == 1, systemd.got
    assert systemd.statuses()[0].startswith("arming") and systemd.statuses()[-1].startswith("stopped: fault")


def test_the_loop_stopped_feeds_nothing_and_its_timing_fault_says_stopping(tmp_path, systemd):
    """A real-time flight on the embedded rig, WATCHDOG_USEC 0.4 s; SIGSTOP the process for 0.8 s (two
    watchdog intervals) once it is fed: no datagram comes while it is stopped (systemd would kill it), and
    on SIGCONT the loop, having lost 400 of its periods, stops on its timing fault: STOPPING=1, exit 1."""
    cfg = write_config(tmp_path, duration=20.0, extra="[safety]\nmax_missed_share = 0.2\nmissed_window_s = 1.0\n")
    host = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--clock", "realtime", "--rate", "500",
                  "--log-dir", str(tmp_path / "l")],
                 env={"NOTIFY_SOCKET": systemd.path, "WATCHDOG_USEC": "400000"})
    try:
        deadline = time.monotonic() + 60
        while len(systemd.when("WATCHDOG=1")) < 5:
            assert time.monotonic() < deadline and host.proc.poll() is None, host.stderr_text()
            time.sleep(0.01)
        host.send_signal(signal.SIGSTOP)
        while process_state(host.pid) not in ("T", "t", "Z", "gone"):
            time.sleep(0.001)
        stopped = time.monotonic()
        time.sleep(0.8)
        resumed = time.monotonic()
        host.send_signal(signal.SIGCONT)
        assert host.wait(timeout=30) == 1, host.stderr_text()
    finally:
        host.terminate()
    deadline = time.monotonic() + 5
    while not any(x.startswith("stopped:") for x in systemd.statuses()) and time.monotonic() < deadline:
        time.sleep(0.01)
    # a datagram sent just before the stop may be read just after it: none arrives after 0.1 s into it
    assert not [t for t, _f in systemd.got if stopped + 0.1 < t < resumed], systemd.got
    s = summary(tmp_path / "l")
    assert [f["kind"] for f in s["faults"]] == ["timing"], s["faults"]
    keys = systemd.keys()
    assert keys.count("READY") == 1 and keys.count("STOPPING") == 1
    assert systemd.statuses()[-2:] == ["safe stop: fault: timing", "stopped: fault: timing"]


def test_an_unusable_notify_socket_is_exit_2_in_one_line(tmp_path):
    cfg = write_config(tmp_path)
    r = _run(cfg, tmp_path / "l", {"NOTIFY_SOCKET": "vsock:2:99"})
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "NOTIFY_SOCKET='vsock:2:99'" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "l" / "summary.json").exists()


# -- the unit file ------------------------------------------------------------------------------------------

@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not on this machine")
def test_the_shipped_unit_verifies_with_no_warning(tmp_path):
    """systemd-analyze verify on the unit as shipped (it warns, exit 0, on what it ignores: no output
    allowed), and on a copy with its Type misspelt, which must warn (so the check can fail)."""
    unit = tmp_path / "heli-hil.service"
    shutil.copy(UNIT, unit)
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True)
    assert r.returncode == 0 and (r.stdout + r.stderr).strip() == "", r.stdout + r.stderr
    bad = tmp_path / "bad" / "heli-hil.service"
    bad.parent.mkdir()
    bad.write_text(UNIT.read_text().replace("Type=notify", "Type=notfy"))
    r = subprocess.run(["systemd-analyze", "verify", str(bad)], capture_output=True, text=True)
    assert "notfy" in r.stdout + r.stderr


def test_the_unit_is_a_notify_service_with_a_watchdog_that_never_restarts_on_an_exit_code():
    text = UNIT.read_text()
    lines = {ln.split("=", 1)[0]: ln.split("=", 1)[1] for ln in text.splitlines() if "=" in ln and not ln.startswith("#")}
    assert lines["Type"] == "notify" and float(lines["WatchdogSec"]) > 0
    assert lines["Restart"] == "on-abnormal" and lines["RestartPreventExitStatus"].split() == ["1", "2"]
    assert lines["User"] != "root" and lines["LimitMEMLOCK"] == "infinity" and int(lines["LimitRTPRIO"]) >= 80
    assert "heli-hil run" in lines["ExecStart"] and "exec " in lines["ExecStart"]   # heli-hil the main process

"""The runtime daemon under a real systemd, from the shipped unit file, against heli-rig on vcan0.

Runs inside the guest that ``scripts/socketcan-guest --systemd`` boots with systemd as its init (the
host's own filesystem as the guest's root, its /etc, /opt and /var copy-on-write overlays: nothing of
this reaches the machine under it).  Elsewhere every test here is skipped: it installs a unit and a
system user, which is not a test's business on a user's machine (HELI_HIL_SYSTEMD=1 is the script's).

The unit is installed as its own header says (a system user, the config in /etc/heli-hil, the file in
/etc/systemd/system, the project in /opt/heli-hil) and changed only by a drop-in, as the header says to:
the emulated guest's CPU is some 26x slower than the machine (tests/test_socketcan.py), so the start may
take minutes (numpy and scipy imported in emulation) and the watchdog is 20 s, not 2; a project under
/tmp (a clone in CI) is bound into the service's private /tmp.  What is checked is systemd's view:
the start returns only once the rig is armed (READY=1), the watchdog kills a stopped loop and systemd
starts the daemon again (Restart=on-abnormal), ``systemctl stop`` is the safe stop (exit 0, Result
success), and the daemon's own summary says what systemd was told.
"""
from __future__ import annotations

import json
import os
import pwd
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests._procs import REPO, Child
from tests._runs import RIGS
from tests._socketcan import BUS, vcan_present

pytestmark = [
    pytest.mark.systemd,
    pytest.mark.timeout(1500),   # (minutes of emulated start-up, twice)
    pytest.mark.skipif(not (os.environ.get("HELI_HIL_SYSTEMD") == "1" and Path("/run/systemd/system").is_dir()
                            and vcan_present()),
                       reason="needs systemd as init and vcan0, in a guest: run scripts/socketcan-guest --systemd"),
]

UNIT = "heli-hil.service"
SHIPPED = REPO / "deploy" / "systemd" / UNIT
WATCHDOG_S = 20
START_TIMEOUT_S = 600
#: the daemon's flight: the SocketCAN guest suite's (LQR at 50 Hz against a 100 Hz rig, its guards
#: widened, the timing fault off: tests/test_socketcan.py says why), flying until it is stopped
DAEMON_CONFIG = f"""[controller]
name = "lqr"

[rig]
config = "/opt/heli-hil/configs/rigs/quanser.toml"

[scenario]
name = "daemon"
duration_s = 3600.0
travel_from_s = 1e9
[[scenario.elevation]]
kind = "step"
value = -0.1

[loop]
rate_hz = 50.0
status_line = "off"

[safety]
max_missed_share = 1.0
stale_ticks = 100
arm_timeout_s = {START_TIMEOUT_S}
elevation_rate_limit_deg_s = 1000.0
pitch_rate_limit_deg_s = 2000.0
travel_rate_limit_deg_s = 2000.0
"""
RIG_FIRMWARE = "\n[firmware]\nsample_rate_hz = 100.0\nwatchdog_ms = 1000\n"


def _run(*argv: str, check: bool = True, timeout: float = START_TIMEOUT_S) -> subprocess.CompletedProcess:
    p = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    if check:
        assert p.returncode == 0, f"{' '.join(argv)}: exit {p.returncode}: {p.stdout[-2000:]} {p.stderr[-2000:]}"
    return p


def _show(*props: str) -> dict[str, str]:
    out = _run("systemctl", "show", UNIT, *[f"--property={p}" for p in props]).stdout
    return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)


def _until(what: str, cond, timeout: float = START_TIMEOUT_S) -> dict[str, str]:
    end = time.monotonic() + timeout
    while True:
        st = _show("ActiveState", "SubState", "MainPID", "NRestarts", "Result", "StatusText")
        if cond(st):
            return st
        assert time.monotonic() < end, f"{what}: not within {timeout} s: {st}\n{_diagnosis()}"
        time.sleep(0.5)


def _diagnosis() -> str:
    """What systemd says of the unit and its pending jobs, and the journal's tail: a failed wait's message."""
    parts = [_run("systemctl", "status", "--no-pager", "--full", UNIT, check=False).stdout[-3000:],
             _run("systemctl", "list-jobs", "--no-pager", check=False).stdout[-1500:],
             _run("journalctl", "--no-pager", "-n", "80", check=False).stdout[-6000:]]
    return "\n".join(parts)


def _journal() -> str:
    return _run("journalctl", "--no-pager", "-u", UNIT, check=False).stdout


def _install(tmp_path: Path) -> None:
    """As the unit's header says (the user, the config, the file, the project in /opt/heli-hil), plus
    this guest's drop-in."""
    try:
        pwd.getpwnam("heli-hil")
    except KeyError:
        _run("useradd", "--system", "--home-dir", "/var/lib/heli-hil", "--shell", "/usr/sbin/nologin", "heli-hil")
    opt = Path("/opt/heli-hil")
    if not (opt / "deploy" / "systemd" / UNIT).is_file():
        opt.mkdir(parents=True, exist_ok=True)
        _run("mount", "--bind", str(REPO), str(opt))
    etc = Path("/etc/heli-hil")
    etc.mkdir(exist_ok=True)
    (etc / "daemon.toml").write_text(DAEMON_CONFIG)
    unit = Path("/etc/systemd/system") / UNIT
    unit.write_bytes(SHIPPED.read_bytes())
    drop = Path("/etc/systemd/system") / f"{UNIT}.d"
    drop.mkdir(exist_ok=True)
    lines = ["[Service]", f"TimeoutStartSec={START_TIMEOUT_S}", f"WatchdogSec={WATCHDOG_S}"]
    lines += _paths_the_service_must_see()
    (drop / "guest.conf").write_text("\n".join(lines) + "\n")
    _run("systemctl", "daemon-reload")


def _paths_the_service_must_see() -> list[str]:
    """The drop-in's lines that let the service see the project and its interpreter where this machine
    has them.  The venv's scripts and its editable install name the project by its own path, which
    PrivateTmp hides when that is under /tmp (a clone in CI); and an interpreter under a home directory
    (pyenv's, under /root here) is hidden by ProtectHome=yes: ProtectHome=tmpfs with it bound in
    read-only keeps every other home hidden (docs/daemon.md says the same for an installation)."""
    lines = []
    repo = REPO.resolve()
    prefix = Path(os.path.realpath(REPO / ".venv" / "bin" / "python3")).parents[1]
    homes = ("/root/", "/home/", "/run/user/")
    if str(repo).startswith("/tmp/"):
        lines.append(f"BindReadOnlyPaths={repo}")
    in_home = [p for p in (prefix, repo) if str(p).startswith(homes)]
    if in_home:
        lines.append("ProtectHome=tmpfs")
        lines += [f"BindReadOnlyPaths={p}" for p in in_home]
    return lines


def _runs() -> list[Path]:
    base = Path("/var/lib/heli-hil/runs")
    return sorted(base.iterdir()) if base.is_dir() else []


def test_the_daemon_runs_under_systemd_from_the_shipped_unit(tmp_path):
    _install(tmp_path)
    rig_cfg = tmp_path / "rig.toml"
    rig_cfg.write_text((RIGS / "quanser.toml").read_text() + RIG_FIRMWARE)
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(rig_cfg), "--bus", BUS,
                 "--log-dir", str(tmp_path / "rig")])
    try:
        rig.wait_for_line("heli-rig: ready", timeout=START_TIMEOUT_S)
        # Type=notify: systemctl start returns once the daemon said READY=1, which it says once armed
        # (--no-block and a watch on the state, so that a start that never comes says where it stands)
        _run("systemctl", "start", "--no-block", UNIT)
        _until("the start (READY=1 once armed)", lambda s: s["ActiveState"] in ("active", "failed"))
        st = _show("ActiveState", "SubState", "MainPID", "NRestarts", "StatusText", "WatchdogUSec", "Type")
        print(f"started: {st}")
        assert st["ActiveState"] == "active" and st["SubState"] == "running", f"{st}\n{_diagnosis()}"
        assert st["Type"] == "notify" and st["WatchdogUSec"] == f"{WATCHDOG_S}s", st
        # once armed, STATUS= is the flight's status line (heli_hil.runner: "t  0.0 s  rate ..."; the first
        # line's rate is "-": no second before it to count over)
        assert re.match(r"t +[0-9.]+ s +rate +([0-9.]+|-) Hz", st["StatusText"]), st
        first_pid = int(st["MainPID"])
        assert pwd.getpwuid(os.stat(f"/proc/{first_pid}").st_uid).pw_name == "heli-hil"
        # a loop that stops ticking stops feeding the watchdog: systemd kills it and starts it again
        os.kill(first_pid, signal.SIGSTOP)
        st = _until("the watchdog's restart", lambda s: s["NRestarts"] == "1" and s["ActiveState"] == "active"
                    and s["SubState"] == "running" and s["MainPID"] not in ("0", str(first_pid)))
        print(f"restarted: {st}")
        assert "Watchdog timeout" in _journal(), _journal()[-3000:]
        # systemctl stop: SIGTERM, the safe stop, exit 0
        _run("systemctl", "stop", UNIT)
        st = _show("ActiveState", "Result", "ExecMainStatus", "StatusText")
        print(f"stopped: {st}")
        assert st["ActiveState"] == "inactive" and st["Result"] == "success" and st["ExecMainStatus"] == "0", st
    finally:
        _run("systemctl", "stop", UNIT, check=False)
        rig.terminate(timeout=START_TIMEOUT_S)
    runs = _runs()
    assert len(runs) == 2, runs            # each start its own log directory: the killed one's kept
    s = json.loads((runs[-1] / "summary.json").read_text())
    assert s["faults"] == [] and "SIGTERM" in s["exit_reason"], (s["exit_reason"], s["faults"])
    sd = s["systemd"]
    assert sd["watchdog_usec"] == WATCHDOG_S * 1_000_000 and sd["watchdog_fed"] > 0 and sd["failed"] == 0, sd

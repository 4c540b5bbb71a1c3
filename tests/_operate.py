"""What the operate suites share: flights with ``--operate`` (lockstep on the embedded rig, or in real time
against ``heli-rig`` on a pty), requests through the real control socket, and the checks of a switch."""
from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path

from heli_hil.operate import ctl
from tests._procs import REPO, Child
from tests._runs import completed_or_stopped_by_the_machine, summary, telemetry, write_config

CONFIGS = sorted(p.stem for p in (REPO / "configs").glob("*.toml"))
SLEW_STEP_V = 2000.0 / 500.0      # the shipped configs' [safety] slew_v_per_s at 500 Hz
SCENARIO = """
[scenario]
name = "operate-hold"
duration_s = 1000.0
travel_from_s = 1e9
[[scenario.elevation]]
kind = "step"
value = 0.15
[[scenario.pitch]]
kind = "step"
value = 0.0
"""
# (the pitch level: the travel is not flown here, and a pitched beam turns it ever faster, so the state a
# switch starts from would depend on when this machine let the request come)


def _events(log_dir: Path) -> list[dict]:
    with open(log_dir / "events.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _fly(tmp_path: Path, config: str, *, clock: str = "lockstep", duration: float = 1000.0, bus=None,
         log_dir=None, extra=(), scenario: str = SCENARIO) -> tuple[Child, Path, Path]:
    """``heli-hil run CONFIG --operate`` on ``scenario`` (a TOML text), once its control socket is there."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    sc = tmp_path / "operate-scenario.toml"
    sc.write_text(scenario)
    log = log_dir or tmp_path / "l"
    cfg = config if config.endswith(".toml") else str(REPO / "configs" / f"{config}.toml")
    argv = [sys.executable, "-m", "heli_hil", "run", cfg, "--operate", "--clock", clock,
            "--duration", str(duration), "--scenario", str(sc), "--log-dir", str(log), *extra]
    if bus:
        argv += ["--bus", bus]
    host = Child(argv)
    sock = log / "control.sock"
    end = time.monotonic() + 30.0
    try:
        while not sock.exists():
            assert host.proc.poll() is None, host.stderr_text()[-3000:]
            assert time.monotonic() < end, "no control socket within 30 s"
            time.sleep(0.01)
    except AssertionError:
        host.terminate()
        raise
    return host, sock, log


def _ask(sock: Path, op: str, **args) -> dict:
    return ctl.send(sock, {"op": op, "args": args})


def _until(sock: Path, t: float, host: Child, timeout: float = 120.0) -> dict:
    """Poll status until the flight's time has reached ``t``."""
    end = time.monotonic() + timeout
    while True:
        try:
            st = _ask(sock, "status")
        except OSError as exc:
            host.proc.wait(timeout=30)
            raise AssertionError(f"no flight answering ({exc}): {host.stderr_text()[-3000:]}") from None
        if st["phase"] == "flight" and st["t"] >= t:
            return st
        assert host.proc.poll() is None, host.stderr_text()[-3000:]
        assert time.monotonic() < end, st
        time.sleep(0.005)


def _switch_along(sock: Path, host: Child, targets, t: float, hold: float, switches: list) -> float:
    """Switch to each config of ``targets`` in turn, the first at flight time ``t``, each flying ``hold`` s;
    each switch's (tick, target) appended to ``switches`` as it is applied (a flight cut short keeps what
    it flew).  Returns once the last has flown its ``hold``: that flight time."""
    for target in targets:
        _until(sock, t, host)
        a = _ask(sock, "switch", config=target)
        assert a["ok"] and a["outcome"] == "applied", a
        switches.append((a["tick"], target))
        t = a["t"] + hold
    _until(sock, t, host)
    return t


def _stop(sock: Path, host: Child) -> dict:
    a = _ask(sock, "stop")
    assert a["ok"], a
    assert host.wait(timeout=60) == 0, host.stderr_text()[-3000:]
    return a


def _plain_flight(d: Path, config: str, t: float) -> Path:
    """The same lockstep flight with no request, stopped once it has flown ``t`` s: its log directory.
    (Flights here end by a stop, never by their duration: a request must not race the flight's end.)"""
    host, sock, log = _fly(d, config)
    try:
        _until(sock, t, host)
        _stop(sock, host)
    finally:
        host.terminate()
    return log


def _same_rows_until(log: Path, plain_log: Path, tick: int) -> list[str]:
    """telemetry.csv's lines of ``log``, asserting that its rows before ``tick`` are ``plain_log``'s."""
    lines = (log / "telemetry.csv").read_text().splitlines()
    plain_lines = (plain_log / "telemetry.csv").read_text().splitlines()
    assert lines[:tick + 1] == plain_lines[:tick + 1]   # (+1: the header)
    return lines


HOLD_S = 6.0            # s each controller flies before the next switch
#: the axes' band 5 s after a switch: 1 deg, eleven encoder counts, a beam held, not lost (a kick is what
#: the slew checks catch).  The state a lockstep switch starts from is where the machine let the request
#: come (one encoder count's rate spike, or none), so the error 5 s later varies: measured over the 72
#: switches within 0.38 deg, the paper's fuzzy laws' slow elevation integral the farthest, every other law
#: within 0.06 deg; before the fuzzy laws' handover kept a rate spike out of their integral, 0.85 deg
BAND_RAD = math.radians(1.0)
def _check_switch(rows: list[dict], tick: int, rate: float, what: str, held: bool = True,
                  band: float = BAND_RAD) -> None:
    """At the tick a switch was applied the voltages are the last tick's (the handover: the incoming law's
    first output is what was applied), and over the next 0.2 s they move by at most a quarter of the slew
    step a tick (a law switched in cold asks for more than half of it at once: the first test above);
    5 s later (``held``) elevation and pitch within ``band`` of their references."""
    for col in ("v_front", "v_back"):
        assert rows[tick][col] == rows[tick - 1][col], (what, col, rows[tick - 1][col], rows[tick][col])
    for k in range(tick + 1, tick + int(0.2 * rate)):
        for col in ("v_front", "v_back"):
            d = abs(rows[k][col] - rows[k - 1][col])
            assert d <= SLEW_STEP_V / 4, (what, k - tick, col, d)
    if held:
        later = rows[tick + int(5.0 * rate)]
        assert abs(later["elevation"] - later["ref_elevation"]) <= band, (what, later)
        assert abs(later["pitch"] - later["ref_pitch"]) <= band, (what, later)


def fly_switches_on_a_pty(tmp_path: Path, controller: str, targets, hold: float, set_point: float | None = None) -> list:
    """``heli-rig`` on a pty and ``heli-hil run --operate`` in real time on it, flying ``controller`` (a
    controller's name: tests._runs.write_config's flight) until it hands over along ``targets`` (shipped
    configs; the first at 7 s, each flying ``hold`` s), then (``set_point``, rad) an
    elevation set-point step, then a stop.  Every change applied, no fault, no kick at any switch in the
    host's telemetry, and the rig's own log shows no step of applied voltage above the slew step.  The
    axes' band 5 s after a switch is checked where the loop kept its periods through the outgoing law's
    hold and those 5 s (this machine's load is not the handover's: missed periods are what the timing
    fault is for).  The guards are widened as in the
    other real-time suites (stale 0.5 s, the rig's watchdog 1 s); a flight this machine still held off
    the CPU until the beam was lost is accepted only as tests._runs says, with what it flew checked.
    Returns the switches applied: (tick, target)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    rig_cfg = tmp_path / "rig.toml"
    rig_cfg.write_text((REPO / "configs" / "rigs" / "quanser.toml").read_text() + "\n[firmware]\nwatchdog_ms = 1000.0\n")
    rig = Child([sys.executable, "-m", "firmware_sim", "--config", str(rig_cfg), "--bus", "serial:pty",
                 "--log-dir", str(tmp_path / "rig")])
    switches = []
    sp = None
    host = None
    try:
        port = rig.wait_for_line("serial port", timeout=20).split()[-1]
        rig.wait_for_line("ready", timeout=20)
        (tmp_path / "operate-hold.toml").write_text(SCENARIO)
        cfg = write_config(tmp_path, controller, scenario=str(tmp_path / "operate-hold.toml"),
                           extra="[safety]\nstale_ticks = 250\n")
        host, sock, log = _fly(tmp_path, str(cfg), clock="realtime", duration=3600.0, bus=f"serial:{port}")
        try:
            _switch_along(sock, host, targets, 7.0, hold, switches)
            if set_point is not None:
                sp = _ask(sock, "set_reference", elevation=set_point)
                assert sp["ok"], sp
                _until(sock, sp["t"] + 2.0, host)
            _stop(sock, host)
        except (AssertionError, OSError):
            code = host.proc.wait(timeout=30)
            if code == 0 or completed_or_stopped_by_the_machine(code, summary(log), 500.0, host.stderr_text()):
                raise
    finally:
        if host is not None:
            host.terminate()
        rig.terminate()
    s = summary(log)
    stopped = s["exit_reason"] == "stopped by heli-hil ctl stop"
    assert stopped or s["faults"], s["faults"]
    assert not stopped or s["faults"] == [], s["faults"]
    rows = telemetry(log)
    with open(log / "timing.csv", newline="") as fh:
        missed = [int(r["missed_total"]) for r in csv.DictReader(fh)]
    # held: where the loop kept its periods from the outgoing law's own take-over (or the flight's start)
    # to 5 s after the switch (a hold the machine broke up before the switch hands over a beam anywhere:
    # seen, a switch at -20 V in an oscillation of a thousand lost periods)
    for (tick, what), since in zip(switches, [0] + [t for t, _ in switches]):
        end = tick + int(5.0 * 500)
        if end < len(rows):
            _check_switch(rows, tick, 500.0, what, held=missed[end] == missed[since])
    if sp is not None:
        assert all(r["input_elevation"] == set_point for r in rows[sp["tick"]:])
    # the rig's own log: each command it applied within the slew step of the one it applied before (the
    # commands, not its samples: a rig sample held off the CPU takes two commands' steps at once; and
    # before the safe stop, whose 0 V is a step by design)
    with open(tmp_path / "rig" / "rig_rx.csv", newline="") as fh:
        applied = [(float(r["a"]), float(r["b"])) for r in csv.DictReader(fh)
                   if r["frame"] == "MotorCommand" and r["verdict"] == "applied"]
    flown = [v for v in applied[:-1]] if applied and applied[-1] == (0.0, 0.0) else applied
    steps = [max(abs(b[0] - a[0]), abs(b[1] - a[1])) for a, b in zip(flown, flown[1:])]
    assert steps and max(steps) <= SLEW_STEP_V + 0.002, max(steps)   # (the log's 1 mV, twice)
    return switches
